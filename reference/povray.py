"""POV-Ray 3.7 as a reference: sandboxed renders and ``trace()`` ray oracles.

Everything here runs SDL that raycheck generated itself
(:mod:`exporters.povray`); no scene text ever reaches it. Each run gets a
fresh temporary folder, a sandbox ``HOME`` holding a copy of the system
``povray.conf`` (which silences the "cannot open the user configuration
file" message), ``POVINI`` pointing at an empty INI, every option given
explicitly, a wall-clock timeout and resource limits (address space, file
size, no core files).

Sandbox (``shared/notes/povray-3.7.md`` section 9: POV-Ray's own I/O
restrictions do not work in Debian's build). The strongest mode that works is
used, probed once per process; :func:`sandbox_status` says which:

``namespace``
    (run as root) new mount, network, PID, IPC and UTS namespaces; a fresh
    read-only tmpfs root holding read-only binds of ``/usr``, ``/etc/povray``,
    ``/etc/ld.so.cache``, ``/dev/null`` and the sandbox home, plus the run
    folder read-write; ``chroot`` into it and drop to uid/gid 65534 with no
    capabilities and ``no_new_privs``. Nothing outside the run folder can be
    written (or read, beyond system binaries and libraries), and there is no
    network.
``userns``
    (not root, unprivileged user namespaces allowed) the same namespaces and
    chroot inside a user namespace; the process stays the namespace's root
    but owns nothing outside it.
``none``
    neither works: fresh folder, controlled environment and resource limits
    only; writes anywhere the calling user may write are possible. Set
    ``RAYCHECK_POVRAY_SANDBOX=require`` to refuse running in this mode.

``RAYCHECK_POVRAY_SANDBOX`` = ``auto`` (default), ``require``, ``namespace``,
``userns`` or ``off`` (see :func:`sandbox_status`); ``RAYCHECK_POVRAY`` names
the executable (default: ``povray`` on PATH).

What the ``namespace`` sandbox enforces, checked by
``tests/test_povray.py::test_sandbox_blocks_writes_and_reads_outside_the_run_folder``
(``#fopen ... write`` to a host folder, ``../``, ``/usr`` and ``#fopen ... read``
of a host file all fail; the same write succeeds with the sandbox off): no
writes outside the run folder, no reads outside ``/usr``, ``/etc/povray``,
``/etc/ld.so.cache``, the sandbox home and the run folder, no network, no
view of host processes, no capabilities. Also enforced, through
:mod:`tracer.procs`: ``RLIMIT_AS`` (``memory``, default 8 GiB),
``RLIMIT_CPU`` (``LIMITS["child_cpu_seconds"]``), ``RLIMIT_FSIZE`` 2 GiB per
file, no core files (each clamped to the hard limit raycheck runs under), a
wall-clock timeout after which the whole process group is killed, and a
parent-death signal: POV-Ray is killed when raycheck dies, however it dies
(the sandbox script sets it again after ``setpriv``'s uid change, which
clears it), and its run folder is removed. Not enforced: the number of threads, total disk
use inside the run folder (each file <= 2 GiB), and there is no seccomp
filter. Shell-outs (``Pre_Scene_Command`` etc.) are off anyway: no INI file
sets them, the command line never does, and the system ``povray.conf``
forbids them.
"""

from __future__ import annotations

import functools
import math
import os
import re
import shlex
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from raycheck.exporters.povray import fmt_num, objects_sdl, object_identifier, to_sdl
from raycheck.tracer import procs
from raycheck.tracer.errors import ReferenceFailed, ReferenceMissing, UsageError
from raycheck.tracer.spec import LIMITS

from . import cache

__all__ = [
    "available",
    "version",
    "sandbox_status",
    "ReferenceRender",
    "render",
    "trace_oracle",
    "shadow_oracle",
    "tlist_oracle",
    "tlist_intervals",
    "run_sdl",
    "INSTALL_HINT",
    "DEFAULT_TIMEOUT",
    "DEFAULT_MEMORY",
]

