"""The suite's command line: exit statuses, outputs, strict mode and the --tracer contract."""

from __future__ import annotations

import json
import shutil
import sys
import xml.etree.ElementTree as ET

import pytest
import yaml
from conftest import require_reference

from raycheck.cli import main
from raycheck.reports.suite import BUILTIN_SUITE


def _scene(tmp_path, name="02_sphere", **suite):
    doc = yaml.safe_load((BUILTIN_SUITE / f"{name}.yaml").read_text())
    doc.setdefault("suite", {}).update(suite)
    doc["suite"].pop("error_vs_time", None)
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(doc))
    return p


@pytest.fixture
def povray_present():
    require_reference("povray")


def test_passing_scene_exits_0_and_writes_every_output(tmp_path, capsys, povray_present):
    scene = _scene(tmp_path, references=["povray"])
    out = tmp_path / "out"
    status = main(["suite", str(scene), "-q", "--json", str(out / "r.json"), "--junit", str(out / "j.xml"),
                   "--markdown", str(out / "s.md")])
    assert status == 0, capsys.readouterr()
    rec = json.loads((out / "r.json").read_text())
    assert rec["summary"]["exit_status"] == 0 and rec["scenes"][0]["status"] == "pass"
    assert {g["reference"] for g in rec["scenes"][0]["gates"]} == {"povray"}
    assert any(x["what"] == "mitsuba" for x in rec["scenes"][0]["left_out"])
    suite = ET.parse(out / "j.xml").getroot()
    assert suite.find(".//testcase") is not None
    assert "02\\_sphere | PASS" in (out / "s.md").read_text()  # Markdown-escaped


def test_failing_gate_exits_1(tmp_path, capsys, povray_present):
    # An impossible threshold: the positions gate must fail, and say so.
    scene = _scene(tmp_path, references=["povray"], gates={"positions": {"povray": -1.0}})
    assert main(["suite", str(scene), "-q"]) == 1
    assert "FAIL 02_sphere: positions[povray]" in capsys.readouterr().out


