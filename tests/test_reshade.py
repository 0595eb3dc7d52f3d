"""reports.diagnosis.reshade: a planted shading convention is named exactly; an honest frame names none.

Conventions are planted in our own tracer by tests/mutants/mutant_tracer.py, run as a separate
process exactly as the ``--tracer`` command runs it (float64 .npyd frames; the named convention
mutants, the older source mutants that write the same mistakes by hand, and ``conventions:K=V,...``
pairs). The reference is our unmodified tracer (its geometry, lit verdicts and image), so these
tests need no renderer; ``test_suite_names_the_convention_everywhere`` runs the whole pipeline
against POV-Ray (``raycheck suite --tracer``) and reads the console, JSON, HTML and summary.md.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import require_reference

from raycheck.reports.diagnosis import likely_causes
from raycheck.reports.diagnosis.reshade import ALTERNATIVES, DOCS_PAGE, explain_shading, relevant_alternatives, reshade
from raycheck.reports.gates.shading import shading_errors
from raycheck.reports.suite import BUILTIN_SUITE
from raycheck.tracer import load_scene, render
from raycheck.tracer.shading import DOCUMENTED, Conventions, decode, encode

ROOT = Path(__file__).resolve().parent.parent
MUTANT = Path(__file__).resolve().parent / "mutants" / "mutant_tracer.py"
FAILED = ["shading[povray]"]

# A glass ball that also reflects (no suite scene has reflect and transmit on one material).
GLASS_MIRROR = ("camera: {eye: [0, 1.2, 6], look_at: [0, 0.2, 0], fov: 40, resolution: [48, 36]}\n"
                "lights: [{position: [3, 5, 4]}]\n"
                "materials:\n"
                "  glass: {color: [0.9, 0.95, 1.0], ambient: 0.05, diffuse: 0.1, reflect: 0.2, transmit: 0.7, "
                "ior: 1.5}\n"
                "  floor: {color: [0.8, 0.5, 0.3], diffuse: 0.8}\n"
                "objects:\n  - {shape: sphere, material: glass, transform: [{translate: [0, 0.5, 0]}]}\n"
                "  - {shape: plane, material: floor, transform: [{translate: [0, -0.5, 0]}]}\n")


def _small(tmp_path, name, res=(48, 36)) -> Path:
    if name == "glass_mirror":
        p = tmp_path / "glass_mirror.yaml"
        p.write_text(GLASS_MIRROR)
        return p
    doc = yaml.safe_load((BUILTIN_SUITE / f"{name}.yaml").read_text())
    doc["camera"]["resolution"] = list(res)
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(doc))
    for mesh in BUILTIN_SUITE.glob("*.ply"):  # files a scene names, beside it
        (tmp_path / mesh.name).write_bytes(mesh.read_bytes())
    return p


def _mutant(bug, path: Path, tmp_path) -> dict:
    from raycheck.tracer.imageio import read_npyd

    out = tmp_path / "mutant.npyd"
    r = subprocess.run([sys.executable, str(MUTANT), bug, str(path), "-o", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return read_npyd(out)


# planted bug -> (scene that shows it, the alternatives the diagnosis must name, fitted exponent scale or None)
SINGLES = {
    "blinn": ("02_sphere", ("blinn",), 1.0),  # the source mutant: Blinn with the same exponent
    "blinn_exponent4": ("09_shadow", ("blinn",), 4.0),
    "exponent_doubled": ("02_sphere", ("exponent",), 2.0),
    "ambient_missing": ("09_shadow", ("ambient_absent",), None),  # source mutant
    "ambient_uncoloured": ("09_shadow", ("ambient_uncoloured",), None),
    "ambient_absent_in_shadow": ("09_shadow", ("ambient_absent_in_shadow",), None),
    "local_unweighted": ("16_filtered_shadows", ("local_unweighted",), None),
    "highlight_weighted": ("32_refraction_lens", ("highlight_weighted",), None),
    "weights_swapped": ("14_glass_sphere", ("weights_swapped",), None),
    "conserve_energy": ("glass_mirror", ("conserve_energy",), None),
    "fresnel": ("36_depth_limit_mirrors", ("fresnel",), None),
    "tir_ignored": ("15_glass_tir", ("tir_dropped",), None),  # source mutant
    "tir_filtered": ("15_glass_tir", ("tir_filtered",), None),
    "ior_inverted": ("32_refraction_lens", ("ior_inverted",), None),  # source mutant
    "srgb_output": ("02_sphere", ("srgb",), None),
    "gamma22_output": ("09_shadow", ("gamma22",), None),
}
PAIRS = {
    "conventions:highlight=blinn,ambient=absent": ("09_shadow", ("blinn", "ambient_absent")),
    "conventions:exponent_scale=3,encoding=srgb": ("02_sphere", ("exponent", "srgb")),
    "conventions:tir=dropped,ambient=uncoloured": ("15_glass_tir", ("ambient_uncoloured", "tir_dropped")),
    "conventions:local_weight=none,highlight=blinn": ("29_occluder_beyond_light_filtered",
                                                       ("blinn", "local_unweighted")),
    "conventions:ior=inverted,encoding=gamma22": ("32_refraction_lens", ("ior_inverted", "gamma22")),
    "conventions:ray_weights=conserve_energy,ambient=absent_in_shadow": (
        "glass_mirror", ("ambient_absent_in_shadow", "conserve_energy")),
}


def _named(bug, name, tmp_path):
    p = _small(tmp_path, name)
    scene = load_scene(p)
    honest = render(scene, aovs="all")
    frame = _mutant(bug, p, tmp_path)
    found = explain_shading(scene, frame, {"povray": honest}, FAILED)
    return scene, honest, frame, found


@pytest.mark.parametrize("bug", list(SINGLES))
def test_a_planted_convention_is_named(tmp_path, bug):
    name, keys, scale = SINGLES[bug]
    scene, honest, frame, found = _named(bug, name, tmp_path)
    assert found is not None, f"{bug} on {name}: nothing named"
    assert tuple(sorted(found.keys)) == tuple(sorted(keys)), f"{bug}: named {found.keys}"
    assert found.explained >= 0.95 and found.kept >= 0.95
    if scale is not None:
        assert found.conventions.exponent_scale == pytest.approx(scale, rel=0.02)
    line = found.line()
    assert line.startswith("shading convention: ") and "\n" not in line
    assert f"{DOCS_PAGE}#" in line and "failing pixels" in line
    # The alternative's image is the tracer's, within the gate's tolerance, almost everywhere.
    assert found.image.shape == (36, 48, 3)
    assert np.mean(shading_errors(scene, "povray", np.stack([frame[c] for c in "RGB"], -1), found.image)[0] <= 1) > 0.95
    # The honest frame of the same scene names nothing.
    assert explain_shading(scene, honest, {"povray": honest}, FAILED) is None


@pytest.mark.parametrize("bug", list(PAIRS))
def test_a_planted_pair_is_named(tmp_path, bug):
    name, keys = PAIRS[bug]
    _, _, _, found = _named(bug, name, tmp_path)
    assert found is not None, f"{bug} on {name}: nothing named"
    assert tuple(sorted(found.keys)) == tuple(sorted(keys)), f"{bug}: named {found.keys}"


def test_every_alternative_is_planted_and_documented():
    planted = {k for _, keys, _ in SINGLES.values() for k in keys} | {k for _, keys in PAIRS.values() for k in keys}
    assert planted == {a.key for a in ALTERNATIVES}
    text = (ROOT / DOCS_PAGE).read_text()
    for a in ALTERNATIVES:
        assert f'<a id="{a.anchor}"></a>' in text, a.anchor


def test_the_documented_model_is_the_default():
    assert Conventions() == DOCUMENTED and DOCUMENTED.changes() == {}
    assert Conventions(highlight="blinn").changes() == {"highlight": "blinn"}
    x = np.linspace(0, 2, 50)[:, None].repeat(3, 1)
    for enc in ("linear", "srgb", "gamma22"):
        assert np.allclose(decode(encode(x, enc), enc), x)


@pytest.mark.parametrize("name", sorted(p.stem for p in BUILTIN_SUITE.glob("*.yaml")))
def test_honest_frames_trigger_no_alternative(tmp_path, name):
    # Every default-suite scene: re-shading the reference's geometry under the documented
    # model gives the reference's image, and the honest frame is explained by nothing.
    p = _small(tmp_path, name, res=(32, 24))
    scene = load_scene(p)
    honest = render(scene, aovs="all")
    assert explain_shading(scene, honest, {"povray": honest}, FAILED) is None
    geo = {"id": honest["id"], "P": np.stack([honest[f"P.{c}"] for c in "XYZ"], -1),
           "N": np.stack([honest[f"N.{c}"] for c in "XYZ"], -1)}
    img = reshade(scene, DOCUMENTED, geo)
    units = shading_errors(scene, "povray", img, np.stack([honest[c] for c in "RGB"], -1))[0]
    assert np.mean(units[honest["id"] >= 0] <= 1.0) >= 0.99


def test_an_unexplained_residual_gets_no_guess(tmp_path):
    # Inverse-square falloff ignored: a real shading bug, but no convention of the list.
    p = _small(tmp_path, "30_falloff_near_light")
    scene = load_scene(p)
    honest = render(scene, aovs="all")
    bug = _mutant("falloff_ignored", p, tmp_path)
    assert explain_shading(scene, bug, {"povray": honest}, FAILED) is None
    assert not any(c.startswith("shading convention") for c in likely_causes(scene, bug, {"povray": honest}, FAILED))
    # One object's colour 10% off: no alternative changes only that.
    q = _small(tmp_path, "09_shadow")
    scene = load_scene(q)
    honest = render(scene, aovs="all")
    off = dict(honest)
    sel = honest["id"] == 0
    for c in "RGB":
        off[c] = np.where(sel, honest[c] * 0.9, honest[c])
    assert sel.sum() > 50
    assert explain_shading(scene, off, {"povray": honest}, FAILED) is None


def test_only_shading_failures_on_good_geometry_are_explained(tmp_path):
    p = _small(tmp_path, "09_shadow")
    scene = load_scene(p)
    honest = render(scene, aovs="all")
    bug = _mutant("ambient_missing", p, tmp_path)
    assert explain_shading(scene, bug, {"povray": honest}, []) is None
    assert explain_shading(scene, bug, {"povray": honest}, FAILED + ["positions[povray]"]) is None
    assert explain_shading(scene, bug, {"povray": honest}, FAILED).keys == ("ambient_absent",)


def test_relevance_follows_the_materials(tmp_path):
    opaque = load_scene(_small(tmp_path, "09_shadow"))
    glass = load_scene(_small(tmp_path, "15_glass_tir"))
    assert "tir_dropped" not in relevant_alternatives(opaque) and "blinn" in relevant_alternatives(opaque)
    assert {"tir_dropped", "ior_inverted"} <= set(relevant_alternatives(glass))


def test_suite_names_the_convention_everywhere(tmp_path):
    """Through ``raycheck suite --tracer``: console line, JSON record, HTML images, summary.md."""
    require_reference("povray")
    scenes = [BUILTIN_SUITE / "02_sphere.yaml", BUILTIN_SUITE / "15_glass_tir.yaml"]
    tracer = f"{sys.executable} {MUTANT} conventions:highlight=blinn,tir=dropped {{scene}} -o {{out}}"
    out = tmp_path / "r.json"
    r = subprocess.run([sys.executable, "-m", "raycheck", "suite", *map(str, scenes), "--tracer", tracer,
                        "--json", str(out), "--report", str(tmp_path / "rep")],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 1, r.stderr[-2000:]
    console = r.stdout + r.stderr
    assert re.search(r"likely cause: shading convention: the highlight uses the half-vector", console), console
    assert "likely cause: shading convention: total internal reflection adds nothing" in console
    res = {s["name"]: s for s in json.loads(out.read_text())["scenes"]}
    assert res["02_sphere"]["metrics"]["reshade"]["alternatives"] == ["blinn"]
    assert res["15_glass_tir"]["metrics"]["reshade"]["alternatives"] == ["tir_dropped"]
    for s in res.values():
        assert {"reshade_ours", "reshade_povray", "reshade_alternative"} <= set(s["images"])
        assert any(c.startswith("shading convention") for c in s["likely_causes"])
    html = (tmp_path / "rep" / "index.html").read_text()
    assert "Re-shaded under the likely shading convention" in html
    assert "shading convention: total internal reflection adds nothing" in (tmp_path / "rep" / "summary.md").read_text()


def test_the_mutation_matrix_table_matches_these_tests():
    # docs/mutation-matrix.md's "which likely cause names which planted mistake" rows (NAMED_BY).
    sys.path.insert(0, str(MUTANT.parent))
    from mutant_tracer import MUTANTS, NAMED_BY

    for bug, (how, name, _, tests) in NAMED_BY.items():
        assert bug in MUTANTS
        if "re-shading" in how:
            assert "test_reshade" in tests and bug in SINGLES, bug
            assert SINGLES[bug][1][0] == name.split(";")[-1].split()[0].strip(), bug
    assert "## Which likely cause names which planted mistake" in (ROOT / "docs" / "mutation-matrix.md").read_text()


def test_the_pipeline_hook_never_costs_the_verdict(tmp_path):
    # A reference whose arrays cannot be read: the hook records the error and adds no cause.
    from types import SimpleNamespace

    from raycheck.reports.pipeline.reshading import add_shading_convention

    p = _small(tmp_path, "09_shadow")
    scene = load_scene(p)
    honest = render(scene, aovs="all")
    rgb = np.stack([honest[c] for c in "RGB"], -1)
    broken = SimpleNamespace(frame={"id": honest["id"], "P.X": np.zeros(3), "P.Y": 0, "P.Z": 0, "N.X": 0,
                                    "N.Y": 0, "N.Z": 0},
                             shaded=rgb, occluded=None, shaded_ours=rgb)
    res = SimpleNamespace(likely_causes=[], metrics={}, timings={})
    out = SimpleNamespace(rgb={})
    add_shading_convention(res, out, scene, honest, {"povray": broken}, FAILED)
    assert res.likely_causes == [] and "error" in res.metrics["reshade"] and out.rgb == {}
    # Without a failed shading gate the hook does nothing at all.
    res = SimpleNamespace(likely_causes=[], metrics={}, timings={})
    add_shading_convention(res, out, scene, honest, {"povray": broken}, ["positions[povray]"])
    assert res.metrics == {} and res.timings == {}
