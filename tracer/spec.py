"""The scene-file format, declared once.

Every field of a scene file is declared here with its type, default, limits
and meaning. The same declarations drive three things, so they cannot drift
apart:

- validation of a parsed YAML/JSON document (:func:`validate_document`), which
  raises :class:`~tracer.errors.SceneError` naming the field path;
- the JSON Schema that ``raycheck schema`` prints (:func:`json_schema`);
- the format reference page ``docs/scene-format.md`` (:func:`markdown_reference`).
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, field
from typing import Any

from .errors import SceneError

__all__ = [
    "DECLARED_FEATURES",
    "LIMITS",
    "LIMIT_DOCS",
    "validate_document",
    "json_schema",
    "markdown_reference",
]

# Features of a scene that cannot be read off the scene itself, so its file declares them
# (`suite.features`); the multi-tracer matrix shows them beside the derived ones
# (reports/writers/matrix.py). Name -> what a scene must do to claim it.
DECLARED_FEATURES: dict[str, str] = {
    "tir": "rays meet a surface from inside a denser medium beyond the critical angle (total internal "
           "reflection)",
    "occluder_beyond_light": "objects lie beyond a light on its shadow feelers: a feeler must end at the light",
    "camera_conventions": "the image shows the camera's handedness, its y direction and pixel centres",
    "scale": "enough objects that a tracer without working extents is measurably slower",
}

# Documented limits. They keep a hostile or mistaken scene from eating the
# machine; raise them here (and only here) if a real scene needs more. Every one
# is checked before anything of that size is allocated (tracer/limits.py,
# tracer/meshio.py), and docs/scene-format.md lists them with LIMIT_DOCS.
# Typed Any: the counts are ints, `magnitude` and `condition_number` floats; each caller knows which.
LIMITS: dict[str, Any] = {
    "scene_file_bytes": 8 * 1024 * 1024,
    "mesh_file_bytes": 256 * 1024 * 1024,
    "yaml_nodes": 200_000,
    "document_depth": 160,
    "magnitude": 1e12,
    "resolution_side": 16384,
    "resolution_pixels": 64 * 1024 * 1024,
    "samples": 64,
    "max_depth": 64,
    "objects": 100_000,
    "csg_depth": 64,
    "mesh_vertices": 5_000_000,
    "mesh_triangles": 5_000_000,
    "face_vertices": 4096,
    "condition_number": 1e12,
    # Child processes (tracer/procs.py): per-process limits of every renderer
    # raycheck starts; clamped to the hard limits raycheck itself runs under.
    "child_cpu_seconds": 3600,
    "child_address_space": 8 * 1024 ** 3,
    "child_file_size": 2 * 1024 ** 3,
    # One render of raycheck's own tracer (tracer/shading.py): wall seconds
    # and rays of all kinds, checked as the light tree grows.
    "render_seconds": 3600,
    "render_rays": 2_000_000_000,
    "frame_bytes": 1024 * 1024 * 1024,
    "rays": 2**32,
    "light_tree_nodes": 2**16,
    "trace_work": 2**36,
}

# ior = 1 pass-throughs along one path (tracer/shading.py and its compiled twin, tracer/kernels/tree.py).
MAX_CONTINUATIONS = 64

LIMIT_DOCS = {
    "scene_file_bytes": "Bytes of a scene file (read at most this plus one).",
    "mesh_file_bytes": "Bytes of a PLY or OBJ mesh file.",
    "yaml_nodes": "YAML nodes after expanding aliases (alias bombs).",
    "document_depth": "Nesting of lists and mappings in a scene document (about two per CSG level).",
    "magnitude": "Largest absolute value of any number in a scene or mesh file, and of the entries of every "
                 "composed transform and its inverse; sizes that must be positive are at least its inverse.",
    "resolution_side": "Columns or rows of the image.",
    "resolution_pixels": "Columns x rows.",
    "samples": "k of the k x k rays per pixel.",
    "max_depth": "Surface interactions along one light-tree path.",
    "objects": "Top-level objects.",
    "csg_depth": "Nesting depth of CSG nodes.",
    "mesh_vertices": "Vertices of one mesh (checked against the file's header before reading).",
    "mesh_triangles": "Triangles of one mesh after splitting polygons into fans.",
    "face_vertices": "Vertices of one polygon of a mesh file.",
    "condition_number": "Condition number of every transform (near-singular transforms are refused).",
    "frame_bytes": "Bytes of the output frame: pixels x channels x 8 (channels: R, G, B and the AOVs asked for).",
    "rays": "Primary rays of one render: pixels x samples^2.",
    "light_tree_nodes": "Expected light-tree nodes per primary ray (reflection and refraction branch; paths "
                        "end at max_depth or where their weight falls below the adaptive cut-off).",
    "trace_work": "Primary rays x expected light-tree nodes.",
    "child_cpu_seconds": "CPU seconds of each renderer process raycheck starts (RLIMIT_CPU).",
    "child_address_space": "Address space of each renderer process (RLIMIT_AS), clamped to raycheck's own hard limit.",
    "child_file_size": "Largest file a renderer process may write (RLIMIT_FSIZE).",
    "render_seconds": "Wall seconds of one render of raycheck's own tracer, checked as the light tree grows.",
    "render_rays": "Rays of all kinds in one render of raycheck's own tracer.",
    "mitsuba_csg_triangles": "Input triangles of the Mitsuba export's mesh booleans per group of overlapping CSG "
                             "operands (about 0.7 kB of manifold3d memory each); past it the export tessellates "
                             "more coarsely and records the larger error bound.",
}

# The Mitsuba export's mesh booleans (exporters.mitsuba): input triangles per group of
# overlapping CSG operands.
LIMITS["mitsuba_csg_triangles"] = 1_000_000


class _Ctx:
    """Where we are while validating: the file, for error messages."""

    def __init__(self, file: str):
        self.file = file

    def fail(self, path: str, expected: str) -> SceneError:
        return SceneError(self.file, path, expected)


def _type_name(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, (int, float)):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, dict):
        return "a mapping"
    return type(value).__name__


# ---- Field types -----------------------------------------------------------------


@dataclass
class Num:
    """A finite real number, optionally bounded."""

    minimum: float | None = None
    maximum: float | None = None
    exclusive_min: bool = False
    exclusive_max: bool = False
    integer: bool = False

    def describe(self) -> str:
        kind = "an integer" if self.integer else "a finite number"
        parts = []
        if self.minimum is not None:
            parts.append(("> " if self.exclusive_min else ">= ") + _fmt(self.minimum))
        if self.maximum is not None:
            parts.append(("< " if self.exclusive_max else "<= ") + _fmt(self.maximum))
        return kind + (" " + " and ".join(parts) if parts else "")

    def validate(self, value: Any, path: str, ctx: _Ctx) -> Any:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ctx.fail(path, f"expected {self.describe()}, got {_type_name(value)}")
        if isinstance(value, float) and not math.isfinite(value):
            raise ctx.fail(path, f"expected {self.describe()}, got {value!r} (NaN and infinity are not allowed)")
        # Before any conversion: a 400-digit integer would overflow float() and int64.
        if abs(value) > LIMITS["magnitude"]:
            raise ctx.fail(path, f"expected {self.describe()}, got a number of magnitude above "
                                 f"{LIMITS['magnitude']:g} (the magnitude limit)")
        if self.integer and not (isinstance(value, int) or float(value).is_integer()):
            raise ctx.fail(path, f"expected {self.describe()}, got {value!r}")
        v = int(value) if self.integer else float(value)
        if self.exclusive_min and self.minimum == 0.0 and 0.0 < v < 1.0 / LIMITS["magnitude"]:
            # A positive size is a divisor somewhere (image plane, radii, exponents).
            raise ctx.fail(path, f"expected {self.describe()}, got {v!r}, below 1/magnitude limit "
                                 f"({1.0 / LIMITS['magnitude']:g})")
        lo, hi = self.minimum, self.maximum
        if lo is not None and (v < lo or (self.exclusive_min and v == lo)):
            raise ctx.fail(path, f"expected {self.describe()}, got {_fmt(v)}")
        if hi is not None and (v > hi or (self.exclusive_max and v == hi)):
            raise ctx.fail(path, f"expected {self.describe()}, got {_fmt(v)}")
        return v

    def schema(self) -> dict:
        s: dict = {"type": "integer" if self.integer else "number"}
        if self.minimum is not None:
            s["exclusiveMinimum" if self.exclusive_min else "minimum"] = self.minimum
        if self.maximum is not None:
            s["exclusiveMaximum" if self.exclusive_max else "maximum"] = self.maximum
        return s


def _fmt(x: float) -> str:
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else repr(float(x))


@dataclass
class Vec:
    """A fixed-length list of numbers."""

    n: int
    item: Num = field(default_factory=Num)

    def describe(self) -> str:
        return f"a list of {self.n} numbers ({self.item.describe()})"

    def validate(self, value: Any, path: str, ctx: _Ctx) -> Any:
        if not isinstance(value, list) or len(value) != self.n:
            got = f"a list of {len(value)}" if isinstance(value, list) else _type_name(value)
            raise ctx.fail(path, f"expected {self.describe()}, got {got}")
        return tuple(self.item.validate(v, f"{path}[{i}]", ctx) for i, v in enumerate(value))

    def schema(self) -> dict:
        return {"type": "array", "items": self.item.schema(), "minItems": self.n, "maxItems": self.n}


@dataclass
class ScaleValue:
    """Either one positive-or-negative non-zero number or three of them."""

    def describe(self) -> str:
        return "a non-zero number or a list of 3 non-zero numbers"

    def validate(self, value: Any, path: str, ctx: _Ctx) -> Any:
        if isinstance(value, list):
            vals = Vec(3).validate(value, path, ctx)
        else:
            v = Num().validate(value, path, ctx)
            vals = (v, v, v)
        for i, v in enumerate(vals):
            if v == 0.0:
                sub = f"{path}[{i}]" if isinstance(value, list) else path
                raise ctx.fail(sub, "expected a non-zero scale (a zero scale flattens the object to nothing)")
        return vals

    def schema(self) -> dict:
        return {"oneOf": [{"type": "number"}, Vec(3).schema()]}


@dataclass
class Str:
    """A string, optionally from a fixed set."""

    choices: tuple[str, ...] | None = None
    max_len: int = 256

    def describe(self) -> str:
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        return "a string"

    def validate(self, value: Any, path: str, ctx: _Ctx) -> Any:
        if not isinstance(value, str):
            raise ctx.fail(path, f"expected {self.describe()}, got {_type_name(value)}")
        if len(value) > self.max_len:
            raise ctx.fail(path, f"expected a string of at most {self.max_len} characters")
        if self.choices and value not in self.choices:
            hint = difflib.get_close_matches(value, self.choices, n=1)
            extra = f" (did you mean {hint[0]!r}?)" if hint else ""
            raise ctx.fail(path, f"expected {self.describe()}, got {value!r}{extra}")
        return value

    def schema(self) -> dict:
        s: dict = {"type": "string", "maxLength": self.max_len}
        if self.choices:
            s["enum"] = list(self.choices)
        return s


@dataclass
class Bool:
    def describe(self) -> str:
        return "true or false"

    def validate(self, value: Any, path: str, ctx: _Ctx) -> Any:
        if not isinstance(value, bool):
            raise ctx.fail(path, f"expected true or false, got {_type_name(value)}")
        return value

    def schema(self) -> dict:
        return {"type": "boolean"}


@dataclass
class ListOf:
    item: Any
    min_items: int = 0
    max_items: int | None = None

    def describe(self) -> str:
        return "a list"

    def validate(self, value: Any, path: str, ctx: _Ctx) -> Any:
        if not isinstance(value, list):
            raise ctx.fail(path, f"expected a list, got {_type_name(value)}")
        if len(value) < self.min_items:
            raise ctx.fail(path, f"expected a list of at least {self.min_items} items, got {len(value)}")
        if self.max_items is not None and len(value) > self.max_items:
            raise ctx.fail(path, f"expected a list of at most {self.max_items} items, got {len(value)}")
        return [self.item.validate(v, f"{path}[{i}]", ctx) for i, v in enumerate(value)]

    def schema(self) -> dict:
        s: dict = {"type": "array", "items": self.item.schema(), "minItems": self.min_items}
        if self.max_items is not None:
            s["maxItems"] = self.max_items
        return s


@dataclass
class F:
    """One field of a mapping."""

    type: Any
    doc: str
    default: Any = None
    required: bool = False


@dataclass
class Obj:
    """A mapping with known keys; unknown keys are errors (with a did-you-mean)."""

    fields: dict[str, F]
    doc: str = ""
    exactly_one_of: tuple[str, ...] = ()

    def describe(self) -> str:
        return "a mapping"

    def validate(self, value: Any, path: str, ctx: _Ctx) -> dict:
        if not isinstance(value, dict):
            raise ctx.fail(path, f"expected a mapping with keys {', '.join(self.fields)}, got {_type_name(value)}")
        out = {}
        for key in value:
            if not isinstance(key, str) or key not in self.fields:
                hint = difflib.get_close_matches(str(key), list(self.fields), n=1)
                extra = f"did you mean {hint[0]!r}?" if hint else f"allowed keys: {', '.join(self.fields)}"
                raise ctx.fail(_join(path, str(key)), f"unknown key {str(key)!r} ({extra})")
        if self.exactly_one_of:
            present = [k for k in self.exactly_one_of if k in value]
            if len(present) != 1:
                raise ctx.fail(path, "expected exactly one of " + ", ".join(self.exactly_one_of)
                               + (f", got {', '.join(present)}" if present else ""))
        for key, f in self.fields.items():
            sub = _join(path, key)
            if key in value:
                out[key] = f.type.validate(value[key], sub, ctx)
            elif f.required:
                raise ctx.fail(sub, f"missing required field ({f.type.describe()}: {f.doc})")
            else:
                out[key] = f.default
        return out

    def schema(self) -> dict:
        s: dict = {
            "type": "object",
            "properties": {k: {**f.type.schema(), "description": f.doc} for k, f in self.fields.items()},
            "additionalProperties": False,
        }
        req = [k for k, f in self.fields.items() if f.required]
        if req:
            s["required"] = req
        if self.exactly_one_of:
            s["oneOf"] = [{"required": [k]} for k in self.exactly_one_of]
        return s


@dataclass
class MapOf:
    """A mapping from user-chosen names to values of one type."""

    item: Any
    max_items: int = 10_000

    def describe(self) -> str:
        return "a mapping of names"

    def validate(self, value: Any, path: str, ctx: _Ctx) -> dict:
        if not isinstance(value, dict):
            raise ctx.fail(path, f"expected a mapping from names to definitions, got {_type_name(value)}")
        if len(value) > self.max_items:
            raise ctx.fail(path, f"expected at most {self.max_items} entries")
        out = {}
        for k, v in value.items():
            if not isinstance(k, str) or not k:
                raise ctx.fail(path, f"expected string names, got {k!r}")
            out[k] = self.item.validate(v, _join(path, k), ctx)
        return out

    def schema(self) -> dict:
        return {"type": "object", "additionalProperties": self.item.schema()}


@dataclass
class Tagged:
    """A mapping whose allowed keys depend on a tag field (objects by ``shape``)."""

    tag: str
    variants: dict[str, Obj]

    def describe(self) -> str:
        return f"a mapping with a {self.tag!r} key"

    def validate(self, value: Any, path: str, ctx: _Ctx) -> dict:
        if not isinstance(value, dict):
            raise ctx.fail(path, f"expected {self.describe()}, got {_type_name(value)}")
        if self.tag not in value:
            raise ctx.fail(_join(path, self.tag), f"missing required field (one of {', '.join(self.variants)})")
        tag = Str(tuple(self.variants)).validate(value[self.tag], _join(path, self.tag), ctx)
        rest = {k: v for k, v in value.items() if k != self.tag}
        return {self.tag: tag, **self.variants[tag].validate(rest, path, ctx)}

    def schema(self) -> dict:
        return {"oneOf": [
            {**v.schema(), "properties": {**v.schema()["properties"], self.tag: {"const": k}},
             "required": [self.tag] + v.schema().get("required", [])}
            for k, v in self.variants.items()
        ]}


@dataclass
class Ref:
    """A reference to a named definition (lets objects nest recursively)."""

    name: str

    def describe(self) -> str:
        return _DEFS[self.name].describe()

    def validate(self, value: Any, path: str, ctx: _Ctx) -> Any:
        return _DEFS[self.name].validate(value, path, ctx)

    def schema(self) -> dict:
        return {"$ref": f"#/$defs/{self.name}"}


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


# ---- The format ------------------------------------------------------------------

_COLOR = Vec(3, Num(minimum=0.0))
_COEFF = Num(minimum=0.0)

_TRANSFORM_STEP = Obj(
    {
        "scale": F(ScaleValue(), "Scale about the origin: one number, or [sx, sy, sz]."),
        "rotate": F(Vec(3), "Rotation in degrees: about x, then y, then z (right-hand rule)."),
        "translate": F(Vec(3), "Translation [tx, ty, tz]."),
        "matrix": F(ListOf(Vec(4), min_items=4, max_items=4),
                    "A 4x4 matrix, row-major, acting on column vectors (p' = M p); last row must be [0, 0, 0, 1]."),
    },
    doc="One transform step; steps apply in the order listed (the first listed acts first).",
    exactly_one_of=("scale", "rotate", "translate", "matrix"),
)

_COMMON = {
    "name": F(Str(), "A label for reports and errors (never written into exported SDL)."),
    "transform": F(ListOf(_TRANSFORM_STEP, max_items=64), "Transform steps, applied in order.", default=[]),
    "material": F(Str(), "Name of an entry of `materials`; CSG children without one take their parent's."),
}

_PRIMITIVES = {
    "sphere": Obj({**_COMMON}, doc="Unit sphere at the origin."),
    "cube": Obj({**_COMMON}, doc="Cube with corners at (±1, ±1, ±1)."),
    "tapered_cylinder": Obj(
        {
            **_COMMON,
            "s": F(Num(minimum=0.0), "Radius at z = 1 (radius 1 at z = 0); 1 is a cylinder, 0 a cone.", default=1.0),
            "open": F(Bool(), "Leave out the base and cap discs (not allowed as a CSG operand).", default=False),
        },
        doc="Tapered cylinder along z from 0 to 1 with base and cap discs.",
    ),
    "torus": Obj(
        {
            **_COMMON,
            "major_radius": F(Num(minimum=0.0, exclusive_min=True), "Distance from the y axis to the tube centre.",
                              default=1.0),
            "minor_radius": F(Num(minimum=0.0, exclusive_min=True), "Tube radius (must be below major_radius).",
                              default=0.25),
        },
        doc="Torus around the y axis, centred at the origin.",
    ),
    "plane": Obj({**_COMMON}, doc="The plane y = 0 with normal +y; y < 0 is its inside."),
    "mesh": Obj(
        {
            **_COMMON,
            "file": F(Str(max_len=4096), "A PLY or OBJ file, relative to the scene file's folder and inside it."),
            "vertices": F(ListOf(Vec(3), min_items=3), "Inline vertices [[x, y, z], ...]."),
            "faces": F(ListOf(ListOf(Num(minimum=0, integer=True), min_items=3, max_items=3), min_items=1),
                       "Inline triangles [[i, j, k], ...], counter-clockwise seen from outside."),
        },
        doc="Triangle mesh; closed meshes may be CSG operands.",
    ),
}
_CSG = {
    op: Obj(
        {
            **_COMMON,
            "children": F(ListOf(Ref("object"), min_items=2), "Operands (at least two).", required=True),
        },
        doc={"union": "Union of the children.", "intersection": "Intersection of the children.",
             "difference": "The first child minus all the others."}[op],
    )
    for op in ("union", "intersection", "difference")
}

_OBJECT = Tagged("shape", {**_PRIMITIVES, **_CSG})

_MATERIAL = Obj(
    {
        "color": F(_COLOR, "Pigment colour C (linear RGB).", default=(1.0, 1.0, 1.0)),
        "ambient": F(_COEFF, "Ambient coefficient.", default=0.1),
        "diffuse": F(_COEFF, "Diffuse coefficient.", default=0.6),
        "specular": F(_COEFF, "Phong highlight coefficient (coloured by the light only).", default=0.0),
        "shininess": F(Num(minimum=0.0, exclusive_min=True), "Phong exponent.", default=40.0),
        "reflect": F(_COEFF, "Mirror reflection coefficient.", default=0.0),
        "transmit": F(Num(minimum=0.0, maximum=1.0), "Transmitted fraction (opacity is 1 - transmit).", default=0.0),
        "ior": F(Num(minimum=0.0, exclusive_min=True, maximum=10.0), "Index of refraction of the inside.",
                 default=1.0),
    },
    doc="A classic (POV-Ray 3.7) finish.",
)

_CAMERA = Obj(
    {
        "eye": F(Vec(3), "Eye position.", required=True),
        "look_at": F(Vec(3), "Point the camera looks at.", required=True),
        "up": F(Vec(3), "Up vector (need not be perpendicular to the view direction).", default=(0.0, 1.0, 0.0)),
        "distance": F(Num(minimum=0.0, exclusive_min=True), "N: distance from the eye to the image plane.",
                      default=1.0),
        "half_width": F(Num(minimum=0.0, exclusive_min=True), "W: half width of the image window."),
        "half_height": F(Num(minimum=0.0, exclusive_min=True), "H: half height of the image window."),
        "fov": F(Num(minimum=0.0, maximum=180.0, exclusive_min=True, exclusive_max=True),
                 "Horizontal field of view in degrees, instead of half_width/half_height; H follows from the "
                 "resolution (square pixels)."),
        "resolution": F(Vec(2, Num(minimum=1, maximum=LIMITS["resolution_side"], integer=True)),
                        "[columns N_C, rows N_R].", default=(320, 240)),
    },
    doc="Pinhole camera of the seed.",
)

_RENDER = Obj(
    {
        "samples": F(Num(minimum=1, maximum=LIMITS["samples"], integer=True),
                     "k: a k x k regular grid of rays per pixel, box filter.", default=1),
        "max_depth": F(Num(minimum=1, maximum=LIMITS["max_depth"], integer=True),
                       "Surface interactions along one light-tree path (POV-Ray's max_trace_level).", default=5),
        "adc_bailout": F(Num(minimum=0, maximum=1),
                         "Adaptive depth control (POV-Ray's adc_bailout): a reflected or transmitted ray whose "
                         "weight (the product of reflect or transmit factors along its path) is below this "
                         "returns black; 0 turns it off.", default=1 / 255),
        "background": F(_COLOR, "Colour of rays that miss everything.", default=(0.0, 0.0, 0.0)),
        "ambient_light": F(_COLOR, "Ambient light colour.", default=(1.0, 1.0, 1.0)),
        "transparent_shadows": F(Bool(), "false: any hit blocks the light (the seed); true: filtered by transmit.",
                                 default=False),
        "precision": F(Str(("float64", "float32")), "Floating-point type of the tracer.", default="float64"),
        "extents": F(Bool(), "Bounding boxes on or off (the image does not change).", default=True),
    },
    doc="Render settings.",
)

_LIGHT = Obj(
    {
        "position": F(Vec(3), "Point light position.", required=True),
        "color": F(_COLOR, "Light colour.", default=(1.0, 1.0, 1.0)),
        "falloff": F(Str(("none", "inverse_square")), "Distance falloff of the light.", default="none"),
    },
    doc="Point light.",
)

_DEFS: dict[str, Any] = {"object": _OBJECT}

SCENE = Obj(
    {
        "camera": F(_CAMERA, "The camera.", required=True),
        "render": F(_RENDER, "Render settings.", default=None),
        "lights": F(ListOf(_LIGHT, max_items=64), "Point lights.", default=[]),
        "materials": F(MapOf(_MATERIAL), "Named materials.", default={}),
        "objects": F(ListOf(Ref("object"), max_items=LIMITS["objects"]), "Top-level objects.", required=True),
        "suite": F(Obj({
            "gates": F(MapOf(MapOf(Num())), "Per gate, thresholds that override the defaults.", default={}),
            "references": F(ListOf(Str(("povray", "mitsuba"))), "References this scene is compared against.",
                            default=None),
            "description": F(Str(max_len=2000), "What the scene checks.", default=""),
            "error_vs_time": F(Bool(), "Measure error against run time for the report (costs a converged "
                                       "16x16 render).", default=False),
            "features": F(ListOf(Str(tuple(DECLARED_FEATURES)), max_items=len(DECLARED_FEATURES)),
                          "Features the scene exercises that cannot be derived from it (the multi-tracer "
                          "matrix's columns, beside the derived ones).", default=[]),
        }, doc="Conformance-suite metadata."), "Conformance-suite metadata (ignored by the tracer).", default=None),
    },
    doc="A raycheck scene.",
)


def validate_document(doc: Any, *, file: str) -> dict:
    """Validate a parsed scene document and fill in defaults.

    Parameters
    ----------
    doc : object
        The parsed YAML or JSON document.
    file : str
        The file name used in error messages.

    Returns
    -------
    dict
        The document with defaults filled in; numbers are floats, vectors tuples.

    Raises
    ------
    SceneError
        On the first problem found, naming the field path and what was expected.
    """
    ctx = _Ctx(file)
    out = SCENE.validate(doc, "", ctx)
    if out["render"] is None:
        out["render"] = _RENDER.validate({}, "render", ctx)
    return out


def json_schema() -> dict:
    """The JSON Schema (draft 2020-12) of the scene format."""
    s = SCENE.schema()
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "raycheck scene",
        **s,
        "$defs": {k: v.schema() for k, v in _DEFS.items()},
    }


def _default_text(f: F) -> str:
    if f.required:
        return "required"
    if f.default is None:
        return "—"
    d = f.default
    if isinstance(d, tuple):
        d = list(d)
    if isinstance(d, bool):
        return "true" if d else "false"
    return f"`{d}`"


def _table(obj: Obj) -> list[str]:
    rows = ["| field | type | default | meaning |", "|---|---|---|---|"]
    for k, f in obj.fields.items():
        kind = f.type.describe().replace("|", "/")
        rows.append(f"| `{k}` | {kind} | {_default_text(f)} | {f.doc} |")
    return rows


def _fmt_limit(v) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    return f"{v:,}".replace(",", " ")


def markdown_reference() -> str:
    """The scene-format reference page, generated from the declarations above."""
    out = ["# Scene file format", "",
           "Generated from `tracer/spec.py` by `raycheck schema --markdown`; do not edit by hand.", "",
           "Scene files are YAML 1.2 (JSON is accepted too). Numbers may be written in any YAML 1.2 "
           "spelling (`6e-06`, `1e5`, `.5`); NaN and infinities are refused. Unknown keys and duplicate "
           "keys are errors.", "",
           "## Limits", "",
           "Every size is checked against this table before anything of that size is allocated; a scene "
           "past a limit is refused with exit status 2.", "",
           "| limit | value | what it bounds |", "|---|---|---|"]
    out += [f"| `{k}` | {_fmt_limit(v)} | {LIMIT_DOCS[k]} |" for k, v in LIMITS.items()]
    out += ["", "## JSON output", "",
            "Every `--json` output of raycheck is standard JSON (RFC 8259). JSON has no infinities or NaN, so "
            "+inf is written as the string `\"inf\"`, -inf as `\"-inf\"` and NaN as `null`; for example a "
            "plane's half-infinite interval is `[0.5, \"inf\"]`.", ""]
    sections = [("Top level", SCENE), ("camera", _CAMERA), ("render", _RENDER), ("lights[]", _LIGHT),
                ("materials.NAME", _MATERIAL), ("transform[] step", _TRANSFORM_STEP)]
    for title, obj in sections:
        out += [f"## {title}", "", obj.doc, ""] + _table(obj) + [""]
    out += ["## objects[]", "", "Every object has a `shape`; the other keys depend on it.", ""]
    for shape, obj in _OBJECT.variants.items():
        out += [f"### shape: {shape}", "", obj.doc, ""] + _table(obj) + [""]
    return "\n".join(out)
