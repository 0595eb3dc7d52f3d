"""Compiled primitive tests: the numpy formulas of tracer.shapes, one ray at a time.

Each function mirrors one method of tracer/shapes.py operation for operation
(same stable discriminant, same slab, same watertight triangle test, same
order of additions), so that float64 results agree with the numpy reference
bit for bit wherever the libraries do. ``one`` is 1 in the working dtype:
constants are built from it so that float32 rays stay float32, as in numpy.
Object-space rays arrive as scalars (ox, oy, oz, dx, dy, dz). ``K`` is the
tuple (zero, one, inf, 4 eps) in the working dtype, then True for float64: no float64 literal may
touch a float32 value, or numba would widen it and round differently.
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import njit

INF = np.inf


@njit
def fmin(a, b):
    # np.fmin: a NaN operand is ignored.
    if a != a:
        return b
    if b != b:
        return a
    return a if a <= b else b


@njit
def fmax(a, b):
    if a != a:
        return b
    if b != b:
        return a
    return a if a >= b else b


@njit
def dot3(x0, x1, x2, y0, y1, y2, pairwise):
    """np.einsum("ij,ij->i") for one row, in its order of additions: float64 rows go
    through two-lane SIMD, (x0 y0 + x2 y2) + x1 y1; float32 rows left to right (measured)."""
    if pairwise:
        return (x0 * y0 + x2 * y2) + x1 * y1
    return (x0 * y0 + x1 * y1) + x2 * y2


@njit(inline="always")
def roots_from_disc(a, b, c, disc, K):
    """roots._roots_from_disc (tracer/roots.py) for one ray: (t0, t1), inf where no root."""
    INF = K[2]
    real = disc >= 0
    sq = math.sqrt(disc if real else K[0])
    q = -(b + (sq if b >= 0 else -sq))
    r0 = q / a
    r1 = c / q
    if q == 0:
        r1 = r0
    t0 = fmin(r0, r1)
    t1 = fmax(r0, r1)
    if (not real) or not math.isfinite(t0):
        t0 = INF
    if (not real) or not math.isfinite(t1):
        t1 = INF
    if (not math.isfinite(t0)) and math.isfinite(t1):
        return t1, INF
    return t0, t1


@njit(inline="always")
def sphere_roots(ox, oy, oz, dx, dy, dz, K):
    one = K[1]
    pw = K[4]
    a = dot3(dx, dy, dz, dx, dy, dz, pw)
    b = dot3(ox, oy, oz, dx, dy, dz, pw)
    c = dot3(ox, oy, oz, ox, oy, oz, pw) - one
    # Closest-approach discriminant (Haines et al., RTG ch. 7), as Sphere._roots.
    s = b / a
    fx = ox - s * dx
    fy = oy - s * dy
    fz = oz - s * dz
    disc = a * (one - dot3(fx, fy, fz, fx, fy, fz, pw))
    return roots_from_disc(a, b, c, disc, K)


@njit(inline="always")
def sphere_hit(ox, oy, oz, dx, dy, dz, tmin, K):
    t0, t1 = sphere_roots(ox, oy, oz, dx, dy, dz, K)
    t = t0 if t0 > tmin else (t1 if t1 > tmin else K[2])
    return t, (0 if math.isfinite(t) else -1)


@njit
def _slab_axis(o, d, lo, hi, K):
    # One axis of shapes.slab: (t_lo, t_hi), a zero direction handled explicitly.
    INF = K[2]
    if d == 0:
        inside = (o >= lo) and (o <= hi)
        return (-INF, INF) if inside else (INF, -INF)
    inv = K[1] / d
    ta = (lo - o) * inv
    tb = (hi - o) * inv
    return fmin(ta, tb), fmax(ta, tb)


# _AXIS_SIDE_TO_FACE of shapes.py: [axis][side (0 low, 1 high)]
@njit(inline="always")
def cube_slabs(ox, oy, oz, dx, dy, dz, lo, hi, K):
    """The cube's entry and exit: (axis, t, d along it) of the latest entry and the earliest exit.

    argmax / argmin over the three slabs, the first axis winning ties (Cube._faces);
    shared by the closest-hit test and the CSG t-lists.
    """
    l0, h0 = _slab_axis(ox, dx, lo, hi, K)
    l1, h1 = _slab_axis(oy, dy, lo, hi, K)
    l2, h2 = _slab_axis(oz, dz, lo, hi, K)
    an, tn, dn = 0, l0, dx
    if l1 > tn:
        an, tn, dn = 1, l1, dy
    if l2 > tn:
        an, tn, dn = 2, l2, dz
    af, tf, df = 0, h0, dx
    if h1 < tf:
        af, tf, df = 1, h1, dy
    if h2 < tf:
        af, tf, df = 2, h2, dz
    return an, tn, dn, af, tf, df


@njit
def _face(axis, high):
    if axis == 0:
        return 2 if high else 3
    if axis == 1:
        return 0 if high else 1
    return 4 if high else 5


@njit(inline="always")
def cube_pair(ox, oy, oz, dx, dy, dz, K):
    """Cube._faces for one ray: (t entry, t exit widened by 4 eps, entry face, exit face, hit).

    Shared by the closest-hit test (cube_hit) and the CSG t-lists (csgk._leaf_pair).
    """
    one = K[1]
    INF = K[2]
    an, tn, dn, af, tf, df = cube_slabs(ox, oy, oz, dx, dy, dz, -one, one, K)
    sg = one if tf > 0 else (-one if tf < 0 else (K[0] if tf == 0 else tf))
    tf = tf * (one + K[3] * sg)
    hit = (tn <= tf) and math.isfinite(tn) and math.isfinite(tf)
    return (tn if hit else INF), (tf if hit else INF), _face(an, dn < 0), _face(af, df > 0), hit


@njit(inline="always")
def cube_hit(ox, oy, oz, dx, dy, dz, tmin, K):
    t0, t1, face_n, face_f, hit = cube_pair(ox, oy, oz, dx, dy, dz, K)
    first = t0 > tmin
    t = t0 if first else (t1 if t1 > tmin else K[2])
    if not math.isfinite(t):
        return t, -1
    return t, (face_n if first else face_f)


@njit(inline="always")
def cylinder_candidates(ox, oy, oz, dx, dy, dz, s, zt):
    """TaperedCylinder.candidates for one float64 object-space ray: t of (side, side, base, cap), inf-padded.

    Shared by the closest-hit test (cylinder_hit) and the CSG t-lists (csgk._leaf_pair).
    """
    e = (s - 1.0) * dz
    F = 1.0 + (s - 1.0) * oz
    A = dx * dx + dy * dy - e * e
    B = ox * dx + oy * dy - F * e
    C = ox * ox + oy * oy - F * F
    t0, t1 = roots_from_disc(A, B, C, B * B - A * C, (0.0, 1.0, INF, 0.0, True))
    z = oz + dz * t0
    if not ((z >= -zt) and (z <= 1 + zt) and math.isfinite(t0)):
        t0 = INF
    z = oz + dz * t1
    if not ((z >= -zt) and (z <= 1 + zt) and math.isfinite(t1)):
        t1 = INF
    return t0, t1, _disk(ox, oy, oz, dx, dy, dz, 0.0, 1.0), _disk(ox, oy, oz, dx, dy, dz, 1.0, s)


@njit
def _disk(ox, oy, oz, dx, dy, dz, zc, rad):
    # The base (z = 0, radius 1) or the cap (z = 1, radius s): its t, or inf.
    tc = (zc - oz) / dz
    x = ox + dx * tc
    y = oy + dy * tc
    ok = math.isfinite(tc) and (x * x + y * y <= rad * rad) and (rad > 0)
    return tc if ok else INF


@njit
def cylinder_hit(ox, oy, oz, dx, dy, dz, tmin, s, is_open, zt, scratch, K):
    """TaperedCylinder.candidates + Shape.hit: solved in float64, t rounded to the working dtype."""
    cand = cylinder_candidates(float(ox), float(oy), float(oz), float(dx), float(dy), float(dz), s, zt)
    best = K[2]
    part = -1
    # Columns in the numpy order (side, side, base, cap): argmin keeps the first minimum.
    for k in range(2 if is_open else 4):
        scratch[0] = cand[k]
        c = scratch[0]
        if c > tmin and c < best:
            best, part = c, max(k - 1, 0)
    return best, part


@njit
def plane_hit(o0, o1, o2, d0, d1, d2, X, l, tmin, K):
    """Engine._object_hit's plane path: one row of M^-1 (X[l]: (3, 4) in the working dtype)."""
    oy = o0 * X[l, 1, 0] + o1 * X[l, 1, 1] + o2 * X[l, 1, 2] + X[l, 1, 3]
    dy = d0 * X[l, 1, 0] + d1 * X[l, 1, 1] + d2 * X[l, 1, 2]
    t = -oy / dy
    if math.isfinite(t) and t > tmin:
        return t, 0
    return K[2], -1


