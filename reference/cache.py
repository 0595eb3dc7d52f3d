"""A disk cache for reference results.

Entries are keyed by a hash of everything that determines the result: the
exported scene text, the options and the installed renderer's version (POV-Ray's
``--version``; Mitsuba's and Dr.Jit's package versions, the variant and the
libLLVM it runs on). Each entry is one ``.npz`` file written atomically (a
temporary file in the same folder, renamed), so concurrent runs and
interrupted runs never leave a broken entry under an entry's name.

Every entry carries metadata (the array ``__raycheck_meta__``, JSON): the
format version, a SHA-256 over its arrays, what it is (``kind``), the
renderer's version and when it was made. On read the checksum is verified; a
damaged entry (truncated, a flipped byte, not a regular file) is treated as
missing: it is recomputed and replaced, and a warning says so once.

The location follows the platform convention: ``$RAYCHECK_CACHE_DIR``, else
``$XDG_CACHE_HOME/raycheck``, else ``~/.cache/raycheck``.

Size cap: ``$RAYCHECK_CACHE_MAX_SIZE`` (e.g. ``500M``, ``2G``; ``0`` or
``none`` for no cap), default :data:`DEFAULT_MAX_SIZE`. After each write the
least recently used entries (by modification time, which a cache hit
refreshes) are removed until the cache is at most 90 % of the cap. ``raycheck
cache info|clear|prune [--max-size SIZE]`` manages it by hand.
"""

from __future__ import annotations

import collections
import contextlib
import hashlib
import json
import os
import re
import stat
import sys
import tempfile
import threading
import time
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from raycheck.tracer.errors import UsageError

__all__ = ["cache_dir", "cache_key", "cached", "CacheInfo", "info", "clear", "prune", "parse_size",
           "max_size", "DEFAULT_MAX_SIZE", "FORMAT"]

#: Entry format: 2 = with ``__raycheck_meta__`` (checksum). Part of every key.
FORMAT = 2
#: Default size cap (bytes) when ``$RAYCHECK_CACHE_MAX_SIZE`` is not set.
DEFAULT_MAX_SIZE = 2 * 1024 ** 3
META = "__raycheck_meta__"
_SUFFIX = ".npz"
_warned: set[str] = set()
#: How often this process computed each key (a miss or ``no_cache``): references shared by several
#: tracers in one run must be computed once (tests/test_multi_tracer.py reads it).
COMPUTED: collections.Counter = collections.Counter()
_refresh = [False]
_fresh: set[str] = set()
_LOCKS: dict[str, threading.Lock] = {}
_LOCKS_GUARD = threading.Lock()


@contextlib.contextmanager
def refreshing():
    """Within: ``no_cache=True`` still writes what it computed (a multi-tracer run's reference tasks
    recompute under ``--no-cache`` once, and the tracers' tasks then read that)."""
    old, _refresh[0] = _refresh[0], True
    try:
        yield
    finally:
        _refresh[0] = old
        if not old:
            _fresh.clear()


