"""Several tracers in one suite run (reports.services.multi): verdicts per tracer, shared references, the matrix."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import pytest
import yaml

from raycheck.cli import main
from raycheck.reference import cache
from raycheck.reports.suite import BUILTIN_SUITE

MUTANT = Path(__file__).resolve().parent / "mutants" / "mutant_tracer.py"
SCENE = BUILTIN_SUITE / "02_sphere.yaml"


def _m(bug: str) -> str:
    return f"{sys.executable} {MUTANT} {bug} {{scene}} -o {{out}}"


@pytest.fixture
def scene(tmp_path):
    doc = yaml.safe_load(SCENE.read_text())
    doc.setdefault("suite", {})["references"] = ["povray"]
    doc["suite"].pop("error_vs_time", None)
    p = tmp_path / "02_sphere.yaml"
    p.write_text(yaml.safe_dump(doc))
    return p


def test_each_tracer_gets_its_verdicts_the_matrix_and_references_computed_once(scene, tmp_path, monkeypatch):
    pytest.importorskip("raycheck.reference.povray")
    from raycheck.reference import povray

    if not povray.available()[0]:
        pytest.skip(povray.available()[1])
    monkeypatch.setattr(cache, "COMPUTED", type(cache.COMPUTED)())
    rep = tmp_path / "rep"
    args = ["suite", str(scene), "-q", "--no-cache", "--tracer", f"a={_m('none')}", "--tracer", f"b={_m('none')}",
            "--tracer", f"corners={_m('pixel_corners')}", "--json", str(tmp_path / "m.json"), "--report", str(rep)]
    assert main(args) == 1  # corners FAILs
    # --no-cache: each reference (and each shadow query) computed exactly once for the three tracers.
    assert cache.COMPUTED and max(cache.COMPUTED.values()) == 1, dict(cache.COMPUTED)
    doc = json.loads((tmp_path / "m.json").read_text())
    verdicts = {n: r["scenes"][0]["verdict"] for n, r in doc["tracers"].items()}
    assert verdicts == {"a": "PASS", "b": "PASS", "corners": "FAIL"}
    cell = doc["matrix"]["cells"]["corners"]["shape:sphere"]
    assert cell["fraction"] == 0.0 and any("positions[povray]" in f for f in cell["failing"])
    assert doc["matrix"]["cells"]["a"]["shape:sphere"]["fraction"] == 1.0
    rows = list(csv.DictReader((rep / "matrix.csv").open()))
    assert {r["tracer"] for r in rows} == {"a", "b", "corners"}
    assert json.loads((rep / "matrix.json").read_text()) == doc["matrix"]
    page = (rep / "index.html").read_text()
    assert f'href="tracers/corners/index.html#{cell["anchor"]}"' in page and "Tracer x feature" in page
    corners_page = (rep / "tracers" / "corners" / "index.html").read_text()
    assert cell["anchor"] == "s0-02_sphere" and f'id="{cell["anchor"]}"' in corners_page
    for n in ("a", "b", "corners"):
        assert (rep / "tracers" / n / "index.html").is_file()
    monkeypatch.setattr(cache, "COMPUTED", type(cache.COMPUTED)())
    assert main(args + ["--matrix-only"]) == 0


def test_not_supported_cells_and_the_tracers_file(scene, tmp_path):
    caps = {"contract": 1, "shapes": ["cube"]}
    f = tmp_path / "tracers.yaml"
    f.write_text(yaml.safe_dump({"tracers": [
        {"name": "cubes_only", "command": _m("none"), "capabilities": caps},
    ]}))
    out = tmp_path / "t.json"
    assert main(["suite", str(scene), "-q", "--tracers", str(f), "--tracer", f"honest={_m('none')}",
                 "--json", str(out), "--allow-incomplete"]) in (0, 3)
    doc = json.loads(out.read_text())
    assert doc["tracers"]["cubes_only"]["scenes"][0]["verdict"] == "NOT SUPPORTED"
    assert doc["matrix"]["cells"]["cubes_only"]["shape:sphere"]["status"] == "not_supported"


@pytest.mark.parametrize("doc, where, expected", [
    ({"tracers": [{"name": "a"}]}, "tracers[0]", "the key 'command'"),
    ({"tracers": [{"name": "a b", "command": "x {scene} {out}"}]}, "tracers[0].name", "a name matching"),
    ({"tracers": [{"name": "a", "command": 3}]}, "tracers[0].command", "expected string"),
    ({"tracers": [{"name": "a", "command": "x", "colour": 1}]}, "tracers[0]", "only the keys"),
    ({"tracers": [{"name": "a", "command": "x"}, {"name": "a", "command": "y"}]}, "tracers[1].name", "unique"),
])
def test_a_bad_tracers_file_is_one_line_and_exit_2(tmp_path, capsys, doc, where, expected):
    f = tmp_path / "tracers.json"
    f.write_text(json.dumps(doc))
    assert main(["suite", str(SCENE), "-q", "--tracers", str(f)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(f) in err[0] and where in err[0] and expected in err[0], err


def test_a_hostile_tracer_is_error_while_the_honest_one_passes_in_the_same_run(scene, tmp_path, monkeypatch):
    from raycheck.tracer import sandbox as S

    if S.best_mode()[0] == "none":
        pytest.skip("no tracer sandbox here")
    secret = "s3cr3t-multi-77"
    monkeypatch.setenv("SECRET_TOKEN", secret)
    hostile = tmp_path / "bin" / "leak.py"
    hostile.parent.mkdir()
    hostile.write_text("import os, sys\nprint('env:', dict(os.environ), file=sys.stderr)\n"
                       "cache = os.path.expanduser('~/.cache/raycheck')\nprint(os.listdir(cache), file=sys.stderr)\n")
    out = tmp_path / "h.json"
    status = main(["suite", str(scene), "-q", "--tracer", f"honest={_m('none')}",
                   "--tracer", f"leaky={sys.executable} {hostile} {{scene}} {{out}}", "--tracer-sandbox", "require",
                   "--json", str(out)])
    text = out.read_text()
    doc = json.loads(text)
    assert doc["tracers"]["honest"]["scenes"][0]["verdict"] == "PASS"
    bad = doc["tracers"]["leaky"]["scenes"][0]
    assert bad["verdict"] == "ERROR" and "\n" not in bad["error"] and "FileNotFoundError" in bad["error"]
    assert secret not in text and status == 3


PLANTED = r'''
import os, sys
os.environ["RAYCHECK_BACKEND"] = "numpy"  # the honest mutant's backend: the frames agree bit for bit elsewhere
from raycheck.tracer import load_scene, render
from raycheck.tracer.imageio import write_image
scene, out = sys.argv[1], sys.argv[sys.argv.index("-o") + 1]
frame = render(load_scene(scene), aovs="all")
frame["R"][0, 0] += 0.25  # one background pixel: below every gate's pixel fraction, beyond shading's tolerance
write_image(out, frame)
'''


def test_ab_shows_a_planted_difference_that_both_tracers_pass(scene, tmp_path, capsys):
    from raycheck.reference import povray

    if not povray.available()[0]:
        pytest.skip(povray.available()[1])
    planted = tmp_path / "bin" / "planted.py"
    planted.parent.mkdir()
    planted.write_text(PLANTED)
    rep = tmp_path / "rep"
    status = main(["suite", str(scene), "-q", "--ab", f"main={_m('none')}",
                   f"branch={sys.executable} {planted} {{scene}} -o {{out}}", "--json", str(tmp_path / "ab.json"),
                   "--report", str(rep)])
    out = capsys.readouterr().out
    assert status == 0, out
    view = json.loads((tmp_path / "ab.json").read_text())["ab"]
    e = view["scenes"]["02_sphere"]
    assert e["verdicts"] == ["PASS", "PASS"] and e["gates"] == []
    assert e["pixels"]["RGB"]["pixels"] == 1 and e["pixels"]["RGB"]["where"] == [[0, 0]]
    assert all(v["pixels"] == 0 for k, v in e["pixels"].items() if k != "RGB"), e["pixels"]
    assert "A/B 02_sphere (main PASS, branch PASS)" in out and "RGB 1" in out
    assert json.loads((rep / "ab.json").read_text()) == view and "<h2>A/B</h2>" in (rep / "index.html").read_text()


def test_compare_frames_counts_each_channel_beyond_its_tolerance():
    import numpy as np

    from raycheck.reports.services.ab import compare_frames

    a = {"id": np.zeros((2, 3), int), "P.X": np.zeros((2, 3)), "P.Y": np.zeros((2, 3)), "P.Z": np.ones((2, 3)),
         "R": np.zeros((2, 3)), "G": np.zeros((2, 3)), "B": np.zeros((2, 3))}
    b = {k: v.copy() for k, v in a.items()}
    b["P.X"][1, 2] = 2e-9  # beyond 1e-9 of size 1
    b["P.X"][0, 0] = 5e-10  # within
    b["G"][0, 1] = 1e-3
    b["id"][1, 0] = -1
    d = compare_frames(a, b, size=1.0)
    assert d["P"]["pixels"] == 1 and d["P"]["where"] == [[1, 2]]
    assert d["RGB"]["where"] == [[0, 1]] and d["id"]["where"] == [[1, 0]]


def test_the_matrix_features_derived_and_declared(tmp_path):
    """Derived features follow the scene (lights, CSG nesting, a shear, extents); declared ones come from
    ``suite.features``, checked against the documented list."""
    from raycheck.reports.writers.matrix import scene_features
    from raycheck.tracer import load_scene
    from raycheck.tracer.errors import SceneError
    from raycheck.tracer.spec import DECLARED_FEATURES

    got = {p.stem: scene_features(load_scene(p)) for p in sorted(BUILTIN_SUITE.glob("*.yaml"))}
    assert {s for s, f in got.items() if "tir" in f} == {"15_glass_tir", "33_tir_prism"}
    assert "shear" in got["24_shear_matrix"] and "shear" not in got["04_cube"]  # rotate(scale) is no shear
    assert "nested_csg" in got["20_csg_nested"] and "nested_csg" not in got["19_csg_drilled_cube"]
    assert "multiple_lights" in got["10_two_lights"] and "multiple_lights" not in got["09_shadow"]
    assert "extents_off" in got["22_extents_off"] and "depth_limit" in got["36_depth_limit_mirrors"]
    assert set(DECLARED_FEATURES) <= {f for fs in got.values() for f in fs}  # every declared one is used
    doc = yaml.safe_load(SCENE.read_text())
    doc["suite"]["features"] = ["tri"]
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(doc))
    with pytest.raises(SceneError, match=r"suite\.features\[0\].*'tir'"):
        load_scene(bad)
