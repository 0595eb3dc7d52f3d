"""The fast subset of every stability case against our tracer, in both precisions.

Known failures are marked xfail(strict=True): when a fix lands the test turns
red until the mark is removed, so the list below is always the truth.
"""

from __future__ import annotations

import json

import pytest

from raycheck.reference.stability import CASES, run_case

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


def _naive_sphere(self, o, d):
    import numpy as np

    from raycheck.tracer import shapes

    a = np.einsum("ij,ij->i", d, d)
    b = np.einsum("ij,ij->i", o, d)
    c = np.einsum("ij,ij->i", o, o) - 1.0
    return shapes._roots_from_disc(a, b, c, b * b - a * c)  # the textbook discriminant


def test_stable_discriminant_is_what_passes_s01(monkeypatch):
    # The remedy, removed: S01 in float32 must fail without the closest-approach discriminant.
    # It is planted in the numpy reference (the kernels are compiled from the stable form).
    from raycheck.tracer import shapes

    monkeypatch.setenv("RAYCHECK_BACKEND", "numpy")

    assert run_case("S01", precision="float32", fast=True).passed
    monkeypatch.setattr(shapes.Sphere, "_roots", _naive_sphere)
    r = run_case("S01", precision="float32", fast=True)
    assert r.passed is False and r.wrong_outside_band > 0, r.line()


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
    monkeypatch.setattr(shapes.Sphere, "_roots", _naive_sphere)
    assert main(["stability", "--cases", "S01", "--precision", "float32", "--fast"]) == 1