INSTALL_HINT = "apt-get install povray"
DEFAULT_TIMEOUT = 600.0
#: Address-space limit of one POV-Ray process (bytes); clamped to raycheck's own hard limit.
DEFAULT_MEMORY = LIMITS["child_address_space"]
#: Largest file one run may write (bytes).
MAX_FILE_SIZE = LIMITS["child_file_size"]
#: uid/gid POV-Ray runs as in the ``namespace`` sandbox.
SANDBOX_UID = 65534
#: Rays per POV-Ray process in the oracles.
BATCH_RAYS = 65536
#: Scale of the second copy of every oracle vector (exact: a power of two).
_SCALE_EXP = 60

_PARSE_RE = re.compile(r"Parse Time:.*\(([\d.]+) seconds\)")
_TRACE_RE = re.compile(r"Trace Time:.*\(([\d.]+) seconds\)")
_WARN_RE = re.compile(r"(Parse |Possible )?Warning:.*", re.IGNORECASE)


# ---- Finding POV-Ray ---------------------------------------------------------------


def _povray_path() -> str | None:
    exe = os.environ.get("RAYCHECK_POVRAY") or shutil.which("povray")
    return exe if exe and os.access(exe, os.X_OK) else None


@functools.lru_cache(maxsize=None)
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

_SANDBOX_SCRIPT = r"""
set -eu
T="$1"; MODE="$2"; shift 2
R="$T/root"
mount --make-rprivate /
mount -t tmpfs -o size=1m,mode=0755,nosuid,nodev raycheck-sandbox "$R"
ro_bind() { mount --bind "$1" "$2"; mount -o remount,bind,ro,nosuid,nodev "$2"; }
mkdir -p "$R/usr" "$R/etc/povray" "$R/work" "$R/home" "$R/dev"
for d in bin sbin lib lib32 lib64 libx32; do
  if [ -L "/$d" ]; then ln -s "$(readlink "/$d")" "$R/$d";
  elif [ -d "/$d" ]; then mkdir "$R/$d"; ro_bind "/$d" "$R/$d"; fi
done
ro_bind /usr "$R/usr"
[ -d /etc/povray ] && ro_bind /etc/povray "$R/etc/povray"
if [ -f /etc/ld.so.cache ]; then : > "$R/etc/ld.so.cache"; ro_bind /etc/ld.so.cache "$R/etc/ld.so.cache"; fi
: > "$R/dev/null"; mount --bind /dev/null "$R/dev/null"
mount --bind "$T/work" "$R/work"
mount -o remount,bind,nosuid,nodev "$R/work"
ro_bind "$T/home" "$R/home"
mount -o remount,ro "$R"
if [ "$MODE" = namespace ]; then
  exec chroot "$R" /usr/bin/env -i -C /work PATH=/usr/bin HOME=/home POVINI=/work/empty.ini LANG=C \
    /usr/bin/setpriv --reuid=65534 --regid=65534 --clear-groups --no-new-privs \
      --inh-caps=-all --bounding-set=-all --pdeathsig KILL -- "$@"
else
  exec chroot "$R" /usr/bin/env -i -C /work PATH=/usr/bin HOME=/home POVINI=/work/empty.ini LANG=C "$@"
fi
"""


def _unshare_prefix(mode: str) -> list[str]:
    base = ["unshare", "--mount", "--net", "--pid", "--ipc", "--uts", "--fork", "--kill-child"]
    if mode == "userns":
        base.insert(1, "--user")
        base.insert(2, "--map-root-user")
    return base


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
    if mode == "none":
        return argv
    return _unshare_prefix(mode) + ["/bin/sh", "-c", _SANDBOX_SCRIPT, "raycheck-sandbox", str(tmp), mode] + argv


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


@functools.lru_cache(maxsize=None)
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


# ---- Renders -----------------------------------------------------------------------