def test_bad_scene_exits_2_before_rendering(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("camera: {eye: [0, 0, 1]}\nobjects: []\n")
    assert main(["suite", str(bad), "-q"]) == 2
    assert "camera.look_at" in capsys.readouterr().err


def test_missing_reference_is_incomplete_and_exits_3(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("RAYCHECK_POVRAY", str(tmp_path / "no-povray-here"))
    monkeypatch.delenv("RAYCHECK_STRICT", raising=False)
    scene = _scene(tmp_path, references=["povray"])
    assert main(["suite", str(scene), "-q", "--json", str(tmp_path / "r.json")]) == 3
    out = capsys.readouterr().out
    assert "INCOMPLETE 02_sphere: povray is missing" in out and "1 incomplete" in out
    rec = json.loads((tmp_path / "r.json").read_text())
    sc = rec["scenes"][0]
    assert sc["verdict"] == "INCOMPLETE" and rec["summary"]["exit_status"] == 3
    assert sc["gates"] and all(g["status"] == "incomplete" for g in sc["gates"])
    assert "apt-get install povray" in sc["gates"][0]["why"]
    # For laptops without POV-Ray: INCOMPLETE exits 0 only when asked.
    assert main(["suite", str(scene), "-q", "--allow-incomplete"]) == 0


@pytest.mark.parametrize("lacking", ["both", "mitsuba", "povray"])
def test_without_a_renderer_every_scene_says_incomplete(tmp_path, capsys, monkeypatch, lacking):
    if lacking in ("both", "mitsuba"):
        monkeypatch.setenv("RAYCHECK_MITSUBA_VARIANT", "no_such_variant")
    if lacking in ("both", "povray"):
        monkeypatch.setenv("RAYCHECK_POVRAY", "/nonexistent")
    else:
        require_reference("povray")
    if lacking == "povray":
        require_reference("mitsuba")
    scenes = [_scene(tmp_path, "02_sphere"), _scene(tmp_path, "09_shadow")]
    assert main(["suite", *map(str, scenes), "-q", "--json", str(tmp_path / "r.json")]) == 3
    out = capsys.readouterr().out
    assert out.startswith("INCOMPLETE: 2 scenes: 0 passed, 0 failed, 2 incomplete, 0 errors, 0 not supported;")
    rec = json.loads((tmp_path / "r.json").read_text())
    gone = ["povray", "mitsuba"] if lacking == "both" else [lacking]
    for sc in rec["scenes"]:
        assert sc["verdict"] == "INCOMPLETE"
        for r in gone:
            assert any(x.startswith(f"{r} is missing") for x in sc["reasons"])
            assert f"INCOMPLETE {sc['name']}: {r} is missing" in out
            assert {g["status"] for g in sc["gates"] if g["reference"] == r} == {"incomplete"}


@pytest.mark.parametrize("block, expected", [
    ({"gates": {"hitz": {"povray": 0.0}}}, "suite.gates.hitz: unknown gate (did you mean 'hits'?)"),
    ({"gates": {"positions": {"povary": 1e-9}}}, "suite.gates.positions.povary: unknown reference for this gate "
                                                 "(did you mean 'povray'?)"),
    ({"references": ["mitsuba", "povary"]},
     "suite.references[1]: expected one of 'povray', 'mitsuba', got 'povary' (did you mean 'povray'?)"),
])
def test_unknown_gate_or_reference_in_the_suite_block_is_bad_input(tmp_path, capsys, block, expected):
    scene = _scene(tmp_path, **block)
    assert main(["suite", str(scene), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expected in err[0] and str(scene) in err[0]


def test_external_tracer_contract(tmp_path, capsys, povray_present):
    # raycheck's own CLI as "someone else's tracer": {scene} in, EXR with our channels out.
    exe = shutil.which("raycheck") or f"{sys.executable} -m raycheck"
    scene = _scene(tmp_path, "09_shadow", references=["povray"])
    cmd = f"{exe} render {{scene}} -o {{out}} -q"
    assert main(["suite", str(scene), "-q", "--tracer", cmd, "--json", str(tmp_path / "r.json")]) == 0
    rec = json.loads((tmp_path / "r.json").read_text())
    names = {g["name"] for g in rec["scenes"][0]["gates"] if g["status"] == "pass"}
    assert {"hits", "positions", "normals", "shadows", "shading"} <= names
    # A tracer that writes the wrong image fails the run, with the reason.
    broken = f"{exe} render {{scene}} -o {{out}} -q --aov Z"
    assert main(["suite", str(scene), "-q", "--tracer", broken]) == 1
    out = capsys.readouterr().out
    assert "FAIL 09_shadow: hits[povray]" in out and "lacks channels id" in out


def test_verbose_suite_lists_every_gate_and_default_lists_only_failures(tmp_path, capsys, povray_present):
    scene = _scene(tmp_path, references=["povray"])
    assert main(["suite", str(scene)]) == 0
    assert "\npositions      povray    pass" not in capsys.readouterr().out
    assert main(["suite", str(scene), "-v"]) == 0
    out = capsys.readouterr().out
    for gate in ("hits", "objects", "positions", "depth", "normals", "shadows", "shading"):
        assert f"\n{gate:<14} povray    pass" in out


def test_compare_prints_the_metric_table(tmp_path, capsys, povray_present):
    scene = _scene(tmp_path, "19_csg_drilled_cube", references=["povray"])
    assert main(["compare", str(scene)]) == 0
    out = capsys.readouterr().out
    for gate in ("hits", "positions", "normals", "shadows", "csg", "csg_tlists", "shading"):
        assert f"\n{gate} " in out


def test_export_commands_write_sdl_and_xml(tmp_path, capsys):
    scene = BUILTIN_SUITE / "19_csg_drilled_cube.yaml"
    assert main(["export", str(scene), "--to", "povray", "-o", str(tmp_path / "s.pov")]) == 0
    sdl = (tmp_path / "s.pov").read_text()
    assert "difference" in sdl and "matrix" in sdl and "drilled" not in sdl  # names never reach the SDL
    assert main(["export", str(scene), "--to", "mitsuba", "-o", str(tmp_path / "m" / "s.xml")]) == 0
    root = ET.parse(tmp_path / "m" / "s.xml").getroot()
    plys = [e.get("value") for e in root.iter("string") if e.get("name") == "filename"]
    assert plys and all((tmp_path / "m" / p).exists() for p in plys)
    assert "export differs" in capsys.readouterr().err  # the tessellated CSG is reported
    assert main(["export", str(BUILTIN_SUITE / "25_nonsquare_pixels.yaml"), "--to", "mitsuba",
                 "-o", str(tmp_path / "n.xml")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "square pixels" in err[0] and not (tmp_path / "n.xml").exists()


def test_a_gate_under_its_minimum_pixel_count_is_incomplete(tmp_path, capsys, povray_present):
    # 16 x 12 pixels: the sphere covers fewer interior pixels than the positions gate's declared minimum.
    from raycheck.reports.gates import POSITIONS

    doc = yaml.safe_load((BUILTIN_SUITE / "02_sphere.yaml").read_text())
    doc["camera"]["resolution"] = [12, 9]
    doc["suite"] = {"references": ["povray"]}
    scene = tmp_path / "tiny.yaml"
    scene.write_text(yaml.safe_dump(doc))
    assert main(["suite", str(scene), "-q", "--json", str(tmp_path / "r.json")]) == 3
    out = capsys.readouterr().out
    assert "INCOMPLETE tiny: positions[povray] max |P_ours - P_ref|" in out
    assert f"fewer than the minimum {POSITIONS.min_pixels})" in out
    sc = json.loads((tmp_path / "r.json").read_text())["scenes"][0]
    pos = [g for g in sc["gates"] if g["name"] == "positions"][0]
    assert pos["status"] == "incomplete" and pos["pixels"] < pos["min_pixels"] == POSITIONS.min_pixels
    assert sc["verdict"] == "INCOMPLETE"


F32_TRACER = '''
import sys
import numpy as np
from raycheck.tracer import load_scene, render
from raycheck.tracer.imageio import write_image

scene_path, out = sys.argv[1], sys.argv[2]
frame = render(load_scene(scene_path), aovs="all")
# What computing in float32 does to first hits: a relative error of a few float32 ulps along the ray.
p = np.stack([frame[f"P.{c}"] for c in "XYZ"], -1)
eye = np.asarray(load_scene(scene_path).camera.eye, float)
hit = np.asarray(frame["id"]) >= 0
p = np.where(hit[..., None], eye + (p - eye) * (1 + 2e-7), p)
for i, c in enumerate("XYZ"):
    frame[f"P.{c}"] = p[..., i]
frame["Z"] = np.where(hit, frame["Z"] * (1 + 2e-7), frame["Z"])
print("float32 build", file=sys.stderr)
write_image(out, frame)
'''


def test_float32_tracer_is_judged_in_its_class_and_an_undeclared_one_is_told(tmp_path, capsys, povray_present):
    script = tmp_path / "f32.py"
    script.write_text(F32_TRACER)
    scene = _scene(tmp_path, "02_sphere", references=["povray"])
    cmd = f"{sys.executable} {script} {{scene}} {{out}}"
    # Undeclared: judged as float64, fails positions, and is told in one line that float32 would pass.
    assert main(["suite", str(scene), "-q", "--tracer", cmd, "--json", str(tmp_path / "a.json")]) == 1
    out = capsys.readouterr().out
    assert "FAIL 02_sphere: positions[povray]" in out and "tracer stderr: float32 build" in out
    note = [ln for ln in out.splitlines() if "within the float32 thresholds" in ln]
    assert len(note) == 1 and '"precision": "float32"' in note[0]
    sc = json.loads((tmp_path / "a.json").read_text())["scenes"][0]
    assert sc["precision"] == "float64" and sc["tracer"]["stderr"].strip() == "float32 build"
    # Declared float32: the float32 class (Z/|cos| scale) passes it, and the record says which class was used.
    caps = tmp_path / "caps.json"
    caps.write_text(json.dumps({"contract": 1, "name": "f32", "precision": "float32"}))
    assert main(["suite", str(scene), "-q", "--tracer", cmd, "--capabilities", str(caps),
                 "--json", str(tmp_path / "b.json")]) == 0, capsys.readouterr().out
    sc = json.loads((tmp_path / "b.json").read_text())["scenes"][0]
    assert sc["precision"] == "float32" and not sc["precision_note"]
    assert any(x["what"] == "precision class" and "float32 tracer (declared)" in x["why"] for x in sc["left_out"])
    pos = [g for g in sc["gates"] if g["name"] == "positions"][0]
    assert "float32 precision class" in pos["allowance"] and pos["threshold"] == 1e-5


def test_capabilities_lacking_a_feature_make_the_scene_not_supported(tmp_path, capsys):
    scene = _scene(tmp_path, "19_csg_drilled_cube", references=["povray"])
    caps = tmp_path / "caps.json"
    caps.write_text(json.dumps({"contract": 1, "shapes": ["sphere", "cube", "plane"]}))
    exe = shutil.which("raycheck") or f"{sys.executable} -m raycheck"
    cmd = f"{exe} render {{scene}} -o {{out}} -q"
    assert main(["suite", str(scene), "-q", "--tracer", cmd, "--capabilities", str(caps)]) == 0
    out = capsys.readouterr().out
    assert "1 not supported" in out and "NOT SUPPORTED 19_csg_drilled_cube:" in out


def test_report_shows_the_mitsuba_render_whenever_mitsuba_rendered(tmp_path, capsys):
    # 17_csg_union is tessellated for Mitsuba, so no Mitsuba shading gate runs; its render is still shown.
    require_reference("mitsuba")
    scene = _scene(tmp_path, "17_csg_union", references=["mitsuba"])
    out = tmp_path / "report"
    assert main(["suite", str(scene), "-q", "--report", str(out)]) == 0
    rec = json.loads((out / "results.json").read_text())["scenes"][0]
    assert "mitsuba" in rec["images"] and not any(g["name"] == "shading" for g in rec["gates"])
    page = (out / "index.html").read_text(encoding="utf-8")
    assert "record has no &#x27;mitsuba&#x27; image" not in page and "has no 'mitsuba' image" not in page
    # Self-contained: no img/ folder beside it unless asked; summary.md beside it.
    assert not (out / "img").exists() and (out / "summary.md").is_file()
    assert main(["suite", str(scene), "-q", "--report", str(out), "--keep-images"]) == 0
    assert (out / "img" / "17_csg_union" / "mitsuba.png").is_file()


def test_an_aov_the_capabilities_leave_out_makes_its_gates_not_supported(tmp_path, capsys, povray_present):
    exe = shutil.which("raycheck") or f"{sys.executable} -m raycheck"
    scene = _scene(tmp_path, "09_shadow", references=["povray"])
    cmd = f"{exe} render {{scene}} -o {{out}} -q --aov Z,P,N,id"  # no lit.K channels
    caps = tmp_path / "caps.json"
    caps.write_text(json.dumps({"contract": 1, "aovs": ["R", "G", "B", "Z", "P", "N", "id"]}))
    assert main(["suite", str(scene), "-q", "--tracer", cmd, "--capabilities", str(caps),
                 "--json", str(tmp_path / "r.json")]) == 0, capsys.readouterr().out
    sc = json.loads((tmp_path / "r.json").read_text())["scenes"][0]
    ns = {g["name"] for g in sc["gates"] if g["status"] == "not_supported"}
    assert ns == {"shadows", "shadows_on_off"}
    assert all("does not write lit" in g["why"] for g in sc["gates"] if g["status"] == "not_supported")
    # Undeclared, the same image fails those gates instead: a missing AOV never drops a gate silently.
    assert main(["suite", str(scene), "-q", "--tracer", cmd]) == 1
    assert "lacks channels lit.0" in capsys.readouterr().out


def test_a_crashing_tracer_is_error_and_exits_3_with_its_stderr(tmp_path, capsys):
    crash = tmp_path / "crash.py"
    crash.write_text("import sys\nprint('segfault in bvh_build()', file=sys.stderr)\nsys.exit(139)\n")
    scene = _scene(tmp_path, "02_sphere", references=["povray"])
    cmd = f"{sys.executable} {crash} {{scene}} {{out}}"
    assert main(["suite", str(scene), "-q", "--tracer", cmd, "--json", str(tmp_path / "r.json"),
                 "--junit", str(tmp_path / "j.xml")]) == 3
    out = capsys.readouterr().out
    assert out.startswith("ERROR: 1 scenes: 0 passed, 0 failed, 0 incomplete, 1 errors")
    assert "ERROR 02_sphere:" in out and "exit status 139" in out and "tracer stderr: segfault in bvh_build()" in out
    sc = json.loads((tmp_path / "r.json").read_text())["scenes"][0]
    assert sc["verdict"] == "ERROR" and "segfault in bvh_build()" in sc["tracer"]["stderr"]
    err = ET.parse(tmp_path / "j.xml").getroot().find("testcase[@name='scene']/error")
    assert err is not None and err.get("type") == "SceneError"
    # A failure elsewhere in the run wins: FAIL exits 1 even beside an ERROR.
    crash.write_text("import subprocess, sys\n"
                     "if '02_sphere' in sys.argv[1]:\n    sys.exit(139)\n"
                     "sys.exit(subprocess.call([sys.executable, '-m', 'raycheck', 'render', sys.argv[1], '-o', "
                     "sys.argv[2], '-q']))\n")
    failing = _scene(tmp_path, "04_cube", references=["povray"], gates={"positions": {"povray": -1.0}})
    assert main(["suite", str(scene), str(failing), "-q", "--tracer", cmd]) == 1
    out = capsys.readouterr().out
    assert out.startswith("FAIL: 2 scenes: 0 passed, 1 failed, 0 incomplete, 1 errors")


def test_error_against_run_time_is_measured_for_a_report_or_on_request(tmp_path, capsys, povray_present):
    """Error against run time is a report's plot, not a gate: a plain run leaves it out (and says so),
    --error-vs-time or --report measure it, --no-error-vs-time leaves it out of a report too."""
    doc = yaml.safe_load((BUILTIN_SUITE / "02_sphere.yaml").read_text())
    doc["suite"].update(references=["povray"], error_vs_time=True)
    scene = tmp_path / "02_sphere.yaml"
    scene.write_text(yaml.safe_dump(doc))
    runs = {"plain": [], "asked": ["--error-vs-time"], "report": ["--report", str(tmp_path / "rep")],
            "report_without": ["--report", str(tmp_path / "rep2"), "--no-error-vs-time"]}
    got = {}
    for name, extra in runs.items():
        out = tmp_path / f"{name}.json"
        assert main(["suite", str(scene), "-q", "--json", str(out), *extra]) == 0, capsys.readouterr()
        sc = json.loads(out.read_text())["scenes"][0]
        got[name] = (bool(sc["error_vs_time"]), any(x["what"] == "error against run time" for x in sc["left_out"]))
    assert got == {"plain": (False, True), "asked": (True, False), "report": (True, False),
                   "report_without": (False, True)}
