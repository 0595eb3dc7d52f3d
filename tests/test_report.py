"""The suite's report outputs: self-contained HTML, JUnit XML and the Markdown summary.

A synthetic results record (the contract that ``reports/suite.py`` writes)
with small PNGs written by OpenImageIO drives every check: a failing gate, a
skipped reference, a skipped scene, hostile strings, missing, outside and
non-PNG image files, and error-against-time data. The page is also opened in
headless Chromium (Debian's ``chromium``): its own script must report every
``<img>`` decoded, the URL-hash filter must run, and a screenshot must not be
blank. Without Chromium that test skips, unless ``RAYCHECK_STRICT=1``.
"""

from __future__ import annotations

import base64
import copy
import os
import re
import shutil
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from conftest import missing

from raycheck.reports.writers.formats import junit_xml, markdown_summary, write_junit, write_markdown
from raycheck.reports.writers.html import render_html, write_html

HOSTILE = "<script>alert(1)</script>"
HOSTILE_NAME = f"{HOSTILE}\"quoted' & co"


def _png(path: Path, arr: np.ndarray) -> None:
    import OpenImageIO as oiio

    path.parent.mkdir(parents=True, exist_ok=True)
    arr = np.ascontiguousarray(arr.astype(np.uint8))
    h, w, c = arr.shape
    out = oiio.ImageOutput.create(str(path))
    assert out is not None, oiio.geterror()
    assert out.open(str(path), oiio.ImageSpec(w, h, c, oiio.UINT8)), out.geterror()
    assert out.write_image(arr), out.geterror()
    out.close()


def _gradient(w=32, h=24, shift=0):
    y, x = np.mgrid[0:h, 0:w]
    return np.stack([(x * 8 + shift) % 256, y * 10 % 256, np.full_like(x, 120)], -1)


def _mask(w=32, h=24):
    out = np.zeros((h, w, 3), np.uint8)
    out[4:20, 4:20] = (0, 255, 0)
    out[4:20, 20:22] = (255, 0, 0)
    out[20:22, 4:20] = (0, 0, 255)
    return out


def _gate(name, ref, status, value, threshold, why="", metric="max error"):
    return {"name": name, "reference": ref, "status": status, "metric": metric, "value": value,
            "threshold": threshold, "why": why, "details": {"band": 0.5, "inside": value}}


