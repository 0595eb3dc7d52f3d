"""Hostile input (issue 12, items 2, 5, 7-12): one class of fault per test.

Each test fails on the code before the fix (the case's outcome then is noted in
its docstring) and passes after. Every bad input must end in one line on
stderr naming the file and the field, exit status 2, and no output file.
"""

from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import scene_doc

from raycheck.cli import main

CORPUS = Path(__file__).resolve().parent / "fuzz" / "corpus"
RAYCHECK = str(Path(sys.executable).with_name("raycheck"))


def _good(tmp_path, **kw) -> Path:
    p = tmp_path / "good.yaml"
    doc = scene_doc([{"shape": "sphere", "material": "m"}], **kw)
    doc["camera"]["resolution"] = [8, 8]
    p.write_text(yaml.safe_dump(doc))
    return p


def _one_line_exit_2(capsys, argv, *, names=(), out: Path | None = None) -> str:
    status = main(argv)
    err = capsys.readouterr().err
    assert status == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "internal error" not in err and "Traceback" not in err, err
    for n in names:
        assert n in lines[0], lines[0]
    if out is not None:
        assert not out.exists()
        assert not list(out.parent.glob(".tmp-*"))
    return lines[0]


def _sub(argv, *, timeout=30, preexec=None):
    return subprocess.run([RAYCHECK, *argv], capture_output=True, text=True, timeout=timeout,
                          preexec_fn=preexec, env={**os.environ, "RAYCHECK_DEBUG": ""})


# ---- item 2: unbounded reads ---------------------------------------------------------


def test_special_files_are_refused_before_reading(tmp_path):
    """Before: a /dev/zero symlink read until MemoryError, a FIFO hung forever (both past 15 s)."""
    (tmp_path / "zero.yaml").symlink_to("/dev/zero")
    os.mkfifo(tmp_path / "fifo.yaml")
    (tmp_path / "loop.yaml").symlink_to("loop.yaml")
    out = tmp_path / "o.png"
    for name, kind in (("zero.yaml", "character device"), ("fifo.yaml", "FIFO"), ("loop.yaml", "symlink loop")):
        # The timeout only guards against a hang; speed is not what is asserted.
        p = _sub(["render", str(tmp_path / name), "-o", str(out), "-q"], timeout=20)
        assert p.returncode == 2, p.stderr
        assert len(p.stderr.strip().splitlines()) == 1 and kind in p.stderr and name in p.stderr, p.stderr
    assert not out.exists()


def test_ply_header_counts_are_checked_against_the_file_size(tmp_path, capsys):
    """Before: a 296-byte ASCII PLY claiming 10^9 vertices allocated rows for 15+ s (3.8 GB in the issue)."""
    scene = tmp_path / "s.yaml"
    doc = scene_doc([{"shape": "mesh", "file": "huge.ply"}])
    scene.write_text(yaml.safe_dump(doc))
    (tmp_path / "huge.ply").write_bytes((CORPUS / "huge.ply").read_bytes())
    assert len((tmp_path / "huge.ply").read_bytes()) == 296
    _one_line_exit_2(capsys, ["render", str(scene), "-o", str(tmp_path / "o.png"), "-q"],
                     names=(str(scene), "objects[0].file", "1000000000 vertices declared"))
    # Within the count limits but more rows than the bytes can hold.
    hdr = (b"ply\nformat binary_little_endian 1.0\nelement vertex 1000\nproperty float x\nproperty float y\n"
           b"property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n")
    (tmp_path / "huge.ply").write_bytes(hdr + b"\0" * 100)
    _one_line_exit_2(capsys, ["render", str(scene), "-o", str(tmp_path / "o.png"), "-q"],
                     names=("objects[0].file", "need at least 12001 bytes"))


