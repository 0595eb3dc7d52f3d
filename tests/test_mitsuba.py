"""reference.mitsuba against the real Mitsuba 3: variant probe, ray oracle, calibration, direct light.

The ``mitsuba`` fixture skips these tests with the reason when Mitsuba cannot
run here, unless ``RAYCHECK_STRICT=1`` (CI), where that is a failure.
"""

import os

import numpy as np
import pytest
from conftest import missing, require_reference

from raycheck.exporters import mitsuba as mx
from raycheck.reference import mitsuba as R
from raycheck.tracer.errors import ReferenceFailed, ReferenceMissing
from raycheck.tracer.scene import scene_from_dict

LLVM15 = "/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1"


@pytest.fixture(scope="session")
def mitsuba():
    return require_reference("mitsuba").select_variant()[0]


@pytest.fixture(autouse=True)
def _private_cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("RAYCHECK_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "mitsuba-cache"))


def variants(best):
    """The chosen variant, plus scalar_rgb (the fallback must be right too)."""
    return [best] if best == R.SCALAR_VARIANT else [best, R.SCALAR_VARIANT]


def make_scene(objects, *, camera=None, lights=None, materials=None, render=None):
    doc = {
        "camera": camera or {"eye": [0.4, 1.6, 6.0], "look_at": [0.0, 0.4, 0.0], "up": [0.0, 1.0, 0.0],
                             "fov": 45, "resolution": [48, 36]},
        "lights": lights if lights is not None else [],
        "materials": materials or {},
        "objects": objects,
    }
    if render:
        doc["render"] = render
    return scene_from_dict(doc)


# ---- Variant choice -----------------------------------------------------------------


def test00_missing_mitsuba_is_reported_with_the_install_hint(monkeypatch):
    monkeypatch.setattr(R, "_mitsuba_installed", lambda: False)
    ok, reason = R.available()
    assert not ok and "pip install mitsuba" in reason
    with pytest.raises(ReferenceMissing, match="not installed"):
        R.render_aov(make_scene([{"shape": "sphere"}]))


def test01_variant_probe(mitsuba, monkeypatch):
    monkeypatch.delenv("RAYCHECK_MITSUBA_VARIANT", raising=False)  # test the probe, not a forced choice
    variant, reason = R.select_variant()
    assert variant in (R.LLVM_VARIANT, R.SCALAR_VARIANT)
    assert variant in reason
    path, major = R.find_libllvm()
    if major >= 17:
        assert variant == R.LLVM_VARIANT, reason
    assert R.version().startswith("mitsuba 3.")


@pytest.mark.skipif(not os.path.exists(LLVM15), reason="LLVM 15 is not installed here")
def test02_llvm15_abort_falls_back_to_scalar(mitsuba, monkeypatch):
    monkeypatch.delenv("RAYCHECK_MITSUBA_VARIANT", raising=False)
    variant, reason = R.select_variant(llvm_path=LLVM15, refresh=True)
    assert variant == R.SCALAR_VARIANT
    assert "falling back" in reason and "llvm_ad_rgb probe" in reason
    # the harness survived the probe's abort and goes on working
    s = make_scene([{"shape": "sphere"}])
    r = R.ray_oracle(s, np.array([[0.0, 0.0, -5.0]]), np.array([[0.0, 0.0, 1.0]]), variant=variant, no_cache=True)
    assert r["t"][0] == pytest.approx(4.0, rel=1e-6)


@pytest.mark.skipif(not os.path.exists(LLVM15), reason="LLVM 15 is not installed here")
def test02b_worker_abort_is_a_reference_failure(mitsuba, monkeypatch, tmp_path):
    """llvm_ad_rgb on LLVM 15 aborts a worker on a min/max kernel: the caller gets ReferenceFailed.

    (Ray casts and AOV renders happen not to use llvm.minimum/maximum and survive LLVM 15;
    the probe and this self-test do.) scalar_rgb keeps working with that library loaded.
    """
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", LLVM15)
    monkeypatch.setenv("DRJIT_CACHE_DIR", str(tmp_path))  # no cached kernel: LLVM must compile
    with pytest.raises(ReferenceFailed, match="aborted"):
        R._run_worker("selftest", None, R.LLVM_VARIANT, timeout=120)
    out, _, _ = R._run_worker("selftest", None, R.SCALAR_VARIANT, timeout=120)
    assert out["lo"][0] == 1.0 and out["hi"][0] == 2.0
    s = make_scene([{"shape": "sphere"}])
    r = R.ray_oracle(s, np.array([[0.0, 0.0, -5.0]]), np.array([[0.0, 0.0, 1.0]]), variant=R.SCALAR_VARIANT,
                     no_cache=True)
    assert r["t"][0] == pytest.approx(4.0, rel=1e-6)


def test03_missing_libllvm_falls_back(mitsuba, monkeypatch):
    monkeypatch.delenv("RAYCHECK_MITSUBA_VARIANT", raising=False)
    variant, reason = R.select_variant(llvm_path="/nonexistent/libLLVM.so.99", refresh=True)
    assert variant == R.SCALAR_VARIANT and "falling back" in reason


# ---- Ray oracle vs analytic -----------------------------------------------------------------


def analytic_hits(scene, o, d):
    """float64 first hits against top-level spheres, cubes and planes: (t, N, object)."""
    n = len(o)
    best = np.full(n, np.inf)
    second = np.full(n, np.inf)
    normal = np.zeros((n, 3))
    obj = np.full(n, -1)
    grazing = np.zeros(n, bool)
    for k, node in enumerate(scene.objects):
        m = node.world_from_object
        a_inv = np.linalg.inv(m[:3, :3])
        oo = (o - m[:3, 3]) @ a_inv.T
        dd = d @ a_inv.T
        t = np.full(n, np.inf)
        nobj = np.zeros((n, 3))
        edge = np.zeros(n, bool)
        if node.shape == "sphere":
            a = np.sum(dd * dd, 1)
            b = np.sum(oo * dd, 1)
            c = np.sum(oo * oo, 1) - 1
            disc = b * b - a * c
            ok = disc > 0
            t1 = (-b - np.sqrt(np.where(ok, disc, 0))) / a
            t = np.where(ok & (t1 > 1e-9), t1, np.inf)
            nobj = oo + t[:, None] * dd
            edge = ok & (disc < 1e-4 * a)
        elif node.shape == "cube":
            with np.errstate(divide="ignore", invalid="ignore"):
                t0 = (-1 - oo) / dd
                t1 = (1 - oo) / dd
            tn = np.max(np.minimum(t0, t1), 1)
            tf = np.min(np.maximum(t0, t1), 1)
            ok = (tn <= tf) & (tn > 1e-9)
            t = np.where(ok, tn, np.inf)
            axis = np.argmax(np.minimum(t0, t1), 1)
            p = oo + np.where(ok, t, 0)[:, None] * dd
            nobj[np.arange(n), axis] = np.sign(p[np.arange(n), axis])
            near_edge = np.sum(np.abs(np.abs(p) - 1) < 1e-4, 1) >= 2
            edge = ok & near_edge
        elif node.shape == "plane":
            with np.errstate(divide="ignore", invalid="ignore"):
                tp = -oo[:, 1] / dd[:, 1]
            t = np.where(tp > 1e-9, tp, np.inf)
            nobj[:, 1] = 1
        else:
            raise AssertionError(node.shape)
        with np.errstate(invalid="ignore"):
            nw = np.where(np.isfinite(t)[:, None], nobj, 0.0) @ a_inv
        nw /= np.maximum(np.linalg.norm(nw, axis=1, keepdims=True), 1e-300)
        # grazing hits are ill-conditioned (t moves by eps / cos): not a fair float32 comparison
        cos = np.abs(np.sum(nw * d, 1)) / np.linalg.norm(d, axis=1)
        edge = edge | (np.isfinite(t) & (cos < 0.02))
        closer = t < best
        second = np.where(closer, best, np.minimum(second, t))
        grazing = np.where(closer, edge, grazing)
        normal[closer] = nw[closer]
        obj = np.where(closer, k, obj)
        best = np.where(closer, t, best)
    with np.errstate(invalid="ignore"):
        tie = np.isfinite(second) & (np.abs(second - best) < 1e-5 * best)
    return best, normal, obj, grazing | tie


ORACLE_OBJECTS = [
    {"shape": "sphere", "transform": [{"scale": 0.7}, {"rotate": [10, 20, 30]}, {"translate": [-1.5, 0.5, 0.0]}]},
    {"shape": "cube", "transform": [{"scale": [0.5, 0.8, 0.3]}, {"rotate": [15, -25, 40]},
                                    {"translate": [1.2, 0.6, -0.5]}]},
    {"shape": "cube", "transform": [{"scale": [-0.4, 0.5, 0.6]}, {"rotate": [-30, 10, 5]},
                                    {"translate": [0.0, 1.6, 1.0]}]},
    {"shape": "plane", "transform": [{"rotate": [5, 0, -8]}, {"translate": [0, -0.5, 0]}]},
]


def oracle_rays(scene, n, rng):
    """Rays from a shell around the scene towards points inside the objects, plus random ones."""
    o = rng.normal(size=(n, 3))
    o = o / np.linalg.norm(o, axis=1, keepdims=True) * 6 + [0, 2.5, 0]
    o[:, 1] = np.abs(o[:, 1]) + 1.5  # above the tilted plane by at least 1
    k = rng.integers(0, len(scene.objects), n)
    local = rng.uniform(-0.9, 0.9, (n, 3))
    target = np.empty((n, 3))
    for i, node in enumerate(scene.objects):
        sel = k == i
        q = local[sel] * ([1, 0, 1] if node.shape == "plane" else 1) * (3 if node.shape == "plane" else 1)
        target[sel] = q @ node.world_from_object[:3, :3].T + node.world_from_object[:3, 3]
    d = (target - o) * rng.uniform(0.3, 3.0, (n, 1))  # not unit: t comes back in units of d
    d[: n // 10] = rng.normal(size=(n // 10, 3))
    return o, d


def test04_ray_oracle_matches_analytic_hits(mitsuba, rng):
    s = make_scene(ORACLE_OBJECTS)
    o, d = oracle_rays(s, 3000, rng)
    t_ref, n_ref, obj_ref, grazing = analytic_hits(s, o, d)
    keep = ~grazing
    assert keep.mean() > 0.97
    for variant in variants(mitsuba):
        r = R.ray_oracle(s, o, d, variant=variant)
        assert r["variant"] == variant
        assert np.array_equal(r["object"][keep], obj_ref[keep]), variant
        hit = keep & np.isfinite(t_ref)
        assert hit.sum() > 2000
        assert np.max(np.abs(r["t"][hit] - t_ref[hit]) / t_ref[hit]) < 1e-5, variant
        assert np.max(np.abs(r["N"][hit] - n_ref[hit])) < 1e-5, variant  # outward, det<0 cube included
        p_ref = o + t_ref[:, None] * d
        scale = np.linalg.norm(p_ref[hit] - o[hit], axis=1) + np.linalg.norm(p_ref[hit], axis=1)
        assert np.max(np.linalg.norm(r["P"][hit] - p_ref[hit], axis=1) / scale) < 1e-5, variant
        assert np.all(np.isinf(r["t"][~np.isfinite(t_ref) & keep]))
        assert r["rays_per_second"] > 0


def test05_ray_oracle_on_a_tessellated_ellipsoid_within_its_bound(mitsuba, rng):
    s = make_scene([{"shape": "sphere", "transform": [{"scale": [0.6, 1.2, 0.9]}, {"rotate": [20, 10, 0]}]}])
    exp = mx.to_dict(s, shading="local", rel_tolerance=1e-3)
    bound = exp.tessellation_error[0]
    assert exp.scene_dict["obj0000"]["type"] == "ply"  # not Mitsuba's (wrong) analytic sphere
    o = rng.normal(size=(2000, 3))
    o = o / np.linalg.norm(o, axis=1, keepdims=True) * 5
    target = rng.uniform(-0.4, 0.4, (2000, 3)) @ s.objects[0].world_from_object[:3, :3].T
    d = target - o
    t_ref, n_ref, _, _ = analytic_hits(s, o, d)
    r = R.ray_oracle(exp, o, d, variant=mitsuba)
    ok = np.isfinite(t_ref)
    cos = np.abs(np.sum(n_ref * d, 1)) / np.linalg.norm(d, axis=1)
    sel = ok & (cos > 0.2)
    # the hit moves along the ray by at most bound / cos
    err = np.abs(r["t"][sel] - t_ref[sel]) * np.linalg.norm(d[sel], axis=1) * cos[sel]
    assert np.max(err) <= bound * 1.01 + 1e-6
    # shading normals are close to the analytic ones, far closer than facet normals
    assert np.max(np.linalg.norm(r["Ns"][sel] - n_ref[sel], axis=1)) < 50 * bound


def test06_xml_export_loads_and_agrees_with_the_dict(mitsuba, rng):
    s = make_scene(ORACLE_OBJECTS + [{"shape": "torus", "transform": [{"translate": [0, 2, -2]}]},
                                      {"shape": "tapered_cylinder", "transform": [{"translate": [2, 0, 1]}]}],
                   materials={"m": {"specular": 0.5}})
    o, d = oracle_rays(make_scene(ORACLE_OBJECTS), 500, rng)
    a = R.ray_oracle(s, o, d, variant=mitsuba)
    b = R.xml_oracle(s, o, d, variant=mitsuba)
    assert np.array_equal(a["object"], b["object"])
    fin = np.isfinite(a["t"])
    assert np.max(np.abs(a["t"][fin] - b["t"][fin]) / a["t"][fin]) < 1e-6


def test07_shadow_oracle(mitsuba, rng):
    s = make_scene([{"shape": "sphere", "transform": [{"translate": [0, 1.5, 0]}]}, {"shape": "plane"}],
                   lights=[{"position": [0, 5, 0]}, {"position": [5, 2, 0.3]}])
    p = np.c_[rng.uniform(-2, 2, 400), np.zeros(400), rng.uniform(-2, 2, 400)]
    occ = R.shadow_oracle(s, p, normals=np.tile([0, 1.0, 0], (400, 1)), variant=mitsuba)
    assert occ.shape == (400, 2)
    # light 0 straight above: the unit sphere at height 1.5 shadows the disc whose feelers pass within 1 of its centre
    for j, light in enumerate(s.lights):
        q = np.asarray(light.position)
        dd = q - p
        c = np.array([0, 1.5, 0])
        tc = np.clip(np.sum((c - p) * dd, 1) / np.sum(dd * dd, 1), 0, 1)
        dist = np.linalg.norm(p + tc[:, None] * dd - c, axis=1)
        clear = np.abs(dist - 1) > 1e-3
        assert np.array_equal(occ[clear, j], dist[clear] < 1)
        assert occ[:, j].any()


# ---- Calibration: markers land on the pixels our camera formula predicts -------------------


MARKERS = [(-1.2, 0.3, 0.0), (0.9, 1.1, -0.5), (0.2, -0.4, 0.8), (1.5, -0.2, 0.3), (-0.6, 1.4, -1.0)]


def predicted_pixel(cam, x):
    u, v, n = cam.frame()
    rel = np.asarray(x) - np.asarray(cam.eye)
    depth = -rel @ n
    a, b = rel @ u * cam.distance / depth, rel @ v * cam.distance / depth
    nc, nr = cam.resolution
    return (a / cam.half_width + 1) * nc / 2, (1 - b / cam.half_height) * nr / 2


def test08_calibration_markers_land_on_predicted_pixels(mitsuba):
    cam = {"eye": [0.4, 0.8, 5.0], "look_at": [0.1, 0.3, 0.0], "up": [0.15, 1.0, 0.0], "fov": 45,
           "resolution": [80, 60]}
    s = make_scene([{"shape": "sphere", "transform": [{"scale": 0.06}, {"translate": list(x)}]} for x in MARKERS],
                   camera=cam)
    frame = R.render_aov(s, variant=mitsuba)
    nc, nr = s.camera.resolution
    rows, cols = np.mgrid[0:nr, 0:nc]
    for k, x in enumerate(MARKERS):
        cx, cy = predicted_pixel(s.camera, x)
        assert frame["id"][int(cy), int(cx)] == k, (k, cx, cy)
        mine = frame["id"] == k
        assert abs(cols[mine].mean() + 0.5 - cx) < 0.5 and abs(rows[mine].mean() + 0.5 - cy) < 0.5
        mirrored_x, mirrored_y = frame["id"][int(cy), nc - 1 - int(cx)], frame["id"][nr - 1 - int(cy), int(cx)]
        assert mirrored_x != k and mirrored_y != k
    # depth is the distance from the eye along our pixel ray (near-clip offset removed)
    d = s.camera.directions(cols.ravel() + 0.5, rows.ravel() + 0.5).reshape(nr, nc, 3)
    t_ref, _, obj_ref, grazing = analytic_hits(s, np.broadcast_to(s.camera.eye, (nr * nc, 3)), d.reshape(-1, 3))
    z_ref = (t_ref * np.linalg.norm(d.reshape(-1, 3), axis=1)).reshape(nr, nc)
    ok = (~grazing).reshape(nr, nc) & np.isfinite(z_ref)
    assert ok.sum() > 20
    assert np.array_equal(frame["id"][ok], obj_ref.reshape(nr, nc)[ok])
    assert np.max(np.abs(frame["Z"][ok] - z_ref[ok]) / z_ref[ok]) < 1e-5
    assert np.all(np.isinf(frame["Z"][frame["id"] < 0]))


# ---- Direct light vs closed form ------------------------------------------------------------


def closed_form(scene, offset=(0.5, 0.5)):
    """Our local shading at one sample position per pixel (default: the centre) for a sphere over a plane.

    Returns (rgb, object, mask of safe pixels).
    """
    cam = scene.camera
    nc, nr = cam.resolution
    rows, cols = np.mgrid[0:nr, 0:nc]
    d = cam.directions(cols.ravel() + offset[0], rows.ravel() + offset[1])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    e = np.broadcast_to(np.asarray(cam.eye, float), d.shape)
    t, nrm, obj, grazing = analytic_hits(scene, e, d)
    hit = np.isfinite(t)
    p = e + np.where(hit, t, 0)[:, None] * d
    sph = scene.objects[0]
    c, r = sph.world_from_object[:3, 3], sph.world_from_object[0, 0]
    rgb = np.zeros((len(d), 3))
    rgb[~hit] = scene.render.background
    unsafe = grazing.copy()
    for k, node in enumerate(scene.objects):
        mat = node.material
        sel = obj == k
        alpha = 1 - mat.transmit
        col = np.asarray(mat.color)
        rgb[sel] += alpha * col * mat.ambient * np.asarray(scene.render.ambient_light)
        for light in scene.lights:
            lp = np.asarray(light.position)
            to = lp - p[sel]
            dist = np.linalg.norm(to, axis=1)
            ldir = to / dist[:, None]
            ndl = np.sum(nrm[sel] * ldir, 1)
            # shadow feeler against the sphere (the plane cannot shadow: lights are above it)
            oc = p[sel] - c
            b = np.sum(oc * ldir, 1)
            disc = b * b - (np.sum(oc * oc, 1) - r * r)
            t1 = -b - np.sqrt(np.maximum(disc, 0))
            blocked = (disc > 0) & (t1 > 1e-6) & (t1 < dist)
            lc = np.asarray(light.color) / (dist[:, None] ** 2 if light.falloff == "inverse_square" else 1.0)
            refl = d[sel] - 2 * np.sum(d[sel] * nrm[sel], 1)[:, None] * nrm[sel]
            rdl = np.maximum(np.sum(refl * ldir, 1), 0)
            lit = (ndl >= 1e-10) & ~blocked
            term = (mat.diffuse * ndl[:, None] * alpha * col + mat.specular * rdl[:, None] ** mat.shininess) * lc
            rgb[sel] += np.where(lit[:, None], term, 0)
            edge = (np.abs(disc) < 0.04 * r * r) & (-b > 0) & (-b < dist)  # feeler grazing the sphere
            idx = np.flatnonzero(sel)
            unsafe[idx[edge | (np.abs(ndl) < 0.01)]] = True
    img = rgb.reshape(nr, nc, 3)
    objs = obj.reshape(nr, nc)
    # pixels next to a silhouette may see a different object in float32
    pad = np.pad(objs, 1, mode="edge")
    border = np.zeros_like(objs, bool)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            border |= pad[1 + dy:1 + dy + nr, 1 + dx:1 + dx + nc] != objs
    return img, objs, ~(unsafe.reshape(nr, nc) | border)


SPHERE_OVER_PLANE = dict(
    objects=[{"shape": "sphere", "transform": [{"scale": 0.8}, {"translate": [0.1, 0.8, 0.0]}], "material": "red"},
             {"shape": "plane", "material": "floor"}],
    materials={"red": {"color": [0.8, 0.3, 0.2], "ambient": 0.1, "diffuse": 0.7, "specular": 0.5, "shininess": 30},
               "floor": {"color": [0.7, 0.7, 0.6], "ambient": 0.2, "diffuse": 0.8}},
    camera={"eye": [0.3, 1.2, 5.5], "look_at": [0.0, 0.8, 0.0], "fov": 45, "resolution": [64, 48]},
    render={"background": [0.1, 0.2, 0.3], "ambient_light": [0.3, 0.35, 0.4]},
)


@pytest.mark.parametrize("falloff", ["inverse_square", "none"])
def test09_direct_render_matches_closed_form(mitsuba, falloff):
    scale = 40.0 if falloff == "inverse_square" else 1.0
    lights = [{"position": [3, 5, 4], "color": [0.9 * scale, 0.85 * scale, 0.8 * scale], "falloff": falloff},
              {"position": [-4, 3, 2], "color": [0.3 * scale, 0.25 * scale, 0.35 * scale], "falloff": falloff}]
    s = make_scene(lights=lights, **SPHERE_OVER_PLANE)
    ref, objs, safe = closed_form(s)
    assert safe.sum() > 0.7 * safe.size and (objs == 0).sum() > 150 and (objs == -1).sum() > 50
    for variant in variants(mitsuba) if falloff == "inverse_square" else [mitsuba]:
        rr = R.render_direct(s, variant=variant)
        img = np.stack([rr.frame[c] for c in "RGB"], -1)
        rel = np.abs(img - ref) / np.maximum(ref, 1e-3)
        assert np.max(rel[safe]) < 1e-4, (variant, np.max(rel[safe]))
        assert np.array_equal(img[objs == -1], ref[objs == -1])  # background exact
        assert rr.variant == variant and rr.trace_time > 0 and len(rr.light_times) == 2
        assert not any("falloff" in m for m in rr.mismatches)


def test10_direct_render_k_by_k_is_our_sample_grid(mitsuba):
    """spp = k**2 with the jitter-free stratified sampler averages the k x k grid our tracer uses."""
    lights = [{"position": [3, 5, 4], "color": [36, 34, 32], "falloff": "inverse_square"}]
    s = make_scene(lights=lights, **SPHERE_OVER_PLANE)
    k = 2
    parts = [closed_form(s, ((a + 0.5) / k, (b + 0.5) / k)) for a in range(k) for b in range(k)]
    ref = sum(p[0] for p in parts) / len(parts)
    objs = parts[0][1]
    safe = np.logical_and.reduce([p[2] for p in parts] + [p[1] == objs for p in parts])
    rr = R.render_direct(s, spp=k * k, variant=mitsuba)
    img = np.stack([rr.frame[c] for c in "RGB"], -1)
    rel = np.abs(img - ref) / np.maximum(ref, 1e-3)
    assert safe.sum() > 0.6 * safe.size
    assert np.max(rel[safe]) < 1e-4
    # the silhouette pixels are mixtures: the k x k average, not the centre sample
    centre = closed_form(s)[0]
    mixed = ~safe & (np.abs(ref - centre).max(-1) > 1e-2)
    assert mixed.any() and np.median(np.abs(img - ref).max(-1)[mixed]) < np.median(np.abs(img - centre).max(-1)[mixed])


def test03b_a_passed_probe_is_remembered_per_install(mitsuba, monkeypatch, tmp_path):
    # The llvm_ad_rgb probe costs a subprocess; a pass is kept in the cache folder for this exact
    # Mitsuba, Dr.Jit, libLLVM file and Python, and `raycheck cache clear` forgets it.
    from raycheck.reference import cache

    path, major = R.find_libllvm()
    if major < 17:
        missing("no libLLVM >= 17 for llvm_ad_rgb (Debian's libllvm19)")
    monkeypatch.delenv("RAYCHECK_MITSUBA_VARIANT", raising=False)
    monkeypatch.setenv("RAYCHECK_CACHE_DIR", str(tmp_path))
    probes = []
    real = R._probe
    monkeypatch.setattr(R, "_probe", lambda *a, **k: probes.append(a[0]) or real(*a, **k))
    assert R.select_variant(llvm_path=path, refresh=True)[0] == R.LLVM_VARIANT
    assert probes == [R.LLVM_VARIANT] and list(tmp_path.glob("mitsuba-probe-*.json"))
    R._VARIANTS.clear()
    variant, reason = R.select_variant(llvm_path=path)
    assert variant == R.LLVM_VARIANT and probes == [R.LLVM_VARIANT]  # not probed again
    cache.clear()
    assert not list(tmp_path.glob("mitsuba-probe-*.json"))
    R._VARIANTS.clear()
    R.select_variant(llvm_path=path)
    assert probes == [R.LLVM_VARIANT, R.LLVM_VARIANT]
