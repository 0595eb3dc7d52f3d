"""The seed's worked numbers, reproduced through the public API."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import make_scene

from raycheck.tracer import intersect_rays, object_tlists, primary_rays
from raycheck.tracer.csg import TList, combine
from raycheck.tracer.probe import probe_ray

SQRT22 = np.sqrt(22.0)


def test_sphere_numeric_example():
    # r(t) = (3,2,3) + (-3,-2,-3)t: A = 22, B = -22, C = 21, t = 1 -+ sqrt(22)/22.
    scene = make_scene([{"shape": "sphere", "material": "m"}])
    res = probe_ray(scene, [3, 2, 3], [-3, -2, -3])
    (t1, t2), = res["objects"][0]["intervals"]
    assert t1 == pytest.approx(1 - SQRT22 / 22, abs=1e-15)
    assert t2 == pytest.approx(1 + SQRT22 / 22, abs=1e-15)
    assert round(t1, 4) == 0.7868 and round(t2, 4) == 1.2132
    p1 = np.array([3, 2, 3]) * (1 - t1)
    assert np.round(p1, 2).tolist() == [0.64, 0.43, 0.64]
    assert res["hit"]["point"] == pytest.approx(p1.tolist(), abs=1e-14)
    # P2 = -P1: the opposite point relative to the origin.
    p2 = np.array([3, 2, 3]) * (1 - t2)
    assert p2 == pytest.approx(-p1, abs=1e-14)


def test_ellipsoid_matrix_and_inverse():
    scene = make_scene([{"shape": "sphere", "transform": [{"scale": [1, 4, 4]}, {"translate": [2, 4, 9]}]}])
    m = scene.objects[0].world_from_object
    expected = np.array([[1, 0, 0, 2], [0, 4, 0, 4], [0, 0, 4, 9], [0, 0, 0, 1]], float)
    assert np.array_equal(m, expected)
    from raycheck.tracer.transforms import inverse

    inv = inverse(m)
    assert inv == pytest.approx(np.array([[1, 0, 0, -2], [0, 0.25, 0, -1], [0, 0, 0.25, -9 / 4], [0, 0, 0, 1]]),
                                abs=1e-15)
    # The same t in world and object space: a ray along +x through the centre
    # enters the ellipsoid at x = 1 (half axis 1 around x = 2).
    res = intersect_rays(scene, [[-10, 4, 9]], [[1, 0, 0]])
    assert res["t"][0] == pytest.approx(11.0, abs=1e-12)
    assert res["N"][0] == pytest.approx([-1, 0, 0], abs=1e-12)


def _tl(iv, leaf):
    t = np.array([[x for p in iv for x in p]], float)
    return TList.from_intervals(t, np.zeros(t.shape, np.int32), leaf)


A_LIST = [(1.2, 1.5), (2.1, 2.5), (3.1, 3.8)]
B_LIST = [(0.6, 1.1), (1.8, 2.6), (3.4, 4.0)]


@pytest.mark.parametrize("op, a, b, expected", [
    ("union", A_LIST, B_LIST, [(0.6, 1.1), (1.2, 1.5), (1.8, 2.6), (3.1, 4.0)]),
    ("intersection", A_LIST, B_LIST, [(2.1, 2.5), (3.4, 3.8)]),
    ("difference", A_LIST, B_LIST, [(1.2, 1.5), (3.1, 3.4)]),
    ("difference", B_LIST, A_LIST, [(0.6, 1.1), (1.8, 2.1), (2.5, 2.6), (3.8, 4.0)]),
])
def test_seed_csg_tlists(op, a, b, expected):
    out = combine(op, _tl(a, 0), _tl(b, 1))
    assert out.intervals(0).tolist() == [list(e) for e in expected]


def test_difference_flips_subtracted_normals():
    out = combine("difference", _tl(A_LIST, 0), _tl(B_LIST, 1))
    # (3.1, 3.4): entered through A, left through B's entry -- a B surface, reversed.
    assert out.leaf[0, :4].tolist() == [0, 0, 0, 1]
    assert out.sign[0, :4].tolist() == [1, 1, 1, -1]


def test_csg_tlists_through_scene_geometry():
    # The same combination, from real spheres along the x axis (unit radii at
    # known centres give intervals (c-1, c+1)).
    scene = make_scene([{"shape": "difference", "material": "m", "children": [
        {"shape": "sphere", "transform": [{"translate": [3, 0, 0]}]},
        {"shape": "sphere", "transform": [{"translate": [4.5, 0, 0]}]},
    ]}])
    (iv,) = object_tlists(scene, [[0, 0, 0]], [[1, 0, 0]], 0)
    assert iv.shape == (1, 2) and iv[0] == pytest.approx([2.0, 3.5])


def test_camera_formula_pixel_centres():
    scene = make_scene([{"shape": "sphere"}], camera={
        "eye": [1, 2, 3], "look_at": [0, 0, 0], "up": [0, 1, 0], "distance": 1.5,
        "half_width": 0.8, "half_height": 0.6, "resolution": [8, 6]})
    cam = scene.camera
    u, v, n = cam.frame()
    eye = np.array([1, 2, 3.0])
    assert n == pytest.approx(eye / np.linalg.norm(eye))
    assert u == pytest.approx(np.cross([0, 1, 0], n) / np.linalg.norm(np.cross([0, 1, 0], n)))
    assert v == pytest.approx(np.cross(n, u))
    o, d = primary_rays(scene)
    assert o.shape == d.shape == (48, 3)
    for i, c in [(0, 0), (5, 7), (2, 3)]:
        uc = 0.8 * (2 * (c + 0.5) / 8 - 1)
        vr = 0.6 * (1 - 2 * (i + 0.5) / 6)  # row 0 is the top of the image
        assert d[i * 8 + c] == pytest.approx(uc * u + vr * v - 1.5 * n, abs=1e-15)
    # Row 0 looks up (+v), the last row down; t = 1 lies on the image plane.
    assert d[0] @ v > 0 > d[-1] @ v
    assert (d[0] @ -n) == pytest.approx(1.5)


def test_probe_json_shape(tmp_path, capsys):
    from raycheck.cli import main

    p = tmp_path / "s.yaml"
    import yaml
    from conftest import scene_doc

    p.write_text(yaml.safe_dump(scene_doc([{"shape": "sphere", "material": "m"}])))
    assert main(["probe", str(p), "--ray", "3", "2", "3", "-3", "-2", "-3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) >= {"ray", "objects", "hit", "tree"}
    assert out["ray"] == {"origin": [3.0, 2.0, 3.0], "direction": [-3.0, -2.0, -3.0]}
    assert out["objects"][0]["intervals"][0][0] == pytest.approx(0.78680, abs=1e-5)
    assert out["hit"]["object"] == 0
    assert out["tree"]["kind"] == "primary" and "lights" in out["tree"]
