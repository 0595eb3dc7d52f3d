"""The exact oracle: ray/primitive answers in 50-digit arithmetic.

The oracle is fed the *exact binary values* of the float inputs
(``mpmath.mpf(float(x))`` and ``fractions.Fraction(float(x))`` are exact), so
that a comparison against it measures the tracer's algorithm and not the
rounding of the scene description (catalogue section 1).

* Linear primitives (cube, plane, mesh) and linear predicates (slabs, triangle
  edge signs) are decided with exact rationals (:class:`fractions.Fraction`);
  their answers are exact.
* Curved primitives (sphere, tapered cylinder, torus) use a private mpmath
  context at 50 significant digits (:data:`DPS`). The inverse transform is
  computed exactly (rationals, adjugate over determinant) from the float matrix
  entries and only then rounded to 50 digits; it is never taken from numpy.
* Torus roots are isolated by recursive derivative splitting (quartic -> cubic
  -> quadratic, each monotone piece solved by safeguarded Newton), after moving
  the origin to the ray's closest approach to the centre and normalising the
  direction. A real root is counted only where the quartic changes sign, so a
  double root is a touch, not a hit.

Conventions (shared by every function here)
--------------------------------------------
* Rays are ``o + t d`` in world space, ``d`` not normalised; a primitive with
  transform M is met where ``M^-1 o + t M^-1 d`` meets the object-space
  primitive (same t). Object-space definitions: sphere ``|p| = 1``; cube
  ``|x|, |y|, |z| <= 1``; tapered cylinder ``x^2 + y^2 = (1 + (s-1) z)^2`` for
  ``0 <= z <= 1`` with base disc at z = 0 (radius 1) and cap disc at z = 1
  (radius s) unless open; torus about the y axis
  ``(sqrt(x^2 + z^2) - R)^2 + y^2 = r^2``; plane ``y = 0``, inside ``y < 0``;
  mesh: triangles (world normal from the winding, ``(b - a) x (c - a)``).
* Solids are regularised (closure of the interior): a ray that only touches a
  solid (tangent, a double root, a line through a box corner) does not hit it,
  and zero-length intervals never appear. ``margin`` is then 0 or tiny.
* Along a line, a solid is a sorted list of disjoint entry/exit intervals
  (``intervals``); its surface crossings are their finite endpoints. Open
  surfaces (an open tapered cylinder, a mesh that is not closed) have no
  intervals, only crossings.
* A hit is the nearest crossing with ``t > t_min`` (strict).
* Outputs on misses: ``t = inf``, ``P`` and ``N`` are NaN.
* Ties at a box edge (two faces give the same entry t) take the first axis in
  x, y, z order; a cylinder rim takes the disc; the cone apex (s = 0, where the
  side gradient vanishes) takes the axis normal (0, 0, 1).

The oracle is deliberately slow and simple: one Python loop over rays. See
:func:`benchmark` for rays per second.
"""

from __future__ import annotations

import math
import time
from fractions import Fraction

import numpy as np
from mpmath.ctx_mp import MPContext
from mpmath.libmp import to_float

__all__ = [
    "DPS",
    "mp",
    "exact_hits",
    "exact_csg",
    "exact_scene_hits",
    "exact_shadow",
    "exact_refraction",
    "exact_slab",
    "exact_inverse",
    "benchmark",
]

#: Significant decimal digits of the oracle's arithmetic.
DPS = 50

#: The oracle's private mpmath context (the global ``mpmath.mp`` is untouched).
mp = MPContext()
mp.dps = DPS

_INF = math.inf
_MPF = mp.mpf
_TOL = mp.mpf(2) ** (-(mp.prec - 12))  # relative convergence tolerance of root polishing


def _f2f(x) -> float:
    """Nearest float64 of an exact value (Fraction, mpf, int or float)."""
    if isinstance(x, float):
        return x
    if isinstance(x, Fraction):
        try:
            return float(x)
        except OverflowError:
            return math.copysign(_INF, x)
    if isinstance(x, int):
        return float(x)
    return to_float(x._mpf_, rnd="n")


def _to_mp(x):
    return x if isinstance(x, _MPF) else _MPF(x)


# ---------------------------------------------------------------------------
# transforms
# ---------------------------------------------------------------------------


def _adjugate_inverse(A):
    """Exact inverse and determinant of a 3x3 matrix of Fractions."""
    (a, b, c), (d, e, f), (g, h, i) = A
    co = [
        [e * i - f * h, c * h - b * i, b * f - c * e],
        [f * g - d * i, a * i - c * g, c * d - a * f],
        [d * h - e * g, b * g - a * h, a * e - b * d],
    ]
    det = a * co[0][0] + b * co[1][0] + c * co[2][0]
    if det == 0:
        raise ValueError("the transform is singular (its linear part has determinant 0)")
    return [[x / det for x in row] for row in co], det


def exact_inverse(m) -> list:
    """The exact inverse of an affine 4x4 float matrix, as a 4x4 list of Fractions.

    Parameters
    ----------
    m : (4, 4) array_like of float
        Affine (last row ``0 0 0 1``) and invertible.

    Returns
    -------
    list of list of Fraction
        ``M^-1`` exactly.
    """
    x = _Xform(m)
    inv = [row[:] + [-sum(row[j] * x.Tf[j] for j in range(3))] for row in x.Ainv_f]
    return inv + [[Fraction(0), Fraction(0), Fraction(0), Fraction(1)]]


