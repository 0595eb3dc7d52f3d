"""The numba backend: a scene compiled into flat tables for the kernels.

:class:`CompiledScene` turns an :class:`~tracer.engine.Engine`'s objects into
the tables of tracer/kernels/trace.py (see its docstring), builds the
top-level BVH over the bounded objects the kernels handle and one BVH per
mesh over its triangles (tracer.bvh, binned SAH). Objects it does not
compile -- float32 tori, and CSG trees over tori, meshes or open
cylinders (or in float32) -- are listed in ``deferred``: the engine tests
them with the numpy reference code, for the rays that reach their bounds.
"""

from __future__ import annotations

import numpy as np

from ..bvh import build_bvh, pad_boxes
from .csgk import csg_program
from .trace import CUBE, CYLINDER, MESH, PLANE, SPHERE, TORUS

__all__ = ["CompiledScene", "KIND_CODES", "compiled_kinds"]

KIND_CODES = {"sphere": SPHERE, "cube": CUBE, "tapered_cylinder": CYLINDER, "torus": TORUS, "plane": PLANE,
              "mesh": MESH}
compiled_kinds = frozenset({"sphere", "cube", "tapered_cylinder", "torus", "plane", "mesh"})  # tori: float64


_pad = pad_boxes  # node boxes around working-dtype boxes (tracer.bvh.pad_boxes)


