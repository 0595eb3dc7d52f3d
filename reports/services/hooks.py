"""The suite command's run hooks: where it runs, its progress display, baselines and history.

``reports.suite.run_suite_cli`` calls three hooks, so that the orchestrator
stays an orchestrator:

- :func:`running` (a context manager around the run): checks these options
  before anything renders, builds the executor (``-j`` / ``--dask``) and the
  progress display, and closes both;
- :func:`before_outputs`: ``--baseline`` (and ``--fail-on-regression``) marks
  regressions in the results record, ``--history`` appends the run;
- :func:`after_outputs`: ``--save-baseline`` and the report's history section.

``raycheck history`` and ``raycheck bless`` are in :mod:`raycheck.reports.commands`.
"""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path

from raycheck.tracer.errors import RenderError, UsageError

from ..pipeline.progress import make_display
from . import baseline as B
from .executors import make_executor
from .history import add_to_report, append, history_section, series
from .preflight import read_results, save_baseline_path

__all__ = ["running", "before_outputs", "after_outputs", "read_results", "default_jobs"]


def _opt(a, name, default=None):
    return getattr(a, name, default)


def default_jobs() -> int:
    """``-j``'s default: the cores this process may run on."""
    import os

    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def _check(a) -> None:
    if _opt(a, "fail_on_regression") and not _opt(a, "baseline"):
        raise UsageError("--fail-on-regression needs --baseline FILE (make one with --save-baseline FILE)")
    f = _opt(a, "regression_factor")
    if f is not None and not f > 1.0:
        raise UsageError(f"--regression-factor {f}: expected a factor above 1, e.g. 2")
    if _opt(a, "dask") and (_opt(a, "jobs") or 1) > 1:
        raise UsageError("-j and --dask exclude each other: give --dask local:N for N local Dask workers")


@contextlib.contextmanager
def running(a, n_scenes: int):
    """The executor for a suite run of ``n_scenes`` scenes, per the command line ``a``, with its display."""

    _check(a)
    # -j: every core by default (a cold suite waits on POV-Ray and Mitsuba processes, one per scene).
    jobs = max(1, _opt(a, "jobs") or (1 if _opt(a, "dask") else default_jobs()))
    ex = make_executor(_opt(a, "dask"), jobs=jobs if n_scenes > 1 else 1)
    try:
        for note in getattr(ex, "notes", []):
            print(f"raycheck: dask: {note}", file=sys.stderr)
        where = ex.describe() if ex.name != "inline" else ""
        display = make_display(n_scenes, where=where, quiet=bool(_opt(a, "quiet")))
        ex.on_event = display
        try:
            yield ex
        finally:
            if display is not None:
                display.close()
    finally:
        ex.close()


def before_outputs(result, paths, a) -> dict:
    """The results record of ``result`` (a SuiteResult), compared with ``--baseline`` and appended to ``--history``."""
    results = result.as_dict()
    if _opt(a, "baseline"):
        base = B.load(a.baseline)
        comp = B.compare(results, base, B.scene_hashes(paths), factor=_opt(a, "regression_factor"))
        results = B.apply_regressions(result, comp, fail=bool(_opt(a, "fail_on_regression")))
        for note in comp.provenance:
            print(f"baseline: provenance differs: {note}")
        for note in comp.not_compared:
            print(f"baseline: not compared: {note}")
        for name in comp.new_scenes:
            print(f"baseline: {name}: not in the baseline (bless it to add it)")
        word = "REGRESSION" if _opt(a, "fail_on_regression") else "regression (not failing the run)"
        for r in comp.regressions:
            print(f"{word} {r.text()}")
        print(f"baseline {a.baseline}: {comp.compared} metrics compared, {len(comp.regressions)} regressed, "
              f"{len(comp.improved)} improved")
    if _opt(a, "history"):
        try:
            run = append(a.history, results)
        except RenderError as e:  # a full disk: one line; the run's own outputs are still written
            print(f"raycheck: history: {e}", file=sys.stderr)
        else:
            results.setdefault("history", {})["run_id"] = run
    return results


def after_outputs(results: dict, paths, a) -> None:
    """Write ``--save-baseline`` and add the history section to ``--report``."""
    p = save_baseline_path(a)
    if p is not None:
        base = B.make_baseline(results, B.scene_hashes(paths),
                               factor=_opt(a, "regression_factor") or B.DEFAULT_FACTOR)
        with B.locked(p):  # not while a bless writes it
            B.save(p, base)
        n = sum(len(s["gates"]) for s in base["scenes"].values())
        print(f"baseline: wrote {p} ({len(base['scenes'])} scenes, {n} gate values)", file=sys.stderr)
    if _opt(a, "history") and _opt(a, "report"):

        last = _opt(a, "history_runs", 20) or 20
        add_to_report(Path(a.report) / "index.html", history_section(series(a.history, last=last), runs=last))
