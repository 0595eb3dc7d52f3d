"""An OS sandbox for a program raycheck runs: namespaces, a read-only chroot, a reduced environment.

Used for POV-Ray (:mod:`raycheck.reference.povray_sandbox`) and for the tracer
under test (:mod:`raycheck.reports.pipeline.tracer_sandbox`); each says what it
lays out. The generic part lives here, in the lowest layer that both use.

How one run is sandboxed (``argv_for``): the command runs under
``unshare --mount --net --pid --ipc --uts --fork --kill-child`` (plus ``--user
--map-root-user`` in ``userns`` mode) and a short ``/bin/sh`` script that

1. mounts a fresh 1 MiB tmpfs as the new root and binds into it, read-only,
   ``/usr``, ``/bin``, ``/sbin``, ``/lib*`` (or their symlinks), a few named
   ``/etc`` entries, ``/dev/null`` (and ``/dev/zero``, ``/dev/urandom``,
   ``/dev/random`` where asked), and every :attr:`Layout.readable` folder;
2. binds :attr:`Layout.work` read-write (the only writable place; ``/tmp``
   can be a bind of a folder inside it);
3. masks every :attr:`Layout.hidden` path that a readable bind would show with
   an empty read-only tmpfs (the reference cache, the report folder, homes);
4. optionally mounts a ``/proc`` of the new PID namespace (its own processes only);
5. remounts the root read-only, ``chroot``s into it and starts the command with
   ``env -i`` (only :attr:`Layout.env`), ``prlimit --nproc`` where asked, and,
   in ``namespace`` mode, ``setpriv`` to an unprivileged uid/gid without
   capabilities, with ``no_new_privs`` and the parent-death signal set again
   (a uid change clears it).

The command is PID 1 of its own PID namespace: when it exits, or when raycheck
kills the process group, the kernel kills every process left in the
namespace, daemons that called ``setsid`` included. The network namespace has
only a loopback device, down: no connection in or out, not even to the host's
127.0.0.1.

Modes: ``namespace`` (raycheck runs as root), ``userns`` (unprivileged user
namespaces; the command stays the namespace's root, without a uid change, so
the process limit counts the user's own processes too), ``none`` (no OS
sandbox). :func:`probe` says whether a mode works here (once per process).
"""

from __future__ import annotations

import functools
import os
import shlex
import shutil
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from .errors import RaycheckError

__all__ = ["Layout", "SandboxUnavailable", "argv_for", "probe", "best_mode", "MODES", "SYSTEM_DIRS",
           "DEFAULT_ETC", "mode_description"]

MODES = ("namespace", "userns")
#: Folders of the system bound read-only into every sandbox (and so never listed as readable).
SYSTEM_DIRS = ("/usr", "/bin", "/sbin", "/lib", "/lib32", "/lib64", "/libx32")
#: /etc entries a dynamically linked program needs (bound where they exist).
DEFAULT_ETC = ("/etc/ld.so.cache", "/etc/ld.so.conf", "/etc/ld.so.conf.d", "/etc/alternatives", "/etc/localtime")


class SandboxUnavailable(RaycheckError):
    """A sandbox was required but no mode works here (exit status 3: the run could not be made)."""

    exit_status = 3


@dataclass(frozen=True)
class Layout:
    """What one sandboxed run sees.

    Attributes
    ----------
    work : str
        Host folder bound read-write at ``work_at`` (the command's working folder).
    work_at : str
        Where ``work`` appears inside the sandbox.
    readable : tuple of (str, str)
        ``(host path, path inside)`` pairs bound read-only (folders or files).
    hidden : tuple of str
        Paths inside the sandbox masked by an empty tmpfs where a readable bind shows them.
    env : dict
        The whole environment of the command (``env -i``).
    uid : int
        The uid/gid the command runs as in ``namespace`` mode.
    processes : int or None
        ``RLIMIT_NPROC`` of the command (None: not set).
    etc : tuple of str
        /etc entries bound read-only.
    devices : tuple of str
        Names under /dev bound from the host (``null`` is always there).
    proc : bool
        Mount a ``/proc`` of the new PID namespace.
    tmp : str or None
        A folder inside ``work`` (relative name) bound at ``/tmp``; None: no /tmp.
    """

    work: str
    work_at: str = "/work"
    readable: tuple = ()
    hidden: tuple = ()
    env: dict = field(default_factory=dict)
    uid: int = 65534
    processes: int | None = None
    etc: tuple = DEFAULT_ETC
    devices: tuple = ("null",)
    proc: bool = False
    tmp: str | None = None