class CompiledScene:
    """Flat tables of one engine (built once, read-only, shared by every thread)."""

    def __init__(self, eng):
        dt = eng.dtype
        eps = np.finfo(dt).eps
        self.K = (dt.type(0), dt.type(1), dt.type(np.inf), dt.type(4 * eps), dt == np.float64)
        leaves = sorted(eng.leaves, key=lambda l: l.index)
        L = len(leaves)
        kind = np.zeros(L, np.int64)
        xf = np.zeros((L, 3, 4), dt)
        par = np.zeros((L, 3))
        stretch = np.zeros(L)
        mesh_of = np.full(L, -1, np.int64)
        mv, mfn, mtri, mnode = [], [], [], []
        nlo, nhi, nfirst, ncount, norder = [], [], [], [], []
        n_tri = n_node = n_ord = 0
        for j, leaf in enumerate(leaves):
            assert leaf.index == j
            sh = leaf.shape
            kind[j] = KIND_CODES[sh.kind]
            xf[j] = leaf.object_from_world[:3, :4].astype(dt)
            stretch[j] = leaf.stretch
            if sh.kind == "tapered_cylinder":
                par[j] = (sh.s, 1.0 if sh.open else 0.0, 8 * float(np.finfo(dt).eps))
            elif sh.kind == "torus":
                par[j] = (sh.R, sh.r, sh.near2)  # Torus.candidates' bounding sphere
            elif sh.kind == "mesh":
                mesh_of[j] = len(mtri)
                mtri.append(n_tri)
                mv.append(np.concatenate([sh.v0, sh.v1, sh.v2], 1).astype(dt))
                mfn.append(sh.face_normals.astype(dt))
                live = sh.live
                tri = np.stack([sh.v0[live], sh.v1[live], sh.v2[live]], 1)
                bvh = None
                if len(live):
                    lo, hi = tri.min(1), tri.max(1)
                    # Pad the triangles' boxes: a hit found in the dtype must lie inside its box.
                    tol = 64 * float(np.finfo(dt).eps) * (np.abs(lo) + np.abs(hi)).max(1, keepdims=True)
                    bvh = build_bvh(lo - tol, hi + tol)
                if bvh is None:  # no live face: nothing to hit
                    mnode.append(-1)
                else:
                    mnode.append(n_node)
                    leafnode = bvh.count > 0
                    nlo.append(bvh.lo)
                    nhi.append(bvh.hi)
                    nfirst.append(np.where(leafnode, bvh.first + n_ord, bvh.first + n_node))
                    ncount.append(bvh.count)
                    norder.append(live[bvh.order])
                    n_node += bvh.nodes
                    n_ord += len(bvh.order)
                n_tri += len(sh.faces)
        self.S = (kind, xf, par, mesh_of)
        self.stretch = stretch
        cat = lambda xs, shape, t: np.concatenate(xs) if xs else np.zeros(shape, t)  # noqa: E731
        self.M = (cat(mv, (0, 9), dt), np.array(mnode, np.int64), np.array(mtri, np.int64),
                  _node_records(cat(nlo, (0, 3), float), cat(nhi, (0, 3), float), cat(nfirst, (0,), np.int64),
                                cat(ncount, (0,), np.int64)),
                  cat(norder, (0,), np.int64))
        self.M_fn = cat(mfn, (0, 3), dt)
        # Top level: the objects the kernels handle; the rest is deferred to numpy.
        o_leaf, o_index, o_lo, o_hi, unb, bnd, o_csg = [], [], [], [], [], [], []
        c_prog, c_start, c_count = [], [], []
        slots = maxe = 1
        self.deferred = []
        for ob in eng.objects:
            tree = ob.tree
            csg = hasattr(tree, "op")
            simple = not csg and tree.shape.kind in compiled_kinds and (tree.shape.kind != "torus" or dt == np.float64)
            prog = csg_program(tree) if (csg and dt == np.float64 and len(ob.leaves) <= 64) else None
            if not simple and prog is None:
                self.deferred.append(ob)
                continue
            u = len(o_leaf)
            if prog is not None:
                o_csg.append(len(c_start))
                c_start.append(sum(c_count))
                c_count.append(len(prog))
                c_prog.extend(prog)
                slots = max(slots, len(ob.leaves) + 1)
                maxe = max(maxe, 2 * len(ob.leaves))
                o_leaf.append(ob.leaves[0].index)
            else:
                o_csg.append(-1)
                o_leaf.append(tree.index)
            o_index.append(ob.index)
            o_lo.append(ob.lo)
            o_hi.append(ob.hi)
            (bnd if ob.bounded else unb).append(u)
        k = len(o_leaf)
        o_leaf = np.array(o_leaf, np.int64)
        o_lo = np.array(o_lo, dt).reshape(k, 3)
        o_hi = np.array(o_hi, dt).reshape(k, 3)
        self.C = (np.array(c_prog, np.int64).reshape(-1, 3), np.array(c_start, np.int64),
                  np.array(c_count, np.int64), np.array([slots, maxe], np.int64))
        b = np.array(bnd, np.int64)
        top = None
        if len(b):
            lo, hi = _pad(o_lo[b].astype(float), o_hi[b].astype(float), dt)
            top = build_bvh(lo, hi)
        # Rows in the order the traversal reads them: the unbounded objects, then the bounded
        # ones in the hierarchy's leaf order, so that a leaf's objects are neighbours in memory
        # (at 10^5 objects each indirection was a cache miss). B keeps the scene's order of the
        # bounded objects, for extents off; the results do not depend on the rows' order (ties
        # go by object index).
        u_rows = np.array(unb, np.int64)
        b_rows = b[top.order] if top is not None else b
        rows = np.concatenate([u_rows, b_rows]).astype(np.int64)
        where = np.empty(k, np.int64)
        where[rows] = np.arange(k)
        self.O = (o_leaf[rows], np.array(o_index, np.int64)[rows], o_lo[rows], o_hi[rows],
                  np.arange(len(u_rows), dtype=np.int64), where[b], np.array(o_csg, np.int64)[rows],
                  np.ascontiguousarray(xf[o_leaf[rows]]) if k else np.zeros((0, 3, 4), dt))
        self.T = (np.zeros((1, 8)) if top is None else _node_records(top.lo, top.hi, top.first, top.count),)
        self.top = top


def _node_records(lo, hi, first, count) -> np.ndarray:
    """BVH nodes as the kernels read them, one record (one cache line) per node: (m, 8) float64,
    lo, hi, then first and count (exact as float64 below 2^53)."""
    return np.ascontiguousarray(np.concatenate([lo, hi, first[:, None].astype(float),
                                                count[:, None].astype(float)], 1).reshape(-1, 8))
