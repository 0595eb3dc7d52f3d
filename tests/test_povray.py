"""Real POV-Ray 3.7 checks: sandbox, limits and the trace(), t-list and shadow oracles.

Renders are in test_povray_renders.py.

Every check here runs the real ``povray`` (never a mock). The ``povray``
fixture skips when POV-Ray is missing, and fails instead when
``RAYCHECK_STRICT=1`` (CI). Expected values come from closed forms computed
here, independent of our tracer.
"""

from __future__ import annotations

import copy
import time

import numpy as np
import pytest
from conftest import missing
from conftest import pov_camera as _cam
from povray_support import _normal_to_world, _quadratic, _to_object, analytic_hits, shading_scene

from raycheck.reference import povray as pv
from raycheck.reference import povray_sandbox
from raycheck.tracer.errors import ReferenceFailed, ReferenceMissing
from raycheck.tracer.scene import scene_from_dict

pytestmark = pytest.mark.usefixtures("private_cache")


# ---- Scenes ------------------------------------------------------------------------

TETRA = {"vertices": [[0, 1, 0], [-0.8, -0.5, 0.5], [0.8, -0.5, 0.5], [0, -0.5, -0.9]],
         "faces": [[1, 2, 0], [2, 3, 0], [3, 1, 0], [1, 3, 2]]}

#: A generic affine map (rotation, non-uniform scale, shear) for every primitive.
SHEAR = [[0.9, 0.3, -0.2, 0.0], [-0.1, 1.2, 0.25, 0.0], [0.35, -0.15, 0.7, 0.0], [0, 0, 0, 1]]


def primitives_scene():
    prims = [
        {"shape": "sphere"},
        {"shape": "cube"},
        {"shape": "tapered_cylinder", "s": 0.4},
        {"shape": "tapered_cylinder", "s": 0.3, "open": True},
        {"shape": "tapered_cylinder", "s": 1.0},
        {"shape": "tapered_cylinder", "s": 0.0},
        {"shape": "torus", "major_radius": 1.0, "minor_radius": 0.35},
        {"shape": "mesh", **TETRA},
        {"shape": "plane"},
    ]
    objs = []
    for i, pr in enumerate(prims):
        # far apart (a ray aimed at one from <= 8 units cannot reach another first)
        pos = [1000.0 * i, 37.0 * i, -500.0 * i] if pr["shape"] != "plane" else [0.0, -4000.0, 0.0]
        objs.append({**pr, "transform": [{"matrix": SHEAR}, {"rotate": [13.0 * i, 7.0 + i, -21.0]},
                                         {"translate": pos}]})
    return scene_from_dict({"camera": _cam(), "objects": objs})


def _rays_at(node, rng, n, radius=8.0, spread=1.3):
    """Rays from random directions aimed at random points of a node's object-space box (world space)."""
    M = node.world_from_object
    tgt_obj = rng.uniform(-spread, spread, (n, 3))
    if node.shape == "plane":
        tgt_obj[:, 1] = rng.uniform(-0.01, 0.01, n)
        tgt_obj[:, [0, 2]] *= 20
    if node.shape == "tapered_cylinder":
        tgt_obj[:, 2] = rng.uniform(-0.2, 1.2, n)
    tgt = tgt_obj @ M[:3, :3].T + M[:3, 3]
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    o = tgt + radius * u
    d = (tgt - o) * rng.uniform(0.05, 3.0, (n, 1))  # non-unit directions: t is in their units
    return o, d


# ---- Availability, sandbox, limits ---------------------------------------------------


def test_missing_povray_is_reported(monkeypatch, tmp_path):
    monkeypatch.setenv("RAYCHECK_POVRAY", str(tmp_path / "no-such-povray"))
    ok, why = pv.available()
    assert not ok and "apt-get install povray" in why
    scene = primitives_scene()
    with pytest.raises(ReferenceMissing, match="apt-get install povray"):
        pv.render(scene)
    with pytest.raises(ReferenceMissing, match="apt-get install povray"):
        pv.trace_oracle(scene, np.zeros((1, 3)), np.ones((1, 3)))


def test_version(povray):
    assert povray.version().startswith("3.7")


