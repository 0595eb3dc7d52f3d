"""Tracer throughput: rays per second per ray kind, and peak memory.

    python benchmarks/bench_tracer.py            # 512x512, ten spheres over a plane, shadows
    python benchmarks/bench_tracer.py --memory   # also 1920x1080 at 4x4 samples: peak memory

Target (issue 2): at least 4 million primary + shadow rays per second on the
project's 2-core machine. Speed lives here, never in the tests.
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np

from raycheck.tracer import RenderStats, render, scene_from_dict


def ten_spheres(res=(512, 512), samples=1):
    rng = np.random.default_rng(7)
    objects = [{"shape": "plane", "material": "floor", "transform": [{"translate": [0, -1, 0]}]}]
    for _i in range(10):
        x, z = rng.uniform(-3, 3), rng.uniform(-3, 1)
        sx, sy, sz = rng.uniform(0.3, 0.7, 3)
        objects.append({"shape": "sphere", "material": "ball",
                        "transform": [{"scale": [sx, sy, sz]}, {"rotate": rng.uniform(-60, 60, 3).tolist()},
                                      {"translate": [x, -1 + sy, z]}]})
    return scene_from_dict({
        "camera": {"eye": [0, 3, 8], "look_at": [0, 0, -1], "fov": 55, "resolution": list(res)},
        "render": {"samples": samples},
        "lights": [{"position": [4, 9, 6]}],
        "materials": {"floor": {"color": [0.8, 0.8, 0.8]},
                      "ball": {"color": [0.9, 0.3, 0.2], "specular": 0.4, "shininess": 30}},
        "objects": objects,
    })


def run(scene, label, repeats=3):
    best = None
    for _ in range(repeats):
        st = RenderStats()
        t0 = time.perf_counter()
        render(scene, stats=st)
        wall = time.perf_counter() - t0
        if best is None or wall < best[0]:
            best = (wall, st)
    wall, st = best
    total = sum(st.rays.values())
    print(f"{label}: {wall:.3f} s wall (best of {repeats})")
    for kind, n in sorted(st.rays.items()):
        print(f"  {kind:>12}: {n:>9d} rays  {n / wall / 1e6:6.2f} Mrays/s")
    print(f"  {'all':>12}: {total:>9d} rays  {total / wall / 1e6:6.2f} Mrays/s  (target >= 4.00)")
    return wall, st


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--memory", action="store_true", help="render 1920x1080 at 4x4 samples and print peak RSS")
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    run(ten_spheres(), "512x512, 10 spheres + plane, 1 light, shadows", a.repeats)
    if a.memory:
        t0 = time.perf_counter()
        run(ten_spheres((1920, 1080), samples=4), "1920x1080 at 4x4 samples", 1)
        me = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        # Tiles render in threads of this process (no workers): its peak is the whole peak.
        print(f"peak resident memory: {me:.0f} MB (target < 2048 MB); {time.perf_counter() - t0:.1f} s")

if __name__ == "__main__":
    main()