@njit
def to_object(o0, o1, o2, X, l):
    """tracer.transforms.transform_points for one point (X[l]: (3, 4), same dtype; no view is made)."""
    x = o0 * X[l, 0, 0] + o1 * X[l, 0, 1] + o2 * X[l, 0, 2] + X[l, 0, 3]
    y = o0 * X[l, 1, 0] + o1 * X[l, 1, 1] + o2 * X[l, 1, 2] + X[l, 1, 3]
    z = o0 * X[l, 2, 0] + o1 * X[l, 2, 1] + o2 * X[l, 2, 2] + X[l, 2, 3]
    return x, y, z


@njit
def to_object_vec(d0, d1, d2, X, l):
    x = d0 * X[l, 0, 0] + d1 * X[l, 0, 1] + d2 * X[l, 0, 2]
    y = d0 * X[l, 1, 0] + d1 * X[l, 1, 1] + d2 * X[l, 1, 2]
    z = d0 * X[l, 2, 0] + d1 * X[l, 2, 1] + d2 * X[l, 2, 2]
    return x, y, z


@njit
def _edge_ok(e, ex, ey):
    top_left = (ey < 0) or ((ey == 0) and (ex > 0))
    return (e > 0) or ((e == 0) and top_left)


@njit(inline="always")
def triangle_t(ax0, ay0, az0, bx0, by0, bz0, cx0, cy0, cz0, kx, ky, kz, sx, sy, sz, o, K):
    """Mesh._test for one ray and one triangle (vertices in the working dtype); inf on a miss.

    Watertight (Woop, Benthin and Wald 2013) with the top-left rule, as the numpy code.
    """
    va = (ax0 - o[0], ay0 - o[1], az0 - o[2])
    vb = (bx0 - o[0], by0 - o[1], bz0 - o[2])
    vc = (cx0 - o[0], cy0 - o[1], cz0 - o[2])
    ax = va[kx] - sx * va[kz]
    ay = va[ky] - sy * va[kz]
    az = sz * va[kz]
    bx = vb[kx] - sx * vb[kz]
    by = vb[ky] - sy * vb[kz]
    bz = sz * vb[kz]
    cx = vc[kx] - sx * vc[kz]
    cy = vc[ky] - sy * vc[kz]
    cz = sz * vc[kz]
    u = cx * by - cy * bx
    v = ax * cy - ay * cx
    w = bx * ay - by * ax
    det = u + v + w
    one = K[1]
    flip = -one if det < 0 else one
    u, v, w = u * flip, v * flip, w * flip
    inside = (_edge_ok(u, (cx - bx) * flip, (cy - by) * flip) and _edge_ok(v, (ax - cx) * flip, (ay - cy) * flip)
              and _edge_ok(w, (bx - ax) * flip, (by - ay) * flip))
    u, v, w = u * flip, v * flip, w * flip
    if not inside or det == 0:
        return K[2]
    t = (u * az + v * bz + w * cz) / det
    return t if math.isfinite(t) else K[2]


@njit
def ray_space(dx, dy, dz, K):
    """Mesh._ray_space for one ray: (kx, ky, kz, sx, sy, sz)."""
    ax, ay, az = abs(dx), abs(dy), abs(dz)
    kz = 0
    m = ax
    if ay > m:
        kz, m = 1, ay
    if az > m:
        kz = 2
    kx = (kz + 1) % 3
    ky = (kx + 1) % 3
    dd = (dx, dy, dz)
    dzz = dd[kz]
    if dzz < 0:
        kx, ky = ky, kx
    return kx, ky, kz, dd[kx] / dzz, dd[ky] / dzz, K[1] / dzz
