"""Our tracer against POV-Ray on the same rays: trace() hits and shaded pixels (issue 3).

The closed-form checks of the POV-Ray side are in test_povray.py; here the
two renderers meet on exactly the same pixel-centre rays.
"""

from __future__ import annotations

import numpy as np
import pytest
from povray_support import LSB, analytic_hits, shading_scene
from test_povray import _rays_at, csg_scene, primitives_scene

pytest.importorskip("raycheck.tracer.engine")
pytestmark = pytest.mark.usefixtures("private_cache")


def _pixel_rays(scene):
    nc, nr = scene.camera.resolution
    rows, cols = np.mgrid[0:nr, 0:nc]
    d = scene.camera.directions(cols.ravel() + 0.5, rows.ravel() + 0.5)
    return np.tile(np.asarray(scene.camera.eye, float), (len(d), 1)), d


@pytest.mark.parametrize("make", [csg_scene, shading_scene])
def test_trace_hits_agree_with_our_tracer(povray, make):
    from raycheck.tracer.engine import intersect_rays

    scene = make()
    o, d = _pixel_rays(scene)
    ref = povray.trace_oracle(scene, o, d)
    ours = intersect_rays(scene, o, d)
    assert np.array_equal(ref["object"], ours["id"])
    h = ref["hit"]
    assert h.sum() > 100
    errP = np.linalg.norm(ref["P"][h] - ours["P"][h], axis=1) / (1 + np.linalg.norm(ours["P"][h], axis=1))
    errN = np.linalg.norm(ref["N"][h] - ours["N"][h], axis=1)
    assert errP.max() <= 1e-9 and errN.max() <= 1e-9, (errP.max(), errN.max())


def test_primitives_agree_with_our_tracer(povray, rng):
    from raycheck.tracer.engine import intersect_rays

    scene = primitives_scene()
    os_, ds = [], []
    for node in scene.objects:
        o, d = _rays_at(node, rng, 60, spread=0.5 if node.shape == "mesh" else 1.3)
        os_.append(o)
        ds.append(d)
    o, d = np.concatenate(os_), np.concatenate(ds)
    ref = povray.trace_oracle(scene, o, d)
    ours = intersect_rays(scene, o, d)
    robust = np.ones(len(o), bool)
    for node in scene.objects:
        robust &= analytic_hits(node, o, d)[3]
    same = ref["object"] == ours["id"]
    assert same[robust].all()
    h = robust & ref["hit"]
    errP = np.linalg.norm(ref["P"][h] - ours["P"][h], axis=1) / (1 + np.linalg.norm(ours["P"][h], axis=1))
    assert errP.max() <= 1e-9


def test_shaded_render_agrees_with_our_tracer(povray):
    from raycheck.tracer.render import render

    scene = shading_scene()
    ref = povray.render(scene)
    ours = render(scene, samples=1)
    err = max(np.abs(ours[c] - ref.frame[c]).max() for c in "RGB")
    assert err <= 2 * LSB, err * 65535
