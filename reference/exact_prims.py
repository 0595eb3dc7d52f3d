"""The exact oracle's arithmetic, transforms and primitives (sphere, cube, plane, tapered cylinder, torus).

Meshes are in :mod:`raycheck.reference.exact_mesh`.

Split out of :mod:`raycheck.reference.exact`, which states the conventions
(object-space definitions, regularised solids, ``_Line`` pieces and
crossings), combines primitives by CSG and holds the public functions; it
re-exports :data:`DPS`, :data:`mp` and :func:`exact_inverse` from here.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
from mpmath.ctx_mp import MPContext
from mpmath.libmp import to_float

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
        return self._map(self.Ainv, (px, py, pz), (_MPF(d[0]), _MPF(d[1]), _MPF(d[2])))

    def obj_frac(self, o, d):
        """Object-space origin and direction, exact (6 Fractions)."""
        T = self.Tf
        px, py, pz = Fraction(o[0]) - T[0], Fraction(o[1]) - T[1], Fraction(o[2]) - T[2]
        return self._map(self.Ainv_f, (px, py, pz), (Fraction(d[0]), Fraction(d[1]), Fraction(d[2])))

    def _map(self, M, p, q):
        # The inverse linear part M (mpf or Fraction entries) applied to the shifted origin p and the
        # direction q, in M's arithmetic: one product per entry on a diagonal M.
        (px, py, pz), (qx, qy, qz) = p, q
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


def _true_runs(flags) -> list[tuple[int, int]]:
    """``(first, last + 1)`` of each maximal run of true ``flags``: flag k covers the span between
    boundaries k and k + 1, so a run is one piece from boundary ``first`` to boundary ``last + 1``."""
    runs = []
    j = 0
    while j < len(flags):
        if flags[j]:
            k = j
            while k + 1 < len(flags) and flags[k + 1]:
                k += 1
            runs.append((j, k + 1))
            j = k + 1
        else:
            j += 1
    return runs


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

    def _mp_line(self, o, d):
        # The curved primitives' first stage: the object-space ray in 50 digits (kept on the _Line for the
        # normals) and a = |d|^2, which must not vanish.
        (ox, oy, oz), (dx, dy, dz) = self.x.obj_mp(o, d)
        L = _Line(self, (ox, oy, oz, dx, dy, dz))
        a = dx * dx + dy * dy + dz * dz
        if not a:
            raise ValueError("zero ray direction")
        return L, a


class _Sphere(_Prim):
    kind = "sphere"

    def line(self, o, d, t_min):
        L, a = self._mp_line(o, d)
        ox, oy, oz, dx, dy, dz = L.obj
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
        L, a = self._mp_line(o, d)
        ox, oy, oz, dx, dy, dz = L.obj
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
        for a_, b_ in zip(br[:-1], br[1:], strict=True):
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


