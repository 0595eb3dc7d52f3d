"""exporters.mitsuba without rendering: dict structure, camera mapping, tessellation bounds, XML."""

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from raycheck.exporters import mitsuba as mx
from raycheck.tracer.scene import scene_from_dict


def make_scene(objects, *, camera=None, lights=None, materials=None, render=None):
    doc = {
        "camera": camera or {"eye": [0.4, 1.5, 6.0], "look_at": [0.0, 0.4, 0.0], "up": [0.1, 1.0, 0.0],
                             "fov": 45, "resolution": [64, 48]},
        "lights": lights if lights is not None else [{"position": [3, 5, 4], "color": [0.9, 0.8, 0.7],
                                                      "falloff": "inverse_square"}],
        "materials": materials or {"m": {"color": [0.8, 0.3, 0.2], "diffuse": 0.7, "ambient": 0.1}},
        "objects": objects,
    }
    if render:
        doc["render"] = render
    return scene_from_dict(doc)


# ---- Camera ------------------------------------------------------------------------


def mitsuba_pixel_dirs(sensor, nc, nr):
    """Mitsuba's perspective camera, re-derived: pixel-centre directions from the exported sensor."""
    tw = np.asarray(sensor["to_world"], float)
    assert sensor["fov_axis"] == "x"
    tx = math.tan(math.radians(sensor["fov"]) / 2)
    cols, rows = np.meshgrid(np.arange(nc) + 0.5, np.arange(nr) + 0.5)
    sx, sy = cols / nc, rows / nr
    # camera +x points to image-left (perspective_projection scales x by -0.5), +y up, +z forward
    d_cam = np.stack([-(2 * sx - 1) * tx, (1 - 2 * sy) * tx * nr / nc, np.ones_like(sx)], -1)
    d = d_cam @ tw[:3, :3].T
    return d / np.linalg.norm(d, axis=-1, keepdims=True), tw[:3, 3]


def test01_camera_mapping_matches_our_pixel_rays():
    s = make_scene([{"shape": "sphere"}])
    exp = mx.to_dict(s)
    sensor = exp.scene_dict["sensor"]
    nc, nr = s.camera.resolution
    d_mi, origin = mitsuba_pixel_dirs(sensor, nc, nr)
    rows, cols = np.mgrid[0:nr, 0:nc]
    ours = s.camera.directions(cols.ravel() + 0.5, rows.ravel() + 0.5).reshape(nr, nc, 3)
    ours /= np.linalg.norm(ours, axis=-1, keepdims=True)
    assert np.max(np.abs(d_mi - ours)) < 1e-12
    assert np.allclose(origin, s.camera.eye)
    tw = np.asarray(sensor["to_world"])
    assert abs(np.linalg.det(tw[:3, :3]) - 1.0) < 1e-12  # no scale: Mitsuba rejects it
    assert sensor["film"]["rfilter"] == {"type": "box"}
    assert sensor["sampler"] == {"type": "stratified", "sample_count": 1, "jitter": False}
    assert (sensor["film"]["width"], sensor["film"]["height"]) == (nc, nr)
    assert sensor["near_clip"] < 1e-3 and sensor["far_clip"] > 1e4


def test02_non_square_pixels_raise_naming_the_fields():
    s = make_scene([{"shape": "sphere"}], camera={"eye": [0, 0, 5], "look_at": [0, 0, 0], "half_width": 0.5,
                                                  "half_height": 0.5, "resolution": [64, 48]})
    with pytest.raises(mx.MitsubaUnsupported) as e:
        mx.to_dict(s)
    msg = str(e.value)
    assert "camera.half_width" in msg and "camera.half_height" in msg and "camera.resolution" in msg


def test03_spp_must_be_a_square():
    s = make_scene([{"shape": "sphere"}])
    assert mx.to_dict(s, spp=4).scene_dict["sensor"]["sampler"]["sample_count"] == 4
    with pytest.raises(Exception, match="perfect square"):
        mx.to_dict(s, spp=3)


# ---- Structure ------------------------------------------------------------------------


