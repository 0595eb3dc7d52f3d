"""The fast subset of every stability case against our tracer, in both precisions.

Known failures are marked xfail(strict=True): when a fix lands the test turns
red until the mark is removed, so the list below is always the truth.
"""

from __future__ import annotations

import json

import pytest

from raycheck.reference.stability import CASES, run_case
from raycheck.reference.stability.planted import float32_inverse, naive_sphere_roots, strict_edges

KNOWN_FAILURES: dict = {}  # (case, precision) -> reason; empty since the cone's apex is solved in float64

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


def test_stable_discriminant_is_what_passes_s01(monkeypatch):
    # The remedy, removed: S01 in float32 must fail without the closest-approach discriminant.
    # It is planted in the numpy reference (the kernels are compiled from the stable form).
    from raycheck.tracer import shapes

    monkeypatch.setenv("RAYCHECK_BACKEND", "numpy")

    assert run_case("S01", precision="float32", fast=True).passed
    monkeypatch.setattr(shapes.Sphere, "_roots", naive_sphere_roots)
    r = run_case("S01", precision="float32", fast=True)
    assert r.passed is False and r.wrong_outside_band > 0, r.line()


def test_condition_scaled_criteria_still_catch_leaks_and_bad_inverses(monkeypatch):
    # S08, S13 and S14 allow each ray an error that grows with its incidence condition number
    # 1/|cos|; steep rays keep the catalogue's tolerances, so the classic defects still fail.
    from raycheck.tracer import engine, shapes

    with monkeypatch.context() as m:
        m.setattr(shapes, "_edge_ok", strict_edges)  # shared edges belong to no triangle: leaks
        for precision in ("float64", "float32"):
            r = run_case("S08", precision=precision, fast=True)
            assert r.passed is False and r.wrong_outside_band > 0, r.line()
    with monkeypatch.context() as m:
        m.setattr(engine.tf, "inverse", float32_inverse)  # object-space rays good to 1e-7 only
        r = run_case("S14", precision="float64", fast=True)
        assert r.passed is False, r.line()


def test_stability_cli_exit_status(tmp_path, capsys, monkeypatch):
    from raycheck.cli import main
    from raycheck.tracer import shapes

    monkeypatch.setenv("RAYCHECK_BACKEND", "numpy")  # the remedy is planted in the numpy reference below
    out = tmp_path / "s.json"
    assert main(["stability", "--cases", "S01,S05", "--precision", "float64", "--fast", "--json", str(out)]) == 0
    rec = json.loads(out.read_text())
    assert {r["case"] for r in rec["cases"]} == {"S01", "S05"}
    assert rec["regimes"], "the JSON record carries the regime sweeps"
    assert main(["stability", "--cases", "S99"]) == 2
    assert "unknown case 'S99'" in capsys.readouterr().err
    # A failing case gives exit status 1: S01 with the textbook discriminant planted.
    monkeypatch.setattr(shapes.Sphere, "_roots", naive_sphere_roots)
    assert main(["stability", "--cases", "S01", "--precision", "float32", "--fast"]) == 1
