"""Running POV-Ray 3.7 in a sandbox: finding it, the OS sandbox, one run of generated SDL.

Split out of :mod:`raycheck.reference.povray`, which re-exports the public names, holds the
renders and the ``trace()`` oracles built on :func:`run_sdl`, and describes the sandbox
modes and what each enforces (module docstring there).
"""

from __future__ import annotations

import functools
import os
import re
import shlex
import shutil
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

from raycheck.tracer import procs, sandbox
from raycheck.tracer.errors import ReferenceFailed, ReferenceMissing, UsageError
from raycheck.tracer.spec import LIMITS

INSTALL_HINT = "apt-get install povray"
DEFAULT_TIMEOUT = 600.0
#: Address-space limit of one POV-Ray process (bytes); clamped to raycheck's own hard limit.
DEFAULT_MEMORY = LIMITS["child_address_space"]
#: Largest file one run may write (bytes).
MAX_FILE_SIZE = LIMITS["child_file_size"]
#: uid/gid POV-Ray runs as in the ``namespace`` sandbox.
SANDBOX_UID = 65534

_PARSE_RE = re.compile(r"Parse Time:.*\(([\d.]+) seconds\)")
_TRACE_RE = re.compile(r"Trace Time:.*\(([\d.]+) seconds\)")
_WARN_RE = re.compile(r"(Parse |Possible )?Warning:.*", re.IGNORECASE)


# ---- Finding POV-Ray ---------------------------------------------------------------


def _povray_path() -> str | None:
    exe = os.environ.get("RAYCHECK_POVRAY") or shutil.which("povray")
    return exe if exe and os.access(exe, os.X_OK) else None


@functools.cache
def _version_of(exe: str) -> str:
    with procs.run_folder("povver") as tmp:
        home = _make_home(tmp)
        try:
            r = procs.run([exe, "--version"], text=True, timeout=30, cwd=tmp,
                          env=_base_env(home, tmp / "empty.ini"), limits=_child_limits(DEFAULT_MEMORY))
        except (OSError, subprocess.TimeoutExpired) as e:
            raise ReferenceMissing(f"POV-Ray at {exe} does not run ({e}); install it with: {INSTALL_HINT}") from None
    m = re.search(r"POV-Ray\s+(\d+\.\d+(?:\.\d+)*)", r.stdout + r.stderr)
    if not m:
        raise ReferenceMissing(f"{exe} --version printed no POV-Ray version; install it with: {INSTALL_HINT}")
    return m.group(1)


def available() -> tuple[bool, str]:
    """Whether POV-Ray 3.7 can be run, and why (or why not)."""
    exe = _povray_path()
    if exe is None:
        where = (f"RAYCHECK_POVRAY={os.environ['RAYCHECK_POVRAY']} is not an executable"
                 if os.environ.get("RAYCHECK_POVRAY") else "no povray on PATH")
        return False, f"POV-Ray is not installed ({where}); install it with: {INSTALL_HINT}"
    try:
        v = _version_of(exe)
    except ReferenceMissing as e:
        return False, str(e)
    if not v.startswith("3.7"):
        return False, f"{exe} is POV-Ray {v}; raycheck needs 3.7 ({INSTALL_HINT} on Debian bookworm)"
    return True, f"POV-Ray {v} at {exe}"


def _require() -> str:
    ok, why = available()
    if not ok:
        raise ReferenceMissing(why)
    return _povray_path()  # type: ignore[return-value]


def version() -> str:
    """POV-Ray's version, e.g. ``"3.7.0.10"``; raises ReferenceMissing without it."""
    return _version_of(_require())


# ---- The sandbox -------------------------------------------------------------------

def _layout(tmp: Path) -> sandbox.Layout:
    """POV-Ray's view (the generic mechanism is raycheck.tracer.sandbox): the run folder's ``work``
    read-write at /work, the sandbox home read-only at /home, /etc/povray, ld.so.cache and /dev/null."""
    return sandbox.Layout(work=str(tmp / "work"), work_at="/work",
                          readable=((str(tmp / "home"), "/home"),) + (
                              (("/etc/povray", "/etc/povray"),) if os.path.isdir("/etc/povray") else ()),
                          env={"PATH": "/usr/bin", "HOME": "/home", "POVINI": "/work/empty.ini", "LANG": "C"},
                          uid=SANDBOX_UID, etc=("/etc/ld.so.cache",), devices=("null",))