@dataclass
class ReferenceRender:
    """A POV-Ray render of a scene.

    Attributes
    ----------
    frame : dict
        ``R``, ``G``, ``B``: (rows, cols) float64 linear radiance.
    parse_time, trace_time, wall_time : float
        Seconds: POV-Ray's own Parse Time and Trace Time, and our wall clock
        around the process (of the PNG pass).
    version : str
    command : str
        The POV-Ray command line (inside the sandbox).
    samples : int
        k: the image was rendered at kW x kH with ``-A`` and k x k blocks
        averaged (a true box filter over sub-pixel centres).
    encoding : str
        ``png16``: every value is round(clip(v, 0, 1) * 65535) / 65535.
        ``png16+exr-half``: some values reached 1, those samples were taken
        from a second, half-float EXR render instead (relative precision
        about 2^-11 there; see ``half_float_samples``).
    exceeds_one : bool
        Whether any sample exceeds 1 (only known exactly when an EXR pass ran).
    half_float_samples : int
        Sub-samples x channels taken from the half-float pass.
    mismatches : list of str
        The exporter's list of what the SDL cannot express exactly.
    sandbox : str
    warnings : list of str
        POV-Ray warnings printed while parsing or rendering.
    cached : bool
    """

    frame: dict
    parse_time: float
    trace_time: float
    wall_time: float
    version: str
    command: str
    samples: int = 1
    encoding: str = "png16"
    exceeds_one: bool = False
    half_float_samples: int = 0
    mismatches: list = field(default_factory=list)
    sandbox: str = ""
    warnings: list = field(default_factory=list)
    cached: bool = False


def _read_png16(data: bytes) -> np.ndarray:
    import OpenImageIO as oiio

    with tempfile.NamedTemporaryFile(suffix=".png") as f:
        f.write(data)
        f.flush()
        inp = oiio.ImageInput.open(f.name)
        if inp is None:
            raise ReferenceFailed(f"cannot read POV-Ray's PNG ({oiio.geterror()})")
        try:
            spec = inp.spec()
            if spec.format != oiio.UINT16:
                raise ReferenceFailed(f"POV-Ray's PNG is {spec.format}, expected 16 bits per channel")
            px = inp.read_image(format=oiio.UINT16)
        finally:
            inp.close()
    return np.asarray(px).reshape(spec.height, spec.width, spec.nchannels)[..., :3]


def _read_exr(data: bytes) -> np.ndarray:
    from raycheck.tracer.imageio import read_exr, stack_rgb

    with tempfile.NamedTemporaryFile(suffix=".exr") as f:
        f.write(data)
        f.flush()
        try:
            return stack_rgb(read_exr(f.name))
        except (UsageError, KeyError) as e:
            raise ReferenceFailed(f"cannot read POV-Ray's EXR ({e})") from None


