"""The persistent Mitsuba worker (reference.mitsuba._Server): kept between calls, the same answers as a
one-shot worker, and replaced when it crashes, hangs past a timeout or is asked for something it
cannot do -- never leaving a call without an answer or a clear ReferenceFailed.
"""

from __future__ import annotations

import os
import signal
import threading

import numpy as np
import pytest
from conftest import require_reference

from raycheck.reports.suite import BUILTIN_SUITE
from raycheck.tracer import load_scene
from raycheck.tracer.errors import ReferenceFailed

SCENE = BUILTIN_SUITE / "02_sphere.yaml"


@pytest.fixture
def M(monkeypatch):
    mod = require_reference("mitsuba")
    monkeypatch.delenv("RAYCHECK_MITSUBA_WORKER", raising=False)
    mod._close_servers()
    yield mod
    mod._close_servers()


def _pids(M) -> list[int]:
    return [s.proc.pid for s in M._SERVERS.values()]


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ", 1)[1][0] != "Z"
    except OSError:
        return False


def test_kept_between_calls_and_the_same_answers_as_a_one_shot_worker(M, monkeypatch):
    scene = load_scene(SCENE)
    first = M.render_aov(scene, no_cache=True)
    pids = _pids(M)
    second = M.render_aov(scene, no_cache=True)
    assert len(pids) == 1 and _pids(M) == pids and _alive(pids[0])  # one worker, served both
    monkeypatch.setenv("RAYCHECK_MITSUBA_WORKER", "fresh")
    fresh = M.render_aov(scene, no_cache=True)
    for k in first:
        assert np.array_equal(first[k], second[k], equal_nan=True), k
        assert np.array_equal(first[k], fresh[k], equal_nan=True), k


def test_a_worker_started_from_a_thread_outlives_the_thread(M):
    # The parent-death signal fires when the starting *thread* exits: the worker must not die with
    # the reference thread of one scene.
    scene = load_scene(SCENE)
    t = threading.Thread(target=M.render_aov, args=(scene,), kwargs={"no_cache": True})
    t.start()
    t.join()
    (pid,) = _pids(M)
    assert _alive(pid)
    M.render_aov(scene, no_cache=True)
    assert _pids(M) == [pid]


def test_a_killed_worker_is_replaced_at_the_next_call(M):
    scene = load_scene(SCENE)
    M.render_aov(scene, no_cache=True)
    (pid,) = _pids(M)
    os.killpg(pid, signal.SIGKILL)
    out = M.render_aov(scene, no_cache=True)  # answered: by a one-shot worker if it met the dead one
    assert "Z" in out
    M.render_aov(scene, no_cache=True)
    assert _pids(M) != [pid] and len(_pids(M)) == 1 and _alive(_pids(M)[0])


def test_an_operation_that_raises_is_one_reference_failure_and_the_worker_stays(M):
    scene = load_scene(SCENE)
    M.render_aov(scene, no_cache=True)
    (pid,) = _pids(M)
    with pytest.raises(ReferenceFailed, match=r"Mitsuba worker \(no_such_op, \w+\) raised an exception: KeyError"):
        M._run_worker("no_such_op", M.export(scene), M.select_variant()[0], timeout=60)
    assert _pids(M) == [pid] and _alive(pid)
    M.render_aov(scene, no_cache=True)


def test_a_call_past_its_timeout_kills_the_worker(M):
    scene = load_scene(SCENE)
    M.render_aov(scene, no_cache=True)
    (pid,) = _pids(M)
    with pytest.raises(ReferenceFailed, match="timed out after"):
        M.render_direct(scene, spp=64, timeout=0.001, no_cache=True)
    assert not _alive(pid)
    M.render_aov(scene, no_cache=True)
    assert _pids(M) != [pid]