def cache_dir() -> Path:
    """The cache folder (created on first write)."""
    if os.environ.get("RAYCHECK_CACHE_DIR"):
        return Path(os.environ["RAYCHECK_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "raycheck"


def cache_key(**parts) -> str:
    """A stable hex key from keyword parts (strings, numbers, lists, dicts) and the entry format."""
    blob = json.dumps({**parts, "__format__": FORMAT}, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:40]


# ---- Sizes ---------------------------------------------------------------------------

_UNITS = {"": 1, "B": 1, "K": 1024, "M": 1024 ** 2, "G": 1024 ** 3, "T": 1024 ** 4}


def parse_size(text: str) -> int | None:
    """``"500M"`` -> bytes (K, M, G, T are powers of 1024; an optional ``B``/``iB``); ``0``/``none`` -> None."""
    t = str(text).strip().upper()
    if t in ("0", "NONE", "OFF", "UNLIMITED"):
        return None
    m = re.fullmatch(r"(\d+(?:\.\d+)?)\s*([KMGT]?)(I?B)?", t)
    if not m or (m.group(3) and not m.group(2) and m.group(3) != "B"):
        raise UsageError(f"cache size {text!r}: expected a number with an optional unit K, M, G or T "
                         "(e.g. 500M or 2G), or 0 / none for no cap")
    return int(float(m.group(1)) * _UNITS[m.group(2)])


def max_size() -> int | None:
    """The cap in bytes from ``$RAYCHECK_CACHE_MAX_SIZE`` (default DEFAULT_MAX_SIZE); None = no cap."""
    env = os.environ.get("RAYCHECK_CACHE_MAX_SIZE")
    if env is None or not env.strip():
        return DEFAULT_MAX_SIZE
    try:
        return parse_size(env)
    except UsageError as e:
        raise UsageError(f"RAYCHECK_CACHE_MAX_SIZE: {e}") from None


def _fmt_size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} GiB"


# ---- Entries -------------------------------------------------------------------------


def _checksum(arrays: dict) -> str:
    h = hashlib.sha256()
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(k.encode() + b"\0" + str(a.dtype).encode() + b"\0" + str(a.shape).encode() + b"\0")
        h.update(a.tobytes())
    return h.hexdigest()


class _Damaged(Exception):
    pass


def _read(path: Path) -> dict | None:
    """The entry's arrays, None if there is none; raises _Damaged(reason) if it is damaged."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    except OSError as e:
        raise _Damaged(str(e)) from None
    if not stat.S_ISREG(st.st_mode):
        raise _Damaged("not a regular file")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError:
        return None  # removed by a concurrent prune or clear
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as e:
        raise _Damaged(f"{type(e).__name__}: {' '.join(str(e).split())[:120]}") from None
    meta_arr = arrays.pop(META, None)
    if meta_arr is None:
        raise _Damaged("no metadata (written by an older raycheck)")
    try:
        meta = json.loads(str(meta_arr))
    except ValueError:
        raise _Damaged("unreadable metadata") from None
    if meta.get("format") != FORMAT:
        raise _Damaged(f"format {meta.get('format')!r}, expected {FORMAT}")
    if meta.get("sha256") != _checksum(arrays):
        raise _Damaged("checksum mismatch")
    return arrays


def _write(path: Path, result: dict, meta: dict) -> None:
    arrays = {k: np.asarray(v) for k, v in result.items()}
    if META in arrays:
        raise ValueError(f"{META} is reserved")
    full = {"format": FORMAT, "sha256": _checksum(arrays), "created": time.time(), **meta}
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=_SUFFIX, dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            # numpy's stub reads a ** mapping as possibly holding its bool keyword allow_pickle.
            np.savez(f, **arrays, **{META: np.array(json.dumps(full, sort_keys=True, default=str))})  # type: ignore[arg-type]
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _warn_once(key: str, message: str) -> None:
    if key in _warned:
        return
    _warned.add(key)
    print(f"raycheck: {message}", file=sys.stderr, flush=True)


def cached(key: str, compute: Callable[[], dict], *, no_cache: bool = False,
           meta: dict | None = None) -> tuple[dict, bool]:
    """Return ``compute()``'s dict of arrays/scalars, from the cache where possible.

    Parameters
    ----------
    key : str
        From :func:`cache_key`.
    compute : callable
        Returns a dict of arrays and scalars (names must not be ``__raycheck_meta__``).
    no_cache : bool
        Compute and neither read nor write the cache.
    meta : dict, optional
        Stored with the entry (``kind``, ``renderer``, ``version``: shown by ``raycheck cache info``).

    Returns
    -------
    result : dict
        The arrays (and 0-d scalars) computed or loaded.
    hit : bool
        True when the result came from the cache.
    """
    # One computation per key at a time in this process: a scene's references run in threads, and two
    # of its runs may ask for the same entry (the lights-on render of a one-light scene is its shaded
    # render); the second waits and then reads what the first wrote.
    with _key_lock(key):
        return _cached(key, compute, no_cache=no_cache, meta=meta)


def _key_lock(key: str) -> threading.Lock:
    with _LOCKS_GUARD:
        return _LOCKS.setdefault(key, threading.Lock())


def _cached(key: str, compute: Callable[[], dict], *, no_cache: bool, meta: dict | None) -> tuple[dict, bool]:
    path = cache_dir() / f"{key}{_SUFFIX}"
    if not no_cache or key in _fresh:  # _fresh: computed in this refresh already
        try:
            arrays = _read(path)
        except _Damaged as e:
            arrays = None
            _warn_once(key, f"cache entry {path} is damaged ({e}); recomputing and replacing it")
        if arrays is not None:
            try:
                os.utime(path)  # least-recently-used order for pruning
            except OSError:
                pass
            return arrays, True
    result = compute()
    COMPUTED[key] += 1
    if not no_cache or _refresh[0]:
        _write(path, result, dict(meta or {}))
        if _refresh[0]:
            _fresh.add(key)
        cap = max_size()
        if cap is not None:
            prune(int(cap * 0.9), only_if_above=cap)
    return result, False


# ---- Administration (``raycheck cache``) ---------------------------------------------


@dataclass
class CacheInfo:
    """What :func:`info` reports."""

    location: str
    entries: int = 0
    bytes: int = 0
    temporary_files: int = 0
    damaged: int = 0
    older_format: int = 0
    max_size: int | None = None
    by_kind: dict = field(default_factory=dict)  # "kind (renderer version)" -> [entries, bytes]
    oldest_use: float | None = None
    newest_use: float | None = None

    def as_dict(self) -> dict:
        return dict(vars(self))

    def text(self) -> str:
        cap = "no cap" if self.max_size is None else f"cap {_fmt_size(self.max_size)}"
        lines = [f"location: {self.location}",
                 f"entries:  {self.entries} ({_fmt_size(self.bytes)}; {cap})"]
        if self.damaged:
            lines.append(f"damaged:  {self.damaged} (recomputed on next use; `raycheck cache prune` removes them)")
        if self.older_format:
            lines.append(f"older format: {self.older_format} (never used again; `raycheck cache prune` removes them)")
        if self.temporary_files:
            lines.append(f"temporary files: {self.temporary_files} (from interrupted writes)")
        for k, (n, b) in sorted(self.by_kind.items()):
            lines.append(f"  {k}: {n} entries, {_fmt_size(b)}")
        return "\n".join(lines)


def _entries(root: Path) -> list[tuple[Path, os.stat_result]]:
    out: list[tuple[Path, os.stat_result]] = []
    try:
        it = list(os.scandir(root))
    except FileNotFoundError:
        return out
    for e in it:
        if e.name.endswith(_SUFFIX) and not e.name.startswith(".") and re.fullmatch(r"[0-9a-f]{40}\.npz", e.name):
            try:
                out.append((Path(e.path), e.stat(follow_symlinks=False)))
            except OSError:
                pass
    return out


def _temporaries(root: Path, older_than: float = 3600.0) -> list[Path]:
    now = time.time()
    out = []
    try:
        for e in os.scandir(root):
            if e.name.startswith(".tmp-") and e.name.endswith(_SUFFIX):
                try:
                    if now - e.stat(follow_symlinks=False).st_mtime > older_than:
                        out.append(Path(e.path))
                except OSError:
                    pass
    except FileNotFoundError:
        pass
    return out


def _meta_of(path: Path) -> dict | None:
    """The entry's metadata; {} for an entry of an older format; None if it cannot be read."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if META not in z.files:
                return {}
            return json.loads(str(z[META]))
    except Exception:
        return None


def info() -> CacheInfo:
    """Location, entries, size and a breakdown by kind and renderer version."""
    root = cache_dir()
    ci = CacheInfo(location=str(root), max_size=max_size())
    for path, st in _entries(root):
        ci.entries += 1
        ci.bytes += st.st_size
        ci.oldest_use = st.st_mtime if ci.oldest_use is None else min(ci.oldest_use, st.st_mtime)
        ci.newest_use = st.st_mtime if ci.newest_use is None else max(ci.newest_use, st.st_mtime)
        meta = _meta_of(path)
        if meta is None:
            ci.damaged += 1
            label = "damaged"
        elif not meta:
            ci.older_format += 1
            label = "older format"
        else:
            label = str(meta.get("kind", "unknown"))
            if meta.get("version"):
                label += f" ({meta['version']})"
        n, b = ci.by_kind.get(label, (0, 0))
        ci.by_kind[label] = [n + 1, b + st.st_size]
    ci.temporary_files = len(_temporaries(root, older_than=0.0))
    return ci


def clear() -> tuple[int, int]:
    """Remove every entry (and left-over temporary files, remembered probes); returns (files removed, bytes freed)."""
    root = cache_dir()
    n = freed = 0
    # Entries, left-over temporaries and remembered Mitsuba probes (reference.mitsuba.select_variant).
    probes = [(p, None) for p in root.glob("mitsuba-probe-*.json")] if root.is_dir() else []
    for path, st in _entries(root) + [(p, None) for p in _temporaries(root, older_than=0.0)] + probes:
        try:
            size = st.st_size if st is not None else path.stat().st_size
            path.unlink()
            n += 1
            freed += size
        except OSError:
            pass
    return n, freed


def prune(max_bytes: int, *, only_if_above: int | None = None, damaged: bool = True) -> tuple[int, int]:
    """Remove least recently used entries until the cache holds at most ``max_bytes``.

    Damaged entries and entries of an older format (``damaged``; checked
    in a manual prune, not in the one after each write) and temporary files
    older than an hour are removed first. With ``only_if_above``, nothing happens unless the
    cache is larger than that (the check after each write).

    Returns
    -------
    (entries removed, bytes freed)
    """
    root = cache_dir()
    entries = _entries(root)
    total = sum(st.st_size for _, st in entries)
    if only_if_above is not None and total <= only_if_above:
        return 0, 0
    n = freed = 0
    for p in _temporaries(root):
        try:
            size = p.stat().st_size
            p.unlink()
            n += 1
            freed += size
        except OSError:
            pass
    keep = []
    for path, st in entries:
        if damaged and only_if_above is None:
            try:
                _read(path)
            except _Damaged:
                try:
                    path.unlink()
                    n += 1
                    freed += st.st_size
                    total -= st.st_size
                except OSError:
                    pass
                continue
        keep.append((path, st))
    keep.sort(key=lambda e: e[1].st_mtime)  # oldest use first
    for path, st in keep:
        if total <= max_bytes:
            break
        try:
            path.unlink()
            n += 1
            freed += st.st_size
            total -= st.st_size
        except FileNotFoundError:
            total -= st.st_size
        except OSError:
            pass
    return n, freed