def render(scene, *, samples: int | None = 1, timeout: float = DEFAULT_TIMEOUT, no_cache: bool = False,
           threads: int | None = None, memory: int = DEFAULT_MEMORY, shadowless: bool = False) -> ReferenceRender:
    """Render ``scene`` with POV-Ray, AA off, pixel-centre (or k x k box-filtered) samples.

    Parameters
    ----------
    scene : tracer.scene.Scene
    samples : int or None
        k; None takes ``scene.render.samples``. k > 1 renders kW x kH with
        ``-A`` and averages k x k blocks (notes section 10).
    timeout : float
        Seconds for each POV-Ray process.
    no_cache : bool
        Recompute (and do not store) instead of using the disk cache.
    threads : int, optional
        ``+WT`` (the image does not depend on it with AA off).

    Returns
    -------
    ReferenceRender

    Raises
    ------
    ReferenceMissing
        POV-Ray is not installed.
    ReferenceFailed
        POV-Ray failed, timed out, or wrote no image.
    """
    k = int(scene.render.samples if samples is None else samples)
    if k < 1:
        raise UsageError("samples must be at least 1")
    exp = to_sdl(scene, samples=k, shadowless=shadowless)
    ver = version()
    nc, nr = scene.camera.resolution
    w, h = nc * k, nr * k
    mode = _mode()
    key = cache.cache_key(kind="povray-render", v=2, text=exp.text, width=w, height=h, samples=k, version=ver,
                          options=_pov_args("scene.pov", "out.png", w, h, threads=1))
    threads = threads or (os.cpu_count() or 1)

    def compute() -> dict:
        run = run_sdl(exp.text, width=w, height=h, output="out.png", fmt="png16", threads=threads,
                      timeout=timeout, memory=memory)
        q = _read_png16(run.outputs["out.png"])
        if q.shape[:2] != (h, w):
            raise ReferenceFailed(f"POV-Ray's image is {q.shape[1]} x {q.shape[0]}, expected {w} x {h}")
        img = q.astype(np.float64) / 65535.0
        sat = q == 65535
        encoding, n_half, exceeds = "png16", 0, False
        if sat.any():
            run2 = run_sdl(exp.text, width=w, height=h, output="out.exr", fmt="exr", threads=threads,
                           timeout=timeout, memory=memory)
            hf = _read_exr(run2.outputs["out.exr"])
            if hf.shape[:2] != (h, w):
                raise ReferenceFailed("POV-Ray's EXR has the wrong size")
            exceeds = bool((hf[sat] > 1.0).any())
            img[sat] = np.maximum(hf[sat], 65534.5 / 65535.0)
            encoding, n_half = "png16+exr-half", int(sat.sum())
        if k > 1:
            img = img.reshape(nr, k, nc, k, 3).mean(axis=(1, 3))
        return {"R": img[..., 0], "G": img[..., 1], "B": img[..., 2], "parse_time": run.parse_time,
                "trace_time": run.trace_time, "wall_time": run.wall_time, "command": run.command,
                "encoding": encoding, "half_float_samples": n_half, "exceeds_one": exceeds,
                "warnings": np.array(run.warnings, dtype=str)}

    res, hit = cache.cached(key, compute, no_cache=no_cache,
                            meta={"kind": "povray-render", "version": f"POV-Ray {ver}"})
    frame = {c: np.asarray(res[c], np.float64) for c in ("R", "G", "B")}
    return ReferenceRender(frame=frame, parse_time=float(res["parse_time"]), trace_time=float(res["trace_time"]),
                           wall_time=float(res["wall_time"]), version=ver, command=str(res["command"]), samples=k,
                           encoding=str(res["encoding"]), exceeds_one=bool(res["exceeds_one"]),
                           half_float_samples=int(res["half_float_samples"]), mismatches=list(exp.mismatches),
                           sandbox=mode, warnings=[str(x) for x in np.atleast_1d(res["warnings"])], cached=hit)


# ---- trace() oracles ---------------------------------------------------------------

# The body writes each hit vector twice with %0.17f: as is, and times 2^60.
# Python takes the plain value where |x| >= 0.1 (17 significant digits there)
# and the scaled one divided by 2^60 (exact) elsewhere, so every component of
# magnitude >= 1e-19 keeps 17 significant digits and smaller ones are good to
# 1e-35 absolute (tests/test_povray.py::test_oracle_numbers_are_exact). Rays
# go in through a data file read with #read, every number with 17
# significant digits (read back exactly).


def _write_vec(name: str) -> str:
    return f'vstr(3, {name}, " ", 0, 17), " ", vstr(3, {name}*RC_S, " ", 0, 17)'


def _rays_file(origins: np.ndarray, directions: np.ndarray) -> str:
    rows = np.concatenate([origins, directions], axis=1)
    return "".join("<%s,%s,%s>,<%s,%s,%s>,\n" % tuple(fmt_num(v) for v in r) for r in rows)


def _nearest_sdl(n_objects: int, object_ids: list[str]) -> str:
    """Per-ray SDL: nearest hit over the given object identifiers -> RC_B, RC_P, RC_N."""
    out = ["#declare RC_B = -1; #declare RC_BT = 0; #declare RC_P = <0,0,0>; #declare RC_N = <0,0,0>;"]
    for j, ident in enumerate(object_ids):
        out.append(f"#declare RC_NJ = <0,0,0>; #declare RC_PJ = trace({ident}, RC_O, RC_D, RC_NJ);")
        out.append("#if (vlength(RC_NJ) > 0.5) #declare RC_T = vlength(RC_PJ - RC_O); "
                   f"#if (RC_B < 0 | RC_T < RC_BT) #declare RC_B = {j}; #declare RC_BT = RC_T; "
                   "#declare RC_P = RC_PJ; #declare RC_N = RC_NJ; #end #end")
    return "\n".join(out)


