"""Every primitive under random transforms: hit points, normals, re-intersection, batching.

Property tests (hypothesis, fixed database-less seeds through the strategies):
each primitive is placed by a random rotation, non-uniform scale and
translation, rays are aimed at random points of its bounding region, and the
answers are checked against the primitive's own implicit equation.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import make_scene
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from raycheck.tracer import intersect_rays
from raycheck.tracer.transforms import inverse

CUBE_V = [[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
CUBE_F = [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
          [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]


def _signed(shape, params):
    """Signed implicit function of the solid in object space (< 0 inside)."""
    if shape == "sphere":
        return lambda p: np.linalg.norm(p, axis=1) - 1.0
    if shape in ("cube", "mesh"):
        return lambda p: np.max(np.abs(p), axis=1) - 1.0
    if shape == "tapered_cylinder":
        s = params.get("s", 1.0)
        return lambda p: np.maximum.reduce([np.hypot(p[:, 0], p[:, 1]) - (1 + (s - 1) * p[:, 2]),
                                            -p[:, 2], p[:, 2] - 1.0])
    if shape == "torus":
        R, r = params["major_radius"], params["minor_radius"]
        return lambda p: np.hypot(np.hypot(p[:, 0], p[:, 2]) - R, p[:, 1]) - r
    if shape == "plane":
        return lambda p: p[:, 1]
    raise AssertionError(shape)


PRIMS = {
    "sphere": {},
    "cube": {},
    "cylinder": {"shape": "tapered_cylinder", "s": 1.0},
    "tapered": {"shape": "tapered_cylinder", "s": 0.4},
    "cone": {"shape": "tapered_cylinder", "s": 0.0},
    "torus": {"shape": "torus", "major_radius": 1.0, "minor_radius": 0.3},
    "plane": {"shape": "plane"},
    "mesh_cube": {"shape": "mesh", "vertices": CUBE_V, "faces": CUBE_F},
}


def _obj(name, transform):
    spec = dict(PRIMS[name])
    spec.setdefault("shape", name)
    spec["transform"] = transform
    spec["material"] = "m"
    return spec


transforms = st.tuples(
    st.lists(st.floats(-180, 180), min_size=3, max_size=3),
    st.lists(st.floats(0.3, 3.0), min_size=3, max_size=3),
    st.lists(st.floats(-3, 3), min_size=3, max_size=3),
)


def _rays(rng, m, n=200):
    # Origins on a sphere of radius 12 around the object, aimed at random points
    # of its object-space box mapped to the world.
    targets_obj = rng.uniform(-1.1, 1.1, (n, 3))
    targets = targets_obj @ m[:3, :3].T + m[:3, 3]
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    origins = targets - 12 * dirs
    return origins, (targets - origins) * rng.uniform(0.5, 2.0, (n, 1))


@pytest.mark.parametrize("name", list(PRIMS))
@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(tr=transforms, seed=st.integers(0, 2**32 - 1))
def test_hits_lie_on_surface_with_outward_unit_normals(name, tr, seed):
    rot, sc, tl = tr
    scene = make_scene([_obj(name, [{"scale": sc}, {"rotate": rot}, {"translate": tl}])])
    node = scene.objects[0]
    m = node.world_from_object
    rng = np.random.default_rng(seed)
    o, d = _rays(rng, m)
    res = intersect_rays(scene, o, d)
    hit = res["hit"]
    assert np.all(np.isfinite(res["t"][hit])) and np.all(np.isinf(res["t"][~hit]))
    assert np.all(res["id"][~hit] == -1)
    if not hit.any():
        return
    inv = inverse(m)
    f = _signed(node.shape, node.params)
    p = res["P"][hit]
    p_obj = p @ inv[:3, :3].T + inv[:3, 3]
    scale = max(sc)
    # 1. On the surface, in object space.
    assert np.max(np.abs(f(p_obj))) < 1e-9
    # 2. Unit, and outward: a step along +N leaves the solid, along -N enters it.
    nrm = res["N"][hit]
    assert np.allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-12)
    h = 1e-6 * scale
    out = (p + h * nrm) @ inv[:3, :3].T + inv[:3, 3]
    inn = (p - h * nrm) @ inv[:3, :3].T + inv[:3, 3]
    # Edges and the cone apex have no unique normal; judge points away from them.
    ok = (f(out) > 0) & (f(inn) < 0)
    assert ok.mean() > 0.97, f"{(~ok).sum()} of {len(ok)} normals not outward"
    # 3. The hit is the nearest: nothing of the solid lies between the origin and it.
    o_obj = o[hit] @ inv[:3, :3].T + inv[:3, 3]
    outside = f(o_obj) > 0  # rays that start inside (below the plane) are judged elsewhere
    t = res["t"][hit][outside]
    d_hit = d[hit][outside]
    o_hit = o[hit][outside]
    for frac in (0.25, 0.5, 0.999):
        q = o_hit + (frac * t)[:, None] * d_hit
        q_obj = q @ inv[:3, :3].T + inv[:3, 3]
        assert np.all(f(q_obj) > -1e-9), "a point before the hit is inside the solid"


@pytest.mark.parametrize("name", list(PRIMS))
@settings(max_examples=10, deadline=None)
@given(tr=transforms, seed=st.integers(0, 2**32 - 1))
def test_spawned_rays_do_not_rehit_the_surface(name, tr, seed):
    from raycheck.tracer.offsets import offset_distance, spawn_ray

    rot, sc, tl = tr
    scene = make_scene([_obj(name, [{"scale": sc}, {"rotate": rot}, {"translate": tl}])])
    rng = np.random.default_rng(seed)
    o, d = _rays(rng, scene.objects[0].world_from_object)
    res = intersect_rays(scene, o, d)
    hit = res["hit"]
    if not hit.any():
        return
    p, n, t = res["P"][hit], res["N"][hit], res["t"][hit]
    # Outgoing rays: random directions in the outward hemisphere (reflections).
    w = rng.normal(size=p.shape)
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    w = np.where((np.einsum("ij,ij->i", w, n) < 0)[:, None], -w, w)
    delta = offset_distance(p, t, d[hit], res["err"][hit])
    org = spawn_ray(p, n, w, delta=delta)
    again = intersect_rays(scene, org, w)
    # A re-hit of the surface just left would be at a tiny t; other parts of a
    # non-convex shape (torus, the plane never) may legitimately be hit further on.
    tiny = again["hit"] & (again["t"] < 1e-7 * max(sc))
    assert not tiny.any(), f"{tiny.sum()} spawned rays re-hit their own surface"
    convex = name in ("sphere", "cube", "cylinder", "tapered", "cone", "plane", "mesh_cube")
    if convex:
        assert not again["hit"].any(), "an outgoing ray from a convex solid came back"


@pytest.mark.parametrize("name", list(PRIMS))
def test_batch_equals_one_ray_at_a_time(name, rng):
    scene = make_scene([_obj(name, [{"scale": [1.5, 0.7, 1.1]}, {"rotate": [20, 35, -10]},
                                    {"translate": [0.3, -0.2, 0.5]}])])
    o, d = _rays(rng, scene.objects[0].world_from_object, n=60)
    batch = intersect_rays(scene, o, d)
    for i in range(len(o)):
        one = intersect_rays(scene, o[i:i + 1], d[i:i + 1])
        assert one["t"][0] == batch["t"][i] or (np.isinf(one["t"][0]) and np.isinf(batch["t"][i]))
        assert np.array_equal(one["N"][0], batch["N"][i])
        assert one["id"][0] == batch["id"][i]


def test_open_cylinder_shows_its_inside():
    scene = make_scene([{"shape": "tapered_cylinder", "open": True, "material": "m"}])
    # From above along -z through the open cap: the first hit is the inner wall
    # only for slanted rays; straight down the axis nothing is hit.
    res = intersect_rays(scene, [[0, 0, 5], [0.5, 0, 1.5]], [[0, 0, -1], [-0.6, 0, -0.4]])
    assert not res["hit"][0]
    assert res["hit"][1]
    p = res["P"][1]
    assert np.hypot(p[0], p[1]) == pytest.approx(1.0) and 0 < p[2] < 1
    assert res["t"][1] == pytest.approx(2.5) and res["P"][1] == pytest.approx([-1, 0, 0.5])
    # The reported normal is the outward one (pointing away from the axis).
    assert res["N"][1] == pytest.approx([-1, 0, 0])


def test_axis_parallel_rays_hit_cylinder_caps_without_nan():
    scene = make_scene([{"shape": "tapered_cylinder", "s": 1.0, "material": "m"}])
    xs = np.linspace(-1.2, 1.2, 25)
    o = np.stack([xs, np.zeros_like(xs), np.full_like(xs, 5.0)], 1)
    d = np.tile([0.0, 0.0, -1.0], (len(xs), 1))
    res = intersect_rays(scene, o, d)
    assert np.all(np.isfinite(res["P"])) and np.all(np.isfinite(res["N"]))
    inside = np.abs(xs) <= 1
    assert np.array_equal(res["hit"], inside)
    assert res["t"][inside] == pytest.approx(np.full(inside.sum(), 4.0))
    assert np.all(res["N"][inside] == [0, 0, 1])


def test_torus_axis_plane_roots():
    # Along x through the centre: crossings at -(R+r), -(R-r), R-r, R+r.
    scene = make_scene([{"shape": "torus", "major_radius": 2.0, "minor_radius": 0.5, "material": "m"}])
    from raycheck.tracer import object_tlists

    (iv,) = object_tlists(scene, [[-10, 0, 0]], [[1, 0, 0]], 0)
    assert iv.tolist() == [pytest.approx([7.5, 8.5]), pytest.approx([11.5, 12.5])] or np.allclose(
        iv, [[7.5, 8.5], [11.5, 12.5]], atol=1e-12)
    assert np.allclose(iv, [[7.5, 8.5], [11.5, 12.5]], atol=1e-12)
    # Far away (D = 1e4): the origin shift keeps the roots accurate.
    (iv,) = object_tlists(scene, [[-1e4, 0, 0]], [[1, 0, 0]], 0)
    assert np.allclose(iv - 1e4, [[-2.5, -1.5], [1.5, 2.5]], atol=1e-9)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_torus_grazing_rays_at_the_tube_edges_hit(backend):
    # Both backends skip the quartic for rays that cannot reach the tube (the slab |y| <= r, and
    # not only the hole). The rays that graze it just inside those bounds must still hit: along
    # the top of the tube 1e-7 below y = r, and up the hole 1e-7 outside rho = R - r. Closed
    # forms give their entries: at that height the tube spans rho <= R + w, w = sqrt(r^2 - (r - 1e-7)^2),
    # so the tangent ray enters sqrt((R + w)^2 - R^2) before its tangent point; the ray up the hole
    # meets the tube's cross-section circle w below y = 0.
    R, r, e = 1.0, 0.25, 1e-7
    scene = make_scene([{"shape": "torus", "major_radius": R, "minor_radius": r, "material": "m"}])
    th = np.linspace(0, 2 * np.pi, 37)[:-1]
    radial = np.c_[np.cos(th), np.zeros_like(th), np.sin(th)]
    along = np.c_[-np.sin(th), np.zeros_like(th), np.cos(th)]
    top = R * radial + [0, r - e, 0]  # tangent points on the top circle, 1e-7 inside
    o_top, d_top = top - 5 * along, along
    inner = (R - r + e) * radial  # up through the hole, 1e-7 into the tube's inner side
    o_in, d_in = inner - [0, 5, 0], np.broadcast_to([0.0, 1.0, 0.0], inner.shape)
    w = np.sqrt(r * r - (r - e) ** 2)
    res = intersect_rays(scene, np.r_[o_top, o_in], np.r_[d_top, d_in], backend=backend)
    assert res["hit"].all()
    np.testing.assert_allclose(res["t"][:36], 5 - np.sqrt((R + w) ** 2 - R * R), atol=1e-7)
    np.testing.assert_allclose(res["t"][36:], 5 - w, atol=1e-9)


def _uv_sphere(n_lat=24, n_lon=48):
    """A closed triangle mesh of the unit sphere (poles shared), counter-clockwise from outside."""
    verts = [[0, 1, 0]]
    for i in range(1, n_lat):
        th = np.pi * i / n_lat
        for j in range(n_lon):
            ph = 2 * np.pi * j / n_lon
            verts.append([np.sin(th) * np.cos(ph), np.cos(th), np.sin(th) * np.sin(ph)])
    verts.append([0, -1, 0])
    ring = lambda i, j: 1 + (i - 1) * n_lon + j % n_lon  # noqa: E731
    faces = [[0, ring(1, j + 1), ring(1, j)] for j in range(n_lon)]
    for i in range(1, n_lat - 1):
        for j in range(n_lon):
            a, b, c, d = ring(i, j), ring(i, j + 1), ring(i + 1, j), ring(i + 1, j + 1)
            faces += [[a, b, d], [a, d, c]]
    last = len(verts) - 1
    faces += [[last, ring(n_lat - 1, j), ring(n_lat - 1, j + 1)] for j in range(n_lon)]
    return np.array(verts, float), np.array(faces)


def test_large_meshes_are_clustered_without_changing_any_crossing(rng, monkeypatch):
    from raycheck.tracer import shapes

    v, f = _uv_sphere()
    assert len(f) > shapes.CLUSTER_MIN
    o = rng.normal(size=(3000, 3))
    o = 4 * o / np.linalg.norm(o, axis=1, keepdims=True)
    d = rng.uniform(-0.9, 0.9, (3000, 3)) - o
    clustered = shapes.Mesh(v, f).candidates(o, d)
    monkeypatch.setattr(shapes, "CLUSTER_MIN", 10 ** 9)
    brute = shapes.Mesh(v, f).candidates(o, d)
    for i in range(len(o)):
        a = sorted(zip(clustered[0][i][np.isfinite(clustered[0][i])], clustered[1][i][clustered[1][i] >= 0],
                       strict=True))
        b = sorted(zip(brute[0][i][np.isfinite(brute[0][i])], brute[1][i][brute[1][i] >= 0], strict=True))
        assert a == b, i
    # and the mesh is a closed solid: its t-lists have even crossings, hits lie near the unit sphere
    scene = make_scene([{"shape": "mesh", "vertices": v.tolist(), "faces": f.tolist(), "material": "m"}])
    res = intersect_rays(scene, o, d)
    assert res["hit"].mean() > 0.5
    assert np.all(np.abs(np.linalg.norm(res["P"][res["hit"]], axis=1) - 1) < 0.02)
