"""The POV-Ray exporter without POV-Ray: golden files, hostile text, number formatting.

Goldens live in tests/golden/povray/; regenerate them after an intended change
with ``RAYCHECK_UPDATE_GOLDEN=1 pytest tests/test_povray_export.py`` and review
the diff.
"""

from __future__ import annotations

import copy
import os
import re
from pathlib import Path

import numpy as np
import pytest

from raycheck.exporters.povray import PovExport, fmt_num, to_sdl
from raycheck.tracer.scene import load_scene, scene_from_dict

GOLDEN = Path(__file__).parent / "golden" / "povray"

CAMERA = {"eye": [1.5, 2.0, 6.0], "look_at": [0.0, 0.25, 0.0], "up": [0.1, 1.0, 0.0], "distance": 1.5,
          "half_width": 0.8, "half_height": 0.6, "resolution": [40, 30]}
MATERIALS = {
    "red": {"color": [0.9, 0.2, 0.1], "ambient": 0.1, "diffuse": 0.7, "specular": 0.4, "shininess": 30},
    "glass": {"color": [1, 1, 1], "ambient": 0, "diffuse": 0.1, "specular": 0.8, "shininess": 200,
              "transmit": 0.9, "ior": 1.5},
    "mirror": {"color": [1, 1, 1], "ambient": 0, "diffuse": 0, "reflect": 0.85},
}
TETRA = {"vertices": [[0, 1, 0], [-0.8, -0.5, 0.5], [0.8, -0.5, 0.5], [0, -0.5, -0.9]],
         "faces": [[1, 2, 0], [2, 3, 0], [3, 1, 0], [1, 3, 2]]}


def _doc(objects, **render):
    return {"camera": copy.deepcopy(CAMERA), "render": {"max_depth": 7, "background": [0.05, 0.1, 0.2],
                                                        "ambient_light": [1, 0.9, 0.8], **render},
            "lights": [{"position": [5, 8, 6], "color": [0.7, 0.7, 0.7]},
                       {"position": [-6, 5, 3], "color": [0.3, 0.3, 0.35]}],
            "materials": copy.deepcopy(MATERIALS), "objects": objects}


GOLDEN_SCENES = {
    "primitives": _doc([
        {"shape": "plane", "material": "red", "transform": [{"translate": [0, -1, 0]}]},
        {"shape": "sphere", "material": "red",
         "transform": [{"scale": [0.5, 0.9, 0.5]}, {"rotate": [10, 20, 30]}, {"translate": [-2, 0.4, -0.5]}]},
        {"shape": "cube", "material": "mirror", "transform": [{"matrix": [[1, 0.2, 0, 0.5], [0, 1, 0.1, 0],
                                                                          [0.3, 0, 1, -1], [0, 0, 0, 1]]}]},
        {"shape": "tapered_cylinder", "s": 0.25, "material": "red",
         "transform": [{"rotate": [-90, 0, 0]}, {"translate": [1.2, -0.5, -0.8]}]},
        {"shape": "tapered_cylinder", "s": 0.0, "open": True, "material": "red"},
        {"shape": "tapered_cylinder", "s": 1.0, "material": "red", "transform": [{"scale": 1e-3}]},
        {"shape": "torus", "major_radius": 0.6, "minor_radius": 0.2, "material": "red",
         "transform": [{"rotate": [70, 0, 20]}, {"translate": [2.7, 0.35, 0.3]}]},
        {"shape": "mesh", **TETRA, "material": "red", "transform": [{"translate": [0, 0, 2]}]},
        {"shape": "mesh", "vertices": [[0, 0, 0], [1, 0, 0], [0, 1e-20, 1]], "faces": [[0, 1, 2]],
         "material": "red"},
    ]),
    "csg": _doc([
        {"shape": "difference", "material": "red",
         "transform": [{"scale": 0.55}, {"rotate": [0, 30, 0]}, {"translate": [-0.9, 0.1, 0.6]}],
         "children": [
             {"shape": "cube"},
             {"shape": "union", "material": "mirror", "children": [
                 {"shape": "tapered_cylinder", "transform": [{"scale": [0.5, 0.5, 3]}, {"translate": [0, 0, -1.5]}]},
                 {"shape": "sphere", "transform": [{"scale": 1.3}]}]},
             {"shape": "mesh", **TETRA, "transform": [{"scale": 0.5}, {"translate": [0, 1, 0]}]}]},
        {"shape": "intersection", "material": "glass", "transform": [{"translate": [0.9, 0.55, 1.6]}],
         "children": [{"shape": "sphere", "transform": [{"translate": [0, 0, -0.7]}]},
                      {"shape": "sphere", "transform": [{"translate": [0, 0, 0.7]}]}]},
        {"shape": "union", "material": "glass",
         "children": [{"shape": "mesh", **TETRA}, {"shape": "cube", "material": "red",
                                                    "transform": [{"translate": [3, 0, 0]}]}]},
    ]),
    "filtered_shadows": _doc([
        {"shape": "sphere", "material": "glass"},
        {"shape": "plane", "material": "red", "transform": [{"translate": [0, -1, 0]}]},
    ], transparent_shadows=True),
}


