"""numba, configured once: the compile cache under raycheck's cache folder.

The kernels are compiled with ``cache=True``. Their cache lives in
``<raycheck cache>/numba`` (the same folder rule as reference.cache:
``$RAYCHECK_CACHE_DIR``, else ``$XDG_CACHE_HOME/raycheck``, else
``~/.cache/raycheck``), in a subfolder named by a hash of the kernels'
sources, unless ``NUMBA_CACHE_DIR`` is set already. Why the hash: numba
checks only the timestamp of the file that holds a cached function, so a
kernel that inlines a changed function of another module (trace -> csgk,
prims) would be loaded stale; tracer/roots.py is hashed too, for the constants the
torus kernel freezes. The first use in a fresh cache compiles
(seconds) and says so in one line on stderr.

Within that folder the kernels are filed by module, not by the folder they are
installed in (:class:`SharedCacheLocator`): numba's own locator names a cache
subfolder after the source file's absolute path, so every install of the same
source (a checkout's venv, a wheel in another venv, a CI runner's fresh
environment) would compile the same kernels again. numba already checks each
source file's content hash (its "source stamp"), and the folder name holds the
hash of every kernel source, so one compile serves every install of one
version on a machine.
"""

from __future__ import annotations

import os
import sys
import threading
from pathlib import Path

__all__ = ["njit", "numba_cache_dir", "announce_compile", "mark_compiled", "KERNEL_OPTIONS", "COMPILE_ESTIMATE_S"]


def _source_hash() -> str:
    import hashlib

    here = Path(__file__).parent
    h = hashlib.sha256()
    for src in sorted([here / "bvh.py", here / "_jit.py", here / "roots.py", *(here / "kernels").glob("*.py")]):
        try:
            h.update(src.read_bytes())
        except OSError:
            pass
    return h.hexdigest()[:16]


SOURCE_HASH = _source_hash()


def numba_cache_dir() -> Path:
    if os.environ.get("NUMBA_CACHE_DIR"):
        return Path(os.environ["NUMBA_CACHE_DIR"])
    if os.environ.get("RAYCHECK_CACHE_DIR"):
        base = Path(os.environ["RAYCHECK_CACHE_DIR"])
    else:
        root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        base = Path(root) / "raycheck"
    return base / "numba" / SOURCE_HASH


# Before numba is imported: it reads NUMBA_CACHE_DIR once.
os.environ.setdefault("NUMBA_CACHE_DIR", str(numba_cache_dir()))

# numba.np.arraymath asks scipy whether np.correlate may use BLAS (its _check_blas imports
# scipy.linalg: 0.3 s of every process that calls a kernel, seconds under load); the kernels use
# no BLAS. numba imports that module lazily, on the first call of any kernel, so import it here
# with scipy.linalg hidden, unless it is loaded already. np.dot would still import scipy.linalg
# on first use (numba.np.linalg.ensure_blas is called again when it is typed).
_hide_linalg = "scipy.linalg" not in sys.modules
if _hide_linalg:
    sys.modules["scipy.linalg"] = None  # type: ignore[assignment]  # "import scipy.linalg" fails
try:
    import numba  # noqa: E402
    import numba.core.caching  # noqa: E402, F401
    import numba.np.arraymath  # noqa: E402, F401
finally:
    if _hide_linalg and sys.modules.get("scipy.linalg", 0) is None:
        del sys.modules["scipy.linalg"]

class SharedCacheLocator(numba.core.caching.UserProvidedCacheLocator):
    """numba's locator for raycheck's own kernels: the cache subfolder named by module, not by path."""

    def __init__(self, py_func, py_file):
        super().__init__(py_func, py_file)
        package = (getattr(py_func, "__module__", "") or "").rpartition(".")[0]
        self._cache_path = os.path.join(numba.config.CACHE_DIR, f"shared-{package}")

    @classmethod
    def from_function(cls, py_func, py_file):
        if not (getattr(py_func, "__module__", "") or "").startswith("raycheck."):
            return None  # anyone else's functions: numba's own locators
        return super().from_function(py_func, py_file)


# numba tries its locators in this list's order (a class attribute that numba has kept for years;
# if a version drops it, kernels are cached per install path again, which is only slower).
_impl = getattr(numba.core.caching, "CacheImpl", None) or getattr(numba.core.caching, "_CacheImpl", None)
_locators = getattr(_impl, "_locator_classes", None)
if isinstance(_locators, list) and SharedCacheLocator not in _locators:
    _locators.insert(0, SharedCacheLocator)

# Kernels: IEEE semantics (a division by zero is inf, as in numpy), no fast-math
# (no reassociation, no FMA contraction): the same operations give the same bits.
KERNEL_OPTIONS = dict(cache=True, nogil=True, error_model="numpy", fastmath=False)


def njit(*args, **kw):
    opts = {**KERNEL_OPTIONS, **kw}
    return numba.njit(*args, **opts)


# What a cold compile of every kernel costs on the 2-core machine the project is measured on
# (benchmarks/RESULTS.md), said before a compile starts so that a first run does not look hung.
COMPILE_ESTIMATE_S = (25, 45)

_announced = threading.Lock()
_done = [False]


def _marker(tag: str = "kernels") -> Path:
    # One marker per version of the kernels' source: numba recompiles when it changes.
    return numba_cache_dir() / f"raycheck-{tag}-{SOURCE_HASH}-numba{numba.__version__}.ok"


def mark_compiled(tag: str = "kernels") -> None:
    """Record that this cache holds the compiled kernels (``raycheck warm`` calls it at its end)."""
    try:
        _marker(tag).parent.mkdir(parents=True, exist_ok=True)
        _marker(tag).touch()
    except OSError:
        pass


def announce_compile(tag: str):
    """Say once per cache (one stderr line, with the time it takes) that the kernels are being compiled."""
    if _done[0]:
        return
    with _announced:
        if _done[0]:
            return
        _done[0] = True
        if _marker(tag).exists():
            return
        lo, hi = COMPILE_ESTIMATE_S
        print(f"raycheck: compiling the numba kernels once into {numba_cache_dir()} (about {lo}-{hi} s on 2 cores; "
              "`raycheck warm` does it ahead of time)", file=sys.stderr, flush=True)
        mark_compiled(tag)