def test04_dict_structure_and_radiometric_mapping():
    s = make_scene(
        [{"shape": "sphere", "transform": [{"scale": 0.5}, {"rotate": [10, 20, 30]}, {"translate": [1, 2, 3]}],
          "material": "m"},
         {"shape": "cube", "transform": [{"scale": [1, 2, 3]}]},
         {"shape": "plane"},
         {"shape": "tapered_cylinder", "transform": [{"scale": [0.5, 0.5, 2]}, {"rotate": [30, 0, 0]}]},
         {"shape": "torus", "major_radius": 1.0, "minor_radius": 0.3},
         {"shape": "union", "children": [{"shape": "sphere"}, {"shape": "cube",
                                                                 "transform": [{"translate": [1.2, 0, 0]}]}]}],
        materials={"m": {"color": [0.8, 0.3, 0.2], "diffuse": 0.7, "ambient": 0.1, "transmit": 0.25,
                         "specular": 0.4, "shininess": 20}},
    )
    exp = mx.to_dict(s, shading="local", rel_tolerance=1e-3)
    sd = exp.scene_dict
    assert sd["type"] == "scene"
    sph = sd["obj0000"]
    assert sph["type"] == "sphere" and abs(sph["radius"] - 0.5) < 1e-15
    assert np.allclose(sph["center"], [1, 2, 3])
    bsdf = sph["bsdf"]
    assert bsdf["type"] == "classicphong"
    k = exp.radiance_scale
    assert k == 1.0
    assert np.allclose(bsdf["reflectance"]["value"], [0.7 * 0.75 * c for c in (0.8, 0.3, 0.2)])
    assert bsdf["specular"] == 0.4 and bsdf["exponent"] == 20
    assert np.allclose(exp.ambient_albedo["obj0000"], [0.1 * 0.75 * c for c in (0.8, 0.3, 0.2)])
    assert sd["obj0001"]["type"] == "cube"
    assert sd["obj0001"]["bsdf"]["type"] == "twosided"
    assert sd["obj0002"]["type"] == "rectangle"
    assert [sd[f"obj0003{x}"]["type"] for x in ("", "_base", "_cap")] == ["cylinder", "disk", "disk"]
    assert sd["obj0004"]["type"] == "ply" and "obj0004" in exp.meshes
    assert {k: v for k, v in exp.shape_ids.items() if v == 5} and all(
        sd[k]["type"] == "ply" for k, v in exp.shape_ids.items() if v == 5)
    light = sd["light000"]
    assert light["type"] == "point" and np.allclose(light["intensity"]["value"], [math.pi * c for c in (0.9, 0.8, 0.7)])
    assert set(exp.shape_ids.values()) == set(range(6))
    assert set(exp.tessellation_error) == set(range(6))
    assert exp.tessellation_error[0] == exp.tessellation_error[1] == exp.tessellation_error[2] == 0.0
    assert exp.tessellation_error[4] > 0.0
    # transmit is not rendered by the local export: said so
    assert any("transmit 0.25 not rendered" in m for m in exp.mismatches)


def test05_reflectances_stay_in_unit_range_by_scaling_lights():
    s = make_scene([{"shape": "sphere", "material": "hot"}],
                   materials={"hot": {"color": [1.0, 0.5, 0.2], "diffuse": 2.5, "ambient": 1.5}})
    exp = mx.to_dict(s, shading="local")
    assert exp.radiance_scale == pytest.approx(2.5)
    rho = exp.scene_dict["obj0000"]["bsdf"]["bsdf"]["reflectance"]["value"]
    assert max(rho) <= 1.0 and rho[0] == pytest.approx(1.0)
    assert exp.scene_dict["light000"]["intensity"]["value"][0] == pytest.approx(math.pi * 2.5 * 0.9)
    assert exp.ambient_scale == pytest.approx(1.5)


