"""Cost of naming a shading convention (reports/diagnosis/reshade.py), per default-suite scene.

    python benchmarks/bench_reshade.py              # every default-suite scene, its own size
    python benchmarks/bench_reshade.py -k glass     # scenes whose name contains 'glass'

For each scene, a convention is planted in our own tracer (the costliest the scene shows: a
pair with a fitted highlight exponent where it has highlights, else a pair with the ambient, else
the output encoding) and the re-shading search is timed as the pipeline runs it, with our own
image as the reference. "first" is the first search in the process (it loads the compiled
intersection kernels the numpy shading path calls: once per process); "warm" is the median of
three more, wall-clock and CPU seconds of this process (on a shared machine the CPU time is
the steadier figure). Where one of the two planted conventions is not named, this scene does not
show it: the other alone explains every failing pixel within the gate's tolerance ("explains").
The target (issue 23) is under 1 s per failing scene, warm. Speed lives here, never in the tests.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from raycheck.reports.diagnosis.reshade import explain_shading, relevant_alternatives
from raycheck.reports.suite import BUILTIN_SUITE
from raycheck.tracer import load_scene, render, shading
from raycheck.tracer.shading import DOCUMENTED, Conventions, encode


def planted(scene, conv: Conventions) -> dict:
    shading.Integrator.conventions = conv
    try:
        frame = render(scene, aovs="all", backend="numpy")
    finally:
        shading.Integrator.conventions = DOCUMENTED
    rgb = encode(np.stack([frame[c] for c in "RGB"], -1), conv.encoding)
    frame.update({c: rgb[..., i] for i, c in enumerate("RGB")})
    return frame


def plant_for(scene) -> Conventions:
    rel = set(relevant_alternatives(scene))
    if "tir_dropped" in rel:
        return Conventions(tir="dropped", ambient="uncoloured")
    if "blinn" in rel:
        return Conventions(highlight="blinn", exponent_scale=4.0, ambient="absent")
    if "ambient_absent" in rel:
        return Conventions(ambient="absent_in_shadow", encoding="srgb")
    return Conventions(encoding="gamma22")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-k", default="")
    a = ap.parse_args()
    print("| scene | size | planted | named | explains | failing pixels | re-shades | first s | warm s | warm CPU s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    first_done = False
    for path in sorted(BUILTIN_SUITE.glob("*.yaml")):
        if a.k not in path.stem:
            continue
        scene = load_scene(path)
        honest = render(scene, aovs="all")
        conv = plant_for(scene)
        frame = planted(scene, conv)
        times, cpu = [], []
        found = None
        for _ in range(4):
            t0, c0 = time.perf_counter(), time.process_time()
            found = explain_shading(scene, frame, {"povray": honest}, ["shading[povray]"])
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        first = f"{times[0]:.3f}" if not first_done else "—"
        first_done = True
        nc, nr = scene.camera.resolution
        named = "+".join(found.keys) if found else "nothing"
        print(f"| {path.stem} | {nc}x{nr} | {', '.join(f'{k}={v}' for k, v in conv.changes().items())} | {named} | "
              f"{f'{100 * found.explained:.1f}%' if found else '—'} | {found.failing if found else '—'} | "
              f"{found.tried if found else '—'} | {first} | "
              f"{statistics.median(times[1:]):.3f} | {statistics.median(cpu[1:]):.3f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
