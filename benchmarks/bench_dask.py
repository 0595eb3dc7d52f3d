"""Scaling of a 100-scene synthetic suite over 1, 2 and 4 local workers: process pool and Dask.

    python benchmarks/bench_dask.py                     # our tracer only (no references)
    python benchmarks/bench_dask.py --with-references   # plus POV-Ray / Mitsuba, from a warmed cache
    python benchmarks/bench_dask.py --scenes 40 --workers 1,2

Scenes: generated, 64x48 (2x2 rays per pixel unless --samples), one light, a floor and 3-10 random spheres and
cubes (seeded, so every run renders the same suite). By default the suite
runs our tracer and no reference (``SuiteOptions(references=())``): the
figures are the executors' scaling of the per-scene work, with every gate
skipped. With ``--with-references`` one untimed pass fills a private
reference cache first, so the timed passes measure our tracer, the gates and
cache reads, not POV-Ray.

Each configuration is timed once, wall clock, from submitting the first scene
to the last result (cluster start-up is timed apart). The machine this was
written on has 2 cores, so 4 workers oversubscribe it; that row shows the
cost of doing so. Every configuration's verdicts and gate values are checked
against the inline run's.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from raycheck.reports.services.executors import DaskExecutor, InlineExecutor, PoolExecutor
from raycheck.reports.suite import SuiteOptions, run_suite


def make_scenes(folder: Path, n: int, *, samples: int = 1, seed: int = 2026) -> list[Path]:
    rng = np.random.default_rng(seed)
    paths = []
    for i in range(n):
        objects = [{"name": "floor", "shape": "plane", "transform": [{"translate": [0, -1, 0]}], "material": "floor"}]
        for j in range(int(rng.integers(3, 11))):
            shape = "sphere" if rng.random() < 0.6 else "cube"
            s = float(rng.uniform(0.2, 0.6))
            x, z = (float(v) for v in rng.uniform(-3, 3, 2))
            tr = [{"scale": round(s, 4)}]
            if shape == "cube":
                tr.append({"rotate": [0, round(float(rng.uniform(0, 90)), 2), 0]})
            tr.append({"translate": [round(x, 4), round(-1 + s, 4), round(z, 4)]})
            objects.append({"shape": shape, "transform": tr, "material": "a" if j % 2 else "b"})
        doc = {"suite": {"description": f"synthetic scene {i}"},
               "camera": {"eye": [0, 3, 9], "look_at": [0, 0, 0], "fov": 45, "resolution": [64, 48]},
               "lights": [{"position": [5, 9, 6], "color": [0.9, 0.9, 0.9]}],
               "materials": {"a": {"color": [0.9, 0.3, 0.2], "diffuse": 0.7, "specular": 0.3, "shininess": 30},
                             "b": {"color": [0.2, 0.5, 0.9], "diffuse": 0.7},
                             "floor": {"color": [0.75, 0.75, 0.7], "ambient": 0.15, "diffuse": 0.6}},
               "render": {"samples": samples}, "objects": objects}
        p = folder / f"s{i:03d}.yaml"
        p.write_text(yaml.safe_dump(doc))
        paths.append(p)
    return paths


def _values(results):
    return [(s["name"], s["status"], [(g["name"], g["reference"], g["status"], g.get("value")) for g in s["gates"]])
            for s in results["scenes"]]


def timed(label, paths, options, executor, reference=None):
    t0 = time.perf_counter()
    res = run_suite(paths, options, executor=executor).as_dict()
    wall = time.perf_counter() - t0
    same = "" if reference is None else ("  same results" if _values(res) == reference else "  RESULTS DIFFER")
    print(f"{label:<34} {wall:7.1f} s  {len(paths) / wall:6.2f} scenes/s{same}", flush=True)
    return wall, _values(res)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=100)
    ap.add_argument("--workers", default="1,2,4")
    ap.add_argument("--samples", type=int, default=2, help="k x k rays per pixel (default 2)")
    ap.add_argument("--with-references", action="store_true")
    ap.add_argument("--no-dask", action="store_true")
    a = ap.parse_args(argv)
    counts = [int(x) for x in a.workers.split(",")]
    with tempfile.TemporaryDirectory(prefix="bench-dask-") as tmp:
        tmp = Path(tmp)
        if a.with_references:
            os.environ["RAYCHECK_CACHE_DIR"] = str(tmp / "cache")
        paths = make_scenes(tmp, a.scenes, samples=a.samples)
        refs = ("povray", "mitsuba") if a.with_references else ()
        options = SuiteOptions(references=refs, error_vs_time=False, quiet=True)
        print(f"{a.scenes} scenes of 64x48 at {a.samples}x{a.samples} rays per pixel, references: "
              f"{', '.join(refs) or 'none (our tracer and the plan only)'}; {os.cpu_count()} cores")
        if a.with_references:
            t0 = time.perf_counter()
            run_suite(paths, options, executor=PoolExecutor(2))
            print(f"(cache filled in {time.perf_counter() - t0:.0f} s, untimed)")
        base_wall, ref = timed("inline (this process)", paths, options, InlineExecutor())
        rows = [("inline", 1, base_wall)]
        for n in counts:
            wall, _ = timed(f"local pool, {n} process(es)", paths, options, PoolExecutor(n), ref)
            rows.append(("pool", n, wall))
        if not a.no_dask:
            for n in counts:
                t0 = time.perf_counter()
                ex = DaskExecutor(f"local:{n}")
                start = time.perf_counter() - t0
                try:
                    wall, _ = timed(f"dask LocalCluster, {n} worker(s)", paths, options, ex, ref)
                finally:
                    ex.close()
                print(f"{'':<34} (cluster start {start:.1f} s, not included)")
                rows.append(("dask", n, wall))
        print("\nspeed-up over inline:")
        for kind, n, wall in rows:
            print(f"  {kind:<6} {n}  {base_wall / wall:5.2f}x")


if __name__ == "__main__":
    main()
