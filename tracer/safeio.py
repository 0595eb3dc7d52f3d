"""Bounded, checked file access for everything raycheck reads or writes.

Scene files, the meshes they name and cache entries come from strangers, so
every read goes through :func:`read_bytes`:

- the path may not contain a NUL byte;
- it is stat'ed first (symlinks followed, a loop reported), and only a regular
  file is opened: a FIFO would block forever, ``/dev/zero`` never ends, a folder
  is not a file;
- the file is opened with ``O_NONBLOCK`` and checked again on the open
  descriptor (the path may have been swapped after the stat);
- at most ``limit + 1`` bytes are read, so a file that grows while we read is
  caught as well.

Every output goes through :func:`check_writable` (before the work, so that a bad
``-o`` is found in a second, not after the render) and :func:`atomic_write`
(a temporary file in the same folder, renamed at the end: no 0-byte or
partial file, on a full disk either).

Problems are :class:`FileProblem` (a ``ValueError`` carrying one line); callers
turn them into a :class:`~tracer.errors.SceneError` or
:class:`~tracer.errors.UsageError` naming their field.
"""

from __future__ import annotations

import errno
import json
import math
import os
import stat
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

__all__ = ["FileProblem", "read_bytes", "check_writable", "atomic_write", "json_safe", "dumps_json"]


class FileProblem(ValueError):
    """A file cannot be read or written; ``str(e)`` says why, in a few words."""


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def _stat(path: str) -> os.stat_result:
    if "\0" in path:
        raise FileProblem("the path contains a NUL byte")
    try:
        return os.stat(path)  # follows symlinks
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise FileProblem("the path is a symlink loop") from None
        raise FileProblem(f"cannot read the file ({e.strerror})") from None


def read_bytes(path: str | os.PathLike, *, limit: int) -> bytes:
    """The contents of a regular file of at most ``limit`` bytes.

    Raises
    ------
    FileProblem
        NUL in the path, a symlink loop, not a regular file (FIFO, device,
        folder), unreadable, or larger than ``limit`` bytes.
    """
    p = os.fspath(path)
    st = _stat(p)
    if not stat.S_ISREG(st.st_mode):
        raise FileProblem(f"expected a regular file, got {_kind(st.st_mode)}")
    if st.st_size > limit:
        raise FileProblem(f"the file is {st.st_size} bytes; the limit is {limit}")
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as e:
        raise FileProblem(f"cannot read the file ({e.strerror})") from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):  # swapped between stat and open
            raise FileProblem("expected a regular file (it changed while being opened)")
        chunks, total = [], 0
        while total <= limit:
            b = os.read(fd, min(1 << 20, limit + 1 - total))
            if not b:
                break
            chunks.append(b)
            total += len(b)
    except OSError as e:
        raise FileProblem(f"cannot read the file ({e.strerror})") from None
    finally:
        os.close(fd)
    if total > limit:
        raise FileProblem(f"the file is larger than the limit of {limit} bytes")
    return b"".join(chunks)


def check_writable(path: str | os.PathLike, *, replace_folder: bool = False) -> Path:
    """Check, before any work, that ``path`` can be written; returns it as a Path.

    The nearest existing folder above it must be a writable folder (missing
    folders are created at write time); where the parent exists, a temporary
    file is created and removed in it, which is the only test that /proc,
    read-only mounts and ACLs all answer truthfully. ``replace_folder``: the
    output is itself a folder (the ``.npyd`` image format, replaced atomically),
    so an existing folder at ``path`` is not an error.

    Raises
    ------
    FileProblem
        With the reason, e.g. "its folder /proc is not writable".
    """
    p = Path(os.fspath(path))
    if "\0" in str(p):
        raise FileProblem("the path contains a NUL byte")
    if str(p) in ("", ".") or p.name in ("", ".", ".."):
        raise FileProblem("expected a file name")
    try:
        if p.is_dir() and not replace_folder:
            raise FileProblem("it is a folder; expected a file name")
        anc = p.parent
        while not anc.exists():
            if anc.is_symlink():
                raise FileProblem(f"{anc} is a dangling symlink")
            anc = anc.parent
        if not anc.is_dir():
            raise FileProblem(f"{anc} is not a folder")
    except OSError as e:
        raise FileProblem(f"cannot check the path ({e.strerror})") from None
    if not os.access(anc, os.W_OK | os.X_OK):
        raise FileProblem(f"the folder {anc} is not writable")
    if anc == p.parent:
        try:
            fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=anc)
            os.close(fd)
            os.unlink(tmp)
        except OSError as e:
            raise FileProblem(f"cannot create a file in {anc} ({e.strerror})") from None
    return p


@contextmanager
def atomic_write(path: str | os.PathLike, *, suffix: str = "") -> Iterator[Path]:
    """A temporary path in ``path``'s folder, renamed onto ``path`` on success.

    Use as ``with atomic_write(p) as tmp: write tmp``. On any exception
    (including a full disk) the temporary file is removed and ``path`` is left
    as it was. The file gets the usual permissions (mkstemp makes 0600).
    """
    p = Path(os.fspath(path))
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=suffix, dir=p.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        yield tmp_path
        os.replace(tmp_path, p)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write text atomically (see :func:`atomic_write`); fsync'd before the rename."""
    p = Path(os.fspath(path))
    with atomic_write(p) as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
    return p


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write bytes atomically (see :func:`atomic_write`)."""
    p = Path(os.fspath(path))
    with atomic_write(p) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    return p


# ---- Standard JSON -----------------------------------------------------------------
# JSON has no infinities or NaN. raycheck's documented encoding (docs/scene-format.md):
# +inf -> the string "inf", -inf -> "-inf", NaN -> null. A miss is inf in the arrays,
# so a probe's half-infinite interval prints as [0.5, "inf"].


def json_safe(obj: Any) -> Any:
    """A copy of ``obj`` that :func:`json.dumps` writes as standard JSON.

    numpy scalars and arrays become Python numbers and lists; non-finite
    floats become ``"inf"``, ``"-inf"`` or ``None`` (NaN); tuples become lists.
    """
    try:
        import numpy as np
    except ImportError:  # pragma: no cover
        np = None  # type: ignore[assignment]  # safeio stays importable without numpy
    if np is not None:
        if isinstance(obj, np.ndarray):
            obj = obj.tolist()
        elif isinstance(obj, np.generic):
            obj = obj.item()
    if isinstance(obj, float):
        if math.isfinite(obj):
            return obj
        return None if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
    if isinstance(obj, dict):
        return {str(k) if not isinstance(k, str) else k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    return obj


def dumps_json(obj: Any, **kw: Any) -> str:
    """Standard JSON text of ``obj`` (see :func:`json_safe`); never ``Infinity`` or ``NaN``."""
    return json.dumps(json_safe(obj), allow_nan=False, **kw)
