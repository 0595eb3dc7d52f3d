"""Every gate is proven sensitive: planted defects in our tracer must fail it.

Each test runs a shipped scene through the suite twice: with the tracer as it
is (every gate passes) and with one planted defect (the named gate fails).
The references always see the scene file's own scene.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import require_reference

from raycheck.reports.suite import BUILTIN_SUITE, SuiteOptions, run_scene
from raycheck.tracer import Camera, make_plan, render
from raycheck.tracer import transforms as tf

pytestmark = pytest.mark.usefixtures("references_available")

OPTS = SuiteOptions(error_vs_time=False)


@pytest.fixture
def references_available():
    require_reference("povray")
    require_reference("mitsuba")


def _status(rec, gate, reference):
    found = [g["status"] for g in rec["gates"] if g["name"] == gate and g["reference"] == reference]
    assert found, f"no {gate}[{reference}] gate in {rec['name']}"
    return found[0]


def _run(name, tracer=None):
    return run_scene(BUILTIN_SUITE / f"{name}.yaml", OPTS, tracer=tracer)


def _moved(scene, index, delta):
    node = scene.objects[index]
    m = tf.translate(delta) @ node.parent_from_object
    moved = dataclasses.replace(node, parent_from_object=m,
                                world_from_object=tf.translate(delta) @ node.world_from_object)
    objects = list(scene.objects)
    objects[index] = moved
    return dataclasses.replace(scene, objects=objects)


def test_sphere_moved_by_1e_3_fails_positions():
    clean = _run("02_sphere")
    assert clean["status"] == "pass"
    rec = _run("02_sphere", tracer=lambda s: render(_moved(s, 0, [1e-3, 0, 0]), aovs="all"))
    assert _status(rec, "positions", "povray") == "fail"
    assert _status(rec, "positions", "mitsuba") == "fail"
    assert rec["outlier"] == "ours"


def test_dropped_shadow_feeler_fails_shadows():
    assert _run("09_shadow")["status"] == "pass"

    def no_feelers(scene):
        plan = make_plan(scene, aovs=("Z", "P", "N", "id", "lit"))
        plan.feel_lights = [False] * len(scene.lights)
        return render(scene, aovs="all", plan=plan)

    rec = _run("09_shadow", tracer=no_feelers)
    assert _status(rec, "shadows", "povray") == "fail"
    assert _status(rec, "shadows_on_off", "povray") == "fail"
    assert _status(rec, "shadows", "mitsuba") == "fail"
    assert _status(rec, "shading", "povray") == "fail"


def _swap_op(scene, index, op):
    node = scene.objects[index]
    objects = list(scene.objects)
    objects[index] = dataclasses.replace(node, shape=op)
    return dataclasses.replace(scene, objects=objects)


class _SwappedCsg:
    def __init__(self, op):
        self.op = op

    def __call__(self, scene):
        return render(_swap_op(scene, 1, self.op), aovs="all")

    def tlists(self, scene, o, d, j):
        from raycheck.tracer import object_tlists

        return object_tlists(_swap_op(scene, 1, self.op), o, d, j)


@pytest.mark.parametrize("op", ["union", "intersection"])
def test_swapped_csg_operation_fails_csg(op):
    assert _run("19_csg_drilled_cube")["status"] == "pass"
    rec = _run("19_csg_drilled_cube", tracer=_SwappedCsg(op))
    assert _status(rec, "csg", "povray") == "fail"
    assert _status(rec, "csg", "mitsuba") == "fail"
    assert _status(rec, "csg_tlists", "povray") == "fail"


class _ShiftedCamera(Camera):
    def directions(self, cols, rows):
        return super().directions(cols + 0.5, rows)


class _CornerCamera(Camera):
    def directions(self, cols, rows):
        return super().directions(cols - 0.5, rows - 0.5)


def test_half_pixel_camera_shift_fails_positions():
    assert _run("04_cube")["status"] == "pass"

    def shifted(scene):
        cam = _ShiftedCamera(**{f.name: getattr(scene.camera, f.name) for f in dataclasses.fields(Camera)})
        return render(dataclasses.replace(scene, camera=cam), aovs="all")

    rec = _run("04_cube", tracer=shifted)
    assert _status(rec, "positions", "povray") == "fail"
    assert _status(rec, "positions", "mitsuba") == "fail"
    # By design the hits gate does not see it: half a pixel moves silhouettes
    # only within the one-pixel band, where hit/miss changes are reported, not gated.
    assert _status(rec, "hits", "povray") == "pass"
    # The shift moves P and Z alike: the depth gate must not blame the Z convention
    # (on 09_shadow's grazing floor the median Z ratio is 1.01, which once did).
    def corners(scene):  # rays through pixel corners (c, r): the classic pixel-centre bug
        cam = _CornerCamera(**{f.name: getattr(scene.camera, f.name) for f in dataclasses.fields(Camera)})
        return render(dataclasses.replace(scene, camera=cam), aovs="all")

    rec = _run("09_shadow", tracer=corners)
    depth = [g for g in rec["gates"] if g["name"] == "depth" and g["status"] == "fail"]
    assert depth and not any("Z must be the distance" in g["why"] for g in depth)


def test_too_small_extent_fails_hits(monkeypatch):
    import importlib

    tr = importlib.import_module("raycheck.tracer.render")  # the module, not the function of the same name
    from raycheck.tracer.engine import Engine, _build_bvh

    assert _run("02_sphere")["status"] == "pass"

    class ShrunkExtents(Engine):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            for ob in self.objects:
                if ob.bounded:
                    c = (ob.lo + ob.hi) / 2
                    ob.lo = c + 0.8 * (ob.lo - c)
                    ob.hi = c + 0.8 * (ob.hi - c)
            self.bvh = _build_bvh([ob for ob in self.objects if ob.bounded])

    monkeypatch.setattr(tr, "Engine", ShrunkExtents)
    rec = _run("02_sphere")  # an axis-aligned sphere: its box is tight, so 20% too small cuts into it
    assert _status(rec, "hits", "povray") == "fail"
    # Mitsuba's float32 hits gate allows 0.2% of interior pixels, more than this cut.
    assert rec["outlier"] == "ours"


def test_mislabelled_object_ids_fail_objects_not_hits():
    # An id-labelling bug reads as one: the object gate fails, hit-versus-miss still passes.
    def swapped_ids(scene):
        frame = render(scene, aovs="all")
        ids = np.asarray(frame["id"])
        frame["id"] = np.where(ids == 0, 1, np.where(ids == 1, 0, ids))
        return frame

    rec = _run("09_shadow", tracer=swapped_ids)
    for ref in ("povray", "mitsuba"):
        assert _status(rec, "objects", ref) == "fail"
        assert _status(rec, "hits", ref) == "pass"
    g = [g for g in rec["gates"] if g["name"] == "objects" and g["reference"] == "povray"][0]
    assert "ours -> reference object ids: 0->1" in g["why"] or "1->0" in g["why"]
    assert g["repro"].startswith("raycheck probe ") and "--pixel" in g["repro"]


def test_z_along_the_unnormalised_ray_fails_depth():
    from raycheck.tracer import primary_rays

    def z_as_t(scene):
        frame = render(scene, aovs="all")
        _, d = primary_rays(scene)
        frame["Z"] = np.asarray(frame["Z"]) / np.linalg.norm(d, axis=1).reshape(frame["Z"].shape)
        return frame

    rec = _run("02_sphere", tracer=z_as_t)
    assert rec["verdict"] == "FAIL"
    for ref in ("povray", "mitsuba"):
        assert _status(rec, "depth", ref) == "fail"
        assert _status(rec, "positions", ref) == "pass"
    g = [g for g in rec["gates"] if g["name"] == "depth" and g["reference"] == "povray"][0]
    assert "Z must be the distance along the unit ray" in g["why"]


def test_lit_channels_numbered_from_1_fail_the_shadow_gates():
    # lit.K numbered from 1: the shadow gates must fail and say why, never vanish.
    def from_one(scene):
        frame = render(scene, aovs="all")
        for k in reversed(range(len(scene.lights))):
            frame[f"lit.{k + 1}"] = frame.pop(f"lit.{k}")
        return frame

    rec = _run("09_shadow", tracer=from_one)
    assert rec["verdict"] == "FAIL"
    for gate, ref in (("shadows", "povray"), ("shadows_on_off", "povray"), ("shadows", "mitsuba")):
        assert _status(rec, gate, ref) == "fail"
        g = [g for g in rec["gates"] if g["name"] == gate and g["reference"] == ref][0]
        assert "lacks channels lit.0" in g["why"] and "found lit.1" in g["why"]
    assert _status(rec, "positions", "povray") == "pass"
