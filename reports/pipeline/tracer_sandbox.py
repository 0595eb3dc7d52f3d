"""The sandbox of the tracer under test (``--tracer-sandbox auto|require|off``).

The tracer runs the way POV-Ray runs (:mod:`raycheck.tracer.sandbox` has the
mechanism): no network, a read-only view of the system, only its own work
folder writable, and nothing else of the host visible but

- the scene: ``{scene}`` is a read-only copy at ``/raycheck-scene/NAME``
  (with the mesh files it names); ``{scene_json}`` and ``{out}`` are in the
  work folder ``/raycheck-work``, which is also its working folder, ``HOME``
  and (through ``/tmp``) its temporary folder (raycheck's compiled numba kernels are
  linked into it as ``NUMBA_CACHE_DIR``, for tracers built on raycheck's own kernels);
- the folders it declares readable (the tracers file's ``readable``), by
  default its installation (:func:`default_readable`).

The reference cache, the report folder, the user's home and other tracers'
folders are invisible (masked where a readable folder holds them). The
environment is reduced to :data:`ENV_ALLOW` plus ``HOME`` and ``TMPDIR``.
Limits: :data:`PROCESSES` processes and threads (``RLIMIT_NPROC``, under a uid
of its own per run in ``namespace`` mode), the largest file
(:func:`file_limit`: 64 images' worth, at least 32 MiB), ``RLIMIT_AS`` and
``RLIMIT_CPU`` from the limits table, no core files. It is PID 1 of its own
PID namespace, so everything it started dies when it exits, daemons included.

In ``namespace`` mode the tracer runs as an unprivileged uid: a readable
folder that others may not read (mode without ``o+rx``, such as a pytest
``tmp_path``) is copied into the run folder when it is small
(:data:`COPY_LIMIT`), else the run stops with one line saying to ``chmod o+rX`` it.
"""

from __future__ import annotations

import os
import random
import re
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path

from raycheck.tracer import sandbox as S
from raycheck.tracer.errors import UsageError

__all__ = ["ENV_ALLOW", "PROCESSES", "WORK", "SCENE_DIR", "resolve", "default_readable", "Prepared", "prepare",
           "file_limit", "COPY_LIMIT", "WANTS"]

