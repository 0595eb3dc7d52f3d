"""Compiled primary rays: render.pixel_rays and Camera.directions, one ray at a time.

The same operations in the same order as the numpy reference (float64):
x = c + (b + 0.5) / k, y = r + (a + 0.5) / k, u_c = w (2 x / N_C - 1),
v_r = h (1 - 2 y / N_R), dir = (u_c u + v_r v) - (N n).
"""

from __future__ import annotations

import numpy as np

from .._jit import njit

__all__ = ["pixel_rays"]


@njit
def _directions(start, stop, k, nc, nr, hw, hh, u, v, dn, sub, out):
    # Row by row: v_r once per row and sample row, u_c once per column and sample column
    # (the same expressions, so the same bits), no division per ray.
    ucs = np.empty((nc, k))
    for c in range(nc):
        for b in range(k):
            x = c + sub[b]
            ucs[c, b] = hw * (2.0 * x / nc - 1.0)
    pix = start
    while pix < stop:
        r = pix // nc
        c0 = pix - r * nc
        c1 = min(nc, c0 + (stop - pix))
        for a in range(k):
            y = r + sub[a]
            vr = hh * (1.0 - 2.0 * y / nr)
            for c in range(c0, c1):
                i = ((pix - start + c - c0) * k + a) * k
                for b in range(k):
                    uc = ucs[c, b]
                    for q in range(3):
                        out[i + b, q] = (uc * u[q] + vr * v[q]) - dn[q]
        pix += c1 - c0


def pixel_rays(scene, start: int, stop: int, *, samples: int = 1):
    """tracer.render.pixel_rays, compiled: the same (origins, directions), bit for bit."""
    cam = scene.camera
    nc, nr = cam.resolution
    k = int(samples)
    u, v, n = cam.frame()
    sub = (np.arange(k) + 0.5) / k
    d = np.empty(((stop - start) * k * k, 3))
    _directions(start, stop, k, nc, nr, float(cam.half_width), float(cam.half_height), u, v, cam.distance * n,
                sub, d)
    o = np.broadcast_to(np.asarray(cam.eye, float), d.shape)
    return o, d