def _export(name: str) -> PovExport:
    return to_sdl(scene_from_dict(copy.deepcopy(GOLDEN_SCENES[name])))


@pytest.mark.parametrize("name", sorted(GOLDEN_SCENES))
def test_golden(name):
    exp = _export(name)
    path = GOLDEN / f"{name}.pov"
    if os.environ.get("RAYCHECK_UPDATE_GOLDEN") == "1":
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(exp.text)
    assert path.exists(), f"missing golden {path}; run with RAYCHECK_UPDATE_GOLDEN=1"
    assert exp.text == path.read_text(), f"{name}: SDL differs from {path} (RAYCHECK_UPDATE_GOLDEN=1 to update)"


def test_golden_notes():
    assert _export("primitives").mismatches == []
    assert _export("primitives").twinned == []
    csg = _export("csg")
    # the tetrahedron inside the difference needs inside tests -> float32 mesh
    assert csg.float32_leaves == [3]
    assert len(csg.notes) == 1 and "float32" in csg.notes[0]
    # the glass union's bounds (tetrahedron and cube) reach the lens's
    assert len(csg.mismatches) == 1 and csg.mismatches[0].startswith("objects 1 and 2:")
    assert csg.twinned == [1, 2]
    assert _export("filtered_shadows").twinned == []


def test_camera_vectors_verbatim():
    scene = scene_from_dict(copy.deepcopy(GOLDEN_SCENES["primitives"]))
    text = to_sdl(scene).text
    u, v, n = scene.camera.frame()
    cam = scene.camera

    def vec(key):
        m = re.search(rf"^\s*{key} <([^>]*)>", text, re.M)
        return np.array([float(x) for x in m.group(1).split(",")])

    np.testing.assert_array_equal(vec("location"), np.asarray(cam.eye, float))
    np.testing.assert_array_equal(vec("direction"), -cam.distance * n)
    np.testing.assert_array_equal(vec("right"), 2 * cam.half_width * u)
    np.testing.assert_array_equal(vec("up"), 2 * cam.half_height * v)
    assert not re.search(r"\b(look_at|angle|sky)\b", text)


def test_matrix_is_the_transpose_plus_translation():
    """POV-Ray applies q_j = sum_i p_i M[i][j] + M[3][j] (row vectors)."""
    scene = scene_from_dict(copy.deepcopy(GOLDEN_SCENES["primitives"]))
    text = to_sdl(scene).text
    for node in scene.objects:
        m = node.parent_from_object
        if np.array_equal(m, np.eye(4)) or node.shape == "mesh":
            continue
        found = False
        for hit in re.finditer(r"matrix <([^>]*)>", text):
            vals = np.array([float(x) for x in hit.group(1).split(",")])
            M = vals.reshape(4, 3)
            p = np.array([0.3, -0.7, 1.1])
            q = p @ M[:3] + M[3]
            if np.allclose(q, m[:3, :3] @ p + m[:3, 3], rtol=1e-15, atol=1e-15):
                found = True
        assert found, f"no matrix in the SDL maps points like {node.path}'s transform"


def test_standalone_triangles_are_written_in_world_space():
    """POV-Ray re-derives (and may flip) a triangle's normal whenever it transforms it: never let it."""
    scene = scene_from_dict(copy.deepcopy(GOLDEN_SCENES["csg"]))
    text = to_sdl(scene).text
    union = text[text.index("#declare RC_O2"):text.index("// object", text.index("#declare RC_O2"))]
    assert "matrix" not in union.split("box")[0]
    mesh = scene.objects[2].children[0]
    V = np.asarray(mesh.params["vertices"], float)
    m = mesh.world_from_object
    Vw = V @ m[:3, :3].T + m[:3, 3]
    tris = re.findall(r"triangle \{ <([^>]*)>, <([^>]*)>, <([^>]*)> \}", union)
    assert len(tris) == len(mesh.params["faces"])
    for (a, b, c), (p0, p1, p2) in zip(mesh.params["faces"], tris, strict=True):
        got = [np.array([float(x) for x in q.split(",")]) for q in (p0, p1, p2)]
        np.testing.assert_array_equal(np.array(got), Vw[[a, c, b]])  # reversed winding, see the exporter


