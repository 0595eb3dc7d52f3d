"""Compile the numba kernels into their cache ahead of time (``raycheck warm``).

A fresh kernel cache (tracer/_jit.py: one folder per hash of the kernels'
sources) makes the first numba render of a process compile every kernel it
calls: about 25 s on an idle 2-core machine, 30-45 s under load. ``warm``
pays that once, at install time (``make setup``) or in a CI step whose cache
folder is kept between runs (docs/ci.md), by rendering a few tiny scenes that
between them call every kernel specialisation a render makes: each primitive,
CSG, a mesh, a torus, a mirror and glass, with all AOVs and 2x2 samples, in
float64 and float32, with binary and with filtered shadows, extents on and off.

Which kernels were compiled and which were loaded comes from numba's own
counters (``Dispatcher.stats``: cache hits and misses per signature), so the
report says what happened rather than what was meant to happen; the tests
check that after ``warm`` the default suite's renders compile nothing.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from typing import Any

__all__ = ["WarmReport", "warm_kernels", "kernel_dispatchers", "kernel_cache_counts"]

# Every primitive, CSG (difference of three, intersection), a mesh, a torus, a mirror and glass.
_WARM_SCENE: dict[str, Any] = {
    "camera": {"eye": [0, 2.2, 7.5], "look_at": [0, 0.6, 0], "up": [0, 1, 0], "distance": 1.0, "fov": 50,
               "resolution": [24, 18]},
    "render": {"samples": 1, "max_depth": 5, "background": [0.05, 0.07, 0.12], "ambient_light": [1, 1, 1]},
    "lights": [{"position": [5, 8, 6], "color": [0.8, 0.8, 0.8]}, {"position": [-6, 5, 3], "color": [0.4, 0.4, 0.45]}],
    "materials": {
        "red": {"color": [0.9, 0.15, 0.12], "ambient": 0.1, "diffuse": 0.7, "specular": 0.5, "shininess": 40},
        "glass": {"color": [1, 1, 1], "ambient": 0, "diffuse": 0, "specular": 0.8, "shininess": 200, "transmit": 0.9,
                  "ior": 1.5},
        "mirror": {"color": [1, 1, 1], "ambient": 0, "diffuse": 0, "reflect": 0.85},
    },
    "objects": [
        {"shape": "plane", "transform": [{"translate": [0, -0.5, 0]}], "material": "red"},
        {"shape": "sphere", "transform": [{"scale": [0.5, 0.9, 0.5]}, {"translate": [-2.4, 0.45, -0.5]}],
         "material": "red"},
        {"shape": "difference", "material": "red",
         "transform": [{"scale": 0.55}, {"rotate": [0, 30, 0]}, {"translate": [-0.9, 0.1, 0.6]}],
         "children": [{"shape": "cube"},
                      {"shape": "tapered_cylinder",
                       "transform": [{"scale": [0.55, 0.55, 3]}, {"translate": [0, 0, -1.5]}]},
                      {"shape": "sphere", "transform": [{"scale": 1.3}]}]},
        {"shape": "intersection", "material": "glass", "transform": [{"scale": 0.9}, {"translate": [0.9, 0.55, 1.6]}],
         "children": [{"shape": "sphere", "transform": [{"translate": [0, 0, -0.7]}]},
                      {"shape": "sphere", "transform": [{"translate": [0, 0, 0.7]}]}]},
        {"shape": "tapered_cylinder", "s": 0.25, "material": "red",
         "transform": [{"scale": [0.5, 0.5, 1.2]}, {"rotate": [-90, 0, 0]}, {"translate": [1.2, -0.5, -0.8]}]},
        {"shape": "tapered_cylinder", "open": True, "material": "red",
         "transform": [{"scale": [0.2, 0.2, 0.6]}, {"translate": [-1.8, -0.4, 1.5]}]},
        {"shape": "torus", "major_radius": 0.6, "minor_radius": 0.2, "material": "red",
         "transform": [{"rotate": [70, 0, 20]}, {"translate": [2.7, 0.35, 0.3]}]},
        {"shape": "cube", "transform": [{"scale": [2.2, 1.3, 0.05]}, {"translate": [0, 0.8, -2.6]}],
         "material": "mirror"},
        {"shape": "mesh", "vertices": [[0, 1, 0], [-0.8, -0.5, 0.5], [0.8, -0.5, 0.5], [0, -0.5, -0.9]],
         "faces": [[1, 2, 0], [2, 3, 0], [3, 1, 0], [1, 3, 2]], "material": "red",
         "transform": [{"scale": 0.45}, {"translate": [-0.3, -0.27, 2.3]}]},
    ],
}


def _many_spheres(n: int = 100) -> list:
    # More objects than tracer.bvh.SMALL_BUILD: the hierarchy is then built by its compiled builder.
    return [{"shape": "sphere", "material": "red",
             "transform": [{"scale": 0.1}, {"translate": [-3 + 0.6 * (i % 10), 2.0 + 0.3 * (i // 10), -1.0]}]}
            for i in range(n)]


def _variants(precisions):
    """(label, render overrides, samples, extra objects): the settings that select different compiled code."""
    for precision in precisions:
        yield f"{precision}, 100 more objects", {"precision": precision}, 1, _many_spheres()
        yield precision, {"precision": precision}, 1, []
        yield f"{precision}, 2x2 samples", {"precision": precision}, 2, []
        yield f"{precision}, filtered shadows", {"precision": precision, "transparent_shadows": True}, 1, []
        yield f"{precision}, extents off", {"precision": precision, "extents": False}, 1, []


def kernel_dispatchers() -> list:
    """Every numba dispatcher of the tracer's kernel modules (importing them compiles nothing)."""
    import importlib

    from numba.core.registry import CPUDispatcher

    from . import bvh

    out = [bvh._compiled()]  # the hierarchy builder, made on first use (compiled on its first call)
    for name in ("bvh", "kernels.camera", "kernels.csgk", "kernels.prims", "kernels.shade", "kernels.surface",
                 "kernels.tile", "kernels.torus", "kernels.trace", "kernels.tree"):
        mod = importlib.import_module(f"{__package__}.{name}")
        out.extend(v for v in vars(mod).values() if isinstance(v, CPUDispatcher) and v.__module__ == mod.__name__)
    return out


