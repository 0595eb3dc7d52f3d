"""Every kind of bad input: one line naming file, field and expectation; exit 2; no output."""

from __future__ import annotations

import pytest
import yaml
from conftest import scene_doc

from raycheck.cli import main

BASE = scene_doc([{"shape": "sphere", "material": "m"}])


def _doc(**patch):
    import copy

    d = copy.deepcopy(BASE)
    for path, value in patch.items():
        keys = path.split("__")
        cur = d
        for k in keys[:-1]:
            cur = cur[int(k)] if isinstance(cur, list) else cur[k]
        last = keys[-1]
        if isinstance(cur, list):
            cur[int(last)] = value
        else:
            cur[last] = value
    return yaml.safe_dump(d)


ALIAS_BOMB = "a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"{chr(98 + i)}: &{chr(98 + i)} [*{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}, "
    f"*{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}]\n" for i in range(8))

CASES = {
    "yaml syntax": ("camera: {eye: [0, 0, 5]\nobjects: [", None, "YAML syntax error"),
    "unknown key": (_doc(camera__looc_at=[0, 0, 0]), "camera.looc_at", "did you mean 'look_at'"),
    "unknown top-level key": (_doc(lihgts=[]), "lihgts", "did you mean 'lights'"),
    "wrong type": (_doc(camera__resolution="big"), "camera.resolution", "expected a list of 2 numbers"),
    "missing field": (yaml.safe_dump({k: v for k, v in BASE.items() if k != "objects"}), "objects",
                      "missing required field"),
    "missing camera field": (_doc(camera={"look_at": [0, 0, 0], "half_width": 1, "half_height": 1}),
                             "camera.eye", "missing required field"),
    "nan": (_doc(camera__eye=[0, float("nan"), 5]), "camera.eye[1]", "NaN and infinity are not allowed"),
    "infinity": (_doc(lights__0__position=[0, float("inf"), 5]), "lights[0].position[1]", "not allowed"),
    "zero scale": (_doc(objects__0__transform=[{"scale": [1, 0, 1]}]), "objects[0].transform[0].scale[1]",
                   "non-zero scale"),
    "negative size": (_doc(camera__half_width=-1), "camera.half_width", "> 0"),
    "zero torus radius": (_doc(objects__0={"shape": "torus", "minor_radius": 0}), "objects[0].minor_radius",
                          "> 0"),
    "fat torus": (_doc(objects__0={"shape": "torus", "major_radius": 1, "minor_radius": 2}),
                  "objects[0].minor_radius", "below major_radius"),
    "singular matrix": (_doc(objects__0__transform=[{"matrix": [[1, 0, 0, 0], [0, 0, 0, 0], [0, 0, 1, 0],
                                                                [0, 0, 0, 1]]}]),
                        "objects[0].transform[0].matrix", "invertible"),
    "near-singular transform": (_doc(objects__0__transform=[{"scale": [1e-8, 1, 1e8]}]),
                                "objects[0].transform", "near-singular"),
    # A rotated scale (orthogonal columns: the loader's fast path) and a shear (its SVD path).
    "near-singular rotated scale": (_doc(objects__0__transform=[{"scale": [1e-7, 1, 1e6]}, {"rotate": [30, 40, 50]}]),
                                    "objects[0].transform", "near-singular"),
    "near-singular shear": (_doc(objects__0__transform=[{"scale": [1e-6, 1, 1]}, {"matrix": [[1, 1e4, 0, 0],
                                                         [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}]),
                            "objects[0].transform", "near-singular"),
    "tiny rotated scale": (_doc(objects__0__transform=[{"scale": 1e-13}, {"rotate": [10, 20, 30]}]),
                           "objects[0].transform", "magnitude"),
    "non-affine matrix": (_doc(objects__0__transform=[{"matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0],
                                                                  [0, 1, 0, 1]]}]),
                          "objects[0].transform[0].matrix[3]", "last row"),
    "two transform keys": (_doc(objects__0__transform=[{"scale": 2, "translate": [0, 0, 1]}]),
                           "objects[0].transform[0]", "exactly one of"),
    "undefined material": (_doc(objects__0__material="rde"), "objects[0].material", "undefined material 'rde'"),
    "csg one child": (_doc(objects__0={"shape": "union", "children": [{"shape": "sphere"}]}),
                      "objects[0].children", "at least 2"),
    "open cylinder operand": (_doc(objects__0={"shape": "difference", "children": [
        {"shape": "cube"}, {"shape": "tapered_cylinder", "open": True}]}), "objects[0].children[1].open",
        "not a solid"),
    "unknown shape": (_doc(objects__0={"shape": "spere"}), "objects[0].shape", "did you mean 'sphere'"),
    "resolution limit": (_doc(camera__resolution=[100000, 10]), "camera.resolution[0]", "<= 16384"),
    "pixel limit": (_doc(camera__resolution=[16000, 16000]), "camera.resolution", "pixels in all"),
    "max_depth limit": (_doc(render={"max_depth": 1000}), "render.max_depth", "<= 64"),
    "fov 180": (_doc(camera={"eye": [0, 0, 5], "look_at": [0, 0, 0], "fov": 180}), "camera.fov", "< 180"),
    "fov and window": (_doc(camera={"eye": [0, 0, 5], "look_at": [0, 0, 0], "fov": 60, "half_width": 1}),
                       "camera.fov", "not both"),
    "eye equals look_at": (_doc(camera={"eye": [0, 0, 0], "look_at": [0, 0, 0], "fov": 60}), "camera.look_at",
                           "different from camera.eye"),
    "bad enum": (_doc(lights__0__falloff="quadratic"), "lights[0].falloff", "'none', 'inverse_square'"),
    "alias bomb": (ALIAS_BOMB, None, "YAML nodes"),
    "mesh face index": (_doc(objects__0={"shape": "mesh", "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0]],
                                         "faces": [[0, 1, 7]]}), "objects[0].faces[0][2]", "below 3"),
    "mesh file missing": (_doc(objects__0={"shape": "mesh", "file": "nothere.ply"}), "objects[0].file",
                          "cannot read the mesh file"),
    "mesh file outside": (_doc(objects__0={"shape": "mesh", "file": "../outside.ply"}), "objects[0].file",
                          "inside the scene's folder"),
    "mesh file garbage": (_doc(objects__0={"shape": "mesh", "file": "bad.ply"}), "objects[0].file",
                          "PLY header"),
    "not a mapping": ("- just\n- a list\n", None, "expected a mapping"),
    "empty file": ("", None, "empty"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input_is_one_line_exit_2_and_writes_nothing(case, tmp_path, capsys):
    text, field, expect = CASES[case]
    folder = tmp_path / "scenes"
    folder.mkdir()
    (folder / "bad.ply").write_text("not a ply file\n")
    (tmp_path / "outside.ply").write_text("ply\nformat ascii 1.0\nend_header\n")
    scene = folder / "scene.yaml"
    scene.write_text(text)
    out = tmp_path / "out.exr"
    status = main(["render", str(scene), "-o", str(out), "-q"])
    err = capsys.readouterr().err
    assert status == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert str(scene) in lines[0]
    if field:
        assert f": {field}:" in lines[0], lines[0]
    assert expect in lines[0]
    assert "Traceback" not in err
    assert not out.exists() and not list(tmp_path.glob("**/.tmp-*"))


def test_oversized_file(tmp_path, capsys, monkeypatch):
    from raycheck.tracer import spec

    monkeypatch.setitem(spec.LIMITS, "scene_file_bytes", 1000)
    scene = tmp_path / "big.yaml"
    scene.write_text(_doc() + "#" * 2000 + "\n")
    assert main(["render", str(scene), "-o", str(tmp_path / "o.png"), "-q"]) == 2
    assert "limited to 1000 bytes" in capsys.readouterr().err


def test_yaml_error_names_the_line(tmp_path, capsys):
    scene = tmp_path / "s.yaml"
    scene.write_text("camera:\n  eye: [0, 0, 5]\n  look_at: [0, 0\nobjects: []\n")
    assert main(["plan", str(scene)]) == 2
    err = capsys.readouterr().err
    assert f"{scene}:4:" in err or f"{scene}:3:" in err


def test_json_scene_files_are_accepted_and_checked(tmp_path, capsys):
    import json

    good = tmp_path / "s.json"
    good.write_text(json.dumps(BASE))
    assert main(["plan", str(good)]) == 0
    bad = tmp_path / "b.json"
    bad.write_text('{"camera": {"eye": [0, 0, 5],}')
    assert main(["plan", str(bad)]) == 2
    assert "JSON syntax error" in capsys.readouterr().err


def test_usage_errors_exit_2(capsys):
    assert main(["render"]) == 2
    assert main(["nonsense"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