class _Xform:
    """An affine world_from_object transform with its exact inverse."""

    def __init__(self, m):
        m = np.asarray(m, dtype=float)
        if m.shape != (4, 4):
            raise ValueError(f"expected a 4x4 matrix, got shape {m.shape}")
        if not np.array_equal(m[3], [0.0, 0.0, 0.0, 1.0]):
            raise ValueError("expected an affine matrix (last row 0 0 0 1)")
        if not np.all(np.isfinite(m)):
            raise ValueError("the transform has non-finite entries")
        self.m = m
        self.Af = [[Fraction(float(m[i, j])) for j in range(3)] for i in range(3)]
        self.Tf = [Fraction(float(m[i, 3])) for i in range(3)]
        self.Ainv_f, self.det = _adjugate_inverse(self.Af)
        self.Ainv = [[_MPF(x) for x in row] for row in self.Ainv_f]
        self.T = [_MPF(float(m[i, 3])) for i in range(3)]
        self.diag = all(self.Ainv_f[i][j] == 0 for i in range(3) for j in range(3) if i != j)
        self.no_shift = all(t == 0 for t in self.Tf)
        self.det_sign = 1 if self.det > 0 else -1

    def obj_mp(self, o, d):
        """Object-space origin and direction (6 mpf) of a world ray."""
        T = self.T
        if self.no_shift:
            px, py, pz = _MPF(o[0]), _MPF(o[1]), _MPF(o[2])
        else:
            px, py, pz = _MPF(o[0]) - T[0], _MPF(o[1]) - T[1], _MPF(o[2]) - T[2]
        qx, qy, qz = _MPF(d[0]), _MPF(d[1]), _MPF(d[2])
        M = self.Ainv
        if self.diag:
            a, b, c = M[0][0], M[1][1], M[2][2]
            return (a * px, b * py, c * pz), (a * qx, b * qy, c * qz)
        r0, r1, r2 = M
        return ((r0[0] * px + r0[1] * py + r0[2] * pz, r1[0] * px + r1[1] * py + r1[2] * pz,
                 r2[0] * px + r2[1] * py + r2[2] * pz),
                (r0[0] * qx + r0[1] * qy + r0[2] * qz, r1[0] * qx + r1[1] * qy + r1[2] * qz,
                 r2[0] * qx + r2[1] * qy + r2[2] * qz))

    def obj_frac(self, o, d):
        """Object-space origin and direction, exact (6 Fractions)."""
        T = self.Tf
        px, py, pz = Fraction(o[0]) - T[0], Fraction(o[1]) - T[1], Fraction(o[2]) - T[2]
        qx, qy, qz = Fraction(d[0]), Fraction(d[1]), Fraction(d[2])
        M = self.Ainv_f
        if self.diag:
            a, b, c = M[0][0], M[1][1], M[2][2]
            return (a * px, b * py, c * pz), (a * qx, b * qy, c * qz)
        r0, r1, r2 = M
        return ((r0[0] * px + r0[1] * py + r0[2] * pz, r1[0] * px + r1[1] * py + r1[2] * pz,
                 r2[0] * px + r2[1] * py + r2[2] * pz),
                (r0[0] * qx + r0[1] * qy + r0[2] * qz, r1[0] * qx + r1[1] * qy + r1[2] * qz,
                 r2[0] * qx + r2[1] * qy + r2[2] * qz))

    def normal_world(self, n):
        """World unit normal ``M^-T n`` (3 mpf) of an object-space normal ``n``."""
        M = self.Ainv
        n0, n1, n2 = _to_mp(n[0]), _to_mp(n[1]), _to_mp(n[2])
        w = [M[0][i] * n0 + M[1][i] * n1 + M[2][i] * n2 for i in range(3)]
        s = mp.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
        if not s:
            return [mp.nan, mp.nan, mp.nan]
        return [w[0] / s, w[1] / s, w[2] / s]


# ---------------------------------------------------------------------------
# per-ray results
# ---------------------------------------------------------------------------


class _Line:
    """One primitive (or CSG node) along one line.

    ``pieces``: list of ``(t_in, t_out, src_in, src_out)`` sorted and disjoint,
    each end a Fraction, mpf or +-inf float; ``src`` is ``(line, tag, flip)`` or
    None for an infinite end. ``None`` for open surfaces. ``cross``: crossings
    ``(t, src)`` of an open surface. ``margin``: float.
    """

    __slots__ = ("prim", "obj", "pieces", "cross", "margin")

    def __init__(self, prim, obj=None):
        self.prim = prim
        self.obj = obj
        self.pieces = []
        self.cross = None
        self.margin = 0.0

    def crossings(self):
        if self.pieces is None:
            return self.cross or []
        out = []
        for lo, hi, s_lo, s_hi in self.pieces:
            if s_lo is not None:
                out.append((lo, s_lo))
            if s_hi is not None:
                out.append((hi, s_hi))
        return out


def _src_normal(src, t):
    line, tag, flip = src
    n = line.prim.normal_world(line, tag, t)
    return [-x for x in n] if flip else n


# ---------------------------------------------------------------------------
# primitives
# ---------------------------------------------------------------------------


class _Prim:
    kind = "primitive"
    solid = True

    def __init__(self, node_shape, m, params, leaf):
        self.x = _Xform(m)
        self.params = params
        self.leaf = leaf

    def normal_world(self, line, tag, t):
        return self.x.normal_world(self.normal_obj(line, tag, t))

    def leaves(self):
        return [self]


class _Sphere(_Prim):
    kind = "sphere"

    def line(self, o, d, t_min):
        (ox, oy, oz), (dx, dy, dz) = self.x.obj_mp(o, d)
        L = _Line(self, (ox, oy, oz, dx, dy, dz))
        a = dx * dx + dy * dy + dz * dz
        if not a:
            raise ValueError("zero ray direction")
        k = (ox * dx + oy * dy + oz * dz) / a
        fx, fy, fz = ox - k * dx, oy - k * dy, oz - k * dz
        m = 1 - (fx * fx + fy * fy + fz * fz)  # 1 - p^2/r^2, p = distance of the line from the centre
        L.margin = _f2f(m)
        if m > 0:
            h = mp.sqrt(m / a)
            L.pieces = [(-k - h, -k + h, (L, 0, False), (L, 0, False))]
        return L

    def normal_obj(self, line, tag, t):
        ox, oy, oz, dx, dy, dz = line.obj
        return [ox + t * dx, oy + t * dy, oz + t * dz]


class _Cube(_Prim):
    kind = "cube"
    _normals = [(-1, 0, 0), (1, 0, 0), (0, -1, 0), (0, 1, 0), (0, 0, -1), (0, 0, 1)]

    def line(self, o, d, t_min):
        O, D = self.x.obj_frac(o, d)
        L = _Line(self)
        lo, hi, tag_lo, tag_hi = -_INF, _INF, None, None
        outside = 0
        for i in range(3):
            oi, di = O[i], D[i]
            if di == 0:
                if oi < -1 or oi > 1:
                    outside = max(outside, abs(oi) - 1)
                continue
            ta, tb = (-1 - oi) / di, (1 - oi) / di
            if ta <= tb:
                near, far, tn, tf = ta, tb, 2 * i, 2 * i + 1
            else:
                near, far, tn, tf = tb, ta, 2 * i + 1, 2 * i
            if near > lo:
                lo, tag_lo = near, tn
            if far < hi:
                hi, tag_hi = far, tf
        if lo == -_INF and hi == _INF and not outside:
            raise ValueError("zero ray direction")
        if outside:
            L.margin = -float(outside)
            return L
        dn = math.sqrt(float(D[0] * D[0] + D[1] * D[1] + D[2] * D[2]))
        L.margin = float(hi - lo) * dn  # signed object-space chord of the line
        if lo < hi:
            L.pieces = [(lo, hi, (L, tag_lo, False), (L, tag_hi, False))]
        return L

    def normal_obj(self, line, tag, t):
        return self._normals[tag]


