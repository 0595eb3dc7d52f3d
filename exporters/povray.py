"""Export a :class:`tracer.scene.Scene` to POV-Ray 3.7 scene description language.

The export is a pure function: scene in, SDL text (and a list of what cannot
be expressed exactly) out. It follows POV-Ray 3.7's conventions, as measured for raycheck:

- Camera: ``location`` = eye, ``direction`` = -N n, ``right`` = 2W u,
  ``up`` = 2H v, written verbatim (no ``look_at``/``angle``), so that with
  ``-A`` POV-Ray traces exactly our pixel-centre rays; a
  k x k supersampled reference is the same camera rendered at kW x kH.
- Every node's ``parent_from_object`` goes out as ``matrix <...>`` (the
  transpose of the linear part, then the translation), with
  17 significant digits. Identity matrices are left out. Exception: in a
  top-level object holding standalone triangles the CSG nodes get no matrix
  and every leaf its whole ``world_from_object`` (triangle vertices are
  written in world space), because POV-Ray flips the normal of some
  triangles whenever it transforms them (see ``_primitive``).
- Primitives in object space: ``sphere{0,1}``, ``box{-1,1}``,
  ``cone``/``cylinder`` (``open`` when open), ``torus{R,r sturm}``,
  ``plane{y,0}``, and meshes as standalone double-precision ``triangle``s
  (winding reversed: POV-Ray's triangle normal is (v2-v0)x(v1-v0), so the
  counter-clockwise faces of the scene get their outward normal back from
  ``trace()``);
  a mesh that is an operand of an intersection or difference needs inside
  tests, which only POV-Ray's ``mesh`` (float32 vertices) with an
  ``inside_vector`` has, and is reported in :attr:`PovExport.float32_leaves`.
- The finish: ``pigment{rgbt <C, transmit>}``, ``finish{
  ambient diffuse phong phong_size reflection brilliance 1 specular 0}``,
  ``interior{ior}`` shared by every leaf of a top-level object (POV-Ray's
  ray interior stack compares interior identities, so the leaves of one CSG
  solid must share one: with one interior per leaf a ray entering through
  one leaf and leaving through another is not refracted back, verified
  36158 LSB off). Transmitting objects whose bounds overlap are reported:
  POV-Ray refracts with ior ratios there, our tracer against air.
- Lights: ``light_source`` at the position; ``inverse_square`` falloff as
  ``fade_distance 1e-5 fade_power 2`` with the colour divided by 2e-10
  (POV-Ray's 2/(1+(d/fd)^2) then gives 1/(fd^2 + d^2), i.e. 1/d^2 to a
  relative 1e-10/d^2). ``global_settings`` carries ``max_trace_level`` =
  ``render.max_depth`` and ``adc_bailout`` = ``render.adc_bailout``.
- ``render.transparent_shadows: false`` is reproduced with the coincident-twin
  trick: a top-level object with a transmitting leaf is
  written ``no_shadow`` and followed by a black twin ``no_image
  no_reflection`` that only shadow rays see.

No text from the scene (names, material names, file paths) ever reaches the
SDL: everything written is a fixed keyword, an identifier made of a fixed
prefix and an index, or a number formatted here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["PovExport", "to_sdl", "objects_sdl", "fmt_num", "INSIDE_VECTOR", "object_identifier"]

#: Direction of the parity ray of ``mesh { inside_vector }``; irrational-looking
#: components make it unlikely to graze an edge or vertex of a modelled mesh.
INSIDE_VECTOR = (0.2718281828459045, 0.5772156649015329, 0.7700725119960406)
#: ``fade_distance`` of lights with inverse-square falloff (see :func:`to_sdl`).
FADE_DISTANCE = 1e-5


@dataclass
class PovExport:
    """The result of :func:`to_sdl`.

    Attributes
    ----------
    text : str
        The SDL scene.
    mismatches : list of str
        Human-readable differences between the scene's semantics and what the
        SDL makes POV-Ray do (empty when the export is exact up to float
        rounding). Comparisons must leave out what these break.
    notes : list of str
        Precision caveats that are not semantic differences (a mesh operand
        held in float32 by POV-Ray); the shading still agrees.
    float32_leaves : list of int
        Leaf indices (``Node.leaf_index``) whose geometry POV-Ray holds in
        float32 (meshes used as CSG operands): expect ~1e-7 relative hit
        errors there (3e-8 measured), not 1e-15.
    twinned : list of int
        Top-level object indices written with a black shadow twin.
    width, height, samples : int
        The image size the SDL is meant to be rendered at (``+W``/``+H``) and
        the samples per pixel side that size includes.
    """

    text: str
    mismatches: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    float32_leaves: list[int] = field(default_factory=list)
    twinned: list[int] = field(default_factory=list)
    width: int = 0
    height: int = 0
    samples: int = 1


def fmt_num(x) -> str:
    """A finite number with 17 significant digits (round-trips any double)."""
    v = float(x)
    if not math.isfinite(v):
        raise ValueError(f"cannot write a non-finite number to SDL: {v!r}")
    if v == 0.0:
        return "0"
    s = f"{v:.17g}"
    # POV-Ray's tokenizer reads 1e+20 and 1e-05 alike; keep the exponent short.
    if "e" in s:
        mant, exp = s.split("e")
        s = f"{mant}e{int(exp)}"
    return s


def _vec(v) -> str:
    return "<" + ",".join(fmt_num(c) for c in v) + ">"


def _is_identity(m: np.ndarray) -> bool:
    return bool(np.array_equal(np.asarray(m, float), np.eye(4)))


def _matrix(m: np.ndarray) -> str:
    """POV-Ray ``matrix`` of a column-vector affine 4x4."""
    m = np.asarray(m, float)
    a = m[:3, :3]
    vals = [a[0, 0], a[1, 0], a[2, 0], a[0, 1], a[1, 1], a[2, 1], a[0, 2], a[1, 2], a[2, 2],
            m[0, 3], m[1, 3], m[2, 3]]
    return "matrix <" + ",".join(fmt_num(x) for x in vals) + ">"


def object_identifier(index: int, *, geometry_only: bool = False) -> str:
    """The SDL identifier of top-level object ``index`` (textured or bare geometry)."""
    return f"RC_G{index}" if geometry_only else f"RC_O{index}"


def _transmits(mat) -> bool:
    return mat is not None and float(mat.transmit) > 0.0


def _needs_inside(ancestors: list[str]) -> bool:
    return any(op in ("intersection", "difference") for op in ancestors)


class _Writer:
    """Writes the object tree; collects textures and notes on the way."""

    def __init__(self):
        self.textures: dict[tuple, int] = {}
        self.mismatches: list[str] = []
        self.notes: list[str] = []
        self.float32_leaves: list[int] = []
        self.merge = False  # write union as merge (no inner surfaces): the t-list oracle's option

    def texture_id(self, mat) -> int:
        key = (tuple(float(c) for c in mat.color), float(mat.ambient), float(mat.diffuse), float(mat.specular),
               float(mat.shininess), float(mat.reflect), float(mat.transmit))
        if key not in self.textures:
            self.textures[key] = len(self.textures)
        return self.textures[key]

    def texture_decls(self) -> list[str]:
        out = []
        for key, i in self.textures.items():
            color, amb, dif, spec, shin, refl, tr = key
            out.append(
                f"#declare RC_T{i} = texture {{ pigment {{ rgbt {_vec(color + (tr,))} }} "
                f"finish {{ ambient {fmt_num(amb)} diffuse {fmt_num(dif)} brilliance 1 "
                f"phong {fmt_num(spec)} phong_size {fmt_num(shin)} specular 0 "
                f"reflection {fmt_num(refl)} }} }}")
        return out

    def node(self, node, indent: str, *, textured: bool, ancestors: list[str], extra: str = "",
             record: bool = True, flatten: bool = False) -> list[str]:
        """SDL lines of one node (recursively); ``extra`` goes inside the outer braces.

        ``flatten``: CSG nodes get no matrix and every leaf its whole
        ``world_from_object`` (standalone triangles: vertices transformed
        here, no matrix), see :func:`_has_triangles`.
        """
        inner = indent + "  "
        lines: list[str] = []
        mods: list[str] = []
        if node.is_csg:
            lines.append(f"{indent}{'merge' if self.merge and node.shape == 'union' else node.shape} {{")
            for child in node.children:
                lines += self.node(child, inner, textured=textured, ancestors=ancestors + [node.shape],
                                   record=record, flatten=flatten)
        else:
            lines += self._primitive(node, indent, ancestors, record, flatten)
            if textured:
                mat = node.material
                mods.append(f"texture {{ RC_T{self.texture_id(mat)} }}")
        if flatten:
            own = np.eye(4) if node.is_csg or _triangles_here(node, ancestors) else node.world_from_object
        else:
            own = node.parent_from_object
        if not _is_identity(own):
            m = np.asarray(own, float)
            a = m[:3, :3]
            # "Scale by 0.0. Changed to 1.0" fires when a column of POV-Ray's
            # matrix (a row of our linear part) is below 1e-10 everywhere.
            if record and (np.all(np.abs(a) < 1e-10, axis=1).any() or np.all(np.abs(a) < 1e-10, axis=0).any()):
                self.mismatches.append(
                    f"{node.path or 'a node'}: a transform row or column is below 1e-10 in every entry; "
                    "POV-Ray replaces such a scale by 1")
            mods.append(_matrix(m))
        if extra:
            mods.append(extra)
        lines += [inner + s for s in mods]
        lines.append(indent + "}")
        return lines

    def _primitive(self, node, indent: str, ancestors: list[str], record: bool, flatten: bool) -> list[str]:
        shape = node.shape
        p = node.params
        if shape == "sphere":
            return [f"{indent}sphere {{ <0,0,0>, 1"]
        if shape == "cube":
            return [f"{indent}box {{ <-1,-1,-1>, <1,1,1>"]
        if shape == "plane":
            return [f"{indent}plane {{ <0,1,0>, 0"]
        if shape == "torus":
            return [f"{indent}torus {{ {fmt_num(p['major_radius'])}, {fmt_num(p['minor_radius'])} sturm"]
        if shape == "tapered_cylinder":
            s = float(p.get("s", 1.0))
            op = " open" if p.get("open") else ""
            if s == 1.0:
                return [f"{indent}cylinder {{ <0,0,0>, <0,0,1>, 1{op}"]
            return [f"{indent}cone {{ <0,0,0>, 1, <0,0,1>, {fmt_num(s)}{op}"]
        if shape == "mesh":
            v = np.asarray(p["vertices"], float)
            f = np.asarray(p["faces"], np.int64)
            # POV-Ray's triangle normal is (P1 - P2) x (P3 - P2) (triangle.cpp, Compute_Triangle):
            # a counter-clockwise face (a, b, c) goes out as (a, c, b) to get the outward normal back
            # from trace(). Compute_Triangle may also swap P1 and P2 (for its inside test) and runs
            # again after every transform, which flips the normal of such triangles: standalone
            # triangles are therefore never transformed by POV-Ray (vertices go out in world space).
            if flatten and not _needs_inside(ancestors):
                m = np.asarray(node.world_from_object, float)
                v = v @ m[:3, :3].T + m[:3, 3]
                if np.linalg.det(m[:3, :3]) < 0:
                    f = f[:, [0, 2, 1]]
            tris = [f"triangle {{ {_vec(v[a])}, {_vec(v[c])}, {_vec(v[b])} }}" for a, b, c in f]
            inner = indent + "  "
            if _needs_inside(ancestors):
                if record:
                    self.float32_leaves.append(node.leaf_index)
                    self.notes.append(
                        f"{node.path or 'a mesh'} (leaf {node.leaf_index}): a mesh used as an operand of "
                        "intersection/difference needs POV-Ray's mesh (inside_vector), which stores vertices "
                        "as float32: hit points there are good to about 1e-7 relative, not 1e-15")
                return ([f"{indent}mesh {{"] + [inner + t for t in tris]
                        + [f"{inner}inside_vector {_vec(INSIDE_VECTOR)}"])
            if len(tris) == 1:
                return [indent + tris[0][:-2]]  # the triangle itself, its closing brace comes later
            return [f"{indent}union {{"] + [inner + t for t in tris]
        raise ValueError(f"unknown shape {shape!r}")


def _object_box(node) -> tuple[np.ndarray, np.ndarray]:
    """A world AABB containing a primitive or CSG node (union of its leaves; planes are unbounded)."""
    from raycheck.tracer.transforms import aabb_of_box

    if node.is_csg:
        boxes = [_object_box(c) for c in node.children]
        return np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)
    p = node.params
    if node.shape == "plane":
        return np.full(3, -np.inf), np.full(3, np.inf)
    if node.shape in ("sphere", "cube"):
        lo, hi = [-1.0] * 3, [1.0] * 3
    elif node.shape == "tapered_cylinder":
        m = max(1.0, float(p.get("s", 1.0)))
        lo, hi = [-m, -m, 0.0], [m, m, 1.0]
    elif node.shape == "torus":
        a, b = float(p["major_radius"]) + float(p["minor_radius"]), float(p["minor_radius"])
        lo, hi = [-a, -b, -a], [a, b, a]
    else:
        v = np.asarray(p["vertices"], float)
        lo, hi = v.min(axis=0), v.max(axis=0)
    return aabb_of_box(np.asarray(node.world_from_object, float), lo, hi)


def _overlapping_transmitters(scene, mismatches: list[str]) -> None:
    """Report transmitting top-level objects whose bounds overlap (POV-Ray's interior stack differs there)."""
    boxes = [(i, _object_box(o)) for i, o in enumerate(scene.objects)
             if any(_transmits(l.material) for l in o.leaves())]
    for a in range(len(boxes)):
        for b in range(a + 1, len(boxes)):
            (i, (lo1, hi1)), (j, (lo2, hi2)) = boxes[a], boxes[b]
            if np.all(lo1 <= hi2) and np.all(lo2 <= hi1):
                mismatches.append(
                    f"objects {i} and {j}: transmitting objects whose bounds overlap; where one is inside the "
                    "other, POV-Ray refracts with the ratio of their iors (its interior stack) while our "
                    "tracer uses 1/ior entering and ior leaving, as against air")


def _triangles_here(node, ancestors: list[str]) -> bool:
    """Whether this leaf is written as standalone triangles (a mesh outside any inside-test CSG)."""
    return node.shape == "mesh" and not _needs_inside(ancestors)


def _has_triangles(node, ancestors: list[str] | None = None) -> bool:
    """Whether a tree holds standalone triangles (then its transforms are pushed down to the leaves)."""
    ancestors = ancestors or []
    if node.is_csg:
        return any(_has_triangles(c, ancestors + [node.shape]) for c in node.children)
    return _triangles_here(node, ancestors)


def _interior(obj, writer: _Writer, index: int, record: bool) -> str:
    iors = sorted({float(l.material.ior) for l in obj.leaves() if _transmits(l.material)})
    if not iors:
        return ""
    if len(iors) > 1 and record:
        writer.mismatches.append(
            f"object {index}: transmitting leaves with different ior ({', '.join(fmt_num(x) for x in iors)}) in "
            f"one object; POV-Ray's interior stack needs one shared interior, so ior {fmt_num(iors[-1])} is "
            "used for all of them")
    return f"interior {{ ior {fmt_num(iors[-1])} }}"


def _declare(obj, index: int, w: _Writer, *, textured: bool, record: bool) -> list[str]:
    lines = w.node(obj, "", textured=textured, ancestors=[],
                   extra=_interior(obj, w, index, record) if textured else "", record=record,
                   flatten=_has_triangles(obj))
    lines[0] = f"#declare {object_identifier(index, geometry_only=not textured)} = " + lines[0]
    lines[-1] += ";"
    return [f"// object {index}" + ("" if textured else " (bare geometry)")] + lines


def objects_sdl(scene, *, textured: bool = True, writer: _Writer | None = None,
                merge: bool = False) -> tuple[str, _Writer]:
    """``#declare RC_O<i> = ...;`` for every top-level object (textures first).

    ``merge=True`` writes each CSG union as ``merge``, which drops the operands' surfaces inside the
    union (``union`` keeps them, so ``trace()`` would stop there): the t-list oracle needs only the
    solid's true boundary crossings. Meshes are standalone triangles with no inside in a union, so
    a union holding a mesh is still not the solid's boundary under ``merge``.

    With ``textured=False`` the bare geometry ``RC_G<i>`` is declared instead
    (no textures, no interiors). Returns the text and the writer holding the
    notes. Used by :func:`to_sdl` and by the ``trace()`` oracles, which need
    each top-level object as its own identifier.
    """
    w = writer or _Writer()
    w.merge = bool(merge)
    body: list[str] = []
    for i, obj in enumerate(scene.objects):
        body += _declare(obj, i, w, textured=textured, record=True)
    decls = w.texture_decls() if textured else []
    return "\n".join(decls + body) + "\n", w


def to_sdl(scene, *, width: int | None = None, height: int | None = None, samples: int = 1,
           shadowless: bool = False) -> PovExport:
    """Write ``scene`` as POV-Ray 3.7 SDL.

    Parameters
    ----------
    scene : tracer.scene.Scene
    width, height : int, optional
        The image size it will be rendered at; default the camera resolution
        times ``samples``. The camera vectors do not depend on it (POV-Ray
        maps the image window onto whatever size is rendered), it is recorded
        in the header comment and the result.
    samples : int
        Samples per pixel side that ``width``/``height`` include (k x k
        supersampling is rendering at kW x kH and averaging k x k blocks).

    Returns
    -------
    PovExport
    """
    samples = int(samples)
    if samples < 1:
        raise ValueError("samples must be at least 1")
    nc, nr = scene.camera.resolution
    width = int(width) if width is not None else nc * samples
    height = int(height) if height is not None else nr * samples
    cam = scene.camera
    u, v, n = cam.frame()
    eye = np.asarray(cam.eye, float)
    r = scene.render
    writer = _Writer()
    mismatches = writer.mismatches

    out = [
        "// raycheck export for POV-Ray 3.7 (generated: numbers and keywords only)",
        f"// render with +W{width} +H{height} -A ({samples} x {samples} samples per pixel of "
        f"{nc} x {nr})",
        "#version 3.7;",
        f"global_settings {{ assumed_gamma 1.0 max_trace_level {int(r.max_depth)} "
        f"adc_bailout {fmt_num(getattr(r, 'adc_bailout', 1 / 255))} "
        f"ambient_light rgb {_vec(r.ambient_light)} }}",
        f"background {{ rgb {_vec(r.background)} }}",
        "camera { perspective",
        f"  location {_vec(eye)}",
        f"  direction {_vec(-float(cam.distance) * n)}",
        f"  right {_vec(2.0 * float(cam.half_width) * u)}",
        f"  up {_vec(2.0 * float(cam.half_height) * v)}",
        "}",
    ]
    for i, light in enumerate(scene.lights):
        out.append(f"// light {i}")
        # shadowless: the lights-on/off shadow masks of the suite compare renders with and without shadows.
        flag = " shadowless" if shadowless else ""
        if light.falloff == "inverse_square":
            # POV-Ray's fade is 2/(1+(d/fd)^p). With p = 2 and the colour over
            # 2 fd^2 a light gives C/(fd^2 + d^2): 1/d^2 to a relative
            # (fd/d)^2, 1e-10/d^2 here, far below the 16-bit output's 1.5e-5.
            c = [float(x) / (2.0 * FADE_DISTANCE ** 2) for x in light.color]
            out.append(f"light_source {{ {_vec(light.position)} color rgb {_vec(c)} fade_distance "
                       f"{fmt_num(FADE_DISTANCE)} fade_power 2{flag} }}")
            writer.notes.append(f"light {i}: inverse_square falloff as fade_distance {FADE_DISTANCE:g} fade_power 2 "
                                f"with the colour over 2*{FADE_DISTANCE:g}^2 (relative error "
                                f"{FADE_DISTANCE:g}^2/d^2)")
        else:
            out.append(f"light_source {{ {_vec(light.position)} color rgb {_vec(light.color)}{flag} }}")
            if light.falloff != "none":
                mismatches.append(f"light {i}: falloff {light.falloff!s:.20} has no POV-Ray equivalent; exported "
                                  "without falloff, so every term lit by this light differs")
    if int(r.max_depth) > 256:
        mismatches.append(f"render.max_depth {int(r.max_depth)} exceeds POV-Ray's max_trace_level limit 256")

    _overlapping_transmitters(scene, mismatches)
    decls, writer = objects_sdl(scene, textured=True, writer=writer)
    out.append(decls.rstrip("\n"))
    twinned: list[int] = []
    twin_decls: list[str] = []
    for i, obj in enumerate(scene.objects):
        twin = not r.transparent_shadows and any(_transmits(l.material) for l in obj.leaves())
        if twin:
            twinned.append(i)
            out.append(f"object {{ {object_identifier(i)} no_shadow }}  // object {i}")
            twin_decls += _declare(obj, i, writer, textured=False, record=False)
            twin_decls.append(f"object {{ {object_identifier(i, geometry_only=True)} texture {{ pigment {{ rgb 0 }} }} "
                              f"no_image no_reflection }}  // shadow twin of object {i}")
        else:
            out.append(f"object {{ {object_identifier(i)} }}  // object {i}")
    if twin_decls:
        out.append("// opaque twins: transparent objects cast black shadows (render.transparent_shadows false)")
        out += twin_decls
    return PovExport(text="\n".join(out) + "\n", mismatches=list(writer.mismatches), notes=list(writer.notes),
                     float32_leaves=list(writer.float32_leaves), twinned=twinned, width=width, height=height,
                     samples=samples)
