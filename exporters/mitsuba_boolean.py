"""Mesh booleans of tessellated CSG operands through manifold3d, remembered by content,
and likewise the smooth-shaded meshes of lone tessellated primitives.

Why remembered: a suite run exports one scene to Mitsuba several times (the
plan, the full and the local shading, the direct-light render), with options
that change the materials but not the geometry, and the booleans are most of
an export's time (about 1 s for 19_csg_drilled_cube). The result depends only
on the operands' CSG structure, their transforms and their tessellations, so
it is keyed by a hash of exactly those: the same input gives the same mesh
(the exporter stays a pure function). In the process a small memo keeps the
last results; across processes a caller may pass a ``store`` (the reference
layer passes its disk cache, reference.cache), keyed also by this module's
and mitsuba_mesh's sources and manifold3d's version. The per-leaf submeshes
with their analytic shading normals are part of the result, stored with it.
"""

from __future__ import annotations

import functools
import hashlib
import math
import weakref
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from raycheck.exporters.mitsuba_mesh import MeshData, _cond, _leaf_submesh, _lin, _points, _sigma_max
from raycheck.tracer.errors import ReferenceFailed
from raycheck.tracer.scene import Node

__all__ = ["BooleanMesh", "boolean_mesh", "smooth_mesh"]

_MEMO: OrderedDict = OrderedDict()  # key -> BooleanMesh or MeshData
_MEMO_SIZE = 32


@dataclass(frozen=True)
class BooleanMesh:
    """The union of some CSG operands as one triangle mesh.

    verts : (V, 3) float64, world space; tris : (T, 3) int64
    tri_leaf : (T,) int64, the position in ``leaves`` of the leaf each triangle comes from
    leaves : the operands' leaves, in the order the boolean visited them
    leaf_bounds : per leaf, (error bound in world units, normal deviation in radians)
    parts : leaf position -> MeshData, the leaf's triangles with analytic shading normals
        (smooth leaves) or shared vertices (flat ones), for every leaf that has triangles
    """

    verts: np.ndarray
    tris: np.ndarray
    tri_leaf: np.ndarray
    leaves: tuple
    leaf_bounds: tuple
    parts: dict = field(default_factory=dict, compare=False, repr=False)


SMOOTH = ("sphere", "torus", "tapered_cylinder")


def _visit(node: Node, out: list) -> None:
    if node.is_csg:
        for c in node.children:
            _visit(c, out)
    else:
        out.append(node)


_DIGESTS: dict = {}  # id(array) -> (weak reference, digest): tessellations are shared (mitsuba_mesh._cached_tess)


def _digest(a: np.ndarray) -> bytes:
    got = _DIGESTS.get(id(a))
    if got is not None and got[0]() is a:
        return got[1]
    d = hashlib.sha256(np.ascontiguousarray(a).tobytes()).digest()
    try:
        _DIGESTS[id(a)] = (weakref.ref(a), d)
    except TypeError:  # not weak-referenceable (a view's base may be): not remembered
        pass
    if len(_DIGESTS) > 4096:
        for key in [k for k, (r, _) in _DIGESTS.items() if r() is None]:
            del _DIGESTS[key]
    return d


def _key(operands: list[Node], tess: dict) -> str:
    h = hashlib.sha256()

    def walk(node: Node):
        h.update(node.shape.encode())
        if node.is_csg:
            h.update(str(len(node.children)).encode())
            for c in node.children:
                walk(c)
            return
        t = tess[id(node)]
        h.update(np.ascontiguousarray(node.world_from_object, float).tobytes())
        h.update(_digest(t.vertices))
        h.update(_digest(t.faces))
        h.update(repr((float(t.bound), float(t.normal_dev))).encode())

    h.update(str(len(operands)).encode())
    for op in operands:
        walk(op)
    return h.hexdigest()


@functools.cache
def _source_version() -> str:
    # Read once per process: every stored entry's key carries it.
    from pathlib import Path

    h = hashlib.sha256()
    for mod in ("mitsuba_boolean.py", "mitsuba_mesh.py"):
        h.update((Path(__file__).parent / mod).read_bytes())
    try:
        import manifold3d

        h.update(str(getattr(manifold3d, "__version__", "")).encode())
    except ImportError:
        pass
    return h.hexdigest()[:16]


def boolean_mesh(operands: list[Node], tess: dict, *, where: str, store=None) -> BooleanMesh:
    """The union of ``operands`` (CSG subtrees) with their booleans applied, through manifold3d.

    ``tess`` maps ``id(leaf)`` to the leaf's object-space tessellation; ``where``
    names the object in error messages. ``store(key, compute)``, if given, returns
    ``compute()``'s dict of arrays or a stored copy of it (reference.cache.cached's
    contract).
    """
    leaves: list[Node] = []
    for op in operands:
        _visit(op, leaves)
    key = _key(operands, tess)
    hit = _MEMO.get(key)
    if hit is None:
        def compute():
            return _arrays(_compute(operands, tess, where=where))

        arrays = store(f"csg-boolean-{_source_version()}-{key}", compute) if store is not None else compute()
        hit = _from_arrays(arrays, leaves)
        _MEMO[key] = hit
        while len(_MEMO) > _MEMO_SIZE:
            _MEMO.popitem(last=False)
    else:
        _MEMO.move_to_end(key)
    # The same structure visits its leaves in the same order: positions carry over.
    return BooleanMesh(hit.verts, hit.tris, hit.tri_leaf, tuple(leaves), hit.leaf_bounds, hit.parts)


