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
Objects the kernels do not compile (CSG, torus) are left to the numpy path.

Scene tables (built by tracer.kernels.CompiledScene):
    L_kind (L,) int64, L_xf (L, 3, 4) working dtype (object_from_world),
    L_par (L, 3) float64 (s, open, z slack | R, r), L_mesh (L,) int64
    O_leaf (k,) int64, O_index (k,) int64, O_lo, O_hi (k, 3) working dtype
    U (u,) int64: kernel objects without bounds; B (b,) int64: bounded ones
    top BVH: T_lo, T_hi (m, 3) float64, T_first, T_count (m,), T_order (b,) into B
    meshes: M_v (T, 9) working dtype, M_node (per mesh, first node), M_tri (per mesh, first triangle),
            N_lo, N_hi, N_first, N_count, N_order (all meshes' nodes, local triangle indices)
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import njit
from .prims import (cube_hit, cylinder_hit, fmax, fmin, plane_hit, ray_space, sphere_hit, to_object, to_object_vec,
                    triangle_t)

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
def _node_box(o, inv, lo, hi, j):
    # Inner nodes: the same slab in float64 (boxes contain their objects' boxes, so only speed depends on it).
    near = -np.inf
    far = np.inf
    for k in range(3):
        if inv[k] != inv[k] or math.isinf(inv[k]):
            if o[k] < lo[j, k] or o[k] > hi[j, k]:
                return np.inf, -np.inf
            continue
        ta = (lo[j, k] - o[k]) * inv[k]
        tb = (hi[j, k] - o[k]) * inv[k]
        if ta > tb:
            ta, tb = tb, ta
        near = max(near, ta)
        far = min(far, tb)
    return near, far * (1.0 + 1e-12 * (1.0 if far > 0 else -1.0))


@njit
def _mesh_hit(mesh, ow, dw, a, tmin, best, any_hit, M, K):
    """Nearest triangle of one mesh with tmin < t <= best (ties: lowest index): (t, tri)."""
    M_v, M_node, M_tri, N_lo, N_hi, N_first, N_count, N_order = M
    ox, oy, oz = to_object(ow[0], ow[1], ow[2], a)
    dx, dy, dz = to_object_vec(dw[0], dw[1], dw[2], a)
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
    stack = np.empty(STACK, np.int64)
    sp = 0
    stack[0] = root
    sp = 1
    while sp > 0:
        sp -= 1
        nd = stack[sp]
        near, far = _node_box(of, inv, N_lo, N_hi, nd)
        lim = best if btri < 0 else min(best, bt)
        if not (near <= far and far >= 0 and near <= lim):
            continue
        cnt = N_count[nd]
        if cnt == 0:
            if sp + 2 > STACK:
                continue
            stack[sp] = N_first[nd] + 1
            stack[sp + 1] = N_first[nd]
            sp += 2
            continue
        f = N_first[nd]
        for q in range(f, f + cnt):
            tri = N_order[q]
            v = M_v[t0 + tri]
            t = triangle_t(v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8], kx, ky, kz, sx, sy, sz, o, K)
            if t > tmin and t <= best and (t < bt or (t == bt and tri < btri)):
                bt, btri = t, tri
                if any_hit and t < best:
                    return bt, btri
    return bt, btri


@njit
def _leaf_hit(leaf, ow, dw, tmin, best, any_hit, S, M, K, scratch):
    """The nearest hit (t, part) of one compiled leaf primitive, t > tmin."""
    L_kind, L_xf, L_par, L_mesh = S
    kind = L_kind[leaf]
    a = L_xf[leaf]
    if kind == PLANE:
        return plane_hit(ow[0], ow[1], ow[2], dw[0], dw[1], dw[2], a, tmin, K)
    if kind == MESH:
        return _mesh_hit(L_mesh[leaf], ow, dw, a, tmin, best, any_hit, M, K)
    ox, oy, oz = to_object(ow[0], ow[1], ow[2], a)
    dx, dy, dz = to_object_vec(dw[0], dw[1], dw[2], a)
    if kind == SPHERE:
        return sphere_hit(ox, oy, oz, dx, dy, dz, tmin, K)
    if kind == CUBE:
        return cube_hit(ox, oy, oz, dx, dy, dz, tmin, K)
    if kind == CYLINDER:
        return cylinder_hit(ox, oy, oz, dx, dy, dz, tmin, L_par[leaf, 0], L_par[leaf, 1] != 0, L_par[leaf, 2],
                            scratch, K)
    return K[2], -1