def test06_mismatches_are_reported():
    s = make_scene([{"shape": "union", "children": [{"shape": "plane"}, {"shape": "sphere"}]},
                    {"shape": "sphere", "material": "glass", "transform": [{"translate": [2, 0, 0]}]}],
                   lights=[{"position": [0, 5, 0]}],
                   materials={"glass": {"transmit": 0.9, "ior": 1.5, "diffuse": 0.0, "specular": 0.5}},
                   render={"transparent_shadows": True})
    full = mx.to_dict(s, shading="full")
    text = "\n".join(full.mismatches)
    assert "falloff 'none'" in text
    assert "unbounded half-space" in text
    assert "Fresnel" in text
    assert "transparent_shadows" in text
    assert "beyond the rectangle" not in text or "objects[0]" not in text


def test07_plane_rectangle_and_horizon_report():
    s = make_scene([{"shape": "plane", "transform": [{"rotate": [10, 0, 5]}, {"translate": [0, -1, 0]}]}])
    exp = mx.to_dict(s)
    m = s.objects[0].world_from_object
    tiles = [np.asarray(exp.scene_dict[k]["to_world"]) for k, v in exp.shape_ids.items()]
    assert len(tiles) == 1 + 4 * mx.PLANE_RINGS and all(exp.scene_dict[k]["type"] == "rectangle" for k in exp.shape_ids)
    n_world = np.linalg.inv(m[:3, :3]).T @ [0, 1, 0]
    area = 0.0
    for tw in tiles:
        # rectangle local (x, y, 0) lands on the world plane; local +z is the world normal A^-T e_y
        pts = np.array([[0.3, -0.7, 0.0, 1.0], [-1.0, 1.0, 0.0, 1.0], [1.0, -1.0, 0.0, 1.0]]) @ tw.T
        obj = np.linalg.solve(m, pts.T).T
        assert np.max(np.abs(obj[:, 1])) < 1e-12 * np.max(np.abs(pts))
        n_rect = np.linalg.inv(tw[:3, :3]).T @ [0, 0, 1]
        assert np.dot(n_world, n_rect) > 0 and np.linalg.det(tw[:3, :3]) > 0
        area += 4 * np.linalg.norm(np.cross(tw[:3, 0], tw[:3, 1]))
    half = exp.camera["plane_half_size"]
    assert area == pytest.approx(4 * half * half, rel=1e-4)  # the tiles cover the square (1e-5 overlaps)
    # a camera whose middle row points 1e-6 rad below the horizon sees past the rectangle: reported
    s2 = make_scene([{"shape": "plane"}], camera={"eye": [0, 1, 0], "look_at": [0, 1 - 1e-5, -10], "fov": 60,
                                                   "resolution": [32, 25]})
    assert any("beyond the rectangle" in m for m in mx.to_dict(s2).mismatches)


def test08_negative_determinant_keeps_normals_outward():
    s = make_scene([{"shape": "cube", "transform": [{"scale": [-1, 2, 1]}]},
                    {"shape": "torus", "transform": [{"scale": [1, -1, 1]}]},
                    {"shape": "tapered_cylinder", "s": 1.0, "transform": [{"scale": [1, 1, -2]}]},
                    {"shape": "mesh", "vertices": [[0, 1, 0], [-1, 0, 1], [1, 0, 1], [0, 0, -1]],
                     "faces": [[1, 2, 0], [2, 3, 0], [3, 1, 0], [1, 3, 2]], "transform": [{"scale": [-1, 1, 1]}]}])
    exp = mx.to_dict(s)
    assert np.linalg.det(np.asarray(exp.scene_dict["obj0000"]["to_world"])[:3, :3]) > 0
    for key in ("obj0001", "obj0003"):
        m = exp.meshes[key]
        t = m.vertices[m.faces.astype(int)]
        vol = np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2])).sum() / 6
        assert vol > 0, key
    for key in ("obj0002", "obj0002_base", "obj0002_cap"):
        assert np.linalg.det(np.asarray(exp.scene_dict[key]["to_world"])[:3, :3]) > 0


# ---- Tessellation bounds ------------------------------------------------------------------