def build_record(root: Path) -> dict:
    """A results record and its PNGs under ``root`` (the report folder)."""
    img = root / "img"
    _png(img / "02_sphere" / "ours.png", _gradient())
    _png(img / "02_sphere" / "povray.png", _gradient(shift=3))
    _png(img / "02_sphere" / "mitsuba.png", _gradient(shift=6))
    _png(img / "02_sphere" / "diff_povray.png", _gradient(shift=90))
    _png(img / "02_sphere" / "flip_povray.png", _gradient(shift=140))
    _png(img / "02_sphere" / "hits_povray.png", _mask())
    _png(img / "02_sphere" / "shadows_povray_0.png", _mask())
    _png(img / "02_sphere" / "normals_povray.png", _gradient(shift=200))
    _png(img / "bad" / "ours.png", _gradient(48, 32, 40))
    _png(img / "bad" / "povray.png", _gradient(48, 32, 77))
    _png(img / "bad" / "csg_povray_2.png", _mask(48, 32))
    (img / "bad" / "notpng.png").write_bytes(b"GIF? no: plain text pretending to be an image")
    _png(root.parent / "outside.png", _gradient(8, 8))
    evt = [{"renderer": r, "samples": s, "seconds": t * s * s, "error": e / s}
           for r, t, e in (("ours", 0.02, 0.08), ("povray", 0.05, 0.05), ("mitsuba", 0.03, 0.2))
           for s in (1, 2, 4, 8)]
    evt.append({"renderer": "ours", "samples": 16, "seconds": 3.0, "error": 0.0})  # not drawable on log axes
    sphere = {
        "name": "02_sphere", "file": "reports/suites/default/02_sphere.yaml",
        "description": "One lit sphere & a plane", "status": "pass",
        "plan": {"runs": [{"stage": "primary rays", "why": "every scene"},
                          {"stage": "shadow feelers to light 0", "why": "one light"}],
                 "left_out": [{"stage": "refraction", "why": "no transparent material"}]},
        "left_out": [],
        "references": {"povray": {"status": "ran", "reason": "", "version": "3.7.0.10", "mismatches": [],
                                  "seconds": 1.23, "times": {"render_wall_s": 0.5, "parse_s": 0.0}},
                       "mitsuba": {"status": "ran", "reason": "", "version": "3.9.1",
                                   "mismatches": ["torus tessellated"], "seconds": 0.8}},
        "gates": [_gate("hits", "povray", "pass", 1.2e-15, 1e-9, metric="max position error / scene size"),
                  _gate("shadows", "povray", "pass", 0.0, 0.001),
                  _gate("shading", "mitsuba", "pass", 0.004, 0.02)],
        "outlier": None,
        "timings": {"ours": 0.12, "povray": 1.5, "mitsuba": 0.8, "metrics": 0.05},
        "images": {"ours": "img/02_sphere/ours.png", "povray": "img/02_sphere/povray.png",
                   "mitsuba": "img/02_sphere/mitsuba.png", "diff_povray": "img/02_sphere/diff_povray.png",
                   "flip_povray": "img/02_sphere/flip_povray.png", "hits_povray": "img/02_sphere/hits_povray.png",
                   "shadows_povray_0": "img/02_sphere/shadows_povray_0.png",
                   "normals_povray": "img/02_sphere/normals_povray.png"},
        "metrics": {"povray": {"hits": {"position": {"max": 1.2e-15, "band": [1e-12, 2e-12]}, "iou": 1.0}},
                    "mitsuba": {"shading": {"rmse": 0.004, "psnr": 48.1}}},
        "error_vs_time": evt,
    }
    bad = {
        "name": HOSTILE_NAME, "file": "suite/evil.yaml",
        "description": f"desc {HOSTILE} <img src=x onerror=alert(2)> & \"q\"", "status": "fail",
        "plan": {"runs": [{"stage": f"csg {HOSTILE}", "why": "t-lists"}], "left_out": []},
        "left_out": [{"what": "mitsuba shading gate", "why": f"the Mitsuba export is not faithful: {HOSTILE}"}],
        "references": {"povray": {"status": "ran", "reason": "", "version": "3.7.0.10",
                                  "mismatches": [f"mismatch {HOSTILE}"], "seconds": 2.0},
                       "mitsuba": {"status": "skipped", "reason": f"non-square pixels & {HOSTILE}",
                                   "version": None, "mismatches": [], "seconds": None}},
        "gates": [{**_gate("csg", "povray", "fail", 0.12, 0.01, why=f"silhouette moved {HOSTILE}\x01",
                           metric="silhouette IoU deficit"),
                   "worst_pixels": [[3, 4]], "repro": "raycheck probe suite/evil.yaml --pixel 3 4"},
                  _gate("hits", "povray", "pass", 3e-12, 1e-9),
                  _gate("shading", "mitsuba", "skip", None, 0.02, why="Mitsuba skipped: non-square pixels")],
        "outlier": "ours",
        "timings": {"ours": 0.3, "povray": 2.0},
        "images": {"ours": "img/bad/ours.png", "povray": "img/bad/povray.png",
                   "csg_povray_2": "img/bad/csg_povray_2.png", "diff_povray": "img/bad/missing.png",
                   "flip_povray": "../outside.png", "hits_povray": "img/bad/notpng.png",
                   "shadows_povray_0": "/etc/hostname"},
        "metrics": {}, "error_vs_time": [],
    }
    skipped = {
        "name": "25_nonsquare_pixels", "file": "reports/suites/default/25_nonsquare_pixels.yaml",
        "description": "Non-square pixels", "status": "skip",
        "plan": {"runs": [], "left_out": [{"stage": "mitsuba", "why": "Mitsuba has no non-square pixels"}]},
        "left_out": [],
        "references": {"povray": {"status": "missing", "reason": "povray is not installed", "version": None,
                                  "mismatches": [], "seconds": None}},
        "gates": [_gate("hits", "povray", "skip", None, 1e-9, why="POV-Ray missing")],
        "outlier": None, "timings": {"ours": 0.05}, "images": {}, "metrics": {}, "error_vs_time": [],
    }
    gateless = {"name": "27_many_objects", "status": "pass", "description": "timing only",
                "gates": [], "images": {"ours": "img/02_sphere/ours.png"}, "timings": {"ours": 4.0},
                "error_vs_time": [{"renderer": "ours", "samples": 1, "seconds": 4.0, "error": 0.01},
                                  {"renderer": "ours", "samples": 2, "seconds": 15.0, "error": 0.004}]}
    return {
        "raycheck_version": "0.1.0", "created": "2026-12-13T15:30:00Z",
        "command": f"raycheck suite --report out/report {HOSTILE}",
        "provenance": {"python": "3.11.7", "numpy": "2.4.6", "platform": "Linux & <x>", "cpu": "test cpu",
                       "cores": 2, "povray": {"version": "3.7.0.10", "sandbox": "bwrap"}, "mitsuba": None,
                       "settings": {"strict": True, "jobs": 1, "cache": "/tmp/cache"}},
        "summary": {"scenes": 4, "passed": 2, "failed": 1, "skipped": 1,
                    "gates": {"pass": 4, "fail": 1, "skip": 2}, "exit_status": 1,
                    "seconds": 12.5, "missing_references": ["povray"]},
        "scenes": [sphere, bad, skipped, gateless],
    }


