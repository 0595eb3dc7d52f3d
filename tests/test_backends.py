"""The numba backend against the numpy reference, threads, and numba beside Mitsuba's drjit.

Both backends implement the same functions (tracer/shapes.py and tracer/kernels/),
so on every conformance scene they must agree to 1e-12 relative in float64; here
they are in fact required to be bit-identical in every channel, which they are.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from conftest import require_reference

from raycheck.reports.suite import BUILTIN_SUITE
from raycheck.tracer import RenderStats, load_scene, render, scene_from_dict
from raycheck.tracer.engine import Engine, intersect_rays

SCENES = sorted(p.stem for p in BUILTIN_SUITE.glob("*.yaml"))


def _small(scene, width=40):
    nc, nr = scene.camera.resolution
    cam = dataclasses.replace(scene.camera, resolution=(width, max(1, round(width * nr / nc))))
    return dataclasses.replace(scene, camera=cam)


def _agree(a: dict, b: dict, rel=1e-12):
    assert a.keys() == b.keys()
    for k in a:
        x, y = np.asarray(a[k], float), np.asarray(b[k], float)
        assert np.array_equal(np.isfinite(x), np.isfinite(y)), k
        f = np.isfinite(x)
        np.testing.assert_allclose(y[f], x[f], rtol=rel, atol=0, err_msg=k)


@pytest.mark.parametrize("name", SCENES)
def test_backends_agree_on_conformance_scene(name):
    scene = _small(load_scene(BUILTIN_SUITE / f"{name}.yaml"))
    ref = render(scene, aovs="all", backend="numpy", threads=1)
    fast = render(scene, aovs="all", backend="numba", threads=1)
    _agree(ref, fast)
    # Bit for bit, in fact: the kernels repeat the numpy formulas operation for operation.
    for k in ref:
        assert np.array_equal(ref[k], fast[k]), f"{name}: channel {k} differs in its last bits"


@pytest.mark.parametrize("name", ["19_csg_drilled_cube", "26_showcase", "27_many_objects", "12_mesh_file"])
def test_image_does_not_depend_on_thread_count(name):
    scene = _small(load_scene(BUILTIN_SUITE / f"{name}.yaml"), 64)
    one = render(scene, aovs="all", samples=2, threads=1)
    two = render(scene, aovs="all", samples=2, threads=2)
    for k in one:
        assert np.array_equal(one[k], two[k]), k


def _random_rays(n, rng, eye=(0, 6, 14)):
    o = np.broadcast_to(np.asarray(eye, float), (n, 3))
    d = np.c_[rng.uniform(-0.5, 0.5, n), rng.uniform(-0.6, -0.2, n), -np.ones(n)]
    return o, d


def test_many_objects_hits_agree_with_extents_off_and_numpy(rng):
    # The hierarchy (binned SAH) must find exactly what testing every object finds.
    scene = load_scene(BUILTIN_SUITE / "27_many_objects.yaml")
    o, d = _random_rays(4000, rng)
    brute = intersect_rays(scene, o, d, extents=False, backend="numpy")
    for backend in ("numpy", "numba"):
        h = intersect_rays(scene, o, d, backend=backend)
        assert np.array_equal(h["id"], brute["id"]), backend
        assert np.array_equal(h["t"], brute["t"]), backend


def test_large_mesh_matches_numpy(rng):
    # 2000 triangles: the numpy path clusters them, the kernels walk the mesh's own BVH.
    u, v = np.meshgrid(np.linspace(0, np.pi, 21), np.linspace(0, 2 * np.pi, 51)[:-1], indexing="ij")
    verts = np.stack([np.sin(u) * np.cos(v), np.cos(u), np.sin(u) * np.sin(v)], -1).reshape(-1, 3)
    faces = [[i * 50 + j, (i + 1) * 50 + j, i * 50 + (j + 1) % 50] for i in range(20) for j in range(50)]
    faces += [[i * 50 + (j + 1) % 50, (i + 1) * 50 + j, (i + 1) * 50 + (j + 1) % 50] for i in range(20)
              for j in range(50)]
    scene = scene_from_dict({"camera": {"eye": [0, 0, 4], "look_at": [0, 0, 0], "fov": 40, "resolution": [8, 8]},
                             "lights": [{"position": [3, 3, 3]}], "materials": {"m": {"color": [1, 1, 1]}},
                             "objects": [{"shape": "mesh", "vertices": verts.tolist(), "faces": faces,
                                          "material": "m"}]})
    o = np.broadcast_to([0.0, 0.0, 4.0], (3000, 3))
    d = np.c_[rng.uniform(-0.35, 0.35, (3000, 2)), -np.ones(3000)]
    a = intersect_rays(scene, o, d, backend="numpy")
    b = intersect_rays(scene, o, d, backend="numba")
    assert a["hit"].mean() > 0.3
    for k in ("t", "id", "leaf", "N", "P", "err"):
        assert np.array_equal(a[k], b[k]), k


@pytest.mark.parametrize("name", ["17_csg_union", "18_csg_lens", "19_csg_drilled_cube", "20_csg_nested",
                                  "21_csg_half_sphere", "34_csg_difference_many", "35_csg_difference_cavities"])
def test_compiled_csg_matches_numpy_tlists(name, rng):
    # CSG runs in the kernels (tracer/kernels/csgk.py): rays from outside and from inside the
    # objects' boxes, and at shallow and grazing angles, must find the same first endpoint
    # (t, leaf, face, and its sign in N) as csg.combine / _regularise / first_hit.
    scene = load_scene(BUILTIN_SUITE / f"{name}.yaml")
    eng = Engine(scene, backend="numpy")
    lo = np.min([ob.lo for ob in eng.objects if ob.bounded], 0) + eng.shift
    hi = np.max([ob.hi for ob in eng.objects if ob.bounded], 0) + eng.shift
    n = 3000
    o = np.concatenate([rng.uniform(lo, hi, (n, 3)), lo + (hi - lo) * rng.uniform(-1.0, 2.0, (n, 3))])
    target = rng.uniform(lo, hi, (2 * n, 3))
    d = target - o
    a = intersect_rays(scene, o, d, backend="numpy")
    b = intersect_rays(scene, o, d, backend="numba")
    assert a["hit"].mean() > 0.3
    assert np.any(np.einsum("ij,ij->i", a["N"], d) > 0)  # some rays leave through a surface from inside
    for k in ("t", "id", "leaf", "N", "P", "err"):
        assert np.array_equal(a[k], b[k]), k


def _torus_rays(n, rng, R=1.0, r=0.25):
    # Rays at points on the torus: along random directions, and grazing (in the tangent plane),
    # from far outside and from inside the tube and the hole.
    th, ph = rng.uniform(0, 2 * np.pi, (2, n))
    p = np.c_[(R + r * np.cos(ph)) * np.cos(th), r * np.sin(ph), (R + r * np.cos(ph)) * np.sin(th)]
    nrm = np.c_[np.cos(ph) * np.cos(th), np.sin(ph), np.cos(ph) * np.sin(th)]
    tang = np.cross(nrm, rng.normal(size=(n, 3)))
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    d = np.concatenate([rng.normal(size=(n, 3)), tang, tang + 1e-7 * nrm])
    target = np.concatenate([p, p, p])
    dist = rng.choice([3.0, 0.05, 40.0], len(d))[:, None]
    return target - dist * d, d


def test_compiled_torus_matches_numpy_roots(rng):
    # The torus runs in the kernels (tracer/kernels/torus.py): the same crossings, bit for bit,
    # as Torus.candidates and tracer/roots.py -- grazing rays and double roots included.
    from raycheck.tracer.kernels.torus import torus_candidates
    from raycheck.tracer.shapes import Torus

    tor = Torus(1.0, 0.25)
    o, d = _torus_rays(1500, rng)
    want, _ = tor.candidates(o, d)
    got = np.empty_like(want)
    near2 = tor.near2
    for i in range(len(o)):
        torus_candidates(*o[i], *d[i], tor.R, tor.r, near2, got[i])
    assert np.isfinite(want).sum() > 4000
    assert np.array_equal(got, want)


def test_compiled_torus_scene_hits_match_numpy(rng):
    scene = scene_from_dict({"camera": {"eye": [0, 2, 6], "look_at": [0, 0, 0], "fov": 40, "resolution": [8, 8]},
                             "lights": [{"position": [3, 3, 3]}], "materials": {"m": {"color": [1, 1, 1]}},
                             "objects": [{"shape": "torus", "major_radius": 1.0, "minor_radius": 0.25,
                                          "material": "m", "transform": [{"rotate": [70, 0, 20]},
                                                                         {"translate": [0.3, 0.1, -0.2]}]},
                                         {"shape": "plane", "material": "m",
                                          "transform": [{"translate": [0, -1, 0]}]}]})
    eng = Engine(scene, backend="numba")
    assert not eng.compiled().deferred  # the torus is compiled
    o, d = _torus_rays(1000, rng)
    a = intersect_rays(scene, o, d, backend="numpy")
    b = intersect_rays(scene, o, d, backend="numba")
    assert a["hit"].mean() > 0.3
    for k in ("t", "id", "leaf", "N", "P", "err"):
        assert np.array_equal(a[k], b[k]), k


def test_compiled_csg_regularises_touching_faces(rng):
    # Two unit cubes touching at x = 1: their intersection is a face, not a solid (catalogue R9),
    # and their union has no gap there. Both backends must see that, along rays across the face.
    objs = [{"shape": "cube"}, {"shape": "cube", "transform": [{"translate": [2, 0, 0]}]}]

    def scene(op):
        return scene_from_dict({"camera": {"eye": [0, 0, 8], "look_at": [0, 0, 0], "fov": 40, "resolution": [8, 8]},
                                "lights": [{"position": [3, 3, 3]}], "materials": {"m": {"color": [1, 1, 1]}},
                                "objects": [{"shape": op, "material": "m", "children": objs}]})

    n = 500
    o = np.c_[np.full(n, -5.0), rng.uniform(-0.9, 0.9, (n, 2))]
    d = np.broadcast_to([1.0, 0.0, 0.0], (n, 3))
    for backend in ("numpy", "numba"):
        assert not intersect_rays(scene("intersection"), o, d, backend=backend)["hit"].any(), backend
        inside = intersect_rays(scene("union"), o + [5.5, 0, 0], d, backend=backend)  # from x = 0.5
        np.testing.assert_allclose(inside["P"][:, 0], 3.0, rtol=1e-12)
        assert np.all(inside["N"][:, 0] == 1.0), backend


@pytest.mark.parametrize("op", ["union", "intersection", "difference"])
def test_compiled_csg_breaks_ties_as_numpy(op, rng):
    # A cube and the same cube stretched along z share their x faces: rays along x meet both
    # at exactly the same t. csg.combine's stable sort puts the left operand first there, so
    # its endpoint (its leaf) is the one kept; the compiled merge must keep the same one.
    objs = [{"shape": "cube"}, {"shape": "cube", "transform": [{"scale": [1, 1, 2]}]}]
    scene = scene_from_dict({"camera": {"eye": [0, 0, 8], "look_at": [0, 0, 0], "fov": 40, "resolution": [8, 8]},
                             "lights": [{"position": [3, 3, 3]}], "materials": {"m": {"color": [1, 1, 1]}},
                             "objects": [{"shape": op, "material": "m", "children": objs}]})
    n = 400
    o = np.c_[np.full(n, -5.0), rng.uniform(-0.9, 0.9, (n, 2))]
    d = np.broadcast_to([1.0, 0.0, 0.0], (n, 3))
    a = intersect_rays(scene, o, d, backend="numpy")
    b = intersect_rays(scene, o, d, backend="numba")
    if op != "difference":
        assert a["hit"].all()
        assert np.all(a["leaf"] == a["leaf"][0])  # one operand's face, the same on every ray
    for k in ("t", "id", "leaf", "N", "P", "err"):
        assert np.array_equal(a[k], b[k]), k


def test_compiled_light_tree_keeps_the_continuation_and_depth_limits():
    # 70 clear ior-1 panes over the left half of a mirror and a glass ball: each pane continues
    # the ray straight without using depth (up to MAX_CONTINUATIONS = 64 along a path), the mirror
    # and the ball use it up (max_depth 3), and transmit 0.99 keeps the weights above the bailout.
    # The compiled tree (tracer/kernels/tree.py) must give the numpy path's image and ray counts.
    panes = [{"shape": "cube", "material": "pane", "transform": [{"scale": [1.5, 3, 0.01]},
                                                                 {"translate": [-1.5, 0, 3 - 0.04 * i]}]}
             for i in range(70)]  # the left half of the picture: 70 panes, the limit stops the paths
    objs = panes + [{"shape": "sphere", "material": "glass", "transform": [{"translate": [0.9, 0, -1]}]},
                    {"shape": "cube", "material": "mirror", "transform": [{"scale": [3, 3, 0.05]},
                                                                          {"translate": [0, 0, -3]}]}]
    mats = {"pane": {"color": [1, 1, 1], "ambient": 0.02, "diffuse": 0.1, "transmit": 0.99, "ior": 1.0},
            "glass": {"color": [1, 0.8, 0.8], "ambient": 0.1, "specular": 0.5, "transmit": 0.8, "ior": 1.5},
            "mirror": {"color": [1, 1, 1], "ambient": 0.05, "diffuse": 0.2, "reflect": 0.8}}
    scene = scene_from_dict({"camera": {"eye": [0, 0, 8], "look_at": [0, 0, 0], "fov": 30, "resolution": [12, 12]},
                             "render": {"max_depth": 3},
                             "lights": [{"position": [4, 4, 6]}], "materials": mats, "objects": objs})
    a, b = RenderStats(), RenderStats()
    ia = render(scene, backend="numpy", stats=a, aovs="all")
    ib = render(scene, backend="numba", stats=b, aovs="all")
    assert a.rays["continuation"] >= 64 * 60 and a.rays["reflection"] > 0 and a.rays["refraction"] > 0
    assert a.rays == b.rays
    for k in ia:
        assert np.array_equal(ia[k], ib[k]), k


def test_float32_backends_agree_on_hits():
    scene = _small(load_scene(BUILTIN_SUITE / "27_many_objects.yaml"), 64)
    a = render(scene, aovs="id,Z", precision="float32", backend="numpy")
    b = render(scene, aovs="id,Z", precision="float32", backend="numba")
    assert np.mean(a["id"] != b["id"]) < 1e-3
    same = a["id"] == b["id"]
    np.testing.assert_allclose(b["Z"][same & np.isfinite(a["Z"])], a["Z"][same & np.isfinite(a["Z"])], rtol=1e-5)


def test_extent_counts_agree_without_extents():
    # Extents off, every ray meets every object: both backends count N = f N = tests exactly.
    scene = _small(load_scene(BUILTIN_SUITE / "22_extents_off.yaml"))
    stats = {}
    for backend in ("numpy", "numba"):
        st = RenderStats()
        render(scene, stats=st, backend=backend, threads=2)
        stats[backend] = [(s["N"], s["extent_hits"], s["primitive_tests"]) for s in st.objects]
    assert stats["numpy"] == stats["numba"]
    # With extents the hierarchy culls by the nearest hit so far, whose order differs: the counts
    # stay consistent (N >= f N >= tests) and N is bounded by the rays traced.
    scene = _small(load_scene(BUILTIN_SUITE / "27_many_objects.yaml"))
    st = RenderStats()
    render(scene, stats=st, backend="numba")
    total = sum(st.rays.values())
    for s in st.objects:
        assert total >= s["N"] >= s["extent_hits"] >= s["primitive_tests"] >= 0
    assert sum(s["primitive_tests"] for s in st.objects if s["bounded"]) < 0.2 * total * (len(st.objects) - 1)


def test_backend_is_validated():
    from raycheck.tracer.errors import UsageError

    scene = load_scene(BUILTIN_SUITE / "02_sphere.yaml")
    with pytest.raises(UsageError, match="numba, numpy"):
        Engine(scene, backend="cuda")
    with pytest.raises(UsageError, match="threads"):
        render(scene, threads=0)


def test_numba_and_drjit_share_a_process(tmp_path):
    """Mitsuba (drjit's libLLVM) and numba (llvmlite's LLVM) in one process, both working, either order."""
    mitsuba = require_reference("mitsuba")
    variant, _ = mitsuba.select_variant()
    code = textwrap.dedent(f"""
        import numpy as np
        import mitsuba as mi
        mi.set_variant({variant!r})
        from raycheck.tracer import load_scene, render
        from raycheck.reports.suite import BUILTIN_SUITE
        def mi_t():
            s = mi.load_dict({{"type": "scene", "s": {{"type": "sphere"}}}})
            si = s.ray_intersect(mi.Ray3f(mi.Point3f(0, 0, -5), mi.Vector3f(0, 0, 1)))
            return float(np.array(si.t).ravel()[0])
        a = mi_t()
        scene = load_scene(BUILTIN_SUITE / "09_shadow.yaml")
        f1 = render(scene, backend="numba", threads=2)
        b = mi_t()
        f2 = render(scene, backend="numpy", threads=1)
        print(a, b, all(np.array_equal(f1[k], f2[k]) for k in f1))
    """)
    env = dict(os.environ)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    a, b, same = r.stdout.split()[-3:]
    assert abs(float(a) - 4.0) < 1e-5 and abs(float(b) - 4.0) < 1e-5
    assert same == "True"


def test_cli_backend_and_threads(tmp_path, capsys):
    from raycheck.cli import main
    from raycheck.tracer.imageio import read_exr as read_image

    scene = BUILTIN_SUITE / "17_csg_union.yaml"
    a, b = tmp_path / "a.exr", tmp_path / "b.exr"
    assert main(["render", str(scene), "-o", str(a), "--backend", "numpy", "--threads", "1", "-q"]) == 0
    assert main(["render", str(scene), "-o", str(b), "--backend", "numba", "--threads", "2", "-q"]) == 0
    fa, fb = read_image(a), read_image(b)
    for k in ("R", "G", "B", "Z", "id"):
        assert np.array_equal(fa[k], fb[k]), k
    assert main(["render", str(scene), "-o", str(a), "--threads", "0"]) == 2
    assert "--threads 0" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["02_sphere", "25_nonsquare_pixels"])
def test_compiled_primary_rays_match_pixel_rays(name):
    from raycheck.tracer.kernels.camera import pixel_rays as compiled_rays
    from raycheck.tracer.render import pixel_rays

    scene = load_scene(BUILTIN_SUITE / f"{name}.yaml")
    for k in (1, 2, 3):
        o, d = pixel_rays(scene, 5, 700, samples=k)
        oc, dc = compiled_rays(scene, 5, 700, samples=k)
        assert np.array_equal(o, oc) and np.array_equal(d, dc), k


@pytest.mark.parametrize("name", ["09_shadow", "10_two_lights", "19_csg_drilled_cube"])
def test_direct_light_pass_counts_the_same_rays(name):
    # tracer/kernels/tile.py traces primary rays and feelers in one pass: the same ray counts
    # and extent counts (extents off: every ray meets every object) as the staged numpy path.
    scene = _small(load_scene(BUILTIN_SUITE / f"{name}.yaml"))
    scene = dataclasses.replace(scene, render=dataclasses.replace(scene.render, extents=False))
    got = {}
    for backend in ("numpy", "numba"):
        st = RenderStats()
        render(scene, stats=st, backend=backend, threads=1)
        got[backend] = (st.rays, [(s["N"], s["extent_hits"], s["primitive_tests"]) for s in st.objects])
    assert got["numpy"][0]["shadow"] > 0
    assert got["numpy"] == got["numba"]


def test_small_bvh_built_in_python_is_the_compiled_tree(rng):
    from raycheck.tracer import bvh

    for n in (1, 7, bvh.SMALL_BUILD):
        c = rng.uniform(-5, 5, (n, 3))
        r = rng.uniform(0.01, 0.5, (n, 3))
        a = bvh._build(c - r, c + r, bvh.LEAF_MAX, bvh.BINS)
        b = bvh._compiled()(c - r, c + r, bvh.LEAF_MAX, bvh.BINS)
        assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True)), n


def test_cli_picks_numpy_only_for_small_renders(monkeypatch):
    from raycheck.tracer.render import auto_backend

    monkeypatch.delenv("RAYCHECK_BACKEND", raising=False)
    small = load_scene(BUILTIN_SUITE / "02_sphere.yaml")
    assert auto_backend(small) == "numpy"
    # A plain scene of at most SIMPLE_OBJECTS objects stays on numpy up to SIMPLE_RENDER_RAYS rays
    # (numba's set-up in a fresh process costs more than that render), and goes to numba past them.
    assert auto_backend(_small(small, 512)) == "numpy"
    assert auto_backend(_small(small, 1024)) == "numba"
    assert auto_backend(_small(load_scene(BUILTIN_SUITE / "19_csg_drilled_cube.yaml"), 512)) == "numba"  # CSG
    assert auto_backend(load_scene(BUILTIN_SUITE / "27_many_objects.yaml")) == "numba"  # 301 objects
    monkeypatch.setenv("RAYCHECK_BACKEND", "numba")
    assert auto_backend(small) == "numba"
