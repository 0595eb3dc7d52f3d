"""reports.diagnosis.rules: one test per likely-cause rule, against frames of our tracer with the bug planted.

Planted bugs come from tests/mutants/mutant_tracer.py (run as a separate
process, as an external tracer would be, writing float64 .npyd frames); the
reference frame is our unmodified tracer. Every test also checks that the
honest frame triggers no rule at all, so a rule that fires on anything fails.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import yaml

from raycheck.reports.diagnosis import RULES, likely_causes
from raycheck.reports.suite import BUILTIN_SUITE
from raycheck.tracer import load_scene, render
from raycheck.tracer.imageio import read_npyd

MUTANT = Path(__file__).resolve().parent / "mutants" / "mutant_tracer.py"
FAILED = ["positions[povray]", "shading[povray]", "shadows[povray]"]


def _small(tmp_path, name, res=(48, 36), **changes) -> Path:
    doc = yaml.safe_load((BUILTIN_SUITE / f"{name}.yaml").read_text())
    doc["camera"]["resolution"] = list(res)
    for k, v in changes.items():
        doc.setdefault(k, {}).update(v) if isinstance(v, dict) else doc.__setitem__(k, v)
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(doc))
    return p


def _mutant(bug, path: Path, tmp_path) -> dict:
    out = tmp_path / f"{bug}.npyd"
    r = subprocess.run([sys.executable, str(MUTANT), bug, str(path), "-o", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return read_npyd(out)


def _check(path, bug_frame, expect, *, failed=FAILED, refs_from=None):
    scene = load_scene(path)
    honest = refs_from if refs_from is not None else render(scene, aovs="all")
    refs = {"povray": honest}
    assert likely_causes(scene, honest, refs, failed) == [], "the honest frame must trigger no rule"
    causes = likely_causes(scene, bug_frame, refs, failed)
    assert any(c.startswith(expect) for c in causes), causes
    assert all("\n" not in c for c in causes)
    return causes


def test_no_failure_no_cause(tmp_path):
    p = _small(tmp_path, "09_shadow")
    scene = load_scene(p)
    assert likely_causes(scene, _mutant("pixel_corners", p, tmp_path), {"povray": render(scene, aovs="all")}, []) == []


def test_half_pixel_shift(tmp_path):
    p = _small(tmp_path, "09_shadow")
    causes = _check(p, _mutant("pixel_corners", p, tmp_path), "pixel centres or half-pixel shift")
    assert "-0.5 columns and -0.5 rows" in causes[0]


def test_mirrored_rows(tmp_path):
    p = _small(tmp_path, "09_shadow")
    _check(p, _mutant("rows_flipped", p, tmp_path), "row order or handedness")


def test_field_of_view_zoom(tmp_path):
    p = _small(tmp_path, "09_shadow")
    _check(p, _mutant("camera_fov_vertical", p, tmp_path), "field of view or W/H convention")


def test_z_along_the_unnormalised_ray(tmp_path):
    p = _small(tmp_path, "02_sphere")
    _check(p, _mutant("z_unnormalised", p, tmp_path), "Z along the unnormalised ray", failed=["z[povray]"])


def test_normals_by_m_inverse(tmp_path):
    # M^-1 and M^-T differ only where the linear part is not symmetric (a shear, a rotated scale).
    p = _small(tmp_path, "24_shear_matrix")
    _check(p, _mutant("normals_inverse", p, tmp_path), "normals transformed by M^-1", failed=["normals[povray]"])
    # On a uniformly scaled sphere the same bug changes nothing, and the rule stays silent.
    q = _small(tmp_path, "02_sphere")
    frame = _mutant("normals_inverse", q, tmp_path)
    scene = load_scene(q)
    assert not any("M^-1" in c for c in likely_causes(scene, frame, {"povray": render(scene, aovs="all")},
                                                       ["normals[povray]"]))


def test_feelers_past_the_light(tmp_path):
    # A light between the floor and a ball above it: only an unbounded feeler sees the ball.
    p = tmp_path / "beyond.yaml"
    p.write_text("camera: {eye: [0, 3, 8], look_at: [0, 0, 0], fov: 50, resolution: [48, 36]}\n"
                 "lights: [{position: [0, 2, 0]}]\n"
                 "objects:\n  - {shape: plane, transform: [{translate: [0, -1, 0]}]}\n"
                 "  - {shape: sphere, transform: [{scale: 1.2}, {translate: [0, 4.5, 0]}]}\n")
    bug = _mutant("feelers_past_light", p, tmp_path)
    _check(p, bug, "shadow feelers not limited to the light distance", failed=["shadows[povray]"])
    # Without the reference's shadow verdicts, the segment is traced by raycheck itself.
    scene = load_scene(p)
    honest = render(scene, aovs="all")
    geo_only = {k: v for k, v in honest.items() if not k.startswith("lit.")}
    assert likely_causes(scene, honest, {"povray": geo_only}, ["shadows[povray]"]) == []
    assert any(c.startswith("shadow feelers") for c in likely_causes(scene, bug, {"povray": geo_only},
                                                                      ["shadows[povray]"]))


def test_grazing_light_shadow_offset(tmp_path):
    # The float32 pattern: hit points rounded into the surface shadow themselves where light grazes.
    p = _small(tmp_path, "02_sphere")
    scene = load_scene(p)
    honest = render(scene, aovs="all")
    bug = dict(honest)
    n = np.stack([honest[f"N.{c}"] for c in "XYZ"], -1)
    pts = np.stack([honest[f"P.{c}"] for c in "XYZ"], -1)
    to_l = np.asarray(scene.lights[0].position) - pts
    nl = np.einsum("...i,...i", n, to_l) / np.linalg.norm(to_l, axis=-1)
    bug["lit.0"] = np.where((honest["id"] >= 0) & (nl > 0) & (nl < 0.03), 0.0, honest["lit.0"])
    assert (bug["lit.0"] != honest["lit.0"]).sum() >= 3
    _check(p, bug, "shadow-ray offset", failed=["shadows[povray]"])


def test_ambient_missing(tmp_path):
    p = _small(tmp_path, "09_shadow")
    _check(p, _mutant("ambient_missing", p, tmp_path), "ambient term missing", failed=["shading[povray]"])


def test_float32_arithmetic(tmp_path):
    p = _small(tmp_path, "03_ellipsoid_seed")
    scene = load_scene(p)
    f32 = render(scene.with_render(precision="float32"), aovs="all")
    _check(p, f32, "float32 arithmetic", failed=["positions[povray]"])
    # With a Mitsuba geometry gate failing too, it is not (only) float32.
    assert not any(c.startswith("float32") for c in likely_causes(scene, f32, {"povray": render(scene, aovs="all")},
                                                                  ["positions[povray]", "positions[mitsuba]"]))


def test_depth_limit_returns_background(tmp_path):
    p = tmp_path / "mirrors.yaml"
    p.write_text("camera: {eye: [0, 0, 6], look_at: [0, 0, 0], fov: 40, resolution: [40, 30]}\n"
                 "render: {max_depth: 2, background: [0.2, 0.3, 0.5]}\n"
                 "lights: [{position: [2, 3, 5]}]\n"
                 "materials: {m: {color: [0.8, 0.8, 0.8], reflect: 0.7, diffuse: 0.3}}\n"
                 "objects:\n  - {shape: sphere, material: m, transform: [{translate: [-1.05, 0, 0]}]}\n"
                 "  - {shape: sphere, material: m, transform: [{translate: [1.05, 0, 0]}]}\n")
    _check(p, _mutant("depth_background", p, tmp_path), "depth limit returns background",
           failed=["shading[povray]"])


def test_every_rule_has_a_test():
    tested = {"camera", "z_unnormalised", "normals_inverse", "feelers_past_light", "grazing_offset",
              "ambient_missing", "float32", "depth_background"}
    assert set(RULES) == tested


def test_reference_objects_are_merged_into_frames(tmp_path):
    # The pipeline keeps a reference's oracle frame, shaded render and shadow verdicts apart.
    from types import SimpleNamespace

    p = _small(tmp_path, "09_shadow")
    scene = load_scene(p)
    honest = render(scene, aovs="all")
    geo = {k: honest[k] for k in honest if k[0] in "ZPNi"}
    ref = SimpleNamespace(frame=geo, shaded=np.stack([honest[c] for c in "RGB"], -1),
                          occluded=(honest["lit.0"] < 0.5)[..., None])
    bug = _mutant("ambient_missing", p, tmp_path)
    assert any(c.startswith("ambient term missing") for c in likely_causes(scene, bug, {"povray": ref},
                                                                            ["shading[povray]"]))
    assert likely_causes(scene, honest, {"povray": ref}, ["shading[povray]"]) == []