def sample_mesh(mesh, n_per_tri=4, seed=0):
    rng = np.random.default_rng(seed)
    t = mesh.vertices[mesh.faces.astype(int)]
    k = len(t)
    idx = np.repeat(np.arange(k), n_per_tri)
    r = rng.random((len(idx), 2))
    flip = r.sum(1) > 1
    r[flip] = 1 - r[flip]
    a, b, c = t[idx, 0], t[idx, 1], t[idx, 2]
    pts = a + r[:, :1] * (b - a) + r[:, 1:] * (c - a)
    return np.concatenate([pts, t.reshape(-1, 3), (a + b) / 2])  # interiors, corners, edge midpoints


def obj_dist_sphere(q):
    return np.abs(np.linalg.norm(q, axis=1) - 1.0)


def obj_dist_torus(q, R, r):
    return np.abs(np.hypot(np.hypot(q[:, 0], q[:, 2]) - R, q[:, 1]) - r)


def obj_dist_frustum(q, s):
    """Exact distance to the closed frustum surface (radius 1 at z=0, s at z=1), via its (rho, z) profile."""
    rho = np.hypot(q[:, 0], q[:, 1])
    pts = np.stack([rho, q[:, 2]], -1)

    def seg(p, a, b):
        a, b = np.asarray(a, float), np.asarray(b, float)
        ab = b - a
        t = np.clip(((p - a) @ ab) / (ab @ ab), 0, 1)
        return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)

    return np.minimum.reduce([seg(pts, (0, 0), (1, 0)), seg(pts, (1, 0), (s, 1)), seg(pts, (s, 1), (0, 1))])


@pytest.mark.parametrize("case", ["ellipsoid", "torus", "cone", "sheared_cylinder"])
def test09_tessellation_bound_is_honoured(case):
    transform = [{"scale": [0.5, 1.3, 0.8]}, {"rotate": [20, 35, -10]}, {"translate": [0.3, -0.2, 1.0]}]
    if case == "ellipsoid":
        obj = {"shape": "sphere", "transform": transform}
    elif case == "torus":
        obj = {"shape": "torus", "major_radius": 0.7, "minor_radius": 0.25,
               "transform": [{"matrix": [[1, 0.3, 0, 0], [0, 1, 0, 0.5], [0.1, 0, 0.9, 0], [0, 0, 0, 1]]}]}
    elif case == "cone":
        obj = {"shape": "tapered_cylinder", "s": 0.3, "transform": transform}
    else:
        obj = {"shape": "tapered_cylinder", "s": 1.0,
               "transform": [{"matrix": [[1, 0, 0.4, 0], [0, 1, 0, 0], [0, 0, 2, 0], [0, 0, 0, 1]]}]}
    s = make_scene([obj])
    exp = mx.to_dict(s, rel_tolerance=1e-3)
    bound = exp.tessellation_error[0]
    assert 0 < bound < 5e-3
    mesh = exp.meshes["obj0000"]
    pts = sample_mesh(mesh)
    m = s.objects[0].world_from_object
    q = (pts - m[:3, 3]) @ np.linalg.inv(m[:3, :3]).T
    node = s.objects[0]
    if case == "ellipsoid":
        d = obj_dist_sphere(q)
    elif case == "torus":
        d = obj_dist_torus(q, 0.7, 0.25)
    else:
        d = obj_dist_frustum(q, node.params["s"])
    sv = np.linalg.svd(m[:3, :3], compute_uv=False)
    # world distance <= sigma_max * object distance, so this checks the bound; and it is not loose by much
    assert np.max(sv[0] * d) <= bound * (1 + 1e-9)
    assert np.max(sv[-1] * d) >= 0.05 * bound
    # shading normals at the vertices are the analytic ones (A^-T times the object normal)
    assert mesh.normals is not None
    assert np.allclose(np.linalg.norm(mesh.normals, axis=1), 1.0)


def test10_tessellation_follows_tolerance():
    s = make_scene([{"shape": "sphere", "transform": [{"scale": [1, 2, 1]}]}])
    coarse = mx.to_dict(s, tolerance=1e-2)
    fine = mx.to_dict(s, tolerance=1e-4)
    assert coarse.tessellation_error[0] <= 1e-2 and fine.tessellation_error[0] <= 1e-4
    assert len(fine.meshes["obj0000"].faces) > 10 * len(coarse.meshes["obj0000"].faces)


