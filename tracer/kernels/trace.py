"""Compiled traversal: closest hit and any hit over the scene's hierarchy, and hit records.

The same query as Engine.intersect's numpy path, one ray at a time:

1. unbounded objects (planes) first, every ray;
2. the top-level BVH (tracer.bvh): a node passes a ray on only when the ray
   meets its box before the nearest hit so far; at a leaf each object's own
   extent is tested (the seed's extent, with the engine's statistics: N rays
   reached it, f N met its box, and the primitive tests);
3. a mesh is one object with its own BVH over its triangles, in object space.

Ties (equal t) go to the lower object index and, inside a mesh, the lower
triangle index, on both backends, so the visiting order never shows.
CSG objects over spheres, cubes, closed cylinders and planes run tracer/kernels/csgk.py
(float64), tori tracer/kernels/torus.py (float64); the rest (CSG over tori, meshes or open
cylinders, and float32 tori) is left to the numpy path.

Scene tables (built by tracer.kernels.CompiledScene):
    L_kind (L,) int64, L_xf (L, 3, 4) working dtype (object_from_world),
    L_par (L, 3) float64 (s, open, z slack | R, r, Torus.near2), L_mesh (L,) int64
    O_leaf (k,) int64, O_index (k,) int64, O_lo, O_hi (k, 3) working dtype, O_csg (k,) int64 (-1, or a program),
    O_xf (k, 3, 4) working dtype (the leaf's object_from_world, beside the object's other fields);
    rows in traversal order: the u unbounded objects, then the bounded ones in the hierarchy's leaf order
    CSG programs: C_prog (P, 3) int64 (csgk.csg_program rows), C_start, C_count (per program),
                  C_dims (2,) int64: t-list stack rows and endpoints per row
    U (u,) int64: the rows without bounds; B (b,) int64: the bounded rows in the scene's order
    top BVH: T_node (m, 8) float64, a node per row: lo, hi, first (child, or leaf row - u), count
    meshes: M_v (T, 9) working dtype, M_node (per mesh, first node), M_tri (per mesh, first triangle),
            N_node (all meshes' nodes as records, as T_node), N_order (local triangle indices)
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import njit
from .csgk import csg_hit
from .prims import (
    cube_hit,
    cylinder_hit,
    fmax,
    fmin,
    plane_hit,
    ray_space,
    sphere_hit,
    to_object,
    to_object_vec,
    triangle_t,
)
from .torus import torus_hit

SPHERE, CUBE, CYLINDER, TORUS, PLANE, MESH = 0, 1, 2, 3, 4, 5
STACK = 128


@njit
def _box(o, inv, lo, hi, j, K):
    """_Query.box for one ray: (near, far), far widened by 4 ulps; NaN axes ignored as there."""
    near = K[0]
    far = K[0]
    for k in range(3):
        ta = (lo[j, k] - o[k]) * inv[k]
        tb = (hi[j, k] - o[k]) * inv[k]
        if ta != ta or tb != tb:
            a = ta + tb  # NaN, as np.minimum / np.maximum propagate it
            b = a
        else:
            a = ta if ta <= tb else tb
            b = ta if ta >= tb else tb
        if k == 0:
            near, far = a, b
        else:
            near = fmax(near, a)
            far = fmin(far, b)
    sg = K[1] if far > 0 else (-K[1] if far < 0 else far)
    return near, far * (K[1] + K[3] * sg)


@njit
def _node_box(o, inv, node, j):
    """Slab test of node record j (lo in columns 0-2, hi in 3-5), in float64: (near, far).

    Inner nodes' boxes contain their objects' boxes, so only speed depends on this test; far is
    widened by 1e-12 relative, and an axis the ray runs along tests the origin against the slab.
    """
    near = -np.inf
    far = np.inf
    for k in range(3):
        if inv[k] != inv[k] or math.isinf(inv[k]):
            if o[k] < node[j, k] or o[k] > node[j, 3 + k]:
                return np.inf, -np.inf
            continue
        ta = (node[j, k] - o[k]) * inv[k]
        tb = (node[j, 3 + k] - o[k]) * inv[k]
        if ta > tb:
            ta, tb = tb, ta
        near = max(near, ta)
        far = min(far, tb)
    return near, far * (1.0 + 1e-12 * (1.0 if far > 0 else -1.0))


@njit
def _mesh_hit(mesh, ow, dw, X, l, tmin, best, any_hit, M, K, stack):
    """Nearest triangle of one mesh with tmin < t <= best (ties: lowest index): (t, tri)."""
    M_v, M_node, M_tri, N_node, N_order = M
    ox, oy, oz = to_object(ow[0], ow[1], ow[2], X, l)
    dx, dy, dz = to_object_vec(dw[0], dw[1], dw[2], X, l)
    o = (ox, oy, oz)
    kx, ky, kz, sx, sy, sz = ray_space(dx, dy, dz, K)
    inv = (1.0 / dx, 1.0 / dy, 1.0 / dz)
    of = (float(ox), float(oy), float(oz))
    root = M_node[mesh]
    t0 = M_tri[mesh]
    bt = K[2]
    btri = -1
    if root < 0:
        return bt, btri
    sp = 0
    stack[0] = root
    sp = 1
    while sp > 0:
        sp -= 1
        nd = stack[sp]
        near, far = _node_box(of, inv, N_node, nd)
        lim = best if btri < 0 else min(best, bt)
        if not (near <= far and far >= 0 and near <= lim):
            continue
        cnt = int(N_node[nd, 7])
        if cnt == 0:
            if sp + 2 > STACK:
                continue
            stack[sp] = int(N_node[nd, 6]) + 1
            stack[sp + 1] = int(N_node[nd, 6])
            sp += 2
            continue
        f = int(N_node[nd, 6])
        for q in range(f, f + cnt):
            tri = N_order[q]
            g = t0 + tri
            t = triangle_t(M_v[g, 0], M_v[g, 1], M_v[g, 2], M_v[g, 3], M_v[g, 4], M_v[g, 5], M_v[g, 6], M_v[g, 7],
                           M_v[g, 8], kx, ky, kz, sx, sy, sz, o, K)
            if t > tmin and t <= best and (t < bt or (t == bt and tri < btri)):
                bt, btri = t, tri
                if any_hit and t < best:
                    return bt, btri
    return bt, btri


@njit
def trace(o, d, tmin, tmax, any_hit, extents, S, O, T, M, K, C, out_t, out_obj, out_leaf, out_part, out_sign,
          counts):
    """Nearest (or any) hit of rays o + t d (n, 3) with tmin < t < tmax against the compiled objects.

    Fills out_t (inf on a miss), out_obj / out_leaf / out_part (-1 on a miss); with
    ``counts`` of shape (objects, 3) adds N, extent hits and primitive tests per object.
    One loop hands out the next object to test -- unbounded ones, then the
    hierarchy's leaves (or, extents off, every bounded object) -- so that the
    primitive tests are written once, inline, with no per-call array passing.
    """
    O_leaf, O_index, O_lo, O_hi, U, B, O_csg, O_xf = O
    C_prog, C_start, C_count, C_dims = C
    T_node = T[0]
    L_kind, L_xf, L_par, L_mesh = S
    stats = counts.shape[0] > 0
    scratch = np.empty(1, out_t.dtype)
    tbuf = np.empty(4)
    stack = np.empty(STACK, np.int64)
    mstack = np.empty(STACK, np.int64)
    # CSG objects (tracer/kernels/csgk.py): a stack of t-list rows and the merge's work rows.
    slots, maxe = C_dims[0], C_dims[1]
    ST = (np.empty((slots, maxe), out_t.dtype), np.empty((slots, maxe), np.int64), np.empty((slots, maxe), np.int64),
          np.empty((slots, maxe), np.int64), np.empty(slots, np.int64))
    W = (np.empty(maxe, out_t.dtype), np.empty(maxe, np.int64), np.empty(maxe, np.int64), np.empty(maxe, np.int64))
    nU = len(U)
    nB = len(B)
    INF = K[2]
    for i in range(o.shape[0]):
        ow = (o[i, 0], o[i, 1], o[i, 2])
        dw = (d[i, 0], d[i, 1], d[i, 2])
        inv = (K[1] / dw[0], K[1] / dw[1], K[1] / dw[2])
        inv64 = (1.0 / float(dw[0]), 1.0 / float(dw[1]), 1.0 / float(dw[2]))
        ow64 = (float(ow[0]), float(ow[1]), float(ow[2]))
        tmn = tmin[i]
        best = tmax[i]
        bobj = -1
        bleaf = -1
        bpart = -1
        bsign = 1
        done = False
        ui = 0
        bi = 0
        q = 0
        qend = 0
        sp = 0
        if extents and nB > 0:
            stack[0] = 0
            sp = 1
        while True:
            # Stage 1: the next object to test.
            boxed = False
            if ui < nU:
                u = U[ui]
                ui += 1
            elif not extents:
                if bi >= nB or done:
                    break
                u = B[bi]
                bi += 1
            elif q < qend:
                u = nU + q
                q += 1
                boxed = True
            elif sp > 0 and not done:
                sp -= 1
                nd = stack[sp]
                near, far = _node_box(ow64, inv64, T_node, nd)
                if not (near <= far and far > tmn and near <= best):
                    continue
                cnt = int(T_node[nd, 7])
                if cnt == 0:
                    lc = int(T_node[nd, 6])
                    if sp + 2 > STACK:
                        continue
                    # Nearest child first: the one whose box centre comes first along the ray.
                    cl = 0.0
                    cr = 0.0
                    for k in range(3):
                        cl += (T_node[lc, k] + T_node[lc, 3 + k]) * dw[k]
                        cr += (T_node[lc + 1, k] + T_node[lc + 1, 3 + k]) * dw[k]
                    if cl <= cr:
                        stack[sp] = lc + 1
                        stack[sp + 1] = lc
                    else:
                        stack[sp] = lc
                        stack[sp + 1] = lc + 1
                    sp += 2
                else:
                    q = int(T_node[nd, 6])
                    qend = q + cnt
                continue
            else:
                break
            if done:
                continue  # a blocked feeler is done: the rest of its leaf is neither counted nor tested
            ob = O_index[u]
            if stats:
                counts[ob, 0] += 1
            # Stage 2: the object's own extent (the seed's box test).
            if boxed:
                bn, bf = _box(ow, inv, O_lo, O_hi, u, K)
                if not (bn <= bf and bf > tmn):
                    continue
                if stats:
                    counts[ob, 1] += 1
                if not (bn <= best):
                    continue
                if stats:
                    counts[ob, 2] += 1
            elif stats:
                counts[ob, 1] += 1
                counts[ob, 2] += 1
            # Stage 3: the primitive, in object space.
            leaf = O_leaf[u]
            sign = 1
            cs = O_csg[u]
            kind = L_kind[leaf] if cs < 0 else -1
            if cs >= 0:
                t, leaf, part, sign = csg_hit(C_prog, C_start[cs], C_count[cs], ow, dw, tmn, L_kind, L_xf, L_par, K,
                                              ST, W)
            elif kind == PLANE:
                t, part = plane_hit(ow[0], ow[1], ow[2], dw[0], dw[1], dw[2], L_xf, leaf, tmn, K)
            elif kind == MESH:
                t, part = _mesh_hit(L_mesh[leaf], ow, dw, L_xf, leaf, tmn, best, any_hit, M, K, mstack)
            else:
                ox, oy, oz = to_object(ow[0], ow[1], ow[2], O_xf, u)
                dx, dy, dz = to_object_vec(dw[0], dw[1], dw[2], O_xf, u)
                if kind == SPHERE:
                    t, part = sphere_hit(ox, oy, oz, dx, dy, dz, tmn, K)
                elif kind == CUBE:
                    t, part = cube_hit(ox, oy, oz, dx, dy, dz, tmn, K)
                elif kind == CYLINDER:
                    t, part = cylinder_hit(ox, oy, oz, dx, dy, dz, tmn, L_par[leaf, 0], L_par[leaf, 1] != 0,
                                           L_par[leaf, 2], scratch, K)
                elif kind == TORUS:
                    t, part = torus_hit(ox, oy, oz, dx, dy, dz, tmn, L_par[leaf, 0], L_par[leaf, 1], L_par[leaf, 2],
                                        tbuf)
                else:
                    t, part = INF, -1
            if t < best or (t == best and ob < bobj):
                best, bobj, bleaf, bpart, bsign = t, ob, leaf, part, sign
                if any_hit:
                    done = True
                    sp = 0
                    if not boxed:
                        break
        if bobj >= 0:
            out_t[i] = best
        else:
            out_t[i] = INF
        out_obj[i] = bobj
        out_leaf[i] = bleaf
        out_part[i] = bpart
        out_sign[i] = bsign