class _Plane(_Prim):
    kind = "plane"

    def line(self, o, d, t_min):
        O, D = self.x.obj_frac(o, d)
        L = _Line(self)
        y, dy = O[1], D[1]
        dn = math.sqrt(float(D[0] * D[0] + D[1] * D[1] + D[2] * D[2]))
        if dn == 0:
            raise ValueError("zero ray direction")
        L.margin = abs(float(dy)) / dn  # sine of the angle between the ray and the plane
        if dy > 0:
            L.pieces = [(-_INF, -y / dy, None, (L, 0, False))]
        elif dy < 0:
            L.pieces = [(-y / dy, _INF, (L, 0, False), None)]
        elif y <= 0:
            L.pieces = [(-_INF, _INF, None, None)]
        return L

    def normal_obj(self, line, tag, t):
        return (0, 1, 0)


def _quad_set(A, B, C):
    """The closed set {t : A t^2 + 2 B t + C <= 0} as intervals, and its transversal roots."""
    if A:
        disc = B * B - A * C
        if disc > 0:
            sq = mp.sqrt(disc)
            q = -(B + sq) if B >= 0 else -(B - sq)
            r1 = q / A
            r2 = C / q if q else r1
            if r1 > r2:
                r1, r2 = r2, r1
            if A > 0:
                return [(r1, r2, True, True)], [r1, r2]
            return [(-_INF, r1, False, True), (r2, _INF, True, False)], [r1, r2]
        if A > 0:
            return [], []
        return [(-_INF, _INF, False, False)], []
    if B:
        r = -C / (2 * B)
        if B > 0:
            return [(-_INF, r, False, True)], [r]
        return [(r, _INF, True, False)], [r]
    if C < 0:
        return [(-_INF, _INF, False, False)], []
    return [], []


class _TaperedCylinder(_Prim):
    kind = "tapered_cylinder"

    def __init__(self, shape, m, params, leaf):
        super().__init__(shape, m, params, leaf)
        self.s = _MPF(float(params.get("s", 1.0)))
        self.open = bool(params.get("open", False))
        self.solid = not self.open

    def line(self, o, d, t_min):
        (ox, oy, oz), (dx, dy, dz) = self.x.obj_mp(o, d)
        L = _Line(self, (ox, oy, oz, dx, dy, dz))
        if not (dx or dy or dz):
            raise ValueError("zero ray direction")
        k = self.s - 1
        F = 1 + k * oz
        e = k * dz
        A = dx * dx + dy * dy - e * e
        B = ox * dx + oy * dy - F * e
        C = ox * ox + oy * oy - F * F
        # the slab 0 <= z <= 1 along the line
        if dz:
            t0, t1 = -oz / dz, (1 - oz) / dz
            zlo, zhi, s_zlo, s_zhi = (t0, t1, 1, 2) if dz > 0 else (t1, t0, 2, 1)
        elif 0 <= oz <= 1:
            zlo, zhi, s_zlo, s_zhi = -_INF, _INF, None, None
        else:
            L.margin = -_f2f(-oz if oz < 0 else oz - 1)
            L.pieces = None if self.open else []
            if self.open:
                L.cross = []
            return L
        qset, roots = _quad_set(A, B, C)
        L.margin = self._margin(A, B, C, zlo, zhi, oz, dz, k)
        if self.open:
            L.pieces = None
            L.cross = [(r, (L, 0, False)) for r in roots if zlo <= r <= zhi]
            return L
        pieces = []
        for qlo, qhi, fin_lo, fin_hi in qset:
            # lower end: the larger of the two; a tie goes to the disc
            if qlo > zlo:
                lo, s_lo = qlo, (L, 0, False) if fin_lo else None
            else:
                lo, s_lo = zlo, (L, s_zlo, False) if s_zlo is not None else None
            if qhi < zhi:
                hi, s_hi = qhi, (L, 0, False) if fin_hi else None
            else:
                hi, s_hi = zhi, (L, s_zhi, False) if s_zhi is not None else None
            if lo < hi:
                pieces.append((lo, hi, s_lo, s_hi))
        L.pieces = pieces
        return L

    @staticmethod
    def _margin(A, B, C, zlo, zhi, oz, dz, k):
        # -q(t*) / radius(t*)^2 where q(t*) is the least value of the side
        # quadratic over the slab: 1 - rho^2 for a cylinder, like the sphere's.
        cands = []
        if A > 0:
            tv = -B / A
            if tv < zlo:
                tv = zlo
            elif tv > zhi:
                tv = zhi
            cands = [tv]
        else:
            cands = [t for t in (zlo, zhi) if not isinstance(t, float)]
            if not cands:
                cands = [_MPF(0)]
        best = None
        for tv in cands:
            qv = (A * tv + 2 * B) * tv + C
            if best is None or qv < best[0]:
                best = (qv, tv)
        qv, tv = best
        rad = 1 + k * (oz + tv * dz)
        r2 = rad * rad
        if r2 > 0:
            return _f2f(-qv / r2)
        return 0.0 if qv == 0 else _f2f(-qv)

    def normal_obj(self, line, tag, t):
        if tag == 1:
            return (0, 0, -1)
        if tag == 2:
            return (0, 0, 1)
        ox, oy, oz, dx, dy, dz = line.obj
        k = self.s - 1
        x, y, z = ox + t * dx, oy + t * dy, oz + t * dz
        nz = -k * (1 + k * z)
        if not (x or y or nz):
            return (0, 0, 1)  # the cone apex: the axis
        return [x, y, nz]


def _newton_float(fn, lo, hi, flo):
    """Bracketed Newton in float64: a starting point for the 50-digit polish."""
    neg_lo = flo < 0
    x = 0.5 * (lo + hi)
    for _ in range(200):
        fx, dfx = fn(x)
        if fx == 0.0:
            return x
        if (fx < 0) == neg_lo:
            lo = x
        else:
            hi = x
        xn = x - fx / dfx if dfx else 0.5 * (lo + hi)
        if not (lo < xn < hi):
            xn = 0.5 * (lo + hi)
        if xn == x or hi - lo <= 4e-16 * (abs(x) + 1e-300):
            return xn
        x = xn
    return x


def _solve_monotone(fn, lo, hi, flo, fhi, scale, fn_float=None):
    """The root of fn (value, derivative) on [lo, hi] where flo, fhi have opposite signs.

    A float64 bracketed Newton (``fn_float``) gives the start; the 50-digit
    safeguarded Newton keeps the exact bracket, so the float phase only saves time.
    """
    x = None
    if fn_float is not None:
        xf = _newton_float(fn_float, _f2f(lo), _f2f(hi), _f2f(flo))
        x = _MPF(xf)
    if x is None or not (lo < x < hi):
        x = lo - flo * (hi - lo) / (fhi - flo)
        if not (lo < x < hi):
            x = (lo + hi) / 2
    neg_lo = flo < 0
    for _ in range(400):
        fx, dfx = fn(x)
        if not fx:
            return x
        if (fx < 0) == neg_lo:
            lo = x
        else:
            hi = x
        tol = _TOL * (abs(x) + scale)
        if dfx:
            step = fx / dfx
            if abs(step) <= tol:
                return x  # converged to the working precision
            xn = x - step
            if not (lo < xn < hi):
                xn = (lo + hi) / 2
        else:
            xn = (lo + hi) / 2
        if hi - lo <= tol:
            return xn
        x = xn
    return x


