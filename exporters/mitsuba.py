"""Export a raycheck scene to Mitsuba 3: a ``mi.load_dict`` dictionary or XML.

Everything here is pure: scene in, plain data out. Mitsuba is never imported,
so the exporter can be tested (and its output cached) on machines without it.
The runner in :mod:`reference.mitsuba` turns the plain data into Mitsuba
objects in a worker process.

Conventions of the plain dictionary (``MitsubaExport.scene_dict``)
------------------------------------------------------------------
- Every ``to_world`` value is a 4x4 nested list (row-major, column vectors,
  ``p' = M p``); the runner wraps it in ``mi.ScalarTransform4f``.
- Meshes are ``{'type': 'ply', 'filename': KEY + '.ply', ...}`` entries whose
  vertices and faces live in ``MitsubaExport.meshes[KEY]`` (float64 world
  coordinates); the runner (or :func:`to_xml`) writes them as binary PLY.
- The Phong highlight uses the ``classicphong`` BSDF, a small Python plugin
  that :mod:`reference._mitsuba_worker` registers before loading a scene.

Radiometric mapping (the rho/pi convention)
-------------------------------------------
Mitsuba's ``point`` emitter of intensity I gives a surface the irradiance
``I cos(theta) / d**2`` and its ``diffuse`` BSDF returns ``rho/pi cos(theta)``.
Our tracer's diffuse term is ``diffuse * alpha * C * Lc * max(N.L, 0)`` (divided
by d**2 under ``inverse_square``), with ``alpha = 1 - transmit``. So we export

- every light with ``intensity = pi * K * Lc``;
- ``rho = diffuse * alpha * C / K`` (diffuse reflectance), K >= 1 the
  smallest factor that keeps every RGB reflectance within Mitsuba's [0, 1];
- ``classicphong``: ``eval = rho/pi * cos(theta_o) + specular/(K pi) * max(R.L, 0)**shininess``,
  R the mirror direction of the viewing ray, both terms only for a light on
  the viewer's side of the surface;

so that ``pi * K * Lc / d**2 * eval`` is exactly our local term of that light.
Mitsuba has no ambient term: :attr:`MitsubaExport.ambient_albedo` holds per
shape ``k_a * alpha * C``; the runner renders it as the albedo AOV of a scene
whose BSDFs are ``diffuse`` with that reflectance (divided by
``ambient_scale``, multiplied back afterwards) and adds ``I_a`` times it. The
albedo AOV of the real BSDFs would give ``diffuse * alpha * C``, which is not
the ambient colour (and is zero where ``diffuse`` is).

Camera
------
``perspective`` with ``fov = 2 atan(W/N)`` on the x axis, ``to_world`` the
rotation with columns ``(-u, v, -n)`` at the eye (Mitsuba's camera +x points
to image-left), box filter, stratified sampler without jitter (pixel centres
at 1 spp, our k x k grid at k**2 spp), ``near_clip = 1e-5 S``,
``far_clip = 1e5 S``. Non-square pixels raise :class:`MitsubaUnsupported`.

Geometry
--------
- ``sphere``: analytic (``center``, ``radius``) only under a similarity
  transform; Mitsuba keeps a *wrong* analytic sphere under non-uniform scale,
  so anything else is tessellated.
- ``cube``: Mitsuba's ``cube`` (12 triangles, exact) with ``to_world``.
- ``tapered_cylinder``: ``s == 1`` under a transform that keeps the cross
  section a circle perpendicular to the axis: ``cylinder`` plus two ``disk``
  caps (none when ``open``); otherwise a mesh.
- ``torus``, cones, ellipsoids and every CSG node: meshes. CSG goes through
  manifold3d booleans in double precision; a ``plane`` operand becomes the
  half-space clipped to a box that contains all bounded geometry of the scene,
  which is exact wherever the CSG result is bounded and a recorded mismatch
  where it is not.
- ``plane``: analytic ``rectangle`` tiles centred on the eye's foot point, a
  square of half-size S (the scene's size seen from the eye) and 10 rings of 4
  strips, each ring 3 times wider (half-size 3**10 S = 59049 S in all):
  Embree's path for rectangles loses accuracy in proportion to a rectangle's
  size (1e-2 relative for one rectangle of 1e5 S), so tiles grow with their
  distance. The camera's ``far_clip`` is ``1e5 * S``. Pixel rays that meet
  the infinite plane beyond the tiles are counted and reported.
- Transforms with a negative determinant are composed with a reflection the
  primitive is symmetric under (Mitsuba derives triangle and rectangle normals
  from the winding, which such a transform turns inward); meshes are written in
  world coordinates with their winding corrected.

Tessellated primitives aim at a sag of ``rel_tolerance`` times their size
divided by the transform's condition number (shading-normal errors grow with
it), and carry analytic shading normals at every triangle corner (per leaf in
CSG results), so Mitsuba's shading normal is within about the sag of ours.

Tessellation error bounds are rigorous two-sided bounds (Hausdorff distance
between the mesh and the true surface, in world units) for primitives:
the chord sag for spheres and frusta, Waldron's linear-interpolation bound for
the torus, times the largest singular value of the transform. For CSG results
the leaves' largest bound is multiplied by ``1/cos(theta/2)``, theta the
largest angle between the two sides' normals along the seams (plus the facet
normal error): a first-order bound for the seam curves. The float32 rounding
of Mitsuba's vertex storage (about 6e-8 relative) is not included.

The geometry (tessellation, shading normals, boxes, CSG grouping) lives in
:mod:`raycheck.exporters.mitsuba_mesh` and the XML/PLY writers in
:mod:`raycheck.exporters.mitsuba_xml`; this module re-exports their public names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from raycheck.exporters.mitsuba_boolean import boolean_mesh, smooth_mesh
from raycheck.exporters.mitsuba_mesh import (  # re-exported: MeshData, tessellate_primitive
    DEFAULT_MAX_TRIANGLES,
    MeshData,
    _bounded,
    _cond,
    _is_similarity,
    _keeps_circular,
    _leaf_box,
    _lin,
    _mat_list,
    _overlap_groups,
    _points,
    _primitive_size,
    _seam_factor,
    _sigma_max,
    _Tess,
    _union_operands,
    tessellate_primitive,
)
from raycheck.exporters.mitsuba_xml import _comment_safe, _xml_object, ply_bytes
from raycheck.tracer.errors import ReferenceFailed, UsageError
from raycheck.tracer.scene import Material, Node, Scene

__all__ = [
    "MitsubaExport",
    "MeshData",
    "LightInfo",
    "MitsubaUnsupported",
    "to_dict",
    "to_xml",
    "ply_bytes",
    "tessellate_primitive",
    "DEFAULT_REL_TOLERANCE",
    "NEAR_CLIP_FACTOR",
    "FAR_CLIP_FACTOR",
    "PLANE_RINGS",
]

DEFAULT_REL_TOLERANCE = 2e-4  # tessellation target, relative to each primitive's size
NEAR_CLIP_FACTOR = 1e-5  # near_clip = factor * S
FAR_CLIP_FACTOR = 1e5  # far_clip = factor * S
PLANE_RINGS = 10  # rings of rectangles around the centre tile of half-size S: 3**10 S in all


class MitsubaUnsupported(UsageError):
    """The scene uses something Mitsuba cannot express at all (e.g. non-square pixels)."""


@dataclass
class LightInfo:
    key: str  # emitter key in scene_dict
    index: int  # index in scene.lights
    position: tuple[float, float, float]
    color: tuple[float, float, float]
    falloff: str


@dataclass
class MitsubaExport:
    """What :func:`to_dict` returns.

    Attributes
    ----------
    scene_dict : dict
        Plain data for ``mi.load_dict`` once the runner has converted
        ``to_world`` lists and written the meshes (module docstring).
    mismatches : list of str
        Everything the export does not express faithfully, one sentence each.
    tessellation_error : dict of int to float
        Per top-level object index: bound on the distance between Mitsuba's
        geometry and the true surface, in world units (0.0 where exact).
    shape_ids : dict of str to int
        Mitsuba shape key to our top-level object index.
    meshes : dict of str to MeshData
        Mesh data of the ``ply`` shapes, by shape key.
    lights : list of LightInfo
    ambient_albedo : dict of str to tuple
        Per shape key, ``k_a * alpha * C`` (ambient pass reflectance).
    ambient_light, background : tuple
    camera : dict
        ``near_clip``, ``far_clip``, ``scale`` (S) and ``plane_half_size``.
    shading : str
        ``'local'`` or ``'full'`` (see :func:`to_dict`).
    radiance_scale : float
        K >= 1: Mitsuba accepts RGB reflectances in [0, 1] only, so BSDFs are
        exported divided by K and light intensities multiplied by K (exact for
        every path with one diffuse/Phong vertex, i.e. all of our local terms).
    ambient_scale : float
        The same for the ambient pass: reflectance ``ambient_albedo / ambient_scale``.
    adc_bailout : float
        ``render.adc_bailout``: a reflected or transmitted ray whose weight
        (product of the reflect / transmit factors along its path) is below
        this returns black (POV-Ray's adaptive depth control); for the
        Whitted integrator. 0 turns it off.
    max_depth : int
        ``render.max_depth``: surface interactions along one path.
    direct_light_notes : list of str
        The mismatches that a 1-spp, one-light-at-a-time direct render
        (reference.mitsuba.render_direct) undoes or that a local-shading
        comparison leaves out on both sides; the rest block it.
    direct_light_exact : bool
        True when the ``shading='local'`` export's direct render equals our
        local terms exactly: every mismatch is one of ``direct_light_notes``.
        (Tessellated objects are stated separately, in ``tessellation_error``.)
    shape_materials : dict of str to dict
        Per shape key, our material of the leaf it comes from (``color``,
        ``ambient``, ``diffuse``, ``specular``, ``shininess``, ``reflect``,
        ``transmit``, ``ior``, and ``leaf``, its leaf index): CSG leaves with
        their own materials keep them. The Whitted reference reads its
        materials from here, not from the exported BSDFs (which are blends
        divided by K).
    """

    scene_dict: dict
    mismatches: list[str]
    tessellation_error: dict[int, float]
    shape_ids: dict[str, int]
    meshes: dict[str, MeshData] = field(default_factory=dict)
    lights: list[LightInfo] = field(default_factory=list)
    ambient_albedo: dict[str, tuple] = field(default_factory=dict)
    ambient_light: tuple = (1.0, 1.0, 1.0)
    background: tuple = (0.0, 0.0, 0.0)
    camera: dict = field(default_factory=dict)
    shading: str = "full"
    radiance_scale: float = 1.0
    ambient_scale: float = 1.0
    adc_bailout: float = 1 / 255
    max_depth: int = 5
    direct_light_notes: list[str] = field(default_factory=list)
    shape_materials: dict[str, dict] = field(default_factory=dict)

    @property
    def direct_light_blockers(self) -> list[str]:
        return [m for m in self.mismatches if m not in self.direct_light_notes]

    @property
    def direct_light_exact(self) -> bool:
        return self.shading == "local" and not self.direct_light_blockers

    @property
    def emitter_keys(self) -> list[str]:
        return [l.key for l in self.lights]


# ---- Materials -------------------------------------------------------------------


def _rgb(c) -> dict:
    return {"type": "rgb", "value": [float(x) for x in c]}


def _rho(mat: Material) -> list[float]:
    return [mat.diffuse * (1.0 - mat.transmit) * c for c in mat.color]


def _local_bsdf(mat: Material, factor: float) -> dict:
    """Diffuse (+ Phong) part; ``factor`` divides it (Mitsuba's RGB reflectances must lie in [0, 1])."""
    rho = [x / factor for x in _rho(mat)]
    if mat.specular > 0.0:
        return {"type": "classicphong", "reflectance": _rgb(rho), "specular": float(mat.specular / factor),
                "exponent": float(mat.shininess)}
    return {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": _rgb(rho)}}


def _material_record(mat: Material, leaf: Node) -> dict:
    """Our material of one shape key, as plain data (the Whitted reference's side table)."""
    return {"color": [float(c) for c in mat.color], "ambient": float(mat.ambient), "diffuse": float(mat.diffuse),
            "specular": float(mat.specular), "shininess": float(mat.shininess), "reflect": float(mat.reflect),
            "transmit": float(mat.transmit), "ior": float(mat.ior), "leaf": int(leaf.leaf_index)}


def _has_local(mat: Material) -> bool:
    return mat.specular > 0.0 or max(_rho(mat)) > 0.0


def _blend_weight(mat: Material) -> float:
    """Weight of the specular lobe when a material has local and mirror/glass parts."""
    return max(mat.reflect, mat.transmit)


def _radiance_scale(materials: list[Material], shading: str) -> float:
    """K >= 1 such that every exported RGB reflectance lies in [0, 1] (lights get K times more)."""
    k = 1.0
    for mat in materials:
        a = max(_rho(mat))
        if shading == "full" and (mat.reflect > 0.0 or mat.transmit > 0.0) and _has_local(mat):
            w = _blend_weight(mat)
            if w < 1.0:
                a = a / (1.0 - w)
        k = max(k, a)
    return k


def _bsdf(mat: Material, shading: str, where: str, mismatches: list[str], factor: float,
          direct_notes: list[str] | None = None) -> dict:
    if shading == "local":
        notes = []
        if mat.reflect > 0.0:
            notes.append(f"{where}: reflect {mat.reflect:g} not rendered (local shading export: ambient, "
                         "diffuse and Phong terms only)")
        if mat.transmit > 0.0:
            notes.append(f"{where}: transmit {mat.transmit:g} not rendered (local shading export: ambient, "
                         "diffuse and Phong terms only, scaled by alpha = 1 - transmit as ours are)")
        mismatches += notes
        if direct_notes is not None:  # left out on both sides of a local-shading comparison
            direct_notes += notes
        return _local_bsdf(mat, factor)
    refl = min(mat.reflect, 1.0)
    if mat.reflect > 1.0:
        mismatches.append(f"{where}: reflect {mat.reflect:g} clamped to 1 (Mitsuba reflectances lie in [0, 1])")
    delta: dict[str, Any] | None = None
    if mat.transmit > 0.0:
        delta = {"type": "dielectric", "int_ior": float(mat.ior), "ext_ior": 1.0,
                 "specular_reflectance": _rgb([refl] * 3), "specular_transmittance": _rgb([mat.transmit] * 3)}
        mismatches.append(f"{where}: glass (transmit {mat.transmit:g}, ior {mat.ior:g}) as Mitsuba's dielectric: "
                          "Mitsuba weights reflection and refraction by Fresnel and samples one of them per path; "
                          "ours adds reflect*I(reflected) + transmit*I(refracted) with no Fresnel")
    elif refl > 0.0:
        delta = {"type": "conductor", "specular_reflectance": _rgb([refl] * 3)}
    if delta is None:
        return _local_bsdf(mat, factor)
    if not _has_local(mat):
        return delta
    w = _blend_weight(mat)
    if w >= 1.0:
        mismatches.append(f"{where}: the diffuse/Phong part is dropped (a blend with a full-strength specular lobe "
                          "cannot keep it)")
        return delta
    # (1 - w) * local/(1 - w) + w * delta/w: the sum of both, each reflectance within [0, 1].
    local = _local_bsdf(mat, factor * (1.0 - w))
    lobe = dict(delta)
    for k in ("specular_reflectance", "specular_transmittance"):
        if k in lobe:
            lobe[k] = _rgb([x / w for x in lobe[k]["value"]])
    mismatches.append(f"{where}: local shading plus a specular lobe as blendbsdf (weight {w:g}): right in "
                      "expectation, but Mitsuba samples one lobe per path")
    return {"type": "blendbsdf", "weight": float(w), "bsdf_0": local, "bsdf_1": lobe}


def _ambient(mat: Material) -> tuple:
    alpha = 1.0 - mat.transmit
    return tuple(float(mat.ambient * alpha * c) for c in mat.color)


# ---- Scene extent ----------------------------------------------------------------


def _scene_extent(scene: Scene) -> tuple[np.ndarray, float, float, float]:
    """Ball (centre, radius) around the bounded leaves, lights and eye; the scale S; the largest coordinate.

    S is the scene's size seen from the eye (the farthest bounded corner or
    light), so that clip distances and plane tiles do not depend on where the
    scene sits in world coordinates.
    """
    eye = np.asarray(scene.camera.eye, float)
    boxes = [b for b in (_leaf_box(l) for l in scene.leaves()) if b is not None]
    pieces = [eye[None]] + [np.stack(b) for b in boxes] + [np.asarray(l.position, float)[None] for l in scene.lights]
    pts = np.concatenate(pieces)
    lo, hi = pts.min(0), pts.max(0)
    centre = (lo + hi) / 2
    radius = float(np.linalg.norm(hi - lo) / 2)
    s = max(float(np.max(np.linalg.norm(pts - eye, axis=1))), scene.camera.distance)
    return centre, max(radius, 1e-9), s if s > 0 else 1.0, float(np.max(np.abs(pts)))


# ---- Camera ----------------------------------------------------------------------


def _sensor(scene: Scene, scale: float, spp: int = 1) -> dict:
    cam = scene.camera
    nc, nr = cam.resolution
    if not cam.square_pixels:
        raise MitsubaUnsupported(
            f"{scene.source}: camera.half_width / camera.half_height ({cam.half_width:g} / {cam.half_height:g}) "
            f"differ from camera.resolution's {nc} / {nr}: Mitsuba's perspective camera has square pixels only; "
            "make W/H equal N_C/N_R, or use the Mitsuba ray oracle with our own pixel rays")
    u, v, n = cam.frame()
    eye = np.asarray(cam.eye, float)
    # look_at(E, E - n, v): camera +x is cross(v, -n) = -u (image left), +y = v, +z = -n.
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = -u, v, -n, eye
    return {
        "type": "perspective",
        "fov": math.degrees(2.0 * math.atan(cam.half_width / cam.distance)),
        "fov_axis": "x",
        "near_clip": NEAR_CLIP_FACTOR * scale,
        "far_clip": FAR_CLIP_FACTOR * scale,
        "to_world": _mat_list(m),
        "film": {"type": "hdrfilm", "width": int(nc), "height": int(nr), "rfilter": {"type": "box"},
                 "pixel_format": "rgba"},
        "sampler": {"type": "stratified", "sample_count": int(spp), "jitter": False},
    }


def _plane_frame(m: np.ndarray, eye: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(centre, t1, t2, n): the foot of the eye on the plane, an orthonormal in-plane basis, the unit normal."""
    a = _lin(m)
    n = np.linalg.inv(a).T @ np.array([0.0, 1.0, 0.0])
    n = n / np.linalg.norm(n)
    origin = np.asarray(m, float)[:3, 3]
    centre = eye - n * float(np.dot(eye - origin, n))
    helper = np.eye(3)[int(np.argmin(np.abs(n)))]
    t1 = np.cross(n, helper)
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(n, t1)  # t1 x t2 = n: a proper rotation, normal +z -> n
    return centre, t1, t2, n


def _plane_tiles(m: np.ndarray, eye: np.ndarray, h0: float, rings: int) -> list[np.ndarray]:
    """Rectangle ``to_world`` matrices tiling the plane: a centre square of half-size h0, then rings.

    Ring k (from half-size h_k = 3**k h0 to 3 h_k) is 4 strips: two of 6 h_k x 2 h_k
    and two of 2 h_k x 2 h_k.
    Embree's path for Mitsuba's rectangle loses accuracy in proportion to the
    rectangle's size, so tiles grow with their distance from the eye: the
    error stays ~1e-7 relative to the hit distance. Each tile is widened by
    1e-5 so that no ray slips through a seam.
    """
    centre, t1, t2, n = _plane_frame(m, eye)
    out = []
    grow = 1.0 + 1e-5
    tiles = [(0.0, 0.0, h0, h0)]  # centre x, y and half sizes
    h = h0
    for _ in range(rings):
        tiles += [(0.0, 2.0 * h, 3.0 * h, h), (0.0, -2.0 * h, 3.0 * h, h), (-2.0 * h, 0.0, h, h), (2.0 * h, 0.0, h, h)]
        h *= 3.0
    for x, y, hx, hy in tiles:
        tw = np.eye(4)
        tw[:3, 0] = hx * grow * t1
        tw[:3, 1] = hy * grow * t2
        tw[:3, 2] = n
        tw[:3, 3] = centre + x * t1 + y * t2
        out.append(tw)
    return out


def _plane_misses(scene: Scene, m: np.ndarray, half: float, far: float, chunk: int = 1 << 20) -> int:
    """Pixel-centre rays that meet the infinite plane outside the exported tiles or past far_clip."""
    cam = scene.camera
    nc, nr = cam.resolution
    eye = np.asarray(cam.eye, float)
    centre, t1, t2, n = _plane_frame(m, eye)
    count = 0
    total = nc * nr
    for start in range(0, total, chunk):
        k = np.arange(start, min(total, start + chunk))
        cols, rows = k % nc + 0.5, k // nc + 0.5
        d = cam.directions(cols.astype(float), rows.astype(float))
        with np.errstate(divide="ignore", invalid="ignore"):
            t = float(np.dot(centre - eye, n)) / (d @ n)
        ok = np.isfinite(t) & (t > 0)
        p = eye + np.where(ok, t, 0.0)[:, None] * d - centre
        dist = t * np.linalg.norm(d, axis=1)
        out = ok & ((np.abs(p @ t1) > half) | (np.abs(p @ t2) > half) | (dist > far))
        count += int(out.sum())
    return count


# ---- Export ----------------------------------------------------------------------


def to_dict(scene: Scene, *, shading: str = "full", spp: int = 1, tolerance: float | None = None,
            rel_tolerance: float = DEFAULT_REL_TOLERANCE, max_triangles: int = DEFAULT_MAX_TRIANGLES,
            boolean_store=None) -> MitsubaExport:
    """Export ``scene`` as plain data for ``mi.load_dict``.

    Parameters
    ----------
    scene : Scene
    shading : ``'full'`` or ``'local'``
        ``'local'`` gives every material only its local terms (diffuse and
        Phong; the ambient term comes separately), which is what a ``direct``
        render can reproduce exactly; ``'full'`` adds mirrors (``conductor``)
        and glass (``dielectric``, ``ext_ior`` 1.0).
    spp : int
        Samples per pixel of the stratified, jitter-free sampler (a perfect
        square: k x k pixel-centre grid, like our ``render.samples``).
    tolerance : float, optional
        Target tessellation error in world units; by default
        ``rel_tolerance`` times each primitive's world size.
    max_triangles : int
        Cap per tessellated primitive (the achieved bound is recorded).
    boolean_store : callable, optional
        ``store(key, compute) -> dict of arrays``: where CSG mesh booleans are
        remembered across processes (exporters/mitsuba_boolean.py); the
        reference layer passes its disk cache. The export is the same either way.

    Raises
    ------
    MitsubaUnsupported
        Non-square pixels (Mitsuba's camera cannot express them).
    ReferenceFailed
        A CSG operand that manifold3d cannot use (not a closed oriented mesh).
    """
    if shading not in ("full", "local"):
        raise UsageError(f"shading must be 'full' or 'local', got {shading!r}")
    k = math.isqrt(int(spp))
    if k * k != spp or spp < 1:
        raise UsageError(f"spp must be a perfect square (k x k pixel grid), got {spp}")
    centre, radius, scale, largest = _scene_extent(scene)
    mismatches: list[str] = []
    if largest > 100.0 * scale:
        mismatches.append(f"coordinates: the scene sits {largest:g} from the world origin but spans {scale:g}; "
                          f"Mitsuba works in float32, so expect errors near {largest * 6e-8:.2g} (absolute), "
                          f"{largest * 6e-8 / scale:.2g} relative to the scene")
    sd: dict = {"type": "scene", "sensor": _sensor(scene, scale, spp)}
    if shading == "local":
        sd["integrator"] = {"type": "direct", "emitter_samples": 1, "bsdf_samples": 0}
    else:
        sd["integrator"] = {"type": "path", "max_depth": int(scene.render.max_depth) + 1,
                            "rr_depth": int(scene.render.max_depth) + 100}
        mismatches.append("integrator: Mitsuba's path tracer also adds diffuse interreflection and cannot light "
                          "through glass; only mirror chains over diffuse surfaces match our Whitted tree")
    exp = MitsubaExport(scene_dict=sd, mismatches=mismatches, tessellation_error={}, shape_ids={},
                        ambient_light=tuple(float(x) for x in scene.render.ambient_light),
                        background=tuple(float(x) for x in scene.render.background), shading=shading,
                        adc_bailout=float(getattr(scene.render, "adc_bailout", 1 / 255)),
                        max_depth=int(scene.render.max_depth))
    far = FAR_CLIP_FACTOR * scale
    half = 3.0 ** PLANE_RINGS * scale
    exp.camera = {"near_clip": NEAR_CLIP_FACTOR * scale, "far_clip": far, "scale": scale, "plane_half_size": half}
    if scene.render.transparent_shadows and any(l.material is not None and l.material.transmit > 0
                                                for l in scene.leaves()):
        mismatches.append("render.transparent_shadows: Mitsuba's shadow rays are blocked by any surface, so lights "
                          "behind transmissive objects are fully shadowed")
    if len(scene.lights) > 1:
        mismatches.append("lights: with the jitter-free sampler Mitsuba's direct integrator picks one light per "
                          "sample; render one light at a time and sum (reference.mitsuba.render_direct does)")
        exp.direct_light_notes.append(mismatches[-1])
    materials = [l.material for l in scene.leaves() if l.material is not None]
    exp.radiance_scale = _radiance_scale(materials, shading)
    ctx = _Ctx(scene, exp, centre, radius, tolerance, rel_tolerance, max_triangles, half, far)
    ctx.store = boolean_store
    for i, obj in enumerate(scene.objects):
        ctx.export_object(i, obj)
    exp.ambient_scale = max([1.0] + [max(a) for a in exp.ambient_albedo.values()])
    for j, light in enumerate(scene.lights):
        key = f"light{j:03d}"
        sd[key] = {"type": "point", "position": [float(x) for x in light.position],
                   "intensity": _rgb([math.pi * exp.radiance_scale * c for c in light.color])}
        exp.lights.append(LightInfo(key, j, tuple(light.position), tuple(light.color), light.falloff))  # type: ignore[arg-type]  # 3 each
        if light.falloff != "inverse_square":
            mismatches.append(f"lights[{j}]: falloff {light.falloff!r}; Mitsuba's point light always falls off as "
                              "1/d**2 (render_direct undoes it per pixel at 1 spp from the hit position)")
            exp.direct_light_notes.append(mismatches[-1])
    return exp


class _Ctx:
    def __init__(self, scene, exp, centre, radius, tolerance, rel_tolerance, max_triangles, half, far):
        self.scene = scene
        self.exp = exp
        self.centre = centre
        self.radius = radius
        self.tolerance = tolerance
        self.rel = rel_tolerance
        self.max_tri = max_triangles
        self.half = half
        self.far = far
        self.plane_h0 = half / 3.0 ** PLANE_RINGS
        self.store = None  # CSG booleans across processes (to_dict's boolean_store)

    @property
    def sd(self) -> dict:
        return self.exp.scene_dict

    def where(self, node: Node) -> str:
        return node.path or "object"

    def add(self, key: str, entry: dict, index: int) -> None:
        self.sd[key] = entry
        self.exp.shape_ids[key] = index
        if "bsdf" in entry:  # tiles and caps share the material of the leaf exported just before them
            self.exp.shape_materials[key] = self._last_material


    def material(self, leaf: Node, key: str) -> dict:
        mat = leaf.material
        assert mat is not None
        self.exp.ambient_albedo[key] = _ambient(mat)
        self._last_material = _material_record(mat, leaf)
        return _bsdf(mat, self.exp.shading, self.where(leaf), self.exp.mismatches, self.exp.radiance_scale,
                     self.exp.direct_light_notes)

    def delta_for(self, leaf: Node) -> float:
        a = _lin(leaf.world_from_object)
        smax = _sigma_max(a)
        if self.tolerance is not None:
            return self.tolerance / smax
        # Finer under anisotropic transforms: the shading-normal error grows with the condition number.
        return self.rel * _primitive_size(leaf) / _cond(a)

    def export_object(self, i: int, obj: Node) -> None:
        base = f"obj{i:04d}"
        if obj.is_csg:
            self.export_csg(i, obj, base)
            return
        self.exp.tessellation_error[i] = self.export_leaf(i, obj, base)

    def export_leaf(self, i: int, obj: Node, base: str) -> float:
        """One primitive under shape key ``base`` (tiles and caps get suffixes); returns its error bound."""
        m = np.asarray(obj.world_from_object, float)
        a = _lin(m)
        det = np.linalg.det(a)
        flip = np.diag([-1.0, 1.0, 1.0, 1.0]) if det < 0 else np.eye(4)
        shape = obj.shape
        if shape == "sphere" and _is_similarity(a):
            c = math.sqrt(np.trace(a.T @ a) / 3.0)
            self.add(base, {"type": "sphere", "center": [float(x) for x in m[:3, 3]], "radius": c,
                            "bsdf": self.material(obj, base)}, i)
        elif shape == "cube":
            self.add(base, {"type": "cube", "to_world": _mat_list(m @ flip), "bsdf": self.material(obj, base)}, i)
        elif shape == "tapered_cylinder" and float(obj.params["s"]) == 1.0 and _keeps_circular(a):
            bsdf = self.material(obj, base)
            self.add(base, {"type": "cylinder", "to_world": _mat_list(m @ flip), "bsdf": bsdf}, i)
            if not obj.params.get("open", False):
                base_disk = m @ flip @ np.diag([1.0, -1.0, -1.0, 1.0])  # normal -z at z = 0
                cap = m @ flip @ np.array([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1], [0, 0, 0, 1]])
                for key, tw in ((f"{base}_base", base_disk), (f"{base}_cap", cap)):
                    self.add(key, {"type": "disk", "to_world": _mat_list(tw), "bsdf": dict(bsdf)}, i)
                    self.exp.ambient_albedo[key] = self.exp.ambient_albedo[base]
        elif shape == "plane":
            eye = np.asarray(self.scene.camera.eye, float)
            tiles = _plane_tiles(m, eye, self.plane_h0, PLANE_RINGS)
            bsdf = self.material(obj, base)
            for j, tw in enumerate(tiles):
                key = base if j == 0 else f"{base}_tile{j:03d}"
                self.add(key, {"type": "rectangle", "to_world": _mat_list(tw), "bsdf": dict(bsdf)}, i)
                self.exp.ambient_albedo[key] = self.exp.ambient_albedo[base]
            missed = _plane_misses(self.scene, m, self.half, self.far)
            if missed:
                self.exp.mismatches.append(
                    f"{self.where(obj)}: {missed} pixel-centre rays meet the plane beyond the rectangles used for it "
                    f"(a square of half-size {self.half:g} around the eye's foot point) or past far_clip "
                    f"{self.far:g}; Mitsuba misses there")
        elif shape == "mesh":
            v = _points(m, np.asarray(obj.params["vertices"], float))
            f = np.asarray(obj.params["faces"], np.int64)
            if det < 0:
                f = f[:, ::-1]
            self.add_mesh(base, MeshData(v, f.astype(np.uint32), None), obj, i)
        else:
            t = tessellate_primitive(obj, delta=self.delta_for(obj), max_triangles=self.max_tri)
            self.add_mesh(base, smooth_mesh(obj, t, flip=det < 0, store=self.store), obj, i)
            return _sigma_max(a) * t.bound
        return 0.0

    def add_mesh(self, key: str, mesh: MeshData, leaf: Node, index: int) -> None:
        self.exp.meshes[key] = mesh
        entry = {"type": "ply", "filename": f"{key}.ply", "face_normals": mesh.normals is None,
                 "bsdf": self.material(leaf, key)}
        self.add(key, entry, index)

    # -- CSG --------------------------------------------------------------------

    def export_csg(self, i: int, obj: Node, base: str) -> None:
        from raycheck.tracer.spec import LIMITS

        # Stage 1: a union's operands (nested unions flattened) fall into groups whose bounding
        # boxes overlap; disjoint groups need no boolean: each is exported on its own (a lone
        # primitive keeps its analytic Mitsuba shape), only groups of several go through manifold3d.
        groups = _overlap_groups(_union_operands(obj)) if obj.shape == "union" else [[obj]]
        if not _bounded(obj):
            self.exp.mismatches.append(
                f"{self.where(obj)}: CSG with an unbounded half-space (plane) is clipped to a box around the "
                "scene's bounded geometry; the box's faces are visible where the true solid extends to infinity")
        lone = [g[0] for g in groups if len(g) == 1 and not g[0].is_csg]
        booleans = [g for g in groups if not (len(g) == 1 and not g[0].is_csg)]
        # Stage 2: tessellate by the error bound. A group's bound is the largest of its leaves', so
        # no leaf of it is tessellated finer than that in world units (fewer triangles, same bound).
        targets = [max(_sigma_max(_lin(leaf.world_from_object)) * self.delta_for(leaf)
                       for op in g for leaf in op.leaves()) for g in booleans]
        # Stage 3: bound the booleans' memory (about 0.7 kB per input triangle, all groups of the
        # object together) before they run: past the limit the tessellation is coarsened to fit (the
        # larger bound is recorded, and the gates follow it); what cannot fit is a clear error.
        limit = int(LIMITS["mitsuba_csg_triangles"])
        scale, tess, count = 1.0, {}, 0
        for _ in range(6):
            tess = {id(leaf): self.tessellate(leaf, scale, target)
                    for g, target in zip(booleans, targets, strict=True) for op in g for leaf in op.leaves()}
            count = sum(len(t.faces) for t in tess.values())
            if count <= limit:
                break
            scale *= 1.1 * count / limit
        else:
            raise ReferenceFailed(
                f"{self.scene.source}: {self.where(obj)}: the Mitsuba export of this CSG object needs {count:,} "
                f"triangles of mesh booleans, more than LIMITS['mitsuba_csg_triangles'] = {limit:,} even at a "
                "coarser tessellation; split it into disjoint parts or simplify its meshes")
        if scale > 1.0:
            self.exp.mismatches.append(
                f"{self.where(obj)}: tessellated {scale:.3g} times coarser than the default tolerance to keep its "
                f"mesh booleans within LIMITS['mitsuba_csg_triangles'] = {limit:,} triangles (error bound recorded)")
        bound, empty = 0.0, True
        for leaf in lone:
            bound = max(bound, self.export_leaf(i, leaf, f"{base}_{leaf.leaf_index:04d}"))
            empty = False
        for group in booleans:
            b, had = self.export_boolean(i, obj, group, base=base, tess=tess)
            bound, empty = max(bound, b), empty and not had
        if empty:
            self.exp.mismatches.append(f"{self.where(obj)}: the CSG result is empty; nothing exported")
        self.exp.tessellation_error[i] = bound

    def tessellate(self, leaf: Node, scale: float, target: float) -> _Tess:
        """A CSG leaf's object-space mesh: sag ``scale`` times the larger of its own target and ``target`` (world)."""
        m = np.asarray(leaf.world_from_object, float)
        a = _lin(m)
        box = None
        if leaf.shape == "plane":
            # Half-space y < 0 clipped to a box that contains every bounded leaf.
            a_inv = np.linalg.inv(a)
            q = a_inv @ (self.centre - m[:3, 3])
            box = 2.0 * (float(np.max(np.abs(q))) + _sigma_max(a_inv) * self.radius) + 1.0
        delta = scale * max(self.delta_for(leaf), target / _sigma_max(a))
        return tessellate_primitive(leaf, delta=delta, max_triangles=self.max_tri, halfspace_box=box)

    def export_boolean(self, i: int, obj: Node, operands: list[Node], *, base: str,
                       tess: dict) -> tuple[float, bool]:
        """The union of ``operands`` (CSG subtrees of ``obj``) through manifold3d: (error bound, non-empty).

        ``tess`` maps ``id(leaf)`` to the leaf's tessellation (object space). The
        booleans themselves are remembered by content (exporters/mitsuba_boolean.py).
        """
        res = boolean_mesh(operands, tess, where=f"{self.scene.source}: {obj.path}", store=self.store)
        verts, tris, tri_leaf = res.verts, res.tris, res.tri_leaf
        if len(tris) == 0:
            return 0.0, False
        used = sorted(set(int(x) for x in np.unique(tri_leaf)))
        bound = max((res.leaf_bounds[k][0] for k in used), default=0.0)
        ndev = max((res.leaf_bounds[k][1] for k in used), default=0.0)
        if bound > 0.0:
            bound *= _seam_factor(verts, tris, tri_leaf, ndev)
        for k in used:
            leaf = res.leaves[k]
            self.add_mesh(f"{base}_{leaf.leaf_index:04d}", res.parts[k], leaf, i)
        return bound, True


# ---- XML (the writers live in mitsuba_xml) ---------------------------------------


def to_xml(scene: Scene | MitsubaExport, **options) -> tuple[str, dict[str, bytes]]:
    """Mitsuba 3 XML of the scene, and the PLY files it names (file name -> bytes).

    Only numbers and identifiers we generate reach the XML (no scene text).
    ``classicphong`` is raycheck's Python plugin: call
    ``reference._mitsuba_worker.register_plugins()`` after ``mi.set_variant``
    before loading the file.
    """
    exp = scene if isinstance(scene, MitsubaExport) else to_dict(scene, **options)
    lines = ['<?xml version="1.0" encoding="utf-8"?>',
             "<!-- Written by raycheck (exporters/mitsuba.py). Mismatches with raycheck's own rendering: -->"]
    for mm in exp.mismatches:
        lines.append("<!-- - " + _comment_safe(mm) + " -->")
    lines.append('<scene version="3.0.0">')
    for key, value in exp.scene_dict.items():
        if key == "type":
            continue
        lines += _xml_object(value, "    ", key)
    lines.append("</scene>")
    files = {f"{key}.ply": ply_bytes(mesh) for key, mesh in exp.meshes.items()}
    return "\n".join(lines) + "\n", files


