"""Compiled CSG: tracer/csg.py's t-lists, one ray at a time, float64.

A CSG object is a postfix program over its leaves (``prog`` rows
``(code, arg, skip)``: code 0 pushes the t-list of leaf ``arg``; 1, 2, 3 pop
two lists and push their union, intersection or difference). ``skip`` marks
the first row of the right operand of an intersection or a difference: the
row of that operation, relative to the program's start (else -1). Where the
left operand is empty there, the result is empty and the right operand is
not evaluated -- exact, since combine gives the empty list there too (an
earlier version also short-cut the combine of an empty operand; measured, its
extra branches cost more than they saved). combine_all's
n-ary fold becomes ``c0 c1 op c2 op ...``. The lists live in a small stack of
fixed-size rows (``2 * leaves`` endpoints at most: an operation never keeps
more endpoints than its operands have).

The same stages as the numpy path, operation for operation:

1. a leaf's entry/exit pair (Shape.intervals for convex solids: first and
   last crossing, a touch is a miss; Plane.intervals for the half-space);
2. combine: a stable merge in t order (ties: the left operand first, then
   column order), inside counting per operand, an endpoint kept wherever
   op(inside A, inside B) changes;
3. regularise (catalogue R9): slivers dropped, rounding-size gaps closed;
4. first_hit: the first endpoint with t > t_min.

Padding columns of the numpy lists are all at +inf and change no finite
endpoint, so rows here hold only their real endpoints.
Only leaves whose numpy intervals are one pair are compiled: spheres, cubes,
closed tapered cylinders and planes (tori, meshes and open cylinders are not).
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import njit
from .prims import _face, cube_slabs, cylinder_candidates, sphere_roots, to_object, to_object_vec

__all__ = ["csg_hit", "csg_program"]

SPHERE, CUBE, CYLINDER, TORUS, PLANE, MESH = 0, 1, 2, 3, 4, 5
PUSH, UNION, INTERSECTION, DIFFERENCE = 0, 1, 2, 3
REGULARISE_ULPS = 16  # tracer.csg.REGULARISE_ULPS


@njit
def _convex_pair(c, p, m, eps4):
    """Shape.intervals of a convex solid from its m candidates: (t0, t1, part0, part1)."""
    k0 = 0
    for j in range(1, m):
        if c[j] < c[k0]:
            k0 = j
    k1 = 0
    best = c[0] if math.isfinite(c[0]) else -np.inf
    for j in range(1, m):
        v = c[j] if math.isfinite(c[j]) else -np.inf
        if v > best:
            best, k1 = v, j
    t0 = c[k0]
    t1 = best
    if (not math.isfinite(t0)) or not (t1 - t0 > eps4 * abs(t1)):
        return np.inf, np.inf, -1, -1
    return t0, t1, p[k0], p[k1]


@njit
def _leaf_pair(leaf, ow, dw, L_kind, L_xf, L_par, K, c, p):
    """(t0, t1, part0, part1) of one leaf along the camera-relative ray ow + t dw."""
    INF = np.inf
    ox, oy, oz = to_object(ow[0], ow[1], ow[2], L_xf, leaf)
    dx, dy, dz = to_object_vec(dw[0], dw[1], dw[2], L_xf, leaf)
    kind = L_kind[leaf]
    eps4 = K[3]
    if kind == PLANE:
        t = -oy / dy
        if math.isfinite(t):
            if dy > 0:
                return -INF, t, -1, 0
            return t, INF, (0 if dy < 0 else -1), -1
        return (-INF if oy < 0 else INF), INF, -1, -1
    if kind == SPHERE:
        t0, t1 = sphere_roots(ox, oy, oz, dx, dy, dz, K)
        c[0], c[1] = t0, t1
        p[0] = 0 if math.isfinite(t0) else -1
        p[1] = 0 if math.isfinite(t1) else -1
        return _convex_pair(c, p, 2, eps4)
    if kind == CUBE:
        # Cube._faces
        an, tn, dn, af, tf, df = cube_slabs(ox, oy, oz, dx, dy, dz, -1.0, 1.0, K)
        sg = 1.0 if tf > 0 else (-1.0 if tf < 0 else (0.0 if tf == 0 else tf))
        tf = tf * (1.0 + eps4 * sg)
        hit = (tn <= tf) and math.isfinite(tn) and math.isfinite(tf)
        c[0] = tn if hit else INF
        c[1] = tf if hit else INF
        p[0] = _face(an, dn < 0) if hit else -1
        p[1] = _face(af, df > 0) if hit else -1
        return _convex_pair(c, p, 2, eps4)
    # CYLINDER (closed): TaperedCylinder.candidates, columns side, side, base, cap.
    c[0], c[1], c[2], c[3] = cylinder_candidates(ox, oy, oz, dx, dy, dz, L_par[leaf, 0], L_par[leaf, 2])
    for k in range(4):
        p[k] = (0 if k < 2 else k - 1) if math.isfinite(c[k]) else -1
    return _convex_pair(c, p, 4, eps4)


@njit
def _combine(op, st_t, st_l, st_p, st_s, st_n, a, b, out, W, eps16):
    """csg.combine + _regularise of stack rows a and b into row out (may equal a)."""
    na = st_n[a]
    nb = st_n[b]
    m = na + nb
    wt, wl, wp, ws, wstep, wwhich = W
    # Stage 1: the two lists side by side, then a stable insertion sort by t.
    for j in range(na):
        wt[j] = st_t[a, j]
        wl[j] = st_l[a, j]
        wp[j] = st_p[a, j]
        ws[j] = st_s[a, j]
        wstep[j] = 1 if j % 2 == 0 else -1
        wwhich[j] = 0
    for j in range(nb):
        wt[na + j] = st_t[b, j]
        wl[na + j] = st_l[b, j]
        wp[na + j] = st_p[b, j]
        ws[na + j] = -st_s[b, j] if op == DIFFERENCE else st_s[b, j]
        wstep[na + j] = 1 if j % 2 == 0 else -1
        wwhich[na + j] = 1
    for j in range(1, m):
        kt, kl, kp, ks, kst, kw = wt[j], wl[j], wp[j], ws[j], wstep[j], wwhich[j]
        i = j - 1
        while i >= 0 and wt[i] > kt:
            wt[i + 1], wl[i + 1], wp[i + 1], ws[i + 1], wstep[i + 1], wwhich[i + 1] = \
                wt[i], wl[i], wp[i], ws[i], wstep[i], wwhich[i]
            i -= 1
        wt[i + 1], wl[i + 1], wp[i + 1], ws[i + 1], wstep[i + 1], wwhich[i + 1] = kt, kl, kp, ks, kst, kw
    # Stage 2: inside counting; keep the endpoints where the operation's status changes.
    ca = 0
    cb = 0
    prev = False
    n = 0
    for j in range(m):
        if wwhich[j] == 0:
            ca += wstep[j]
        else:
            cb += wstep[j]
        ia = ca > 0
        ib = cb > 0
        if op == UNION:
            stv = ia or ib
        elif op == INTERSECTION:
            stv = ia and ib
        else:
            stv = ia and not ib
        if stv != prev:
            wt[n], wl[n], wp[n], ws[n] = wt[j], wl[j], wp[j], ws[j]
            n += 1
        prev = stv
    # Stage 3: regularise -- slivers dropped, rounding-size gaps closed (csg._regularise).
    npair = n // 2
    o = 0
    for k in range(npair):
        s0 = wt[2 * k]
        e0 = wt[2 * k + 1]
        sliver = _sliver(s0, e0, eps16)
        if sliver:
            continue
        # The entry survives unless the gap before it is closed.
        if not (k > 0 and _closed(wt, k - 1, npair, eps16)):
            st_t[out, o], st_l[out, o], st_p[out, o], st_s[out, o] = wt[2 * k], wl[2 * k], wp[2 * k], ws[2 * k]
            o += 1
        if not _closed(wt, k, npair, eps16):
            st_t[out, o], st_l[out, o] = wt[2 * k + 1], wl[2 * k + 1]
            st_p[out, o], st_s[out, o] = wp[2 * k + 1], ws[2 * k + 1]
            o += 1
    st_n[out] = o


@njit
def _tau(s0, e0, eps16):
    mag = (abs(s0) if math.isfinite(s0) else 0.0) + (abs(e0) if math.isfinite(e0) else 0.0)
    return eps16 * mag


@njit
def _sliver(s0, e0, eps16):
    return (not (e0 - s0 > _tau(s0, e0, eps16))) or (math.isinf(s0) and s0 > 0)


@njit
def _closed(wt, k, npair, eps16):
    """Is the gap after interval k closed: a rounding-size gap between two kept intervals."""
    if k + 1 >= npair:
        return False
    s0, e0 = wt[2 * k], wt[2 * k + 1]
    s1, e1 = wt[2 * k + 2], wt[2 * k + 3]
    gap = (s1 - e0 <= _tau(s0, e0, eps16)) and math.isfinite(e0)
    return gap and not _sliver(s0, e0, eps16) and not _sliver(s1, e1, eps16)


@njit
def csg_hit(prog, start, count, ow, dw, tmin, L_kind, L_xf, L_par, K, ST, W, c, p):
    """first_hit of one CSG object's t-list: (t, leaf, part, sign); inf, -1, -1, 1 on a miss."""
    st_t, st_l, st_p, st_s, st_n = ST
    eps16 = REGULARISE_ULPS * (K[3] / 4.0)
    sp = 0
    q = start
    while q < start + count:
        code = prog[q, 0]
        if prog[q, 2] >= 0 and (st_n[sp - 1] == 0 or st_t[sp - 1, 0] == np.inf):
            # An empty left operand of an intersection or difference: so is the result.
            st_n[sp - 1] = 0
            q = start + prog[q, 2] + 1
            continue
        if code == PUSH:
            leaf = prog[q, 1]
            t0, t1, p0, p1 = _leaf_pair(leaf, ow, dw, L_kind, L_xf, L_par, K, c, p)
            st_t[sp, 0], st_t[sp, 1] = t0, t1
            # TList.from_intervals: an endpoint names its leaf where it is finite or has a part.
            st_l[sp, 0] = leaf if (math.isfinite(t0) or p0 >= 0) else -1
            st_l[sp, 1] = leaf if (math.isfinite(t1) or p1 >= 0) else -1
            st_p[sp, 0], st_p[sp, 1] = p0, p1
            st_s[sp, 0], st_s[sp, 1] = 1, 1
            st_n[sp] = 2
            sp += 1
        else:
            _combine(code, st_t, st_l, st_p, st_s, st_n, sp - 2, sp - 1, sp - 2, W, eps16)
            sp -= 1
        q += 1
    r = sp - 1
    for j in range(st_n[r]):
        t = st_t[r, j]
        if t > tmin:
            if math.isfinite(t):
                return t, st_l[r, j], st_p[r, j], st_s[r, j]
            break
    return np.inf, -1, -1, 1


def csg_program(tree) -> list | None:
    """Postfix rows (code, arg, skip) of an engine CSG tree, or None where a leaf is not compiled."""
    ops = {"union": UNION, "intersection": INTERSECTION, "difference": DIFFERENCE}
    rows: list = []

    def emit(node) -> bool:
        if hasattr(node, "op"):
            for i, ch in enumerate(node.children):
                first = len(rows)
                if not emit(ch):
                    return False
                if i:
                    rows.append([ops[node.op], 0, -1])
                    if node.op != "union":
                        rows[first][2] = len(rows) - 1
            return True
        sh = node.shape
        if sh.kind not in ("sphere", "cube", "plane") and not (sh.kind == "tapered_cylinder" and not sh.open):
            return False
        rows.append([PUSH, node.index, -1])
        return True

    return [tuple(r) for r in rows] if emit(tree) else None