class _Torus(_Prim):
    kind = "torus"

    def __init__(self, shape, m, params, leaf):
        super().__init__(shape, m, params, leaf)
        self.R = _MPF(float(params.get("major_radius", 1.0)))
        self.r = _MPF(float(params.get("minor_radius", 0.25)))
        if not (0 < self.r < self.R):
            raise ValueError("expected 0 < minor_radius < major_radius")

    def line(self, o, d, t_min):
        (ox, oy, oz), (dx, dy, dz) = self.x.obj_mp(o, d)
        L = _Line(self, (ox, oy, oz, dx, dy, dz))
        a = dx * dx + dy * dy + dz * dz
        if not a:
            raise ValueError("zero ray direction")
        R, r = self.R, self.r
        sa = mp.sqrt(a)
        t0 = -(ox * dx + oy * dy + oz * dz) / a
        # origin moved to the closest approach to the centre, unit direction (R2)
        px, py, pz = ox + t0 * dx, oy + t0 * dy, oz + t0 * dz
        ux, uy, uz = dx / sa, dy / sa, dz / sa
        c2 = px * px + py * py + pz * pz
        outer = R + r
        if c2 >= outer * outer:
            L.margin = _f2f(-(mp.sqrt(c2) - outer))
            return L
        R2 = R * R
        K = c2 + R2 - r * r
        alpha = ux * ux + uz * uz
        beta = px * ux + pz * uz
        gamma = px * px + pz * pz
        q2 = 2 * K - 4 * R2 * alpha
        q1 = -8 * R2 * beta
        q0 = K * K - 4 * R2 * gamma

        def f(u):
            u2 = u * u
            return (u2 + q2) * u2 + q1 * u + q0, (4 * u2 + 2 * q2) * u + q1

        def df(u):
            return (4 * u * u + 2 * q2) * u + q1, 12 * u * u + 2 * q2

        g2, g1, g0 = _f2f(q2), _f2f(q1), _f2f(q0)

        def f_float(u):
            u2 = u * u
            return (u2 + g2) * u2 + g1 * u + g0, (4 * u2 + 2 * g2) * u + g1

        def df_float(u):
            return (4 * u * u + 2 * g2) * u + g1, 12 * u * u + 2 * g2

        U = mp.sqrt(outer * outer - c2) * (1 + _TOL * 1024) + outer * _TOL * 1024
        # critical points of f: roots of the cubic f', split at the roots of f''
        br = [-U]
        if q2 < 0:
            w = mp.sqrt(-q2 / 6)
            if w < U:
                br += [-w, w]
        br.append(U)
        crit = []
        for a_, b_ in zip(br[:-1], br[1:]):
            fa, fb = df(a_)[0], df(b_)[0]
            if not fa:
                crit.append(a_)
            elif fa * fb < 0:
                crit.append(_solve_monotone(df, a_, b_, fa, fb, outer, df_float))
        crit = sorted(set(c for c in crit if -U < c < U))
        # real roots of f: one on each monotone piece with a sign change; a zero
        # exactly at a critical point is a root only where the sign changes there
        pts = [-U] + crit + [U]
        vals = [f(p)[0] for p in pts]
        roots = []
        for i in range(len(pts) - 1):
            fa, fb = vals[i], vals[i + 1]
            if fa * fb < 0:
                roots.append(_solve_monotone(f, pts[i], pts[i + 1], fa, fb, outer, f_float))
            elif not fb and i + 2 < len(pts) and fa * vals[i + 2] < 0:
                roots.append(pts[i + 1])
        ts = [t0 + u / sa for u in roots]
        if len(ts) % 2:
            raise ArithmeticError("torus oracle: odd root count")  # cannot happen: f > 0 at +-U
        L.pieces = [(ts[i], ts[i + 1], (L, 0, False), (L, 0, False)) for i in range(0, len(ts), 2)]
        if L.pieces:
            # margin: object-space chord of the first interval the ray reaches
            chosen = None
            for i in range(0, len(roots), 2):
                if ts[i + 1] > t_min:
                    chosen = i
                    break
            if chosen is None:
                chosen = len(roots) - 2
            L.margin = _f2f(roots[chosen + 1] - roots[chosen])
        else:
            # margin: minus the gap between the line and the tube, at the quartic's minima
            best = None
            for c in crit:
                x, y, z = px + c * ux, py + c * uy, pz + c * uz
                rho = mp.sqrt(x * x + z * z)
                gap = mp.sqrt((rho - R) ** 2 + y * y) - r
                if best is None or gap < best:
                    best = gap
            L.margin = -_f2f(best) if best is not None else 0.0
        return L

    def normal_obj(self, line, tag, t):
        ox, oy, oz, dx, dy, dz = line.obj
        x, y, z = ox + t * dx, oy + t * dy, oz + t * dz
        R2 = self.R * self.R
        s = x * x + y * y + z * z + R2 - self.r * self.r
        return [s * x - 2 * R2 * x, s * y, s * z - 2 * R2 * z]


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


