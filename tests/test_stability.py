"""The fast subset of every stability case against our tracer, in both precisions.

Known failures are marked xfail(strict=True): when a fix lands the test turns
red until the mark is removed, so the list below is always the truth.
"""

from __future__ import annotations

import json

import pytest

from reference.stability import CASES, run_case

KNOWN_FAILURES = {
    ("S13", "float32"): "float32 rays through the cone's apex: 5 of 400 t-lists differ from the oracle",
}

PARAMS = [pytest.param(cid, p, id=f"{cid}-{p}",
                       marks=[pytest.mark.xfail(reason=KNOWN_FAILURES[(cid, p)], strict=True)]
                       if (cid, p) in KNOWN_FAILURES else [])
          for cid in CASES for p in ("float64", "float32")]


@pytest.mark.parametrize("case_id, precision", PARAMS)
def test_case_fast_subset(case_id, precision):
    r = run_case(case_id, precision=precision, fast=True)
    if r.passed is None:
        pytest.skip(r.skipped)
    assert r.nonfinite == 0, r.line()
    assert r.passed, r.line()
    json.dumps(r.to_dict(), allow_nan=False)  # the record is plain, finite JSON


def test_stability_cli_exit_status(tmp_path, capsys):
    from raycheck.cli import main

    out = tmp_path / "s.json"
    assert main(["stability", "--cases", "S01,S05", "--precision", "float64", "--fast", "--json", str(out)]) == 0
    rec = json.loads(out.read_text())
    assert {r["case"] for r in rec["cases"]} == {"S01", "S05"}
    assert rec["regimes"], "the JSON record carries the regime sweeps"
    # A failing case gives exit status 1 (S13 in float32 is a known failure, see KNOWN_FAILURES).
    assert ("S13", "float32") in KNOWN_FAILURES
    assert main(["stability", "--cases", "S13", "--precision", "float32", "--fast"]) == 1
    assert main(["stability", "--cases", "S99"]) == 2
    assert "unknown case 'S99'" in capsys.readouterr().err
