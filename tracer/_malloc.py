"""Memory management around the heavy steps: freed tile memory kept (glibc), the cyclic GC paused.

Why: every tile allocates its hit records, feeler batches and shading
buffers afresh (tens of arrays of up to a few MB each) and frees them at
the end of the tile. glibc serves blocks above its mmap threshold (128 KiB,
raised dynamically up to 32 MiB) with mmap and gives them back with munmap,
so the next tile page-faults the same memory in again: measured on
09_shadow at 512x384, a third of the render time was page faults.

:func:`reuse_freed_memory` raises glibc's mmap and trim thresholds for the
duration of a render, so freed blocks stay in the heap and are reused by
the next tile. The peak is unchanged (tiles bound it). On exit the thresholds
are set back to glibc's documented defaults (128 KiB) and ``malloc_trim(0)``
gives the kept free memory back to the system; glibc's dynamic
adjustment of the mmap threshold stays off afterwards, which is what any
mallopt call does. Elsewhere than glibc (musl, macOS) this does nothing.
"""

from __future__ import annotations

import ctypes
import gc
import threading
from contextlib import contextmanager

__all__ = ["reuse_freed_memory", "gc_paused"]

# mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_DEFAULT = 128 * 1024  # both defaults (mallopt(3))
# During a render: blocks up to 32 MiB (the largest mmap threshold glibc accepts on 64-bit)
# come from the heap, and up to 1 GiB of free heap top is kept rather than trimmed.
_RENDER_MMAP = 32 * 1024 * 1024
_RENDER_TRIM = 1 << 30

_lock = threading.Lock()
_depth = [0]
_libc: list = []  # [malloc_trim, the libc handle], filled on first use


def _mallopt():
    if not _libc:
        fn, libc = None, None
        try:
            # The C library this process already runs on (as tracer.procs does): find_library
            # would start ldconfig, a child process in the middle of a render.
            libc = ctypes.CDLL(None)
            if hasattr(libc, "mallopt") and hasattr(libc, "malloc_trim") and hasattr(libc, "gnu_get_libc_version"):
                fn = libc.mallopt
                fn.argtypes = [ctypes.c_int, ctypes.c_int]
                fn.restype = ctypes.c_int
                libc.malloc_trim.argtypes = [ctypes.c_size_t]
                libc.malloc_trim.restype = ctypes.c_int
        except OSError:
            fn = None
        _libc.extend([fn, libc])
    return _libc[0]


def _libc_handle():
    _mallopt()
    return _libc[1]


def _set(mmap_threshold: int, trim_threshold: int, *, trim: bool = False) -> None:
    fn = _mallopt()
    if fn is not None:
        fn(_M_MMAP_THRESHOLD, mmap_threshold)
        fn(_M_TRIM_THRESHOLD, trim_threshold)
        if trim:
            _libc_handle().malloc_trim(0)


@contextmanager
def reuse_freed_memory():
    """While inside: freed large blocks stay in the heap (nested and thread-safe)."""
    with _lock:
        _depth[0] += 1
        if _depth[0] == 1:
            _set(_RENDER_MMAP, _RENDER_TRIM)
    try:
        yield
    finally:
        with _lock:
            _depth[0] -= 1
            if _depth[0] == 0:
                _set(_DEFAULT, _DEFAULT, trim=True)


@contextmanager
def gc_paused():
    """No cyclic garbage collection inside (loading and building big scenes).

    A 10^4-object scene makes about 10^6 small objects, none of them garbage; the
    collector would scan the growing heap again and again (measured: a 10^4-sphere
    file loads in 0.87 s without it, 1.5-1.7 s with it, and its engine builds 0.1 s
    faster). Cycles made meanwhile are collected after.
    """
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()