def _writer_sdl(path: str) -> str:
    return f'#version 3.7;\n#fopen F "{path}" write\n#write(F, "escaped")\n#fclose F\n'


def test_sandbox_blocks_writes_and_reads_outside_the_run_folder(povray, tmp_path, monkeypatch):
    mode, desc = povray.sandbox_status()  # raises with RAYCHECK_POVRAY_SANDBOX=require and none working
    if mode == "none":
        missing(f"no OS sandbox for POV-Ray here: {desc}")
    outside = tmp_path / "outside"
    outside.mkdir()
    outside.chmod(0o777)
    secret = tmp_path / "secret.txt"
    secret.write_text("1")
    secret.chmod(0o644)
    modes = [mode] + (["userns"] if mode == "namespace" and povray_sandbox._probe_mode("userns")[0] else [])
    for m in modes:
        monkeypatch.setenv("RAYCHECK_POVRAY_SANDBOX", m)
        for target in (outside / f"{m}.txt", "../escape.txt", "/usr/escape.txt"):
            # The failure shows as "Cannot open" or as a parse error, by POV-Ray build and path;
            # what matters is that it fails and that nothing lands outside (checked below).
            with pytest.raises(ReferenceFailed, match="Cannot open|Parse Error|Cannot parse input"):
                povray.run_sdl(_writer_sdl(str(target)))
        with pytest.raises(ReferenceFailed):
            povray.run_sdl(f'#version 3.7;\n#fopen F "{secret}" read\n#read(F, X)\n#fclose F\n')
        # the run folder itself is writable
        r = povray.run_sdl(_writer_sdl("inside.txt"), want=["inside.txt"])
        assert r.outputs["inside.txt"] == b"escaped" and r.sandbox == m
    assert list(outside.iterdir()) == []
    # control: without the OS sandbox POV-Ray's own restrictions do not stop the write
    monkeypatch.setenv("RAYCHECK_POVRAY_SANDBOX", "off")
    povray.run_sdl(_writer_sdl(str(outside / "unsandboxed.txt")))
    assert (outside / "unsandboxed.txt").read_text() == "escaped"


def test_timeout_kills_a_runaway_scene(povray):
    t0 = time.perf_counter()
    with pytest.raises(ReferenceFailed, match="did not finish within"):
        povray.run_sdl("#version 3.7;\n#declare I = 0;\n#while (1)\n#declare I = I + 1;\n#end\n", timeout=2)
    assert time.perf_counter() - t0 < 10


def test_memory_limit(povray):
    with pytest.raises(ReferenceFailed):
        povray.run_sdl("#version 3.7;\n#declare A = array[400000000];\n#declare A[399999999] = 1;\n",
                       memory=1024 ** 3, timeout=60)


# ---- trace() against closed forms ------------------------------------------------------


def test_trace_oracle_primitives_match_closed_forms(povray, rng):
    scene = primitives_scene()
    os_, ds, owner = [], [], []
    for i, node in enumerate(scene.objects):
        o, d = _rays_at(node, rng, 150, spread=0.5 if node.shape == "mesh" else 1.3)
        os_.append(o)
        ds.append(d)
        owner.append(np.full(len(o), i))
    o, d, owner = np.concatenate(os_), np.concatenate(ds), np.concatenate(owner)
    res = povray.trace_oracle(scene, o, d)
    report = {}
    for i, node in enumerate(scene.objects):
        sel = owner == i
        t, P, N, robust = analytic_hits(node, o[sel], d[sel])
        hit_a = np.isfinite(t)
        got_obj = res["object"][sel]
        mine = got_obj == i
        use = robust
        assert np.array_equal(mine[use], hit_a[use]), f"{node.shape} {node.params}: hit/miss differs"
        both = use & hit_a & mine
        assert both.sum() >= 40, (node.shape, both.sum())
        scale = 1.0 + np.linalg.norm(P[both], axis=1)
        errP = np.linalg.norm(res["P"][sel][both] - P[both], axis=1) / scale
        errN = np.linalg.norm(res["N"][sel][both] - N[both], axis=1)
        errT = np.abs(res["t"][sel][both] - t[both]) / t[both]
        report[f"{i}:{node.shape}"] = (errP.max(), errN.max(), errT.max(), int(both.sum()), int((~use).sum()))
        assert errP.max() <= 1e-9, (node.shape, node.params, errP.max())
        assert errT.max() <= 1e-9, (node.shape, node.params, errT.max())
        assert errN.max() <= 1e-9, (node.shape, node.params, errN.max())
    print("\ntrace() vs closed form (max rel |dP|, max |dN|, max rel dt, rays compared, rays skipped):")
    for k, v in report.items():
        print(f"  {k:22s} {v[0]:.2e} {v[1]:.2e} {v[2]:.2e} {v[3]:4d} {v[4]:3d}")
    # misses are reported as the layout says
    miss = ~res["hit"]
    assert np.all(res["object"][miss] == -1) and np.all(res["N"][miss] == 0) and np.all(np.isinf(res["t"][miss]))