class _Mesh(_Prim):
    """Triangles, tested exactly in world space (affine maps keep incidence and t).

    Edge signs are Pluecker side products computed once per undirected edge,
    so the two triangles sharing an edge see exact negatives (watertight).
    """

    kind = "mesh"

    def __init__(self, shape, m, params, leaf):
        super().__init__(shape, m, params, leaf)
        V = np.asarray(params["vertices"], dtype=float).reshape(-1, 3)
        F = np.asarray(params["faces"], dtype=np.int64).reshape(-1, 3)
        if len(F) and (F.min() < 0 or F.max() >= len(V)):
            raise ValueError("mesh face index out of range")
        A, T = self.x.Af, self.x.Tf
        W = []
        for v in V:
            vf = [Fraction(float(c)) for c in v]
            W.append(tuple(A[i][0] * vf[0] + A[i][1] * vf[1] + A[i][2] * vf[2] + T[i] for i in range(3)))
        self.W = W
        self.F = F
        self.edges = {}  # (i, j) with i < j -> (v_j - v_i, v_i x v_j)
        use = {}  # (i, j) with i < j -> [uses i->j, uses j->i]
        for f in F:
            for u, v in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0])):
                u, v = int(u), int(v)
                key = (u, v) if u < v else (v, u)
                use.setdefault(key, [0, 0])[0 if u < v else 1] += 1
                if key not in self.edges:
                    a, b = W[key[0]], W[key[1]]
                    self.edges[key] = ((b[0] - a[0], b[1] - a[1], b[2] - a[2]), _cross(a, b))
        # closed and consistently oriented: every edge used once each way
        self.closed = len(F) > 0 and all(c == [1, 1] for c in use.values())
        self.solid = self.closed
        self.n = []
        self.an = []
        for f in F:
            a, b, c = W[f[0]], W[f[1]], W[f[2]]
            n = _cross((b[0] - a[0], b[1] - a[1], b[2] - a[2]), (c[0] - a[0], c[1] - a[1], c[2] - a[2]))
            self.n.append(n)
            self.an.append(_dot(a, n))
        Wf = np.array([[float(c) for c in w] for w in W]).reshape(-1, 3)
        self.Wf = Wf
        if len(F):
            tri = Wf[F]
            self.cen = tri.mean(axis=1)
            self.rad = np.max(np.linalg.norm(tri - self.cen[:, None, :], axis=2), axis=1)
        else:
            self.cen = np.zeros((0, 3))
            self.rad = np.zeros(0)
        self._Wmp = None

    def _candidates(self, o, d):
        of = np.array([float(x) for x in o])
        df = np.array([float(x) for x in d])
        dn = np.linalg.norm(df)
        if dn == 0:
            raise ValueError("zero ray direction")
        rel = self.cen - of
        dist = np.linalg.norm(np.cross(rel, df), axis=1) / dn
        slack = 1e-9 * (np.linalg.norm(rel, axis=1) + self.rad) + 1e-300
        return np.nonzero(dist <= self.rad * (1 + 1e-9) + slack)[0]

    def line(self, o, d, t_min):
        L = _Line(self)
        cand = self._candidates(o, d)
        O = tuple(Fraction(x) for x in o)
        D = tuple(Fraction(x) for x in d)
        mom = _cross(O, D)
        side_cache = {}

        def side(u, v):
            key = (u, v) if u < v else (v, u)
            s = side_cache.get(key)
            if s is None:
                U, Vm = self.edges[key]
                s = _dot(D, Vm) + _dot(U, mom)
                side_cache[key] = s
            return s if u < v else -s

        hits = []
        best_miss = None
        on_edge = False
        for j in cand:
            a, b, c = (int(x) for x in self.F[j])
            s_ab, s_bc, s_ca = side(a, b), side(b, c), side(c, a)
            det = s_ab + s_bc + s_ca  # = d . ((b - a) x (c - a))
            if det == 0:
                continue  # parallel to the plane, or a degenerate triangle
            lam = min(s_bc / det, s_ca / det, s_ab / det)
            if lam < 0:
                if best_miss is None or lam > best_miss:
                    best_miss = lam
                continue
            if lam == 0:
                on_edge = True
            t = (self.an[j] - _dot(O, self.n[j])) / det
            hits.append((t, j, lam))
        hits.sort(key=lambda h: h[0])
        dedup = []
        for h in hits:
            if dedup and dedup[-1][0] == h[0]:
                continue
            dedup.append(h)
        if hits:
            L.margin = float(min(h[2] for h in hits))
        else:
            L.margin = float(best_miss) if best_miss is not None else -1.0
        cross = [(t, (L, j, False)) for t, j, _ in dedup]
        if not self.closed:
            L.pieces = None
            L.cross = cross
            return L
        if not on_edge and len(dedup) == len(hits) and len(cross) % 2 == 0:
            L.pieces = [(cross[i][0], cross[i + 1][0], cross[i][1], cross[i + 1][1])
                        for i in range(0, len(cross), 2)]
            return L
        # A crossing on an edge or vertex (or coinciding crossings): decide
        # inside/outside between crossings by an exact parity count from the
        # midpoint (falling back to the winding number).
        inside = []
        for i in range(len(cross) - 1):
            tm = (Fraction(cross[i][0]) + Fraction(cross[i + 1][0])) / 2
            inside.append(self._inside(tuple(O[k] + tm * D[k] for k in range(3))))
        pieces = []
        i = 0
        while i < len(inside):
            if inside[i]:
                j = i
                while j + 1 < len(inside) and inside[j + 1]:
                    j += 1
                pieces.append((cross[i][0], cross[j + 1][0], cross[i][1], cross[j + 1][1]))
                i = j + 1
            else:
                i += 1
        L.pieces = pieces
        return L

    _PROBES = ((0.5773502691896258, 0.4082482904638631, 0.7071067811865476),
               (-0.26726124191242440, 0.8017837257372732, 0.5345224838248488),
               (0.8164965809277261, -0.4082482904638631, -0.4082482904638631),
               (-0.6324555320336759, -0.3162277660168379, 0.7071067811865476),
               (0.1543033499620919, -0.9258200997725514, 0.3450327796711771))

    def _inside(self, P):
        """Exact point-in-closed-mesh test by the parity of a probe ray (P: Fractions, off the surface)."""
        for r in self._PROBES:
            R = tuple(Fraction(x) for x in r)
            mom = _cross(P, R)
            count = 0
            clean = True
            for j in self._candidates(P, r):
                a, b, c = (int(x) for x in self.F[j])
                s = []
                for u, v in ((a, b), (b, c), (c, a)):
                    key = (u, v) if u < v else (v, u)
                    U, Vm = self.edges[key]
                    x = _dot(R, Vm) + _dot(U, mom)
                    s.append(x if u < v else -x)
                det = s[0] + s[1] + s[2]
                if det == 0:
                    if not any(s):
                        continue  # a degenerate triangle
                    clean = False  # the probe runs in a triangle's plane: try another
                    break
                lam = min(x / det for x in s)
                if lam < 0:
                    continue
                if lam == 0:
                    clean = False  # the probe grazes an edge: try another
                    break
                if (self.an[j] - _dot(P, self.n[j])) / det > 0:
                    count += 1
            if clean:
                return count % 2 == 1
        return abs(self._winding([_MPF(x) for x in P])) > 0.5

    def _winding(self, p):
        if self._Wmp is None:
            self._Wmp = [[_MPF(c) for c in w] for w in self.W]
        W = self._Wmp
        total = _MPF(0)
        for f in self.F:
            a = [W[f[0]][k] - p[k] for k in range(3)]
            b = [W[f[1]][k] - p[k] for k in range(3)]
            c = [W[f[2]][k] - p[k] for k in range(3)]
            la, lb, lc = mp.sqrt(_dot(a, a)), mp.sqrt(_dot(b, b)), mp.sqrt(_dot(c, c))
            num = _dot(a, _cross(b, c))
            den = la * lb * lc + _dot(a, b) * lc + _dot(a, c) * lb + _dot(b, c) * la
            total += 2 * mp.atan2(num, den)
        return total / (4 * mp.pi)

    def normal_world(self, line, tag, t):
        n = self.n[tag]
        w = [_MPF(x) * self.x.det_sign for x in n]
        s = mp.sqrt(_dot(w, w))
        if not s:
            return [mp.nan, mp.nan, mp.nan]
        return [x / s for x in w]


