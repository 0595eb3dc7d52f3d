"""The scene model: the single source of truth for the tracer and the exporters.

A :class:`Scene` is plain data: the camera, render settings, lights, resolved
materials and a tree of :class:`Node` objects. Exporters read it and never
touch the tracer's engine; :func:`load_scene` builds it from a YAML/JSON file
and rejects bad input with a one-line :class:`~tracer.errors.SceneError`.
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from . import transforms as tf
from ._malloc import gc_paused
from .errors import SceneError
from .limits import check_document, check_render
from .materials import DEFAULT_MATERIAL, Material
from .safeio import FileProblem, read_bytes
from .spec import LIMITS, validate_document

__all__ = [
    "Camera",
    "RenderSettings",
    "Light",
    "Material",
    "Node",
    "Scene",
    "DEFAULT_MATERIAL",
    "PRIMITIVE_SHAPES",
    "CSG_OPS",
    "load_scene",
    "scene_from_dict",
]

PRIMITIVE_SHAPES = ("sphere", "cube", "tapered_cylinder", "torus", "plane", "mesh")
CSG_OPS = ("union", "intersection", "difference")


@dataclass(frozen=True)
class Camera:
    """The seed's pinhole camera.

    ``n = normalize(eye - look_at)``, ``u = normalize(up x n)``, ``v = n x u``;
    the image plane lies at distance ``distance`` along ``-n`` with half
    extents ``half_width`` and ``half_height``.
    """

    eye: tuple[float, float, float]
    look_at: tuple[float, float, float]
    up: tuple[float, float, float]
    distance: float
    half_width: float
    half_height: float
    resolution: tuple[int, int]  # (columns N_C, rows N_R)

    def frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The orthonormal camera frame ``(u, v, n)``, each (3,) float64."""
        eye = np.asarray(self.eye, float)
        n = eye - np.asarray(self.look_at, float)
        n = n / np.linalg.norm(n)
        u = np.cross(np.asarray(self.up, float), n)
        u = u / np.linalg.norm(u)
        v = np.cross(n, u)
        return u, v, n

    @property
    def square_pixels(self) -> bool:
        nc, nr = self.resolution
        return math.isclose(self.half_width / nc, self.half_height / nr, rel_tol=1e-9)

    def directions(self, cols: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Unnormalised ray directions through image positions.

        Parameters
        ----------
        cols, rows : (n,) float64
            Continuous image coordinates: the pixel in column c and image row i
            (row 0 at the top) has its centre at ``(c + 0.5, i + 0.5)``.

        Returns
        -------
        (n, 3) float64
            ``dir = u_c u + v_r v - N n``, so that t = 1 lies on the image plane.
        """
        u, v, n = self.frame()
        nc, nr = self.resolution
        uc = self.half_width * (2.0 * cols / nc - 1.0)
        vr = self.half_height * (1.0 - 2.0 * rows / nr)
        return np.asarray(uc[:, None] * u + vr[:, None] * v - self.distance * n)


@dataclass(frozen=True)
class RenderSettings:
    samples: int = 1
    max_depth: int = 5
    adc_bailout: float = 1 / 255
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ambient_light: tuple[float, float, float] = (1.0, 1.0, 1.0)
    transparent_shadows: bool = False
    precision: str = "float64"
    extents: bool = True


@dataclass(frozen=True)
class Light:
    position: tuple[float, float, float]
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    falloff: str = "none"  # "none" | "inverse_square"


@dataclass(eq=False)
class Node:
    """One object of the scene tree: a primitive (leaf) or a CSG node.

    Attributes
    ----------
    shape : str
        One of :data:`PRIMITIVE_SHAPES` or :data:`CSG_OPS`.
    name : str
        A label (user text: never pasted into exported SDL).
    parent_from_object : (4, 4) float64
        This node's own transform M; for a top-level node it is world_from_object.
    world_from_object : (4, 4) float64
        The composed transform of this node and all its ancestors.
    material : Material or None
        Effective material (inherited from the CSG parent where not given);
        None only on CSG nodes that give none.
    params : dict
        Shape parameters: ``s`` and ``open`` (tapered_cylinder), ``major_radius``
        and ``minor_radius`` (torus), ``vertices`` (m, 3) and ``faces`` (k, 3) (mesh).
    children : list of Node
        Operands of a CSG node (empty for primitives).
    path : str
        Field path in the scene file, e.g. ``objects[2].children[0]``.
    leaf_index : int
        Index among all leaves of the scene (depth-first), -1 for CSG nodes.
    """

    shape: str
    name: str
    parent_from_object: np.ndarray
    world_from_object: np.ndarray
    material: Material | None
    params: dict[str, Any] = field(default_factory=dict)
    children: list[Node] = field(default_factory=list)
    path: str = ""
    leaf_index: int = -1

    @property
    def is_csg(self) -> bool:
        return self.shape in CSG_OPS

    def leaves(self) -> list[Node]:
        if not self.is_csg:
            return [self]
        return [leaf for c in self.children for leaf in c.leaves()]


@dataclass(eq=False)
class Scene:
    """A whole scene.

    Attributes
    ----------
    objects : list of Node
        Top-level objects; the ``id`` AOV is an index into this list.
    source : str
        The file the scene came from (for messages), or ``"<dict>"``.
    suite : dict
        Conformance metadata from the file's ``suite`` block (may be empty).
    """

    camera: Camera
    render: RenderSettings
    lights: list[Light]
    materials: dict[str, Material]
    objects: list[Node]
    source: str = "<dict>"
    suite: dict[str, Any] = field(default_factory=dict)

    def leaves(self) -> list[Node]:
        return [leaf for o in self.objects for leaf in o.leaves()]

    def with_render(self, **changes: Any) -> Scene:
        """A copy with some render settings changed (the node tree is shared)."""
        return replace(self, render=replace(self.render, **changes))

    def with_camera(self, **changes: Any) -> Scene:
        return replace(self, camera=replace(self.camera, **changes))


# ---- Loading ---------------------------------------------------------------------


# The YAML 1.2 core schema's numbers (JSON is a subset): `6e-06`, `1e5` and `.5` are
# floats, `012` is twelve. PyYAML resolves by YAML 1.1, where `6e-06` is a string and
# `012` is octal ten; the resolver below replaces its int and float rules. Booleans,
# nulls and everything else stay PyYAML's safe schema.
_INT_TAG = "tag:yaml.org,2002:int"
_FLOAT_TAG = "tag:yaml.org,2002:float"
_INT_RE = re.compile(r"^(?:[-+]?[0-9]+|0o[0-7]+|0x[0-9a-fA-F]+)$")
_FLOAT_RE = re.compile(r"""^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?
                          |[-+]?\.(?:inf|Inf|INF)
                          |\.(?:nan|NaN|NAN))$""", re.X)


class _Resolver(yaml.resolver.Resolver):
    """PyYAML's resolver with YAML 1.2 core-schema ints and floats.

    Plain scalars repeat a lot in scenes (shape names, small numbers), so their
    tags are memoised per loader: the regex scan is the loader's hot spot once
    libyaml does the parsing.
    """

    def resolve(self, kind: type[yaml.Node], value: Any, implicit: tuple[bool, bool]) -> str:
        if kind is yaml.ScalarNode and implicit[0] and not self.yaml_path_resolvers:
            cache: dict[tuple[Any, bool], str] = self.__dict__.setdefault("_tag_cache", {})
            key = (value, implicit[1])
            tag = cache.get(key)
            if tag is None:
                tag = cache[key] = super().resolve(kind, value, implicit)  # type: ignore[no-untyped-call]  # (stub)
            return tag
        resolved: str = super().resolve(kind, value, implicit)  # type: ignore[no-untyped-call]  # (stub)
        return resolved


_Resolver.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in rules if tag not in (_INT_TAG, _FLOAT_TAG)]
    for first, rules in yaml.resolver.Resolver.yaml_implicit_resolvers.items()
}
# Ints first: a float rule that also matches "1" must not win over the int rule.
_Resolver.add_implicit_resolver(_INT_TAG, _INT_RE, list("-+0123456789"))
_Resolver.add_implicit_resolver(_FLOAT_TAG, _FLOAT_RE, list("-+0123456789."))


class _Constructor(yaml.constructor.SafeConstructor):
    """The safe constructor, plus: duplicate keys are errors, and a value that does not
    fit its tag (`!!int 1.5`, a 5,000-digit integer) is a marked error, not a ValueError."""

    def construct_object(self, node: yaml.Node, deep: bool = False) -> Any:
        try:
            return super().construct_object(node, deep=deep)
        except (ValueError, OverflowError, TypeError) as e:
            raise yaml.constructor.ConstructorError(
                None, None, f"cannot read {node.value!r} as {node.tag.rsplit(':', 1)[-1]} ({e})",
                node.start_mark) from None

    def construct_yaml_int(self, node: yaml.ScalarNode) -> int:
        value = self.construct_scalar(node).replace("_", "")
        if node.tag == _INT_TAG and _INT_RE.match(value):
            sign = -1 if value.startswith("-") else 1
            body = value.lstrip("+-")
            base = 16 if body.startswith("0x") else 8 if body.startswith("0o") else 10
            return sign * int(body[2:] if base != 10 else body, base)
        return super().construct_yaml_int(node)

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        # Explicit keys only: keys that a merge (<<) brings in may be overridden.
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, str] = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge" or not isinstance(key_node, yaml.ScalarNode):
                    continue
                key = self.construct_object(key_node)
                mark = key_node.start_mark
                if key in seen:
                    raise _DuplicateKey(key, mark.line + 1, seen[key])
                seen[key] = f"line {mark.line + 1}, column {mark.column + 1}"
        return super().construct_mapping(node, deep=deep)


_Constructor.add_constructor(_INT_TAG, _Constructor.construct_yaml_int)  # type: ignore[type-var]  # types-PyYAML's bound wants a BaseConstructor subclass it cannot see through


class _DuplicateKey(Exception):
    def __init__(self, key: Any, line: int, first_line: str) -> None:
        super().__init__(key)
        self.key, self.line, self.first_line = key, line, first_line


class _PyLoader(yaml.reader.Reader, yaml.scanner.Scanner, yaml.parser.Parser, yaml.composer.Composer,
                _Constructor, _Resolver):
    """The pure-Python loader (where PyYAML was built without libyaml)."""

    def __init__(self, stream: str) -> None:
        yaml.reader.Reader.__init__(self, stream)
        yaml.scanner.Scanner.__init__(self)
        yaml.parser.Parser.__init__(self)
        yaml.composer.Composer.__init__(self)
        _Constructor.__init__(self)
        _Resolver.__init__(self)


try:  # libyaml's C parser and composer; resolution and construction stay ours (above).
    from yaml._yaml import CParser as _CParser

    class _CLoader(_CParser, _Constructor, _Resolver):
        def __init__(self, stream: str) -> None:
            _CParser.__init__(self, stream)
            _Constructor.__init__(self)
            _Resolver.__init__(self)
except ImportError:  # pragma: no cover - PyYAML built without libyaml
    _CLoader = None  # type: ignore[misc, assignment]  # None marks libyaml's absence


def _check_nodes(root: yaml.Node, file: str) -> None:
    """Refuse an alias bomb, a recursive alias or too deep a document before construction.

    Aliases share nodes, so expanded sizes are computed once per node (iteratively:
    a deep document cannot overflow the stack here). A node met again while it is
    being expanded is a recursive alias.
    """
    size: dict[int, int] = {}
    active: set[int] = set()
    stack = [(root, 0, False)]
    limit, depth_limit = LIMITS["yaml_nodes"], LIMITS["document_depth"]
    while stack:
        node, depth, done = stack.pop()
        key = id(node)
        kids = []
        if isinstance(node, yaml.SequenceNode):
            kids = node.value
        elif isinstance(node, yaml.MappingNode):
            kids = [n for kv in node.value for n in kv]
        if done:
            active.discard(key)
            size[key] = 1 + sum(size[id(c)] for c in kids)
            if size[key] > limit:
                raise SceneError(file, "", f"the document expands to more than {limit} YAML nodes "
                                           "(aliases nested too deep?); write the scene out or split it")
            continue
        if key in size:
            continue
        if key in active:
            raise SceneError(file, "", "a recursive alias: this node contains itself; write it out",
                             line=node.start_mark.line + 1)
        if depth > depth_limit:
            raise SceneError(file, "", f"the document nests deeper than {depth_limit} levels of lists and "
                                       "mappings; flatten it", line=node.start_mark.line + 1)
        active.add(key)
        stack.append((node, depth, True))
        for c in kids:
            if id(c) in active:
                raise SceneError(file, "", "a recursive alias: this node contains itself; write it out",
                                 line=c.start_mark.line + 1)
            if id(c) not in size:
                stack.append((c, depth + 1, False))


_SEQ_TAG = "tag:yaml.org,2002:seq"
_MAP_TAG = "tag:yaml.org,2002:map"
_STR_TAG = "tag:yaml.org,2002:str"
_MERGE_TAG = "tag:yaml.org,2002:merge"


def _construct(loader: Any, root: yaml.Node, *, merges: bool = True) -> Any:
    """The document of ``root``: plain lists, dicts and scalars built in one iterative pass.

    PyYAML's constructor spends most of a large scene's load time in its generic
    machinery; scenes use only sequences, mappings and plain scalars, so those
    are built here directly (aliases keep sharing one object, as in PyYAML), and
    anything else (merge keys, explicit tags such as !!set or !!timestamp) goes
    to :class:`_Constructor` for that subtree. Duplicate keys are errors in both.
    Cycles cannot occur: a recursive alias was refused by :func:`_check_nodes`.
    ``merges=False`` (the text has no ``<<``) skips looking for merge keys.
    """
    memo: dict[int, Any] = {}
    stack = [(root, False)]
    while stack:
        node, done = stack.pop()
        key = id(node)
        if not done and key in memo:
            continue
        if isinstance(node, yaml.ScalarNode):
            tag = node.tag
            if tag == _STR_TAG:
                memo[key] = node.value
            elif tag == _INT_TAG or tag == _FLOAT_TAG:
                memo[key] = _scalar(loader, node)
            else:
                memo[key] = loader.construct_object(node, deep=True)
            continue
        if not done:
            plain_map = node.tag == _MAP_TAG and not (merges and any(k.tag == _MERGE_TAG for k, _ in node.value))
            if not (plain_map or node.tag == _SEQ_TAG):
                memo[key] = loader.construct_object(node, deep=True)
                continue
            stack.append((node, True))
            kids = node.value if node.tag == _SEQ_TAG else [n for kv in node.value for n in kv]
            for c in reversed(kids):  # a loop, not a generator: 10^4-object scenes push 10^5 nodes
                if id(c) not in memo:
                    stack.append((c, False))
            continue
        if node.tag == _SEQ_TAG:
            memo[key] = [memo[id(c)] for c in node.value]
            continue
        out: dict[Any, Any] = {}
        first: dict[Any, str] = {}
        for kn, vn in node.value:
            k = memo[id(kn)]
            try:
                if k in out:
                    raise _DuplicateKey(k, kn.start_mark.line + 1, first[k])
            except TypeError:
                raise yaml.constructor.ConstructorError("while constructing a mapping", node.start_mark,
                                                        "found an unhashable key", kn.start_mark) from None
            out[k] = memo[id(vn)]
            first[k] = f"line {kn.start_mark.line + 1}, column {kn.start_mark.column + 1}"
        memo[key] = out
    return memo[id(root)]


def _scalar(loader: Any, node: yaml.ScalarNode) -> Any:
    try:
        if node.tag == _INT_TAG:
            return loader.construct_yaml_int(node)
        return loader.construct_yaml_float(node)
    except (ValueError, OverflowError) as e:
        raise yaml.constructor.ConstructorError(
            None, None, f"cannot read {node.value!r} as {node.tag.rsplit(':', 1)[-1]} ({e})",
            node.start_mark) from None


def _json_pairs(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    seen: dict[str, Any] = {}
    for k, v in pairs:
        if k in seen:
            raise _DuplicateKey(k, 0, "")
        seen[k] = v
    return seen


def _parse_text(text: str, file: str, *, is_json: bool) -> Any:
    if is_json:
        try:
            doc = json.loads(text, parse_constant=lambda c: float(c), object_pairs_hook=_json_pairs)
        except json.JSONDecodeError as e:
            raise SceneError(file, "", f"JSON syntax error: {e.msg} (column {e.colno})", line=e.lineno) from None
        except _DuplicateKey as e:
            raise SceneError(file, "", f"duplicate key {e.key!r} in a JSON object; give each key once") from None
        except RecursionError:
            raise SceneError(file, "", f"the document nests too deeply (the limit is "
                                       f"{LIMITS['document_depth']} levels); flatten it") from None
        except ValueError as e:  # e.g. an integer of more digits than Python converts
            raise SceneError(file, "", f"JSON value error: {' '.join(str(e).split())[:200]}") from None
        return doc  # depth: check_document in scene_from_dict
    # libyaml refuses nesting past its own depth limit (1000) before composing, so
    # deep documents cannot exhaust the C stack; the pure-Python loader raises
    # RecursionError there instead (caught below).
    loader = (_CLoader or _PyLoader)(text)  # type: ignore[truthy-function]  # _CLoader is None without libyaml
    try:
        node = loader.get_single_node()
        if node is None:
            raise SceneError(file, "", "the file is empty; expected a mapping with camera and objects")
        if "*" in text:  # without an alias there is no bomb and no recursion to find
            _check_nodes(node, file)
        return _construct(loader, node, merges="<<" in text)  # depth: check_document in scene_from_dict
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        line = mark.line + 1 if mark else None
        msg = " ".join((e.problem or str(e)).split())
        kind = "YAML value error" if isinstance(e, yaml.constructor.ConstructorError) else "YAML syntax error"
        raise SceneError(file, "", f"{kind}: {msg}", line=line) from None
    except _DuplicateKey as e:
        raise SceneError(file, "", f"duplicate key {e.key!r} (first given at {e.first_line}); give each "
                                   "key once", line=e.line) from None
    except yaml.YAMLError as e:
        raise SceneError(file, "", f"YAML error: {' '.join(str(e).split())}") from None
    except RecursionError:
        raise SceneError(file, "", "the document nests too deeply") from None
    finally:
        loader.dispose()


def load_scene(path: str | os.PathLike[str]) -> Scene:
    """Load, validate and build a scene from a YAML or JSON file.

    The file is read through :func:`tracer.safeio.read_bytes`: a regular file of at
    most ``LIMITS['scene_file_bytes']`` bytes (no FIFO, device or folder).

    Raises
    ------
    SceneError
        One line naming the file, the field and what was expected.
    """
    file = str(path)
    try:
        data = read_bytes(path, limit=LIMITS["scene_file_bytes"])
    except FileProblem as e:
        msg = str(e)
        if "the limit is" in msg or "larger than the limit" in msg:
            msg = (f"{msg.split(';')[0]}; scene files are limited to {LIMITS['scene_file_bytes']} bytes "
                   "(put large meshes in mesh files)")
        raise SceneError(file, "", f"cannot load the scene: {msg}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise SceneError(file, "", f"cannot read the scene file as UTF-8 text ({e.reason} at byte {e.start})") \
            from None
    p = Path(path)
    with gc_paused():
        doc = _parse_text(text, file, is_json=p.suffix.lower() == ".json")
        scene = scene_from_dict(doc, file=file, base_dir=Path(os.path.realpath(p)).parent)
    return scene




def scene_from_dict(doc: Any, *, file: str = "<dict>", base_dir: str | os.PathLike[str] | None = None) -> Scene:
    """Build a scene from an already parsed document (same rules as files).

    Checks, in order: nesting depth, the format (tracer.spec), the geometry that
    the format alone cannot judge (camera frame, transforms, meshes), then the
    render's sizes against the limits table (tracer.limits.check_render, with the
    scene's own samples and no AOVs; callers check again with theirs).
    """
    with gc_paused():
        return _scene_from_dict(doc, file=file, base_dir=base_dir)


def _scene_from_dict(doc: Any, *, file: str, base_dir: str | os.PathLike[str] | None) -> Scene:
    check_document(doc, file=file)
    d = validate_document(doc, file=file)
    base = Path(os.path.realpath(base_dir)) if base_dir is not None else None
    # Overflow and invalid operations are checked explicitly below; numpy's warnings
    # would only print a second, less useful message.
    with np.errstate(all="ignore"):
        camera = _build_camera(d["camera"], file)
        render = RenderSettings(**d["render"])
        lights = [Light(**l) for l in d["lights"]]
        materials = {name: Material(name=name, **m) for name, m in d["materials"].items()}
        builder = _Builder(file, base, materials)
        objects = [builder.node(o, f"objects[{i}]", np.eye(4), None, 0) for i, o in enumerate(d["objects"])]
    for i, leaf in enumerate(l for o in objects for l in o.leaves()):
        leaf.leaf_index = i
    scene = Scene(camera=camera, render=render, lights=lights, materials=materials, objects=objects,
                  source=file, suite=d["suite"] or {})
    check_render(scene)
    return scene


def _build_camera(c: dict[str, Any], file: str) -> Camera:
    eye = np.asarray(c["eye"])
    view = eye - np.asarray(c["look_at"])
    with np.errstate(all="ignore"):
        frame_ok = bool(np.all(np.isfinite(view)) and np.isfinite(np.linalg.norm(view)))
    if not frame_ok:
        raise SceneError(file, "camera.eye", "the camera frame overflows float64 (eye and look_at are too far "
                                             "apart); bring them closer to the scene")
    if np.linalg.norm(view) == 0.0:
        raise SceneError(file, "camera.look_at", "expected a point different from camera.eye")
    up = np.asarray(c["up"])
    if np.linalg.norm(np.cross(up, view)) <= 1e-12 * np.linalg.norm(up) * np.linalg.norm(view):
        raise SceneError(file, "camera.up", "expected an up vector not parallel to the view direction")
    nc, nr = c["resolution"]
    if nc * nr > LIMITS["resolution_pixels"]:
        raise SceneError(file, "camera.resolution",
                         f"expected at most {LIMITS['resolution_pixels']} pixels in all, got {nc * nr}")
    have_w = c["half_width"] is not None
    have_h = c["half_height"] is not None
    if c["fov"] is not None:
        if have_w or have_h:
            raise SceneError(file, "camera.fov", "give either fov or half_width and half_height, not both")
        w = c["distance"] * math.tan(math.radians(c["fov"]) / 2)
        h = w * nr / nc
    elif have_w and have_h:
        w, h = c["half_width"], c["half_height"]
    else:
        missing = "camera.half_height" if have_w else "camera.half_width"
        raise SceneError(file, missing, "missing: give half_width and half_height, or fov")
    return Camera(eye=tuple(c["eye"]), look_at=tuple(c["look_at"]), up=tuple(c["up"]), distance=c["distance"],
                  half_width=w, half_height=h, resolution=(int(nc), int(nr)))


def _conditioning(m: np.ndarray) -> tuple[float, float]:
    """(condition number, bound on the entries of m and of its inverse), from one SVD.

    The linear part's entries are at most s_max and its inverse's at most 1/s_min;
    the inverse's translation is at most |t| / s_min. Both are inf for matrices that
    are singular or overflow (where numpy would raise LinAlgError and warn).
    """
    if not np.all(np.isfinite(m)):
        return math.inf, math.inf
    (a, b, c, _), (d, e, f, _), (g, h, i, _) = m[:3].tolist()
    # Fast path (scenes of 10^4 objects call this per node): a rotation times a scale has
    # orthogonal columns, and its singular values are their lengths.
    n0, n1, n2 = a * a + d * d + g * g, b * b + e * e + h * h, c * c + f * f + i * i
    d01, d02, d12 = a * b + d * e + g * h, a * c + d * f + g * i, b * c + e * f + h * i
    if (n0 > 0 and n1 > 0 and n2 > 0 and math.isfinite(n0 + n1 + n2)
            and d01 * d01 <= 1e-24 * n0 * n1 and d02 * d02 <= 1e-24 * n0 * n2 and d12 * d12 <= 1e-24 * n1 * n2):
        sv = sorted((math.sqrt(n0), math.sqrt(n1), math.sqrt(n2)), reverse=True)
    else:
        try:
            sv = np.linalg.svd(m[:3, :3], compute_uv=False)  # type: ignore[assignment]  # sv is indexed only
        except (np.linalg.LinAlgError, ValueError, FloatingPointError):
            return math.inf, math.inf
    smax, smin = float(sv[0]), float(sv[-1])
    if not (smin > 0.0 and math.isfinite(smax)):
        return math.inf, math.inf
    t = float(np.max(np.abs(m[:3, 3])))
    big = max(smax, t, 1.0 / smin, t / smin)
    return smax / smin, big if math.isfinite(big) else math.inf


class _Builder:
    def __init__(self, file: str, base: Path | None, materials: dict[str, Material]):
        self.file = file
        self.base = base
        self.materials = materials

    def fail(self, path: str, expected: str) -> SceneError:
        return SceneError(self.file, path, expected)

    def matrix(self, steps: list[dict[str, Any]], path: str) -> np.ndarray:
        mats = []
        for i, step in enumerate(steps):
            sub = f"{path}.transform[{i}]"
            if step["scale"] is not None:
                mats.append(tf.scale(step["scale"]))
            elif step["rotate"] is not None:
                mats.append(tf.rotate_xyz(step["rotate"]))
            elif step["translate"] is not None:
                mats.append(tf.translate(step["translate"]))
            else:
                m = np.asarray(step["matrix"], float)
                if not np.array_equal(m[3], [0.0, 0.0, 0.0, 1.0]):
                    raise self.fail(f"{sub}.matrix[3]", "expected the last row [0, 0, 0, 1] (affine transforms only)")
                if _conditioning(m)[0] > LIMITS["condition_number"]:
                    raise self.fail(f"{sub}.matrix", "expected an invertible matrix (this one is singular or "
                                                     f"its condition number exceeds {LIMITS['condition_number']:g})")
                mats.append(m)
        return tf.compose(mats)

    def material(self, name: str | None, path: str, inherited: Material | None) -> Material | None:
        if name is None:
            return inherited
        if name not in self.materials:
            import difflib

            hint = difflib.get_close_matches(name, list(self.materials), n=1)
            extra = f" (did you mean {hint[0]!r}?)" if hint else (
                f" (defined: {', '.join(self.materials)})" if self.materials else " (no materials are defined)")
            raise self.fail(f"{path}.material", f"undefined material {name!r}{extra}")
        return self.materials[name]

    def node(self, o: dict[str, Any], path: str, world_from_parent: np.ndarray, inherited: Material | None,
             depth: int) -> Node:
        if depth > LIMITS["csg_depth"]:
            raise self.fail(path, f"CSG nested deeper than {LIMITS['csg_depth']} levels")
        shape = o["shape"]
        m = self.matrix(o["transform"], path)
        world = world_from_parent @ m
        cond, big = _conditioning(world)
        if cond > LIMITS["condition_number"]:
            raise self.fail(f"{path}.transform", "the composed transform is singular or near-singular "
                                                 f"(condition number above {LIMITS['condition_number']:g}); "
                                                 "use scales of a similar size")
        if not big <= LIMITS["magnitude"]:
            raise self.fail(f"{path}.transform", f"the composed transform or its inverse has entries of magnitude "
                                                 f"{big:.3g}, above the magnitude limit {LIMITS['magnitude']:g}; "
                                                 "use scales and translations nearer 1")
        mat = self.material(o["material"], path, inherited)
        name = o["name"] or path
        if shape in CSG_OPS:
            children = [self.node(c, f"{path}.children[{i}]", world, mat, depth + 1)
                        for i, c in enumerate(o["children"])]
            for _c, child in zip(o["children"], children, strict=True):
                if child.shape == "tapered_cylinder" and child.params["open"]:
                    raise self.fail(f"{child.path}.open", "expected false: an open cylinder is not a solid and "
                                                          "cannot be a CSG operand")
            return Node(shape, name, m, world, mat, {}, children, path)
        params: dict[str, Any] = {}
        if shape == "tapered_cylinder":
            params = {"s": o["s"], "open": o["open"]}
        elif shape == "torus":
            if o["minor_radius"] >= o["major_radius"]:
                raise self.fail(f"{path}.minor_radius", f"expected a value below major_radius "
                                                        f"({o['major_radius']:g}); spindle tori are not supported")
            params = {"major_radius": o["major_radius"], "minor_radius": o["minor_radius"]}
        elif shape == "mesh":
            params = self.mesh(o, path)
        return Node(shape, name, m, world, mat or DEFAULT_MATERIAL, params, [], path)

    def mesh(self, o: dict[str, Any], path: str) -> dict[str, Any]:
        from .meshio import read_mesh

        inline = o["vertices"] is not None or o["faces"] is not None
        if o["file"] is not None:
            if inline:
                raise self.fail(path, "give either file or vertices and faces, not both")
            if self.base is None:
                raise self.fail(f"{path}.file", "mesh files need a scene loaded from a file")
            name = str(o["file"])
            if "\0" in name:
                raise self.fail(f"{path}.file", "expected a file name without NUL bytes")
            # realpath never raises (a symlink loop stays unresolved and is reported by
            # safeio when the file is read); the containment check sees through symlinks.
            target = Path(os.path.realpath(self.base / name))
            try:
                target.relative_to(self.base)
            except ValueError:
                raise self.fail(f"{path}.file", "expected a mesh file inside the scene's folder "
                                                f"({self.base}); copy it there") from None
            vertices, faces = read_mesh(target, file_label=name, field=f"{path}.file",
                                        scene_file=self.file)
        else:
            if o["vertices"] is None or o["faces"] is None:
                missing = "vertices" if o["vertices"] is None else "faces"
                raise self.fail(f"{path}.{missing}", "missing: give file, or vertices and faces")
            if len(o["vertices"]) > LIMITS["mesh_vertices"]:
                raise self.fail(f"{path}.vertices", f"expected at most {LIMITS['mesh_vertices']} vertices")
            vertices = np.asarray(o["vertices"], float)
            faces = np.asarray(o["faces"], np.int64)  # each index validated below the magnitude limit
            bad = np.argwhere(faces >= len(vertices))
            if bad.size:
                i, j = bad[0]
                raise self.fail(f"{path}.faces[{i}][{j}]", f"expected a vertex index below {len(vertices)}")
        if len(faces) > LIMITS["mesh_triangles"]:
            raise self.fail(path, f"expected at most {LIMITS['mesh_triangles']} triangles")
        return {"vertices": vertices, "faces": faces}