def _q(s) -> str:
    return shlex.quote(str(s))


def _under(path: str, top: str) -> bool:
    return path == top or path.startswith(top.rstrip("/") + "/")


def _script(layout: Layout, mode: str, root: str, argv: list[str]) -> str:
    """The mount-and-exec script (``/bin/sh -c``); every path quoted with shlex."""
    R = _q(root)
    lines = ["set -eu", "mount --make-rprivate /",
             f"mount -t tmpfs -o size=1m,mode=0755,nosuid,nodev raycheck-sandbox {R}",
             'ro_bind() { mount --bind "$1" "$2"; mount -o remount,bind,ro,nosuid,nodev "$2"; }',
             f"mkdir -p {R}/usr {R}/dev {R}/etc {R}{_q(layout.work_at)}",
             "for d in bin sbin lib lib32 lib64 libx32; do",
             f'  if [ -L "/$d" ]; then ln -s "$(readlink "/$d")" {R}/"$d";',
             f'  elif [ -d "/$d" ]; then mkdir {R}/"$d"; ro_bind "/$d" {R}/"$d"; fi',
             "done", f"ro_bind /usr {R}/usr"]
    for e in layout.etc:
        lines.append(f"if [ -d {_q(e)} ]; then mkdir -p {R}{_q(e)}; ro_bind {_q(e)} {R}{_q(e)}; "
                     f"elif [ -f {_q(e)} ]; then : > {R}{_q(e)}; ro_bind {_q(e)} {R}{_q(e)}; fi")
    for d in sorted(set(layout.devices) | {"null"}):
        lines.append(f"if [ -c /dev/{d} ]; then : > {R}/dev/{d}; mount --bind /dev/{d} {R}/dev/{d}; fi")
    lines += [f"mount --bind {_q(layout.work)} {R}{_q(layout.work_at)}",
              f"mount -o remount,bind,nosuid,nodev {R}{_q(layout.work_at)}"]
    if layout.tmp:
        lines += [f"mkdir -p {R}/tmp", f"mount --bind {_q(Path(layout.work) / layout.tmp)} {R}/tmp"]
    # Parents before children; a path under one already bound is visible through it.
    kept: list[tuple[str, str]] = []
    for host, inside in sorted(layout.readable, key=lambda hi: (len(hi[1]), hi[1])):
        if any(_under(inside, k) for _, k in kept) or any(_under(inside, s) for s in SYSTEM_DIRS):
            continue
        kept.append((host, inside))
        if os.path.isdir(host):
            lines.append(f"mkdir -p {R}{_q(inside)}; ro_bind {_q(host)} {R}{_q(inside)}")
        else:
            lines.append(f"mkdir -p {R}{_q(os.path.dirname(inside))}; : > {R}{_q(inside)}; "
                         f"ro_bind {_q(host)} {R}{_q(inside)}")
    for h in layout.hidden:
        if any(_under(h, k) for _, k in kept) or any(_under(h, s) for s in SYSTEM_DIRS):
            lines.append(f"if [ -d {R}{_q(h)} ]; then mount -t tmpfs -o size=4k,mode=0555,ro,nosuid,nodev,noexec "
                         f"raycheck-hidden {R}{_q(h)}; fi")
    if layout.proc:
        lines += [f"mkdir -p {R}/proc", f"mount -t proc -o nosuid,nodev,noexec proc {R}/proc"]
    lines.append(f"mount -o remount,ro {R}")
    env = " ".join(_q(f"{k}={v}") for k, v in layout.env.items())
    cmd = ""
    if layout.processes is not None:
        n = int(layout.processes)
        cmd += f"/usr/bin/prlimit --nproc={n}:{n} -- "
    if mode == "namespace":
        u = int(layout.uid)
        cmd += (f"/usr/bin/setpriv --reuid={u} --regid={u} --clear-groups --no-new-privs --inh-caps=-all "
                "--bounding-set=-all --pdeathsig KILL -- ")
    cmd += " ".join(_q(a) for a in argv)
    lines.append(f"exec chroot {R} /usr/bin/env -i -C {_q(layout.work_at)} {env} {cmd}")
    return "\n".join(lines) + "\n"


