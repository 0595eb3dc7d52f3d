"""The contract from a second language: tests/clients/c/rc_tracer.c (C99 + libm).

It reads the canonical JSON scene and writes the .npyd image format. Built
with the system C compiler when there is one (skipped otherwise). Its frames
are checked against raycheck's tracer directly (an independent
implementation of the same contract, from docs/tracer-contract.md), and it
runs through ``raycheck suite --tracer`` against POV-Ray and Mitsuba.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import missing, require_reference

from raycheck.reports.pipeline.tracer_contract import query_capabilities, run_tracer, unsupported
from raycheck.reports.suite import BUILTIN_SUITE, scene_size
from raycheck.tracer import load_scene, render

CLIENT = Path(__file__).resolve().parent / "clients" / "c"
# Scenes the client's declared subset covers, run through the whole suite in CI
# (a few small ones: the direct comparison below covers every supported scene).
SUITE_SCENES = ["02_sphere", "04_cube", "09_shadow", "13_mirror"]
NOT_SUPPORTED_SCENES = ["05_cylinder", "21_csg_half_sphere"]


@pytest.fixture(scope="module")
def rc_tracer(tmp_path_factory) -> Path:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        missing("no C compiler (cc or gcc) on PATH (Debian's gcc; scripts/install-system-deps installs it)")
    exe = tmp_path_factory.mktemp("rc") / "rc_tracer"
    r = subprocess.run([cc, "-std=c99", "-O2", "-Wall", "-Wextra", "-pedantic", "-Werror", "-o", str(exe),
                        str(CLIENT / "rc_tracer.c"), "-lm"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return exe


def test_capabilities_answer(rc_tracer):
    caps = query_capabilities(f"{rc_tracer} {{scene_json}} -o {{out}}", timeout=30)
    assert caps.declared and caps.precision == "float64" and caps.image_output == "npy"
    assert caps.shapes == {"sphere", "cube", "plane"} and "refraction" not in caps.features


def _supported(caps):
    return [p for p in sorted(BUILTIN_SUITE.glob("*.yaml")) if not unsupported(load_scene(p), caps)]


def test_client_matches_raycheck_on_every_supported_scene(rc_tracer, tmp_path):
    cmd = f"{rc_tracer} {{scene_json}} -o {{out}}"
    caps = query_capabilities(cmd, timeout=30)
    scenes = _supported(caps)
    assert len(scenes) >= 8, [p.stem for p in scenes]
    for path in scenes:
        scene = load_scene(path)
        run = run_tracer(cmd, path, scene, timeout=120, workdir=tmp_path / path.stem, caps=caps)
        assert run.missing == [] and run.unexpected == [] and run.storage == "float64", path.stem
        ours = render(scene, aovs="all")
        f = run.frame
        np.testing.assert_array_equal(f["id"], ours["id"], err_msg=path.stem)
        hit = ours["id"] >= 0
        size = scene_size(scene)
        for c in ("P.X", "P.Y", "P.Z"):
            assert np.max(np.abs(f[c] - ours[c])[hit], initial=0) <= 1e-9 * size, (path.stem, c)
        for c in ("N.X", "N.Y", "N.Z"):
            assert np.max(np.abs(f[c] - ours[c])[hit], initial=0) <= 1e-9, (path.stem, c)
        assert np.all(np.isinf(f["Z"][~hit]))
        assert np.max(np.abs(f["Z"][hit] - ours["Z"][hit]), initial=0) <= 1e-9 * size
        for k in range(len(scene.lights)):
            np.testing.assert_array_equal(f[f"lit.{k}"], ours[f"lit.{k}"], err_msg=path.stem)
        # Secondary rays start from offset points, and the contract lets each tracer choose its own
        # offset (the client: 1e-10 (1 + max|P|)); after several mirror bounces (36: three, reflect 0.9)
        # that moves colours by up to ~2e-9. Primary-hit channels above stay exact to 1e-9.
        reflective = any(m.reflect > 0 or m.transmit > 0 for m in scene.materials.values())
        colour_tol = 1e-8 if reflective else 1e-9
        for c in "RGB":
            assert np.max(np.abs(f[c] - ours[c])) <= colour_tol, (path.stem, c)


def test_client_passes_the_suite(rc_tracer, tmp_path):
    """Through the contract's own path: {scene_json} in, .npyd out, --capabilities auto.

    The supported scenes must PASS and the others be NOT SUPPORTED (exit 0). The whole
    default suite takes minutes; CI runs a few of each (the slow test below runs all).
    """
    require_reference("povray")
    require_reference("mitsuba")
    out = tmp_path / "r.json"
    scenes = [str(BUILTIN_SUITE / f"{s}.yaml") for s in SUITE_SCENES + NOT_SUPPORTED_SCENES]
    r = subprocess.run([sys.executable, "-m", "raycheck", "suite", *scenes, "--tracer",
                        f"{rc_tracer} {{scene_json}} -o {{out}}", "--capabilities", "auto", "--json", str(out), "-q"],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout + r.stderr
    verdicts = {s["name"]: s["verdict"] for s in json.loads(out.read_text())["scenes"]}
    assert verdicts == {**{s: "PASS" for s in SUITE_SCENES}, **{s: "NOT SUPPORTED" for s in NOT_SUPPORTED_SCENES}}


@pytest.mark.slow
def test_client_passes_the_whole_default_suite(rc_tracer, tmp_path):
    require_reference("povray")
    require_reference("mitsuba")
    out = tmp_path / "r.json"
    r = subprocess.run([sys.executable, "-m", "raycheck", "suite", "--tracer", f"{rc_tracer} {{scene_json}} -o {{out}}",
                        "--capabilities", "auto", "--json", str(out), "-q"],
                       capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stdout + r.stderr
    summary = json.loads(out.read_text())["summary"]
    assert summary["failed"] == 0 and summary["errors"] == 0 and summary["incomplete"] == 0
    assert summary["passed"] >= 10 and summary["passed"] + summary["not_supported"] == summary["scenes"]


@pytest.mark.parametrize("reflect, bailout", [(0.1, 1 / 255), (0.1, 0.0), (0.9, 1 / 255)])
def test_client_follows_depth_limit_and_adc_bailout(rc_tracer, tmp_path, reflect, bailout):
    # Facing mirrors: the paths run into max_depth or the bailout, depending on reflect.
    p = tmp_path / "mirrors.yaml"
    p.write_text("camera: {eye: [0, 0, 6], look_at: [0, 0, 0], fov: 40, resolution: [32, 24]}\n"
                 f"render: {{max_depth: 8, background: [0.2, 0.3, 0.5], adc_bailout: {bailout}}}\n"
                 "lights: [{position: [2, 3, 5]}]\n"
                 f"materials: {{m: {{color: [0.8, 0.8, 0.8], reflect: {reflect}, diffuse: 0.3, specular: 0.2}}}}\n"
                 "objects:\n  - {shape: sphere, material: m, transform: [{translate: [-1.05, 0, 0]}]}\n"
                 "  - {shape: sphere, material: m, transform: [{translate: [1.05, 0, 0]}]}\n")
    scene = load_scene(p)
    cmd = f"{rc_tracer} {{scene_json}} -o {{out}}"
    run = run_tracer(cmd, p, scene, timeout=60, workdir=tmp_path / "w", caps=query_capabilities(cmd, timeout=30))
    ours = render(scene, aovs="all")
    for c in "RGB":
        assert np.max(np.abs(run.frame[c] - ours[c])) <= 1e-9
