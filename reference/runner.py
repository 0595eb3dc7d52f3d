"""One entry point for ``raycheck reference``: a reference's image or oracle AOVs in our layout."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from raycheck.tracer import primary_rays
from raycheck.tracer.errors import UsageError

__all__ = ["reference_frame", "oracle_frame"]


def oracle_frame(scene, renderer: str, *, no_cache: bool = False) -> dict:
    """Ray-level oracle answers for the pixel-centre rays: Z, P, N, id and lit.K.

    ``lit.K`` is 1 where the reference's shadow ray from its own hit point
    reaches light K, 0 where it is blocked (and 0 on misses).
    """
    nc, nr = scene.camera.resolution
    shape = (nr, nc)
    o, d = primary_rays(scene)
    if renderer == "povray":
        from raycheck.reference import povray

        res = povray.trace_oracle(scene, o, d, no_cache=no_cache)
        hit = np.asarray(res["hit"], bool)
        z = np.where(hit, np.asarray(res["t"]) * np.linalg.norm(d, axis=1), np.inf)
        frame = {"Z": z.reshape(shape), "id": np.where(hit, res["object"], -1).reshape(shape)}
        P, N = np.asarray(res["P"]), np.asarray(res["N"])
        occ_fn: Callable[..., np.ndarray] = povray.shadow_oracle
    elif renderer == "mitsuba":
        from raycheck.reference import mitsuba

        frame = dict(mitsuba.render_aov(scene, no_cache=no_cache))
        hit = np.asarray(frame["id"]).ravel() >= 0
        P = np.stack([np.asarray(frame[f"P.{c}"]).ravel() for c in "XYZ"], -1)
        N = np.stack([np.asarray(frame[f"N.{c}"]).ravel() for c in "XYZ"], -1)
        occ_fn = lambda sc, pts: mitsuba.shadow_oracle(sc, pts, normals=N[hit], no_cache=no_cache)  # noqa: E731
    else:
        raise UsageError(f"unknown renderer {renderer!r}; use povray or mitsuba")
    for i, c in enumerate("XYZ"):
        frame[f"P.{c}"] = np.where(hit, P[:, i], 0.0).reshape(shape)
        frame[f"N.{c}"] = np.where(hit, N[:, i], 0.0).reshape(shape)
    if scene.lights and hit.any():
        occ = np.ones((hit.size, len(scene.lights)), bool)
        occ[hit] = occ_fn(scene, P[hit]) if renderer == "mitsuba" else occ_fn(scene, P[hit], no_cache=no_cache)
        for k in range(len(scene.lights)):
            frame[f"lit.{k}"] = np.where(hit, ~occ[:, k], False).astype(float).reshape(shape)
    return frame


def reference_frame(scene, *, renderer: str, oracle: bool = False, samples: int = 1,
                    no_cache: bool = False) -> tuple[dict, dict]:
    """A reference's shaded image (R, G, B) or, with ``oracle``, its ray-level AOVs.

    Returns
    -------
    frame : dict of (rows, cols) arrays, in raycheck's channel layout
    info : dict with ``wall_time`` and renderer details
    """
    t0 = time.perf_counter()
    info: dict = {"renderer": renderer}
    if oracle:
        frame = oracle_frame(scene, renderer, no_cache=no_cache)
    elif renderer == "povray":
        from raycheck.reference import povray

        r = povray.render(scene, samples=samples, no_cache=no_cache)
        frame = dict(r.frame)
        info.update(version=r.version, trace_time=r.trace_time, parse_time=r.parse_time, encoding=r.encoding)
        for m in r.mismatches:
            info.setdefault("mismatches", []).append(m)
    elif renderer == "mitsuba":
        from raycheck.reference import mitsuba

        if samples < 1:
            raise UsageError("samples must be at least 1")
        mr = mitsuba.render_direct(scene, spp=samples * samples, no_cache=no_cache)
        frame = dict(mr.frame)
        info.update(version=mr.version, variant=mr.variant, note="direct light and ambient only")
    else:
        raise UsageError(f"unknown renderer {renderer!r}; use povray or mitsuba")
    info["wall_time"] = time.perf_counter() - t0
    return frame, info
