"""Geometry for the Mitsuba exporter: object-space tessellation, shading normals, boxes, CSG grouping.

Split out of :mod:`raycheck.exporters.mitsuba` (which re-exports what it
uses); the module docstring there states the tessellation targets and the
error bounds these functions compute. Everything is pure numpy: no Mitsuba.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from raycheck.tracer.scene import Node

DEFAULT_MAX_TRIANGLES = 400_000  # per tessellated primitive


@dataclass
class MeshData:
    """A triangle mesh in world coordinates (float64), written as PLY by the runner."""

    vertices: np.ndarray  # (n, 3) float64
    faces: np.ndarray  # (k, 3) uint32, counter-clockwise seen from outside
    normals: np.ndarray | None = None  # (n, 3) shading normals, or None for flat shading


# ---- Linear algebra ----------------------------------------------------------------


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


@functools.lru_cache(maxsize=64)
def _cached_tess(key: tuple) -> _Tess:
    # Object-space tessellations depend only on the shape's parameters and the target: a union of
    # many equal spheres tessellates once. The arrays are shared, so callers never write to them.
    kind, *args = key
    makers: dict[str, Callable[..., _Tess]] = {"sphere": _sphere_tess, "tapered_cylinder": _frustum_tess,
                                              "torus": _torus_tess}
    t = makers[kind](*args)
    for x in (t.vertices, t.faces):
        x.flags.writeable = False
    return t


def tessellate_primitive(node: Node, *, delta: float, max_triangles: int = DEFAULT_MAX_TRIANGLES,
                         halfspace_box: float | None = None) -> _Tess:
    """Object-space mesh of a primitive leaf with target sag ``delta`` (object units).

    The returned ``bound`` is what was achieved (it exceeds ``delta`` only when
    ``max_triangles`` capped the resolution).
    """
    shape = node.shape
    if shape == "sphere":
        return _cached_tess(("sphere", float(delta), int(max_triangles)))
    if shape == "tapered_cylinder":
        return _cached_tess(("tapered_cylinder", float(node.params["s"]), bool(node.params.get("open", False)),
                             float(delta), int(max_triangles)))
    if shape == "torus":
        return _cached_tess(("torus", float(node.params["major_radius"]), float(node.params["minor_radius"]),
                             float(delta), int(max_triangles)))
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
        # At the apex: the facet's azimuth.
        xy = np.where((np.hypot(p[:, 0], p[:, 1]) < 1e-9)[:, None], face_c[:, :2], p[:, :2])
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


def _union_operands(node: Node) -> list[Node]:
    """The operands of a union with nested unions flattened (their children are already in world space)."""
    if node.is_csg and node.shape == "union":
        return [x for c in node.children for x in _union_operands(c)]
    return [node]


def _node_box(node: Node) -> tuple[np.ndarray, np.ndarray] | None:
    """A world box that contains the solid, or None when it is unbounded."""
    if not node.is_csg:
        return _leaf_box(node)
    boxes = [_node_box(c) for c in node.children]
    if node.shape == "union":
        if any(b is None for b in boxes):
            return None
        return np.min([b[0] for b in boxes], 0), np.max([b[1] for b in boxes], 0)  # type: ignore[index]  # no None
    if node.shape == "intersection":
        given = [b for b in boxes if b is not None]
        if not given:
            return None
        return np.max([b[0] for b in given], 0), np.min([b[1] for b in given], 0)
    return boxes[0]


def _overlap_groups(operands: list[Node]) -> list[list[Node]]:
    """Operands in groups, connected by overlapping (or touching) bounding boxes; unbounded ones join all.

    Two operands in different groups are disjoint solids, so the union's surface is the union of
    their surfaces. Boxes are padded by 1e-9 of their size so that touching faces count as overlap.
    """
    boxes = [_node_box(n) for n in operands]
    parent = list(range(len(operands)))

    def find(k):
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    pad = [None if b is None else 1e-9 * (1.0 + float(np.max(np.abs(np.concatenate(b))))) for b in boxes]
    for x in range(len(operands)):
        for y in range(x + 1, len(operands)):
            bx, by = boxes[x], boxes[y]
            if bx is None or by is None or bool(np.all(bx[0] - pad[x] <= by[1] + pad[y])
                                                and np.all(by[0] - pad[y] <= bx[1] + pad[x])):
                parent[find(x)] = find(y)
    groups: dict[int, list[Node]] = {}
    for k, n in enumerate(operands):
        groups.setdefault(find(k), []).append(n)
    return list(groups.values())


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
