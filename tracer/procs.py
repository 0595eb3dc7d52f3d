"""Child processes and run folders that never outlive raycheck.

Every process raycheck starts (POV-Ray, the Mitsuba worker, an external
tracer, pool workers) goes through this module, so that neither a kill -9, a
SIGTERM, a Ctrl-C nor a crash leaves a process or a temporary folder behind.

Stages of one child's life:

1. **Start** (:func:`popen`, :func:`run`): the child gets its own session and
   process group (so one ``killpg`` reaches everything it forks), a
   parent-death signal (SIGKILL when raycheck dies, however it dies) and
   ``RLIMIT_CPU`` / ``RLIMIT_AS`` / ``RLIMIT_FSIZE`` from the limits table
   (``tracer.spec.LIMITS``: ``child_cpu_seconds``, ``child_address_space``,
   ``child_file_size``), each clamped to the hard limit raycheck itself runs
   under (a lower ``ulimit -v`` is honoured, never an error in the child).
   Where util-linux's ``setpriv`` and ``prlimit`` exist, the child is started
   through them (``prlimit ... -- setpriv --pdeathsig KILL -- argv``): no
   Python code runs between fork and exec, which is what makes this safe in
   a process with threads. Elsewhere a ``preexec_fn`` does the same through
   ``prctl`` (ctypes) and ``setrlimit``.
2. **Registry**: live groups and run folders are registered. On SIGTERM or
   SIGINT the handler that the CLI installs (:func:`install_signal_handlers`)
   kills every registered group and every direct child, removes the run
   folders and exits 143 (SIGTERM) or 130 (SIGINT, as KeyboardInterrupt).
3. **The reaper**, for kill -9: at the first registration a tiny watchdog
   process is started that holds the read end of a pipe. It learns every
   group and folder as it is registered; when the pipe reaches end-of-file
   (raycheck is gone, whatever killed it) it kills the groups still listed,
   removes the folders still listed and exits.
4. **Forks**: a child forked from Python (a ``fork`` process pool) gets the
   parent-death signal too, through ``os.register_at_fork``; pools started
   with ``spawn`` pass :func:`worker_initializer` as their initializer.
5. **Run folders** (:func:`run_folder`): ``$TMPDIR/raycheck-<kind>-XXXX``
   with an owner marker (pid, process start time, pid namespace). They are
   removed on exit and :func:`sweep_stale_run_folders` (run by the CLI at
   start-up) removes those whose owner is dead.

The parent-death signal is tied to the *thread* that started the child: start
long-lived children from a thread that outlives them (the main thread or a
pool thread that waits for the child, as :func:`run` does).

A program that raises its own privileges or changes uid (``setpriv
--reuid``) loses the parent-death signal at that moment; POV-Ray's sandbox
therefore sets it again after the uid change (``reference/povray.py``).
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from .errors import RaycheckError
from .spec import LIMITS

__all__ = [
    "ChildLimits",
    "ChildStartFailed",
    "popen",
    "run",
    "release",
    "kill_group",
    "run_folder",
    "make_run_folder",
    "remove_run_folder",
    "default_limits",
    "sweep_stale_run_folders",
    "install_signal_handlers",
    "cleanup",
    "worker_initializer",
    "live_groups",
    "live_folders",
    "MARKER",
    "RUN_FOLDER_PREFIX",
]

MARKER = ".raycheck-owner"
RUN_FOLDER_PREFIX = "raycheck-"
#: Seconds a signal handler waits for the main thread to unwind before exiting hard.
EXIT_GRACE_SECONDS = 2.0

_PR_SET_PDEATHSIG = 1
_RLIM = {"cpu": "RLIMIT_CPU", "as": "RLIMIT_AS", "fsize": "RLIMIT_FSIZE", "core": "RLIMIT_CORE"}


class ChildStartFailed(RaycheckError):
    """A child process could not be started with its limits (exit status 3)."""

    exit_status = 3


@dataclass(frozen=True)
class ChildLimits:
    """Resource limits of one child process; None leaves a limit as inherited.

    Attributes
    ----------
    cpu_seconds : int or None
        ``RLIMIT_CPU`` soft limit (SIGXCPU); the hard limit is 5 s later (SIGKILL).
    address_space : int or None
        ``RLIMIT_AS`` in bytes.
    file_size : int or None
        ``RLIMIT_FSIZE`` in bytes: the largest file the child may write.
    core : int or None
        ``RLIMIT_CORE``; 0 means no core files.
    """

    cpu_seconds: int | None = LIMITS["child_cpu_seconds"]
    address_space: int | None = LIMITS["child_address_space"]
    file_size: int | None = LIMITS["child_file_size"]
    core: int | None = 0

    def effective(self) -> dict[str, tuple[int, int]]:
        """``{"cpu"|"as"|"fsize"|"core": (soft, hard)}``, clamped to this process's hard limits."""
        import resource

        want = {"cpu": self.cpu_seconds, "as": self.address_space, "fsize": self.file_size, "core": self.core}
        out = {}
        for key, value in want.items():
            if value is None:
                continue
            soft = int(value)
            hard = soft + 5 if key == "cpu" else soft
            cur_hard = resource.getrlimit(getattr(resource, _RLIM[key]))[1]
            if cur_hard != resource.RLIM_INFINITY:
                hard = min(hard, cur_hard)
                soft = min(soft, hard)
            out[key] = (soft, hard)
        return out