def _oracle_program(geometry: str, n_rays: int, per_ray: str) -> str:
    return "\n".join([
        "// raycheck trace() oracle (generated: numbers and keywords only)",
        "#version 3.7;",
        "global_settings { assumed_gamma 1.0 }",
        geometry.rstrip("\n"),
        f"#declare RC_S = pow(2, {_SCALE_EXP});",
        '#fopen RC_IN "rays.txt" read',
        '#fopen RC_F "hits.txt" write',
        "#declare RC_I = 0;",
        f"#while (RC_I < {int(n_rays)})",
        "#read (RC_IN, RC_O, RC_D)",
        per_ray,
        "#declare RC_I = RC_I + 1;",
        "#end",
        "#fclose RC_F",
        "#fclose RC_IN",
        "camera { location <0,0,-1> direction <0,0,1> right <1,0,0> up <0,1,0> }",
        "",
    ])


def _decode(fields: list[str]) -> np.ndarray:
    """3 plain + 3 scaled %0.17f numbers -> (3,) float64 with 17 significant digits."""
    plain = np.array([float(x) for x in fields[:3]])
    scaled = np.array([float(x) for x in fields[3:6]])
    return np.where(np.abs(plain) >= 0.1, plain, np.ldexp(scaled, -_SCALE_EXP))


def _check_rays(origins, directions) -> tuple[np.ndarray, np.ndarray]:
    o = np.ascontiguousarray(np.asarray(origins, np.float64))
    d = np.ascontiguousarray(np.asarray(directions, np.float64))
    if o.ndim != 2 or o.shape[1] != 3 or d.shape != o.shape:
        raise UsageError(f"origins and directions must both be (n, 3); got {o.shape} and {d.shape}")
    if not (np.isfinite(o).all() and np.isfinite(d).all()):
        raise UsageError("origins and directions must be finite")
    if (np.linalg.norm(d, axis=1) == 0).any():
        raise UsageError("ray directions must be non-zero")
    return o, d


def _run_batches(make, n: int, *, timeout: float, memory: int, jobs: int | None,
                 batch: int = BATCH_RAYS) -> tuple[list[bytes], float, float]:
    """Run ``make(lo, hi) -> (sdl_text, files)`` for batches of rays in parallel processes.

    Returns the ``hits.txt`` bytes of each batch (in order), the summed Parse
    Time and the wall time of the whole call.
    """
    jobs = max(1, int(jobs or os.cpu_count() or 1))
    if n > 4096:
        batch = min(batch, max(1024, math.ceil(n / jobs)))
    bounds = [(lo, min(n, lo + batch)) for lo in range(0, n, batch)] or [(0, 0)]
    mode = _mode()
    results: list[bytes | None] = [None] * len(bounds)
    parse = 0.0
    t0 = time.perf_counter()
    pending = list(enumerate(bounds))
    running: list[tuple[int, _Job]] = []
    try:
        while pending or running:
            while pending and len(running) < jobs:
                i, (lo, hi) = pending.pop(0)
                text, files = make(lo, hi)
                job = _Job(files={**files, "scene.pov": text},
                           args=_pov_args("scene.pov", None, 1, 1, threads=1), timeout=timeout,
                           memory=memory, mode=mode)
                _start(job)
                running.append((i, job))
            i, job = running.pop(0)
            r = _finish(job, ["hits.txt"])
            results[i] = r.outputs["hits.txt"]
            parse += r.parse_time
    finally:
        for _, job in running:
            if job.proc is not None:
                procs.release(job.proc)
            if job.tmp is not None:
                procs.remove_run_folder(job.tmp)
    return [r or b"" for r in results], parse, time.perf_counter() - t0


def _geometry(scene, *, merge: bool = False) -> tuple[str, list[str]]:
    text, _ = objects_sdl(scene, textured=False, merge=merge)
    return text, [object_identifier(i, geometry_only=True) for i in range(len(scene.objects))]


