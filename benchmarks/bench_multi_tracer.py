"""Many tracers in one run on Dask: total time against the number of tracers, on 1 and 2 local workers.

    python benchmarks/bench_multi_tracer.py [-k 02_] [--tracers 1,10,20] [--workers 1,2]

The tracers are the mutation matrix's planted-bug tracers
(``tests/mutants/mutant_tracer.py BUG``, every bug of ``--list`` plus the
honest ``none``) and the C client (``tests/clients/c/rc_tracer.c``, compiled
here with ``cc`` when there is one), taken in that order up to each count,
padded with copies of the honest tracer where a count exceeds them.
Each configuration is one ``raycheck suite --dask local:W`` run over the
scenes matching ``-k`` (default: the whole default suite), after one
unmeasured run that fills the reference cache, so the references are counted
once and every measured run reads them. Printed per configuration: tracers,
workers, tracer x scene tasks, total wall time, wall time per task, and the
mean in-task tracer time (``timings.ours``).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MUTANT = ROOT / "tests" / "mutants" / "mutant_tracer.py"
C_CLIENT = ROOT / "tests" / "clients" / "c" / "rc_tracer.c"


def tracers(tmp: Path) -> list[dict]:
    """Entries of a tracers file (multi-tracer.md): name, command and, for the C client, capabilities."""
    bugs = subprocess.run([sys.executable, str(MUTANT), "--list"], capture_output=True, text=True,
                          check=True).stdout.split("\n")
    out = [{"name": "none", "command": f"{sys.executable} {MUTANT} none {{scene}} -o {{out}}"}]
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc:
        exe = tmp / "rc_tracer"
        subprocess.run([cc, "-O2", "-std=c99", "-o", str(exe), str(C_CLIENT), "-lm"], check=True)
        # It writes .npyd, not EXR, and says so when asked (--capabilities): docs/tracer-contract.md.
        out.append({"name": "c_client", "command": f"{exe} {{scene_json}} -o {{out}}", "capabilities": "auto"})
    names = [b.split("\t")[0] for b in bugs if b.strip()]
    out += [{"name": n, "command": f"{sys.executable} {MUTANT} {n} {{scene}} -o {{out}}"} for n in names]
    return out


def run(specs, workers: int, filt: str | None, out: Path, report: Path | None = None) -> tuple[float, dict]:
    file = out.with_suffix(".tracers.json")  # a tracers file: one tracer takes the multi-tracer path too
    file.write_text(json.dumps({"tracers": specs}))
    argv = [sys.executable, "-m", "raycheck", "suite", "-q", "--matrix-only", "--json", str(out),
            "--dask", f"local:{workers}", "--tracers", str(file)]
    if filt:
        argv += ["-k", filt]
    if report is not None:
        argv += ["--report", str(report)]
    t0 = time.perf_counter()
    r = subprocess.run(argv, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise SystemExit(f"suite failed ({r.returncode}): {r.stderr.strip()[-400:]}")
    return wall, json.loads(out.read_text())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-k", dest="filter", default=None)
    ap.add_argument("--tracers", default="1,10,20")
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--report", type=Path, default=None,
                    help="write the largest configuration's report here (matrix, CSV, JSON, per-tracer pages)")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        all_specs = tracers(t)
        counts = [int(x) for x in a.tracers.split(",")]
        honest = all_specs[0]["command"]
        while len(all_specs) < max(counts):  # pad with copies of the honest tracer (a course's many passing ones)
            all_specs.append({"name": f"honest_copy{len(all_specs)}", "command": honest})
        run(all_specs[:1], 1, a.filter, t / "warm.json")  # fill the reference cache (not measured)
        print(f"{'tracers':>7} {'workers':>7} {'tasks':>6} {'total s':>8} {'s/task':>7} {'tracer s/task':>13}")
        for w in (int(x) for x in a.workers.split(",")):
            for n in counts:
                last = n == max(counts)
                wall, doc = run(all_specs[:n], w, a.filter, t / "r.json", a.report if last else None)
                recs = [s for r in doc["tracers"].values() for s in r["scenes"]]
                ours = [s["timings"].get("ours", 0.0) for s in recs if s.get("timings")]
                print(f"{len(doc['tracers']):>7} {w:>7} {len(recs):>6} {wall:8.1f} {wall / len(recs):7.2f} "
                      f"{(sum(ours) / len(ours) if ours else float('nan')):13.2f}", flush=True)
                if last:
                    for name, r in doc["tracers"].items():
                        v = {k: n for k, n in r["summary"]["verdicts"].items() if n}
                        print(f"    {name}: {r['summary']['verdict']} {json.dumps(v)}", flush=True)
    if a.report is not None:
        print("report:", *sorted(str(p.relative_to(a.report)) for p in a.report.iterdir()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