def test_safeio_reads_at_most_the_limit(tmp_path):
    from raycheck.tracer.safeio import FileProblem, read_bytes

    f = tmp_path / "f"
    f.write_bytes(b"x" * 100)
    assert read_bytes(f, limit=100) == b"x" * 100
    with pytest.raises(FileProblem, match="limit is 99"):
        read_bytes(f, limit=99)
    with pytest.raises(FileProblem, match="NUL"):
        read_bytes(str(f) + "\0", limit=100)
    with pytest.raises(FileProblem, match="folder"):
        read_bytes(tmp_path, limit=100)


# ---- item 5: limits checked before allocation -----------------------------------------


@pytest.mark.parametrize("case,names", [
    ("image_16384x4096", ("camera.resolution", "GiB")),
    ("mesh_polygon_30M_indices", ("objects[0].file", "30000000 face vertices declared")),
    ("cavity_depth_64", ("render.max_depth", "light-tree nodes")),
])
def test_sizes_are_refused_before_allocation(case, names, tmp_path, capsys):
    """Before: 16384x4096 ended in MemoryError; the depth-64 cavity ran past 15 s."""
    for f in CORPUS.iterdir():
        (tmp_path / f.name).write_bytes(f.read_bytes())
    out = tmp_path / "o.exr"
    _one_line_exit_2(capsys, ["render", str(tmp_path / f"{case}.yaml"), "-o", str(out), "-q"], names=names, out=out)


def test_obj_polygon_past_the_face_limit_is_refused_without_splitting_it(tmp_path, capsys):
    from raycheck.tracer.spec import LIMITS

    n = 1_000_000
    assert n > LIMITS["face_vertices"]
    (tmp_path / "big.obj").write_bytes(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf " + b"1 2 3 " * (n // 3) + b"\n")
    scene = tmp_path / "s.yaml"
    scene.write_text(yaml.safe_dump(scene_doc([{"shape": "mesh", "file": "big.obj"}])))
    _one_line_exit_2(capsys, ["render", str(scene), "-o", str(tmp_path / "o.png"), "-q"],
                     names=("objects[0].file", "a face of more than"))


def test_render_limits_take_the_command_line_into_account(tmp_path, capsys):
    from raycheck.tracer import load_scene
    from raycheck.tracer.errors import SceneError
    from raycheck.tracer.limits import check_render

    doc = scene_doc([{"shape": "sphere"}])
    doc["camera"]["resolution"] = [16384, 2048]  # 0.75 GiB of RGB: allowed without AOVs
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(doc))
    scene = load_scene(p)
    with pytest.raises(SceneError, match="camera.resolution"):
        check_render(scene, aovs="all")
    with pytest.raises(SceneError, match="render.samples"):
        check_render(scene, samples=64)


def test_csg_depth_past_the_limit(tmp_path, capsys):
    from raycheck.tracer.spec import LIMITS

    o = {"shape": "sphere"}
    for _ in range(LIMITS["csg_depth"] + 1):
        o = {"shape": "union", "children": [o, {"shape": "sphere"}]}
    p = tmp_path / "s.json"
    p.write_text(json.dumps(scene_doc([o])))
    _one_line_exit_2(capsys, ["plan", str(p)], names=("CSG nested deeper",))


# ---- item 7: internal errors where bad input is due ----------------------------------

INTERNAL = {
    "int_400_digits": "camera.half_width",
    "face_index_beyond_int64": "objects[0].faces[0][2]",
    "obj_face_index_beyond_int64": "objects[0].file",
    "int_tag_on_float": "cannot read '1.5' as int",
    "recursive_alias": "recursive alias",
    "csg_250_deep": "nests deeper than",
    "lists_100000_deep": "nests too deeply",
    "scale_1e200": "objects[0].transform[0].scale",
    "translate_1e200": "objects[0].transform[1].translate[0]",
    "torus_major_1e300": "objects[0].major_radius",
    "cylinder_s_1e300": "objects[0].s",
    "mesh_ply_float128": "unsupported PLY property type 'float128'",
    "mesh_path_nul": "objects[0].file",
}


