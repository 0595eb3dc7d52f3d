"""The canonical JSON scene: schema-valid for every default scene, and its numbers are the scene model's.

Checks are against independent sources: the camera frame against the seed's
construction written out here by hand (n from eye - look_at, u = up x n,
v = n x u), the pixel mapping against the tracer's own primary rays, the
matrices against each other (M M^-1 = I) and against the YAML's transform
steps composed here in the seed's order.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import jsonschema
import numpy as np
import pytest

from raycheck.exporters.canonical import _check_finite, canonical_schema, to_canonical
from raycheck.reports.suite import BUILTIN_SUITE
from raycheck.tracer import load_scene, primary_rays

SCENES = sorted(BUILTIN_SUITE.glob("*.yaml"))


def _nodes(doc_nodes):
    for n in doc_nodes:
        yield n
        yield from _nodes(n.get("children", []))


@pytest.mark.parametrize("path", SCENES, ids=lambda p: p.stem)
def test_every_default_scene_exports_valid_canonical_json(path):
    scene = load_scene(path)
    doc = json.loads(json.dumps(to_canonical(scene), allow_nan=False))
    jsonschema.Draft202012Validator(canonical_schema()).validate(doc)
    assert _check_finite(doc)
    # Matrices: the inverse is the inverse, the composition is parent-first.
    for node in _nodes(doc["objects"]):
        m = np.array(node["world_from_object"])
        mi = np.array(node["object_from_world"])
        np.testing.assert_allclose(m @ mi, np.eye(4), atol=1e-9)
        assert node["material"] is not None or node["shape"] in ("union", "intersection", "difference")
        for child in node.get("children", []):
            np.testing.assert_allclose(np.array(child["world_from_object"]),
                                       m @ np.array(child["parent_from_object"]), rtol=1e-12, atol=1e-12)
    # The leaves are numbered depth-first across the scene, as the scene model numbers them.
    leaves = [n for n in _nodes(doc["objects"]) if "children" not in n]
    assert [n["leaf_index"] for n in leaves] == list(range(len(leaves)))


@pytest.mark.parametrize("path", SCENES[::5] + [BUILTIN_SUITE / "25_nonsquare_pixels.yaml"], ids=lambda p: p.stem)
def test_camera_frame_and_pixel_mapping_match_the_seed_and_the_tracer(path):
    scene = load_scene(path)
    cam = to_canonical(scene)["camera"]
    eye, look, up = (np.array(cam[k]) for k in ("eye", "look_at", "up"))
    n = (eye - look) / math.sqrt(sum((eye - look) ** 2))
    u = np.cross(up, n)
    u = u / math.sqrt(sum(u ** 2))
    v = np.cross(n, u)
    np.testing.assert_allclose(cam["u"], u, atol=1e-15)
    np.testing.assert_allclose(cam["v"], v, atol=1e-15)
    np.testing.assert_allclose(cam["n"], n, atol=1e-15)
    nc, nr = cam["resolution"]
    _, d = primary_rays(scene)
    d = d.reshape(nr, nc, 3)
    px = cam["pixel"]
    for i, c in [(0, 0), (0, nc - 1), (nr - 1, 0), (nr // 2, nc // 3)]:
        uc = cam["half_width"] * (2 * (c + 0.5) / nc - 1)
        vr = cam["half_height"] * (1 - 2 * (i + 0.5) / nr)
        seed = uc * u + vr * v - cam["distance"] * n
        np.testing.assert_allclose(d[i, c], seed, atol=1e-14)
        step = np.array(px["dir_top_left_centre"]) + c * np.array(px["dir_per_column"]) + \
            i * np.array(px["dir_per_row"])
        np.testing.assert_allclose(step, seed, atol=1e-13)
    # Row 0 is the top of the image: its rays point further along +v than the last row's.
    assert d[0, 0] @ v > d[-1, 0] @ v


def test_seed_ellipsoid_matrix_and_mesh_resolution():
    scene = load_scene(BUILTIN_SUITE / "03_ellipsoid_seed.yaml")
    doc = to_canonical(scene)
    # The seed's ellipsoid: first S(1, 4, 4), then T(2, 4, 9).
    m = np.array(doc["objects"][0]["world_from_object"])
    expected = np.array([[1, 0, 0, 2], [0, 4, 0, 4], [0, 0, 4, 9], [0, 0, 0, 1]], float)
    np.testing.assert_array_equal(m, expected)
    mesh_scene = load_scene(BUILTIN_SUITE / "12_mesh_file.yaml")
    doc = to_canonical(mesh_scene)
    meshes = [n for n in _nodes(doc["objects"]) if n["shape"] == "mesh"]
    assert meshes, "12_mesh_file has a mesh from a PLY file"
    ply = (BUILTIN_SUITE / "octahedron.ply").read_text(errors="replace")
    n_vertex = int(next(l.split()[2] for l in ply.splitlines() if l.startswith("element vertex")))
    assert len(meshes[0]["vertices"]) == n_vertex
    assert all(len(f) == 3 and max(f) < n_vertex for f in meshes[0]["faces"])


def test_defaults_are_filled_in(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text("camera: {eye: [0, 0, 5], look_at: [0, 0, 0], fov: 60, resolution: [8, 4]}\n"
                 "objects: [{shape: sphere}, {shape: tapered_cylinder}]\n")
    doc = to_canonical(load_scene(p))
    mat = doc["objects"][0]["material"]
    assert mat == {"name": "default", "color": [1.0, 1.0, 1.0], "ambient": 0.1, "diffuse": 0.6, "specular": 0.0,
                   "shininess": 40.0, "reflect": 0.0, "transmit": 0.0, "ior": 1.0}
    assert doc["objects"][1]["s"] == 1.0 and doc["objects"][1]["open"] is False
    assert doc["render"]["max_depth"] == 5 and doc["render"]["ambient_light"] == [1.0, 1.0, 1.0]
    # fov: W = distance * tan(fov / 2), H = W * N_R / N_C.
    assert doc["camera"]["half_width"] == pytest.approx(math.tan(math.radians(30)))
    assert doc["camera"]["half_height"] == pytest.approx(math.tan(math.radians(30)) * 4 / 8)


def test_cli_export_json_and_schema(tmp_path):
    out = tmp_path / "x.json"
    exe = [sys.executable, "-m", "raycheck"]
    r = subprocess.run(exe + ["export", str(BUILTIN_SUITE / "19_csg_drilled_cube.yaml"), "--to", "json", "-o",
                              str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    s = subprocess.run(exe + ["schema", "--canonical"], capture_output=True, text=True)
    assert s.returncode == 0, s.stderr
    jsonschema.validate(json.loads(out.read_text()), json.loads(s.stdout))
    assert "difference" in [o["shape"] for o in json.loads(out.read_text())["objects"]]