# ---------------------------------------------------------------------------
# CSG
# ---------------------------------------------------------------------------

_OPS = {
    "union": lambda s: any(s),
    "intersection": lambda s: all(s),
    "difference": lambda s: s[0] and not any(s[1:]),
}


class _Csg:
    kind = "csg"
    solid = True

    def __init__(self, op, children):
        if op not in _OPS:
            raise ValueError(f"unknown CSG operation {op!r}")
        if not children:
            raise ValueError("a CSG node needs operands")
        for c in children:
            if not c.solid:
                raise ValueError(f"a CSG operand must be a closed solid, not an open {c.kind}")
        self.op = op
        self.children = children

    def leaves(self):
        return [leaf for c in self.children for leaf in c.leaves()]

    def line(self, o, d, t_min):
        lines = [c.line(o, d, t_min) for c in self.children]
        L = _Line(self)
        L.pieces = _combine(self.op, [l.pieces for l in lines])
        L.margin = min(abs(l.margin) for l in lines)
        return L


def _combine(op, lists):
    """Regularised Boolean combination of interval lists (closure of the interior)."""
    fn = _OPS[op]
    ends = []  # per operand: {value: (src_in, src_out)}
    values = set()
    conv = []
    for pieces in lists:
        cp = []
        e = {}
        for lo, hi, s_lo, s_hi in pieces:
            lo, hi = _to_mp(lo), _to_mp(hi)
            cp.append((lo, hi))
            if s_lo is not None:
                e.setdefault(lo, [None, None])[0] = s_lo
                values.add(lo)
            if s_hi is not None:
                e.setdefault(hi, [None, None])[1] = s_hi
                values.add(hi)
        conv.append(cp)
        ends.append(e)
    B = [mp.ninf] + sorted(values) + [mp.inf]
    states = []
    for j in range(len(B) - 1):
        a, b = B[j], B[j + 1]
        states.append([any(lo <= a and b <= hi for lo, hi in cp) for cp in conv])
    res = [fn(s) for s in states]
    flip_k = [op == "difference" and k > 0 for k in range(len(lists))]

    def source(j):
        # the operand whose change at B[j] alone changes the result
        x = B[j]
        left, right = states[j - 1], states[j]
        fallback = None
        for k in range(len(lists)):
            if x not in ends[k]:
                continue
            s_in, s_out = ends[k][x]
            if left[k] != right[k]:
                src = s_in if right[k] else s_out
                if src is None:
                    continue
                cand = (src[0], src[1], src[2] ^ flip_k[k])
                s = list(left)
                s[k] = right[k]
                if fn(s) != fn(left):
                    return cand
                if fallback is None:
                    fallback = cand
            elif fallback is None:
                src = s_in or s_out
                if src is not None:
                    fallback = (src[0], src[1], src[2] ^ flip_k[k])
        return fallback

    pieces = []
    j = 0
    while j < len(res):
        if res[j]:
            k = j
            while k + 1 < len(res) and res[k + 1]:
                k += 1
            lo, hi = B[j], B[k + 1]
            s_lo = source(j) if j > 0 else None
            s_hi = source(k + 1) if k + 1 < len(B) - 1 else None
            pieces.append((lo if j > 0 else -_INF, hi if k + 1 < len(B) - 1 else _INF, s_lo, s_hi))
            j = k + 1
        else:
            j += 1
    return pieces


# ---------------------------------------------------------------------------
# building from nodes or specs
# ---------------------------------------------------------------------------

_KINDS = {"sphere": _Sphere, "cube": _Cube, "plane": _Plane, "tapered_cylinder": _TaperedCylinder,
          "torus": _Torus, "mesh": _Mesh}


def _get(node, key, default=None):
    if isinstance(node, dict):
        return node.get(key, default)
    return getattr(node, key, default)


def _build(node, counter=None):
    """Internal oracle object of a tracer.scene.Node or a spec dict.

    A spec dict is ``{'shape', 'world_from_object' (4x4, default identity),
    'params' (dict), 'children' (list of specs, CSG only)}``; like Node, each
    child's world_from_object is already composed with its parents'.
    """
    if counter is None:
        counter = [0]
    shape = _get(node, "shape")
    if shape in _OPS:
        return _Csg(shape, [_build(c, counter) for c in (_get(node, "children") or [])])
    if shape not in _KINDS:
        raise ValueError(f"unknown shape {shape!r}")
    m = _get(node, "world_from_object")
    m = np.eye(4) if m is None else m
    params = _get(node, "params") or {}
    leaf = _get(node, "leaf_index", -1)
    if leaf is None or leaf < 0:
        leaf = counter[0]
    counter[0] += 1
    return _KINDS[shape](shape, m, params, leaf)


_CACHE: dict = {}


def _prepare(node):
    """Build the oracle object (cached by identity for Node objects, not for dicts)."""
    if isinstance(node, (_Prim, _Csg)):
        return node
    if isinstance(node, dict):
        return _build(node)
    key = id(node)
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is node:
        return hit[1]
    obj = _build(node)
    if len(_CACHE) > 256:
        _CACHE.clear()
    _CACHE[key] = (node, obj)
    return obj


def _rays(origins, directions):
    O = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    D = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    if O.shape != D.shape:
        if len(O) == 1:
            O = np.broadcast_to(O, D.shape)
        else:
            raise ValueError(f"origins {O.shape} and directions {D.shape} differ in shape")
    if not (np.all(np.isfinite(O)) and np.all(np.isfinite(D))):
        raise ValueError("the oracle needs finite ray origins and directions")
    return O, D


def _t_min_array(t_min, n):
    return np.broadcast_to(np.asarray(t_min, dtype=np.float64), (n,))


# ---------------------------------------------------------------------------
# public API
# ---------------------------------------------------------------------------


def _first(crossings, tmin):
    best = None
    for t, src in crossings:
        if t > tmin and (best is None or t < best[0]):
            best = (t, src)
    return best