def test_numbers_round_trip():
    rng = np.random.default_rng(5)
    vals = np.concatenate([rng.normal(size=200) * 10.0 ** rng.integers(-300, 300, 200),
                           [0.1, 1 / 3, 1e-20, -2.5e-300, 1e300, 123456789.0, 2.0 ** -1022]])
    for v in vals:
        s = fmt_num(v)
        assert float(s) == v
        assert re.fullmatch(r"-?\d+(\.\d+)?(e-?\d+)?", s), s
    assert fmt_num(-0.0) == "0"
    with pytest.raises(ValueError):
        fmt_num(float("nan"))


def test_inverse_square_is_exported_as_fade():
    """2/(1+(d/fd)^2) with the colour over 2 fd^2 is 1/(fd^2 + d^2): inverse square to (fd/d)^2."""
    doc = _doc([{"shape": "sphere", "material": "red"}])
    doc["lights"][1]["falloff"] = "inverse_square"
    scene = scene_from_dict(doc)
    exp = to_sdl(scene)
    assert exp.mismatches == []
    line = next(l for l in exp.text.splitlines() if "fade_power" in l)
    m = re.search(r"color rgb <([^>]*)> fade_distance (\S+) fade_power 2", line)
    assert m, line
    colour = np.array([float(x) for x in m.group(1).split(",")])
    fd = float(m.group(2))
    for d in (0.1, 1.0, 30.0):
        fade = 2.0 / (1.0 + (d / fd) ** 2)
        np.testing.assert_allclose(colour * fade, np.asarray(scene.lights[1].color) / d ** 2, rtol=1e-7)
    assert exp.text.count("fade_") == 2  # only the inverse-square light


def test_adc_bailout_is_exported():
    doc = _doc([{"shape": "sphere", "material": "red"}])
    assert re.search(r"adc_bailout (\S+) ", to_sdl(scene_from_dict(doc)).text).group(1) == fmt_num(1 / 255)
    doc["render"]["adc_bailout"] = 0.01
    assert "adc_bailout 0.01 " in to_sdl(scene_from_dict(doc)).text


def test_different_iors_in_one_object_are_reported():
    doc = _doc([{"shape": "union", "material": "glass", "children": [
        {"shape": "sphere"}, {"shape": "sphere", "material": "water", "transform": [{"translate": [3, 0, 0]}]}]}])
    doc["materials"]["water"] = {"transmit": 0.8, "ior": 1.33}
    exp = to_sdl(scene_from_dict(doc))
    assert any("different ior" in m for m in exp.mismatches)
    assert exp.text.count("interior {") == 1


def test_overlapping_transmitters_are_reported():
    glass = {"shape": "sphere", "material": "glass"}
    far = {"shape": "sphere", "material": "glass", "transform": [{"translate": [5, 0, 0]}]}
    near = {"shape": "cube", "material": "glass", "transform": [{"scale": 0.5}, {"translate": [1.2, 0, 0]}]}
    opaque = {"shape": "cube", "material": "red"}
    assert to_sdl(scene_from_dict(_doc([glass, far, opaque]))).mismatches == []
    m = to_sdl(scene_from_dict(_doc([glass, far, near]))).mismatches
    assert len(m) == 1 and m[0].startswith("objects 0 and 2:")


def test_samples_and_size_in_header():
    scene = scene_from_dict(copy.deepcopy(GOLDEN_SCENES["filtered_shadows"]))
    exp = to_sdl(scene, samples=3)
    assert (exp.width, exp.height, exp.samples) == (120, 90, 3)
    assert "+W120 +H90" in exp.text
    exp2 = to_sdl(scene, width=7, height=5)
    assert (exp2.width, exp2.height) == (7, 5)
    # the camera does not depend on the image size

    def cam(t):
        return t[t.index("camera"):t.index("// light")]

    assert cam(exp.text) == cam(exp2.text)