def _make_home(tmp: Path) -> Path:
    home = tmp / "home"
    conf_dir = home / ".povray" / "3.7"
    conf_dir.mkdir(parents=True, exist_ok=True)
    src = Path("/etc/povray/3.7/povray.conf")
    if src.is_file():
        shutil.copyfile(src, conf_dir / "povray.conf")
    else:
        (conf_dir / "povray.conf").write_text("[File I/O Security]\nrestricted\n[Shellout Security]\nforbidden\n")
    (tmp / "empty.ini").write_text("")
    for p in (home, home / ".povray", conf_dir):
        p.chmod(0o755)
    (conf_dir / "povray.conf").chmod(0o644)
    return home


def _base_env(home: Path, ini: Path) -> dict:
    return {"PATH": "/usr/bin:/bin:/usr/sbin:/sbin", "HOME": str(home), "POVINI": str(ini), "LANG": "C"}


def _child_limits(memory: int) -> procs.ChildLimits:
    return procs.ChildLimits(cpu_seconds=LIMITS["child_cpu_seconds"], address_space=int(memory),
                             file_size=MAX_FILE_SIZE, core=0)


def _sandbox_argv(mode: str, tmp: Path, argv: list[str]) -> list[str]:
    return sandbox.argv_for(mode, tmp / "root", _layout(tmp), argv)


def _prepare_dir(mode: str) -> Path:
    """A registered run folder (tracer.procs) laid out for the sandbox; remove it with procs.remove_run_folder."""
    tmp = procs.make_run_folder("povray")
    try:
        (tmp / "work").mkdir()
        (tmp / "root").mkdir()
        _make_home(tmp)
        shutil.move(str(tmp / "empty.ini"), str(tmp / "work" / "empty.ini"))
        tmp.chmod(0o755)
        if mode == "namespace":
            os.chown(tmp / "work", SANDBOX_UID, SANDBOX_UID)
    except BaseException:
        procs.remove_run_folder(tmp)
        raise
    return tmp


@functools.cache
def _probe_mode(mode: str) -> tuple[bool, str]:
    if shutil.which("unshare") is None or shutil.which("chroot") is None:
        return False, "unshare/chroot not found"
    if mode == "namespace" and os.geteuid() != 0:
        return False, "not root"
    tmp = _prepare_dir(mode)
    try:
        probe = ["/bin/sh", "-c", "touch /work/ok && ! touch /home/x 2>/dev/null && ! touch /x 2>/dev/null "
                 "&& [ \"$(id -u)\" = " + (str(SANDBOX_UID) if mode == "namespace" else "0") + " ]"]
        r = procs.run(_sandbox_argv(mode, tmp, probe), text=True, timeout=30, limits=_child_limits(DEFAULT_MEMORY),
                      env=_base_env(tmp / "home", tmp / "work" / "empty.ini"))
        ok = r.returncode == 0 and (tmp / "work" / "ok").exists()
        return ok, ("works" if ok else (r.stderr.strip().splitlines() or ["failed"])[-1])
    except (OSError, subprocess.TimeoutExpired) as e:
        return False, str(e)
    finally:
        procs.remove_run_folder(tmp)


_SANDBOX_DESC = {
    "namespace": "mount+net+pid+ipc+uts namespaces, read-only chroot with only the run folder writable, "
                 f"uid/gid {SANDBOX_UID} without capabilities, resource limits",
    "userns": "user+mount+net+pid+ipc+uts namespaces, read-only chroot with only the run folder writable, "
              "resource limits",
}


