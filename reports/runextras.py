"""The suite command's extras: where it runs, its progress, baselines, history, and ``bless``.

``reports.suite.run_suite_cli`` calls three hooks, so that the orchestrator
stays an orchestrator:

- :func:`running` (a context manager around the run): checks these options
  before anything renders, builds the executor (``-j`` / ``--dask``) and the
  progress display, and closes both;
- :func:`before_outputs`: ``--baseline`` (and ``--fail-on-regression``) marks
  regressions in the results record, ``--history`` appends the run;
- :func:`after_outputs`: ``--save-baseline`` and the report's history section.

``raycheck history`` and ``raycheck bless`` are :func:`history_cli` and
:func:`bless_cli`.
"""

from __future__ import annotations

import contextlib
import json
import sys
from pathlib import Path

from raycheck.tracer.errors import UsageError

from . import baseline as B

__all__ = ["running", "before_outputs", "after_outputs", "history_cli", "bless_cli"]


def _opt(a, name, default=None):
    return getattr(a, name, default)


def _check(a) -> None:
    if _opt(a, "fail_on_regression") and not _opt(a, "baseline"):
        raise UsageError("--fail-on-regression needs --baseline FILE (make one with --save-baseline FILE)")
    if _opt(a, "baseline") and hasattr(a, "fail_on_regression"):  # suite (bless may create its baseline)
        B.load(a.baseline)  # a missing or malformed baseline stops the run before it starts (exit 2)
    f = _opt(a, "regression_factor")
    if f is not None and not f > 1.0:
        raise UsageError(f"--regression-factor {f}: expected a factor above 1, e.g. 2")
    if _opt(a, "dask") and _opt(a, "jobs", 1) > 1:
        raise UsageError("-j and --dask exclude each other: give --dask local:N for N local Dask workers")


@contextlib.contextmanager
def running(a, n_scenes: int):
    """The executor for a suite run of ``n_scenes`` scenes, per the command line ``a``, with its display."""
    from .executors import make_executor
    from .progress import make_display

    _check(a)
    jobs = max(1, _opt(a, "jobs", 1) or 1)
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
        from .history import append

        run = append(a.history, results)
        results.setdefault("history", {})["run_id"] = run
    return results


def after_outputs(results: dict, paths, a) -> None:
    """Write ``--save-baseline`` and add the history section to ``--report``."""
    if _opt(a, "save_baseline"):
        p = Path(a.save_baseline)
        if p.is_dir() or a.save_baseline.endswith(("/", "\\")):
            p = p / "baseline.json"
        base = B.make_baseline(results, B.scene_hashes(paths),
                               factor=_opt(a, "regression_factor") or B.DEFAULT_FACTOR)
        B.save(p, base)
        n = sum(len(s["gates"]) for s in base["scenes"].values())
        print(f"baseline: wrote {p} ({len(base['scenes'])} scenes, {n} gate values)", file=sys.stderr)
    if _opt(a, "history") and _opt(a, "report"):
        from .history import add_to_report, history_section, series

        last = _opt(a, "history_runs", 20) or 20
        add_to_report(Path(a.report) / "index.html", history_section(series(a.history, last=last), runs=last))


# ---- raycheck history -------------------------------------------------------------------------


def history_cli(a) -> int:
    from .history import append, history_section, series, text_table

    if a.add:
        for f in a.add:
            run = append(a.dir, _read_results(f))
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


def _read_results(path) -> dict:
    try:
        doc = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise UsageError(f"{path}: no such results file (write one with 'raycheck suite --json FILE')") from None
    except (OSError, ValueError) as e:
        raise UsageError(f"{path}: not a results record ({' '.join(str(e).split())})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("scenes"), list):
        raise UsageError(f"{path}: scenes: expected the list of a results record (raycheck suite --json)")
    return doc


# ---- raycheck bless -----------------------------------------------------------------------------


def bless_cli(a) -> int:
    """Accept current values: from ``--results FILE``, or by running the named scenes now."""
    from .suite import SuiteOptions, discover, print_summary, run_suite

    base = B.load(a.baseline) if Path(a.baseline).exists() else None
    if a.results:
        results = _read_results(a.results)
        files = [Path(s.get("file", "")) for s in results["scenes"]]
        hashes = B.scene_hashes([f for f in files if f.is_file()])
        missing = [s["name"] for s, f in zip(results["scenes"], files) if not f.is_file()]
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
