"""reports.pipeline.tracer_contract: capabilities, NOT SUPPORTED decisions and running an external tracer."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from raycheck.reports.pipeline.tracer_contract import (
    ALL_SHAPES,
    Capabilities,
    expected_channels,
    gates_lacking_aovs,
    load_capabilities,
    parse_capabilities,
    query_capabilities,
    run_tracer,
    unsupported,
)
from raycheck.reports.suite import BUILTIN_SUITE
from raycheck.tracer import load_scene, render
from raycheck.tracer.errors import TracerFailed, UsageError
from raycheck.tracer.imageio import write_image, write_npyd

PY = sys.executable


def _scene(name):
    return load_scene(BUILTIN_SUITE / f"{name}.yaml")


def test_missing_keys_mean_everything_but_precision_is_float64(tmp_path):
    p = tmp_path / "caps.json"
    p.write_text(json.dumps({"contract": 1, "name": "t 0.1", "shapes": ["sphere", "plane"]}))
    caps = load_capabilities(p)
    assert caps.declared and caps.name == "t 0.1" and caps.precision == "float64"
    assert caps.shapes == {"sphere", "plane"} and "refraction" in caps.features and "lit" in caps.aovs
    assert caps.image_output == "exr"
    y = tmp_path / "caps.yaml"
    y.write_text("precision: float32\nimage_output: npy\nfeatures: [shadows]\n")
    caps = load_capabilities(y)
    assert caps.precision == "float32" and caps.image_output == "npy" and caps.features == {"shadows"}
    assert Capabilities().declared is False and Capabilities().shapes == ALL_SHAPES


@pytest.mark.parametrize("doc, field", [
    ({"shapes": ["sphere", "blob"]}, "shapes"), ({"precision": "half"}, "precision"), ({"colour": 1}, "colour"),
    ({"contract": 2}, "contract"), ({"image_output": "png"}, "image_output"), ([1, 2], ""),
])
def test_bad_capabilities_are_one_line_naming_the_field(doc, field):
    with pytest.raises(UsageError) as e:
        parse_capabilities(doc, source="caps.json")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("caps.json") and field in msg and "expected" in msg


def test_unsupported_walks_the_scene_model():
    only = Capabilities(shapes=frozenset({"sphere", "plane", "cube"}), features=frozenset({"shadows"}),
                        declared=True)
    assert unsupported(_scene("09_shadow"), only) == []
    assert "shape difference" in unsupported(_scene("19_csg_drilled_cube"), only)
    assert "feature reflection" in unsupported(_scene("13_mirror"), only)
    assert "feature refraction" in unsupported(_scene("14_glass_sphere"), only)
    assert "feature falloff" in unsupported(_scene("23_inverse_square"), only)
    assert "feature filtered_shadows" in unsupported(_scene("16_filtered_shadows"),
                                                     Capabilities(features=frozenset({"shadows", "refraction"})))
    assert "shape mesh" in unsupported(_scene("12_mesh_file"), only)
    # Everything declared: every default scene is supported.
    for p in sorted(BUILTIN_SUITE.glob("*.yaml")):
        assert unsupported(load_scene(p), Capabilities()) == [], p.name


def test_expected_channels_and_gates_lacking_aovs():
    scene = _scene("10_two_lights")
    caps = Capabilities(aovs=frozenset({"R", "G", "B", "id", "lit"}))
    assert expected_channels(scene, caps) == ["R", "G", "B", "id", "lit.0", "lit.1"]
    lack = gates_lacking_aovs(caps)
    assert lack["positions"] == ["P", "N"] and "hits" not in lack and "shading" not in lack


def _script(tmp_path, body: str) -> str:
    p = tmp_path / "tracer.py"
    p.write_text("import sys, os, time\n" + body)
    return f"{PY} {p}"


def test_stderr_is_kept_on_exit_0_and_npy_output_is_read(tmp_path):
    scene_path = tmp_path / "s.yaml"
    scene_path.write_text("camera: {eye: [0, 0, 5], look_at: [0, 0, 0], fov: 40, resolution: [10, 6]}\n"
                          "lights: [{position: [2, 3, 4]}, {position: [-2, 3, 4]}]\nobjects: [{shape: sphere}]\n")
    cmd = (f"{PY} -c \"import sys; sys.stderr.write('warning: fake tracer\\\\n'); "
           f"from raycheck.cli import main; sys.exit(main(['render', sys.argv[1], '-o', sys.argv[2], '-q']))\" "
           "{scene} {out}")
    caps = Capabilities(image_output="npy", declared=True)
    run = run_tracer(cmd, scene_path, load_scene(scene_path), timeout=60, workdir=tmp_path / "w", caps=caps)
    assert "warning: fake tracer" in run.stderr
    assert run.out_path.endswith(".npyd") and run.storage == "float64" and run.missing == [] and run.unexpected == []
    ref = render(load_scene(scene_path), aovs="all")
    for k in ref:
        np.testing.assert_array_equal(run.frame[k], ref[k])


def test_scene_json_is_written_and_substituted(tmp_path):
    scene = _scene("02_sphere")
    cmd = _script(tmp_path, "import json, shutil\nd = json.load(open(sys.argv[1]))\n"
                            "assert d['format'] == 'raycheck-canonical-scene'\nsys.exit(3)\n") + " {scene_json} {out}"
    with pytest.raises(TracerFailed, match="exit status 3"):
        run_tracer(cmd, BUILTIN_SUITE / "02_sphere.yaml", scene, timeout=30, workdir=tmp_path / "w",
                   caps=Capabilities())
    assert json.loads((tmp_path / "w" / "scene.json").read_text())["camera"]["resolution"] == [96, 72]
    # Without a workdir (as the pipeline calls it) a private folder is used and removed.
    with pytest.raises(TracerFailed, match="exit status 3"):
        run_tracer(cmd, BUILTIN_SUITE / "02_sphere.yaml", scene, timeout=30, workdir=None, caps=None)


def test_crash_names_command_exit_status_and_stderr_tail(tmp_path):
    cmd = _script(tmp_path, "sys.stderr.write('line one\\nsegfault near sphere.c:42\\n'); sys.exit(139)\n") + \
        " {scene} {out}"
    with pytest.raises(TracerFailed) as e:
        run_tracer(cmd, "s.yaml", _scene("02_sphere"), timeout=30, workdir=tmp_path / "w", caps=Capabilities())
    msg = str(e.value)
    assert "tracer.py" in msg and "exit status 139" in msg and "sphere.c:42" in msg and "\n" not in msg
    assert e.value.returncode == 139 and "line one" in e.value.stderr


def test_timeout_kills_the_whole_process_group(tmp_path):
    pidfile = tmp_path / "grandchild.pid"
    body = (f"import subprocess\np = subprocess.Popen([{PY!r}, '-c', 'import time; time.sleep(60)'])\n"
            f"open({str(pidfile)!r}, 'w').write(str(p.pid))\ntime.sleep(60)\n")
    cmd = _script(tmp_path, body) + " {scene} {out}"
    t0 = time.perf_counter()
    with pytest.raises(TracerFailed, match="ran past 2 s"):
        run_tracer(cmd, "s.yaml", _scene("02_sphere"), timeout=2, workdir=tmp_path / "w", caps=Capabilities())
    assert time.perf_counter() - t0 < 20
    pid = int(pidfile.read_text())
    for _ in range(50):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            break
        # A zombie until reaped by init: check its state.
        try:
            if Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z":
                break
        except OSError:
            break
        time.sleep(0.1)
    else:
        pytest.fail("the tracer's grandchild survived the timeout")


def test_no_image_wrong_size_and_missing_aovs(tmp_path):
    scene = _scene("10_two_lights")
    nc, nr = scene.camera.resolution
    with pytest.raises(TracerFailed, match="wrote no image"):
        run_tracer(_script(tmp_path, "pass\n") + " {scene} {out}", "s.yaml", scene, timeout=30,
                   workdir=tmp_path / "a", caps=Capabilities(image_output="npy"))
    frame = {c: np.zeros((nr, nc)) for c in "RGB"}
    frame.update({"id": np.zeros((nr, nc), int), "lit.1": np.zeros((nr, nc)), "lit.2": np.zeros((nr, nc))})
    # An EXR with misnumbered lit channels (numbered from 1).
    src = tmp_path / "ready.exr"
    write_image(src, frame)
    copy = _script(tmp_path, f"import shutil\nshutil.copy({str(src)!r}, sys.argv[1])\n")
    run = run_tracer(copy + " {out} {scene}", "s.yaml", scene, timeout=30, workdir=tmp_path / "b",
                     caps=Capabilities())
    # lit.0 is reported missing, lit.2 unexpected; nothing crashes.
    assert "lit.0" in run.missing and "Z" in run.missing and "P.X" in run.missing and "lit.1" not in run.missing
    assert run.unexpected == ["lit.2"] and run.storage == "float32"
    small = tmp_path / "small.npyd"
    write_npyd(small, {c: np.zeros((3, 4)) for c in "RGB"})
    copy = _script(tmp_path,
                   f"import shutil\nshutil.rmtree(sys.argv[1])\nshutil.copytree({str(small)!r}, sys.argv[1])\n")
    with pytest.raises(TracerFailed, match=f"4x3 image, expected {nc}x{nr}"):
        run_tracer(copy + " {out} {scene}", "s.yaml", scene, timeout=30, workdir=tmp_path / "c",
                   caps=Capabilities(image_output="npy"))


def test_usage_errors(tmp_path):
    with pytest.raises(UsageError, match=r"\{out\}"):
        run_tracer("mytracer {scene}", "s.yaml", _scene("02_sphere"), timeout=5, workdir=tmp_path,
                   caps=Capabilities())
    with pytest.raises(UsageError, match="cannot run"):
        run_tracer(str(tmp_path / "nope") + " {scene} {out}", "s.yaml", _scene("02_sphere"), timeout=5,
                   workdir=tmp_path, caps=Capabilities())


def test_query_capabilities_runs_program_with_the_flag(tmp_path):
    cmd = _script(tmp_path, "assert sys.argv[1:] == ['--capabilities']\n"
                            "print('{\"contract\": 1, \"name\": \"q\", \"precision\": \"float32\"}')\n")
    caps = query_capabilities(cmd + " {scene} {out}", timeout=30)
    assert caps.name == "q" and caps.precision == "float32"
    bad = _script(tmp_path, "sys.stderr.write('unknown option'); sys.exit(2)\n")
    with pytest.raises(TracerFailed, match="--capabilities FILE"):
        query_capabilities(bad + " {scene} {out}", timeout=30)