def trace_oracle(scene, origins, directions, *, timeout: float = DEFAULT_TIMEOUT, no_cache: bool = False,
                 jobs: int | None = None, memory: int = DEFAULT_MEMORY, objects: list[int] | None = None) -> dict:
    """Nearest hits of rays against the scene's top-level objects, by POV-Ray's ``trace()``.

    One generated SDL program per batch of rays calls ``trace()`` on every
    top-level object (each declared as its own identifier, bare geometry:
    ``trace()`` ignores textures and object flags) and keeps the nearest hit
    (the lower object index on exact ties). Batches run as parallel POV-Ray
    processes (``trace()`` runs in the single-threaded parser).

    ``trace()`` normalises the direction and ignores hits closer than 1e-4
    (MIN_ISECT_DEPTH, world units); ``t`` is returned in units of the *given*
    direction: ``t = |P - o| / |d|``.

    Parameters
    ----------
    scene : tracer.scene.Scene
    origins, directions : (n, 3) float64
        E.g. ``eye`` and ``scene.camera.directions(cols + 0.5, rows + 0.5)``
        for the pixel-centre primary rays, row-major from the top row.
    objects : list of int, optional
        Only these top-level objects (indices keep their scene meaning).

    Returns
    -------
    dict
        ``t`` (n,) (+inf on a miss), ``P`` (n, 3), ``N`` (n, 3) outward unit
        normals as ``trace()`` returns them (not flipped toward the ray; 0 on
        a miss), ``hit`` (n,) bool, ``object`` (n,) int (-1 on a miss), and
        the floats ``parse_time`` (summed POV-Ray Parse Time), ``wall_time``
        and ``rays_per_second`` (rays / wall time of the batches).
    """
    o, d = _check_rays(origins, directions)
    n = len(o)
    geometry, ids = _geometry(scene)
    which = list(range(len(ids))) if objects is None else [int(i) for i in objects]
    if any(i < 0 or i >= len(ids) for i in which):
        raise UsageError(f"objects: indices must be below {len(ids)}")
    per_ray = _nearest_sdl(len(which), [ids[i] for i in which]) + "\n" + "\n".join([
        "#if (RC_B >= 0)",
        f'#write(RC_F, str(RC_B,0,0), " ", {_write_vec("RC_P")}, " ", {_write_vec("RC_N")}, "\\n")',
        "#else",
        '#write(RC_F, "-1\\n")',
        "#end",
    ])
    ver = version()
    key = cache.cache_key(kind="povray-trace", v=1, geometry=geometry, per_ray=per_ray, version=ver,
                          rays=cache_hash(o, d))

    def compute() -> dict:
        def make(lo, hi):
            return _oracle_program(geometry, hi - lo, per_ray), {"rays.txt": _rays_file(o[lo:hi], d[lo:hi])}

        outs, parse, wall = _run_batches(make, n, timeout=timeout, memory=memory, jobs=jobs)
        P = np.zeros((n, 3))
        N = np.zeros((n, 3))
        obj = np.full(n, -1, np.int64)
        i = 0
        for blob in outs:
            for line in blob.decode().splitlines():
                f = line.split()
                if not f:
                    continue
                if i >= n:
                    raise ReferenceFailed("POV-Ray's trace() oracle wrote more results than rays")
                b = int(f[0])
                if b >= 0:
                    obj[i] = which[b]
                    P[i] = _decode(f[1:7])
                    N[i] = _decode(f[7:13])
                i += 1
        if i != n:
            raise ReferenceFailed(f"POV-Ray's trace() oracle wrote {i} results for {n} rays")
        return {"P": P, "N": N, "object": obj, "parse_time": parse, "wall_time": wall}

    res, _ = cache.cached(key, compute, no_cache=no_cache,
                          meta={"kind": "povray-trace", "version": f"POV-Ray {ver}"})
    hit = res["object"] >= 0
    t = np.where(hit, np.linalg.norm(res["P"] - o, axis=1) / np.linalg.norm(d, axis=1), np.inf)
    wall = float(res["wall_time"])
    return {"t": t, "P": res["P"], "N": res["N"], "hit": hit, "object": res["object"],
            "parse_time": float(res["parse_time"]), "wall_time": wall,
            "rays_per_second": n / wall if wall > 0 else float("inf")}