def test_mesh_precision_triangles_vs_float32_mesh(povray, rng):
    """Standalone triangles are double; a mesh operand of a CSG (POV-Ray ``mesh``) is float32."""
    tf = [{"matrix": SHEAR}, {"rotate": [20, 30, 40]}, {"translate": [0.3, -0.2, 0.1]}]
    tetra = {"shape": "mesh", **TETRA, "transform": tf}
    doc = {"camera": _cam(), "objects": [
        tetra,
        {"shape": "intersection",
         "children": [copy.deepcopy(tetra), {"shape": "sphere", "transform": [{"scale": 50}]}]},
    ]}
    scene = scene_from_dict(doc)
    node = scene.objects[0]
    o, d = _rays_at(node, rng, 300, spread=0.9)
    t, P, N, robust = analytic_hits(node, o, d, edge_tol=1e-4)  # float32 vertices move edges by ~1e-7
    keep = robust & np.isfinite(t)
    errs = {}
    for idx in (0, 1):
        r = povray.trace_oracle(scene, o[keep], d[keep], objects=[idx])
        assert r["hit"].all()
        errs[idx] = (np.linalg.norm(r["P"] - P[keep], axis=1) / (1 + np.linalg.norm(P[keep], axis=1))).max()
        # outward normals in both forms (the exporter reverses the winding for POV-Ray)
        assert (np.einsum("ij,ij->i", r["N"], N[keep]) > 0.999).all()
    print(f"\nmesh hit-point error: triangles {errs[0]:.2e}, float32 mesh (CSG operand) {errs[1]:.2e}")
    assert errs[0] <= 1e-9
    assert 1e-12 < errs[1] <= 1e-5
    assert scene.objects[1].children[0].leaf_index in pv.to_sdl(scene).float32_leaves


# ---- CSG: t-lists and first hits ---------------------------------------------------------


def _prim_intervals(node, o_w, d_w):
    """(entry, exit, n_entry, n_exit) intervals of one convex closed primitive along rays (world normals)."""
    o, d, inv = _to_object(node, o_w, d_w)
    n = len(o)
    if node.shape == "sphere":
        t0, t1, _ = _quadratic((d * d).sum(1), 2 * (o * d).sum(1), (o * o).sum(1) - 1)
        n0, n1 = o + t0[:, None] * d, o + t1[:, None] * d
    elif node.shape in ("cube", "tapered_cylinder"):
        assert node.shape == "cube" or node.params["s"] == 1.0
        lo = np.full(n, -np.inf)
        hi = np.full(n, np.inf)
        n0 = np.zeros((n, 3))
        n1 = np.zeros((n, 3))
        axes = range(3) if node.shape == "cube" else [2]
        bounds = {0: (-1, 1), 1: (-1, 1), 2: (-1, 1) if node.shape == "cube" else (0, 1)}
        for ax in axes:
            a, b = bounds[ax]
            with np.errstate(divide="ignore", invalid="ignore"):
                ta, tb = (a - o[:, ax]) / d[:, ax], (b - o[:, ax]) / d[:, ax]
            near, far = np.minimum(ta, tb), np.maximum(ta, tb)
            sgn = np.where(ta < tb, -1.0, 1.0)
            upd = near > lo
            lo = np.where(upd, near, lo)
            n0[upd] = 0
            n0[upd, ax] = sgn[upd]
            upd = far < hi
            hi = np.where(upd, far, hi)
            n1[upd] = 0
            n1[upd, ax] = -sgn[upd]
        if node.shape == "tapered_cylinder":
            t0, t1, _ = _quadratic(d[:, 0] ** 2 + d[:, 1] ** 2, 2 * (o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1]),
                                   o[:, 0] ** 2 + o[:, 1] ** 2 - 1)
            upd = t0 > lo
            lo = np.where(upd, t0, lo)
            q = o + t0[:, None] * d
            n0[upd] = np.column_stack([q[:, 0], q[:, 1], np.zeros(n)])[upd]
            upd = t1 < hi
            hi = np.where(upd, t1, hi)
            q = o + t1[:, None] * d
            n1[upd] = np.column_stack([q[:, 0], q[:, 1], np.zeros(n)])[upd]
            hi = np.where(np.isnan(t0), -np.inf, hi)  # the ray misses the infinite cylinder
        t0, t1 = np.where(lo < hi, lo, np.nan), np.where(lo < hi, hi, np.nan)
    else:
        raise ValueError(node.shape)
    return t0, t1, _normal_to_world(inv, n0), _normal_to_world(inv, n1)


