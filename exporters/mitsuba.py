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
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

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
DEFAULT_MAX_TRIANGLES = 400_000  # per tessellated primitive
NEAR_CLIP_FACTOR = 1e-5  # near_clip = factor * S
FAR_CLIP_FACTOR = 1e5  # far_clip = factor * S
PLANE_RINGS = 10  # rings of rectangles around the centre tile of half-size S: 3**10 S in all


class MitsubaUnsupported(UsageError):
    """The scene uses something Mitsuba cannot express at all (e.g. non-square pixels)."""


@dataclass
class MeshData:
    """A triangle mesh in world coordinates (float64), written as PLY by the runner."""

    vertices: np.ndarray  # (n, 3) float64
    faces: np.ndarray  # (k, 3) uint32, counter-clockwise seen from outside
    normals: np.ndarray | None = None  # (n, 3) shading normals, or None for flat shading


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

    @property
    def emitter_keys(self) -> list[str]:
        return [l.key for l in self.lights]


# ---- Small linear-algebra helpers ------------------------------------------------


def _lin(m: np.ndarray) -> np.ndarray:
    return np.asarray(m, float)[:3, :3]


def _sigma_max(a: np.ndarray) -> float:
    return float(np.linalg.svd(a, compute_uv=False)[0])


def _cond(a: np.ndarray) -> float:
    sv = np.linalg.svd(a, compute_uv=False)
    return float(sv[0] / sv[-1])


def _is_similarity(a: np.ndarray, rtol: float = 1e-12) -> bool:
    g = a.T @ a
    c2 = np.trace(g) / 3.0
    return bool(np.max(np.abs(g - c2 * np.eye(3))) <= rtol * c2 * 10)


def _keeps_circular(a: np.ndarray, rtol: float = 1e-12) -> bool:
    """True when A maps the unit-circle cross sections of z-cylinders to circles perpendicular to A e_z."""
    g = a.T @ a
    scale = np.max(np.abs(g))
    off = max(abs(g[0, 1]), abs(g[0, 2]), abs(g[1, 2]))
    return bool(off <= rtol * scale * 10 and abs(g[0, 0] - g[1, 1]) <= rtol * scale * 10)


def _mat_list(m: np.ndarray) -> list[list[float]]:
    return [[float(x) for x in row] for row in np.asarray(m, float)]


