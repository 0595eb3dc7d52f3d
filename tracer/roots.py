"""Real roots of polynomials: the stable quadratic formula, and the torus quartic by derivative
splitting, in real arithmetic only.

The quartic p(t) = t^4 + c3 t^3 + c2 t^2 + c1 t + c0 (monic, in the frame of
Torus.candidates: unit direction, origin at the closest approach, so every
real hit lies in [-B, B] with B a little above R + r) is solved in three
stages, each on intervals where the function it solves is monotone:

1. p'' = 12 t^2 + 6 c3 t + 2 c2: its roots s1 <= s2 by the stable quadratic
   formula (:func:`solve_quadratic`) split [-B, B] into at most 3 pieces on
   which p' is monotone;
2. p' has at most one root on each piece: found where p' changes sign, by
   bracketed Newton (:func:`refine_roots`) -- the critical points e1..e3 of p;
3. p has at most one root on each of the at most 4 pieces between them:
   found likewise. A root is counted only where p changes sign, so a tangent
   ray (a double root) is a miss, as in reference/exact.py's oracle.

Why not the companion matrix's eigenvalues: LAPACK's dgeev costs about 2 us
per 4x4 matrix and cannot be called per ray from a compiled kernel, and a
closed form (Ferrari) needs cbrt and acos, whose numpy SIMD versions differ
from libm's in the last bit. This method uses only +, -, *, / and sqrt, so
the compiled kernel (tracer/kernels/torus.py) does the same operations in
the same order and gets the same bits.

Bracketed Newton, per root: start at the midpoint of [a, b] (f(a) and f(b)
of opposite signs); at each step keep the half-bracket that still changes
sign, take a Newton step, and bisect instead wherever the step leaves the
bracket. Stop at an exact zero, when the Newton step is below 2 ulps of x
(taking it if it stays in the bracket), when x no longer moves, or after
MAX_STEPS. Measured on 30,000 random quartics with 4 roots in [-1.2, 1.2]:
at most 35 steps, most roots in 7 to 10.
"""

from __future__ import annotations

import numpy as np

__all__ = ["solve_quadratic", "quartic_roots", "refine_roots", "MAX_STEPS", "BOUND_PAD", "TUBE_PAD"]

MAX_STEPS = 100  # bisection alone needs about 60 steps to reach an ulp of [-B, B]
BOUND_PAD = 1.01  # B = BOUND_PAD (R + r): real hits satisfy |t| <= R + r
# The torus's cull (shapes.Torus.candidates): the tube lies in |y| <= r and rho >= R - r;
# padded by TUBE_PAD (R + r), far above any root's rounding (about 1e-12 of R + r).
TUBE_PAD = 1e-6
STEP_ULPS = 2.0 * np.finfo(np.float64).eps


INF = np.inf


def solve_quadratic(a, b, c):
    """Roots of ``a t^2 + 2 b t + c = 0``, stable against cancellation.

    Uses ``q = -(b + sign(b) sqrt(b^2 - a c))`` and the roots ``q / a`` and
    ``c / q`` (Numerical Recipes 5.6); ``a = 0`` falls out as the linear root.

    Returns
    -------
    t0, t1 : (n,) arrays, t0 <= t1; ``inf`` where there is no real root.
    """
    disc = b * b - a * c
    return _roots_from_disc(a, b, c, disc)


def _roots_from_disc(a, b, c, disc):
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        real = disc >= 0
        sq = np.sqrt(np.where(real, disc, 0))
        q = -(b + np.where(b >= 0, sq, -sq))
        r0 = q / a
        r1 = c / q
        # q = 0 only when b = 0 and the discriminant is 0: a double root at
        # sqrt(-c/a) = 0 (c = 0 too) -- the ray touches the surface at t = 0.
        r1 = np.where(q == 0, r0, r1)
        t0 = np.fmin(r0, r1)
        t1 = np.fmax(r0, r1)
        bad0 = ~real | ~np.isfinite(t0)
        bad1 = ~real | ~np.isfinite(t1)
        t0 = np.where(bad0, INF, t0)
        t1 = np.where(bad1, INF, t1)
    # A linear equation (a = 0) leaves one root; keep it first.
    swap = ~np.isfinite(t0) & np.isfinite(t1)
    return np.where(swap, t1, t0), np.where(swap, INF, t1)


def _p(t, c3, c2, c1, c0):
    return ((((t + c3) * t + c2) * t + c1) * t) + c0


