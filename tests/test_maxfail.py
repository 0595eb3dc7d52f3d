"""``raycheck suite --maxfail N``: once N scenes have FAILed, no further scene starts (mutation runs need it).

A planted bug (tests/mutants/mutant_tracer.py) fails every small scene it is run on; with ``--maxfail 1``
the run must stop after the first, list the rest as not run and still exit 1 (FAIL), on the inline
executor and on the local pool. An honest tracer with ``--maxfail 1`` runs every scene.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import require_reference

from raycheck.reports.suite import BUILTIN_SUITE

MUTANT = Path(__file__).resolve().parent / "mutants" / "mutant_tracer.py"
SCENES = [str(BUILTIN_SUITE / f"{n}.yaml") for n in ("02_sphere", "04_cube", "05_cylinder")]


def _suite(tmp_path, bug: str, *extra: str):
    out = tmp_path / f"{bug}.json"
    cmd = [sys.executable, "-m", "raycheck", "suite", *SCENES, "-q", "--json", str(out),
           "--tracer", f"{sys.executable} {MUTANT} {bug} {{scene}} -o {{out}}", *extra]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    return p, json.loads(out.read_text()) if out.exists() else None


@pytest.fixture(autouse=True)
def _references():
    require_reference("povray")
    require_reference("mitsuba")


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_maxfail_stops_after_the_first_failure(tmp_path, jobs):
    p, rec = _suite(tmp_path, "pixel_corners", "--maxfail", "1", "-j", jobs)
    assert p.returncode == 1, p.stderr
    failed = [s["name"] for s in rec["scenes"] if s["verdict"] == "FAIL"]
    not_run = rec["summary"]["not_run"]
    assert len(failed) >= 1
    # -j 1 starts nothing after the first failure; a pool of 2 may have started the second already.
    assert len(rec["scenes"]) + len(not_run) == len(SCENES)
    assert len(not_run) >= (2 if jobs == "1" else 1)
    assert "not run (--maxfail reached)" in p.stdout


def test_maxfail_does_not_stop_an_honest_run(tmp_path):
    p, rec = _suite(tmp_path, "none", "--maxfail", "1")
    assert p.returncode == 0, p.stdout + p.stderr
    assert rec["summary"]["not_run"] == [] and len(rec["scenes"]) == len(SCENES)
