"""Baselines, regressions, bless and history.

The end-to-end test plants a defect that every gate lets through (0.05 % of
the hit pixels speckled in R, G and B: under the shading gate's 0.1 %
outlier allowance) and shows that ``--fail-on-regression`` against a
baseline from an honest run catches it, naming the scene and the metric in
the terminal, the JSON, the JUnit and the report.
"""

from __future__ import annotations

import json
import re
import sqlite3
import sys
import textwrap
import xml.etree.ElementTree as ET

import pytest
import yaml
from conftest import require_reference

from raycheck.cli import main
from raycheck.reports.services import baseline as B
from raycheck.reports.services import history as H
from raycheck.reports.suite import BUILTIN_SUITE
from raycheck.reports.writers.formats import junit_xml, markdown_summary
from raycheck.tracer.errors import UsageError

# ---- pure functions on the results model ---------------------------------------------------


def _results(values: dict, *, povray="3.7.0.10", status="pass", raycheck="0.1.0") -> dict:
    """A results record: {scene: {gate[ref]: value}} (gate status from the value's sign: <0 fails)."""
    scenes = []
    for name, gates in values.items():
        gs = []
        for key, v in gates.items():
            g, ref = key[:-1].split("[")
            gs.append({"name": g, "reference": ref, "status": "skip" if v is None else "pass", "value": v,
                       "threshold": 1.0})
        scenes.append({"name": name, "status": status, "gates": gs})
    return {"raycheck_version": raycheck, "provenance": {"povray": {"version": povray}, "mitsuba": None,
                                                         "settings": {"tracer": "t"}},
            "summary": {"scenes": len(scenes), "passed": len(scenes), "failed": 0, "skipped": 0,
                        "gates": {"pass": sum(len(s["gates"]) for s in scenes)}, "exit_status": 0},
            "scenes": scenes}


H0 = {"a": "1" * 64, "b": "2" * 64}


def test_a_metric_regresses_past_the_factor_and_the_floor_only():
    floor = B.floor_for("shading", "povray")
    base = B.make_baseline(_results({"a": {"shading[povray]": 4 * floor, "positions[povray]": 1e-14},
                                     "b": {"shading[povray]": 0.0, "hits[povray]": 0.0}}), H0)
    # x2.5 of a value above the floor regresses; x1.5 does not; 1e-14 -> 5e-14 is under its floor;
    # from 0 to half the floor is noise, from 0 to three floors is not.
    run = _results({"a": {"shading[povray]": 10 * floor, "positions[povray]": 5e-14},
                    "b": {"shading[povray]": 3 * floor, "hits[povray]": 0.5 * B.floor_for("hits", "povray")}})
    comp = B.compare(run, base, H0)
    assert sorted((r.scene, r.key) for r in comp.regressions) == [("a", "shading[povray]"), ("b", "shading[povray]")]
    assert comp.compared == 4
    run2 = _results({"a": {"shading[povray]": 6 * floor, "positions[povray]": 1e-14},
                     "b": {"shading[povray]": 0.0, "hits[povray]": 0.0}})
    assert B.compare(run2, base, H0).regressions == []
    assert [r.key for r in B.compare(run2, base, H0, factor=1.2).regressions] == ["shading[povray]"]


def test_mismatched_provenance_is_reported_not_compared():
    base = B.make_baseline(_results({"a": {"shading[povray]": 0.0}, "b": {"shading[povray]": 0.0}}), H0)
    worse = {"a": {"shading[povray]": 0.5}, "b": {"shading[povray]": 0.5}}
    comp = B.compare(_results(worse, povray="3.8.0"), base, H0)
    assert comp.regressions == [] and comp.compared == 0
    assert any("povray 3.7.0.10 (baseline) != 3.8.0 (run)" in p for p in comp.provenance)
    # A changed scene file: that scene is not compared, the other is.
    comp = B.compare(_results(worse), base, {"a": "9" * 64, "b": H0["b"]})
    assert [r.scene for r in comp.regressions] == ["b"]
    assert any(n.startswith("a: the scene file changed") for n in comp.not_compared)
    # A new raycheck version is reported, and still compared (raycheck is what is under test).
    comp = B.compare(_results(worse, raycheck="0.2.0"), base, H0)
    assert len(comp.regressions) == 2 and any("raycheck 0.1.0" in p for p in comp.provenance)


def _model(value):
    """A pipeline SuiteResult of one passing scene 'a' whose shading[povray] gate has ``value``."""
    from raycheck.reports.gates import GateResult
    from raycheck.reports.pipeline.model import SceneResult, SuiteResult
    from raycheck.reports.pipeline.verdict import decide

    gate = GateResult("shading", "povray", "pass", "fraction of pixels over the tolerance", value, 1e-3)
    return SuiteResult(scenes=[decide(SceneResult(name="a", file="a.yaml", gates=[gate]))])


