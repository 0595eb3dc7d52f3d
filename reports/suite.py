"""Conformance suites: the command-line orchestrator over the pipeline (reports.pipeline).

    load -> plan -> render ours -> references -> compare (gates) -> verdict -> outputs

``raycheck suite`` discovers scenes, loads and validates them all (bad input
stops the run with exit status 2 before anything renders), runs each through
``reports.pipeline.run_scene`` on an executor (serial, a local process pool
with ``-j``), builds one SuiteResult and writes every output from it: the
summary line, JSON, JUnit, Markdown and the HTML report.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from pathlib import Path

from raycheck.tracer.errors import UsageError

from .pipeline import REFERENCES, ProcessPoolExecutor, SceneTask, SerialExecutor, SuiteOptions, SuiteResult, load_tasks
from .pipeline import run_scene as _run_task
from .pipeline import run_suite as _run_tasks
from .pipeline.compare import scene_size
from .pipeline.outputs import failure_lines, summary_line, write_json
from .services import hooks, multi, preflight

__all__ = ["BUILTIN_SUITE", "SuiteOptions", "discover", "run_scene", "run_suite", "run_suite_cli",
           "run_compare_cli", "scene_size", "REFERENCES", "print_summary"]

BUILTIN_SUITE = Path(__file__).resolve().parent / "suites" / "default"


def discover(paths: list[str] | None = None, *, filter: str | None = None) -> list[Path]:
    """Scene files: the given files, every *.yaml/*.json in given folders, or the built-in suite."""
    items = [Path(p) for p in (paths or [])] or [BUILTIN_SUITE]
    out: list[Path] = []
    for p in items:
        if p.is_dir():
            out += sorted(q for q in p.iterdir() if q.suffix.lower() in (".yaml", ".yml", ".json"))
        elif p.exists():
            out.append(p)
        else:
            raise UsageError(f"{p}: no such scene file or folder")
    if filter:
        out = [p for p in out if filter in p.stem]
    if not out:
        raise UsageError("no scenes to run" + (f" (filter {filter!r} matched none)" if filter else ""))
    return out


def run_scene(path: Path, options: SuiteOptions, *, tracer: Callable | None = None, caps=None) -> dict:
    """One scene's JSON record (the pytest plugin and tests use this; executors use pipeline.run_scene).

    ``tracer(scene) -> frame`` replaces our tracer (tests plant defects with
    it); it may also have ``tlists(scene, origins, directions, object_index)``
    and ``local(scene, plan)``.
    """
    from raycheck.reports.gates import validate_suite_block
    from raycheck.tracer import load_scene

    validate_suite_block(load_scene(path), str(path))
    return _run_task(SceneTask(str(path), options, tracer=tracer, caps=caps)).as_dict()


def run_suite(paths: list[Path], options: SuiteOptions, *, jobs: int = 1, executor=None, caps=None,
              progress: Callable[[int, int, object], None] | None = None) -> SuiteResult:
    """Load every scene (exit 2 on bad input), run them on ``executor`` (or ``jobs`` local processes)."""
    tasks = load_tasks(paths, options, caps=caps)
    if executor is None:
        executor = ProcessPoolExecutor(jobs) if jobs > 1 and len(tasks) > 1 else SerialExecutor()
    done = [0]

    def on_result(i, res):
        done[0] += 1
        if progress:
            progress(done[0], len(tasks), res)

    return _run_tasks(tasks, executor=executor, on_result=on_result)


# ---- command line ---------------------------------------------------------------------


def _print_progress(i, n, res):
    failed = [g.key for g in res.gates if g.status == "fail"]
    extra = ("  fails: " + ", ".join(failed)) if failed else (f"  {res.reasons[0]}" if res.reasons else "")
    secs = sum(v for v in res.timings.values() if isinstance(v, (int, float)))
    print(f"[{i:>3}/{n}] {res.name:<28} {res.verdict.value:<13} {secs:6.1f} s{extra}", file=sys.stderr, flush=True)


def print_summary(results: dict):
    """The summary line, then one line per reason of every scene that is not PASS."""
    print(summary_line(results["summary"]))
    if results["summary"].get("missing_references"):
        print("missing references: " + ", ".join(results["summary"]["missing_references"]))
    for sc in results["scenes"]:
        for line in failure_lines(sc):
            print(line)


def _finish_outputs(results: dict, a) -> None:
    if getattr(a, "json", None):
        write_json(a.json, results)
    if getattr(a, "junit", None):
        from .writers.formats import write_junit

        write_junit(results, a.junit)
    if getattr(a, "markdown", None):
        from .writers.formats import write_markdown

        write_markdown(results, a.markdown)
    if getattr(a, "report", None):
        from .writers.formats import write_markdown
        from .writers.html import write_html

        write_json(Path(a.report) / "results.json", results)
        write_markdown(results, Path(a.report) / "summary.md")
        page = write_html(results, Path(a.report), keep_images=getattr(a, "keep_images", False))
        print(f"report: {page}", file=sys.stderr)


def _capabilities(a):
    spec = getattr(a, "capabilities", None)
    if not spec:
        return None
    from .pipeline.tracer_contract import load_capabilities, query_capabilities

    if spec == "auto":
        if not a.tracer:
            raise UsageError("--capabilities auto needs --tracer CMD (it runs CMD's program with --capabilities)")
        return query_capabilities(a.tracer, timeout=60.0, sandbox=getattr(a, "tracer_sandbox", None) or "auto")
    return load_capabilities(spec)


def _options(a, *, multi: bool = False) -> SuiteOptions:
    # --tracer-sandbox require fails here and auto warns once (one line each); a multi-tracer run does it itself.
    if getattr(a, "tracer", None) and not multi:
        from .pipeline.tracer_sandbox import resolve, warn_once

        warn_once(resolve(getattr(a, "tracer_sandbox", None) or "auto")[1])
    return SuiteOptions(tracer_sandbox=getattr(a, "tracer_sandbox", None) or "auto",
                        strict=getattr(a, "strict", False) or os.environ.get("RAYCHECK_STRICT") == "1",
                        allow_incomplete=getattr(a, "allow_incomplete", False), no_cache=a.no_cache,
                        tracer_cmd=a.tracer, capabilities=getattr(a, "capabilities", None),
                        report_dir=Path(a.report) if getattr(a, "report", None) else None,
                        quiet=getattr(a, "quiet", False), maxfail=getattr(a, "maxfail", None),
                        # A report's plot, not a gate: measured for --report, or when asked for.
                        error_vs_time=bool(getattr(a, "report", None)) if getattr(a, "error_vs_time", None) is None
                        else bool(a.error_vs_time))


def _clear_images(options):
    if options.report_dir and (options.report_dir / "img").exists():
        import shutil

        shutil.rmtree(options.report_dir / "img")


def run_suite_cli(a) -> int:
    paths = discover(a.paths, filter=a.filter)
    preflight.check_suite(a)  # every file option, before any scene runs (exit 2)
    if multi.wanted(a):  # several tracers: reports/multi_suite.py
        if getattr(a, "maxfail", None):
            raise UsageError("--maxfail: not with several tracers (every cell of the matrix needs every scene); "
                             "drop --maxfail, or check one tracer with --tracer CMD")
        from .multi_suite import run_cli

        options = _options(a, multi=True)
        with hooks.running(a, len(paths)) as executor:
            return run_cli(a, paths, options, executor)
    options = _options(a)
    caps = _capabilities(a)
    _clear_images(options)

    with hooks.running(a, len(paths)) as executor:  # -j / --dask, and the progress display
        result = run_suite(paths, options, executor=executor, caps=caps)
    results = hooks.before_outputs(result, paths, a)  # as_dict(), after --baseline / --history
    if int(getattr(a, "verbose", 0) or 0) >= 1:  # -v: every gate of every scene, passing ones too
        for sc in results["scenes"]:
            print(f"\n{sc['name']}: {sc['verdict']}")
            _print_gate_table(sc)
        print()
    print_summary(results)
    _finish_outputs(results, a)
    hooks.after_outputs(results, paths, a)  # --save-baseline, the report's history section
    return results["summary"]["exit_status"]


def _print_gate_table(sc: dict) -> None:
    """Every gate of one scene record, passing ones too: value, threshold, metric (compare, suite -v)."""
    print(f"{'gate':<14} {'reference':<9} {'status':<13} {'value':>12} {'threshold':>12}  metric")
    for g in sc["gates"]:
        v = "" if g.get("value") is None else f"{g['value']:.4g}"
        t = "" if g.get("threshold") is None else f"{g['threshold']:.4g}"
        print(f"{g['name']:<14} {g['reference']:<9} {g['status']:<13} {v:>12} {t:>12}  "
              f"{g.get('metric') or g.get('why', '')}")


def run_compare_cli(a) -> int:
    preflight.check_suite(a)
    options = _options(a)
    options.error_vs_time = False
    _clear_images(options)
    result = run_suite([Path(a.scene)], options, caps=_capabilities(a))
    results = result.as_dict()
    sc = results["scenes"][0]
    print(f"{sc['name']}: {sc['verdict']}" + (f" (outlier: {sc['outlier']})" if sc.get("outlier") else ""))
    _print_gate_table(sc)
    for item in sc["left_out"]:
        print(f"left out: {item['what']}: {item['why']}")
    for ref, info in sc["references"].items():
        if info.get("status") != "ran":
            print(f"{ref}: {info.get('status')}: {info.get('reason')}")
    for line in failure_lines(sc):
        print(line)
    _finish_outputs(results, a)
    return result.exit_status