@pytest.fixture
def report(tmp_path):
    root = tmp_path / "report"
    results = build_record(root)
    page = write_html(results, root)
    return results, root, page


# ---- HTML -------------------------------------------------------------------------------


def test_html_written_and_escaped(report):
    results, root, page = report
    assert page == root / "index.html" and page.is_file()
    text = page.read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>")
    # the only script is the page's own; no hostile markup survives
    assert text.count("<script") == 1 and text.count("</script>") == 1
    assert HOSTILE not in text
    assert "onerror=alert(2)>" not in text and "<img src=x" not in text
    assert "&lt;script&gt;alert(1)&lt;/script&gt;&quot;quoted&#x27; &amp; co" in text
    assert "\x01" not in text
    # scene ids are slugs: no record text inside id/href attributes
    for ident in re.findall(r'\bid="([^"]*)"', text):
        assert re.fullmatch(r"[A-Za-z0-9_-]+", ident), ident


def test_html_is_self_contained_and_inlines_every_image(report):
    results, root, page = report
    text = page.read_text(encoding="utf-8")
    srcs = re.findall(r"<img\b[^>]*\bsrc=\"([^\"]*)\"", text)
    assert srcs and all(s.startswith("data:image/png;base64,") for s in srcs)
    inlined = {base64.b64decode(s.split(",", 1)[1]) for s in srcs}
    wanted = set()
    for sc in results["scenes"]:
        for rel in sc.get("images", {}).values():
            p = root / rel
            if rel.startswith(("/", "..")) or not p.is_file() or not p.read_bytes().startswith(b"\x89PNG"):
                continue
            wanted.add(p.read_bytes())
    assert inlined == wanted
    assert (root.parent / "outside.png").read_bytes() not in inlined
    # nothing is fetched: every src/href is a data URI or an in-page anchor
    for attr in re.findall(r'\b(?:src|href)="([^"]*)"', text):
        assert attr.startswith(("data:", "#")), attr
    assert "@import" not in text and "url(" not in text
    assert not re.search(r"<link\b", text)


def test_html_missing_images_and_references_say_why(report):
    _, _, page = report
    text = page.read_text(encoding="utf-8")
    assert "image file missing: img/bad/missing.png" in text
    assert "points outside the report folder" in text
    assert "is not a path relative to the report folder" in text
    assert "not a PNG image: img/bad/notpng.png" in text
    assert "Mitsuba skipped: non-square pixels &amp; &lt;script&gt;" in text
    assert "POV-Ray missing: povray is not installed" in text
    assert "the record has no image of ours" in text  # the skipped scene has no images at all
    assert "not available on this machine (no Mitsuba ran)" in text
    assert "suite wall time 12.5 s" in text and "<b>missing references:</b> povray" in text
    assert "times = {render_wall_s: 0.5, parse_s: 0}" in text  # a reference's extra keys are shown