def default_limits() -> ChildLimits:
    """The limits table's values (read at call time, so tests may change LIMITS)."""
    return ChildLimits(cpu_seconds=LIMITS["child_cpu_seconds"], address_space=LIMITS["child_address_space"],
                       file_size=LIMITS["child_file_size"], core=0)


# ---- Process identity ------------------------------------------------------------


def _start_time(pid: int) -> str | None:
    """Field 22 of /proc/PID/stat (start time in clock ticks), None if there is no such process."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            data = f.read()
    except OSError:
        return None
    # comm may contain spaces and parentheses: split after the last ')'.
    rest = data[data.rfind(b")") + 2:].split()
    return rest[19].decode() if len(rest) > 19 else None


def _pid_ns() -> str:
    try:
        return os.readlink("/proc/self/ns/pid")
    except OSError:
        return ""


def _alive(pid: int, start: str | None) -> bool:
    now = _start_time(pid)
    if now is None:
        return False
    return start is None or now == start


def _direct_children(pid: int) -> list[int]:
    """Pids whose parent is ``pid`` (a /proc walk; empty where /proc is missing)."""
    out: list[int] = []
    try:
        names = os.listdir("/proc")
    except OSError:
        return out
    for name in names:
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat", "rb") as f:
                data = f.read()
        except OSError:
            continue
        rest = data[data.rfind(b")") + 2:].split()
        if len(rest) > 1 and int(rest[1]) == pid:
            out.append(int(name))
    return out


# ---- The registry and the reaper -------------------------------------------------

_lock = threading.RLock()
_groups: dict[int, str] = {}  # pgid -> start time of its leader
_folders: set[str] = set()
_reaper: subprocess.Popen | None = None
_reaper_pid_owner: int | None = None  # the process that started the reaper

# The reaper reads "+g PGID", "-g PGID", "+d PATH", "-d PATH" lines; at EOF it
# kills the groups and removes the folders still listed. Standard library
# only, no site packages: it starts in a few milliseconds.
_REAPER_CODE = r"""
import os, shutil, signal, sys
signal.signal(signal.SIGINT, signal.SIG_IGN)
signal.signal(signal.SIGTERM, signal.SIG_IGN)
groups, folders = set(), set()
for line in sys.stdin.buffer:
    op, _, arg = line.decode("utf-8", "surrogateescape").rstrip("\n").partition(" ")
    {"+g": groups.add, "-g": groups.discard, "+d": folders.add, "-d": folders.discard}.get(op, len)(arg)
for g in groups:
    try:
        os.killpg(int(g), signal.SIGKILL)
    except (OSError, ValueError):
        pass
for d in folders:
    shutil.rmtree(d, ignore_errors=True)