def lens_distance(p, c1, c2, r):
    """Exact distance from points to the boundary of the intersection of two balls of radius r."""
    def cap(p, c, other):
        v = p - c
        nv = np.linalg.norm(v, axis=1)
        proj = c + v / nv[:, None] * r
        inside_other = np.linalg.norm(proj - other, axis=1) <= r
        return np.where(inside_other, np.abs(nv - r), np.inf)

    axis = (c2 - c1) / np.linalg.norm(c2 - c1)
    h = np.linalg.norm(c2 - c1) / 2
    ring_c, ring_r = (c1 + c2) / 2, math.sqrt(r * r - h * h)
    w = p - ring_c
    along = w @ axis
    radial = np.linalg.norm(w - along[:, None] * axis, axis=1)
    ring = np.hypot(along, radial - ring_r)
    return np.minimum.reduce([cap(p, c1, c2), cap(p, c2, c1), ring])


def test11_csg_lens_bound_and_materials():
    s = make_scene([{"shape": "intersection", "transform": [{"scale": 0.9}, {"translate": [0.5, 0.2, 0.1]}],
                     "children": [{"shape": "sphere", "transform": [{"translate": [0, 0, -0.7]}], "material": "a"},
                                  {"shape": "sphere", "transform": [{"translate": [0, 0, 0.7]}], "material": "b"}]}],
                   materials={"a": {"color": [1, 0, 0]}, "b": {"color": [0, 0, 1]}})
    exp = mx.to_dict(s, rel_tolerance=1e-3)
    keys = [k for k, v in exp.shape_ids.items() if v == 0]
    assert len(keys) == 2  # one Mitsuba shape per leaf material
    colours = {tuple(np.sign(exp.scene_dict[k]["bsdf"]["bsdf"]["reflectance"]["value"])) for k in keys}
    assert colours == {(1, 0, 0), (0, 0, 1)}
    bound = exp.tessellation_error[0]
    c1 = np.array([0.5, 0.2, 0.1 - 0.63])
    c2 = np.array([0.5, 0.2, 0.1 + 0.63])
    worst = 0.0
    for k in keys:
        pts = sample_mesh(exp.meshes[k], 2)
        worst = max(worst, float(np.max(lens_distance(pts, c1, c2, 0.9))))
    assert worst <= bound
    assert worst > 0.05 * bound


def test12_csg_difference_normals_point_out_of_the_result():
    s = make_scene([{"shape": "difference", "children": [
        {"shape": "cube"}, {"shape": "sphere", "transform": [{"scale": 0.6}, {"translate": [0, 0, 1]}]}]}])
    exp = mx.to_dict(s, rel_tolerance=1e-3)
    for key, _idx in exp.shape_ids.items():
        mesh = exp.meshes[key]
        t = mesh.vertices[mesh.faces.astype(int)]
        fn = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        if mesh.normals is not None:  # the sphere's cavity: shading normals agree with the (reversed) facets
            vn = mesh.normals[mesh.faces.astype(int)].mean(1)
            assert np.all(np.einsum("ij,ij->i", vn, fn) > 0)
            centre = np.array([0, 0, 1.0])
            assert np.all(np.einsum("ij,ij->i", vn, t.mean(1) - centre) < 0)  # towards the sphere centre


# ---- XML ------------------------------------------------------------------------------


def test13_xml_is_well_formed_and_carries_no_scene_text():
    hostile = 'x"/><shape type="obj"><string name="filename" value="/etc/passwd"/></shape><!--'
    s = make_scene([{"shape": "sphere", "name": hostile, "material": "m"},
                    {"shape": "torus", "name": hostile},
                    {"shape": "mesh", "name": hostile, "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0]],
                     "faces": [[0, 1, 2]]}],
                   materials={"m": {"color": [0.5, 0.5, 0.5], "specular": 0.3}})
    text, files = mx.to_xml(s)
    assert hostile not in text and "passwd" not in text
    root = ET.fromstring(text.split("\n", 1)[1])
    assert root.tag == "scene"
    shapes = root.findall("shape")
    assert [sh.get("id") for sh in shapes] == ["obj0000", "obj0001", "obj0002"]
    assert shapes[0].find("bsdf").get("type") == "classicphong"
    names = {e.get("value") for e in root.iter("string") if e.get("name") == "filename"}
    assert names == set(files) == {"obj0001.ply", "obj0002.ply"}
    ply = files["obj0002.ply"]
    head, _, body = ply.partition(b"end_header\n")
    assert b"element vertex 3" in head and b"element face 1" in head
    assert len(body) == 3 * 12 + 13


