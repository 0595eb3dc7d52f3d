"""Wall time of each stage of the default suite, cold (empty cache) and warm.

    python benchmarks/bench_suite.py

Target (issue 4): the whole default suite in under 2 minutes warm and under
5 minutes cold on the 2-core machine. Stages: our tracer, each reference
(oracles and renders), error against run time, and the report.
"""

from __future__ import annotations

import os
import tempfile
import time
from collections import defaultdict
from pathlib import Path

from raycheck.reports.suite import BUILTIN_SUITE, SuiteOptions, discover, run_suite


def once(label, report_dir):
    t0 = time.perf_counter()
    results = run_suite(discover([str(BUILTIN_SUITE)]), SuiteOptions(report_dir=Path(report_dir))).as_dict()
    t_suite = time.perf_counter() - t0
    t0 = time.perf_counter()
    from raycheck.reports.writers.html import write_html

    write_html(results, Path(report_dir))
    t_report = time.perf_counter() - t0
    stages = defaultdict(float)
    for sc in results["scenes"]:
        for k, v in sc["timings"].items():
            if isinstance(v, (int, float)):
                stages[k] += v
    other = t_suite - sum(stages.values())
    print(f"{label}: suite {t_suite:.1f} s + report {t_report:.1f} s = {t_suite + t_report:.1f} s")
    for k, v in sorted(stages.items()):
        print(f"  {k:<16} {v:7.1f} s")
    print(f"  {'metrics+other':<16} {other:7.1f} s")
    print(f"  exit status {results['summary']['exit_status']}, gates {results['summary']['gates']}")
    return t_suite + t_report


def main():
    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as rep:
        os.environ["RAYCHECK_CACHE_DIR"] = cache
        cold = once("cold (empty cache)", rep)
        warm = once("warm", rep)
    print(f"cold {cold:.0f} s (target < 300), warm {warm:.0f} s (target < 120)")


if __name__ == "__main__":
    main()
