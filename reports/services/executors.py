"""Where the suite's scenes run: in this process, a local process pool, or a Dask cluster.

The suite hands an executor ONE picklable per-scene function and a list of
picklable tasks; the executor returns the results in task order, whatever
order they finished in. Three kinds:

- :class:`InlineExecutor`: one after the other, in this process (``-j 1``).
- :class:`PoolExecutor`: a local pool of spawned processes (``-j N``). The
  workers die with this process (a parent-death signal), and each is told to
  use ``cores // N`` threads (``NUMBA_NUM_THREADS``, ``OMP_NUM_THREADS``, ...)
  so that N workers do not oversubscribe the machine.
- :class:`DaskExecutor`: a ``distributed`` cluster, either an existing
  scheduler (``--dask tcp://HOST:PORT``) or a ``LocalCluster`` of N
  single-thread worker processes started here (``--dask local[:N]``).

Lost workers. A scene whose worker process dies under it is run once more; if
its worker dies again, the scene's result is made by ``lost(task, why)`` (the
suite's ERROR record), and the run goes on. For the local pool the executor
counts the deaths itself (a broken pool is rebuilt and the unfinished scenes
resubmitted). For Dask the scheduler counts them: ``LocalCluster`` is started
with ``distributed.scheduler.allowed-failures = 1``; an existing scheduler
uses its own setting (default 3), which the executor reads and reports when
it is not 1 (start it with ``DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES=1``).
An exception raised by the function itself (not a death) is not retried: it
is deterministic, and the scene becomes ERROR at once.

Dependencies. ``map(..., after=A)`` starts task ``i`` only once task
``A[i]`` has ended (whatever its result); ``A[i]`` is None for a task that
waits for nothing, and always an earlier index. A multi-tracer run uses it to
start each scene's tracer tasks as soon as that scene's references are in the
cache, not after every scene's (for Dask, a real task dependency that the
scheduler sees; for the pool, a task is submitted only once its prerequisite
has ended).

Progress. Inside a task, :func:`raycheck.reports.pipeline.progress.stage` reports the
stage a scene is in; the executor carries those events back (a queue for the
pool, Dask's worker events for a cluster) to ``on_event(kind, key, info)``,
called in the calling thread only, with kind one of ``"start"``, ``"stage"``,
``"retry"``, ``"done"``.
"""

from __future__ import annotations

import logging
import os
import queue
import re
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from raycheck.tracer.errors import RaycheckError, UsageError

from ..pipeline import progress as P
from ..pipeline.model import SceneResult
from ..pipeline.run import display_path
from ..pipeline.verdict import decide

__all__ = ["Executor", "InlineExecutor", "PoolExecutor", "DaskExecutor", "make_executor", "parse_dask",
           "THREAD_VARS"]

# Thread-count variables of the libraries a worker may load (numba reads only its own).
# RAYCHECK_THREADS is the tracer's own count of render threads (tracer.render.default_threads).
THREAD_VARS = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS",
               "RAYCHECK_THREADS")
_TOPIC = "raycheck-progress"
_POLL_S = 0.2

Event = Callable[[str, str, dict], None]
Lost = Callable[[Any, str], Any]


def _noop(kind, key, info):
    return None


def _key_of(task, i: int) -> str:
    path = getattr(task, "path", None)
    if path is None and isinstance(task, (tuple, list)) and task:
        path = task[0]
    return Path(str(path)).stem if path is not None else str(i)


def lost_scene(task, why: str):
    """The result of a scene whose worker died twice, or whose function raised: an ERROR SceneResult."""

    path = getattr(task, "path", task)
    return decide(SceneResult(name=Path(str(path)).stem, file=display_path(path), error=why))


def _fatal(exc) -> bool:
    """Bad usage (exit status 2) stops the whole run rather than making one scene ERROR."""
    return isinstance(exc, RaycheckError) and getattr(exc, "exit_status", 1) == 2


def _why(exc) -> str:
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}"