def kernel_cache_counts() -> tuple[int, int]:
    """(signatures loaded from the cache, signatures compiled) so far in this process, over every kernel."""
    hits = misses = 0
    for disp in kernel_dispatchers():
        st = disp.stats
        hits += sum(st.cache_hits.values())
        misses += sum(st.cache_misses.values())
    return hits, misses


@dataclass
class WarmReport:
    cache_dir: str
    seconds: float = 0.0
    loaded: int = 0     # signatures found in the cache
    compiled: int = 0   # signatures compiled (and written to the cache)
    steps: list = field(default_factory=list)  # (label, seconds, loaded, compiled)

    def as_dict(self) -> dict:
        return {"cache_dir": self.cache_dir, "seconds": self.seconds, "loaded": self.loaded,
                "compiled": self.compiled,
                "steps": [dict(zip(("label", "seconds", "loaded", "compiled"), s, strict=True)) for s in self.steps]}


def warm_kernels(*, quiet: bool = False, threads: int | None = 1, precisions=("float64",)) -> WarmReport:
    """Render the warm-up scenes with the numba backend; every kernel they call is then in the cache.

    ``precisions``: float64 is what scenes render in unless they ask otherwise (the default
    suite has no float32 scene); float32 kernels are a second, separate set (about as long
    again to compile). Prints one line before (where, and the estimate) and one per variant
    to stderr, unless ``quiet``.
    """
    from ._jit import COMPILE_ESTIMATE_S, mark_compiled, numba_cache_dir
    from .render import render
    from .scene import scene_from_dict

    say = (lambda s: None) if quiet else (lambda s: print(s, file=sys.stderr, flush=True))
    rep = WarmReport(cache_dir=str(numba_cache_dir()))
    say(f"raycheck warm: compiling the tracer's numba kernels into {rep.cache_dir} "
        f"(about {COMPILE_ESTIMATE_S[0]}-{COMPILE_ESTIMATE_S[1]} s on 2 idle cores when the cache is empty, "
        "several times that on a loaded machine; a second or so when it is full)")
    from . import _jit

    _jit._done[0] = True  # the line above says it: no second "compiling" line from the first render
    t_all = time.perf_counter()
    h0, m0 = kernel_cache_counts()
    for label, overrides, samples, extra in _variants(precisions):
        doc = {**_WARM_SCENE, "render": {**_WARM_SCENE["render"], **overrides},
               "objects": _WARM_SCENE["objects"] + extra}
        t0 = time.perf_counter()
        render(scene_from_dict(doc, file="<warm-up scene>"), samples=samples, aovs="all", backend="numba",
               threads=threads)
        h1, m1 = kernel_cache_counts()
        step = (label, time.perf_counter() - t0, h1 - h0, m1 - m0)
        rep.steps.append(step)
        say(f"  {label:<28} {step[1]:6.2f} s  {step[3]:3d} compiled, {step[2]:3d} loaded from the cache")
        h0, m0 = h1, m1
    rep.seconds = time.perf_counter() - t_all
    rep.loaded = sum(s[2] for s in rep.steps)
    rep.compiled = sum(s[3] for s in rep.steps)
    mark_compiled()
    say(f"raycheck warm: {rep.compiled} kernel signatures compiled, {rep.loaded} loaded, in {rep.seconds:.1f} s")
    return rep
