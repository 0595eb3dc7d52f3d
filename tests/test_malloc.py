"""Freed tile memory is reused during a render (tracer/_malloc.py), measured by page faults."""

import resource
import sys

import numpy as np
import pytest

from raycheck.tracer._malloc import _mallopt, reuse_freed_memory

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux") or _mallopt() is None,
                                reason="glibc's mallopt only")


def _faults_of_second_allocation(n_bytes: int) -> int:
    a = np.ones(n_bytes // 8)  # touched: faulted in
    del a
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    b = np.ones(n_bytes // 8)
    after = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    del b
    return after - before


def test_a_freed_tile_buffer_is_reused_without_page_faults():
    n = 8 << 20  # 8 MiB: above glibc's default mmap threshold, below the render's
    pages = n // resource.getpagesize()
    outside = _faults_of_second_allocation(n)
    with reuse_freed_memory():
        _faults_of_second_allocation(n)  # the first block now comes from the heap (numpy may back it with huge pages)
        inside = _faults_of_second_allocation(n)
    assert outside > pages // 8, "outside a render, an 8 MiB block is mmap'd afresh and faulted in again"
    assert inside < pages // 20, f"{inside} page faults for a reused 8 MiB block ({pages} pages)"


def test_thresholds_go_back_after_nested_use():
    n = 8 << 20
    with reuse_freed_memory():
        with reuse_freed_memory():
            pass
        _faults_of_second_allocation(n)
        assert _faults_of_second_allocation(n) < (n // resource.getpagesize()) // 20  # still inside the outer one
    assert _faults_of_second_allocation(n) > (n // resource.getpagesize()) // 8


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize()


def test_memory_kept_during_a_render_is_given_back_after():
    blocks = 40  # 40 x 4 MiB: freed inside, kept in the heap, returned on exit
    with reuse_freed_memory():
        arrays = [np.ones(4 << 17) for _ in range(blocks)]
        del arrays
        kept = _rss_bytes()
    after = _rss_bytes()
    assert kept - after > (blocks * 4 << 20) // 2, f"RSS {kept >> 20} MiB inside, {after >> 20} MiB after"
