"""Freed tile memory is reused during a render and given back after it (tracer/_malloc.py).

Measured by the process's resident size and page faults: what a render's tiles free
stays in the heap (no munmap, so the next tile does not fault it in again), and the
context's exit gives it back. Transparent huge pages change how many faults a fresh
mapping costs, so no test relies on the fault count of memory outside the context.
"""

import resource
import sys

import numpy as np
import pytest

from raycheck.tracer._malloc import _mallopt, reuse_freed_memory

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux") or _mallopt() is None,
                                reason="glibc's mallopt only")

BLOCKS, BLOCK = 40, 4 << 20  # 40 x 4 MiB, each above glibc's default mmap threshold


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize()


def _tiles():
    return [np.ones(BLOCK // 8) for _ in range(BLOCKS)]  # touched: resident


def test_freed_tile_memory_stays_in_the_heap_and_is_reused():
    base = _rss_bytes()
    with reuse_freed_memory():
        arrays = _tiles()
        del arrays
        kept = _rss_bytes()
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        arrays = _tiles()  # the next "tile": the same memory again
        faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before
        del arrays
    assert kept - base > BLOCKS * BLOCK // 2, f"freed blocks were unmapped: RSS {kept >> 20} MiB vs {base >> 20}"
    assert faults < BLOCKS * BLOCK // resource.getpagesize() // 20, f"{faults} page faults for reused memory"


def test_memory_kept_during_a_render_is_given_back_after():
    with reuse_freed_memory():
        arrays = _tiles()
        del arrays
        kept = _rss_bytes()
    after = _rss_bytes()
    assert kept - after > BLOCKS * BLOCK // 2, f"RSS {kept >> 20} MiB inside, {after >> 20} MiB after"


def test_nested_use_keeps_memory_until_the_outer_exit():
    with reuse_freed_memory():
        with reuse_freed_memory():
            arrays = _tiles()
            del arrays
        inner_exit = _rss_bytes()
    outer_exit = _rss_bytes()
    assert inner_exit - outer_exit > BLOCKS * BLOCK // 2
