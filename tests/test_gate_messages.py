"""Every gate's message shows the value and the threshold of the same metric, and names the allowance applied.

The gates are evaluated through their public objects (reports.gates.REGISTRY) on frames of our own tracer
against planted copies of them, so each gate both passes and fails here; no reference renderer is needed.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from raycheck.reports import gates as G
from raycheck.reports.suite import BUILTIN_SUITE
from raycheck.tracer import load_scene, render
from raycheck.tracer.imageio import stack_rgb


def _frames(name):
    scene = load_scene(BUILTIN_SUITE / f"{name}.yaml")
    ours = render(scene, aovs="all")
    return scene, ours, {k: np.array(v, copy=True) for k, v in ours.items()}


def _inputs(scene, ours, ref, reference="povray", **extra):
    comp = G.compare_frames(scene, ours, ref, scene_size=10.0,
                            relative_to="distance" if reference == "mitsuba" else "scene")
    return G.GateInputs(scene, reference, ours, ref, comp, "float64", extra)


def _check_message(g: G.GateResult):
    msg = g.message()
    assert msg.startswith(g.key)
    if g.value is not None:
        sym = {("<=", True): "<=", ("<=", False): ">", (">=", True): ">=", (">=", False): "<"}
        ok = g.value <= g.threshold if g.op == "<=" else g.value >= g.threshold
        label = "limit" if g.op == "<=" else "minimum"
        assert f"{g.metric} = {g.value:.3g} {sym[(g.op, ok)]} {label} {g.threshold:.3g}" in msg, msg
        assert (g.status == "pass") == ok or g.status == "incomplete"
    if g.allowance:
        assert f"[allowance: {g.allowance}]" in msg
    return msg


def test_geometry_gates_pass_clean_and_fail_planted():
    scene, ours, ref = _frames("09_shadow")
    for gate in (G.HITS, G.OBJECTS, G.POSITIONS, G.DEPTH, G.NORMALS):
        g = gate.evaluate(_inputs(scene, ours, ref))
        assert g.status == "pass", _check_message(g)
    bad = {k: np.array(v, copy=True) for k, v in ref.items()}
    hit = bad["id"] >= 0
    bad["P.X"] = np.where(hit, bad["P.X"] + 1e-3, bad["P.X"])
    bad["Z"] = np.where(hit, bad["Z"] * 1.001, bad["Z"])
    bad["N.Y"] = np.where(hit, bad["N.Y"] + 1e-3, bad["N.Y"])
    bad["id"] = np.where(bad["id"] == 0, 1, np.where(bad["id"] == 1, 0, bad["id"]))
    bad["id"][:5] = np.where(bad["id"][:5] >= 0, -1, 0)
    for gate in (G.HITS, G.OBJECTS):
        g = gate.evaluate(_inputs(scene, ours, bad))
        assert g.status == "fail" and g.worst_pixels, _check_message(g)
    bad["id"] = ref["id"]
    for gate in (G.POSITIONS, G.DEPTH, G.NORMALS):
        g = gate.evaluate(_inputs(scene, ours, bad))
        msg = _check_message(g)
        assert g.status == "fail" and g.worst_pixels, msg


def test_position_allowance_is_named():
    scene, ours, ref = _frames("02_sphere")
    inp = _inputs(scene, ours, ref)
    inp.extra["position_allowance"] = "float32 storage of P"
    g = G.POSITIONS.evaluate(inp)
    assert "[allowance: float32 storage of P]" in _check_message(g)
    inp.precision = "float32"
    g = G.POSITIONS.evaluate(inp)
    assert g.threshold == G.POSITIONS.float32["povray"] and "float32 precision class" in g.allowance
    _check_message(g)


def test_csg_message_compares_the_iou_with_its_minimum():
    scene, ours, ref = _frames("18_csg_lens")
    g = G.CSG.evaluate(_inputs(scene, ours, ref))
    assert g.status == "pass" and "Hausdorff" in g.metric
    _check_message(g)
    j = next(i for i, o in enumerate(scene.objects) if o.is_csg)
    bad = dict(ref)
    ids = np.array(ref["id"])
    rows = np.nonzero((ids == j).any(1))[0]
    ids[rows[: len(rows) // 2]] = np.where(ids[rows[: len(rows) // 2]] == j, -1, ids[rows[: len(rows) // 2]])
    bad["id"] = ids
    g = G.CSG.evaluate(_inputs(scene, ours, bad))
    msg = _check_message(g)
    assert g.status == "fail" and g.op == ">=" and g.threshold == G.CSG_MIN_IOU["povray"]
    assert re.search(r"silhouette IoU of .* = 0\.\d+ < minimum 0\.99", msg), msg


def test_shadow_and_shading_messages():
    scene, ours, ref = _frames("09_shadow")
    occluded = np.stack([np.asarray(ours[f"lit.{k}"]) < 1 - 1e-9 for k in range(len(scene.lights))], -1)
    g = G.SHADOWS.evaluate(_inputs(scene, ours, ref, occluded=occluded))
    assert g.status == "pass"
    _check_message(g)
    g = G.SHADOWS.evaluate(_inputs(scene, ours, ref, occluded=~occluded))
    assert g.status == "fail" and g.worst_pixels
    _check_message(g)
    rgb = stack_rgb(ours)
    for reference in ("povray", "mitsuba"):
        inp = _inputs(scene, ours, ref, reference, ours_rgb=rgb, ref_rgb=rgb * 1.01,
                      region=np.ones(rgb.shape[:2], bool))
        g = G.SHADING.evaluate(inp)
        msg = _check_message(g)
        assert g.status == "fail" and "of pixels may exceed the per-pixel tolerance" in g.allowance, msg


def test_tlist_message_and_minimum():
    scene, ours, ref = _frames("18_csg_lens")
    a = [np.array([[1.0, 2.0]]), np.array([[1.5, 3.0]])]
    b = [np.array([[1.0, 2.0 + 1e-6]]), np.array([[1.5, 3.0]])]
    step = {1: np.array([1e-4, 1e-4])}
    g = G.CSG_TLISTS.evaluate(_inputs(scene, ours, ref, ours_lists={1: a}, ref_lists={1: b}, step=step))
    assert g.status == "fail" and g.pixels == 2
    _check_message(g)
    g = G.CSG_TLISTS.evaluate(_inputs(scene, ours, ref, ours_lists={1: a}, ref_lists={1: a}, step=step))
    assert g.status == "pass"
    g = G.CSG_TLISTS.evaluate(_inputs(scene, ours, ref, ours_lists={1: []}, ref_lists={1: []}, step={1: []}))
    assert g.status == "incomplete" and "(compared 0 rays, fewer than the minimum 1)" in _check_message(g)


@pytest.mark.parametrize("name", sorted(G.REGISTRY))
def test_every_gate_is_declared(name):
    gate = G.REGISTRY[name]
    assert gate.name == name and gate.references and gate.min_pixels >= 1 and gate.doc
    assert set(gate.thresholds) <= set(gate.references)
    assert f"| `{name}` |" in G.gates_markdown()