def _pack(roots, O, D, tmins, *, with_tlists=True, exact=False):
    n = len(O)
    t = np.full(n, np.inf)
    hit = np.zeros(n, bool)
    P = np.full((n, 3), np.nan)
    N = np.full((n, 3), np.nan)
    margin = np.zeros(n)
    t_margin = np.full(n, np.inf)
    leaf = np.full(n, -1, np.int64)
    obj = np.full(n, -1, np.int64)
    intervals, crossings = [], []
    t_exact = [None] * n if exact else None
    for i in range(n):
        o = (float(O[i, 0]), float(O[i, 1]), float(O[i, 2]))
        d = (float(D[i, 0]), float(D[i, 1]), float(D[i, 2]))
        tmin = float(tmins[i])
        best = None
        dn = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        tm = _INF
        for k, root in enumerate(roots):
            L = root.line(o, d, tmin)
            cr = L.crossings()
            f = _first(cr, tmin)
            if f is not None and (best is None or f[0] < best[0]):
                best = (f[0], f[1], k)
            for tc, _ in cr:
                tm = min(tm, abs(_f2f(_to_mp(tc) - tmin)) * dn)
            if k == 0 or abs(L.margin) < abs(margin[i]):
                margin[i] = L.margin
            if with_tlists:
                if L.pieces is None:
                    intervals.append(np.zeros((0, 2)))
                else:
                    intervals.append(np.array([[_f2f(a), _f2f(b)] for a, b, _, _ in L.pieces],
                                              dtype=float).reshape(-1, 2))
                crossings.append(np.array([_f2f(tc) for tc, _ in cr], dtype=float))
        t_margin[i] = tm
        if best is None:
            continue
        tb, src, k = best
        if exact:
            t_exact[i] = tb
        hit[i] = True
        obj[i] = k
        t[i] = _f2f(tb)
        leaf[i] = src[0].prim.leaf
        if isinstance(tb, Fraction):
            P[i] = [float(Fraction(o[j]) + tb * Fraction(d[j])) for j in range(3)]
        else:
            tt = _to_mp(tb)
            P[i] = [_f2f(_MPF(o[j]) + tt * _MPF(d[j])) for j in range(3)]
        N[i] = [_f2f(x) for x in _src_normal(src, tb)]
    out = {"t": t, "hit": hit, "P": P, "N": N, "margin": margin, "t_margin": t_margin, "leaf": leaf}
    if len(roots) > 1:
        out["id"] = obj
    if with_tlists:
        out["intervals"] = intervals
        out["crossings"] = crossings
    if exact:
        out["t_exact"] = t_exact
    return out


def exact_hits(node_or_spec, origins, directions, *, t_min=0.0, exact=False) -> dict:
    """Exact nearest hits of world rays with one object (primitive or CSG).

    Parameters
    ----------
    node_or_spec : tracer.scene.Node or dict
        A primitive or CSG node; a dict ``{'shape': 'sphere',
        'world_from_object': (4, 4), 'params': {...}, 'children': [...]}`` works
        the same (children's matrices are world_from_object, as in Node).
    origins, directions : (n, 3) array_like of float
        World rays ``o + t d`` (d not normalised). float32 input is taken at its
        exact value.
    t_min : float or (n,) array_like, keyword-only
        Only crossings with ``t > t_min`` count (strict).
    exact : bool, keyword-only
        Also return ``t_exact``: the unrounded t of each hit (Fraction or a
        50-digit mpf of :data:`mp`), None on a miss.

    Returns
    -------
    dict
        ``t`` (n,) float64: nearest crossing after t_min, rounded to nearest
        from 50 digits (exact rationals for cube, plane and mesh); inf on a miss.
        ``hit`` (n,) bool.
        ``P`` (n, 3) float64: world hit point ``o + t d`` from the exact t; NaN on a miss.
        ``N`` (n, 3) float64: outward unit world normal (``M^-T`` of the object
        gradient; flipped on surfaces a CSG difference subtracts); NaN on a miss.
        ``margin`` (n,) float64: signed distance from the degenerate
        configuration, positive where the *line* meets the solid: sphere
        ``1 - p^2/r^2`` in object space (p: distance of the line from the
        centre); cube and tapered cylinder: the object-space chord (cube) or
        ``-q_min / radius^2`` of the side quadratic over the slab 0 <= z <= 1
        (1 - rho^2 for s = 1); torus: the object-space chord of the first
        interval the ray reaches (minus the line-to-tube gap on a miss); plane:
        sine of the angle between ray and plane (>= 0); mesh: the smallest
        barycentric coordinate of the crossings (largest negative one on a
        miss); CSG: the smallest ``abs(margin)`` over the operands.
        ``t_margin`` (n,) float64: world distance from ``o + t_min d`` to the
        nearest crossing on either side (inf when none).
        ``leaf`` (n,) int64: leaf index (Node.leaf_index, else depth-first
        order) of the surface hit, -1 on a miss.
        ``intervals`` list of n (k, 2) float64 arrays: entry/exit t of the solid
        along the whole line (ends may be +-inf); (0, 2) for open surfaces.
        ``crossings`` list of n (m,) float64 arrays: all surface crossings.

    Raises
    ------
    ValueError
        Singular or non-affine transform, zero direction, unknown shape, or a
        CSG operand that is not a closed solid.
    """
    O, D = _rays(origins, directions)
    root = _prepare(node_or_spec)
    return _pack([root], O, D, _t_min_array(t_min, len(O)), exact=exact)


def exact_csg(node, origins, directions, *, t_min=0.0, exact=False) -> dict:
    """Exact combined t-lists and first hits of a CSG tree.

    Regularised set operations (closure of the interior) on the operands'
    exact intervals: coincident faces give no slivers, touching pieces merge,
    ``A - A`` is empty. Same parameters and results as :func:`exact_hits`;
    ``leaf`` says which primitive the first hit lies on, and ``N`` is flipped
    on subtracted surfaces.
    """
    return exact_hits(node, origins, directions, t_min=t_min, exact=exact)


def exact_scene_hits(nodes, origins, directions, *, t_min=0.0) -> dict:
    """Exact nearest hits against several top-level objects.

    Parameters
    ----------
    nodes : list of Node or dict, or a tracer.scene.Scene
    origins, directions : (n, 3) array_like of float
    t_min : float or (n,) array_like, keyword-only

    Returns
    -------
    dict
        As :func:`exact_hits` plus ``id`` (n,) int64, the index of the nearest
        object (-1 on a miss); ``margin`` is the operand margin of smallest
        magnitude; ``intervals`` and ``crossings`` are left out.
    """
    objs = getattr(nodes, "objects", nodes)
    O, D = _rays(origins, directions)
    roots = [_prepare(n) for n in objs]
    out = _pack(roots, O, D, _t_min_array(t_min, len(O)), with_tlists=False)
    if "id" not in out:
        out["id"] = np.where(out["hit"], 0, -1).astype(np.int64)
    return out


def exact_shadow(points, light, occluder_nodes, *, t_lo=0.0, t_hi=1.0) -> np.ndarray:
    """Exact shadow-feeler verdicts.

    The feeler from ``p`` to the light is ``p + t (L - p)`` with the direction
    ``L - p`` taken exactly (not rounded); it is blocked when some occluder's
    surface crossing lies in the open interval ``(t_lo, t_hi)``. Touching a
    solid (tangent) does not block.

    Parameters
    ----------
    points : (n, 3) array_like of float
    light : (3,) array_like of float
    occluder_nodes : list of Node or dict
    t_lo, t_hi : float, keyword-only
        The open t interval (default (0, 1)).

    Returns
    -------
    (n,) bool
        True where occluded. A zero-length feeler (p = L) is never occluded.
    """
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    Lf = [Fraction(float(x)) for x in np.asarray(light, dtype=np.float64).reshape(3)]
    roots = [_prepare(n) for n in occluder_nodes]
    out = np.zeros(len(P), bool)
    for i in range(len(P)):
        o = (float(P[i, 0]), float(P[i, 1]), float(P[i, 2]))
        d = tuple(Lf[j] - Fraction(o[j]) for j in range(3))
        if not any(d):
            continue
        for root in roots:
            L = root.line(o, d, t_lo)
            if any(t_lo < tc < t_hi for tc, _ in L.crossings()):
                out[i] = True
                break
    return out