@njit
def trace(o, d, tmin, tmax, any_hit, extents, S, O, T, M, K, out_t, out_obj, out_leaf, out_part, counts):
    """Nearest (or any) hit of rays o + t d (n, 3) with tmin < t < tmax against the compiled objects.

    Fills out_t (inf on a miss), out_obj / out_leaf / out_part (-1 on a miss); with
    ``counts`` of shape (objects, 3) adds N, extent hits and primitive tests per object.
    """
    O_leaf, O_index, O_lo, O_hi, U, B = O
    T_lo, T_hi, T_first, T_count, T_order = T
    stats = counts.shape[0] > 0
    scratch = np.empty(1, out_t.dtype)
    stack = np.empty(STACK, np.int64)
    n = o.shape[0]
    for i in range(n):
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
        done = False
        # Stage 1: unbounded objects.
        for u in U:
            ob = O_index[u]
            if stats:
                counts[ob, 0] += 1
                counts[ob, 1] += 1
                counts[ob, 2] += 1
            t, part = _leaf_hit(O_leaf[u], ow, dw, tmn, best, any_hit, S, M, K, scratch)
            if t < best or (t == best and ob < bobj):
                best, bobj, bleaf, bpart = t, ob, O_leaf[u], part
                if any_hit:
                    done = True
                    break
        if not extents:
            # Stage 2 without extents: every bounded object, no box.
            for u in B:
                if done:
                    break
                ob = O_index[u]
                if stats:
                    counts[ob, 0] += 1
                    counts[ob, 1] += 1
                    counts[ob, 2] += 1
                t, part = _leaf_hit(O_leaf[u], ow, dw, tmn, best, any_hit, S, M, K, scratch)
                if t < best or (t == best and ob < bobj):
                    best, bobj, bleaf, bpart = t, ob, O_leaf[u], part
                    if any_hit:
                        done = True
        elif len(B) > 0 and not done:
            # Stage 2: the hierarchy, nearest child first.
            sp = 0
            stack[0] = 0
            sp = 1
            while sp > 0:
                sp -= 1
                nd = stack[sp]
                near, far = _node_box(ow64, inv64, T_lo, T_hi, nd)
                if not (near <= far and far > tmn and near <= best):
                    continue
                cnt = T_count[nd]
                if cnt == 0:
                    l = T_first[nd]
                    if sp + 2 > STACK:
                        continue
                    # Visit the child whose box centre comes first along the ray.
                    cl = 0.0
                    cr = 0.0
                    for k in range(3):
                        cl += (T_lo[l, k] + T_hi[l, k]) * dw[k]
                        cr += (T_lo[l + 1, k] + T_hi[l + 1, k]) * dw[k]
                    if cl <= cr:
                        stack[sp] = l + 1
                        stack[sp + 1] = l
                    else:
                        stack[sp] = l
                        stack[sp + 1] = l + 1
                    sp += 2
                    continue
                f = T_first[nd]
                for q in range(f, f + cnt):
                    u = B[T_order[q]]
                    ob = O_index[u]
                    if stats:
                        counts[ob, 0] += 1
                    if done:
                        continue
                    bn, bf = _box(ow, inv, O_lo, O_hi, u, K)
                    if not (bn <= bf and bf > tmn):
                        continue
                    if stats:
                        counts[ob, 1] += 1
                    if not (bn <= best):
                        continue
                    if stats:
                        counts[ob, 2] += 1
                    t, part = _leaf_hit(O_leaf[u], ow, dw, tmn, best, any_hit, S, M, K, scratch)
                    if t < best or (t == best and ob < bobj):
                        best, bobj, bleaf, bpart = t, ob, O_leaf[u], part
                        if any_hit:
                            done = True
                if done:
                    break
        if bobj >= 0:
            out_t[i] = best
        else:
            out_t[i] = K[2]
        out_obj[i] = bobj
        out_leaf[i] = bleaf
        out_part[i] = bpart