class Executor:
    """Runs ``fn(task)`` for every task; subclasses decide where.

    ``on_event``, if set, receives every event (see the module docstring);
    ``map``'s own ``on_event`` argument overrides it.
    """

    name = "inline"
    workers = 1
    on_event: Event | None = None

    _halt = False

    def map(self, fn: Callable, tasks: Sequence, on_result: Callable | None = None, *,
            keys: Sequence[str] | None = None, lost: Lost | None = None, on_event: Event | None = None,
            stop: Callable | None = None, after: Sequence[int | None] | None = None) -> list:
        """``[fn(t) for t in tasks]``, in task order.

        Parameters
        ----------
        fn : callable
            A module-level (picklable) function of one task (the pipeline's ``run_scene``).
        tasks : sequence
            Picklable arguments, one per scene (``SceneTask``).
        on_result : callable, optional
            ``on_result(i, result)`` as each task finishes (the pipeline's Executor protocol).
        keys : sequence of str, optional
            One unique label per task, used in events; default: the scene file's stem.
        lost : callable, optional
            ``lost(task, why) -> result``: the result of a task whose worker
            died twice, or whose function raised; default :func:`lost_scene`.
        on_event : callable, optional
            ``on_event(kind, key, info)``, see the module docstring.
        stop : callable, optional
            ``stop(result) -> bool``, asked of each result as it arrives: once true, no further task
            starts (``--maxfail``), tasks already running finish, and the entries of the tasks that
            never ran are None.
        after : sequence of int or None, optional
            ``after[i]``: the index of the task that task ``i`` waits for (an earlier one), or None.
        """
        keys = list(keys) if keys is not None else [_key_of(t, i) for i, t in enumerate(tasks)]
        deps = list(after) if after is not None else [None] * len(tasks)
        if len(deps) != len(tasks) or any(d is not None and not 0 <= d < i for i, d in enumerate(deps)):
            raise ValueError("after: expected one entry per task, each None or the index of an earlier task")
        user = on_event or self.on_event or _noop
        index = {k: i for i, k in enumerate(keys)}
        self._halt = False

        def events(kind, key, info):
            user(kind, key, info)
            if kind == "done":
                if on_result is not None:
                    on_result(index[key], info["result"])
                if stop is not None and not self._halt and stop(info["result"]):
                    self._halt = True

        self._after = deps
        return self._map(fn, list(tasks), keys, lost or lost_scene, events)

    _after: list = []

    def _map(self, fn, tasks, keys, lost, on_event) -> list:
        raise NotImplementedError

    def describe(self) -> str:
        return self.name

    def close(self) -> None:
        return None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class InlineExecutor(Executor):
    """Every task in this process, in order."""

    def _map(self, fn, tasks, keys, lost, on_event):
        out: list = []
        for key, task in zip(keys, tasks, strict=True):
            if self._halt:
                out.append(None)
                continue
            on_event("start", key, {"worker": "main"})
            with P.reporting(key, lambda ev: on_event("stage", ev["key"], ev)):
                try:
                    res = fn(task)
                except Exception as e:  # the suite's function raised: ERROR, not a lost run
                    if _fatal(e):
                        raise
                    res = lost(task, _why(e))
            out.append(res)
            on_event("done", key, {"result": res})
        return out


# ---- local process pool ------------------------------------------------------------


