"""Error against run time, for the scenes that ask for it (``suite.error_vs_time``)."""

from __future__ import annotations

import time

import numpy as np

from raycheck.tracer import make_plan, render
from raycheck.tracer.imageio import stack_rgb

__all__ = ["error_vs_time", "EVT_SAMPLES", "EVT_CONVERGED"]

EVT_SAMPLES = (1, 2, 4, 8)  # samples per pixel side
EVT_CONVERGED = 16


def error_vs_time(scene, plan, *, no_cache: bool = False) -> list:
    """Ours and POV-Ray at k x k samples, Mitsuba at k^2 spp, each against a converged image.

    The converged reference is our tracer at 16 x 16 samples per pixel; it is
    cross-checked against POV-Ray at the same sampling (the 'povray' point at
    16). Mitsuba renders direct light only, so its errors are against our
    local shading at 16 x 16. Reference times come from the disk cache when
    the result does (the times measured when it was computed) and say so.
    """
    out = []
    conv = stack_rgb(render(scene, samples=EVT_CONVERGED))
    for k in EVT_SAMPLES:
        t0 = time.perf_counter()
        img = stack_rgb(render(scene, samples=k))
        out.append({"renderer": "ours", "samples": k, "seconds": time.perf_counter() - t0,
                    "error": float(np.sqrt(np.mean((img - conv) ** 2)))})
    pov = plan.references.get("povray")
    if pov is not None and pov.available and not pov.export_notes:
        from raycheck.reference import povray

        for k in EVT_SAMPLES + (EVT_CONVERGED,):
            r = povray.render(scene, samples=k, no_cache=no_cache)
            out.append({"renderer": "povray", "samples": k, "seconds": r.wall_time, "cached": bool(r.cached),
                        "error": float(np.sqrt(np.mean((stack_rgb(r.frame) - np.clip(conv, 0, 1)) ** 2)))})
    # Mitsuba's point lights always fall off as 1/d^2; only at 1 spp can that be
    # undone per pixel, so a curve over sample counts needs inverse-square lights.
    mit = plan.references.get("mitsuba")
    inverse_square = all(l.falloff == "inverse_square" for l in scene.lights)
    if mit is not None and mit.available and "shading" in mit.gates and inverse_square:
        from raycheck.reference import mitsuba

        p = make_plan(scene)
        p.reflection = p.refraction = False
        conv_local = stack_rgb(render(scene, samples=EVT_CONVERGED, plan=p))
        for k in EVT_SAMPLES:
            mr = mitsuba.render_direct(scene, spp=k * k, no_cache=no_cache)
            out.append({"renderer": "mitsuba", "samples": k, "seconds": mr.wall_time, "cached": bool(mr.cache_hit),
                        "error": float(np.sqrt(np.mean((stack_rgb(mr.frame) - conv_local) ** 2)))})
    return out
