"""The Mitsuba export of large CSG unions: seconds, peak memory and PLY bytes.

    python benchmarks/bench_mitsuba_export.py [--only NAME] [--json OUT]

Each scene is exported in a fresh child process (``exporters.mitsuba.to_dict``
and the PLY bytes the runner would write), so that its peak resident memory
(``ru_maxrss`` of the child) is the export's own. Scenes:

- ``union100_disjoint``: 100 unit-ish spheres on a 10 x 10 grid, none touching;
- ``union100_overlapping``: 100 spheres in a chain of overlapping pairs
  (every sphere meets its neighbours), so the booleans cannot be skipped;
- ``union100_mixed``: 10 overlapping clusters of 10 spheres, the clusters disjoint.

Target (issue 12, item 4): <= 30 s and <= 2 GB for the 100-sphere union.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import time


def scene_doc(name: str) -> dict:
    kids = []
    if name == "union100_disjoint":
        for i in range(100):
            x, z = i % 10, i // 10
            kids.append({"shape": "sphere", "transform": [{"scale": 0.4}, {"translate": [x - 4.5, 0, z - 4.5]}]})
    elif name == "union100_overlapping":
        for i in range(100):
            a = 2 * math.pi * i / 100
            centre = [6 * math.cos(a), 0.3 * math.sin(7 * a), 6 * math.sin(a)]
            kids.append({"shape": "sphere", "transform": [{"scale": 0.5}, {"translate": centre}]})
    elif name == "union100_mixed":
        for c in range(10):
            for j in range(10):
                kids.append({"shape": "sphere", "transform": [{"scale": 0.3},
                             {"translate": [(c % 5) * 3.0 - 6 + 0.2 * j, 0.1 * (j % 3), (c // 5) * 3.0 + 0.05 * j]}]})
    else:
        raise SystemExit(f"unknown scene {name!r}")
    return {"camera": {"eye": [0, 12, 14], "look_at": [0, 0, 0], "fov": 50, "resolution": [96, 72]},
            "lights": [{"position": [4, 10, 5], "color": [1, 1, 1]}],
            "materials": {"red": {"color": [0.9, 0.2, 0.15], "ambient": 0.1, "diffuse": 0.7}},
            "objects": [{"name": "union", "shape": "union", "material": "red", "children": kids}]}


SCENES = ("union100_disjoint", "union100_overlapping", "union100_mixed")


def _child(name: str) -> None:
    from raycheck.exporters import mitsuba as ex
    from raycheck.tracer import scene_from_dict

    scene = scene_from_dict(scene_doc(name))
    t0 = time.perf_counter()
    out = {"scene": name}
    try:
        exp = ex.to_dict(scene)
        ply = sum(len(ex.ply_bytes(m)) for m in exp.meshes.values())
        out.update(ok=True, shapes=len(exp.shape_ids), meshes=len(exp.meshes),
                   triangles=int(sum(len(m.faces) for m in exp.meshes.values())), ply_bytes=ply,
                   tessellation_error=max(exp.tessellation_error.values()),
                   analytic_shapes=sum(1 for v in exp.scene_dict.values()
                                       if isinstance(v, dict) and v.get("type") == "sphere"))
    except Exception as e:  # a clear error past the limits is a result too
        out.update(ok=False, error=f"{type(e).__name__}: {e}")
    out["seconds"] = time.perf_counter() - t0
    ru = resource.getrusage(resource.RUSAGE_SELF)
    out["peak_rss_bytes"] = ru.ru_maxrss * 1024
    out["cpu_s"] = ru.ru_utime + ru.ru_stime  # less sensitive than wall time to a busy machine
    print(json.dumps(out))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only")
    ap.add_argument("--json")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        _child(a.child)
        return 0
    rows = []
    for name in ([a.only] if a.only else SCENES):
        t0 = time.perf_counter()
        p = subprocess.run([sys.executable, __file__, "--child", name], capture_output=True, text=True,
                           timeout=900, env=dict(os.environ))
        if p.returncode != 0:
            rows.append({"scene": name, "ok": False, "error": p.stderr.strip().splitlines()[-1:]})
        else:
            rows.append(json.loads(p.stdout.strip().splitlines()[-1]))
        rows[-1]["wall_s"] = time.perf_counter() - t0
        r = rows[-1]
        if r.get("ok"):
            print(f"{name:22s} {r['seconds']:7.2f} s (cpu {r['cpu_s']:.1f} s)  "
                  f"peak {r['peak_rss_bytes'] / 2**30:5.2f} GiB  "
                  f"{r['triangles']:>9,d} triangles  PLY {r['ply_bytes'] / 1e6:7.1f} MB  "
                  f"{r['analytic_shapes']} analytic  bound {r['tessellation_error']:.3g}")
        else:
            print(f"{name:22s} FAILED {r.get('error')}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
