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
   op(inside A, inside B) changes. Every list is sorted, so numpy's stable
   sort of the two side by side is a two-way merge: one pass, with the
   counting in the same loop (the insertion sort it replaces cost 60 % more
   per CSG ray, and the result is the same, bit for bit);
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
from .prims import cube_pair, cylinder_candidates, sphere_roots, to_object, to_object_vec

__all__ = ["csg_hit", "csg_program"]

SPHERE, CUBE, CYLINDER, TORUS, PLANE, MESH = 0, 1, 2, 3, 4, 5
PUSH, UNION, INTERSECTION, DIFFERENCE = 0, 1, 2, 3
REGULARISE_ULPS = 16  # tracer.csg.REGULARISE_ULPS


@njit(inline="always")
def _pair2(c0, c1, q0, q1, eps4):
    """Shape.intervals of a convex solid from two candidates (t, part): (t0, t1, part0, part1).

    The first crossing (argmin, the first column winning ties) and the last finite
    one (argmax over the finite candidates, -inf standing in for the others); a
    touch (t1 - t0 <= 4 eps |t1|) or no finite entry is a miss.
    """
    # Two more columns at +inf change neither the argmin (ties keep the first) nor the finite argmax.
    return _pair4(c0, c1, np.inf, np.inf, q0, q1, -1, -1, eps4)


@njit(inline="always")
def _pair4(c0, c1, c2, c3, q0, q1, q2, q3, eps4):
    """:func:`_pair2` for four candidates (the closed cylinder's side, side, base, cap)."""
    t0, p0 = c0, q0
    if c1 < t0:
        t0, p0 = c1, q1
    if c2 < t0:
        t0, p0 = c2, q2
    if c3 < t0:
        t0, p0 = c3, q3
    t1 = c0 if math.isfinite(c0) else -np.inf
    p1 = q0
    v = c1 if math.isfinite(c1) else -np.inf
    if v > t1:
        t1, p1 = v, q1
    v = c2 if math.isfinite(c2) else -np.inf
    if v > t1:
        t1, p1 = v, q2
    v = c3 if math.isfinite(c3) else -np.inf
    if v > t1:
        t1, p1 = v, q3
    if (not math.isfinite(t0)) or not (t1 - t0 > eps4 * abs(t1)):
        return np.inf, np.inf, -1, -1
    return t0, t1, p0, p1


@njit(inline="always")
def _part(t, part):
    return part if math.isfinite(t) else -1


@njit(inline="always")
def _leaf_pair(leaf, ow, dw, L_kind, L_xf, L_par, K):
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
        return _pair2(t0, t1, _part(t0, 0), _part(t1, 0), eps4)
    if kind == CUBE:
        tn, tf, face_n, face_f, hit = cube_pair(ox, oy, oz, dx, dy, dz, K)
        if hit:
            return _pair2(tn, tf, face_n, face_f, eps4)
        return INF, INF, -1, -1
    # CYLINDER (closed): TaperedCylinder.candidates, columns side, side, base, cap.
    c0, c1, c2, c3 = cylinder_candidates(ox, oy, oz, dx, dy, dz, L_par[leaf, 0], L_par[leaf, 2])
    return _pair4(c0, c1, c2, c3, _part(c0, 0), _part(c1, 0), _part(c2, 1), _part(c3, 2), eps4)


@njit(inline="always")
def _combine(op, st_t, st_l, st_p, st_s, st_n, a, b, out, W, eps16):
    """csg.combine + _regularise of stack rows a and b into row out (may equal a)."""
    na = st_n[a]
    nb = st_n[b]
    wt, wl, wp, ws = W[0], W[1], W[2], W[3]
    sb = -1 if op == DIFFERENCE else 1
    # Stages 1 and 2 in one pass: both lists are sorted, so numpy's stable sort of
    # the two side by side (ties: the left operand first) is a merge; inside
    # counting per operand along it, an endpoint kept where op's status changes.
    ja = 0
    jb = 0
    ca = 0
    cb = 0
    prev = False
    n = 0
    while ja < na or jb < nb:
        if ja < na and (jb >= nb or not (st_t[a, ja] > st_t[b, jb])):
            t, lf, pt, sg = st_t[a, ja], st_l[a, ja], st_p[a, ja], st_s[a, ja]
            ca += 1 if ja % 2 == 0 else -1
            ja += 1
        else:
            t, lf, pt, sg = st_t[b, jb], st_l[b, jb], st_p[b, jb], sb * st_s[b, jb]
            cb += 1 if jb % 2 == 0 else -1
            jb += 1
        if op == UNION:
            stv = ca > 0 or cb > 0
        elif op == INTERSECTION:
            stv = ca > 0 and cb > 0
        else:
            stv = ca > 0 and not cb > 0
        if stv != prev:
            wt[n], wl[n], wp[n], ws[n] = t, lf, pt, sg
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


@njit(inline="always")
def csg_hit(prog, start, count, ow, dw, tmin, L_kind, L_xf, L_par, K, ST, W):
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
            t0, t1, p0, p1 = _leaf_pair(leaf, ow, dw, L_kind, L_xf, L_par, K)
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