def analytic_tlists(node, o, d):
    """Per ray, a list of (t_in, t_out, n_in, n_out) for a CSG tree of convex primitives."""
    n = len(o)
    if not node.is_csg:
        t0, t1, n0, n1 = _prim_intervals(node, o, d)
        return [[(t0[i], t1[i], n0[i], n1[i])] if np.isfinite(t0[i]) else [] for i in range(n)]
    kids = [analytic_tlists(c, o, d) for c in node.children]
    out = []
    for i in range(n):
        ev = []
        for k, lst in enumerate(kids):
            sign = -1.0 if (node.shape == "difference" and k > 0) else 1.0
            for a, b, na, nb in lst[i]:
                ev.append((a, k, +1, sign * na))
                ev.append((b, k, -1, sign * nb))
        ev.sort(key=lambda e: e[0])
        inside = [0] * len(kids)

        def state():
            if node.shape == "union":
                return any(inside)
            if node.shape == "intersection":
                return all(inside)
            return inside[0] and not any(inside[1:])

        res, cur, start = [], state(), None
        for t, k, delta, nrm in ev:
            inside[k] += delta
            new = state()
            if new and not cur:
                start = (t, nrm)
            elif cur and not new:
                res.append((start[0], t, start[1], nrm))
            cur = new
        out.append(res)
    return out


def csg_scene():
    drilled = {"shape": "difference",
               "transform": [{"scale": 0.55}, {"rotate": [10, 30, 5]}, {"translate": [-0.9, 0.1, 0.6]}],
               "children": [
                   {"shape": "cube"},
                   {"shape": "union", "transform": [{"rotate": [5, -8, 3]}], "children": [
                       {"shape": "tapered_cylinder", "transform": [{"scale": [0.55, 0.45, 3]},
                                                                     {"translate": [0.05, 0, -1.5]}]},
                       {"shape": "sphere", "transform": [{"scale": [1.3, 1.25, 1.35]}]}]},
                   {"shape": "sphere", "transform": [{"scale": 0.3}, {"translate": [0.9, 0.9, 0.9]}]}]}
    lens = {"shape": "intersection", "transform": [{"scale": 0.9}, {"translate": [0.9, 0.55, 1.6]}],
            "children": [{"shape": "sphere", "transform": [{"translate": [0, 0, -0.7]}]},
                         {"shape": "sphere", "transform": [{"translate": [0, 0, 0.7]}]}]}
    return scene_from_dict({"camera": _cam(), "objects": [drilled, lens]})


def _rays_through(center, rng, n, spread, radius=6.0):
    tgt = np.asarray(center) + rng.uniform(-spread, spread, (n, 3))
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    o = tgt + radius * u
    return o, (tgt - o) * rng.uniform(0.2, 2.0, (n, 1))


