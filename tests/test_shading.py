"""Shading, shadows, reflection, refraction and depth against closed forms."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import make_scene

from raycheck.tracer import RenderStats, make_plan, primary_rays, render
from raycheck.tracer.probe import probe_ray

MAT = {"color": [0.8, 0.6, 0.4], "ambient": 0.1, "diffuse": 0.7, "specular": 0.3, "shininess": 20}


def _sphere_hits(o, d, centre=(0, 0, 0), r=1.0):
    """Closed-form nearest t of rays against one sphere (inf on a miss)."""
    f = o - np.asarray(centre)
    a = np.einsum("ij,ij->i", d, d)
    b = np.einsum("ij,ij->i", f, d)
    c = np.einsum("ij,ij->i", f, f) - r * r
    disc = b * b - a * c
    t = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / a, np.inf)
    return np.where(t > 0, t, np.inf)


@pytest.mark.parametrize("falloff", ["none", "inverse_square"])
def test_lit_sphere_matches_closed_form(falloff):
    light = np.array([3.0, 4.0, 5.0])
    lc = np.array([0.9, 0.8, 1.0])
    scene = make_scene([{"shape": "sphere", "material": "m"}], materials={"m": MAT},
                       lights=[{"position": light.tolist(), "color": lc.tolist(), "falloff": falloff}],
                       render={"ambient_light": [0.5, 0.6, 0.7], "background": [0.1, 0.2, 0.3]})
    frame = render(scene)
    o, d = primary_rays(scene)
    t = _sphere_hits(o, d)
    hit = np.isfinite(t)
    p = o[hit] + t[hit, None] * d[hit]
    n = p / np.linalg.norm(p, axis=1, keepdims=True)
    D = d[hit] / np.linalg.norm(d[hit], axis=1, keepdims=True)
    L = light - p
    dist = np.linalg.norm(L, axis=1)
    L /= dist[:, None]
    nl = np.einsum("ij,ij->i", n, L)
    C = np.array(MAT["color"])
    Lc = lc[None, :] / (dist[:, None] ** 2 if falloff == "inverse_square" else 1.0)
    R = D - 2 * np.einsum("ij,ij->i", D, n)[:, None] * n
    c = np.maximum(np.einsum("ij,ij->i", R, L), 0)
    lit = nl >= 1e-10
    expect = 0.1 * C * np.array([0.5, 0.6, 0.7]) + lit[:, None] * (
        0.7 * nl[:, None] * C * Lc + 0.3 * (c ** 20)[:, None] * Lc)
    img = np.stack([frame["R"], frame["G"], frame["B"]], -1).reshape(-1, 3)
    assert hit.sum() > 100
    assert img[hit] == pytest.approx(expect, abs=1e-12)
    assert np.all(img[~hit] == [0.1, 0.2, 0.3])


def _shadow_scene(transmit=0.0, transparent_shadows=False):
    return make_scene([
        {"shape": "plane", "material": "floor"},
        {"shape": "sphere", "material": "ball", "transform": [{"scale": 0.6}, {"translate": [0.2, 1.0, 0.1]}]},
    ], materials={"floor": {"color": [1, 1, 1], "ambient": 0.0, "diffuse": 1.0},
                  "ball": {"color": [1, 0, 0], "transmit": transmit, "ior": 1.0}},
        lights=[{"position": [0.5, 4.0, 0.3]}],
        camera={"eye": [0, 5, 4], "look_at": [0, 0, 0], "half_width": 0.6, "half_height": 0.6,
                "resolution": [48, 48]},
        render={"transparent_shadows": transparent_shadows})


def test_shadow_feelers_follow_the_seed_rule():
    scene = _shadow_scene()
    frame = render(scene, aovs="id,P,lit")
    floor = frame["id"] == 0
    p = np.stack([frame["P.X"], frame["P.Y"], frame["P.Z"]], -1)[floor]
    light = np.array([0.5, 4.0, 0.3])
    # Independent rule: the feeler P + (L - P)t meets the ball for some t in (0, 1).
    f = p - np.array([0.2, 1.0, 0.1])
    dd = light - p
    a = np.einsum("ij,ij->i", dd, dd)
    b = np.einsum("ij,ij->i", f, dd)
    c = np.einsum("ij,ij->i", f, f) - 0.36
    disc = b * b - a * c
    t0 = (-b - np.sqrt(np.maximum(disc, 0))) / a
    shadowed = (disc > 0) & (t0 > 0) & (t0 < 1)
    assert 20 < shadowed.sum() < floor.sum() - 20
    assert np.array_equal(frame["lit.0"][floor] == 0, shadowed)
    # Shadowed floor points get no diffuse light at all.
    assert np.all(frame["R"][floor][shadowed] == 0)
    assert np.all(frame["R"][floor][~shadowed] > 0)


def test_transparent_occluder_blocks_unless_filtered_shadows():
    binary = render(_shadow_scene(transmit=0.5), aovs="id,lit")
    filtered = render(_shadow_scene(transmit=0.5, transparent_shadows=True), aovs="id,lit")
    floor = binary["id"] == 0
    shade = binary["lit.0"][floor] < 1
    assert shade.sum() > 20
    assert np.all(binary["lit.0"][floor][shade] == 0.0)
    # Filtered: the feeler crosses the ball twice, each time times transmit.
    assert np.allclose(filtered["lit.0"][floor][shade], 0.25)


def _probe_glass(origin, direction, reflect=0.0, ior=1.5):
    scene = make_scene([{"shape": "sphere", "material": "glass"}],
                       materials={"glass": {"color": [1, 1, 1], "ambient": 0, "diffuse": 0, "transmit": 0.9,
                                            "ior": ior, "reflect": reflect}}, lights=[])
    return probe_ray(scene, origin, direction)


def test_refraction_obeys_snell():
    d_in = np.array([-0.05, -0.1, -1.0])
    res = _probe_glass([0.1, 0.45, 5.0], d_in)
    node = res["tree"]
    (child,) = [c for c in node["children"] if c["kind"] == "refraction"]
    n = -np.asarray(node["hit"]["normal"])  # facing the ray (entering: outward normal faces it)
    n = -n
    d0 = d_in / np.linalg.norm(d_in)
    d1 = np.asarray(child["direction"])
    assert np.linalg.norm(d1) == pytest.approx(1.0, abs=1e-14)
    sin_i = np.linalg.norm(np.cross(d0, n))
    sin_t = np.linalg.norm(np.cross(d1, n))
    assert 1.0 * sin_i == pytest.approx(1.5 * sin_t, rel=1e-12)
    # Coplanar with the incident ray and the normal; bent towards the normal.
    assert np.dot(np.cross(d0, n), d1) == pytest.approx(0, abs=1e-14)
    assert sin_t < sin_i
    # Inside, the ray leaves again with the original direction's sine restored.
    (inner,) = [c for c in child["children"] if c["kind"] == "refraction"]
    n2 = np.asarray(child["hit"]["normal"])
    sin_out = np.linalg.norm(np.cross(np.asarray(inner["direction"]), n2))
    sin_in2 = np.linalg.norm(np.cross(d1, n2))
    assert 1.5 * sin_in2 == pytest.approx(sin_out, rel=1e-12)


def test_total_internal_reflection_replaces_refraction_and_reflection():
    # From inside the sphere at height 0.9: incidence sin = 0.9 > 1/1.5.
    res = _probe_glass([0.0, 0.9, 0.0], [1.0, 0.0, 0.0], reflect=0.3)
    kinds = [c["kind"] for c in res["tree"]["children"]]
    assert kinds == ["total internal reflection"]
    # Below the critical angle (sin = 0.6) the ray refracts out and reflects.
    res = _probe_glass([0.0, 0.6, 0.0], [1.0, 0.0, 0.0], reflect=0.3)
    assert sorted(c["kind"] for c in res["tree"]["children"]) == ["reflection", "refraction"]


@pytest.mark.parametrize("depth", [1, 3, 5, 7])
def test_max_depth_counts_surface_interactions(depth):
    # Two facing mirrors that also glow (ambient): a path of N interactions
    # collects N times the ambient term; the ray after the last returns black.
    mirror = {"color": [1, 1, 1], "ambient": 0.1, "diffuse": 0, "reflect": 1.0}
    scene = make_scene([
        {"shape": "cube", "material": "mirror", "transform": [{"scale": [10, 10, 0.1]}, {"translate": [0, 0, -2]}]},
        {"shape": "cube", "material": "mirror", "transform": [{"scale": [10, 10, 0.1]}, {"translate": [0, 0, 2]}]},
    ], materials={"mirror": mirror}, lights=[], render={"max_depth": depth, "background": [5, 5, 5]},
        camera={"eye": [0, 0, 0], "look_at": [0, 0, -1], "half_width": 0.01, "half_height": 0.01,
                "resolution": [1, 1]})
    frame = render(scene)
    assert frame["R"][0, 0] == pytest.approx(0.1 * depth, abs=1e-12)


def test_ior_one_continues_without_using_depth():
    # A clear ior-1 pane in front of a lit ball: with max_depth 1 the ball is
    # still seen through it (POV-Ray's continued ray), attenuated by transmit.
    objs = [{"shape": "cube", "material": "pane", "transform": [{"scale": [3, 3, 0.05]}, {"translate": [0, 0, 2]}]},
            {"shape": "sphere", "material": "m"}]
    mats = {"pane": {"color": [1, 1, 1], "ambient": 0, "diffuse": 0, "transmit": 0.5, "ior": 1.0}, "m": MAT}
    lights = [{"position": [6, 0, 1]}]  # the feeler to it does not cross the pane
    with_pane = render(make_scene(objs, materials=mats, lights=lights, render={"max_depth": 1}))
    without = render(make_scene(objs[1:], materials=mats, lights=lights, render={"max_depth": 1}))
    centre = (16, 16)
    assert without["R"][centre] > 0
    assert with_pane["R"][centre] == pytest.approx(0.5 * 0.5 * without["R"][centre], rel=1e-12)


def test_extents_do_not_change_the_image():
    from raycheck.tracer import load_scene

    scene = load_scene("scenes/showcase.yaml").with_camera(resolution=(96, 72))
    on = render(scene.with_render(extents=True, samples=1), aovs="all")
    off = render(scene.with_render(extents=False, samples=1), aovs="all")
    for k in on:
        assert np.array_equal(on[k], off[k]), k


def test_plan_omissions_change_nothing():
    from raycheck.tracer import load_scene

    scenes = [load_scene("scenes/showcase.yaml").with_camera(resolution=(64, 48)),
              make_scene([{"shape": "sphere", "material": "m"}]),
              _shadow_scene(transmit=0.5)]
    for scene in scenes:
        planned = render(scene, aovs="all")
        full = render(scene, aovs="all", plan=make_plan(scene, aovs=("Z", "P", "N", "id", "lit"), full=True))
        for k in planned:
            assert np.array_equal(planned[k], full[k]), k


def test_plan_of_a_single_sphere_leaves_out_what_it_does_not_need():
    scene = make_scene([{"shape": "sphere", "material": "m"}])
    plan = make_plan(scene)
    left = dict(plan.left_out)
    assert "shadow feelers to light 0" in left and "reflection rays" in left and "refraction rays" in left
    assert "CSG t-lists" in left and "quartic solver" in left
    st = RenderStats()
    render(scene, stats=st)
    assert st.rays.get("shadow", 0) == 0 and st.rays.get("reflection", 0) == 0
    assert st.rays["primary"] == 32 * 32


def test_extent_report_applies_the_seed_cost_model():
    from raycheck.tracer.render import extent_report

    scene = _shadow_scene()
    rows = extent_report(scene)
    plane, ball = rows
    assert plane["predicted_speedup"] is None and plane["measured_speedup"] is None  # no extent
    assert ball["N"] == plane["N"] > 0 and 0 < ball["f"] < 1
    assert ball["m"] > 0
    assert ball["predicted_speedup"] == pytest.approx(ball["m"] / (1 + ball["f"] * ball["m"]))
    assert ball["measured_speedup"] > 0