@pytest.mark.parametrize("case", list(INTERNAL))
def test_no_internal_error_where_bad_input_is_due(case, tmp_path, capsys):
    """Before: each ended in 'internal error' (exit 1): OverflowError, ValueError, RecursionError, KeyError."""
    for f in CORPUS.iterdir():
        (tmp_path / f.name).write_bytes(f.read_bytes())
    scene = next(tmp_path.glob(f"{case}.*"))
    out = tmp_path / "o.exr"
    _one_line_exit_2(capsys, ["render", str(scene), "-o", str(out), "-q"], names=(str(scene), INTERNAL[case]),
                     out=out)


def test_mesh_symlink_loop(tmp_path, capsys):
    """Before: internal error: RuntimeError: Symlink loop."""
    (tmp_path / "loop.ply").symlink_to("loop.ply")
    scene = tmp_path / "s.yaml"
    scene.write_text(yaml.safe_dump(scene_doc([{"shape": "mesh", "file": "loop.ply"}])))
    _one_line_exit_2(capsys, ["plan", str(scene)], names=("objects[0].file", "symlink loop"))


def test_transforms_that_overflow_print_no_warnings(tmp_path, capfd):
    """Before: scale 1e200 twice gave a LinAlgError with numpy warnings printed."""
    for steps in ([{"scale": 1e10}, {"scale": 1e10}], [{"scale": 1e-10}, {"scale": 1e-10}]):
        p = tmp_path / "s.yaml"
        p.write_text(yaml.safe_dump(scene_doc([{"shape": "sphere", "transform": steps}])))
        assert main(["plan", str(p)]) == 2
        err = capfd.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "objects[0].transform" in err and "magnitude" in err, err


# ---- item 8: silently wrong output ------------------------------------------------------


def test_values_that_overflow_the_stored_float32_are_refused(tmp_path, capsys):
    """Before: a light colour of 1e39 rendered inf in every pixel of R with exit 0."""
    p = tmp_path / "s.yaml"
    p.write_text((CORPUS / "light_colour_1e39.yaml").read_text())
    _one_line_exit_2(capsys, ["render", str(p), "-o", str(tmp_path / "o.exr"), "-q"],
                     names=("lights[0].color[0]", "magnitude"))
    # Each value within the magnitude limit, but their product past float32.
    doc = scene_doc([{"shape": "sphere", "material": "m"}], lights=[{"position": [4, 6, 8], "color": [1e12] * 3}],
                    materials={"m": {"color": [1e12, 1, 1], "diffuse": 1e12, "reflect": 2.0}},
                    render={"max_depth": 64})
    p.write_text(yaml.safe_dump(doc))
    _one_line_exit_2(capsys, ["render", str(p), "-o", str(tmp_path / "o.exr"), "-q"], names=("float32",))


def test_written_images_are_finite_in_their_stored_type(tmp_path):
    from raycheck.tracer.errors import RenderError
    from raycheck.tracer.imageio import write_image

    frame = {c: np.ones((2, 2)) for c in "RGB"}
    frame["R"][0, 1] = 1e39  # finite in float64, inf in float32
    frame["Z"] = np.full((2, 2), np.inf)  # a miss is +inf by the channel layout: allowed
    with pytest.raises(RenderError, match="channel R is not finite in float32 at row 0, column 1"):
        write_image(tmp_path / "o.exr", frame)
    frame["R"][0, 1] = np.nan
    with pytest.raises(RenderError, match="channel R"):
        write_image(tmp_path / "o.png", frame)
    assert not list(tmp_path.iterdir())


def test_camera_at_1e308_is_refused(tmp_path, capsys):
    """Before: exit 0 with 14 warnings, a NaN camera frame and an all-background image."""
    p = tmp_path / "s.yaml"
    p.write_text((CORPUS / "eye_1e308.yaml").read_text())
    _one_line_exit_2(capsys, ["render", str(p), "-o", str(tmp_path / "o.exr"), "-q"], names=("camera.eye[0]",))


# ---- item 9: duplicate keys -----------------------------------------------------------------


