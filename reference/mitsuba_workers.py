"""The processes that run Mitsuba for reference.mitsuba: a persistent worker per process, one-shot ones.

A job is a folder (``job.json``, ``in.npz``; :mod:`reference._mitsuba_worker` writes ``out.npz`` and
``out.json`` there). :func:`run_job` runs it in this process's persistent worker (:class:`_Server`)
when that is idle, else in a one-shot worker, under a timeout, and turns every failure into one
:class:`~tracer.errors.ReferenceFailed`. Why a persistent worker, and its rules, in
:mod:`reference.mitsuba`'s docstring.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import re
import subprocess
import sys
import threading
from pathlib import Path

from raycheck.tracer import procs
from raycheck.tracer.errors import ReferenceFailed

__all__ = ["run_job", "SERVER_JOBS"]

#: Resource limits of each worker process (the limits table's, see tracer.procs).
_WORKER_LIMITS = procs.ChildLimits()


#: Calls one persistent worker serves before it is replaced (bounded memory and CPU time: its
#: RLIMIT_CPU counts every call it served).
SERVER_JOBS = 64


class _Server:
    """A persistent worker (``_mitsuba_worker --serve``): job folders in on stdin, ``ok``/``error`` out."""

    def __init__(self, env: dict):
        import tempfile

        self.log = tempfile.TemporaryFile()  # its stderr, read back when it dies
        self.proc = procs.popen([sys.executable, "-P", "-m", "raycheck.reference._mitsuba_worker", "--serve"],
                                env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.log,
                                cwd=tempfile.gettempdir(), limits=_WORKER_LIMITS, text=True, bufsize=1)
        self.jobs = 0
        self.busy = threading.Lock()

    def call(self, jobdir: Path, timeout: float) -> tuple[str | None, str]:
        """Run one job; (answer, stderr tail): answer ``"ok"``, ``"error"``, or None when the worker died
        (its exit status is then ``self.proc.returncode``). Raises TimeoutError (the worker is killed)."""
        import select

        self.jobs += 1
        assert self.proc.stdin is not None and self.proc.stdout is not None
        try:
            self.proc.stdin.write(f"{jobdir}\n")
            self.proc.stdin.flush()
            ready, _, _ = select.select([self.proc.stdout], [], [], timeout)
        except (OSError, ValueError):  # it is gone already (a closed pipe)
            ready = [self.proc.stdout]
        if not ready:
            self.close()
            raise TimeoutError
        try:
            answer = self.proc.stdout.readline().strip()
        except (OSError, ValueError):
            answer = ""
        if answer in ("ok", "error"):
            return answer, ""
        self.close()  # it died: the exit status and what it printed
        self.log.seek(0)
        return None, self.log.read()[-20000:].decode(errors="replace")

    def close(self) -> None:
        procs.release(self.proc)
        for f in (self.proc.stdin, self.proc.stdout):
            with contextlib.suppress(Exception):
                f.close()  # type: ignore[union-attr]


_SERVERS: dict[tuple, _Server] = {}
_SERVERS_LOCK = threading.Lock()


def _server_for(env: dict) -> _Server | None:
    """This process's idle persistent worker for ``env`` (started if there is none), or None when it is
    busy (the caller runs a one-shot worker) or persistent workers are turned off."""
    if os.environ.get("RAYCHECK_MITSUBA_WORKER", "").lower() == "fresh":
        return None
    key = tuple(sorted(env.items()))
    with _SERVERS_LOCK:
        srv = _SERVERS.get(key)
        if srv is not None and (srv.proc.poll() is not None or srv.jobs >= SERVER_JOBS):
            if srv.busy.acquire(blocking=False):  # never close it under a call that is running
                srv.close()
                srv.busy.release()
                del _SERVERS[key]
                srv = None
            else:
                return None
        if srv is None:
            srv = _SERVERS[key] = _start_server(env)
        return srv if srv.busy.acquire(blocking=False) else None


_STARTER: list = []  # the one long-lived thread that starts persistent workers


def _start_server(env: dict) -> _Server:
    """A new persistent worker, started from a thread that lives as long as this process: the
    parent-death signal (tracer.procs) fires when the *thread* that started a child exits, and the
    references' threads end with each scene."""
    from concurrent.futures import ThreadPoolExecutor

    if not _STARTER:
        _STARTER.append(ThreadPoolExecutor(1, thread_name_prefix="raycheck-mitsuba-worker"))
    return _STARTER[0].submit(_Server, env).result()


def _forget_after_fork() -> None:
    # A forked child must not talk to its parent's worker, nor use a starter thread it does not have.
    _SERVERS.clear()
    _STARTER.clear()


os.register_at_fork(after_in_child=_forget_after_fork)


def _close_servers() -> None:
    with _SERVERS_LOCK:
        for srv in _SERVERS.values():
            srv.close()
        _SERVERS.clear()


atexit.register(_close_servers)


def run_job(jobdir: Path, env: dict, *, op: str, variant: str, timeout: float) -> None:
    """Run the job in ``jobdir`` (the persistent worker when it is idle, else a one-shot one); raises
    ReferenceFailed unless ``out.npz`` and ``out.json`` were written."""
    srv = _server_for(env)
    if srv is not None:
        served = srv.jobs
        try:
            answer, log = srv.call(jobdir.resolve(), timeout)
        except TimeoutError:
            raise ReferenceFailed(f"Mitsuba worker ({op}, {variant}) timed out after {timeout:g} s") from None
        finally:
            srv.busy.release()
        if answer == "error":
            err = (jobdir / "error.txt").read_text() if (jobdir / "error.txt").exists() else ""
            _failed(op, variant, None, err, env)
        elif answer is None and not served:
            _failed(op, variant, srv.proc.returncode, log, env)
        elif answer is None:
            # A worker that had served calls died: killed between calls (or by this one, which then
            # fails again below). This call runs once more in a one-shot worker.
            srv = None
    if srv is None:
        try:
            # Own process group, parent-death signal and rlimits (tracer.procs).
            r = procs.run([sys.executable, "-P", "-m", "raycheck.reference._mitsuba_worker", str(jobdir)],
                          env=env, cwd=str(jobdir), text=True, timeout=timeout, limits=_WORKER_LIMITS)
        except subprocess.TimeoutExpired:
            raise ReferenceFailed(f"Mitsuba worker ({op}, {variant}) timed out after {timeout:g} s") from None
        if r.returncode != 0 or not (jobdir / "out.npz").exists():
            _failed(op, variant, r.returncode, r.stderr or r.stdout, env)


def _failed(op: str, variant: str, returncode: int | None, output: str, env: dict):
    """Raise the ReferenceFailed of a worker that failed: its first error line and its last lines."""
    lines = (output or "").strip().splitlines()
    errors = [l.strip() for l in lines if re.match(r"^\s*\w*(Error|Exception)\b", l)]
    tail = " | ".join((errors[:1] + lines[-2:]) if errors else lines[-4:])[-800:]
    why = (f"aborted (SIGABRT, exit status {returncode}; with an llvm variant usually libLLVM failing to "
           f"compile a kernel: DRJIT_LIBLLVM_PATH={env.get('DRJIT_LIBLLVM_PATH')})"
           if returncode in (-6, 134) else "raised an exception" if returncode is None
           else f"failed with exit status {returncode}")
    raise ReferenceFailed(f"Mitsuba worker ({op}, {variant}) {why}: {tail}")
