"""Real POV-Ray 3.7 renders: calibration markers, shading against closed forms, supersampling,
transparent shadows, the render cache and the half-float pass.

Every check runs the real ``povray`` (never a mock); the ``povray`` fixture skips
when it is missing and fails under ``RAYCHECK_STRICT=1`` (CI). Expected values
come from closed forms computed here, independent of our tracer.
"""

from __future__ import annotations

import numpy as np
import pytest
from povray_support import LSB, _quadratic, _to_object, analytic_hits, shading_scene

from raycheck.reference import povray as pv
from raycheck.tracer.scene import scene_from_dict

pytestmark = pytest.mark.usefixtures("private_cache")


# ---- Renders: calibration and shading -----------------------------------------------------


def _project(cam, X):
    """Continuous image coordinates (col, row) of world points by our camera formula."""
    u, v, n = cam.frame()
    rel = X - np.asarray(cam.eye, float)
    a, b, e = rel @ u, rel @ v, -(rel @ n)
    nc, nr = cam.resolution
    col = nc / 2 * (1 + a * cam.distance / (e * cam.half_width))
    row = nr / 2 * (1 - b * cam.distance / (e * cam.half_height))
    return col, row


def test_calibration_markers_land_on_their_pixels(povray):
    # non-square window vs resolution, rolled up vector, off-axis eye: nothing is assumed
    cam = dict(eye=[1.1, 0.7, 7.0], look_at=[0.2, -0.1, 0.0], up=[0.3, 1.0, 0.1], distance=1.7,
               half_width=0.9, half_height=0.45, resolution=[40, 28])
    scene0 = scene_from_dict({"camera": cam, "objects": [{"shape": "sphere"}]})
    c = scene0.camera
    pix = [(0, 0), (39, 0), (0, 27), (3, 1), (20, 14), (33, 5), (7, 22), (38, 26), (15, 3), (26, 19)]
    depths = [4.0, 9.0, 5.5, 7.0, 6.0, 8.0, 4.5, 10.0, 5.0, 6.5]
    objs, mats, expect = [], {}, {}
    u, v, n = c.frame()
    for k, ((col, row), depth) in enumerate(zip(pix, depths, strict=True)):
        d = c.directions(np.array([col + 0.5]), np.array([row + 0.5]))[0]
        # the smaller pixel pitch at this depth (the window is not square-pixelled)
        foot = depth * 2 * min(c.half_width / c.resolution[0], c.half_height / c.resolution[1])
        X = np.asarray(c.eye) + depth * d + 0.1 * foot * (0.6 * u - 0.8 * v)  # a little off the centre ray
        cc, rr = _project(c, X[None])
        assert (int(np.floor(cc[0])), int(np.floor(rr[0]))) == (col, row)
        mats[f"m{k}"] = {"color": [(k + 1) / 16.0, 1.0 - k / 16.0, 0.25], "ambient": 1.0, "diffuse": 0.0}
        objs.append({"shape": "sphere", "material": f"m{k}",
                     "transform": [{"scale": 0.3 * foot}, {"translate": X.tolist()}]})
        expect[(row, col)] = k
    scene = scene_from_dict({"camera": cam, "objects": objs, "materials": mats, "lights": []})
    img = povray.render(scene)
    R, G = img.frame["R"], img.frame["G"]
    lit = np.argwhere(G > 0.1)
    assert {tuple(p) for p in lit} == set(expect), "marker pixels differ"
    for (row, col), k in expect.items():
        assert abs(R[row, col] - (k + 1) / 16.0) <= 1 * LSB
        assert abs(G[row, col] - (1.0 - k / 16.0)) <= 1 * LSB
    # the trace() oracle sees the same pixel-centre rays
    rows, cols = np.mgrid[0:28, 0:40]
    d = c.directions(cols.ravel() + 0.5, rows.ravel() + 0.5)
    r = povray.trace_oracle(scene, np.tile(np.asarray(c.eye, float), (len(d), 1)), d)
    ids = r["object"].reshape(28, 40)
    assert {tuple(p) for p in np.argwhere(ids >= 0)} == set(expect)
    for (row, col), k in expect.items():
        assert ids[row, col] == k