def test_html_summary_table_controls_and_order(report):
    results, _, page = report
    text = page.read_text(encoding="utf-8")
    for ctl in ('id="q"', 'id="status"', 'value="fail"', 'value="skip"', 'id="summary"', 'id="shown"'):
        assert ctl in text
    assert "showing 4 of 4 scenes" in text
    head = re.search(r"<thead>(.*?)</thead>", text, re.S).group(1)
    # scene, verdict, outlier, time + one summary per reference + (hits, shadows, csg | shading) columns
    assert head.count("<button") == 4 + 2 + 4
    assert 'data-type="rank"' in head and 'data-type="num"' in head
    # Gate columns are grouped by reference, each group behind its reference's summary column (folded by the
    # script; a checkbox per reference shows them).
    cols = re.findall(r'<th [^>]*class="(rsum|gcol gd)" data-ref="(\w+)"', head)
    assert cols == [("rsum", "povray"), ("gcol gd", "povray"), ("gcol gd", "povray"), ("gcol gd", "povray"),
                    ("rsum", "mitsuba"), ("gcol gd", "mitsuba")]
    assert 'class="cols" data-ref="povray"' in text and 'class="cols" data-ref="mitsuba"' in text
    rows = re.findall(r'<tr data-scene="(\d+)" data-order="(\d+)" data-status="(\w+)"', text)
    assert [r[2] for r in rows] == ["fail", "incomplete", "pass", "pass"]  # failures first
    # the failing cell shows value and threshold, with a tooltip naming the metric
    cell = re.search(r'<td class="g gd fail"[^>]*>(.*?)</td>', text, re.S).group(1)
    assert "0.12" in cell and "/ 0.01" in cell and "silhouette IoU deficit" in cell
    # quick links to what is not passing, grouped by scene: the failing gates, else the reasons
    nav = re.search(r'<nav class="failing">(.*?)</nav>', text, re.S).group(1)
    assert re.search(r'FAIL</span> <a href="#s1-[^"]*">&lt;script&gt;.*?<ul><li><a href="#s1-[^"]*-g0">'
                     r'csg\[povray\]</a> 0.12', nav, re.S)
    assert "INCOMPLETE</span> <a href=\"#s2-25_nonsquare_pixels\">" in nav
    assert "02_sphere" not in nav


def test_html_scene_sections(report):
    _, _, page = report
    text = page.read_text(encoding="utf-8")
    # hover swap: each reference image points at our image of its scene
    swaps = re.findall(r'data-swap="([^"]+)"', text)
    assert len(swaps) == 3  # sphere: POV-Ray, Mitsuba; bad scene: POV-Ray
    for target in swaps:
        assert f'id="{target}"' in text
    for heading in ("Difference heat maps", "FLIP error maps", "Hit masks", "Shadow masks", "CSG silhouettes",
                    "Normals"):
        assert f"<h4>{heading}</h4>" in text
    assert text.count("only the reference") == 3  # legends of hits, shadows (sphere) and csg (bad)
    assert "vs POV-Ray, light 0" in text and "vs POV-Ray, object 2" in text
    assert "Our tracer is the outlier" in text
    assert "the Mitsuba export is not faithful" in text and "Mitsuba has no non-square pixels" in text
    assert "torus tessellated" in text and "3.7.0.10" in text
    assert "This scene has no gates." in text
    assert "All metrics" in text and "povray › hits › position › max" in text


def test_html_error_vs_time_plots(report):
    results, _, page = report
    text = page.read_text(encoding="utf-8")
    plots = re.findall(r'<svg class="plot"', text)
    assert len(plots) == 1 + 2 * 2  # combined + (section plot and small multiple) for two scenes
    assert "All scenes" in text and "geometric mean" in text
    assert "1 point(s) with a zero, negative or non-finite time or error are not drawn" in text
    sphere = re.search(r'<section class="scene st-pass" id="s0-02_sphere".*?</section>', text, re.S).group(0)
    svg = re.search(r"<svg.*?</svg>", sphere, re.S).group(0)
    ET.fromstring(svg)  # well-formed SVG
    assert svg.count('class="sline"') == 3  # one line per renderer
    labels = re.findall(r'class="plab"[^>]*>([^<]*)<', svg)
    assert sorted(labels) == sorted(["1", "2", "4", "8"] * 3)
    assert "POV-Ray" in svg and "Mitsuba" in svg