def test14_export_is_deterministic():
    s = make_scene([{"shape": "torus"}, {"shape": "difference", "children": [{"shape": "cube"}, {"shape": "sphere"}]}])
    a, b = mx.to_xml(s, rel_tolerance=1e-3), mx.to_xml(s, rel_tolerance=1e-3)
    assert a[0] == b[0] and a[1] == b[1]


def test15_clip_distances_follow_the_scene_not_its_position():
    far = [1e6, 2e6, -3e6]
    cam = {"eye": [far[0], far[1], far[2] + 6], "look_at": far, "fov": 40, "resolution": [32, 24]}
    s = make_scene([{"shape": "sphere", "transform": [{"translate": far}]}], camera=cam,
                   lights=[{"position": [far[0] + 3, far[1] + 5, far[2] + 4]}])
    exp = mx.to_dict(s)
    near = exp.scene_dict["sensor"]["near_clip"]
    assert near < 1e-3 and exp.camera["scale"] < 20
    assert any("float32" in m and "coordinates" in m for m in exp.mismatches)
    assert not any("coordinates" in m for m in mx.to_dict(make_scene([{"shape": "sphere"}])).mismatches)


# ---- Large CSG unions: disjoint operands, the boolean budget -----------------------


def _union(children, material="m"):
    return [{"name": "u", "shape": "union", "material": material, "children": children}]


def _ball(x, z=0.0, r=0.4):
    return {"shape": "sphere", "transform": [{"scale": r}, {"translate": [x, 0, z]}]}


def test16_disjoint_union_operands_need_no_boolean(monkeypatch):
    import sys

    # manifold3d is not even importable: a union of disjoint solids must not need it.
    monkeypatch.setitem(sys.modules, "manifold3d", None)
    kids = [_ball(x) for x in (-2.0, -1.0, 0.0, 1.0)] + [
        {"shape": "cube", "transform": [{"scale": 0.3}, {"translate": [2.2, 0, 0]}]}]
    scene = make_scene(_union(kids))
    exp = mx.to_dict(scene)
    shapes = {k: v for k, v in exp.scene_dict.items() if k.startswith("obj")}
    assert sorted(v["type"] for v in shapes.values()) == ["cube"] + ["sphere"] * 4
    assert set(exp.shape_ids[k] for k in shapes) == {0}
    assert exp.tessellation_error == {0: 0.0}  # analytic: exact, where the boolean mesh had a sag
    for leaf in scene.objects[0].leaves()[:4]:
        v = shapes[f"obj0000_{leaf.leaf_index:04d}"]
        np.testing.assert_allclose(v["center"], leaf.world_from_object[:3, 3])
        assert v["radius"] == pytest.approx(0.4)


def test17_only_overlapping_operands_go_through_booleans():
    # Two overlapping balls and one far away: one boolean group (two submeshes) and one analytic sphere.
    scene = make_scene(_union([_ball(0.0), _ball(0.5), _ball(3.0)]))
    exp = mx.to_dict(scene)
    types = {k: v["type"] for k, v in exp.scene_dict.items() if k.startswith("obj")}
    assert types == {"obj0000_0000": "ply", "obj0000_0001": "ply", "obj0000_0002": "sphere"}
    # The merged mesh has no vertex inside the other ball (the boolean ran).
    for key, other in (("obj0000_0000", 0.5), ("obj0000_0001", 0.0)):
        v = exp.meshes[key].vertices
        assert np.all(np.linalg.norm(v - [other, 0, 0], axis=1) >= 0.4 - 1e-3)
    assert 0 < exp.tessellation_error[0] < 1e-3