def sandbox_status() -> tuple[str, str]:
    """``(mode, description)`` of the sandbox POV-Ray runs in (see the module doc).

    ``RAYCHECK_POVRAY_SANDBOX``: ``auto`` (default: the strongest that works,
    else ``none``), ``require`` (the strongest that works, else
    ReferenceFailed), ``namespace`` or ``userns`` (exactly that one, else
    ReferenceFailed), ``off`` (no OS sandbox).
    """
    want = os.environ.get("RAYCHECK_POVRAY_SANDBOX", "auto").strip().lower() or "auto"
    if want not in ("auto", "require", "off", "namespace", "userns"):
        raise UsageError(f"RAYCHECK_POVRAY_SANDBOX={want!r}: expected auto, require, namespace, userns or off")
    if want == "off":
        return "none", ("sandbox switched off (RAYCHECK_POVRAY_SANDBOX=off): fresh folder, controlled "
                        "HOME/POVINI and resource limits only")
    reasons = []
    for mode in ("namespace", "userns"):
        if want in ("namespace", "userns") and mode != want:
            continue
        ok, why = _probe_mode(mode)
        if ok:
            return mode, _SANDBOX_DESC[mode]
        reasons.append(f"{mode}: {why}")
    if want != "auto":
        raise ReferenceFailed("the POV-Ray sandbox is required (RAYCHECK_POVRAY_SANDBOX=" + want + ") but does "
                              "not work here (" + "; ".join(reasons) + ")")
    return "none", ("no OS sandbox works here (" + "; ".join(reasons) + "): fresh folder, controlled "
                    "HOME/POVINI and resource limits only")


# ---- Running SDL -------------------------------------------------------------------


@dataclass
class _Job:
    files: dict
    args: list[str]
    timeout: float
    memory: int
    mode: str
    tmp: Path = None  # type: ignore[assignment]
    proc: subprocess.Popen | None = None
    start: float = 0.0
    argv: list[str] = field(default_factory=list)


@dataclass
class RunResult:
    """One POV-Ray process: its outputs (file name to bytes) and timings."""

    outputs: dict
    stderr: str
    parse_time: float
    trace_time: float
    wall_time: float
    command: str
    sandbox: str
    warnings: list


def _start(job: _Job) -> None:
    exe = _require()
    job.tmp = _prepare_dir(job.mode)
    try:
        work = job.tmp / "work"
        for name, content in job.files.items():
            if "/" in name or name.startswith("."):
                raise UsageError(f"bad run file name {name!r}")
            (work / name).write_bytes(content.encode() if isinstance(content, str) else content)
            if job.mode == "namespace":
                os.chown(work / name, SANDBOX_UID, SANDBOX_UID)
        pov = ["/usr/bin/povray" if job.mode != "none" else exe] + job.args
        job.argv = _sandbox_argv(job.mode, job.tmp, pov)
        env = _base_env(job.tmp / "home", work / "empty.ini")
        job.start = time.perf_counter()
        # Own process group, parent-death signal and rlimits (tracer.procs); the
        # sandbox script sets the parent-death signal again after its uid change.
        job.proc = procs.popen(job.argv, cwd=work, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, limits=_child_limits(job.memory))
    except OSError as e:
        procs.remove_run_folder(job.tmp)
        raise ReferenceFailed(f"cannot start POV-Ray ({e})") from None
    except BaseException:
        procs.remove_run_folder(job.tmp)
        raise


def _kill(proc: subprocess.Popen) -> None:
    procs.kill_group(proc.pid)  # its own session: unshare and everything under it


def _clamped_note(memory: int) -> str:
    """Why POV-Ray may have failed: the address space it got was clamped below what was asked."""
    got = _child_limits(memory).effective().get("as", (memory, memory))[0]
    if got >= memory:
        return ""
    return (f" (it ran under an address-space limit of {got / 2 ** 20:.0f} MiB, the hard limit raycheck itself "
            f"runs under, instead of {memory / 2 ** 30:g} GiB: raise ulimit -v)")


