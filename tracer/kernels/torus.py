"""Compiled torus test: Torus.candidates and tracer/roots.py, one ray at a time (float64).

The same operations in the same order as the numpy reference, so the bits
agree: the origin moved to the closest approach along the unit direction,
the quartic's coefficients, its real roots by derivative splitting and
bracketed Newton (tracer.roots: p'' by the stable quadratic formula, the
critical points of p, then the roots of p between them), and the roots
taken back to the ray's own parameter.
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import njit

# Frozen into the kernels (tracer/_jit.py hashes roots.py).
from ..roots import BOUND_PAD, MAX_STEPS, STEP_ULPS, TUBE_PAD
from .prims import dot3, roots_from_disc

__all__ = ["torus_hit", "torus_candidates"]

_K64 = (0.0, 1.0, np.inf, 4 * 2.220446049250313e-16, True)


@njit(inline="always")
def _poly(kind, x, c3, c2, c1, c0):
    """p (kind 0), p' (1) or p'' (2) at x, in tracer.roots' Horner order."""
    if kind == 0:
        return ((((x + c3) * x + c2) * x + c1) * x) + c0
    if kind == 1:
        return ((4.0 * x + 3.0 * c3) * x + 2.0 * c2) * x + c1
    return (12.0 * x + 6.0 * c3) * x + 2.0 * c2


@njit(inline="always")
def _refine(kind, a, b, fa, c3, c2, c1, c0):
    """tracer.roots.refine_roots for one bracket of p (kind 0) or p' (kind 1)."""
    neg_a = fa < 0
    x = 0.5 * (a + b)
    for _ in range(MAX_STEPS):
        fx = _poly(kind, x, c3, c2, c1, c0)
        if fx == 0:
            break
        if (fx < 0) == neg_a:
            a = x
        else:
            b = x
        xn = x - fx / _poly(kind + 1, x, c3, c2, c1, c0)
        inside = (xn > a) and (xn < b)
        conv = abs(xn - x) <= STEP_ULPS * abs(x)
        if not inside:
            xn = x if conv else 0.5 * (a + b)
        done = (xn == x) or conv
        x = xn
        if done:
            break
    return x


@njit(inline="always")
def _piece_root(kind, a, b, c3, c2, c1, c0):
    """tracer.roots._pieces for one piece [a, b]: its root, or inf."""
    if not (a < b):
        return np.inf
    fa = _poly(kind, a, c3, c2, c1, c0)
    if fa == 0:
        return a
    fb = _poly(kind, b, c3, c2, c1, c0)
    if fb != 0 and ((fa < 0) != (fb < 0)):
        return _refine(kind, a, b, fa, c3, c2, c1, c0)
    return np.inf


@njit
def _quartic_roots(c3, c2, c1, c0, B, out):
    """tracer.roots.quartic_roots for one quartic: out (4,) one root per monotone piece, or inf."""
    s0, s1 = roots_from_disc(12.0, 3.0 * c3, 2.0 * c2, (3.0 * c3) * (3.0 * c3) - 12.0 * (2.0 * c2), _K64)
    s0 = min(max(s0, -B), B) if math.isfinite(s0) else B
    s1 = min(max(s1, -B), B) if math.isfinite(s1) else B
    e0 = _piece_root(1, -B, s0, c3, c2, c1, c0)
    e1 = _piece_root(1, s0, s1, c3, c2, c1, c0)
    e2 = _piece_root(1, s1, B, c3, c2, c1, c0)
    e0 = e0 if math.isfinite(e0) else B
    e1 = e1 if math.isfinite(e1) else B
    e2 = e2 if math.isfinite(e2) else B
    # np.sort of three
    if e1 < e0:
        e0, e1 = e1, e0
    if e2 < e1:
        e1, e2 = e2, e1
    if e1 < e0:
        e0, e1 = e1, e0
    out[0] = _piece_root(0, -B, e0, c3, c2, c1, c0)
    out[1] = _piece_root(0, e0, e1, c3, c2, c1, c0)
    out[2] = _piece_root(0, e1, e2, c3, c2, c1, c0)
    out[3] = _piece_root(0, e2, B, c3, c2, c1, c0)


@njit
def _tube_reached(cx, cy, cz, nx, ny, nz, R, r, near2):
    """shapes._tube_reached for one ray: can it meet the tube inside the bounding sphere."""
    pad = TUBE_PAD * (R + r)
    rt = r + pad
    rin = R - r - pad
    h = math.sqrt(max(near2 - dot3(cx, cy, cz, cx, cy, cz, True), 0.0))
    if ny == 0:
        if not (abs(cy) <= rt):
            return False
        sa, sb = -h, h
    else:
        u = (-rt - cy) / ny
        v = (rt - cy) / ny
        sa = max(-h, min(u, v))
        sb = min(h, max(u, v))
        if not (sa <= sb):
            return False
    if rin > 0:
        ra = (cx + sa * nx) ** 2 + (cz + sa * nz) ** 2
        rb = (cx + sb * nx) ** 2 + (cz + sb * nz) ** 2
        if max(ra, rb) < rin * rin:
            return False
    return True


@njit
def torus_candidates(ox, oy, oz, dx, dy, dz, R, r, near2, out):
    """Torus.candidates for one object-space ray (float64): out (4,) the crossings' t, inf-padded.

    near2 is the numpy path's Torus.near2, computed once in Python.
    """
    for k in range(4):
        out[k] = np.inf
    dl = math.sqrt(dot3(dx, dy, dz, dx, dy, dz, True))
    nx, ny, nz = dx / dl, dy / dl, dz / dl
    t_shift = -dot3(ox, oy, oz, nx, ny, nz, True)
    cx, cy, cz = ox + t_shift * nx, oy + t_shift * ny, oz + t_shift * nz
    if not (dot3(cx, cy, cz, cx, cy, cz, True) <= near2):
        return
    if not _tube_reached(cx, cy, cz, nx, ny, nz, R, r, near2):
        return
    k = dot3(cx, cy, cz, cx, cy, cz, True) + R * R - r * r
    a = dot3(cx, cy, cz, nx, ny, nz, True)
    dxz = nx * nx + nz * nz
    oxz = cx * nx + cz * nz
    pxz = cx * cx + cz * cz
    c3 = 4 * a
    c2 = 4 * a * a + 2 * k - 4 * R * R * dxz
    c1 = 4 * a * k - 8 * R * R * oxz
    c0 = k * k - 4 * R * R * pxz
    _quartic_roots(c3, c2, c1, c0, BOUND_PAD * (R + r), out)
    for q in range(4):
        out[q] = (out[q] + t_shift) / dl


@njit
def torus_hit(ox, oy, oz, dx, dy, dz, tmin, R, r, near2, out):
    """Shape.hit for the torus: (t, part), the nearest crossing with t > tmin; inf, -1 on a miss."""
    torus_candidates(ox, oy, oz, dx, dy, dz, R, r, near2, out)
    best = np.inf
    for q in range(4):
        if out[q] > tmin and out[q] < best:
            best = out[q]
    return best, (0 if math.isfinite(best) else -1)