def _dp(t, c3, c2, c1):
    return ((4.0 * t + 3.0 * c3) * t + 2.0 * c2) * t + c1


def _ddp(t, c3, c2):
    return (12.0 * t + 6.0 * c3) * t + 2.0 * c2


def refine_roots(f, df, a, b, fa):
    """The root of f in each bracket [a, b] (f(a) != 0 and f(b) of the other sign).

    Parameters
    ----------
    f, df : callables of x (q,) -> (q,), the function and its derivative on each bracket
    a, b, fa : (q,) float64

    Returns
    -------
    x : (q,) float64
    """
    a = a.copy()
    b = b.copy()
    neg_a = fa < 0
    x = 0.5 * (a + b)
    live = np.arange(len(x))
    for _ in range(MAX_STEPS):
        if len(live) == 0:
            break
        xl, al, bl = x[live], a[live], b[live]
        fx = f(xl, live)
        zero = fx == 0
        left = (fx < 0) == neg_a[live]
        al = np.where(left & ~zero, xl, al)
        bl = np.where(~left & ~zero, xl, bl)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            xn = xl - fx / df(xl, live)
        inside = (xn > al) & (xn < bl)
        with np.errstate(invalid="ignore"):
            conv = np.abs(xn - xl) <= STEP_ULPS * np.abs(xl)
        # Converged: keep the step if it stays in the bracket. Else a step that leaves the
        # bracket is replaced by bisection.
        xn = np.where(inside, xn, np.where(conv, xl, 0.5 * (al + bl)))
        done = zero | (xn == xl) | conv
        x[live] = np.where(zero, xl, xn)
        a[live] = al
        b[live] = bl
        live = live[~done]
    return x


def _pieces(bounds, f, df):
    """Roots of f on the pieces between consecutive columns of ``bounds`` (m, k+1): (m, k), inf-padded."""
    m, k1 = bounds.shape
    a = bounds[:, :-1].ravel()
    b = bounds[:, 1:].ravel()
    row = np.repeat(np.arange(m), k1 - 1)
    fa = f(a, row)
    fb = f(b, row)
    # A sign change inside the piece; an exact zero at its start is the root itself
    # (one at its end is the next piece's start, or beyond B).
    change = (fa != 0) & (fb != 0) & ((fa < 0) != (fb < 0)) & (a < b)
    out = np.full(a.shape, np.inf)
    out[(fa == 0) & (a < b)] = a[(fa == 0) & (a < b)]
    j = np.nonzero(change)[0]
    if len(j):
        rj = row[j]
        out[j] = refine_roots(lambda x, i: f(x, rj[i]), lambda x, i: df(x, rj[i]), a[j], b[j], fa[j])
    return out.reshape(m, k1 - 1)


def quartic_roots(c3, c2, c1, c0, bound):
    """Real roots in [-bound, bound] of t^4 + c3 t^3 + c2 t^2 + c1 t + c0: (m, 4).

    Column k holds the root on the k-th monotone piece of p, or inf: finite
    values ascend along a row, with inf between them where a piece has none.

    Parameters
    ----------
    c3, c2, c1, c0 : (m,) float64
    bound : float, B (every root that matters lies in [-B, B])
    """
    m = len(c0)
    B = float(bound)
    # Stage 1: p'' = 0 splits [-B, B] where p' is monotone.
    with np.errstate(invalid="ignore", over="ignore"):
        s0, s1 = solve_quadratic(np.full(m, 12.0), 3.0 * c3, 2.0 * c2)
    s0 = np.where(np.isfinite(s0), np.clip(s0, -B, B), B)
    s1 = np.where(np.isfinite(s1), np.clip(s1, -B, B), B)
    lo = np.full(m, -B)
    hi = np.full(m, B)
    # Stage 2: the critical points of p.
    e = _pieces(np.stack([lo, s0, s1, hi], 1),
                lambda x, i: _dp(x, c3[i], c2[i], c1[i]), lambda x, i: _ddp(x, c3[i], c2[i]))
    e = np.sort(np.where(np.isfinite(e), e, B), axis=1)  # a piece without a root leaves a gap: close it
    # Stage 3: the roots of p between them.
    return _pieces(np.concatenate([lo[:, None], e, hi[:, None]], 1),
                   lambda x, i: _p(x, c3[i], c2[i], c1[i], c0[i]), lambda x, i: _dp(x, c3[i], c2[i], c1[i]))
