"""Adaptive depth control and the per-render limits (issue 12, item 3).

A path whose weight (the product of the reflect / transmit factors along it)
falls below ``render.adc_bailout`` (default 1/255, POV-Ray's) ends in black.
Checked against closed forms (two facing mirrors, a stack of transmitting
planes), against POV-Ray, and on the 64-deep cavity that used to take
minutes.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from conftest import require_reference

from raycheck.tracer import RenderStats, render, scene_from_dict
from raycheck.tracer.errors import RenderError
from raycheck.tracer.spec import LIMITS

AMBIENT = 0.3
COLOR = [0.8, 0.6, 0.4]


def _camera(res=(4, 4)):
    return {"eye": [0, 0, 0.25], "look_at": [0, 0, -1], "half_width": 0.05, "half_height": 0.05,
            "resolution": list(res)}


def mirrors(kr: float, *, adc=None, max_depth=64) -> dict:
    """The camera between two facing mirror planes z = -1 and z = 1: every ray bounces forever."""
    render_ = {"max_depth": max_depth, "background": [0, 0, 0]}
    if adc is not None:
        render_["adc_bailout"] = adc
    return {"camera": _camera(), "render": render_, "lights": [],
            "materials": {"m": {"color": COLOR, "ambient": AMBIENT, "diffuse": 0, "specular": 0,
                                "reflect": kr}},
            "objects": [{"shape": "plane", "material": "m", "transform": [{"rotate": [90, 0, 0]},
                                                                         {"translate": [0, 0, -1]}]},
                        {"shape": "plane", "material": "m", "transform": [{"rotate": [-90, 0, 0]},
                                                                         {"translate": [0, 0, 1]}]}]}


def slabs(kt: float, n: int, *, adc=None) -> dict:
    """``n`` thin transmitting boxes (ior 1) one behind the other: each crossing multiplies the weight by kt."""
    render_ = {"max_depth": 8, "background": [0, 0, 0]}
    if adc is not None:
        render_["adc_bailout"] = adc
    objs = [{"shape": "cube", "material": "m", "transform": [{"scale": [5, 5, 0.01]},
                                                            {"translate": [0, 0, -1 - 0.1 * i]}]}
            for i in range(n)]
    return {"camera": _camera(), "render": render_, "lights": [],
            "materials": {"m": {"color": COLOR, "ambient": AMBIENT, "diffuse": 0, "specular": 0, "transmit": kt,
                                "ior": 1.0}},
            "objects": objs}


def _bounces(k: float, adc: float, limit: int) -> int:
    """Rays traced along a path whose weight is multiplied by k per step: weight k^j >= adc, j < limit."""
    j = 0
    while j < limit and k ** j >= adc:
        j += 1
    return j


@pytest.mark.parametrize("adc", [None, 0.01, 0.0])
def test_mirrors_follow_the_bailout(adc):
    kr = 0.5
    frame = render(scene_from_dict(mirrors(kr, adc=adc)))
    n = _bounces(kr, 1 / 255 if adc is None else adc, 64)
    assert n == {None: 8, 0.01: 7, 0.0: 64}[adc]  # 0.5^8 = 1/256 < 1/255: the 9th ray is dropped
    for c, col in zip("RGB", COLOR, strict=True):
        expected = AMBIENT * col * sum(kr ** j for j in range(n))
        np.testing.assert_allclose(frame[c], expected, rtol=1e-12)


@pytest.mark.parametrize("adc", [None, 0.0])
def test_transmission_follows_the_bailout(adc):
    kt, n_slabs = 0.5, 12
    frame = render(scene_from_dict(slabs(kt, n_slabs, adc=adc)))
    # Each box is two crossings; the ray meeting surface j has weight kt^j.
    n = _bounces(kt, 1 / 255 if adc is None else adc, 2 * n_slabs)
    assert n == (8 if adc is None else 24)
    for c, col in zip("RGB", COLOR, strict=True):
        expected = AMBIENT * (1 - kt) * col * sum(kt ** j for j in range(n))
        np.testing.assert_allclose(frame[c], expected, rtol=1e-12)


def test_bailout_matches_povray():
    """Both renderers end the same paths: with and without the bailout (0.5^8 = 1/256 costs ~25 LSB here)."""
    povray = require_reference("povray")
    for adc, depth in ((None, 64), (0.0, 14)):
        scene = scene_from_dict(mirrors(0.5, adc=adc, max_depth=depth))
        ours = render(scene)
        ref = povray.render(scene)
        for c in "RGB":
            assert np.abs(ours[c] - ref.frame[c]).max() <= 1.5 / 65535, (adc, c)
    # The two settings differ by far more than the tolerance, so the check above can fail.
    a = render(scene_from_dict(mirrors(0.5, max_depth=14)))["R"]
    b = render(scene_from_dict(mirrors(0.5, adc=0.0, max_depth=14)))["R"]
    assert np.abs(a - b).min() > 10 / 65535


def cavity() -> dict:
    """Nested spheres, reflect 0.5 and transmit 0.5, max_depth 64, 64 x 48 pixels (issue 12's cavity)."""
    shell = {"color": [0.8, 0.6, 0.4], "ambient": 0.1, "diffuse": 0.5, "specular": 0.3, "shininess": 30,
             "reflect": 0.5, "transmit": 0.5, "ior": 1.3}
    return {"camera": {"eye": [0, 0.5, 9], "look_at": [0, 0, 0], "fov": 45, "resolution": [64, 48]},
            "render": {"max_depth": 64}, "lights": [{"position": [4, 7, 5], "color": [0.9, 0.9, 0.9]}],
            "materials": {"shell": shell, "core": {"color": [0.9, 0.2, 0.15], "ambient": 0.1, "diffuse": 0.7}},
            "objects": [{"shape": "sphere", "material": "shell", "transform": [{"scale": r}]}
                        for r in (3.2, 2.4, 1.6, 0.8)]
            + [{"shape": "sphere", "material": "core", "transform": [{"scale": 0.3}]}]}


def test_deep_cavity_renders_within_the_limits(monkeypatch):
    """max_depth 64 stays valid; the light tree is bounded by the bailout, not by 2^64."""
    monkeypatch.setitem(LIMITS, "render_seconds", 60)
    stats = RenderStats()
    frame = render(scene_from_dict(cavity()), stats=stats)
    assert all(np.isfinite(frame[c]).all() for c in "RGB")
    # A path has at most 8 rays (weights 0.5^0 .. 0.5^7 >= 1/255): at most 2^8 - 1 per pixel, plus feelers.
    traced = sum(v for k, v in stats.rays.items() if k != "shadow")
    assert traced <= 64 * 48 * (2 ** 8 - 1)
    assert frame["R"].max() > 0.05


def test_deep_cavity_renders_with_povray():
    povray = require_reference("povray")
    ref = povray.render(scene_from_dict(cavity()), timeout=60, no_cache=True)
    assert ref.frame["R"].max() > 0.05


def test_work_and_time_limits_give_one_line_errors(monkeypatch):
    doc = cavity()
    doc["camera"]["resolution"] = [16, 12]
    scene = scene_from_dict(copy.deepcopy(doc))
    monkeypatch.setenv("RAYCHECK_THREADS", "1")
    monkeypatch.setitem(LIMITS, "render_rays", 5000)
    with pytest.raises(RenderError, match=r"more than 5000 rays .*render\.adc_bailout") as e:
        render(scene)
    assert "\n" not in str(e.value)
    monkeypatch.setitem(LIMITS, "render_rays", 10 ** 12)
    monkeypatch.setitem(LIMITS, "render_seconds", 0)
    with pytest.raises(RenderError, match=r"longer than 0 s"):
        render(scene)


def test_bad_bailout_is_refused(tmp_path):
    from raycheck.tracer.errors import SceneError

    doc = mirrors(0.5)
    doc["render"]["adc_bailout"] = -0.1
    with pytest.raises(SceneError, match=r"render\.adc_bailout"):
        scene_from_dict(doc)
    doc["render"]["adc_bailout"] = math.nan
    with pytest.raises(SceneError, match=r"render\.adc_bailout"):
        scene_from_dict(doc)