def cache_hash(*arrays) -> str:
    import hashlib

    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str(a.dtype).encode() + str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


#: Shadow-oracle segment: an occluder counts when 1e-6 < t < 1 - 1e-9 (t in units of light - point).
SHADOW_T_MIN = 1e-6
SHADOW_T_MAX = 1.0 - 1e-9


def shadow_oracle(scene, points, *, timeout: float = DEFAULT_TIMEOUT, no_cache: bool = False,
                  jobs: int | None = None) -> np.ndarray:
    """Occlusion of the segments from each point to each light, by ``trace()``.

    For point p and light q the ray p + t (q - p) is traced against every
    top-level object (:func:`trace_oracle`); the light is occluded when the
    nearest hit has ``1e-6 < t < 1 - 1e-9`` (the seed's open segment). This
    is geometric occlusion: every object blocks, transparent or not, and
    POV-Ray's own shadow tolerances (1e-3) are not applied. ``trace()``
    cannot see hits closer than 1e-4 (world units) to p; where the nearest
    hit is at t <= 1e-6 (possible only for segments longer than 100) the ray
    is traced again from that hit, up to 4 times.

    Returns
    -------
    (n, L) bool
        True where light L is occluded from point n. A point at a light's
        position is not occluded.
    """
    p = np.asarray(points, np.float64).reshape(-1, 3)
    lights = np.array([l.position for l in scene.lights], np.float64).reshape(-1, 3)
    n, nl = len(p), len(lights)
    occ = np.zeros((n, nl), bool)
    if n == 0 or nl == 0:
        return occ
    o = np.repeat(p, nl, axis=0)
    q = np.tile(lights, (n, 1))
    d = q - o
    live = np.linalg.norm(d, axis=1) > 0
    idx = np.flatnonzero(live)
    result = np.zeros(len(o), bool)
    orig = o.copy()
    for _ in range(5):
        if idx.size == 0:
            break
        r = trace_oracle(scene, o[idx], d[idx], timeout=timeout, no_cache=no_cache, jobs=jobs)
        # t measured from the original point, in units of d
        t = np.where(r["hit"], np.linalg.norm(r["P"] - orig[idx], axis=1) / np.linalg.norm(d[idx], axis=1), np.inf)
        blocked = r["hit"] & (t > SHADOW_T_MIN) & (t < SHADOW_T_MAX)
        result[idx[blocked]] = True
        again = r["hit"] & (t <= SHADOW_T_MIN)
        o[idx[again]] = r["P"][again]
        d[idx[again]] = q[idx[again]] - orig[idx[again]]  # keep the direction and its length
        idx = idx[again]
    return result.reshape(n, nl)