WANTS = ("auto", "require", "off")
#: Environment variables passed through to the tracer (when set); everything else is dropped.
ENV_ALLOW = ("PATH", "LANG", "LC_ALL", "LC_CTYPE", "TZ", "TERM", "NUMBA_NUM_THREADS", "OMP_NUM_THREADS",
             "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "RAYCHECK_THREADS", "RAYCHECK_BACKEND")
#: RLIMIT_NPROC of a sandboxed tracer (processes and threads).
PROCESSES = 512
WORK = "/raycheck-work"
SCENE_DIR = "/raycheck-scene"
#: Largest inaccessible readable folder that is copied for the unprivileged uid (bytes).
COPY_LIMIT = 64 * 1024 ** 2
_UID_BASE, _UID_SPAN = 1_000_000, 1_000_000
_warned = [False]


def resolve(want: str) -> tuple[str, str]:
    """``(mode, note)`` for ``--tracer-sandbox WANT``: mode namespace, userns or none.

    ``auto``: the strongest mode that works, else ``none`` with a one-line note
    (a warning); ``require``: the strongest, else SandboxUnavailable (exit 3);
    ``off``: ``none``, no note.
    """
    want = (want or "auto").strip().lower()
    if want not in WANTS:
        raise UsageError(f"--tracer-sandbox {want!r}: expected auto, require or off")
    if want == "off":
        return "none", ""
    mode, why = S.best_mode()
    if mode != "none":
        return mode, ""
    if want == "require":
        raise S.SandboxUnavailable(f"--tracer-sandbox require: no sandbox works here ({why}); "
                                   "run as root or allow unprivileged user namespaces, or pass --tracer-sandbox off")
    return "none", (f"raycheck: warning: the tracer runs without a sandbox ({why}); "
                    "--tracer-sandbox require refuses that")


def warn_once(note: str) -> None:
    if note and not _warned[0]:
        _warned[0] = True
        print(note, file=sys.stderr)


def _widen(folder: str) -> str:
    """An installation prefix: ``.../bin`` widens to its parent (bin/, lib/, share/)."""
    return os.path.dirname(folder) if os.path.basename(folder) == "bin" else folder


def _venv_extra(root: str) -> list[str]:
    """A Python virtual environment's base interpreter and its editable installs' source folders."""
    out: list[str] = []
    try:
        cfg = Path(root, "pyvenv.cfg").read_text(errors="replace")
    except OSError:
        return out
    m = re.search(r"^home\s*=\s*(.+)$", cfg, re.M)
    if m and os.path.isdir(m.group(1).strip()):
        out.append(_widen(os.path.realpath(m.group(1).strip())))
    for sp in Path(root).glob("lib/python*/site-packages"):
        for f in list(sp.glob("*.pth")) + list(sp.glob("__editable__*finder.py")):
            try:
                text = f.read_text(errors="replace")
            except OSError:
                continue
            if f.suffix == ".pth":
                out += [line.strip() for line in text.splitlines() if line.strip().startswith("/")
                        and os.path.isdir(line.strip())]
            else:
                m = re.search(r"^MAPPING\b.*$", text, re.M)
                out += [p for p in re.findall(r"'(/[^']+)'", m.group(0) if m else "") if os.path.isdir(p)]
    return out


def default_readable(words: list[str]) -> list[str]:
    """The folders a tracer needs by default: its installation.

    For the program (the first word, looked up on PATH) and the first later
    word before the first placeholder that names a file (the script given to
    an interpreter, ``python3 rt.py``; only that one, so that an argument
    naming a file does not open its folder): its folder, and that of its
    symlink target; a folder named ``bin`` widens to its parent. A Python
    virtual environment adds its base interpreter's prefix and its editable
    installs' source folders.
    """
    out: list[str] = []
    script_seen = False
    for i, w in enumerate(words):
        if "{" in w and any(p in w for p in ("{scene}", "{scene_json}", "{out}")):
            break
        p = (shutil.which(w) if os.sep not in w else w) if i == 0 else w
        if not p or not os.path.isfile(p) or (i > 0 and script_seen):
            continue
        script_seen = script_seen or i > 0
        for f in dict.fromkeys((os.path.abspath(p), os.path.realpath(p))):
            d = _widen(os.path.dirname(f))
            out.append(d)
            if os.path.isfile(os.path.join(d, "pyvenv.cfg")):
                out += _venv_extra(d)
    return list(dict.fromkeys(out))


def file_limit(scene) -> int:
    """RLIMIT_FSIZE of a sandboxed tracer: 64 float64 images of every channel, at least 32 MiB."""
    nc, nr = scene.camera.resolution
    channels = 11 + len(scene.lights)
    return max(32 * 1024 ** 2, 64 * nc * nr * channels * 8)


def _hidden(extra) -> list[str]:
    from raycheck.reference import cache

    out = [str(cache.cache_dir()), os.path.expanduser("~")]
    if os.environ.get("HOME"):
        out.append(os.environ["HOME"])
    out += [str(x) for x in extra or () if x]
    return [os.path.abspath(p) for p in dict.fromkeys(out)]


def _others_can_read(folder: str) -> bool:
    try:
        return (os.stat(folder).st_mode & 0o005) == 0o005
    except OSError:
        return False


def _size(folder: str, cap: int) -> int:
    total = 0
    for dp, _, files in os.walk(folder):
        for f in files:
            try:
                total += os.lstat(os.path.join(dp, f)).st_size
            except OSError:
                pass
            if total > cap:
                return total
    return total


def _scene_files(scene_path: Path) -> list[str]:
    """Relative paths of the files a scene file names (``file:`` keys, e.g. meshes) inside its folder."""
    # A scan of the text, not a YAML parse (pure-Python YAML costs ~60 ms a scene): every ``file:`` value.
    try:
        text = scene_path.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return []
    found = [m.strip("'\"") for m in re.findall(r"""["']?\bfile["']?\s*:\s*("[^"]+"|'[^']+'|[^\s,}\]]+)""", text)]
    base = scene_path.parent.resolve()
    out = []
    for f in found:
        p = (base / f).resolve()
        if p.is_file() and p.is_relative_to(base):
            out.append(str(p.relative_to(base)))
    return out


@dataclass
class Prepared:
    """A laid-out sandboxed run: the host folders and the inside paths of the placeholders."""

    mode: str
    folder: Path            # the run folder (registered with tracer.procs)
    work: Path              # host path of the work folder
    layout: S.Layout
    scene_inside: str = ""
    subs: dict = field(default_factory=dict)

    def argv(self, inner: list[str]) -> list[str]:
        return S.argv_for(self.mode, self.folder / "root", self.layout, inner)


def prepare(mode: str, folder: Path, work: Path, *, words: list[str], scene_path=None, readable=None,
            hidden=(), processes: int = PROCESSES) -> Prepared:
    """Lay out ``folder`` (an empty run folder) for one sandboxed run whose work folder is ``work``.

    ``readable`` None: :func:`default_readable` of the command's words.
    Raises UsageError when a declared readable folder does not exist or cannot be made readable.
    """
    (folder / "root").mkdir(exist_ok=True)
    folder.chmod(0o755)
    uid = _UID_BASE + random.randrange(_UID_SPAN)
    ns = mode == "namespace"
    binds: list[tuple[str, str]] = []
    masked = _hidden(hidden)
    folders = default_readable(words) if readable is None else [os.path.abspath(os.path.expanduser(str(r)))
                                                                   for r in readable]
    for i, r in enumerate(folders):
        if not os.path.exists(r):
            raise UsageError(f"readable folder {r}: no such file or folder")
        host = r
        if ns and os.path.isdir(r) and not _others_can_read(r):
            if _size(r, COPY_LIMIT) > COPY_LIMIT:
                raise UsageError(f"readable folder {r}: the sandboxed tracer runs as an unprivileged uid and "
                                 f"cannot read it; chmod o+rX it (it is too big to copy, > {COPY_LIMIT >> 20} MiB)")
            host = str(folder / f"ro{i}")
            def skip(d, names, masked=masked):
                return [n for n in names if os.path.abspath(os.path.join(d, n)) in masked or n == ".raycheck-owner"]

            shutil.copytree(r, host, symlinks=True, ignore=skip)
            Path(host).chmod(0o755)
        binds.append((host, r))
    scene_inside = ""
    if scene_path is not None:
        sp = Path(scene_path)
        sdir = folder / "scene"
        sdir.mkdir()
        shutil.copyfile(sp, sdir / sp.name)
        for rel in _scene_files(sp):
            (sdir / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(sp.parent / rel, sdir / rel)
        for dp, _dns, fns in os.walk(sdir):
            os.chmod(dp, 0o755)
            for f in fns:
                os.chmod(os.path.join(dp, f), 0o644)
        binds.append((str(sdir), SCENE_DIR))
        scene_inside = f"{SCENE_DIR}/{sp.name}"
    (work / ".tmp").mkdir(exist_ok=True)
    numba_dir = _seed_numba_cache(work)
    if ns:
        for dp, _dns, _fns in os.walk(work):
            os.chown(dp, uid, uid)
        for p in work.iterdir():
            if p.is_file():
                p.chmod(0o644)
    env = {k: os.environ[k] for k in ENV_ALLOW if k in os.environ}
    env.update(HOME=WORK, TMPDIR="/tmp")
    if numba_dir:
        env["NUMBA_CACHE_DIR"] = f"{WORK}/{numba_dir}"
    if mode == "userns" and processes is not None:
        processes += _user_processes()  # the limit counts all the user's processes there
    layout = S.Layout(work=str(work), work_at=WORK, readable=tuple(binds), hidden=tuple(masked),
                      env=env, uid=uid, processes=processes,
                      devices=("null", "zero", "urandom", "random"), proc=True, tmp=".tmp")
    return Prepared(mode=mode, folder=folder, work=work, layout=layout, scene_inside=scene_inside,
                    subs={"{scene_json}": f"{WORK}/scene.json", "{scene}": scene_inside})


def _seed_numba_cache(work: Path) -> str:
    """A tracer built on raycheck's own kernels would compile them in every run (its HOME is new each time):
    hard-link (else copy) raycheck's compiled-kernel cache into the work folder; the name inside it, or ''."""
    from raycheck.tracer._jit import numba_cache_dir  # sets NUMBA_CACHE_DIR in this process, as a tracer would

    src = str(numba_cache_dir())
    if not os.path.isdir(src):
        return ""
    dst = work / ".numba"

    def link(a, b):
        try:
            os.link(a, b)
        except OSError:
            shutil.copy2(a, b)

    try:
        shutil.copytree(src, dst, copy_function=link, dirs_exist_ok=True)
    except (OSError, shutil.Error):
        return ""
    return ".numba"


def _user_processes() -> int:
    uid, n = os.getuid(), 0
    for name in os.listdir("/proc"):
        if name.isdigit():
            try:
                if os.stat(f"/proc/{name}").st_uid == uid:
                    n += len(os.listdir(f"/proc/{name}/task"))
            except OSError:
                pass
    return n


def absolute_words(words: list[str]) -> list[str]:
    """Words naming an existing relative path become absolute (the sandbox's working folder is elsewhere)."""
    out = []
    for w in words:
        if w and not w.startswith(("/", "-")) and "{" not in w and os.path.exists(w) and (os.sep in w or
                                                                                       os.path.isfile(w)):
            out.append(os.path.abspath(w))
        else:
            out.append(w)
    return out