def _unshare(mode: str) -> list[str]:
    base = ["unshare", "--mount", "--net", "--pid", "--ipc", "--uts", "--fork", "--kill-child"]
    if mode == "userns":
        base[1:1] = ["--user", "--map-root-user"]
    return base


def argv_for(mode: str, root, layout: Layout, argv: list[str]) -> list[str]:
    """The command line that runs ``argv`` in the sandbox.

    Parameters
    ----------
    mode : {'namespace', 'userns', 'none'}
        ``none`` returns ``argv`` unchanged.
    root : path
        An empty folder on the host used as the mount point of the new root.
    layout : Layout
    argv : list of str
        The command as it is to run inside (paths as seen inside).
    """
    if mode == "none":
        return list(argv)
    if mode not in MODES:
        raise ValueError(mode)
    return _unshare(mode) + ["/bin/sh", "-c", _script(layout, mode, str(root), list(argv)), "raycheck-sandbox"]


def mode_description(mode: str, uid: int | None = None) -> str:
    """One line saying what ``mode`` enforces."""
    if mode == "namespace":
        return ("mount+net+pid+ipc+uts namespaces, read-only chroot with only the work folder writable, "
                f"uid/gid {uid if uid is not None else 'unprivileged'} without capabilities, resource limits")
    if mode == "userns":
        return ("user+mount+net+pid+ipc+uts namespaces, read-only chroot with only the work folder writable, "
                "resource limits")
    return "no OS sandbox"


@functools.cache
def probe(mode: str) -> tuple[bool, str]:
    """Whether ``mode`` works here: a tiny run that must write its work folder and nothing else."""
    if mode not in MODES:
        return False, f"unknown mode {mode!r}"
    for tool in ("unshare", "chroot"):
        if shutil.which(tool) is None:
            return False, f"{tool} not found"
    if mode == "namespace" and os.geteuid() != 0:
        return False, "not root"
    from . import procs

    with tempfile.TemporaryDirectory(prefix="raycheck-sbprobe-") as tmp:
        t = Path(tmp)
        (t / "work").mkdir()
        (t / "root").mkdir()
        t.chmod(0o755)
        uid = 65534
        if mode == "namespace":
            os.chown(t / "work", uid, uid)
        layout = Layout(work=str(t / "work"), env={"PATH": "/usr/bin:/bin"}, uid=uid)
        want = "0" if mode == "userns" else str(uid)
        probe_cmd = ["/bin/sh", "-c", "touch /work/ok && ! touch /x 2>/dev/null && [ \"$(id -u)\" = " + want + " ]"]
        try:
            r = procs.run(argv_for(mode, t / "root", layout, probe_cmd), text=True, timeout=30,
                          env={"PATH": "/usr/bin:/bin:/usr/sbin:/sbin"})
        except (OSError, subprocess.TimeoutExpired) as e:
            return False, str(e)
        ok = r.returncode == 0 and (t / "work" / "ok").exists()
        return ok, ("works" if ok else (r.stderr.strip().splitlines() or ["failed"])[-1])


def best_mode() -> tuple[str, str]:
    """``(mode, why)``: the strongest mode that works here, or ``('none', reasons)``."""
    reasons = []
    for mode in MODES:
        ok, why = probe(mode)
        if ok:
            return mode, mode_description(mode)
        reasons.append(f"{mode}: {why}")
    return "none", "; ".join(reasons)
