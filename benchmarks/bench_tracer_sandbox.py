"""What the tracer sandbox costs per tracer run (issue 20).

    python benchmarks/bench_tracer_sandbox.py [--repeats 20]

Three measurements, each the median of REPEATS runs, with the sandbox off and
in the strongest mode that works here (--tracer-sandbox require):

1. ``/bin/true``: the bare start-up of the sandbox (unshare, the mount script,
   chroot, setpriv) through ``tracer.procs``, against the same process without it;
2. ``prepare``: laying out one run folder for a Python tracer in a virtual
   environment (default readable folders, the scene copy, the kernel-cache links);
3. a whole ``run_tracer`` of a trivial tracer (a Python script that writes a
   ``.npyd`` image of 02_sphere's size): everything a suite run pays per tracer-scene task.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

from raycheck.reports.pipeline import tracer_sandbox as TS
from raycheck.reports.pipeline.tracer_contract import Capabilities, run_tracer
from raycheck.reports.suite import BUILTIN_SUITE
from raycheck.tracer import load_scene, procs
from raycheck.tracer import sandbox as S

TRIVIAL = r'''
import sys, numpy as np
out = sys.argv[sys.argv.index("-o") + 1]
np.save(out + "/id.npy", -np.ones((72, 96), np.int64))
'''


def _median(fn, n):
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20)
    a = ap.parse_args(argv)
    mode, why = S.best_mode()
    print(f"sandbox mode: {mode} ({why})")
    if mode == "none":
        return 1
    n = a.repeats
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        (t / "work").mkdir()
        (t / "root").mkdir()
        t.chmod(0o755)
        layout = S.Layout(work=str(t / "work"), env={"PATH": "/usr/bin:/bin"}, processes=512)
        env = {"PATH": "/usr/bin:/bin:/usr/sbin:/sbin"}
        off = _median(lambda: procs.run(["/bin/true"], timeout=30, env=env), n)
        on = _median(lambda: procs.run(S.argv_for(mode, t / "root", layout, ["/bin/true"]), timeout=30, env=env), n)
        print(f"/bin/true              off {off:7.1f} ms   sandboxed {on:7.1f} ms   overhead {on - off:7.1f} ms")

        scene_path = BUILTIN_SUITE / "02_sphere.yaml"
        words = [sys.executable, str(t / "trivial.py"), "{scene}", "-o", "{out}"]
        (t / "trivial.py").write_text(TRIVIAL)

        def prep():
            folder = procs.make_run_folder("bench")
            try:
                (folder / "work").mkdir()
                TS.prepare(mode, folder, folder / "work", words=words, scene_path=scene_path)
            finally:
                procs.remove_run_folder(folder)

        print(f"prepare (layout only)                          {_median(prep, n):7.1f} ms")
        scene = load_scene(scene_path)
        caps = Capabilities(image_output="npy", aovs={"id"})
        cmd = " ".join(words)
        res = {}
        for want in ("off", "require"):
            res[want] = _median(lambda w=want: run_tracer(cmd, scene_path, scene, timeout=60, caps=caps, sandbox=w), n)
        print(f"run_tracer (python)    off {res['off']:7.1f} ms   sandboxed {res['require']:7.1f} ms   "
              f"overhead {res['require'] - res['off']:7.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
