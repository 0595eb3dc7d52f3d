"""docs/tracer-contract.md states numbers; each is recomputed here from the code so the page cannot drift."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from conftest import make_scene

from raycheck.exporters.canonical import camera_worked_example, pixel_direction
from raycheck.reports import gates
from raycheck.reports.suite import BUILTIN_SUITE
from raycheck.tracer import load_scene, render, scene_from_dict
from raycheck.tracer.errors import SceneError
from raycheck.tracer.probe import probe_ray
from raycheck.tracer.scene import DEFAULT_MATERIAL, RenderSettings

ROOT = Path(__file__).resolve().parents[1]
DOC = (ROOT / "docs" / "tracer-contract.md").read_text()


def test_worked_camera_example_is_the_codes():
    block = re.search(r"<!-- worked-example:begin.*?-->\n```\n(.*?)\n```\n<!-- worked-example:end -->", DOC, re.S)
    assert block, "the worked example block is missing from docs/tracer-contract.md"
    assert block.group(1) == camera_worked_example(load_scene(BUILTIN_SUITE / "02_sphere.yaml"))


def test_z_example_is_distance_not_t():
    scene = load_scene(BUILTIN_SUITE / "02_sphere.yaml")
    dl = float(np.linalg.norm(pixel_direction(scene, 0.5, 0.5)))
    assert f"Z = 5 × {dl:.10f} = {5 * dl:.10f}" in DOC
    frame = render(scene.with_camera(resolution=(24, 18)), aovs="all")
    p = np.stack([frame[f"P.{c}"] for c in "XYZ"], -1)
    hit = frame["id"] >= 0
    np.testing.assert_allclose(frame["Z"][hit], np.linalg.norm(p - np.asarray(scene.camera.eye), axis=-1)[hit],
                               rtol=1e-12)


def test_default_material_and_render_defaults():
    m, r = DEFAULT_MATERIAL, RenderSettings()
    text = (f"colour ({m.color[0]:g}, {m.color[1]:g}, {m.color[2]:g}), ambient {m.ambient:g}, "
            f"diffuse {m.diffuse:g}, specular {m.specular:g},\n  shininess {m.shininess:g}, reflect {m.reflect:g}, "
            f"transmit {m.transmit:g}, ior {m.ior:g}")
    assert text in DOC
    assert r.max_depth == 5 and r.samples == 1 and r.ambient_light == (1, 1, 1) and r.background == (0, 0, 0)
    assert r.adc_bailout == pytest.approx(1 / 255) and "`adc_bailout` 1/255" in DOC


def test_fov_with_half_width_is_rejected():
    doc = {"camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0], "fov": 40, "half_width": 0.5, "half_height": 0.5},
           "objects": [{"shape": "sphere"}]}
    with pytest.raises(SceneError, match="not both"):
        scene_from_dict(doc)


@pytest.mark.parametrize("n_spheres, expected", [(1, 0.25), (2, 0.0625)])
def test_filtered_shadow_through_a_slab_is_transmit_squared(n_spheres, expected):
    spheres = [{"shape": "sphere", "material": "glass",
                "transform": [{"scale": 0.4}, {"translate": [0, 1.0 + 1.0 * i, 0]}]} for i in range(n_spheres)]
    scene = make_scene([{"shape": "plane", "material": "m", "transform": [{"translate": [0, -1, 0]}]}] + spheres,
                       materials={"m": {"color": [1, 1, 1]},
                                  "glass": {"color": [1, 1, 1], "transmit": 0.5, "ior": 1.0}},
                       lights=[{"position": [0, 6, 0]}], render={"transparent_shadows": True},
                       camera={"eye": [0, 4, 6], "look_at": [0, -1, 0], "fov": 40, "resolution": [40, 30]})
    frame = render(scene, aovs="all")
    floor = frame["id"] == 0
    vals = np.unique(np.round(frame["lit.0"][floor], 12))
    assert expected in vals and set(vals) <= {expected, 0.25, 1.0}
    assert "0.5² = 0.25" in DOC and "0.5⁴" in DOC


def test_tir_weight_is_one():
    scene = make_scene([{"shape": "sphere", "material": "glass"}],
                       materials={"glass": {"color": [1, 1, 1], "ambient": 0, "diffuse": 0, "transmit": 0.9,
                                            "ior": 1.5, "reflect": 0.1}},
                       lights=[], render={"background": [0.2, 0.4, 0.6]})
    res = probe_ray(scene, [0.0, 0.9, 0.0], [1.0, 0.0, 0.0])  # from inside: sin 0.9 > 1/1.5
    root = res["tree"]
    (child,) = root["children"]
    assert child["kind"] == "total internal reflection"
    np.testing.assert_allclose(root["color"], child["color"], rtol=1e-12)  # local terms are 0: weight exactly 1
    assert "**weight 1**" in DOC


def test_tolerance_table_is_the_gate_registrys():
    from raycheck.reports.pipeline.tracer_contract import tolerance_table_markdown

    block = re.search(r"<!-- tolerances:begin.*?-->\n(.*?)\n<!-- tolerances:end -->", DOC, re.S)
    assert block, "the tolerance block is missing from docs/tracer-contract.md"
    assert block.group(1) == tolerance_table_markdown()
    # And the table reads the real thresholds: POV-Ray's float64 position gate is 1e-9 of the scene size.
    assert gates.DEFAULTS["positions"]["povray"] == 1e-9 and "| `positions` | 1e-09 |" in block.group(1)


def test_c_client_offset_is_as_documented():
    src = (ROOT / "tests" / "clients" / "c" / "rc_tracer.c").read_text()
    assert "1e-10 * (1.0 + maxabs(p))" in src and "1e-10 × (1 + max|P|)" in DOC
    n_lines = len(src.splitlines())
    m = re.search(r"about (\d+) lines of C99", DOC)
    assert m and abs(int(m.group(1)) - n_lines) <= 50