def _points(m: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ _lin(m).T + np.asarray(m, float)[:3, 3]


def _rgb(c) -> dict:
    return {"type": "rgb", "value": [float(x) for x in c]}


# ---- Tessellation (object space) -------------------------------------------------


@dataclass
class _Tess:
    vertices: np.ndarray  # object space (n, 3)
    faces: np.ndarray  # (k, 3) int64, outward CCW
    bound: float  # two-sided Hausdorff bound in object space
    normal_dev: float  # max angle between facet normals and true normals (object space), radians


def _orient_closed(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    vol = np.einsum("ij,ij->i", a, np.cross(b, c)).sum()
    return f[:, ::-1].copy() if vol < 0 else f


def _sphere_tess(delta: float, max_tri: int) -> _Tess:
    # UV sphere; the chord sag of a triangle with vertices on the unit sphere
    # is 1 - sqrt(1 - R_c**2), R_c its circumradius (exact two-sided bound).
    n_lat = max(4, math.ceil(math.pi / (2.0 * math.sqrt(max(delta, 1e-300)))))
    while 4 * n_lat * n_lat > max_tri and n_lat > 4:
        n_lat -= 1
    n_lon = 2 * n_lat
    theta = np.pi * np.arange(1, n_lat) / n_lat
    phi = 2 * np.pi * np.arange(n_lon) / n_lon
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    ring = np.stack([st * np.cos(phi), np.broadcast_to(ct, (n_lat - 1, n_lon)), st * np.sin(phi)], -1)
    v = np.concatenate([[[0.0, 1.0, 0.0]], ring.reshape(-1, 3), [[0.0, -1.0, 0.0]]])
    south = len(v) - 1
    idx = 1 + np.arange((n_lat - 1) * n_lon).reshape(n_lat - 1, n_lon)
    nxt = np.roll(idx, -1, axis=1)
    faces = [np.stack([np.zeros(n_lon, int), nxt[0], idx[0]], -1)]
    a, b, c, d = idx[:-1], nxt[:-1], nxt[1:], idx[1:]
    faces.append(np.stack([a, b, c], -1).reshape(-1, 3))
    faces.append(np.stack([a, c, d], -1).reshape(-1, 3))
    faces.append(np.stack([np.full(n_lon, south), idx[-1], nxt[-1]], -1))
    f = _orient_closed(v, np.concatenate(faces))
    rc = _circumradius(v, f)
    bound = float(np.max(1.0 - np.sqrt(np.clip(1.0 - rc * rc, 0.0, 1.0))))
    ndev = float(np.max(np.arctan2(rc, np.sqrt(np.clip(1.0 - rc * rc, 1e-300, 1.0)))))
    return _Tess(v, f, bound, ndev)


def _circumradius(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    a = np.linalg.norm(v[f[:, 1]] - v[f[:, 2]], axis=1)
    b = np.linalg.norm(v[f[:, 2]] - v[f[:, 0]], axis=1)
    c = np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1)
    area2 = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    return a * b * c / (2.0 * np.maximum(area2, 1e-300))


def _frustum_tess(s: float, open_: bool, delta: float, max_tri: int) -> _Tess:
    # Radius 1 at z = 0, s at z = 1. Side quads are planar trapezoids between
    # chords of consecutive rings, so every horizontal slice of the mesh is a
    # polygon inscribed in the true circle: the sag r (1 - cos(dtheta/2)) bounds
    # the distance both ways; the caps are inscribed polygons, same bound.
    # A tapered side gets several rings: Mitsuba interpolates vertex normals
    # barycentrically, which on a trapezoid of rims r_a != r_b misplaces the
    # azimuth by about dtheta/2 (r_a - r_b)/(r_a + r_b).
    rmax = max(1.0, s)
    ratio = min(max(delta / rmax, 1e-300), 1.0)
    n = max(8, math.ceil(math.pi / math.acos(max(1.0 - ratio, -1.0))))
    n = min(n, max(8, max_tri // 4))
    dth = 2 * np.pi / n
    k = 1
    if s != 1.0:
        k = max(1, min(64, math.ceil(abs(1.0 - s) / ((1.0 + s) / 2.0 * dth / 4.0))))
        k = max(1, min(k, max_tri // (2 * n) - 1))
    ang = dth * np.arange(n)
    ring = np.stack([np.cos(ang), np.sin(ang), np.zeros(n)], -1)
    zs = np.arange(k + 1) / k
    verts = []
    faces = []
    i0 = np.arange(n)
    i1 = np.roll(i0, -1)
    n_rings = k + 1 if s > 0 else k  # the cone's last ring is its apex
    for j in range(n_rings):
        r = 1.0 + (s - 1.0) * zs[j]
        verts.append(ring * [r, r, 1.0] + [0.0, 0.0, zs[j]])
    nv = n * n_rings
    for j in range(n_rings - 1):
        a0, a1, b0, b1 = i0 + j * n, i1 + j * n, i0 + (j + 1) * n, i1 + (j + 1) * n
        faces += [np.stack([a0, a1, b1], -1), np.stack([a0, b1, b0], -1)]
    if s == 0.0:
        verts.append([[0.0, 0.0, 1.0]])
        top = n * (k - 1)
        faces.append(np.stack([i0 + top, i1 + top, np.full(n, nv)], -1))
        nv += 1
    if not open_:
        verts.append([[0.0, 0.0, 0.0]])
        faces.append(np.stack([np.full(n, nv), i1, i0], -1))
        nv += 1
        if s > 0:
            verts.append([[0.0, 0.0, 1.0]])
            top = n * k
            faces.append(np.stack([np.full(n, nv), i0 + top, i1 + top], -1))
            nv += 1
    v = np.concatenate([np.asarray(x, float) for x in verts])
    f = np.concatenate(faces)
    # Orientation: the first side face's normal must point away from the axis.
    a, b, c = v[f[0]]
    nrm = np.cross(b - a, c - a)
    mid = (a + b + c) / 3.0
    if nrm[0] * mid[0] + nrm[1] * mid[1] < 0:
        f = f[:, ::-1].copy()
    bound = rmax * (1.0 - math.cos(dth / 2))
    return _Tess(v, f, bound, dth / 2)


def _torus_tess(major: float, minor: float, delta: float, max_tri: int) -> _Tess:
    # S(theta, phi) = ((R + r cos phi) cos theta, r sin phi, (R + r cos phi) sin theta).
    # In arc-length parameters a = (R+r) theta, b = r phi, |D2 S[h, h]| <= m for
    # |h| = 1 with m the largest eigenvalue of [[1/(R+r), 1/(R+r)], [1/(R+r), 1/r]];
    # Waldron's bound for linear interpolation on a triangle: m/2 * rho**2,
    # rho the radius of its smallest enclosing disc (half the hypotenuse).
    big = major + minor
    hm = np.array([[1 / big, 1 / big], [1 / big, 1 / minor]])
    m = float(np.max(np.linalg.eigvalsh(hm)))
    step = 2.0 * math.sqrt(max(delta, 1e-300) / m)
    n_t = max(8, math.ceil(2 * math.pi * big / step))
    n_p = max(6, math.ceil(2 * math.pi * minor / step))
    while 2 * n_t * n_p > max_tri and (n_t > 8 or n_p > 6):
        n_t, n_p = max(8, int(n_t * 0.9)), max(6, int(n_p * 0.9))
    th = 2 * np.pi * np.arange(n_t) / n_t
    ph = 2 * np.pi * np.arange(n_p) / n_p
    T, P = np.meshgrid(th, ph, indexing="ij")
    rr = major + minor * np.cos(P)
    v = np.stack([rr * np.cos(T), minor * np.sin(P), rr * np.sin(T)], -1).reshape(-1, 3)
    idx = np.arange(n_t * n_p).reshape(n_t, n_p)
    a = idx
    b = np.roll(idx, -1, axis=0)
    c = np.roll(b, -1, axis=1)
    d = np.roll(idx, -1, axis=1)
    f = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    f = _orient_closed(v, f)
    da = big * 2 * np.pi / n_t
    db = minor * 2 * np.pi / n_p
    rho = math.hypot(da, db) / 2
    bound = 0.5 * m * rho * rho
    ndev = math.atan(m * 2 * rho)  # first-order facet normal error
    return _Tess(v, f, bound, ndev)


_CUBE_V = np.array([[x, y, z] for x in (-1.0, 1.0) for y in (-1.0, 1.0) for z in (-1.0, 1.0)])
_CUBE_F = np.array([
    [0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5],  # x = -1, x = +1
    [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6],  # y = -1, y = +1
    [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3],  # z = -1, z = +1
])


def tessellate_primitive(node: Node, *, delta: float, max_triangles: int = DEFAULT_MAX_TRIANGLES,
                         halfspace_box: float | None = None) -> _Tess:
    """Object-space mesh of a primitive leaf with target sag ``delta`` (object units).

    The returned ``bound`` is what was achieved (it exceeds ``delta`` only when
    ``max_triangles`` capped the resolution).
    """
    shape = node.shape
    if shape == "sphere":
        return _sphere_tess(delta, max_triangles)
    if shape == "tapered_cylinder":
        return _frustum_tess(float(node.params["s"]), bool(node.params.get("open", False)), delta, max_triangles)
    if shape == "torus":
        return _torus_tess(float(node.params["major_radius"]), float(node.params["minor_radius"]), delta,
                           max_triangles)
    if shape == "cube":
        return _Tess(_CUBE_V.copy(), _orient_closed(_CUBE_V, _CUBE_F.copy()), 0.0, 0.0)
    if shape == "plane":
        b = float(halfspace_box if halfspace_box is not None else 1e4)
        v = _CUBE_V * [b, b / 2, b] + [0.0, -b / 2, 0.0]  # [-B, B] x [-B, 0] x [-B, B]
        return _Tess(v, _orient_closed(v, _CUBE_F.copy()), 0.0, 0.0)
    if shape == "mesh":
        v = np.asarray(node.params["vertices"], float)
        return _Tess(v, np.asarray(node.params["faces"], np.int64), 0.0, 0.0)
    raise ValueError(f"not a primitive: {shape}")


def _primitive_size(node: Node) -> float:
    if node.shape == "tapered_cylinder":
        return max(1.0, float(node.params["s"]))
    if node.shape == "torus":
        return float(node.params["major_radius"]) + float(node.params["minor_radius"])
    return 1.0


# ---- Analytic shading normals (object space) ------------------------------------


def _object_normals(node: Node, p: np.ndarray, face_n: np.ndarray, face_c: np.ndarray) -> np.ndarray:
    """Outward object-space normals of ``node`` at points ``p`` near its surface.

    ``face_n`` and ``face_c`` (object-space facet normals and centroids of the
    triangles the points belong to) decide between the parts of piecewise
    surfaces (caps vs side) and the azimuth at a cone's apex.
    """
    shape = node.shape
    if shape == "sphere":
        return p
    if shape == "torus":
        R = float(node.params["major_radius"])
        rxz = np.maximum(np.hypot(p[:, 0], p[:, 2]), 1e-300)
        core = np.stack([R * p[:, 0] / rxz, np.zeros(len(p)), R * p[:, 2] / rxz], -1)
        return p - core
    if shape == "tapered_cylinder":
        s = float(node.params["s"])
        xy = np.where((np.hypot(p[:, 0], p[:, 1]) < 1e-9)[:, None], face_c[:, :2], p[:, :2])  # apex: the facet's azimuth
        r = np.maximum(np.hypot(xy[:, 0], xy[:, 1]), 1e-300)
        side = np.stack([xy[:, 0] / r, xy[:, 1] / r, np.full(len(p), 1.0 - s)], -1)
        fz = face_n[:, 2] / np.maximum(np.linalg.norm(face_n, axis=1), 1e-300)
        cap = np.abs(fz) > 1.0 - 1e-9
        out = side.copy()
        out[cap] = np.stack([np.zeros(cap.sum()), np.zeros(cap.sum()), np.sign(fz[cap])], -1)
        return out
    return face_n  # cube, plane box, mesh: flat


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-300)


def _leaf_submesh(leaf: Node, world_v: np.ndarray, faces: np.ndarray, smooth: bool) -> MeshData:
    """Per-corner mesh of one leaf's triangles with analytic shading normals."""
    tri = world_v[faces]  # (k, 3, 3)
    fn_world = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    if not smooth:
        used, inv = np.unique(faces.ravel(), return_inverse=True)
        return MeshData(world_v[used], inv.reshape(-1, 3).astype(np.uint32), None)
    m = np.asarray(leaf.world_from_object, float)
    a = _lin(m)
    a_inv = np.linalg.inv(a)
    p_obj = (tri.reshape(-1, 3) - m[:3, 3]) @ a_inv.T
    fn_obj = np.repeat(fn_world @ a, 3, axis=0)  # normals transform by A^T from world to object
    c_obj = np.repeat(p_obj.reshape(-1, 3, 3).mean(axis=1), 3, axis=0)
    n_obj = _object_normals(leaf, p_obj, fn_obj, c_obj)
    n_world = _unit(n_obj @ a_inv)  # A^-T n
    # Faces of subtracted operands are reversed by the boolean: follow the facet.
    sign = np.sign(np.einsum("ij,ij->i", n_world, np.repeat(fn_world, 3, axis=0)))
    sign[sign == 0] = 1.0
    n_world = n_world * sign[:, None]
    k = len(faces)
    return MeshData(tri.reshape(-1, 3).copy(), np.arange(3 * k, dtype=np.uint32).reshape(k, 3), n_world)


# ---- Materials -------------------------------------------------------------------


def _rho(mat: Material) -> list[float]:
    return [mat.diffuse * (1.0 - mat.transmit) * c for c in mat.color]


def _local_bsdf(mat: Material, factor: float) -> dict:
    """Diffuse (+ Phong) part; ``factor`` divides it (Mitsuba's RGB reflectances must lie in [0, 1])."""
    rho = [x / factor for x in _rho(mat)]
    if mat.specular > 0.0:
        return {"type": "classicphong", "reflectance": _rgb(rho), "specular": float(mat.specular / factor),
                "exponent": float(mat.shininess)}
    return {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": _rgb(rho)}}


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


def _bsdf(mat: Material, shading: str, where: str, mismatches: list[str], factor: float) -> dict:
    if shading == "local":
        if mat.reflect > 0.0:
            mismatches.append(f"{where}: reflect {mat.reflect:g} not rendered (local shading export: ambient, "
                              "diffuse and Phong terms only)")
        if mat.transmit > 0.0:
            mismatches.append(f"{where}: transmit {mat.transmit:g} not rendered (local shading export: ambient, "
                              "diffuse and Phong terms only, scaled by alpha = 1 - transmit as ours are)")
        return _local_bsdf(mat, factor)
    refl = min(mat.reflect, 1.0)
    if mat.reflect > 1.0:
        mismatches.append(f"{where}: reflect {mat.reflect:g} clamped to 1 (Mitsuba reflectances lie in [0, 1])")
    delta = None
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


def _bounded(node: Node) -> bool:
    if not node.is_csg:
        return node.shape != "plane"
    if node.shape == "union":
        return all(_bounded(c) for c in node.children)
    if node.shape == "intersection":
        return any(_bounded(c) for c in node.children)
    return _bounded(node.children[0])


def _leaf_box(leaf: Node) -> tuple[np.ndarray, np.ndarray] | None:
    m = np.asarray(leaf.world_from_object, float)
    if leaf.shape == "plane":
        return None
    if leaf.shape == "mesh":
        p = _points(m, np.asarray(leaf.params["vertices"], float))
        return p.min(0), p.max(0)
    if leaf.shape == "tapered_cylinder":
        r = max(1.0, float(leaf.params["s"]))
        lo, hi = np.array([-r, -r, 0.0]), np.array([r, r, 1.0])
    elif leaf.shape == "torus":
        R, r = float(leaf.params["major_radius"]), float(leaf.params["minor_radius"])
        lo, hi = np.array([-R - r, -r, -R - r]), np.array([R + r, r, R + r])
    else:
        lo, hi = -np.ones(3), np.ones(3)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    p = _points(m, corners)
    return p.min(0), p.max(0)


def _scene_extent(scene: Scene) -> tuple[np.ndarray, float, float, float]:
    """Ball (centre, radius) around the bounded leaves, lights and eye; the scale S; the largest coordinate.

    S is the scene's size seen from the eye (the farthest bounded corner or
    light), so that clip distances and plane tiles do not depend on where the
    scene sits in world coordinates.
    """
    eye = np.asarray(scene.camera.eye, float)
    boxes = [b for b in (_leaf_box(l) for l in scene.leaves()) if b is not None]
    pts = [eye[None]] + [np.stack(b) for b in boxes] + [np.asarray(l.position, float)[None] for l in scene.lights]
    pts = np.concatenate(pts)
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
            rel_tolerance: float = DEFAULT_REL_TOLERANCE, max_triangles: int = DEFAULT_MAX_TRIANGLES) -> MitsubaExport:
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
    materials = [l.material for l in scene.leaves() if l.material is not None]
    exp.radiance_scale = _radiance_scale(materials, shading)
    ctx = _Ctx(scene, exp, centre, radius, tolerance, rel_tolerance, max_triangles, half, far)
    for i, obj in enumerate(scene.objects):
        ctx.export_object(i, obj)
    exp.ambient_scale = max([1.0] + [max(a) for a in exp.ambient_albedo.values()])
    for j, light in enumerate(scene.lights):
        key = f"light{j:03d}"
        sd[key] = {"type": "point", "position": [float(x) for x in light.position],
                   "intensity": _rgb([math.pi * exp.radiance_scale * c for c in light.color])}
        exp.lights.append(LightInfo(key, j, tuple(light.position), tuple(light.color), light.falloff))
        if light.falloff != "inverse_square":
            mismatches.append(f"lights[{j}]: falloff {light.falloff!r}; Mitsuba's point light always falls off as "
                              "1/d**2 (render_direct undoes it per pixel at 1 spp from the hit position)")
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

    @property
    def sd(self) -> dict:
        return self.exp.scene_dict

    def where(self, node: Node) -> str:
        return node.path or "object"

    def add(self, key: str, entry: dict, index: int) -> None:
        self.sd[key] = entry
        self.exp.shape_ids[key] = index

    def material(self, leaf: Node, key: str) -> dict:
        mat = leaf.material
        assert mat is not None
        self.exp.ambient_albedo[key] = _ambient(mat)
        return _bsdf(mat, self.exp.shading, self.where(leaf), self.exp.mismatches, self.exp.radiance_scale)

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
        m = np.asarray(obj.world_from_object, float)
        a = _lin(m)
        det = np.linalg.det(a)
        flip = np.diag([-1.0, 1.0, 1.0, 1.0]) if det < 0 else np.eye(4)
        shape = obj.shape
        if shape == "sphere" and _is_similarity(a):
            c = math.sqrt(np.trace(a.T @ a) / 3.0)
            self.add(base, {"type": "sphere", "center": [float(x) for x in m[:3, 3]], "radius": c,
                            "bsdf": self.material(obj, base)}, i)
            self.exp.tessellation_error[i] = 0.0
        elif shape == "cube":
            self.add(base, {"type": "cube", "to_world": _mat_list(m @ flip), "bsdf": self.material(obj, base)}, i)
            self.exp.tessellation_error[i] = 0.0
        elif shape == "tapered_cylinder" and float(obj.params["s"]) == 1.0 and _keeps_circular(a):
            bsdf = self.material(obj, base)
            self.add(base, {"type": "cylinder", "to_world": _mat_list(m @ flip), "bsdf": bsdf}, i)
            if not obj.params.get("open", False):
                base_disk = m @ flip @ np.diag([1.0, -1.0, -1.0, 1.0])  # normal -z at z = 0
                cap = m @ flip @ np.array([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 1], [0, 0, 0, 1]])
                for key, tw in ((f"{base}_base", base_disk), (f"{base}_cap", cap)):
                    self.add(key, {"type": "disk", "to_world": _mat_list(tw), "bsdf": dict(bsdf)}, i)
                    self.exp.ambient_albedo[key] = self.exp.ambient_albedo[base]
            self.exp.tessellation_error[i] = 0.0
        elif shape == "plane":
            eye = np.asarray(self.scene.camera.eye, float)
            tiles = _plane_tiles(m, eye, self.plane_h0, PLANE_RINGS)
            bsdf = self.material(obj, base)
            for j, tw in enumerate(tiles):
                key = base if j == 0 else f"{base}_tile{j:03d}"
                self.add(key, {"type": "rectangle", "to_world": _mat_list(tw), "bsdf": dict(bsdf)}, i)
                self.exp.ambient_albedo[key] = self.exp.ambient_albedo[base]
            self.exp.tessellation_error[i] = 0.0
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
            self.exp.tessellation_error[i] = 0.0
        else:
            t = tessellate_primitive(obj, delta=self.delta_for(obj), max_triangles=self.max_tri)
            v = _points(m, t.vertices)
            f = t.faces[:, ::-1] if det < 0 else t.faces
            self.add_mesh(base, _leaf_submesh(obj, v, f, smooth=True), obj, i)
            self.exp.tessellation_error[i] = _sigma_max(a) * t.bound

    def add_mesh(self, key: str, mesh: MeshData, leaf: Node, index: int) -> None:
        self.exp.meshes[key] = mesh
        entry = {"type": "ply", "filename": f"{key}.ply", "face_normals": mesh.normals is None,
                 "bsdf": self.material(leaf, key)}
        self.add(key, entry, index)

    # -- CSG --------------------------------------------------------------------

    def export_csg(self, i: int, obj: Node, base: str) -> None:
        import manifold3d as mf

        origin: dict[int, Node] = {}
        leaf_bounds: dict[int, tuple[float, float]] = {}

        def build(node: Node):
            if node.is_csg:
                parts = [build(c) for c in node.children]
                out = parts[0]
                for p in parts[1:]:
                    out = out + p if node.shape == "union" else (out ^ p if node.shape == "intersection" else out - p)
                return out
            m = np.asarray(node.world_from_object, float)
            a = _lin(m)
            box = None
            if node.shape == "plane":
                # Half-space y < 0 clipped to a box that contains every bounded leaf.
                a_inv = np.linalg.inv(a)
                q = a_inv @ (self.centre - m[:3, 3])
                box = 2.0 * (float(np.max(np.abs(q))) + _sigma_max(a_inv) * self.radius) + 1.0
            t = tessellate_primitive(node, delta=self.delta_for(node), max_triangles=self.max_tri, halfspace_box=box)
            v = _points(m, t.vertices)
            f = t.faces[:, ::-1] if np.linalg.det(a) < 0 else t.faces
            mesh = mf.Mesh64(vert_properties=np.ascontiguousarray(v, np.float64),
                             tri_verts=np.ascontiguousarray(f, np.uint64))
            man = mf.Manifold(mesh)
            if man.status() != mf.Error.NoError or man.is_empty():
                raise ReferenceFailed(f"{self.scene.source}: {node.path}: manifold3d cannot use this CSG operand "
                                      f"({man.status()}); CSG operands must be closed, consistently oriented meshes")
            man = man.as_original()  # a fresh originalID, reported per triangle run after the booleans
            origin[man.original_id()] = node
            smax, cond = _sigma_max(a), _cond(a)
            leaf_bounds[man.original_id()] = (smax * t.bound, min(math.pi / 2, cond * t.normal_dev))
            return man

        result = build(obj)
        if not _bounded(obj):
            self.exp.mismatches.append(
                f"{self.where(obj)}: CSG with an unbounded half-space (plane) is clipped to a box around the "
                "scene's bounded geometry; the box's faces are visible where the true solid extends to infinity")
        mesh = result.to_mesh64()
        verts = np.asarray(mesh.vert_properties, float)[:, :3]
        tris = np.asarray(mesh.tri_verts, np.int64)
        run_index = np.asarray(mesh.run_index, np.int64) // 3  # offsets into tri_verts, 3 per triangle
        run_ids = np.asarray(mesh.run_original_id, np.int64)
        if len(tris) == 0:
            self.exp.mismatches.append(f"{self.where(obj)}: the CSG result is empty; nothing exported")
            self.exp.tessellation_error[i] = 0.0
            return
        tri_origin = np.empty(len(tris), np.int64)
        for r in range(len(run_ids)):
            tri_origin[run_index[r]:run_index[r + 1]] = run_ids[r]
        bound = 0.0
        used = sorted(set(int(x) for x in np.unique(tri_origin)))
        ndev = 0.0
        for oid in used:
            if oid in leaf_bounds:
                bound = max(bound, leaf_bounds[oid][0])
                ndev = max(ndev, leaf_bounds[oid][1])
        if bound > 0.0:
            bound *= _seam_factor(verts, tris, tri_origin, ndev)
        self.exp.tessellation_error[i] = bound
        for j, oid in enumerate(used):
            leaf = origin.get(oid)
            if leaf is None:
                raise ReferenceFailed(f"{self.scene.source}: {obj.path}: manifold3d returned triangles of an "
                                      "unknown origin")
            sel = tri_origin == oid
            smooth = leaf.shape in ("sphere", "torus", "tapered_cylinder")
            key = f"{base}_{leaf.leaf_index:04d}"
            self.add_mesh(key, _leaf_submesh(leaf, verts, tris[sel], smooth), leaf, i)


def _seam_factor(verts: np.ndarray, tris: np.ndarray, tri_origin: np.ndarray, ndev: float) -> float:
    """1/cos(theta/2), theta the largest normal angle across seams between different leaves (plus slack)."""
    e = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    owner = np.tile(np.arange(len(tris)), 3)
    key = np.sort(e, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, owner = key[order], owner[order]
    same = np.all(key[1:] == key[:-1], axis=1)
    a, b = owner[:-1][same], owner[1:][same]
    seam = tri_origin[a] != tri_origin[b]
    if not np.any(seam):
        return 1.0
    t = verts[tris]
    fn = _unit(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]))
    cosang = np.clip(np.einsum("ij,ij->i", fn[a[seam]], fn[b[seam]]), -1.0, 1.0)
    theta = float(np.max(np.arccos(cosang))) + 2.0 * ndev
    if theta >= math.pi - 1e-9:
        return float("inf")
    return 1.0 / math.cos(theta / 2.0)


# ---- PLY and XML -----------------------------------------------------------------


def ply_bytes(mesh: MeshData) -> bytes:
    """Binary little-endian PLY (float32 positions, optional normals, uint32 faces)."""
    v = np.asarray(mesh.vertices, "<f4")
    f = np.asarray(mesh.faces, "<u4")
    head = ["ply", "format binary_little_endian 1.0", f"element vertex {len(v)}",
            "property float x", "property float y", "property float z"]
    data = v
    if mesh.normals is not None:
        head += ["property float nx", "property float ny", "property float nz"]
        data = np.hstack([v, np.asarray(mesh.normals, "<f4")])
    head += [f"element face {len(f)}", "property list uchar uint vertex_indices", "end_header"]
    rec = np.zeros(len(f), dtype=[("n", "u1"), ("i", "<u4", (3,))])
    rec["n"] = 3
    rec["i"] = f
    return ("\n".join(head) + "\n").encode("ascii") + np.ascontiguousarray(data, "<f4").tobytes() + rec.tobytes()


_TAGS = {
    "perspective": "sensor", "hdrfilm": "film", "box": "rfilter", "stratified": "sampler", "independent": "sampler",
    "direct": "integrator", "path": "integrator", "aov": "integrator",
    "sphere": "shape", "cube": "shape", "cylinder": "shape", "disk": "shape", "rectangle": "shape", "ply": "shape",
    "point": "emitter",
    "diffuse": "bsdf", "twosided": "bsdf", "classicphong": "bsdf", "conductor": "bsdf", "dielectric": "bsdf",
    "blendbsdf": "bsdf",
}


def _num(x: float) -> str:
    return repr(float(x))


def _xml_value(name: str, value, indent: str) -> list[str]:
    if isinstance(value, dict):
        if value.get("type") == "rgb":
            return [f'{indent}<rgb name="{name}" value="{", ".join(_num(c) for c in value["value"])}"/>']
        return _xml_object(value, indent, name)
    if name == "to_world":
        flat = " ".join(_num(x) for row in value for x in row)
        return [f'{indent}<transform name="to_world">', f'{indent}    <matrix value="{flat}"/>', f"{indent}</transform>"]
    if isinstance(value, bool):
        return [f'{indent}<boolean name="{name}" value="{"true" if value else "false"}"/>']
    if isinstance(value, int):
        return [f'{indent}<integer name="{name}" value="{value}"/>']
    if isinstance(value, float):
        return [f'{indent}<float name="{name}" value="{_num(value)}"/>']
    if isinstance(value, (list, tuple)) and len(value) == 3:
        x, y, z = (_num(c) for c in value)
        return [f'{indent}<point name="{name}" x="{x}" y="{y}" z="{z}"/>']
    if isinstance(value, str):
        if not all(c.isalnum() or c in "._-" for c in value):
            raise ValueError(f"refusing to write string {value!r} into XML")
        return [f'{indent}<string name="{name}" value="{value}"/>']
    raise TypeError(f"cannot write {name}={value!r} as Mitsuba XML")


def _xml_object(d: dict, indent: str, key: str | None) -> list[str]:
    typ = d["type"]
    tag = _TAGS[typ]
    attrs = f'type="{typ}"'
    if tag == "shape" and key is not None:
        attrs += f' id="{key}"'
    elif tag == "bsdf" and key not in (None, "bsdf") and not key.startswith("bsdf_"):
        attrs += f' id="{key}"'
    elif tag == "emitter" and key is not None:
        attrs += f' id="{key}"'
    lines = [f"{indent}<{tag} {attrs}>"]
    for k, v in d.items():
        if k == "type":
            continue
        lines += _xml_value(k, v, indent + "    ")
    lines.append(f"{indent}</{tag}>")
    return lines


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


def _comment_safe(text: str) -> str:
    # Mismatch sentences may quote object paths; keep them ASCII and free of "--".
    out = "".join(c if (c.isalnum() or c in " .,:;()[]'*/=+_") else " " for c in text)
    while "--" in out:
        out = out.replace("--", "-")
    return out
