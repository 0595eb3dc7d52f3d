"""The library-free image format (.npyd folder): read back exactly, written by hand as a C tracer would."""

from __future__ import annotations

import re
import struct

import numpy as np
import pytest

from raycheck.reports.suite import BUILTIN_SUITE
from raycheck.tracer import load_scene, render
from raycheck.tracer.errors import UsageError
from raycheck.tracer.imageio import read_frame, read_npyd, write_npyd


def _npy_by_hand(path, arr: np.ndarray, descr: str):
    """NPY 1.0 written from the format description alone (what tests/clients/c does), not by numpy."""
    shape = "(" + "".join(f"{n}, " for n in arr.shape)[:-2] + ("," if arr.ndim == 1 else "") + ")"
    header = f"{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}"
    pad = 64 - (10 + len(header) + 1) % 64
    header = header + " " * (pad % 64) + "\n"
    with open(path, "wb") as f:
        f.write(b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode("latin1"))
        f.write(np.ascontiguousarray(arr).astype(descr).tobytes())


def test_float64_frame_round_trips_bit_exactly(tmp_path):
    scene = load_scene(BUILTIN_SUITE / "10_two_lights.yaml").with_camera(resolution=(24, 18))
    frame = render(scene, aovs="all")
    out = write_npyd(tmp_path / "f.npyd", frame)
    back = read_frame(out)
    assert set(back) == set(frame)
    for k, v in frame.items():
        np.testing.assert_array_equal(back[k], v)
        if k != "id":
            assert back[k].dtype == np.float64, k  # float64 positions survive
    assert np.isinf(back["Z"][frame["id"] < 0]).all()
    write_npyd(out, frame)  # replacing an existing folder works


def test_hand_written_npy_files_are_read_as_a_frame(tmp_path):
    d = tmp_path / "x.npyd"
    d.mkdir()
    rows, cols = 3, 5
    rng = np.random.default_rng(0)
    rgb = rng.random((rows, cols, 3))
    p = rng.random((rows, cols, 3)) * 100
    ids = np.arange(rows * cols, dtype=np.int32).reshape(rows, cols) - 2
    lit = rng.random((rows, cols, 2)).astype(np.float32)
    _npy_by_hand(d / "rgb.npy", rgb, "<f8")
    _npy_by_hand(d / "P.npy", p, "<f8")
    _npy_by_hand(d / "id.npy", ids, "<i4")
    _npy_by_hand(d / "lit.npy", lit, "<f4")
    f = read_npyd(d)
    np.testing.assert_array_equal(f["G"], rgb[..., 1])
    np.testing.assert_array_equal(f["P.Z"], p[..., 2])
    np.testing.assert_array_equal(f["id"], ids)
    assert f["id"].dtype == np.int64
    np.testing.assert_array_equal(f["lit.1"], lit[..., 1])
    assert "lit.2" not in f and "Z" not in f


@pytest.mark.parametrize("case, expect", [
    ("shape", "expected (rows, cols, 3)"),
    ("dtype", "expected dtype"),
    ("size", "other channels are"),
    ("empty", "holds none of"),
    ("garbage", "not a readable .npy"),
])
def test_bad_folders_give_one_line_naming_the_file(tmp_path, case, expect):
    d = tmp_path / "bad.npyd"
    d.mkdir()
    if case == "shape":
        np.save(d / "rgb.npy", np.zeros((3, 4, 2)))
    elif case == "dtype":
        np.save(d / "rgb.npy", np.zeros((3, 4, 3), np.float16))
    elif case == "size":
        np.save(d / "rgb.npy", np.zeros((3, 4, 3)))
        np.save(d / "Z.npy", np.zeros((3, 5)))
    elif case == "garbage":
        (d / "rgb.npy").write_bytes(b"not an array")
    with pytest.raises(UsageError, match=re.escape(expect)) as e:
        read_npyd(d)
    assert "\n" not in str(e.value) and str(d) in str(e.value)


def test_render_cli_writes_npyd(tmp_path):
    import subprocess
    import sys

    scene = tmp_path / "s.yaml"
    scene.write_text("camera: {eye: [0, 0, 5], look_at: [0, 0, 0], fov: 40, resolution: [8, 6]}\n"
                     "lights: [{position: [2, 3, 4]}]\nobjects: [{shape: sphere}]\n")
    out = tmp_path / "o.npyd"
    r = subprocess.run([sys.executable, "-m", "raycheck", "render", str(scene), "-o", str(out), "-q"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    f = read_frame(out)
    ref = render(load_scene(scene), aovs="all")
    for k in ref:
        np.testing.assert_array_equal(f[k], ref[k])