def _arrays(b: BooleanMesh) -> dict:
    out = {"verts": b.verts, "tris": b.tris, "tri_leaf": b.tri_leaf,
           "leaf_bounds": np.asarray(b.leaf_bounds, float).reshape(-1, 2)}
    for k, mesh in b.parts.items():
        out[f"part{k}_vertices"] = mesh.vertices
        out[f"part{k}_faces"] = mesh.faces
        if mesh.normals is not None:
            out[f"part{k}_normals"] = mesh.normals
    return out


def _from_arrays(a: dict, leaves: list[Node]) -> BooleanMesh:
    parts = {}
    for k in range(len(leaves)):
        if f"part{k}_vertices" in a:
            parts[k] = MeshData(a[f"part{k}_vertices"], a[f"part{k}_faces"], a.get(f"part{k}_normals"))
    arrays = [a["verts"], a["tris"], a["tri_leaf"], *(x for m in parts.values() for x in vars(m).values()
                                                    if isinstance(x, np.ndarray))]
    for x in arrays:  # shared by every later export in this process: nobody may write to them
        x.setflags(write=False)
    return BooleanMesh(a["verts"], a["tris"], a["tri_leaf"], tuple(leaves),
                       tuple((float(x), float(y)) for x, y in np.asarray(a["leaf_bounds"]).reshape(-1, 2)), parts)


def _compute(operands: list[Node], tess: dict, *, where: str) -> BooleanMesh:
    import manifold3d as mf

    leaves: list[Node] = []
    bounds: list[tuple[float, float]] = []
    position: dict[int, int] = {}  # manifold3d original id -> leaf position

    def boolean(op: str, parts: list):
        if len(parts) == 1:
            return parts[0]
        if op == "union":
            return mf.Manifold.batch_boolean(parts, mf.OpType.Add)
        if op == "intersection":
            return mf.Manifold.batch_boolean(parts, mf.OpType.Intersect)
        rest = parts[1] if len(parts) == 2 else mf.Manifold.batch_boolean(parts[1:], mf.OpType.Add)
        return parts[0] - rest

    def build(node: Node):
        if node.is_csg:
            return boolean(node.shape, [build(c) for c in node.children])
        m = np.asarray(node.world_from_object, float)
        a = _lin(m)
        t = tess[id(node)]
        v = _points(m, t.vertices)
        f = t.faces[:, ::-1] if np.linalg.det(a) < 0 else t.faces
        mesh = mf.Mesh64(vert_properties=np.ascontiguousarray(v, np.float64),
                         tri_verts=np.ascontiguousarray(f, np.uint64))
        man = mf.Manifold(mesh)
        if man.status() != mf.Error.NoError or man.is_empty():
            raise ReferenceFailed(f"{where}: {node.path}: manifold3d cannot use this CSG operand "
                                  f"({man.status()}); CSG operands must be closed, consistently oriented meshes")
        man = man.as_original()  # a fresh originalID, reported per triangle run after the booleans
        position[man.original_id()] = len(leaves)
        leaves.append(node)
        bounds.append((_sigma_max(a) * t.bound, min(math.pi / 2, _cond(a) * t.normal_dev)))
        return man

    result = boolean("union", [build(op) for op in operands])
    mesh = result.to_mesh64()
    verts = np.asarray(mesh.vert_properties, float)[:, :3].copy()
    tris = np.asarray(mesh.tri_verts, np.int64).copy()
    run_index = np.asarray(mesh.run_index, np.int64) // 3  # offsets into tri_verts, 3 per triangle
    run_ids = np.asarray(mesh.run_original_id, np.int64)
    del result, mesh
    tri_leaf = np.full(len(tris), -1, np.int64)
    for r in range(len(run_ids)):
        tri_leaf[run_index[r]:run_index[r + 1]] = position.get(int(run_ids[r]), -1)
    if np.any(tri_leaf < 0):
        raise ReferenceFailed(f"{where}: manifold3d returned triangles of an unknown origin")
    parts = {int(k): _leaf_submesh(leaves[k], verts, tris[tri_leaf == k], leaves[k].shape in SMOOTH)
             for k in np.unique(tri_leaf)}
    return BooleanMesh(verts, tris, tri_leaf, tuple(leaves), tuple(bounds), parts)


def smooth_mesh(leaf: Node, t, *, flip: bool, store=None) -> MeshData:
    """A lone tessellated primitive in world space with analytic shading normals, remembered by content.

    ``t`` is its object-space tessellation; ``flip`` reverses the winding (a
    transform with a negative determinant). ``store`` as in :func:`boolean_mesh`.
    """
    h = hashlib.sha256()
    h.update(leaf.shape.encode())
    h.update(repr(sorted((k, v) for k, v in leaf.params.items() if isinstance(v, (int, float, bool, str)))).encode())
    h.update(np.ascontiguousarray(leaf.world_from_object, float).tobytes())
    h.update(_digest(t.vertices))
    h.update(_digest(t.faces))
    h.update(b"flip" if flip else b"keep")
    key = "smooth-" + h.hexdigest()
    hit = _MEMO.get(key)
    if hit is None:
        def compute():
            m = np.asarray(leaf.world_from_object, float)
            f = t.faces[:, ::-1] if flip else t.faces
            mesh = _leaf_submesh(leaf, _points(m, t.vertices), f, True)
            return {"vertices": mesh.vertices, "faces": mesh.faces, "normals": mesh.normals}

        a = store(f"mesh-{_source_version()}-{key}", compute) if store is not None else compute()
        for x in a.values():
            x.setflags(write=False)
        hit = MeshData(a["vertices"], a["faces"], a["normals"])
        _MEMO[key] = hit
        while len(_MEMO) > _MEMO_SIZE:
            _MEMO.popitem(last=False)
    else:
        _MEMO.move_to_end(key)
    return hit