@pytest.mark.parametrize("suffix,text,names", [
    (".yaml", "camera: {eye: [0, 0, 5], look_at: [0, 0, 0], fov: 40}\nmaterials:\n  m: {color: [1, 1, 1]}\n"
              "  m: {color: [1, 0, 0]}\nobjects: []\n", ("duplicate key 'm'", ":4:", "line 3")),
    (".yaml", "camera: {eye: [0, 0, 5], look_at: [0, 0, 0], fov: 40, fov: 50}\nobjects: []\n",
     ("duplicate key 'fov'",)),
    (".json", '{"camera": {"eye": [0, 0, 5], "look_at": [0, 0, 0], "fov": 40}, "objects": [], "objects": []}',
     ("duplicate key 'objects'",)),
])
def test_duplicate_keys_are_errors(suffix, text, names, tmp_path, capsys):
    """Before: accepted, the last one won."""
    p = tmp_path / f"s{suffix}"
    p.write_text(text)
    _one_line_exit_2(capsys, ["plan", str(p)], names=names)


def test_merge_keys_may_still_be_overridden(tmp_path, capsys):
    p = tmp_path / "s.yaml"
    p.write_text("camera: {eye: [0, 0, 5], look_at: [0, 0, 0], fov: 40}\n"
                 "materials:\n  a: &a {color: [1, 1, 1], diffuse: 0.5}\n  b: {<<: *a, diffuse: 0.7}\n"
                 "objects: [{shape: sphere, material: b}]\n")
    from raycheck.tracer import load_scene

    assert load_scene(p).materials["b"].diffuse == 0.7


@pytest.mark.parametrize("use_c", [True, False])
def test_both_yaml_loaders_keep_limits_duplicates_and_lines(use_c, tmp_path, monkeypatch):
    from raycheck.tracer import SceneError, load_scene
    from raycheck.tracer import scene as scene_mod

    if use_c and scene_mod._CLoader is None:
        pytest.skip("PyYAML without libyaml")
    if not use_c:
        monkeypatch.setattr(scene_mod, "_CLoader", None)
    p = tmp_path / "s.yaml"
    p.write_text("camera:\n  eye: [0, 0, 5]\n  look_at: [0, 0, 0]\n  eye: [1, 1, 1]\nobjects: []\n")
    with pytest.raises(SceneError) as e:
        load_scene(p)
    assert e.value.line == 4 and "duplicate key 'eye'" in str(e.value)
    p.write_text((CORPUS / "recursive_alias.yaml").read_text())
    with pytest.raises(SceneError, match="recursive alias"):
        load_scene(p)
    p.write_text("camera: {eye: [0, 0, 5], look_at: [0, 0, 0]\nobjects: []\n")
    with pytest.raises(SceneError, match="YAML syntax error") as e:
        load_scene(p)
    assert e.value.line == 2


# ---- item 10: outputs checked before the work, written atomically -----------------------


@pytest.mark.parametrize("argv", [
    ["render", "{good}", "-o", "/proc/x.exr", "-q"],
    ["render", "{good}", "-o", "{good}/x.exr", "-q"],
    ["render", "{good}", "-o", "{tmp}/o.exr", "--stats", "/proc/x.json", "-q"],
    ["export", "{good}", "--to", "povray", "-o", "/proc/x.pov"],
    ["export", "{good}", "--to", "mitsuba", "-o", "/proc/x.xml"],
])
def test_unwritable_outputs_are_refused_before_the_work(argv, tmp_path, capsys):
    """Before: internal error (FileNotFoundError/FileExistsError) after the render; --stats wrote the image first."""
    good = _good(tmp_path)
    argv = [a.format(good=good, tmp=tmp_path) for a in argv]
    _one_line_exit_2(capsys, argv, names=("cannot write the output here",))
    assert not (tmp_path / "o.exr").exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_folder(tmp_path, capsys):
    good = _good(tmp_path)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        _one_line_exit_2(capsys, ["render", str(good), "-o", str(ro / "x.exr"), "-q"], names=("not writable",))
    finally:
        ro.chmod(0o755)