def test_tlist_oracle_nested_csg_matches_interval_arithmetic(povray, rng):
    from raycheck.reference.metrics import tlist_agreement

    scene = csg_scene()
    for idx, center, spread in ((0, [-0.9, 0.1, 0.6], 0.6), (1, [0.9, 0.55, 1.6], 0.6)):
        o, d = _rays_through(center, rng, 300, spread)
        res = povray.tlist_oracle(scene, o, d, idx)
        ana = analytic_tlists(scene.objects[idx], o, d)
        ana_iv = [np.array([(a, b) for a, b, _, _ in lst]).reshape(-1, 2) for lst in ana]
        # leave out rays with crossings closer together than trace()'s 1e-4 step or nearly tangent
        ok = []
        for i, lst in enumerate(ana):
            ts = np.sort(np.concatenate([[a, b] for a, b, _, _ in lst])) if lst else np.array([])
            step_ok = len(ts) < 2 or np.min(np.diff(ts)) * np.linalg.norm(d[i]) > 1e-3
            ok.append(step_ok)
        ok = np.array(ok)
        assert ok.mean() > 0.9
        agree = tlist_agreement([ana_iv[i] for i in np.flatnonzero(ok)],
                                [res["intervals"][i] for i in np.flatnonzero(ok)], rtol=1e-9)
        assert agree["agree"], agree
        assert sum(len(a) for a in ana_iv) > 100
        assert not res["truncated"].any()
        # normals at every crossing: outward of the result (subtracted surfaces flipped)
        for i in np.flatnonzero(ok):
            want = [n for _, _, na, nb in ana[i] for n in (na, nb)]
            got = res["N"][i, :res["count"][i]]
            assert np.allclose(got, np.array(want).reshape(-1, 3), atol=1e-9)
        # and the first hit of trace_oracle is the first entry
        first = povray.trace_oracle(scene, o[ok], d[ok], objects=[idx])
        t_ana = np.array([ana[i][0][0] if ana[i] else np.inf for i in np.flatnonzero(ok)])
        assert np.array_equal(np.isfinite(t_ana), first["hit"])
        h = first["hit"]
        assert np.allclose(first["t"][h], t_ana[h], rtol=1e-9, atol=0)


def test_shadow_oracle_matches_segment_tests(povray, rng):
    scene = scene_from_dict({"camera": _cam(), "lights": [{"position": [0.5, 4, 0.3]}, {"position": [-3, 2, 1]}],
                             "objects": [{"shape": "sphere", "transform": [{"scale": [0.8, 0.5, 0.6]},
                                                                           {"translate": [0, 1, 0]}]},
                                         {"shape": "plane"}]})
    pts = np.column_stack([rng.uniform(-3, 3, 400), np.zeros(400), rng.uniform(-3, 3, 400)])
    occ = povray.shadow_oracle(scene, pts)
    assert occ.shape == (400, 2)
    sph = scene.objects[0]
    for li, light in enumerate(scene.lights):
        d = np.asarray(light.position) - pts
        o_, d_, _ = _to_object(sph, pts, d)
        t0, t1, rel = _quadratic((d_ * d_).sum(1), 2 * (o_ * d_).sum(1), (o_ * o_).sum(1) - 1)
        want = np.isfinite(t0) & (((t0 > 1e-6) & (t0 < 1)) | ((t1 > 1e-6) & (t1 < 1)))
        robust = np.abs(rel) > 1e-6
        assert np.array_equal(occ[robust, li], want[robust])
        assert 20 < want.sum() < 380


def test_oracle_speed(povray, rng):
    """trace() throughput on pixel-centre rays of a 2-object scene (reported, loosely bounded)."""
    scene = shading_scene()
    cam = scene.camera
    rows, cols = np.mgrid[0:96, 0:128]
    d = cam.directions(cols.ravel() * (cam.resolution[0] / 128) + 0.5, rows.ravel() * (cam.resolution[1] / 96) + 0.5)
    o = np.tile(np.asarray(cam.eye, float), (len(d), 1))
    r = povray.trace_oracle(scene, o, d)
    print(f"\ntrace() oracle: {len(d)} rays x {len(scene.objects)} objects in {r['wall_time']:.2f} s "
          f"= {r['rays_per_second']:.0f} rays/s (parse time {r['parse_time']:.2f} s summed over processes)")
    assert r["rays_per_second"] > 2000


