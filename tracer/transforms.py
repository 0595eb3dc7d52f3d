"""Affine transforms as 4x4 matrices acting on column vectors (p' = M p).

A scene lists transform steps; the first listed acts first, so the steps
``[S, T]`` give ``M = T @ S`` (the seed's ellipsoid: first S(1,4,4), then
T(2,4,9)).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "scale",
    "translate",
    "rotate_xyz",
    "compose",
    "inverse",
    "condition_number",
    "transform_points",
    "transform_vectors",
    "transform_normals",
    "aabb_of_box",
]


def scale(s) -> np.ndarray:
    """Scale matrix; ``s`` is a number or 3 numbers."""
    sx, sy, sz = np.broadcast_to(np.asarray(s, dtype=float), (3,))
    return np.diag([sx, sy, sz, 1.0])


def translate(t) -> np.ndarray:
    """Translation matrix by ``t`` (3,)."""
    m = np.eye(4)
    m[:3, 3] = t
    return m


def _rot(axis: int, degrees: float) -> np.ndarray:
    # Exact values at multiples of 90 degrees keep axis-aligned scenes exact.
    q, r = divmod(float(degrees), 90.0)
    if r == 0.0:
        c, s = [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)][int(q) % 4]
    else:
        a = np.radians(degrees)
        c, s = np.cos(a), np.sin(a)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    m = np.eye(4)
    m[i, i] = c
    m[i, j] = -s
    m[j, i] = s
    m[j, j] = c
    return m


def rotate_xyz(angles) -> np.ndarray:
    """Rotate about x, then y, then z by ``angles`` (3,) degrees (right-hand rule)."""
    ax, ay, az = angles
    return _rot(2, az) @ _rot(1, ay) @ _rot(0, ax)


def compose(steps) -> np.ndarray:
    """Compose matrices applied in the order given: ``compose([A, B]) = B @ A``."""
    m = np.eye(4)
    for s in steps:
        m = s @ m
    return m


def inverse(m: np.ndarray) -> np.ndarray:
    """Inverse of an affine 4x4 matrix, exact in its last row."""
    a = m[:3, :3]
    a_inv = np.linalg.inv(a)
    out = np.eye(4)
    out[:3, :3] = a_inv
    out[:3, 3] = -a_inv @ m[:3, 3]
    return out


def condition_number(m: np.ndarray) -> float:
    """2-norm condition number of the linear part (inf when singular)."""
    sv = np.linalg.svd(m[:3, :3], compute_uv=False)
    return float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")


def _apply(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    # Elementwise rather than a matrix product: BLAS picks kernels by batch
    # size, and a ray must get the same bits alone as in any batch.
    a = a.astype(v.dtype, copy=False)
    return v[:, 0:1] * a[:, 0] + v[:, 1:2] * a[:, 1] + v[:, 2:3] * a[:, 2]


def transform_points(m: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Apply ``m`` (4, 4) to points ``p`` (n, 3)."""
    return _apply(m[:3, :3], p) + m[:3, 3].astype(p.dtype, copy=False)


def transform_vectors(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Apply the linear part of ``m`` (4, 4) to directions ``v`` (n, 3)."""
    return _apply(m[:3, :3], v)


def transform_normals(object_from_world: np.ndarray, n_obj: np.ndarray) -> np.ndarray:
    """Object-space normals (n, 3) to world space by M^-T, normalised.

    ``object_from_world`` is M^-1; the normal transforms by its transpose.
    """
    n = _apply(object_from_world[:3, :3].T, n_obj)
    length = np.sqrt(n[:, 0] ** 2 + n[:, 1] ** 2 + n[:, 2] ** 2)[:, None]
    # A degenerate normal (no gradient) stays 0 rather than becoming NaN.
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def aabb_of_box(m: np.ndarray, lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """World axis-aligned box of the object-space box [lo, hi] under ``m``."""
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        return np.full(3, -np.inf), np.full(3, np.inf)
    centre = (lo + hi) / 2
    half = (hi - lo) / 2
    c = m[:3, :3] @ centre + m[:3, 3]
    h = np.abs(m[:3, :3]) @ half
    # Pad outward by a few ulps of the magnitudes involved so that rounding in
    # the box never culls a true hit (catalogue S20).
    pad = 8 * np.finfo(float).eps * (np.abs(c) + h + 1e-300)
    return c - h - pad, c + h + pad