def exact_slab(origins, directions, lo, hi, *, t_min=0.0) -> dict:
    """The exact closed-box predicate of the slab test.

    Parameters
    ----------
    origins, directions : (n, 3) array_like of float
    lo, hi : (3,) array_like of float
        The box ``[lo, hi]`` (closed; ``lo == hi`` on an axis is a flat box).
    t_min : float, keyword-only

    Returns
    -------
    dict
        ``hit_line`` (n,) bool: the line meets the closed box (touching
        counts); ``hit`` (n,) bool: also ``t_far >= t_min``; ``t_near``,
        ``t_far`` (n,) float64 (+-inf where unbounded; ``t_near > t_far`` on a
        miss). A zero direction component constrains nothing when
        ``lo_i <= o_i <= hi_i`` and empties the slab otherwise (no 0 * inf).
    """
    O, D = _rays(origins, directions)
    lo = [Fraction(float(x)) for x in np.asarray(lo, float).reshape(3)]
    hi = [Fraction(float(x)) for x in np.asarray(hi, float).reshape(3)]
    n = len(O)
    hit = np.zeros(n, bool)
    hit_line = np.zeros(n, bool)
    tn_out = np.full(n, -np.inf)
    tf_out = np.full(n, np.inf)
    tmin = Fraction(float(t_min))
    for i in range(n):
        tn, tf = -_INF, _INF
        empty = False
        for k in range(3):
            o, d = Fraction(float(O[i, k])), Fraction(float(D[i, k]))
            if d == 0:
                if not (lo[k] <= o <= hi[k]):
                    empty = True
                continue
            a, b = (lo[k] - o) / d, (hi[k] - o) / d
            if a > b:
                a, b = b, a
            tn, tf = max(tn, a), min(tf, b)
        if empty:
            tn_out[i], tf_out[i] = np.inf, -np.inf
            continue
        tn_out[i], tf_out[i] = _f2f(tn), _f2f(tf)
        hit_line[i] = tn <= tf
        hit[i] = hit_line[i] and tf >= tmin
    return {"hit": hit, "hit_line": hit_line, "t_near": tn_out, "t_far": tf_out}


def exact_refraction(d, n, eta):
    """Exact refraction directions (Snell's law) at 50 digits.

    Parameters
    ----------
    d : (n, 3) array_like of float
        Incident directions (any length, not zero).
    n : (n, 3) array_like of float
        Surface normals (any length, either side: the oracle uses the side
        facing the incident ray).
    eta : float or (n,) array_like
        Ratio of refractive indices ``n_incident / n_transmitted``.

    Returns
    -------
    dir : (n, 3) float64
        Unit transmitted direction ``eta d + (eta c - sqrt(k)) n`` with
        ``c = -d.n`` (unit vectors, n facing the ray); the mirror direction
        ``d + 2 c n`` under total internal reflection.
    tir : (n,) bool
        ``k < 0``.
    k : (n,) float64
        ``1 + eta^2 (c^2 - 1)`` (= cos^2 of the transmitted angle), rounded
        from 50 digits.
    """
    Dv = np.asarray(d, dtype=np.float64).reshape(-1, 3)
    Nv = np.asarray(n, dtype=np.float64).reshape(-1, 3)
    E = np.broadcast_to(np.asarray(eta, dtype=np.float64), (len(Dv),))
    m = len(Dv)
    out = np.zeros((m, 3))
    tir = np.zeros(m, bool)
    kk = np.zeros(m)
    for i in range(m):
        dv = [_MPF(float(x)) for x in Dv[i]]
        nv = [_MPF(float(x)) for x in Nv[i]]
        dl, nl = mp.sqrt(_dot(dv, dv)), mp.sqrt(_dot(nv, nv))
        if not dl or not nl:
            raise ValueError("zero direction or normal")
        dv = [x / dl for x in dv]
        nv = [x / nl for x in nv]
        c = -_dot(dv, nv)
        if c < 0:
            nv = [-x for x in nv]
            c = -c
        e = _MPF(float(E[i]))
        k = 1 + e * e * (c * c - 1)
        kk[i] = _f2f(k)
        if k < 0:
            tir[i] = True
            w = [dv[j] + 2 * c * nv[j] for j in range(3)]
        else:
            f = e * c - mp.sqrt(k)
            w = [e * dv[j] + f * nv[j] for j in range(3)]
        s = mp.sqrt(_dot(w, w))
        out[i] = [_f2f(x / s) for x in w]
    return out, tir, kk


def benchmark(*, n: int = 400, seed: int = 0) -> dict:
    """Oracle speed, rays per second per primitive kind (random rays at the object).

    Parameters
    ----------
    n : int, keyword-only
        Rays per primitive.
    seed : int, keyword-only

    Returns
    -------
    dict
        ``{kind: rays_per_second}``.
    """
    rng = np.random.default_rng(seed)
    ang = np.radians(25.0)
    rot = np.array([[np.cos(ang), 0, np.sin(ang), 0], [0, 1, 0, 0], [-np.sin(ang), 0, np.cos(ang), 0],
                    [0, 0, 0, 1]])
    m = rot @ np.diag([1.0, 2.0, 0.5, 1.0])
    m[:3, 3] = [0.5, -1.0, 2.0]
    # a closed octahedron for the mesh
    V = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    Fc = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    specs = {
        "sphere": {"shape": "sphere", "world_from_object": m},
        "cube": {"shape": "cube", "world_from_object": m},
        "plane": {"shape": "plane", "world_from_object": m},
        "tapered_cylinder": {"shape": "tapered_cylinder", "world_from_object": m, "params": {"s": 0.5}},
        "torus": {"shape": "torus", "world_from_object": m,
                  "params": {"major_radius": 1.0, "minor_radius": 0.25}},
        "mesh": {"shape": "mesh", "world_from_object": m, "params": {"vertices": V, "faces": Fc}},
    }
    out = {}
    for kind, spec in specs.items():
        target = m[:3, 3] + rng.normal(size=(n, 3)) * 0.8
        o = m[:3, 3] + rng.normal(size=(n, 3)) * 0 + np.array([6.0, 5.0, 7.0])
        t0 = time.perf_counter()
        exact_hits(spec, np.broadcast_to(o[0], (n, 3)), target - o[0], t_min=0.0)
        out[kind] = n / (time.perf_counter() - t0)
    return out
