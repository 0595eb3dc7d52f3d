"""The ray-offset policy: the one place that decides where secondary rays start.

Secondary rays (shadow feelers, reflected, refracted and continued rays) do
not start exactly at the hit point: rounding puts that point on either side of
the surface, and a ray from it would hit the surface again (catalogue S02,
S03). Instead the origin moves off the surface along the *geometric* normal,
to the side the new ray leaves on, by a bound on the hit point's rounding
error (pbrt's error-bound offset, PBR 3rd ed. 3.9.5; no absolute epsilon):

    delta = OFFSET_ULPS * eps * (max_i |p_i| + t * max_i |d_i|) + 4 * err   (OFFSET_ULPS = 64)

where ``err`` is the hit point's measured distance from its surface (the
primitive's residual, carried to world space): ill-conditioned places such
as a cone's apex get a proportionally larger offset.

where ``p = o + t d`` is the hit point in the tracer's camera-relative
coordinates. A shadow feeler from the offset origin towards the light is
accepted for ``0 < t < 1 - FEELER_END`` (relative, catalogue S04).

Where this differs from POV-Ray (which starts secondary rays exactly at the
hit and ignores hits closer than 1e-4, shadow hits closer than 1e-3 to either
end): only near contact (an occluder within 1e-3 of a lit point, or of the
light) can the two disagree. docs/shading.md lists it.
"""

from __future__ import annotations

import numpy as np

__all__ = ["OFFSET_ULPS", "FEELER_END_ULPS", "offset_distance", "spawn_ray", "feeler_t_max"]

OFFSET_ULPS = 64
FEELER_END_ULPS = 16


def offset_distance(p: np.ndarray, t: np.ndarray, d: np.ndarray, err: np.ndarray | None = None) -> np.ndarray:
    """Offset length (n,) for hit points p (n, 3) at parameter t (n,) along d (n, 3).

    ``err`` (n,) is the measured distance of each hit point from its surface
    (:meth:`Engine.surface`); where a surface is badly conditioned (a cone near
    its apex, a grazing torus hit) it exceeds the rounding bound, and the
    offset grows to four times it.
    """
    eps = np.finfo(p.dtype).eps
    mag = np.max(np.abs(p), axis=1) + np.abs(t) * np.max(np.abs(d), axis=1)
    delta = (OFFSET_ULPS * eps) * mag + np.finfo(p.dtype).tiny
    if err is not None:
        delta = delta + 4.0 * err
    return delta


def spawn_ray(p: np.ndarray, n_geo: np.ndarray, d_new: np.ndarray, *, delta: np.ndarray) -> np.ndarray:
    """Origins (n, 3) for new rays leaving hit points p along d_new.

    Parameters
    ----------
    p : (n, 3) float
        Hit points.
    n_geo : (n, 3) float
        Geometric unit normals (either orientation).
    d_new : (n, 3) float
        Directions of the new rays; the origin moves to the side they leave on.
    delta : (n,) float
        Offset lengths from :func:`offset_distance`.
    """
    side = np.sign(np.einsum("ij,ij->i", n_geo, d_new))
    side = np.where(side == 0, 1.0, side).astype(p.dtype)
    return p + (side * delta)[:, None] * n_geo


def feeler_t_max(dtype) -> float:
    """Upper end of a shadow feeler's t range (its light end is at t = 1)."""
    return 1.0 - FEELER_END_ULPS * float(np.finfo(dtype).eps)