"""


def _tell_reaper(line: str) -> None:
    global _reaper, _reaper_pid_owner
    with _lock:
        if _reaper is None or _reaper_pid_owner != os.getpid() or _reaper.poll() is not None:
            try:
                _reaper = subprocess.Popen([sys.executable, "-I", "-S", "-c", _REAPER_CODE], stdin=subprocess.PIPE,
                                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                           start_new_session=True, close_fds=True)
            except OSError:
                _reaper = None
                return
            _reaper_pid_owner = os.getpid()
            for g in _groups:
                _reaper_write(f"+g {g}\n")
            for d in _folders:
                _reaper_write(f"+d {d}\n")
        _reaper_write(line)


def _reaper_write(line: str) -> None:
    try:
        assert _reaper is not None and _reaper.stdin is not None
        _reaper.stdin.write(line.encode("utf-8", "surrogateescape"))
        _reaper.stdin.flush()
    except (OSError, ValueError, AssertionError):
        pass


def _register_group(pgid: int) -> None:
    with _lock:
        _groups[pgid] = _start_time(pgid) or ""
        _tell_reaper(f"+g {pgid}\n")


def _unregister_group(pgid: int) -> None:
    with _lock:
        if _groups.pop(pgid, None) is not None:
            _tell_reaper(f"-g {pgid}\n")


def live_groups() -> list[int]:
    """Process groups of children that are registered now (for tests and diagnostics)."""
    with _lock:
        return list(_groups)


def live_folders() -> list[str]:
    """Run folders that are registered now."""
    with _lock:
        return sorted(_folders)


def kill_group(pgid: int, sig: int = signal.SIGKILL) -> None:
    """Send ``sig`` to a process group; a group that is gone is not an error."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(pgid, sig)


def cleanup(*, children: bool = False) -> None:
    """Kill every registered group (and, with ``children``, every direct child); remove the run folders."""
    with _lock:
        groups = list(_groups.items())
        folders = list(_folders)
    me = os.getpid()
    reaper = _reaper.pid if _reaper is not None and _reaper_pid_owner == me else None
    for pgid, start in groups:
        if not start or _alive(pgid, start):
            kill_group(pgid)
    for pid in _direct_children(me) if children else ():
        if pid != reaper:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(pid, signal.SIGKILL)
    for d in folders:
        shutil.rmtree(d, ignore_errors=True)
    with _lock:
        for pgid, _ in groups:
            _unregister_group(pgid)
        for d in folders:
            _folders.discard(d)
            _tell_reaper(f"-d {d}\n")


# ---- Starting children -----------------------------------------------------------

_libc = None


def _prctl():
    global _libc
    if _libc is None:
        _libc = ctypes.CDLL(None, use_errno=True)
    return _libc.prctl