def test18_boolean_budget_coarsens_then_refuses(monkeypatch):
    from raycheck.tracer import spec
    from raycheck.tracer.errors import ReferenceFailed

    scene = make_scene(_union([_ball(0.0), _ball(0.5)]))
    fine = mx.to_dict(scene)
    monkeypatch.setitem(spec.LIMITS, "mitsuba_csg_triangles", 4000)
    coarse = mx.to_dict(scene)
    assert any("LIMITS['mitsuba_csg_triangles']" in m for m in coarse.mismatches)
    assert coarse.tessellation_error[0] > fine.tessellation_error[0]  # the larger bound is recorded
    assert sum(len(m.faces) for m in coarse.meshes.values()) <= 4000
    # Fixed meshes cannot be coarsened: a clear error naming the limit.
    v = [[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1], [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]]
    f = [[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4], [2, 3, 7], [2, 7, 6], [1, 2, 6],
         [1, 6, 5], [0, 4, 7], [0, 7, 3]]
    monkeypatch.setitem(spec.LIMITS, "mitsuba_csg_triangles", 20)
    boxes = make_scene(_union([{"shape": "mesh", "vertices": v, "faces": f},
                               {"shape": "mesh", "vertices": v, "faces": f, "transform": [{"translate": [1, 0, 0]}]}]))
    with pytest.raises(ReferenceFailed, match=r"24 triangles of mesh booleans, more than LIMITS"):
        mx.to_dict(boxes)


def test19_planar_csg_is_exact_with_flat_faces():
    # A difference whose leaves are all planar (cubes, a half-space) is represented exactly by the mesh
    # boolean: bound 0, so the Mitsuba normals gate judges it (the subtracted operands' reversed normals
    # included). Checked independently: every triangle lies on a face of its own leaf and its flat normal
    # is that face's world normal (M^-T), outward for the base cube and reversed for the subtracted leaves.
    kids = [{"shape": "cube", "transform": [{"rotate": [15, 30, 0]}]},
            {"shape": "cube", "transform": [{"scale": 0.6}, {"rotate": [0, 0, 30]}, {"translate": [1.0, -0.6, 0.4]}]},
            {"shape": "plane", "transform": [{"rotate": [180, 0, 0]}, {"rotate": [35, 0, 20]},
                                             {"translate": [0, 0.6, 0.2]}]}]
    scene = make_scene([{"shape": "difference", "material": "m", "children": kids}])
    exp = mx.to_dict(scene)
    assert exp.tessellation_error == {0: 0.0}
    leaves = scene.objects[0].leaves()
    seen = set()
    for key, mesh in exp.meshes.items():
        leaf = next(l for l in leaves if key.endswith(f"_{l.leaf_index:04d}"))
        assert mesh.normals is None, f"{key}: a planar leaf must be flat-shaded"
        m = np.asarray(leaf.world_from_object, float)
        inv = np.linalg.inv(m)
        v = np.asarray(mesh.vertices, float)[np.asarray(mesh.faces, np.int64)]  # (k, 3, 3)
        obj = v @ inv[:3, :3].T + inv[:3, 3]
        n_tri = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        n_tri /= np.linalg.norm(n_tri, axis=-1, keepdims=True)
        sign = 1.0 if leaf is leaves[0] else -1.0  # subtracted operands face out of the result
        axes = [1] if leaf.shape == "plane" else [0, 1, 2]
        for t in range(len(v)):
            ok = False
            for k in axes:
                for s in ((1.0,) if leaf.shape == "plane" else (1.0, -1.0)):
                    face = 0.0 if leaf.shape == "plane" else s
                    if np.allclose(obj[t, :, k], face, atol=1e-9):
                        n_obj = np.zeros(3)
                        n_obj[k] = s
                        n_w = inv[:3, :3].T @ n_obj
                        n_w /= np.linalg.norm(n_w)
                        ok = ok or np.allclose(n_tri[t], sign * n_w, atol=1e-9)
            assert ok, f"{key}: triangle {t} is not on a face of its leaf with that face's normal"
        seen.add(leaf.leaf_index)
    assert seen == {l.leaf_index for l in leaves}, "every operand contributes faces"
