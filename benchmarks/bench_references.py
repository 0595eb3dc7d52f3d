"""Our trace time beside POV-Ray's and Mitsuba's, measured in the same run.

    python benchmarks/bench_references.py [--size 512] [--repeats 2]

For each scene (re-rendered at SIZE x SIZE, square pixels) it prints our
tracer's wall time, POV-Ray's own Trace Time and its process wall time, and
Mitsuba's render time (local shading: direct light + ambient, one light at a
time) with their ratios. Target (issue 3): ours <= 1.5 x POV-Ray's trace time.
Nothing is cached: every reference runs for real.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

from raycheck.reports.suite import BUILTIN_SUITE
from raycheck.tracer import load_scene, render

SCENES = ["02_sphere", "09_shadow", "13_mirror", "19_csg_drilled_cube", "26_showcase", "27_many_objects"]


def _resized(scene, size):
    cam = scene.camera
    w = cam.half_width
    cam = dataclasses.replace(cam, resolution=(size, size), half_height=w)
    return dataclasses.replace(scene, camera=cam, render=dataclasses.replace(scene.render, samples=1))


def best(fn, repeats):
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        r = fn()
        dt = time.perf_counter() - t0
        if out is None or dt < out[0]:
            out = (dt, r)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--scenes", default=",".join(SCENES))
    a = ap.parse_args()
    from raycheck.reference import mitsuba, povray

    pov_ok, pov_why = povray.available()
    mi_ok, mi_why = mitsuba.available()
    print(f"{a.size}x{a.size}, best of {a.repeats}; POV-Ray: {'yes' if pov_ok else pov_why}; "
          f"Mitsuba: {mitsuba.select_variant()[0] if mi_ok else mi_why}")
    print(f"{'scene':<22} {'ours s':>8} {'pov trace s':>11} {'pov wall s':>10} {'ours/pov':>8} "
          f"{'mitsuba s':>9} {'ours/mi':>8}")
    ratios = []
    for name in a.scenes.split(","):
        scene = _resized(load_scene(BUILTIN_SUITE / f"{name}.yaml"), a.size)
        t_ours, _ = best(lambda: render(scene), a.repeats)
        pov_trace = pov_wall = mi_t = float("nan")
        if pov_ok:
            _, r = best(lambda: povray.render(scene, samples=1, no_cache=True), a.repeats)
            pov_trace, pov_wall = r.trace_time, r.wall_time
            ratios.append(t_ours / pov_trace if pov_trace > 0 else float("nan"))
        if mi_ok:
            _, r = best(lambda: mitsuba.render_direct(scene, spp=1, no_cache=True), a.repeats)
            mi_t = r.trace_time
        print(f"{name:<22} {t_ours:8.3f} {pov_trace:11.3f} {pov_wall:10.3f} {t_ours / pov_trace:8.2f} "
              f"{mi_t:9.3f} {t_ours / mi_t:8.2f}")
    if ratios:
        print(f"worst ours/POV-Ray trace-time ratio: {max(ratios):.2f} (target <= 1.5)")


if __name__ == "__main__":
    main()