def _set_pdeathsig(parent: int) -> None:
    """In a child: SIGKILL when the parent dies; exit at once if it already has."""
    with contextlib.suppress(Exception):
        _prctl()(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    if os.getppid() != parent:
        os._exit(137)


def _wrapper_tools() -> tuple[str, str] | None:
    if os.environ.get("RAYCHECK_PROCS_PREEXEC"):  # the fallback path, for tests
        return None
    a, b = shutil.which("prlimit"), shutil.which("setpriv")
    return (a, b) if (a and b and sys.platform.startswith("linux")) else None


def _wrapped_argv(argv: list[str], eff: dict, *, pdeathsig: bool) -> list[str] | None:
    tools = _wrapper_tools()
    if tools is None:
        return None
    prlimit, setpriv = tools
    out = [prlimit] + [f"--{key}={s}:{h}" for key, (s, h) in eff.items()] + ["--"]
    if pdeathsig:
        out += [setpriv, "--pdeathsig", "KILL", "--"]
    return out + list(argv)


def _preexec(eff: dict, parent: int, pdeathsig: bool):
    import resource

    prctl = _prctl()  # resolved before the fork
    pairs = [(getattr(resource, _RLIM[k]), v) for k, v in eff.items()]

    def apply():
        if pdeathsig:
            prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
            if os.getppid() != parent:
                os._exit(137)
        for which, value in pairs:
            resource.setrlimit(which, value)
    return apply


def popen(argv, *, limits: ChildLimits | None = None, pdeathsig: bool = True, **popen_kwargs) -> subprocess.Popen:
    """Start ``argv`` as a registered child: own process group, parent-death signal, rlimits.

    Parameters
    ----------
    argv : sequence of str
        The command; ``argv[0]`` is looked up on PATH as by subprocess.
    limits : ChildLimits, optional
        Defaults to the limits table (:func:`default_limits`).
    pdeathsig : bool
        SIGKILL the child when raycheck dies (default).
    **popen_kwargs
        Passed to :class:`subprocess.Popen` (not ``preexec_fn`` or
        ``start_new_session``, which this function sets).

    Returns
    -------
    subprocess.Popen
        Its ``pid`` is also its process group id. Hand it to :func:`release`
        when done (or use :func:`run`).

    Raises
    ------
    FileNotFoundError, PermissionError
        ``argv[0]`` cannot be executed (as subprocess raises them).
    ChildStartFailed
        The limits could not be applied in the child.
    """
    argv = [os.fspath(a) for a in argv]
    if not argv:
        raise ValueError("argv must not be empty")
    path = os.pathsep.join(os.get_exec_path(popen_kwargs.get("env")))
    exe = argv[0] if os.sep in argv[0] else shutil.which(argv[0], path=path)
    if exe is None or not os.path.exists(exe):
        raise FileNotFoundError(2, "No such file or directory", argv[0])
    if not os.access(exe, os.X_OK):
        raise PermissionError(13, "Permission denied", argv[0])
    eff = (limits or default_limits()).effective()
    wrapped = _wrapped_argv([exe] + argv[1:], eff, pdeathsig=pdeathsig)
    for key in ("preexec_fn", "start_new_session", "process_group"):
        if key in popen_kwargs:
            raise ValueError(f"procs.popen sets {key} itself")
    popen_kwargs.setdefault("close_fds", True)
    with _lock:  # registration is atomic with the start, so a signal between them cannot lose the group
        try:
            if wrapped is not None:
                proc = subprocess.Popen(wrapped, start_new_session=True, **popen_kwargs)
            else:
                proc = subprocess.Popen([exe] + argv[1:], start_new_session=True,
                                        preexec_fn=_preexec(eff, os.getpid(), pdeathsig), **popen_kwargs)
        except subprocess.SubprocessError as e:  # the preexec_fn failed in the child
            raise ChildStartFailed(f"cannot start {os.path.basename(argv[0])} with its resource limits ({e}); "
                                   "check ulimit -a") from None
        _register_group(proc.pid)
    return proc


def release(proc: subprocess.Popen) -> None:
    """Kill what is left of a child's process group, reap the child and unregister it."""
    kill_group(proc.pid)
    with contextlib.suppress(Exception):
        proc.wait(timeout=10)
    _unregister_group(proc.pid)


def run(argv, *, timeout: float | None, limits: ChildLimits | None = None, input: bytes | str | None = None,
        capture_output: bool = True, **popen_kwargs) -> subprocess.CompletedProcess:
    """Like :func:`subprocess.run`, through :func:`popen`; the whole group is killed on timeout or error.

    Raises
    ------
    subprocess.TimeoutExpired
        After ``timeout`` seconds; the group has been killed by then.
    """
    if capture_output:
        popen_kwargs.setdefault("stdout", subprocess.PIPE)
        popen_kwargs.setdefault("stderr", subprocess.PIPE)
    if input is not None:
        popen_kwargs["stdin"] = subprocess.PIPE
    else:
        popen_kwargs.setdefault("stdin", subprocess.DEVNULL)
    proc = popen(argv, limits=limits, **popen_kwargs)
    try:
        try:
            out, err = proc.communicate(input, timeout=timeout)
        except subprocess.TimeoutExpired:
            kill_group(proc.pid)
            out, err = proc.communicate()
            # Only a given timeout expires, so it is a float here.
            raise subprocess.TimeoutExpired(proc.args, timeout, output=out, stderr=err) from None  # type: ignore[arg-type]
        # The leader is done; anything it left in its group goes now.
        kill_group(proc.pid)
        return subprocess.CompletedProcess(argv, proc.returncode, out, err)
    finally:
        release(proc)


def worker_initializer() -> None:
    """Initializer for ``spawn`` process pools: die with the parent, and leave signals to it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _set_pdeathsig(os.getppid())


def _after_fork_in_child() -> None:
    # A forked child (a fork pool's worker) must not outlive us either, and must
    # not hold the reaper's pipe or think it owns our children and folders.
    global _reaper, _reaper_pid_owner, _lock
    _lock = threading.RLock()
    _groups.clear()
    _folders.clear()
    if _reaper is not None and _reaper.stdin is not None:
        with contextlib.suppress(OSError):
            os.close(_reaper.stdin.fileno())
    _reaper = None
    _reaper_pid_owner = None
    if _handlers_installed:
        with contextlib.suppress(ValueError, OSError):
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if _parent_at_fork is not None:
        _set_pdeathsig(_parent_at_fork)


_parent_at_fork: int | None = None


def _before_fork() -> None:
    global _parent_at_fork
    _parent_at_fork = os.getpid()


os.register_at_fork(before=_before_fork, after_in_child=_after_fork_in_child)


# ---- Run folders -----------------------------------------------------------------


def make_run_folder(kind: str, *, root: str | os.PathLike | None = None) -> Path:
    """Create and register a run folder ``raycheck-<kind>-XXXX``; remove it with :func:`remove_run_folder`.

    The folder holds the owner marker ``.raycheck-owner`` (pid, start time,
    pid namespace) and is removed by the signal handler, at exit and by the
    reaper if raycheck dies first. Prefer :func:`run_folder` where the
    folder's life is one block.
    """
    path = Path(tempfile.mkdtemp(prefix=f"{RUN_FOLDER_PREFIX}{kind}-", dir=root))
    key = str(path)
    try:
        (path / MARKER).write_text(f"{os.getpid()} {_start_time(os.getpid()) or ''} {_pid_ns()}\n")
    except BaseException:
        shutil.rmtree(path, ignore_errors=True)
        raise
    with _lock:
        _folders.add(key)
        _tell_reaper(f"+d {key}\n")
    return path


def remove_run_folder(path: str | os.PathLike) -> None:
    """Remove a run folder made by :func:`make_run_folder` and unregister it."""
    key = str(path)
    shutil.rmtree(key, ignore_errors=True)
    with _lock:
        if key in _folders:
            _folders.discard(key)
            _tell_reaper(f"-d {key}\n")


@contextlib.contextmanager
def run_folder(kind: str, *, root: str | os.PathLike | None = None):
    """A fresh run folder (see :func:`make_run_folder`) for the length of a ``with`` block.

    Yields
    ------
    pathlib.Path
    """
    path = make_run_folder(kind, root=root)
    try:
        yield path
    finally:
        remove_run_folder(path)


def sweep_stale_run_folders(root: str | os.PathLike | None = None) -> list[str]:
    """Remove run folders whose owner process is dead; returns their paths.

    Only folders with an owner marker written in this pid namespace are
    considered; a live owner (same pid and start time) keeps its folder.
    """
    base = Path(root or tempfile.gettempdir())
    removed: list[str] = []
    ns = _pid_ns()
    try:
        entries = list(base.iterdir())
    except OSError:
        return removed
    for d in entries:
        if not d.name.startswith(RUN_FOLDER_PREFIX):
            continue
        try:
            if d.is_symlink() or not d.is_dir():
                continue
            fields = (d / MARKER).read_text()[:200].split()
        except OSError:
            continue
        if not fields or not fields[0].isdigit():
            continue
        pid = int(fields[0])
        start = fields[1] if len(fields) > 1 else None
        owner_ns = fields[2] if len(fields) > 2 else ""
        if owner_ns != ns or _alive(pid, start):
            continue
        shutil.rmtree(d, ignore_errors=True)
        removed.append(str(d))
    return removed


# ---- Signals ---------------------------------------------------------------------

_handlers_installed = False
_signalled = False


def _hard_exit_later(code: int) -> None:
    def go():
        time.sleep(EXIT_GRACE_SECONDS)
        cleanup(children=True)
        os._exit(code)
    threading.Thread(target=go, name="raycheck-exit", daemon=True).start()


def _handler(signum, frame):
    global _signalled
    code = 130 if signum == signal.SIGINT else 143
    if _signalled:  # a second signal while unwinding: no more waiting
        cleanup(children=True)
        os._exit(code)
    _signalled = True
    cleanup(children=True)
    _hard_exit_later(code)
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    with contextlib.suppress(Exception):
        print("raycheck: terminated (SIGTERM)", file=sys.stderr, flush=True)
    raise SystemExit(code)


def install_signal_handlers() -> None:
    """SIGTERM and SIGINT kill the children, remove the run folders and exit 143 / 130.

    SIGINT raises KeyboardInterrupt (the CLI prints one line and exits 130);
    SIGTERM raises SystemExit(143). If the main thread has not unwound
    within ``EXIT_GRACE_SECONDS`` (a thread that cannot be interrupted), the
    process exits hard with the same status. Call from the main thread.
    """
    global _handlers_installed
    if threading.current_thread() is not threading.main_thread():
        raise RuntimeError("install_signal_handlers must be called from the main thread")
    signal.signal(signal.SIGTERM, _handler)
    signal.signal(signal.SIGINT, _handler)
    _handlers_installed = True


atexit.register(cleanup)