def tlist_oracle(scene, origins, directions, object_index: int, *, max_hits: int = 32,
                 timeout: float = DEFAULT_TIMEOUT, no_cache: bool = False, jobs: int | None = None,
                 memory: int = DEFAULT_MEMORY) -> dict:
    """All surface crossings of one top-level object along each ray, by repeated ``trace()``.

    After each hit at P the ray is traced again from P itself (same
    direction). ``trace()`` ignores hits closer than 1e-4 (world units) to
    the new origin, so that is the step: two crossings less than 1e-4 apart
    show up as one. POV-Ray evaluates the CSG afresh for every call, so each
    hit is a true boundary point of the solid (native CSG inside tests).

    Returns
    -------
    dict
        ``t`` (n, max_hits) in units of the given direction, sorted, +inf
        padded; ``N`` (n, max_hits, 3) outward normals; ``entering`` (n,
        max_hits) bool (N . d < 0); ``count`` (n,) int; ``truncated`` (n,)
        bool (max_hits reached); ``intervals``: list of (k, 2) arrays of
        (entry, exit) t, see :func:`tlist_intervals`.
    """
    o, d = _check_rays(origins, directions)
    n = len(o)
    K = int(max_hits)
    if K < 1:
        raise UsageError("max_hits must be at least 1")
    if not 0 <= int(object_index) < len(scene.objects):
        raise UsageError(f"object_index must be below {len(scene.objects)}")
    geometry, ids = _geometry(scene, merge=True)  # unions as merge: boundary crossings only
    ident = ids[int(object_index)]
    per_ray = "\n".join([
        "#declare RC_K = 0; #declare RC_GO = 1; #declare RC_Q = RC_O;",
        f"#while (RC_GO & (RC_K < {K}))",
        f"#declare RC_N = <0,0,0>; #declare RC_P = trace({ident}, RC_Q, RC_D, RC_N);",
        "#if (vlength(RC_N) > 0.5)",
        f'#write(RC_F, {_write_vec("RC_P")}, " ", {_write_vec("RC_N")}, " ")',
        "#declare RC_Q = RC_P; #declare RC_K = RC_K + 1;",
        "#else #declare RC_GO = 0; #end",
        "#end",
        '#write(RC_F, "\\n")',
    ])
    ver = version()
    key = cache.cache_key(kind="povray-tlist", v=1, geometry=geometry, per_ray=per_ray, version=ver,
                          rays=cache_hash(o, d))

    def compute() -> dict:
        def make(lo, hi):
            return _oracle_program(geometry, hi - lo, per_ray), {"rays.txt": _rays_file(o[lo:hi], d[lo:hi])}

        outs, parse, wall = _run_batches(make, n, timeout=timeout, memory=memory, jobs=jobs)
        P = np.zeros((n, K, 3))
        N = np.zeros((n, K, 3))
        count = np.zeros(n, np.int64)
        i = 0
        for blob in outs:
            for line in blob.decode().split("\n")[:-1] if blob else []:
                f = line.split()
                if i >= n:
                    raise ReferenceFailed("POV-Ray's t-list oracle wrote more results than rays")
                if len(f) % 12:
                    raise ReferenceFailed("POV-Ray's t-list oracle wrote a malformed line")
                c = len(f) // 12
                for j in range(c):
                    P[i, j] = _decode(f[12 * j:12 * j + 6])
                    N[i, j] = _decode(f[12 * j + 6:12 * j + 12])
                count[i] = c
                i += 1
        if i != n:
            raise ReferenceFailed(f"POV-Ray's t-list oracle wrote {i} results for {n} rays")
        return {"P": P, "N": N, "count": count, "parse_time": parse, "wall_time": wall}

    res, _ = cache.cached(key, compute, no_cache=no_cache,
                          meta={"kind": "povray-tlist", "version": f"POV-Ray {ver}"})
    count = res["count"]
    valid = np.arange(K)[None, :] < count[:, None]
    dn = np.linalg.norm(d, axis=1)
    t = np.where(valid, np.linalg.norm(res["P"] - o[:, None, :], axis=2) / dn[:, None], np.inf)
    entering = valid & (np.einsum("nkj,nj->nk", res["N"], d) < 0)
    out = {"t": t, "N": res["N"], "P": res["P"], "entering": entering, "count": count, "truncated": count >= K,
           "parse_time": float(res["parse_time"]), "wall_time": float(res["wall_time"])}
    out["intervals"] = tlist_intervals(t, entering, count)
    return out


def tlist_intervals(t: np.ndarray, entering: np.ndarray, count: np.ndarray) -> list[np.ndarray]:
    """(entry, exit) intervals from sorted crossings.

    An entry opens an interval and the next exit closes it; an exit with no
    open interval (the ray starts inside) closes one opened at -inf, and an
    interval still open after the last crossing closes at +inf (planes,
    half-spaces, or a truncated list). A repeated entry or exit (grazing
    hits) is ignored.
    """
    out = []
    for ti, ei, c in zip(t, entering, count):
        iv = []
        start = None
        for j in range(int(c)):
            if ei[j]:
                if start is None:
                    start = ti[j]
            else:
                if start is None:
                    if not iv:
                        iv.append((-np.inf, ti[j]))
                else:
                    iv.append((start, ti[j]))
                    start = None
        if start is not None:
            iv.append((start, np.inf))
        out.append(np.array(iv, np.float64).reshape(-1, 2))
    return out