def test_oracle_numbers_are_exact(povray, rng):
    """Rays go in with 17 significant digits and hit points come back with 17 (|x| >= 1e-19)."""
    scene = scene_from_dict({"camera": _cam(), "objects": [{"shape": "plane"}]})
    n = 300
    mag = 10.0 ** rng.integers(-30, 4, (n, 2))
    o = np.column_stack([rng.normal(size=n) * mag[:, 0], rng.uniform(1, 5, n), rng.normal(size=n) * mag[:, 1]])
    d = np.tile([0.0, -1.0, 0.0], (n, 1)) * rng.uniform(0.1, 10, (n, 1))
    r = povray.trace_oracle(scene, o, d)
    assert r["hit"].all() and np.all(r["P"][:, 1] == 0)
    for k in (0, 2):  # P = O + t D with D along -y: x and z come back unchanged
        big = np.abs(o[:, k]) >= 1e-19
        assert big.sum() > 100 and (~big).sum() > 20
        assert np.array_equal(r["P"][big, k], o[big, k])
        assert np.abs(r["P"][~big, k] - o[~big, k]).max() <= 1e-35
    np.testing.assert_allclose(r["t"], o[:, 1] / np.linalg.norm(d, axis=1), rtol=1e-15)


def test_tlist_oracle_top_level_union_has_no_inner_surfaces(povray, rng):
    # A union of two overlapping balls and a cube: the oracle writes it as merge, so trace() reports only
    # the solid's boundary (with union it would also stop on each operand's surface inside the other).
    from raycheck.reference.metrics import tlist_agreement

    union = {"shape": "union", "children": [
        {"shape": "sphere", "transform": [{"scale": 0.8}, {"translate": [-0.4, 0, 0]}]},
        {"shape": "sphere", "transform": [{"scale": 0.7}, {"translate": [0.45, 0.1, 0]}]},
        {"shape": "cube", "transform": [{"scale": 0.4}, {"rotate": [20, 30, 0]}, {"translate": [0, 0.6, 0.2]}]}]}
    scene = scene_from_dict({"camera": _cam(), "objects": [union]})
    o, d = _rays_through([0, 0.2, 0], rng, 300, 0.5)
    res = povray.tlist_oracle(scene, o, d, 0)
    ana = analytic_tlists(scene.objects[0], o, d)
    ana_iv = [np.array([(a, b) for a, b, _, _ in lst]).reshape(-1, 2) for lst in ana]
    ok = np.array([len(ts) < 2 or np.min(np.diff(ts)) * np.linalg.norm(d[i]) > 1e-3
                   for i, ts in enumerate(np.sort(np.concatenate([[a, b] for a, b, _, _ in lst])) if lst
                                          else np.array([]) for lst in ana)])
    assert ok.mean() > 0.9
    agree = tlist_agreement([ana_iv[i] for i in np.flatnonzero(ok)],
                            [res["intervals"][i] for i in np.flatnonzero(ok)], rtol=1e-9)
    assert agree["agree"], agree
    assert sum(len(a) for a in ana_iv) > 100


@pytest.mark.parametrize("name", ["19_csg_drilled_cube", "27_many_objects"])
def test_trace_against_the_union_is_the_nearest_hit_over_the_objects(povray, name):
    """The shadow oracle's any_object mode (one trace() per ray against a union of the objects) finds
    bit for bit the hits that one trace() per object finds (a CSG scene and 301 objects)."""
    from raycheck.reports.suite import BUILTIN_SUITE
    from raycheck.tracer import load_scene

    scene = load_scene(BUILTIN_SUITE / f"{name}.yaml")
    rng = np.random.default_rng(3)
    o = rng.uniform(-3, 3, (300, 3))
    o[:, 1] = np.abs(o[:, 1]) + 0.2
    d = rng.normal(size=(300, 3))
    each = pv.trace_oracle(scene, o, d, no_cache=True)
    union = pv.trace_oracle(scene, o, d, no_cache=True, any_object=True)
    assert 50 < each["hit"].sum() < 300
    for k in ("hit", "P", "N", "t"):
        assert np.array_equal(each[k], union[k]), k
    assert set(np.unique(union["object"])) <= {-1, 0}
