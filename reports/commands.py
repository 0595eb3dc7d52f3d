"""The ``raycheck history`` and ``raycheck bless`` commands.

Both sit on top of the suite (bless may run scenes) and of the run services
(baselines, history), so they live above both, beside :mod:`raycheck.reports.suite`.
"""

from __future__ import annotations

import sys
from pathlib import Path

from .services import baseline as B
from .services.history import append, history_section, series, text_table
from .services.hooks import read_results, running
from .suite import SuiteOptions, discover, print_summary, run_suite

__all__ = ["history_cli", "bless_cli"]


# ---- raycheck history -------------------------------------------------------------------------


def history_cli(a) -> int:
    if a.add:
        for f in a.add:
            run = append(a.dir, read_results(f))
            print(f"history: {f} appended as run {run}", file=sys.stderr)
    if a.html:
        hist = series(a.dir, last=a.last)
        page = f"<!doctype html><meta charset=utf-8><title>raycheck history</title><body>" \
               f"{history_section(hist, runs=a.last)}</body>"
        Path(a.html).write_text(page)
        print(f"history: wrote {a.html}", file=sys.stderr)
    if not a.add and not a.html:
        hist = series(a.dir, last=a.last)
        if a.filter:
            hist = {k: v for k, v in hist.items() if a.filter in k}
        print(text_table(hist) or "history: no runs")
    return 0


# ---- raycheck bless -----------------------------------------------------------------------------


def bless_cli(a) -> int:
    """Accept current values: from ``--results FILE``, or by running the named scenes now."""
    base = B.load(a.baseline) if Path(a.baseline).exists() else None
    if a.results:
        results = read_results(a.results)
        files = [Path(s.get("file", "")) for s in results["scenes"]]
        hashes = B.scene_hashes([f for f in files if f.is_file()])
        missing = [s["name"] for s, f in zip(results["scenes"], files, strict=True) if not f.is_file()]
        if missing:
            print(f"bless: scene files not found for {', '.join(missing)}: their hash is not recorded",
                  file=sys.stderr)
    else:
        paths = discover(a.paths, filter=a.filter)
        options = SuiteOptions(tracer_cmd=a.tracer, no_cache=a.no_cache, quiet=True)
        with running(a, len(paths)) as ex:
            results = run_suite(paths, options, executor=ex).as_dict()
        print_summary(results)
        hashes = B.scene_hashes(paths)
    new, changes = B.bless(base, results, hashes, filter=a.filter, force=a.force)
    B.save(a.baseline, new)
    for line in changes:
        print(f"blessed {line}")
    print(f"bless: wrote {a.baseline} ({len(changes)} scene(s) accepted, "
          f"{len(new['scenes']) - len(changes)} kept)")
    return 0