HOSTILE = [
    '"; #fopen F "/tmp/pwned" write #write(F,"x") //',
    "}} } #include \"/etc/passwd\" {",
    "*/ #declare X = 1; /*",
    "line1\nline2\r\n#fopen",
    "\u00e9\u4e2d\u6587\U0001f600 \u202e rtl",
    "#macro M() #end #version 3.5;",
    "\\\" \\n \\\\",
    "$(touch /tmp/x) `id`",
]


SDL_WORDS = {
    # directives, settings, camera, lights
    "version", "declare", "global_settings", "assumed_gamma", "max_trace_level", "adc_bailout", "ambient_light",
    "rgb", "background", "camera", "perspective", "location", "direction", "right", "up", "light_source",
    "color", "fade_distance", "fade_power",
    # objects and modifiers
    "object", "sphere", "box", "plane", "torus", "sturm", "cone", "cylinder", "open", "triangle", "mesh",
    "inside_vector", "union", "intersection", "difference", "matrix", "texture", "pigment", "rgbt", "finish",
    "ambient", "diffuse", "brilliance", "phong", "phong_size", "specular", "reflection", "interior", "ior",
    "no_shadow", "no_image", "no_reflection",
    # comment words
    "raycheck", "export", "for", "POV", "Ray", "generated", "numbers", "and", "keywords", "only", "render",
    "with", "W", "H", "A", "x", "samples", "per", "pixel", "of", "light", "bare", "geometry", "shadow", "twin",
    "opaque", "twins", "transparent", "objects", "cast", "black", "shadows", "transparent_shadows", "false",
}


def _hostile_doc(tmp_path: Path) -> dict:
    mats = {h: {"color": [0.5, 0.5, 0.5], "transmit": 0.5 if i % 2 else 0.0, "ior": 1.2}
            for i, h in enumerate(HOSTILE)}
    objs = []
    for i, h in enumerate(HOSTILE):
        objs.append({"shape": "union", "name": h, "material": h, "children": [
            {"shape": "sphere", "name": h + " child", "transform": [{"translate": [i, 0, 0]}]},
            {"shape": "cube", "name": h, "material": HOSTILE[(i + 1) % len(HOSTILE)]}]})
    mesh_name = 'we"ird}#fopen*{.obj'
    (tmp_path / mesh_name).write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    objs.append({"shape": "mesh", "name": HOSTILE[0], "file": mesh_name, "material": HOSTILE[3]})
    return {"camera": copy.deepcopy(CAMERA), "lights": [{"position": [1, 2, 3]}], "materials": mats,
            "objects": objs,
            "suite": {"description": "\n".join(HOSTILE), "gates": {h: {h: 1.0} for h in HOSTILE}}}


def test_hostile_text_never_reaches_the_sdl(tmp_path):
    import yaml

    doc = _hostile_doc(tmp_path)
    path = tmp_path / 'scene "#fopen" }.yaml'
    path.write_text(yaml.safe_dump(doc, allow_unicode=True))
    scene = load_scene(path)
    for shadows in (False, True):
        exp = to_sdl(scene.with_render(transparent_shadows=shadows))
        text = exp.text
        assert text.isascii()
        # no string literal of any kind, no directive that touches files
        assert '"' not in text and "'" not in text and "\\" not in text
        for bad in ("#fopen", "#include", "#read", "#write", "#macro", "#debug", "*/", "/*", "$", "`"):
            assert bad not in text
        directives = set(re.findall(r"#\w+", text))
        assert directives <= {"#version", "#declare"}, directives
        # every word is a fixed SDL keyword or one of our RC_ identifiers
        words = set(re.findall(r"[A-Za-z_][A-Za-z_0-9]*", re.sub(r"\+[WH]\d+", "", text))) - {"e"}
        assert {w for w in words if not re.fullmatch(r"RC_[GOT]\d+", w)} <= SDL_WORDS
        for h in HOSTILE + ["weird", "pwned", "passwd", str(tmp_path)]:
            for piece in re.split(r"[\s\"'{}#/*;]+", h):
                if len(piece) >= 4 and not piece.isdigit() and piece.strip("#") not in SDL_WORDS:
                    assert piece not in text, piece
        for line in text.splitlines():
            if line.lstrip().startswith("//"):
                assert re.fullmatch(r"\s*// [A-Za-z0-9_ ():.,+-]*", line), line
            else:
                assert re.fullmatch(r"(#version |#declare )?[A-Za-z0-9_ <>,.{}=;+\-]*(  // [a-z0-9 ]*)?", line), line