def test_marked_regressions_fail_the_run_in_every_output():
    base = B.make_baseline(_model(0.0).as_dict(), H0)
    run = _model(5e-4)
    comp = B.compare(run.as_dict(), base, H0)
    rec = B.apply_regressions(run, comp, fail=False)
    assert rec["summary"]["exit_status"] == 0 and rec["scenes"][0]["regressions"][0]["key"] == "shading[povray]"
    rec = B.apply_regressions(run, comp, fail=True)
    assert rec["summary"]["exit_status"] == 1 and rec["scenes"][0]["verdict"] == "FAIL"
    assert any("regression:shading[povray]" in r for r in rec["scenes"][0]["reasons"])
    failures = [c for c in junit_xml(rec).getroot().iter("testcase") if c.find("failure") is not None]
    assert [c.get("name") for c in failures] == ["regression:shading[povray]"]
    assert "regression:shading" in markdown_summary(rec)


def test_bless_accepts_only_the_named_scenes_and_refuses_failures():
    base = B.make_baseline(_results({"a": {"shading[povray]": 0.0}, "b": {"shading[povray]": 0.0}}), H0)
    run = _results({"a": {"shading[povray]": 0.2}, "b": {"shading[povray]": 0.3}})
    new, changes = B.bless(base, run, H0, filter="a")
    assert new["scenes"]["a"]["gates"]["shading[povray]"]["value"] == 0.2
    assert new["scenes"]["b"] == base["scenes"]["b"]
    assert changes == ["a: shading[povray] 0 -> 0.2"]
    failing = _results({"a": {"shading[povray]": 0.2}}, status="fail")
    with pytest.raises(UsageError, match="refusing while a"):
        B.bless(base, failing, H0, filter="a")
    new, changes = B.bless(base, failing, H0, filter="a", force=True)
    assert new["scenes"]["a"]["status"] == "fail"
    with pytest.raises(UsageError, match="no scene"):
        B.bless(base, run, H0, filter="zzz")


def test_history_appends_runs_and_draws_sparklines(tmp_path):
    for v in (0.0, 1e-4, 3e-4):
        H.append(tmp_path, _results({"a": {"shading[povray]": v, "positions[povray]": None}}))
    with sqlite3.connect(tmp_path / H.DB_NAME) as con:
        assert con.execute("SELECT COUNT(*) FROM runs").fetchone()[0] == 3
    hist = H.series(tmp_path, last=2)
    assert [p[2] for p in hist["a"]["shading[povray]"]] == [1e-4, 3e-4]
    section = H.history_section(hist, runs=2)
    assert section.count("<svg") == 1 and "polyline" in section and "positions" not in section
    ET.fromstring(H.sparkline_svg([1.0, None, 2.0], title="x"))  # well-formed SVG
    page = tmp_path / "index.html"
    page.write_text("<html><body><h1>r</h1></body></html>")
    assert H.add_to_report(page, section) and H.add_to_report(page, section)
    assert page.read_text().count('id="history"') == 1


# ---- the planted regression, end to end ---------------------------------------------------

_SPECKLE = textwrap.dedent("""
    # raycheck's renderer, then 0.05 % of the hit pixels (interior ones) speckled in R, G and B.
    import math, subprocess, sys
    import numpy as np
    from raycheck.tracer.imageio import read_exr, write_image
    scene, out = sys.argv[1:3]
    rc = subprocess.call([sys.executable, "-m", "raycheck", "render", scene, "-o", out, "-q"])
    if rc:
        sys.exit(rc)
    f = read_exr(out)
    ids = np.asarray(f["id"])
    pad = np.pad(ids, 1, constant_values=-1)
    same = np.ones(ids.shape, bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            same &= pad[1 + dy:1 + dy + ids.shape[0], 1 + dx:1 + dx + ids.shape[1]] == ids
    inner = np.flatnonzero((ids >= 0) & same)
    n = math.ceil(0.0005 * int((ids >= 0).sum()))
    pick = np.random.default_rng(7).choice(inner, size=n, replace=False)
    for c in "RGB":
        a = np.asarray(f[c], np.float32).copy()
        a.flat[pick] = 1.0 - np.clip(a.flat[pick], 0, 1)
        f[c] = a
    write_image(out, f)
""")