def test_html_colours_every_verdict_apart(tmp_path):
    verdicts = ["PASS", "FAIL", "INCOMPLETE", "ERROR", "NOT SUPPORTED"]
    results = {"summary": {"verdict": "FAIL", "exit_status": 1},
               "scenes": [{"name": f"s{i}", "verdict": v, "reasons": [f"reason {i}"] if v != "PASS" else [],
                           "gates": []} for i, v in enumerate(verdicts)]}
    text = render_html(results, tmp_path)
    classes = re.findall(r'<section class="scene st-(\w+)"', text)
    assert sorted(classes) == sorted(["pass", "fail", "incomplete", "error", "not_supported"])
    css = re.search(r"<style>(.*)</style>", text, re.S).group(1)
    colours = {c: re.search(r"\.badge\." + c + r"\{background:var\((--[a-z]+)\)", css).group(1)
               for c in classes}
    assert len(set(colours.values())) == 5  # five verdicts, five colours
    for v in verdicts:
        assert f"1 {v}</span>" in text  # the header counts each verdict
    assert "reason 3" in text
    # No error-against-time data: the section and its link are left out, not shown empty.
    assert 'id="timing"' not in text and 'href="#timing"' not in text


def test_html_without_keep_images_writes_no_img_folder(tmp_path):
    root = tmp_path / "r"
    results = build_record(root)
    page = write_html(results, root, keep_images=False)
    assert page.is_file() and not (root / "img").exists()
    assert page.read_text(encoding="utf-8").count("data:image/png;base64,") >= 5


def test_html_flags_a_summary_that_disagrees_with_the_scenes(report, tmp_path):
    results, root, page = report
    assert "differ from the scenes listed" not in page.read_text(encoding="utf-8")
    results = copy.deepcopy(results)
    results["summary"]["gates"]["pass"] = 9
    assert "The summary's counts (gates.pass) differ from the scenes listed" in render_html(results, root)


def test_html_survives_a_minimal_or_odd_record(tmp_path):
    page = write_html({}, tmp_path / "empty")
    assert "The record lists no scenes." in page.read_text(encoding="utf-8")
    odd = {"scenes": [{"name": 7, "status": None, "gates": [{"value": "x", "threshold": float("nan")}, 3],
                       "images": {"ours": 5}, "error_vs_time": [{"renderer": "ours", "seconds": -1, "error": 1}],
                       "references": {"povray": "?"}, "metrics": {"a": [1, {"b": 2}]}}, "junk"],
           "summary": {"exit_status": 3}}
    text = render_html(odd, tmp_path)
    assert "INCOMPLETE" in text and "nothing can be drawn on log axes" in text
    junit_xml(odd)
    markdown_summary(odd)


# ---- JUnit --------------------------------------------------------------------------------