def _finish(job: _Job, want: list[str]) -> RunResult:
    proc = job.proc
    assert proc is not None
    try:
        remaining = max(0.1, job.timeout - (time.perf_counter() - job.start))
        try:
            out, err = proc.communicate(timeout=remaining)
        except subprocess.TimeoutExpired:
            _kill(proc)
            proc.communicate()
            raise ReferenceFailed(f"POV-Ray did not finish within {job.timeout:g} s (killed)") from None
        wall = time.perf_counter() - job.start
        text = (out or b"").decode(errors="replace") + (err or b"").decode(errors="replace")
        work = job.tmp / "work"
        if proc.returncode != 0:
            tail = " | ".join(l.strip() for l in text.strip().splitlines()[-4:])
            note = _clamped_note(job.memory)
            err_cls = procs.ChildStartFailed if note else ReferenceFailed
            raise err_cls(f"POV-Ray failed with exit status {proc.returncode}{note}: {tail}")
        outputs = {}
        for name in want:
            p = work / name
            if not p.is_file():
                tail = " | ".join(l.strip() for l in text.strip().splitlines()[-3:])
                raise ReferenceFailed(f"POV-Ray wrote no {name} ({tail})")
            outputs[name] = p.read_bytes()
        pm = _PARSE_RE.search(text)
        tm = _TRACE_RE.search(text)
        warnings = [m.group(0).strip() for m in _WARN_RE.finditer(text)]
        return RunResult(outputs=outputs, stderr=text, parse_time=float(pm.group(1)) if pm else float("nan"),
                         trace_time=float(tm.group(1)) if tm else float("nan"), wall_time=wall,
                         command=shlex.join(job.argv[job.argv.index("/usr/bin/povray"):]
                                            if "/usr/bin/povray" in job.argv else job.argv),
                         sandbox=job.mode, warnings=warnings)
    finally:
        procs.release(proc)
        procs.remove_run_folder(job.tmp)


def _mode() -> str:
    return sandbox_status()[0]


def _pov_args(scene_file: str, out_file: str | None, width: int, height: int, *, threads: int,
              fmt: str = "png16") -> list[str]:
    args = [f"Input_File_Name={scene_file}", f"+W{int(width)}", f"+H{int(height)}",
            "-A", "-J", "-D", "-P", "-C", "-UA", "+Q9", "+MV3.7", f"+WT{int(threads)}",
            "+GS", "+GR", "+GF", "+GW", "-GD"]
    if out_file is None:
        args += ["-F"]
    elif fmt == "png16":
        args += ["+F", "+FN16", "File_Gamma=1.0", f"Output_File_Name={out_file}"]
    elif fmt == "exr":
        args += ["+F", "+FE", "File_Gamma=1.0", f"Output_File_Name={out_file}"]
    else:
        raise ValueError(fmt)
    return args


def run_sdl(text: str, *, want=(), files: dict | None = None, width: int = 1, height: int = 1,
            output: str | None = None, fmt: str = "png16", threads: int | None = None,
            timeout: float = DEFAULT_TIMEOUT, memory: int = DEFAULT_MEMORY) -> RunResult:
    """Run one SDL text in the sandbox and return the files it wrote.

    For SDL that raycheck generated (the exporter, the oracles, the sandbox
    tests); never feed it text from a scene file.

    Parameters
    ----------
    text : str
        SDL generated by raycheck (the scene file ``scene.pov``).
    want : sequence of str
        Names of files in the run folder to return (``output`` is added).
    files : dict, optional
        Extra input files (name to str/bytes) placed in the run folder.
    width, height : int
        Image size (``+W``/``+H``).
    output : str, optional
        Image file name; None renders with ``-F`` (no image file).
    fmt : {'png16', 'exr'}
    threads : int, optional
        ``+WT``; default the number of CPUs.
    timeout : float
        Wall-clock seconds before the process group is killed.
    memory : int
        Address-space limit in bytes.
    """
    job = _Job(files={**(files or {}), "scene.pov": text},
               args=_pov_args("scene.pov", output, width, height, threads=threads or (os.cpu_count() or 1),
                              fmt=fmt),
               timeout=float(timeout), memory=int(memory), mode=_mode())
    _start(job)
    return _finish(job, list(want) + ([output] if output else []))