def test_a_planted_regression_under_the_thresholds_fails_only_against_the_baseline(tmp_path, capsys):
    require_reference("povray")
    doc = yaml.safe_load((BUILTIN_SUITE / "09_shadow.yaml").read_text())
    doc.setdefault("suite", {})["references"] = ["povray"]
    doc["suite"].pop("error_vs_time", None)
    scene = tmp_path / "09_shadow.yaml"
    scene.write_text(yaml.safe_dump(doc))
    honest = f"{sys.executable} -m raycheck render {{scene}} -o {{out}} -q"
    (tmp_path / "speckle.py").write_text(_SPECKLE)
    planted = f"{sys.executable} {tmp_path / 'speckle.py'} {{scene}} {{out}}"
    base = tmp_path / "base.json"

    hist = tmp_path / "history"
    assert main(["suite", str(scene), "-q", "--tracer", honest, "--save-baseline", str(base),
                 "--history", str(hist)]) == 0
    assert json.loads(base.read_text())["scenes"]["09_shadow"]["provenance"]["povray"]
    capsys.readouterr()

    # The planted defect passes every gate ...
    assert main(["suite", str(scene), "-q", "--tracer", planted, "--json", str(tmp_path / "p.json")]) == 0
    gates = json.loads((tmp_path / "p.json").read_text())["scenes"][0]["gates"]
    shading = next(g for g in gates if g["name"] == "shading")
    assert shading["status"] == "pass" and shading["value"] > 0  # counted, and under the allowance

    # ... and fails against the honest baseline, named per scene and metric everywhere.
    capsys.readouterr()
    out = tmp_path / "out"
    status = main(["suite", str(scene), "-q", "--tracer", planted, "--baseline", str(base), "--fail-on-regression",
                   "--json", str(out / "r.json"), "--junit", str(out / "j.xml"), "--report", str(out / "report"),
                   "--history", str(hist)])
    assert status == 1
    term = capsys.readouterr().out
    assert "REGRESSION 09_shadow: shading[povray] regressed" in term
    assert "FAIL 09_shadow: regression:shading[povray]" in term, term
    rec = json.loads((out / "r.json").read_text())
    assert [r["key"] for r in rec["baseline"]["regressions"]] == ["shading[povray]"]
    assert rec["scenes"][0]["regressions"][0]["scene"] == "09_shadow"
    junit = [c.get("name") for c in ET.parse(out / "j.xml").getroot().iter("testcase") if c.find("failure") is not None]
    assert junit == ["regression:shading[povray]"]
    page = (out / "report" / "index.html").read_text()
    assert "regression:shading" in page
    # The report's history section: the honest run and this one, a sparkline per key metric.
    assert page.count('<section id="history">') == 1 and "09_shadow shading[povray]: 0, 0.000622" in page
    assert main(["history", str(hist), "-k", "09_shadow"]) == 0
    assert re.search(r"09_shadow +shading\[povray\] +0 0\.000622", capsys.readouterr().out)

    # Without --fail-on-regression the regression is reported and the run passes.
    assert main(["suite", str(scene), "-q", "--tracer", planted, "--baseline", str(base)]) == 0
    assert "regression (not failing the run) 09_shadow: shading[povray]" in capsys.readouterr().out

    # bless accepts the planted values (it is not FAIL without --fail-on-regression) and says what changed.
    assert main(["bless", "--baseline", str(base), "--results", str(tmp_path / "p.json")]) == 0
    assert "blessed 09_shadow: shading[povray] 0 ->" in capsys.readouterr().out
    assert main(["suite", str(scene), "-q", "--tracer", planted, "--baseline", str(base),
                 "--fail-on-regression"]) == 0
    # bless can also run the named scenes itself; a filter that names none is bad usage.
    fresh = tmp_path / "fresh.json"
    assert main(["bless", str(scene), "-q", "--baseline", str(fresh), "--tracer", honest]) == 0
    assert "blessed 09_shadow: added" in capsys.readouterr().out
    assert main(["bless", str(scene), "-q", "--baseline", str(fresh), "-k", "nothing"]) == 2


def test_a_higher_is_better_gate_compares_its_shortfall():
    def run(iou):
        r = _results({"a": {"csg[povray]": iou}})
        r["scenes"][0]["gates"][0]["op"] = ">="
        return r

    base = B.make_baseline(run(0.99), H0)
    # IoU 0.99 -> 0.97 triples the shortfall (0.01 -> 0.03): a regression; 0.99 -> 0.985 is not.
    assert [r.key for r in B.compare(run(0.97), base, H0).regressions] == ["csg[povray]"]
    assert B.compare(run(0.985), base, H0).regressions == []
    # The same gate judged on another metric (Hausdorff, <=) is not compared with the IoU.
    other = _results({"a": {"csg[povray]": 0.5}})
    comp = B.compare(other, base, H0)
    assert comp.regressions == [] and "another metric" in comp.not_compared[0]