def closed_form_shading(scene, cols, rows, transmit_shadow=None):
    """Closed-form colour of opaque, non-reflective scenes at image positions (see the brief's formula).

    ``transmit_shadow``: for each object, the factor one crossing of it gives a
    shadow ray (0 = opaque); None means all opaque.
    """
    cam = scene.camera
    eye = np.asarray(cam.eye, float)
    d = cam.directions(cols, rows)
    D = d / np.linalg.norm(d, axis=1, keepdims=True)
    o = np.tile(eye, (len(d), 1))
    hits = [analytic_hits(node, o, d) for node in scene.objects]
    T = np.stack([h[0] for h in hits])
    nearest = np.argmin(T, axis=0)
    t = T[nearest, np.arange(len(d))]
    hit = np.isfinite(t)
    robust = np.all(np.stack([h[3] for h in hits]), axis=0)
    out = np.tile(np.asarray(scene.render.background, float), (len(d), 1))
    amb = np.asarray(scene.render.ambient_light, float)
    for i in np.flatnonzero(hit):
        node = scene.objects[nearest[i]]
        m = node.material
        C = np.asarray(m.color, float)
        alpha = 1 - m.transmit
        P = o[i] + t[i] * d[i]
        N = hits[nearest[i]][2][i]
        if N @ D[i] > 0:
            N = -N
        I = alpha * C * m.ambient * amb
        for light in scene.lights:
            Q = np.asarray(light.position, float)
            L = Q - P
            dist = np.linalg.norm(L)
            L = L / dist
            if N @ L < 1e-10:
                continue
            S = 1.0
            for j, other in enumerate(scene.objects):
                if other is node:
                    continue
                oo, dd, _ = _to_object(other, P[None], (Q - P)[None])
                if other.shape == "sphere":
                    t0, t1, rel = _quadratic((dd * dd).sum(1), 2 * (oo * dd).sum(1), (oo * oo).sum(1) - 1)
                    if abs(rel[0]) < 1e-6:
                        robust[i] = False
                    crossings = sum(1 for tt in (t0[0], t1[0]) if np.isfinite(tt) and 1e-6 < tt < 1)
                    if crossings:
                        f = 0.0 if transmit_shadow is None else transmit_shadow[j]
                        S *= f ** crossings
            Lc = np.asarray(light.color, float) * S
            if S == 0:
                continue
            I = I + m.diffuse * (N @ L) * alpha * C * Lc
            R = D[i] - 2 * (D[i] @ N) * N
            c = R @ L
            if c > 0 and m.specular > 0:
                I = I + m.specular * c ** m.shininess * Lc
        out[i] = I
    return out, robust, nearest, hit


def test_shaded_render_matches_closed_form(povray):
    scene = shading_scene()
    img = povray.render(scene)
    assert img.encoding == "png16" and img.samples == 1 and img.mismatches == []
    nc, nr = scene.camera.resolution
    rows, cols = np.mgrid[0:nr, 0:nc]
    want, robust, nearest, hit = closed_form_shading(scene, cols.ravel() + 0.5, rows.ravel() + 0.5)
    got = np.stack([img.frame[c].ravel() for c in "RGB"], axis=1)
    err = np.abs(got - want).max(axis=1)
    assert robust.mean() > 0.98
    assert err[robust].max() <= 2 * LSB, err[robust].max() * 65535
    # the scene exercises what it should: both objects, background, shadow, highlight
    assert set(nearest[hit]) == {0, 1} and (~hit).any()
    print(f"\nshaded render vs closed form: max {err[robust].max() * 65535:.2f} LSB over {robust.sum()} pixels")
    assert img.trace_time >= 0 and img.parse_time >= 0 and img.wall_time > 0 and img.version.startswith("3.7")
    assert "-A" in img.command.split() and "+FN16" in img.command.split()


