"""reference.mitsuba.render_whitted: the Whitted light tree over Mitsuba's geometry, against our tracer.

An independent second reference for mirrors and glass: every ray of the tree is traced by Mitsuba
(float32 geometry, its own camera), the shading is our model. Target: <= 1e-4 absolute per channel
on the mirror and glass scenes of the default suite.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from conftest import require_reference

from raycheck.tracer import load_scene, render

SUITE = Path(__file__).resolve().parents[1] / "reports" / "suites" / "default"


@pytest.fixture(scope="module")
def mitsuba():
    return require_reference("mitsuba")


@pytest.fixture(autouse=True)
def _private_cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("RAYCHECK_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "mitsuba-whitted-cache"))


def _max_abs(scene, ref) -> float:
    ours = render(scene)
    return max(float(np.max(np.abs(np.asarray(ours[c], float) - ref.frame[c]))) for c in "RGB")


@pytest.mark.parametrize("name", ["13_mirror", "14_glass_sphere", "15_glass_tir"])
def test_whitted_matches_our_tracer_on_mirrors_and_glass(mitsuba, name):
    scene = load_scene(SUITE / f"{name}.yaml")
    ref = mitsuba.render_whitted(scene)
    assert ref.frame["R"].shape == tuple(reversed(scene.camera.resolution))
    err = _max_abs(scene, ref)
    assert err <= 1e-4, f"{name}: max abs error {err:.3g} against our tracer"
    # The tree really was followed (reflected / refracted generations), not just primary rays.
    rays = int(ref.notes[0].split()[0])
    assert rays > np.prod(scene.camera.resolution)


def test_whitted_sees_a_wrong_ior(mitsuba):
    # It can fail: glass whose ior differs by 3% moves the refracted image far beyond 1e-4.
    scene = load_scene(SUITE / "14_glass_sphere.yaml")
    mats = {k: (dataclasses.replace(m, ior=m.ior * 1.03) if m.transmit > 0 else m) for k, m in scene.materials.items()}
    wrong = dataclasses.replace(scene, materials=mats, objects=[_with_ior(o, 1.03) for o in scene.objects])
    assert _max_abs(scene, mitsuba.render_whitted(wrong)) > 1e-2


def _with_ior(node, factor):
    mat = node.material
    if mat is not None and mat.transmit > 0:
        mat = dataclasses.replace(mat, ior=mat.ior * factor)
    return dataclasses.replace(node, material=mat, children=[_with_ior(c, factor) for c in node.children])


def test_export_records_a_material_per_shape_key():
    from raycheck.exporters import mitsuba as mx

    scene = load_scene(SUITE / "17_csg_union.yaml")  # a red union whose cube child is blue
    exp = mx.to_dict(scene)
    by_leaf = {m["leaf"]: m for k, m in exp.shape_materials.items() if exp.shape_ids[k] == 1}
    leaves = scene.objects[1].leaves()
    assert set(by_leaf) == {l.leaf_index for l in leaves}
    for leaf in leaves:
        assert by_leaf[leaf.leaf_index]["color"] == list(leaf.material.color)
    assert {tuple(m["color"]) for m in by_leaf.values()} == {(0.9, 0.2, 0.15), (0.2, 0.35, 0.9)}
    assert set(exp.shape_materials) == set(exp.shape_ids)  # every shape key, plane tiles included


def test_whitted_honours_adc_bailout(mitsuba):
    # render.adc_bailout 0.9 ends the mirror's reflected branches (weight 0.85): both drop them alike.
    scene = load_scene(SUITE / "13_mirror.yaml")
    cut = dataclasses.replace(scene, render=dataclasses.replace(scene.render, adc_bailout=0.9))
    ref_cut = mitsuba.render_whitted(cut)
    assert _max_abs(cut, ref_cut) <= 1e-4
    ref = mitsuba.render_whitted(scene)
    assert max(float(np.max(np.abs(ref.frame[c] - ref_cut.frame[c]))) for c in "RGB") > 1e-2
    assert int(ref_cut.notes[0].split()[0]) == int(np.prod(scene.camera.resolution))  # no secondary rays