def test_junit(report, tmp_path):
    results, _, _ = report
    path = write_junit(results, tmp_path / "junit" / "raycheck.xml")
    root = ET.parse(path).getroot()
    assert root.tag == "testsuite" and root.get("name") == "raycheck"
    cases = root.findall("testcase")
    assert int(root.get("tests")) == len(cases) == 3 + 3 + 1 + 1
    assert int(root.get("failures")) == 1 and int(root.get("skipped")) == 2 and int(root.get("errors")) == 0
    # One class per suite and scene, so CI groups the cases per scene; the case is the gate.
    by = {(c.get("classname"), c.get("name")) for c in cases}
    assert ("raycheck.default.02_sphere", "hits[povray]") in by
    assert ("raycheck.default.27_many_objects", "scene") not in by  # no file: the suite is unknown
    assert ("raycheck.suite.27_many_objects", "scene") in by
    assert (f"raycheck.suite.{HOSTILE_NAME}", "csg[povray]") in by  # escaped in the file, exact after parsing
    assert len({c.get("classname") for c in cases}) == 4
    (fail,) = [c.find("failure") for c in cases if c.find("failure") is not None]
    # The message compares the value with the threshold of the same metric.
    assert "csg[povray] silhouette IoU deficit = 0.12 > limit 0.01" in fail.get("message")
    assert "outlier: ours" in fail.text and "\ufffd" in fail.text  # the control character was replaced
    assert "repro: raycheck probe suite/evil.yaml --pixel 3 4" in fail.text
    skips = [c.find("skipped").get("message") for c in cases if c.find("skipped") is not None]
    assert "Mitsuba skipped: non-square pixels" in skips and "POV-Ray missing" in skips
    raw = path.read_text(encoding="utf-8")
    assert HOSTILE not in raw and "&lt;script&gt;" in raw
    assert abs(float(root.get("time")) - sum(sum(s.get("timings", {}).values())
                                             for s in results["scenes"])) < 0.01
    props = {p.get("name"): p.get("value") for p in root.iter("property")}
    assert props["povray.version"] == "3.7.0.10" and props["mitsuba.version"] == "not available"
    assert props["verdict"] == "FAIL"


def test_junit_verdicts_other_than_pass_and_fail(tmp_path):
    results = {"scenes": [{"name": "a", "status": "fail", "gates": []},
                          {"name": "b", "verdict": "NOT SUPPORTED", "reasons": ["the tracer lacks: shape torus"]},
                          {"name": "c", "status": "pass", "gates": [_gate("hits", None, "error", 1.0, 0.1)]},
                          {"name": "d", "verdict": "INCOMPLETE",
                           "gates": [_gate("shadows", "povray", "incomplete", None, None, why="povray is missing")]},
                          {"name": "e", "verdict": "ERROR", "error": "the tracer command failed (exit 139)",
                           "gates": []}]}
    root = ET.parse(write_junit(results, tmp_path / "j.xml")).getroot()
    assert (root.get("tests"), root.get("failures"), root.get("skipped"), root.get("errors")) == \
        ("5", "1", "1", "3")
    skipped = root.find("testcase[@classname='raycheck.suite.b']/skipped")
    assert "the tracer lacks: shape torus" in skipped.get("message")
    assert root.find("testcase[@classname='raycheck.suite.c'][@name='hits']/error") is not None
    inc = root.find("testcase[@classname='raycheck.suite.d']/error")
    assert inc.get("type") == "Incomplete" and "povray is missing" in inc.get("message")
    err = root.find("testcase[@classname='raycheck.suite.e'][@name='scene']/error")
    assert err.get("type") == "SceneError" and "exit 139" in err.get("message")


# ---- Markdown -------------------------------------------------------------------------------


def test_markdown_summary_is_a_pr_comment(report, tmp_path):
    results, _, _ = report
    md = markdown_summary(results)
    lines = md.splitlines()
    assert lines[0] == "## raycheck: FAIL"
    assert "**2** PASS · **1** FAIL · **1** INCOMPLETE · **0** ERROR · **0** NOT SUPPORTED (of 4 scenes)" in md
    tables = [ln for ln in lines if ln.startswith("|")]
    for ln in tables:  # hostile text cannot add columns
        assert len(re.findall(r"(?<!\\)\|", ln)) in (4, 6), ln
    failing = lines.index("### Failing gates")
    assert lines[failing + 2] == "| scene | gate | value | threshold | repro |"
    row = lines[failing + 4]
    assert row.startswith("| \\<script\\>alert(1)\\</script\\>") and "csg\\[povray\\] | 0.12 | ≤ 0.01 |" in row
    assert "`raycheck probe suite/evil.yaml --pixel 3 4`" in row
    scenes = lines.index("### Scenes")
    assert lines[scenes + 2] == "| scene | verdict | reasons |"
    assert "**FAIL**" in lines[scenes + 4] and "outlier: ours" in lines[scenes + 4]
    assert HOSTILE not in md
    assert "**Verdict:** FAIL, exit status 1 (a gate failed)" in md
    short = markdown_summary(results, only_problems=True)
    assert "02\\_sphere" not in short and "02_sphere" not in short and "2 passing scene(s) not listed." in short
    assert write_markdown(results, tmp_path / "s.md").read_text(encoding="utf-8") == md