def test_supersampled_render_is_a_box_filter(povray):
    scene = shading_scene()
    k = 2
    img = povray.render(scene, samples=k)
    assert img.samples == k
    nc, nr = scene.camera.resolution
    rows, cols = np.mgrid[0:nr, 0:nc]
    acc = np.zeros((nr * nc, 3))
    ok = np.ones(nr * nc, bool)
    for a in range(k):
        for b in range(k):
            w, rb, _, _ = closed_form_shading(scene, cols.ravel() + (b + 0.5) / k, rows.ravel() + (a + 0.5) / k)
            acc += w / k ** 2
            ok &= rb
    got = np.stack([img.frame[c].ravel() for c in "RGB"], axis=1)
    assert np.abs(got - acc)[ok].max() <= 2 * LSB


@pytest.mark.parametrize("transparent_shadows", [False, True])
def test_transparent_object_shadows(povray, transparent_shadows):
    """false: the coincident black twin makes a full shadow; true: POV-Ray's filtered shadow (t per crossing)."""
    from dataclasses import replace

    scene = shading_scene(transparent_shadows=transparent_shadows)
    ball = scene.objects[0]
    ball.material = replace(ball.material, transmit=0.6, ior=1.0)
    assert pv.to_sdl(scene).twinned == ([] if transparent_shadows else [0])
    img = povray.render(scene)
    nc, nr = scene.camera.resolution
    rows, cols = np.mgrid[0:nr, 0:nc]
    cc, rr = cols.ravel() + 0.5, rows.ravel() + 0.5
    f = [0.6 if transparent_shadows else 0.0, 0.0]
    want, robust, nearest, hit = closed_form_shading(scene, cc, rr, transmit_shadow=f)
    got = np.stack([img.frame[c].ravel() for c in "RGB"], axis=1)
    floor = hit & (nearest == 1) & robust
    err = np.abs(got - want).max(axis=1)
    assert err[floor].max() <= 2 * LSB, err[floor].max() * 65535
    # the test means something: floor pixels in the ball's shadow, where the two modes differ
    other, _, _, _ = closed_form_shading(scene, cc, rr, transmit_shadow=[0.0 if transparent_shadows else 0.6, 0.0])
    assert (np.abs(other - want).max(axis=1)[floor] > 0.01).sum() >= 10


def test_render_cache(povray):
    scene = shading_scene()
    a = povray.render(scene)
    b = povray.render(scene)
    c = povray.render(scene, no_cache=True)
    assert not a.cached and b.cached and not c.cached
    for ch in "RGB":
        assert np.array_equal(a.frame[ch], b.frame[ch]) and np.array_equal(a.frame[ch], c.frame[ch])


def test_values_above_one_come_from_a_half_float_pass(povray):
    hot = shading_scene().with_render(ambient_light=(12.0, 12.0, 12.0))
    img = povray.render(hot)
    assert img.encoding == "png16+exr-half" and img.exceeds_one and img.half_float_samples > 0
    nc, nr = hot.camera.resolution
    rows, cols = np.mgrid[0:nr, 0:nc]
    want, robust, _, _ = closed_form_shading(hot, cols.ravel() + 0.5, rows.ravel() + 0.5)
    got = np.stack([img.frame[c].ravel() for c in "RGB"], axis=1)
    low = robust[:, None] & (want < 1 - 1e-4)
    high = robust[:, None] & (want >= 1 - 1e-4)
    assert high.sum() > 100 and low.sum() > 100
    assert np.abs(got - want)[low].max() <= 2 * LSB
    assert (np.abs(got - want) / want)[high].max() <= 2.0 ** -10  # half floats there
