"""One scene through every stage, and a suite of them through an executor.

``run_scene(task) -> SceneResult`` is the unit of work that executors ship
(a local process pool, Dask): a plain function of a picklable SceneTask,
returning a picklable SceneResult, and it never raises for a scene's own
problems -- a crash of the tracer or a reference becomes an ERROR verdict.
"""

from __future__ import annotations

import datetime
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

import numpy as np

from raycheck.tracer import load_scene, make_plan
from raycheck.tracer.errors import RaycheckError, UsageError

from .compare import compare, float32_note
from .model import REFERENCES, SceneResult, SceneTask, SuiteOptions, SuiteResult, Verdict
from .outputs import save_images
from .plan import make_scene_plan, probe_references
from .progress import stage
from .references import query_references, reference_module
from .reshading import add_shading_convention
from .verdict import decide

__all__ = ["run_scene", "run_suite", "load_tasks", "Executor", "SerialExecutor", "ProcessPoolExecutor",
           "display_path"]


def display_path(path) -> str:
    """The scene file as a reader wants it: relative to the working folder when inside it."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def _likely_causes(scene, ours, refs, failed) -> list:
    try:
        from raycheck.reports.diagnosis import likely_causes
    except ImportError:
        return []
    # The RefData objects themselves: likely_causes merges their oracle frame, shaded render and
    # shadow verdicts (reference_frame), which the ambient, depth-limit and grazing-offset rules read.
    data = {k: v for k, v in refs.items() if v.frame is not None or v.shaded is not None or v.occluded is not None}
    try:
        return [str(x) for x in likely_causes(scene, ours, data, failed)]
    except Exception as e:  # a diagnosis must never cost the verdict
        return [f"(diagnosis failed: {type(e).__name__}: {e})"]


def _keep_frame(folder, name: str, frame: dict) -> None:
    Path(folder).mkdir(parents=True, exist_ok=True)
    arrays: dict[str, np.ndarray] = {str(k): np.asarray(v) for k, v in frame.items()}
    np.savez_compressed(Path(folder) / f"{name}.npz", **arrays)  # type: ignore[arg-type]  # numpy's stub: **kwds as allow_pickle


def run_scene(task: SceneTask) -> SceneResult:
    """Run one scene: load, plan, render ours, references, compare, verdict, images."""
    path = Path(task.path)
    res = SceneResult(name=path.stem, file=display_path(path))
    try:
        # Stage 1, load.
        scene = load_scene(path)
        res.description = (scene.suite or {}).get("description", "")
        res.plan = make_plan(scene, aovs=("Z", "P", "N", "id", "lit")).as_dict()
        # Stage 2, plan.
        available = task.available if task.available is not None else probe_references(task.options.references)
        plan = make_scene_plan(scene, task, available=available)
        res.left_out = list(plan.left_out)
        res.precision = plan.precision
        if plan.unsupported:
            res.gates = []
            res.reasons = [f"the tracer declares it lacks: {', '.join(plan.unsupported)}"]
            res.verdict = Verdict.NOT_SUPPORTED
            return res
        # Stage 3, render ours.
        from .ours import render_ours

        stage("rendering")
        ours = render_ours(scene, path, task)
        res.timings["ours"] = ours.seconds
        if task.options.tracer_cmd and task.tracer is None:
            res.tracer = {"command": task.options.tracer_cmd, "argv": ours.argv, "stderr": ours.stderr[-20000:],
                          "seconds": ours.seconds, "sandbox": ours.sandbox}
        if ours.allowance:
            res.left_out.append({"what": "double-precision positions",
                                 "why": f"the tracer's image stores float32: positions allow {ours.allowance}"})
        if plan.external or task.caps is not None:
            res.left_out.append({"what": "precision class", "why": f"judged as a {plan.precision} tracer"
                                 + (" (declared)" if getattr(task.caps, "declared", False) else " (default)")})
        if task.options.frames_dir is not None:  # --ab: the tracer's frame, compared pixel by pixel later
            _keep_frame(task.options.frames_dir, res.name, ours.frame)
        # Stage 4, references.
        stage("references")
        refs = query_references(scene, plan, ours, task)
        res.references = {k: v.info for k, v in refs.items()}
        for k, v in refs.items():
            res.timings[k] = v.info.get("seconds", 0.0)
        # Stage 5, compare.
        stage("gates")
        out = compare(scene, plan, ours, refs, caps=task.caps, file=res.file)
        res.gates, res.metrics, res.outlier = out.gates, out.metrics, out.outlier
        res.left_out += out.left_out
        if plan.external:
            res.precision_note = float32_note(scene, plan, ours, refs, res.gates)
        if plan.error_vs_time:
            from .evt import error_vs_time

            t0 = time.perf_counter()
            stage("error vs time")
            res.error_vs_time = error_vs_time(scene, plan, no_cache=task.options.no_cache)
            res.timings["error_vs_time"] = time.perf_counter() - t0
        failed = [g.key for g in res.gates if g.status == "fail"]
        if failed:
            res.likely_causes = _likely_causes(scene, ours.frame, refs, failed)
            add_shading_convention(res, out, scene, ours.frame, refs, failed)  # reshading.py
        # Stage 7 (per scene), images for the report.
        res.images = save_images(task.options.report_dir, res.name, rgb=out.rgb, u8=out.u8)
    except UsageError:
        raise  # bad usage (a --tracer without {out}) stops the run: exit status 2
    except RaycheckError as e:
        if getattr(e, "exit_status", 1) == 2:
            raise
        res.error = str(e)
        if getattr(e, "stderr", None) is not None and task.options.tracer_cmd:  # a crashed tracer's stderr
            res.tracer = {"command": task.options.tracer_cmd, "argv": list(getattr(e, "argv", []) or []),
                          "stderr": str(e.stderr)[-20000:],  # type: ignore[attr-defined]  # getattr above
                          "returncode": getattr(e, "returncode", None)}
    except Exception as e:  # a bug must not lose the run: this scene is ERROR, with the cause
        if os.environ.get("RAYCHECK_DEBUG"):
            raise
        res.error = f"internal error: {type(e).__name__}: {' '.join(str(e).split())}"
    # Stage 6, verdict.
    return decide(res)


# ---- whole suites --------------------------------------------------------------------


class Executor(Protocol):
    """Runs ``fn`` over ``tasks``; calls ``on_result(i, result)`` as each finishes; returns results in task order.

    With ``stop``, a task's result for which ``stop(result)`` is true ends the starting of new tasks;
    the entries of the tasks that never ran are None.
    """

    def map(self, fn: Callable, tasks: list, on_result: Callable | None = None, *,
            stop: Callable | None = None) -> list: ...


class SerialExecutor:
    """In this process, one after another."""

    def map(self, fn, tasks, on_result=None, *, stop=None):
        out: list = []
        for i, t in enumerate(tasks):
            if out and stop is not None and out[-1] is not None and stop(out[-1]):
                out += [None] * (len(tasks) - i)
                break
            out.append(fn(t))
            if on_result:
                on_result(i, out[-1])
        return out


class ProcessPoolExecutor:
    """A local pool of ``jobs`` spawned processes (``-j``)."""

    def __init__(self, jobs: int):
        self.jobs = jobs

    def map(self, fn, tasks, on_result=None, *, stop=None):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor as Pool
        from concurrent.futures import as_completed

        out = [None] * len(tasks)
        with Pool(self.jobs, mp_context=mp.get_context("spawn")) as pool:
            futs = {pool.submit(fn, t): i for i, t in enumerate(tasks)}
            for f in as_completed(futs):
                i = futs[f]
                if f.cancelled():
                    continue
                out[i] = f.result()
                if on_result:
                    on_result(i, out[i])
                if stop is not None and stop(out[i]):
                    for g in futs:
                        g.cancel()  # only those not started yet; running ones finish
        return out


def load_tasks(paths, options: SuiteOptions, *, caps=None, tracer=None) -> list:
    """Stage 1 for the whole run: every scene loads and its suite block validates, or bad input stops it (exit 2)."""
    from raycheck.reports.gates import validate_suite_block

    for p in paths:
        validate_suite_block(load_scene(p), p)
    available = probe_references(options.references)
    return [SceneTask(str(p), options, tracer=tracer, caps=caps, index=i, available=available)
            for i, p in enumerate(paths)]


def _provenance(options: SuiteOptions, available: dict) -> dict:
    prov = {"python": platform.python_version(), "numpy": np.__version__, "platform": platform.platform(),
            "cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
            "settings": {"allow_incomplete": options.allow_incomplete, "cache": not options.no_cache,
                         "tracer": options.tracer_cmd or "raycheck (built in)",
                         "capabilities": options.capabilities}}
    for name in REFERENCES:
        if available.get(name, (False,))[0]:
            mod = reference_module(name)
            entry = {"version": mod.version()}
            if name == "povray":
                entry["sandbox"] = " ".join(str(x) for x in mod.sandbox_status())
            else:
                entry["variant"] = mod.select_variant()[0]
            prov[name] = entry
        else:
            prov[name] = None
    return prov


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("raycheck")
    except Exception:
        return "0.1.0"


def _maxfail_stop(maxfail: int | None) -> Callable | None:
    """``stop(result)`` for ``--maxfail N``: true from the N-th FAIL on (results arrive one at a time)."""
    if not maxfail:
        return None
    fails = [0]

    def stop(result) -> bool:
        fails[0] += result.verdict is Verdict.FAIL
        return fails[0] >= maxfail

    return stop


def run_suite(tasks: list, *, executor: Executor | None = None,
              on_result: Callable | None = None) -> SuiteResult:
    """Run every task (``load_tasks``) through ``executor`` (default: serially here) into one SuiteResult."""
    executor = executor or SerialExecutor()
    t0 = time.perf_counter()
    options = tasks[0].options if tasks else SuiteOptions()
    stop = _maxfail_stop(options.maxfail)
    scenes = executor.map(run_scene, tasks, on_result, stop=stop) if stop else executor.map(run_scene, tasks,
                                                                                             on_result)
    not_run = [Path(t.path).stem for t, s in zip(tasks, scenes, strict=True) if s is None]
    available = tasks[0].available if tasks and tasks[0].available is not None else {}
    return SuiteResult(scenes=[s for s in scenes if s is not None], not_run=not_run,
                       provenance=_provenance(options, available),
                       seconds=time.perf_counter() - t0,
                       created=datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
                       command="raycheck " + " ".join(sys.argv[1:]) if sys.argv else "raycheck suite",
                       raycheck_version=_version(), allow_incomplete=options.allow_incomplete)