def _small_files(limit):
    # A full disk, simulated: writes past `limit` bytes fail with EFBIG (SIGXFSZ ignored).
    def set_limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return set_limit


@pytest.mark.parametrize("what", ["exr", "stats", "export"])
def test_a_full_disk_leaves_no_partial_file(what, tmp_path):
    good = _good(tmp_path)
    doc = yaml.safe_load(good.read_text())
    doc["camera"]["resolution"] = [64, 64]
    good.write_text(yaml.safe_dump(doc))
    out = tmp_path / "out"
    out.mkdir()
    target = out / {"exr": "o.exr", "stats": "s.json", "export": "o.pov"}[what]
    target.write_text("the previous result\n")
    if what == "exr":
        argv = ["render", str(good), "-o", str(target), "-q"]
    elif what == "stats":
        doc["camera"]["resolution"] = [2, 2]
        good.write_text(yaml.safe_dump(doc))
        argv = ["render", str(good), "-o", str(out / "small.png"), "--stats", str(target), "--extents-report", "-q"]
    else:
        doc["objects"] = [{"shape": "sphere", "material": "m", "name": "x" * 200}] * 40
        good.write_text(yaml.safe_dump(doc))
        argv = ["export", str(good), "--to", "povray", "-o", str(target)]
    p = _sub(argv, preexec=_small_files(4096 if what != "stats" else 300))
    assert p.returncode == 1, p.stderr
    assert "internal error" not in p.stderr and "Traceback" not in p.stderr, p.stderr
    assert "cannot write" in p.stderr.strip().splitlines()[-1], p.stderr
    assert target.read_text() == "the previous result\n"
    assert not list(out.glob(".tmp-*"))


# ---- item 11: standard JSON, ray input ---------------------------------------------------


def _strict(text):
    def refuse(c):
        raise ValueError(f"non-standard JSON constant {c}")

    return json.loads(text, parse_constant=refuse)


def test_json_outputs_are_standard(tmp_path, capsys):
    """Before: probe --json printed -Infinity and Infinity for a plane's half-infinite interval."""
    doc = scene_doc([{"shape": "plane", "material": "m", "transform": [{"translate": [0, -1, 0]}]}])
    doc["camera"]["resolution"] = [8, 8]
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(doc))
    assert main(["probe", str(p), "--ray", "0", "0", "5", "0", "-1", "-1", "--json"]) == 0
    res = _strict(capsys.readouterr().out)
    iv = res["objects"][0]["intervals"]
    assert any(x in ("inf", "-inf") for pair in iv for x in pair), iv
    assert main(["plan", str(p), "--json"]) == 0
    _strict(capsys.readouterr().out)
    assert main(["render", str(p), "-o", str(tmp_path / "o.png"), "--stats", str(tmp_path / "s.json"), "-q"]) == 0
    _strict((tmp_path / "s.json").read_text())


def test_probe_rays(tmp_path, capsys):
    """Before: 1e400 exited 0 with Infinity; -1e-3 was 'expected 6 arguments'."""
    good = _good(tmp_path)
    _one_line_exit_2(capsys, ["probe", str(good), "--ray", "0", "0", "5", "0", "0", "1e400"], names=("finite",))
    _one_line_exit_2(capsys, ["probe", str(good), "--ray", "0", "0", "5", "0", "0", "nan"], names=("finite",))
    assert main(["probe", str(good), "--ray", "0", "0", "5", "-.0", "-0", "-1e-3", "--json"]) == 0
    res = _strict(capsys.readouterr().out)
    assert res["ray"]["direction"][2] == -1e-3
    assert res["hit"] is not None and res["hit"]["t"] == pytest.approx(4000.0)


# ---- item 12: YAML 1.2 numbers ------------------------------------------------------------