def test_markdown_verdict_pass(report):
    results = copy.deepcopy(report[0])
    results["scenes"] = [results["scenes"][0]]
    results["summary"] = {"exit_status": 0}
    md = markdown_summary(results)
    assert md.startswith("## raycheck: PASS") and "exit status 0 (everything passed" in md
    assert "### Failing gates" not in md


# ---- headless Chromium ------------------------------------------------------------------------


def _chromium():
    for name in ("chromium", "chromium-browser"):
        path = shutil.which(name)
        if path:
            return path
    return None


@pytest.fixture(scope="module")
def chromium():
    path = _chromium()
    if path is None:
        missing("Chromium is not installed (Debian package 'chromium'; scripts/install-system-deps installs it)")
    return path


def _run_chromium(exe, profile: Path, *args, timeout=60):
    cmd = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--disable-dev-shm-usage", f"--user-data-dir={profile}", "--virtual-time-budget=5000", *args]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "HOME": str(profile)})
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout


def test_page_renders_in_headless_chromium(report, chromium, tmp_path):
    import OpenImageIO as oiio

    results, root, page = report
    n_img = page.read_text(encoding="utf-8").count("<img ")
    url = page.resolve().as_uri()

    dom = _run_chromium(chromium, tmp_path / "p1", "--dump-dom", url)
    body = re.search(r"<body\b[^>]*>", dom).group(0)
    assert re.search(r'<html[^>]*data-js="ready"', dom), "the page's script did not run"
    assert f'data-images-total="{n_img}"' in body and f'data-images-loaded="{n_img}"' in body, body
    assert dom.count('data-loaded="1"') == n_img and 'data-loaded="0"' not in dom
    assert "showing 4 of 4 scenes" in dom
    # the live difference ran on the decoded pixels: POV-Ray's test image is ours shifted by 3 levels in red
    live = re.findall(r'<figure class="fig live" data-a="([^"]+)" data-b="([^"]+)"[^>]*data-over="([^"]+)"'
                      r'[^>]*data-max="(\d+)"', dom)
    assert len(live) == 3, re.findall(r'<figure class="fig live"[^>]*>', dom)
    by_ref = {b: (over, mx) for _, b, over, mx in live}
    assert by_ref["s0-02_sphere-s0-povray"] == ("768", "3")  # ours shifted by 3 levels in red
    assert by_ref["s0-02_sphere-s0-mitsuba"] == ("768", "6")
    assert "768 of 768 pixels over (100.0%), max difference 3/255" in dom

    # the filter state in the URL hash: only the failing scene is shown
    dom = _run_chromium(chromium, tmp_path / "p2", "--dump-dom", url + "#status=fail&sort=0&dir=desc")
    assert "showing 1 of 4 scenes" in dom
    visible = re.findall(r'<section class="scene[^"]*" id="[^"]*" data-scene="(\d+)"(?![^>]*hidden)', dom)
    assert visible == ["1"]
    assert re.search(r'<th data-type="text" scope="col" aria-sort="descending">', dom)
    tbody = re.search(r'<table id="summary".*?<tbody>(.*?)</tbody>', dom, re.S).group(1)
    assert re.findall(r'<tr data-scene="(\d+)"', tbody) == ["1", "3", "2", "0"]  # by name, descending

    shot = tmp_path / "shot.png"
    _run_chromium(chromium, tmp_path / "p3", "--hide-scrollbars", "--window-size=1280,1600",
                  f"--screenshot={shot}", url)
    buf = oiio.ImageBuf(str(shot))
    pixels = buf.get_pixels(oiio.UINT8)
    assert pixels is not None and pixels.shape[0] >= 1000 and pixels.shape[1] >= 1000
    rgb = pixels[..., :3].reshape(-1, 3)
    assert rgb.std() > 10, "the screenshot is blank"
    assert len(np.unique(rgb, axis=0)) > 100, "the screenshot has too few colours to hold the report"