def _set_pdeathsig():
    """Ask Linux to kill this process when its parent dies (no-op elsewhere)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes
        import signal

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


_WORKER_QUEUE = None


def _pool_init(threads: int, events, parent: int):
    """Pool worker start-up: bounded threads, die with the parent, an event queue."""
    global _WORKER_QUEUE
    for var in THREAD_VARS:  # before numpy / numba / OpenMP are loaded, which read them once
        os.environ[var] = str(threads)
    try:
        from raycheck.tracer.procs import worker_initializer
    except ImportError:  # without tracer.procs: the parent-death signal by hand
        _set_pdeathsig()
    else:
        worker_initializer()  # parent-death signal; SIGINT left to the parent
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)
    _WORKER_QUEUE = events


def _pool_task(fn, key, task):
    q = _WORKER_QUEUE
    pid = os.getpid()

    def sink(ev):
        try:
            q.put(("stage", key, ev))
        except Exception:  # a progress message is never worth a scene
            pass

    sink({"key": key, "stage": "started", "worker": f"pid {pid}", "pid": pid, "t": time.time()})
    with P.reporting(key, sink):
        return fn(task)


@dataclass
class _Pending:
    index: int
    attempts: int = 0


class PoolExecutor(Executor):
    """A local pool of ``jobs`` spawned worker processes.

    Spawn, not fork: numba's OpenMP layer and drjit's LLVM are not fork-safe.
    """

    name = "pool"

    def __init__(self, jobs: int, *, threads: int | None = None):
        if jobs < 1:
            raise UsageError(f"-j {jobs}: expected a number of worker processes of at least 1")
        self.workers = jobs
        self.threads = threads or max(1, (os.cpu_count() or 1) // jobs)

    def describe(self) -> str:
        return f"local pool of {self.workers} processes ({self.threads} thread(s) each)"

    def _map(self, fn, tasks, keys, lost, on_event):
        import multiprocessing as mp
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
        from concurrent.futures.process import BrokenProcessPool

        ctx = mp.get_context("spawn")
        results: dict[int, Any] = {}
        todo = {i: _Pending(i) for i in range(len(tasks))}
        while todo:
            events = ctx.SimpleQueue()  # put() writes the pipe at once: a 'started' survives a kill
            started: dict[str, int] = {}  # scene -> pid of the worker that took it
            pool = ProcessPoolExecutor(min(self.workers, len(todo)), mp_context=ctx, initializer=_pool_init,
                                       initargs=(self.threads, events, os.getpid()))
            broken = False
            procs: dict = {}  # pid -> Process, to tell afterwards which worker died
            try:
                # Submitted as workers free up, not all at once: a task queued in the pool cannot be
                # cancelled, and --maxfail must start nothing after the failure that reaches it.
                queued = sorted(todo)
                futs: dict = {}
                live: set = set()
                self._fill(pool, fn, tasks, keys, queued, futs, live, results)
                while live:
                    done, live = wait(live, timeout=_POLL_S, return_when=FIRST_COMPLETED)
                    procs.update(getattr(pool, "_processes", None) or {})
                    self._drain(events, started, on_event)
                    for f in done:
                        i = futs[f]
                        if f.cancelled():  # --maxfail reached before it started
                            results[i] = None
                            todo.pop(i, None)
                            continue
                        try:
                            res = f.result()
                        except BrokenProcessPool:
                            broken = True
                            continue
                        except Exception as e:  # raised by fn: deterministic, not retried
                            if _fatal(e):
                                raise
                            res = lost(tasks[i], _why(e))
                        results[i] = res
                        todo.pop(i, None)
                        on_event("done", keys[i], {"result": res})
                    if broken:
                        break
                    self._fill(pool, fn, tasks, keys, queued, futs, live, results)
            finally:
                procs.update(getattr(pool, "_processes", None) or {})
                pool.shutdown(wait=True, cancel_futures=True)
                self._drain(events, started, on_event)
                events.close()
            if self._halt:  # --maxfail reached: what is left is not run, nor retried
                results.update(dict.fromkeys(todo))
                break
            if not broken:
                break
            # The pool broke: a worker died, and the pool ended the others (SIGTERM). Only the scenes
            # that were running on a worker that died otherwise count a death; if that cannot be told,
            # every scene that had started does (and, if none had, every unfinished one), so that a
            # scene that kills its worker always ends.
            dead = {pid for pid, pr in procs.items() if pr.exitcode not in (None, 0, -15)}
            charged = [i for i in todo if started.get(keys[i]) in dead] \
                or [i for i in todo if keys[i] in started] or list(todo)
            for i in sorted(todo):
                if i not in charged:
                    continue
                todo[i].attempts += 1
                if todo[i].attempts >= 2:
                    results[i] = lost(tasks[i], "its worker process died twice while running it")
                    todo.pop(i)
                    on_event("done", keys[i], {"result": results[i]})
                else:
                    on_event("retry", keys[i], {"why": "its worker process died; running it once more"})
        return [results[i] for i in range(len(tasks))]

    def _fill(self, pool, fn, tasks, keys, queued: list, futs: dict, live: set, results: dict) -> None:
        """Submit queued tasks whose prerequisite has ended until every worker has one (none once
        --maxfail has halted the run)."""
        while len(live) < self.workers and not self._halt:
            i = next((j for j in queued if self._after[j] is None or self._after[j] in results), None)
            if i is None:  # every queued task waits for one still running
                return
            queued.remove(i)
            f = pool.submit(_pool_task, fn, keys[i], tasks[i])
            futs[f] = i
            live.add(f)

    @staticmethod
    def _drain(events, started, on_event):
        while True:
            try:
                if events.empty():
                    return
                kind, key, ev = events.get()
            except (OSError, ValueError, EOFError):
                return
            if ev.get("stage") == "started":
                started[key] = ev.get("pid")
                on_event("start", key, {"worker": ev.get("worker", "")})
            else:
                on_event(kind, key, ev)


# ---- Dask ----------------------------------------------------------------------------


def parse_dask(spec: str) -> tuple[str, int | str | None]:
    """``--dask`` values: ``("local", N or None)`` or ``("address", "tcp://HOST:PORT")``."""
    m = re.fullmatch(r"local(?::(\d+))?", spec.strip())
    if m:
        n = int(m.group(1)) if m.group(1) else None
        if n is not None and n < 1:
            raise UsageError(f"--dask {spec}: expected local or local:N with N >= 1 workers")
        return "local", n
    if re.fullmatch(r"(tcp|tls|ws|wss|inproc|ucx)://\S+", spec.strip()):
        return "address", spec.strip()
    raise UsageError(f"--dask {spec!r}: expected tcp://HOST:PORT (an existing scheduler) or local[:N]")


def _dask_task(fn, key, task):
    """Runs on a Dask worker: bounded threads, stage events through the worker's event log."""
    from distributed import get_worker

    for var in THREAD_VARS:
        os.environ.setdefault(var, "1")
    worker = get_worker()

    def sink(ev):
        try:
            worker.log_event(_TOPIC, ev)
        except Exception:  # a progress message is never worth a scene
            pass

    sink({"key": key, "stage": "started", "worker": worker.address, "t": time.time()})
    with P.reporting(key, sink):
        return fn(task)


