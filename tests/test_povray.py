"""Real POV-Ray 3.7 checks: sandbox, trace() oracles, calibration and shaded renders.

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

from conftest import require_reference

from raycheck.reference import povray as pv
from raycheck.tracer.errors import ReferenceFailed, ReferenceMissing
from raycheck.tracer.scene import scene_from_dict
from raycheck.tracer.transforms import inverse

LSB = 1.0 / 65535.0


@pytest.fixture(scope="session")
def povray():
    return require_reference("povray")


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("RAYCHECK_CACHE_DIR", str(tmp_path / "cache"))


# ---- Closed forms (object space; t is invariant under the affine map) ----------------


def _to_object(node, o, d):
    inv = inverse(node.world_from_object)
    return o @ inv[:3, :3].T + inv[:3, 3], d @ inv[:3, :3].T, inv


def _normal_to_world(inv, n_obj):
    n = n_obj @ inv[:3, :3]
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def _quadratic(a, b, c):
    """Both roots (t0 <= t1) of a t^2 + b t + c, stable; NaN where none. Also the relative discriminant."""
    disc = b * b - 4 * a * c
    ok = disc >= 0
    sq = np.sqrt(np.where(ok, disc, 0.0))
    q = -0.5 * (b + np.copysign(sq, b))
    with np.errstate(divide="ignore", invalid="ignore"):
        r0, r1 = q / a, c / q
    t0, t1 = np.minimum(r0, r1), np.maximum(r0, r1)
    rel = np.where(ok, disc / np.maximum(b * b, 1e-300), -1.0)
    return np.where(ok, t0, np.nan), np.where(ok, t1, np.nan), rel


def analytic_hits(node, o_w, d_w, t_min=1e-4, edge_tol=1e-7):
    """Nearest hit (t, P, N_world, robust) of world rays with one primitive node, in closed form.

    ``robust`` is False for rays too close to a tangent, an edge or a rim for
    a 1e-9 comparison to be meaningful.
    """
    o, d, inv = _to_object(node, o_w, d_w)
    tmin = t_min / np.linalg.norm(d_w, axis=1)
    shape, p = node.shape, node.params
    cands = []
    if shape == "sphere":
        t0, t1, rel = _quadratic((d * d).sum(1), 2 * (o * d).sum(1), (o * o).sum(1) - 1)
        for t in (t0, t1):
            cands.append((t, o + t[:, None] * d, np.abs(rel) > 1e-6))
    elif shape == "plane":
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -o[:, 1] / d[:, 1]
        cands.append((t, np.tile([0.0, 1.0, 0.0], (len(o), 1)), np.abs(d[:, 1]) > 1e-6 * np.linalg.norm(d, axis=1)))
    elif shape == "cube":
        for ax in range(3):
            for side in (-1.0, 1.0):
                with np.errstate(divide="ignore", invalid="ignore"):
                    t = (side - o[:, ax]) / d[:, ax]
                q = o + t[:, None] * d
                others = [a for a in range(3) if a != ax]
                inside = np.all(np.abs(q[:, others]) <= 1, axis=1)
                edge = np.any(np.abs(np.abs(q[:, others]) - 1) < 1e-7, axis=1)
                nrm = np.zeros((len(o), 3))
                nrm[:, ax] = side
                cands.append((np.where(inside, t, np.nan), nrm, ~edge))
    elif shape == "tapered_cylinder":
        s = float(p["s"])
        k = s - 1.0
        a = d[:, 0] ** 2 + d[:, 1] ** 2 - (k * d[:, 2]) ** 2
        b = 2 * (o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1] - k * d[:, 2] * (1 + k * o[:, 2]))
        c = o[:, 0] ** 2 + o[:, 1] ** 2 - (1 + k * o[:, 2]) ** 2
        t0, t1, rel = _quadratic(a, b, c)
        for t in (t0, t1):
            q = o + t[:, None] * d
            r = 1 + k * q[:, 2]
            ok = (q[:, 2] >= 0) & (q[:, 2] <= 1) & (r >= 0)
            rim = (np.abs(q[:, 2]) < 1e-7) | (np.abs(q[:, 2] - 1) < 1e-7)
            nrm = np.column_stack([q[:, 0], q[:, 1], -k * r])
            cands.append((np.where(ok, t, np.nan), nrm, (np.abs(rel) > 1e-6) & ~rim))
        if not p.get("open"):
            for z, rad, nz in ((0.0, 1.0, -1.0), (1.0, s, 1.0)):
                with np.errstate(divide="ignore", invalid="ignore"):
                    t = (z - o[:, 2]) / d[:, 2]
                q = o + t[:, None] * d
                rr = np.hypot(q[:, 0], q[:, 1])
                nrm = np.tile([0.0, 0.0, nz], (len(o), 1))
                cands.append((np.where(rr <= rad, t, np.nan), nrm, np.abs(rr - rad) > 1e-7))
    elif shape == "torus":
        R, r = float(p["major_radius"]), float(p["minor_radius"])
        ts = np.full((len(o), 4), np.nan)
        rb = np.ones(len(o), bool)
        for i in range(len(o)):
            oo, dd = o[i], d[i]
            al, be, ga = dd @ dd, 2 * oo @ dd, oo @ oo
            c0 = ga + R * R - r * r
            r2, r1, r0 = dd[0] ** 2 + dd[2] ** 2, 2 * (oo[0] * dd[0] + oo[2] * dd[2]), oo[0] ** 2 + oo[2] ** 2
            coef = [al * al, 2 * al * be, be * be + 2 * al * c0 - 4 * R * R * r2, 2 * be * c0 - 4 * R * R * r1,
                    c0 * c0 - 4 * R * R * r0]
            roots = np.roots(coef)
            real = np.sort(roots[np.abs(roots.imag) < 1e-7 * max(1.0, np.abs(roots).max())].real)

            def f(t):
                q = oo + t * dd
                return (q @ q + R * R - r * r) ** 2 - 4 * R * R * (q[0] ** 2 + q[2] ** 2)

            def fp(t):
                q = oo + t * dd
                g = 4 * (q @ q + R * R - r * r) * q - 8 * R * R * np.array([q[0], 0.0, q[2]])
                return g @ dd

            pol = []
            for t in real:
                for _ in range(6):
                    der = fp(t)
                    if der == 0:
                        break
                    t = t - f(t) / der
                pol.append(t)
            if len(real) and (np.min(np.diff(real)) < 1e-3 if len(real) > 1 else False):
                rb[i] = False
            near = np.abs(roots.imag) < 1e-2 * max(1.0, np.abs(roots).max())
            if near.sum() != len(real):
                rb[i] = False  # a nearly real pair: grazing
            ts[i, :len(pol)] = pol
        for j in range(4):
            t = ts[:, j]
            q = o + np.nan_to_num(t)[:, None] * d
            g = 4 * ((q * q).sum(1) + R * R - r * r)[:, None] * q - 8 * R * R * q * np.array([1.0, 0.0, 1.0])
            cands.append((t, g, rb))
    elif shape == "mesh":
        V = np.asarray(p["vertices"], float)
        for a_, b_, c_ in np.asarray(p["faces"]):
            v0, v1, v2 = V[a_], V[b_], V[c_]
            e1, e2 = v1 - v0, v2 - v0
            h = np.cross(d, e2)
            det = h @ e1
            with np.errstate(divide="ignore", invalid="ignore"):
                f_ = 1.0 / det
                sv = o - v0
                u = f_ * (sv * h).sum(1)
                qv = np.cross(sv, e1)
                v = f_ * (d * qv).sum(1)
                t = f_ * (qv @ e2)
            ok = (u >= 0) & (v >= 0) & (u + v <= 1)
            edge = (np.minimum(np.minimum(u, v), 1 - u - v) < edge_tol)
            nrm = np.tile(np.cross(e1, e2), (len(o), 1))
            cands.append((np.where(ok, t, np.nan), nrm, ~edge))
    else:
        raise ValueError(shape)
    # t_min per ray (world units of the normalised direction)
    n = len(o)
    best_t = np.full(n, np.inf)
    best_n = np.zeros((n, 3))
    robust = np.ones(n, bool)
    for t, nrm, rbst in cands:
        good = np.isfinite(t) & (t > tmin)
        closer = good & (t < best_t)
        best_t = np.where(closer, t, best_t)
        best_n = np.where(closer[:, None], nrm, best_n)
        robust &= rbst | ~good
    hit = np.isfinite(best_t)
    P = np.where(hit[:, None], o_w + np.where(hit, best_t, 0)[:, None] * d_w, 0.0)
    N = np.where(hit[:, None], _normal_to_world(inv, np.where(hit[:, None], best_n, 1.0)), 0.0)
    return best_t, P, N, robust


# ---- Scenes ------------------------------------------------------------------------

TETRA = {"vertices": [[0, 1, 0], [-0.8, -0.5, 0.5], [0.8, -0.5, 0.5], [0, -0.5, -0.9]],
         "faces": [[1, 2, 0], [2, 3, 0], [3, 1, 0], [1, 3, 2]]}

#: A generic affine map (rotation, non-uniform scale, shear) for every primitive.
SHEAR = [[0.9, 0.3, -0.2, 0.0], [-0.1, 1.2, 0.25, 0.0], [0.35, -0.15, 0.7, 0.0], [0, 0, 0, 1]]


def _cam(**kw):
    c = {"eye": [0.4, 1.5, 6.0], "look_at": [0.0, 0.2, 0.0], "up": [0.15, 1.0, 0.0], "distance": 1.3,
         "half_width": 0.55, "half_height": 0.4, "resolution": [48, 36]}
    c.update(kw)
    return c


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
        pytest.skip(f"no OS sandbox for POV-Ray here: {desc}")
    outside = tmp_path / "outside"
    outside.mkdir()
    outside.chmod(0o777)
    secret = tmp_path / "secret.txt"
    secret.write_text("1")
    secret.chmod(0o644)
    modes = [mode] + (["userns"] if mode == "namespace" and pv._probe_mode("userns")[0] else [])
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
    # control: without the OS sandbox POV-Ray's own restrictions do not stop the write (notes section 9)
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
        {"shape": "intersection", "children": [copy.deepcopy(tetra), {"shape": "sphere", "transform": [{"scale": 50}]}]},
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
    for k, ((col, row), depth) in enumerate(zip(pix, depths)):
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


def shading_scene(**render):
    doc = {
        "camera": _cam(eye=[0.6, 2.2, 6.5], look_at=[0, 0.3, 0], up=[0.05, 1, 0], half_width=0.62, half_height=0.45,
                       resolution=[48, 36]),
        "render": {"background": [0.1, 0.2, 0.3], "ambient_light": [0.9, 1.0, 0.8], **render},
        "lights": [{"position": [4, 6, 5], "color": [0.7, 0.7, 0.7]},
                   {"position": [-5, 4, 2], "color": [0.2, 0.25, 0.3]}],
        "materials": {"ball": {"color": [0.8, 0.3, 0.2], "ambient": 0.1, "diffuse": 0.6, "specular": 0.3,
                               "shininess": 25},
                      "floor": {"color": [0.6, 0.6, 0.5], "ambient": 0.2, "diffuse": 0.5}},
        "objects": [
            {"shape": "sphere", "material": "ball",
             "transform": [{"scale": [0.8, 1.0, 0.6]}, {"rotate": [20, 30, 10]}, {"translate": [0, 0.3, 0]}]},
            {"shape": "plane", "material": "floor", "transform": [{"translate": [0, -1, 0]}]},
        ],
    }
    return scene_from_dict(doc)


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
