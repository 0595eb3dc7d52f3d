"""``Executor.map(..., after=...)``: a task starts only once its prerequisite has ended, and no sooner
is everything else held back (a dependency per task, not a barrier between two batches).

Three tasks on three workers: A (slow, 1.5 s), B (0.5 s), C (after B). C must start after B ended
(with a free worker, an executor that ignored ``after`` would start it at once), and before A ended:
under a barrier (the multi-tracer run's old shape) it would wait for A. The inline
executor runs them in order. The real local pool and a real Dask LocalCluster on 127.0.0.1 are used.
"""

from __future__ import annotations

import time

import pytest

from raycheck.reports.services.executors import DaskExecutor, InlineExecutor, PoolExecutor


def _timed(task):
    """A task: (name, seconds to sleep) -> (name, start, end) in wall-clock seconds."""
    name, seconds = task
    t0 = time.time()
    time.sleep(seconds)
    return name, t0, time.time()


TASKS = [("A", 1.5), ("B", 0.5), ("C", 0.05)]
AFTER = [None, None, 1]


def _check(out, *, concurrent: bool):
    got = {name: (t0, t1) for name, t0, t1 in out}
    assert [o[0] for o in out] == ["A", "B", "C"]  # results in task order
    assert got["C"][0] >= got["B"][1] - 0.01, got  # C waited for B
    if concurrent:
        assert got["C"][0] < got["A"][1], got  # ...and for nothing else


def test_inline_runs_in_order():
    _check(InlineExecutor().map(_timed, TASKS, keys=list("ABC"), after=AFTER), concurrent=False)


def test_pool_starts_a_task_when_its_prerequisite_ends():
    _check(PoolExecutor(3).map(_timed, TASKS, keys=list("ABC"), after=AFTER), concurrent=True)


def test_dask_holds_a_task_until_its_prerequisite_ends():
    pytest.importorskip("distributed")
    with DaskExecutor("local:3") as ex:
        _check(ex.map(_timed, TASKS, keys=list("ABC"), after=AFTER), concurrent=True)


@pytest.mark.parametrize("after", [[None, 2, None], [0], [None, None, 5], [None, 1, None]])
def test_after_must_name_an_earlier_task(after):
    with pytest.raises(ValueError, match="earlier task"):
        InlineExecutor().map(_timed, TASKS, keys=list("ABC"), after=after)