def _dask_task_after(fn, key, task, _prerequisite):
    """A task that waited for another (its result is not used: only its having ended)."""
    return _dask_task(fn, key, task)


class DaskExecutor(Executor):
    """Tasks on a ``distributed`` cluster: an existing scheduler or a LocalCluster started here.

    Parameters
    ----------
    spec : str
        ``tcp://HOST:PORT`` or ``local`` / ``local:N``.
    connect_timeout : float
        Seconds to wait for the scheduler.
    """

    name = "dask"

    def __init__(self, spec: str, *, connect_timeout: float = 15.0):
        try:
            import dask
            from distributed import Client, LocalCluster
        except ImportError:
            raise UsageError("--dask needs the 'distributed' package: pip install 'raycheck[dask]'") from None
        kind, arg = parse_dask(spec)
        self.spec = spec
        self.cluster = None
        self.notes: list[str] = []
        if kind == "local":
            n = arg or (os.cpu_count() or 1)
            # One retry after a worker death, as for the local pool.
            with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
                self.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                            dashboard_address=":0", env={v: "1" for v in THREAD_VARS},
                                            silence_logs=logging.ERROR)
            self.client = Client(self.cluster, timeout=connect_timeout)
        else:
            try:
                self.client = Client(arg, timeout=connect_timeout)
            except OSError as e:
                raise UsageError(f"--dask {arg}: cannot reach the scheduler ({' '.join(str(e).split())}); "
                                 "start one with 'dask scheduler' and workers with 'dask worker ADDRESS "
                                 "--nthreads 1'") from None
            try:
                allowed = self.client.run_on_scheduler(_allowed_failures)
                if allowed != 1:
                    self.notes.append(f"the scheduler retries a scene up to {allowed} times after worker deaths "
                                      "(raycheck's rule is once: start it with "
                                      "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES=1)")
            except Exception:
                self.notes.append("could not read the scheduler's allowed-failures setting")
        self.workers = len(self.client.scheduler_info(n_workers=-1).get("workers", {})) \
            if _takes_n_workers(self.client) else len(self.client.scheduler_info().get("workers", {}))

    def describe(self) -> str:
        where = "LocalCluster" if self.cluster is not None else f"scheduler {self.spec}"
        return f"dask ({where}, {self.workers} worker(s))"

    def _map(self, fn, tasks, keys, lost, on_event):
        from distributed import wait
        from distributed.scheduler import KilledWorker

        inbox: queue.Queue = queue.Queue()
        by_key = {k: i for i, k in enumerate(keys)}
        seen_start: dict[str, str] = {}

        def handler(event):  # runs in the client's event-loop thread: only enqueue
            _, msg = event
            inbox.put(msg)

        self.client.subscribe_topic(_TOPIC, handler)
        token = f"{os.getpid()}-{time.time_ns()}"
        futs = {}
        by_index: dict[int, Any] = {}
        for i, (k, t) in enumerate(zip(keys, tasks, strict=True)):
            d = self._after[i]
            if d is None:
                f = self.client.submit(_dask_task, fn, k, t, key=f"raycheck-scene-{i}-{token}", pure=False,
                                       retries=0)
            else:  # the prerequisite's future as an argument: the scheduler holds the task until it ends
                f = self.client.submit(_dask_task_after, fn, k, t, by_index[d],
                                       key=f"raycheck-scene-{i}-{token}", pure=False, retries=0)
            futs[f] = i
            by_index[i] = f
        results: dict[int, Any] = {}
        live = set(futs)
        try:
            while live:
                try:
                    done = wait(list(live), timeout=_POLL_S, return_when="FIRST_COMPLETED").done
                except TimeoutError:
                    done = ()
                self._drain(inbox, by_key, seen_start, on_event)
                for f in list(done):
                    live.discard(f)
                    i = futs[f]
                    if f.status == "finished":
                        out = f.result()
                    else:
                        exc = f.exception()
                        if _fatal(exc):
                            raise exc
                        if isinstance(exc, KilledWorker):
                            why = "its Dask worker died while running it, and again on the retry"
                        else:
                            why = _why(exc)
                        out = lost(tasks[i], why)
                    results[i] = out
                    on_event("done", keys[i], {"result": out})
                if self._halt and live:
                    # Cancelled futures may have started on a worker: they are not waited for either.
                    self.client.cancel(list(live))
                    for f in live:
                        results[futs[f]] = None
                    live = set()
        finally:
            self._drain(inbox, by_key, seen_start, on_event)
            try:
                self.client.unsubscribe_topic(_TOPIC)
            except Exception:
                pass
            for f in futs:
                f.release()
        return [results[i] for i in range(len(tasks))]

    @staticmethod
    def _drain(inbox, by_key, seen_start, on_event):
        while True:
            try:
                ev = inbox.get_nowait()
            except queue.Empty:
                return
            key = ev.get("key")
            if key not in by_key:
                continue
            if ev.get("stage") == "started":
                if key in seen_start:  # the same scene started again: its worker was lost
                    on_event("retry", key, {"why": f"its worker {seen_start[key]} was lost; running it again"})
                seen_start[key] = ev.get("worker", "")
                on_event("start", key, {"worker": ev.get("worker", "")})
            else:
                on_event("stage", key, ev)

    def close(self):
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()


def _allowed_failures(dask_scheduler=None):
    return int(dask_scheduler.allowed_failures)


def _takes_n_workers(client) -> bool:
    import inspect

    try:
        return "n_workers" in inspect.signature(client.scheduler_info).parameters
    except (TypeError, ValueError):
        return False


def make_executor(dask: str | None = None, *, jobs: int = 1) -> Executor:
    """The executor a command line asks for: ``--dask`` if given, else ``-j``'s pool, else inline."""
    if dask:
        return DaskExecutor(dask)
    if jobs > 1:
        return PoolExecutor(jobs)
    return InlineExecutor()
