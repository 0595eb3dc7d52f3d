"""The mutation-testing machinery (benchmarks/mutation/run.py) on a fixed sample of cosmic-ray's mutants.

The full run is a benchmark (benchmarks/mutation/RESULTS.md); CI runs the fixed sample in
``benchmarks/mutation/ci-sample.json``, spread over the target modules, through the same runner and the
same Dask path (mutants found by content, so edits elsewhere in a module do not move
them), and requires every one of them killed: caught by at least two scenes other than the
showcase, on scenes that the honest tracer passes. A change that makes the suite blind to one of them,
or a change of the tracer's source that moves a listed mutant, fails this test.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import missing, require_reference

ROOT = Path(__file__).resolve().parent.parent
RUNNER = ROOT / "benchmarks" / "mutation" / "run.py"
SAMPLE = ROOT / "benchmarks" / "mutation" / "ci-sample.json"

pytestmark = pytest.mark.slow


def test_ci_sample_of_mutants_is_killed(tmp_path):
    require_reference("povray")
    require_reference("mitsuba")
    if not shutil.which("cosmic-ray", path=str(Path(sys.executable).parent)):
        missing("cosmic-ray is not installed (it is in the test extra: make setup)")
    sample = json.loads(SAMPLE.read_text())
    assert len(sample) >= 8 and len({m["module"] for m in sample}) >= 8, "the sample must spread over the modules"
    p = subprocess.run([sys.executable, str(RUNNER), "--sample-file", str(SAMPLE), "--dask", "local:2",
                        "--out", str(tmp_path / "out"), "--work", str(tmp_path / "work")],
                       capture_output=True, text=True, timeout=3000, cwd=tmp_path)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    rec = json.loads((tmp_path / "out" / "results.json").read_text())
    assert len(rec["mutants"]) == len(sample)
    not_killed = {m["id"]: (m["outcome"], m.get("caught")) for m in rec["mutants"] if m["outcome"] != "killed"}
    assert not not_killed, f"mutants the suite no longer kills: {not_killed}"
    for m in rec["mutants"]:
        assert len(m["caught"]) >= 2 and "26_showcase" not in m["caught"]
    assert "| all |" in (tmp_path / "out" / "RESULTS.md").read_text()