def test_yaml_12_number_spellings(tmp_path, capsys):
    """Before: `6e-06` (no dot, no exponent sign) was a string: 'got a string'."""
    from raycheck.tracer import load_scene

    p = tmp_path / "s.yaml"
    p.write_text("camera: {eye: [0, 0, 5e0], look_at: [0, 0, 0], half_width: .5, half_height: 5E-1,\n"
                 "         resolution: [1e1, 012]}\n"
                 "render: {samples: 2e0, background: [6e-06, 0, 0]}\n"
                 "lights: [{position: [1e1, +1e1, 1E+1], color: [1e0, .5e0, 1.]}]\n"
                 "materials: {m: {shininess: 4e1, ior: 15e-1}}\n"
                 "objects: [{shape: torus, major_radius: 1e0, minor_radius: 25e-2, material: m,\n"
                 "           transform: [{translate: [-1e-3, 0x10, 0o10]}]}]\n")
    s = load_scene(p)
    assert s.camera.eye == (0.0, 0.0, 5.0) and s.camera.half_width == 0.5 and s.camera.half_height == 0.5
    assert s.camera.resolution == (10, 12)  # YAML 1.2: 012 is twelve, not octal ten
    assert s.render.samples == 2 and s.render.background[0] == 6e-06
    assert s.lights[0].position == (10.0, 10.0, 10.0) and s.lights[0].color == (1.0, 0.5, 1.0)
    assert s.materials["m"].shininess == 40.0 and s.materials["m"].ior == 1.5
    assert s.objects[0].params["minor_radius"] == 0.25
    assert list(s.objects[0].world_from_object[:3, 3]) == [-1e-3, 16.0, 8.0]
    p.write_text(p.read_text().replace("-1e-3", "-.inf"))
    _one_line_exit_2(capsys, ["plan", str(p)], names=("objects[0].transform[0].translate[0]", "-inf"))


def test_the_loader_builds_the_same_documents_as_pyyaml():
    """The fast path (libyaml + one iterative construction pass) against PyYAML's own safe_load."""
    from raycheck.tracer.scene import _parse_text

    root = Path(__file__).resolve().parents[1]
    files = sorted(root.glob("scenes/*.yaml")) + sorted(root.glob("reports/suites/**/*.yaml"))
    assert files
    for f in files:
        text = f.read_text()
        assert _parse_text(text, str(f), is_json=False) == yaml.safe_load(text), f
    text = ("a: &a {x: [1, 2.5, .inf, null, true, 'q']}\nb: *a\nc: {<<: *a, y: 2}\nd: !!set {p, q}\n"
            "e: [[1, [2, [3]]], {k: {k: {k: v}}}]\n")
    assert _parse_text(text, "t", is_json=False) == yaml.safe_load(text)


def test_a_real_full_disk(tmp_path):
    """A 64 kB tmpfs where one can be mounted (root, not in most CI): the old result stays, no temp file."""
    tiny = tmp_path / "tiny"
    tiny.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(tiny)],
                                           capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        good = _good(tmp_path)
        doc = yaml.safe_load(good.read_text())
        doc["camera"]["resolution"] = [256, 256]
        good.write_text(yaml.safe_dump(doc))
        many = tmp_path / "many.yaml"
        doc["objects"] = [{"shape": "sphere", "material": "m", "transform": [{"translate": [i, 0, 0]}]}
                          for i in range(2000)]
        many.write_text(yaml.safe_dump(doc))
        for argv, name in ((["render", str(good), "-o", str(tiny / "o.exr"), "-q"], "o.exr"),
                           (["export", str(many), "--to", "povray", "-o", str(tiny / "o.pov")], "o.pov")):
            (tiny / name).write_text("the previous result\n")
            p = _sub(argv)
            assert p.returncode == 1 and "cannot write" in p.stderr and "internal" not in p.stderr, p.stderr
            assert len(p.stderr.strip().splitlines()) == 1, p.stderr
            assert (tiny / name).read_text() == "the previous result\n"
            assert not list(tiny.glob(".tmp-*"))
    finally:
        subprocess.run(["umount", str(tiny)], capture_output=True)
