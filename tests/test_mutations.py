"""The mutation matrix: every classic bug, planted through the --tracer path, makes the suite exit 1.

Each case runs ``raycheck suite --tracer "python tests/mutants/mutant_tracer.py BUG {scene} -o {out}"``
on a few small scenes and requires exit status 1 with at least two scenes other than the showcase
failing; the honest wrapper (``none``) must pass the same scenes. Every case must pass: a new bug
the suite cannot catch yet is a gap to close, not a case to mark. docs/mutation-matrix.md is the
full bug x scenes table (tests/mutants/matrix.py).

A fast subset always runs; the whole matrix is marked slow.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import require_reference

from raycheck.reports.suite import BUILTIN_SUITE

HERE = Path(__file__).resolve().parent
MUTANT = HERE / "mutants" / "mutant_tracer.py"
SHOWCASE = "26_showcase"


# bug -> scenes: small ones that the matrix shows catching the bug.
CASES: dict[str, list[str]] = {
    "camera_fov_vertical": ["02_sphere", "04_cube"],
    "pixel_corners": ["02_sphere", "04_cube"],
    "normals_inverse": ["04_cube", "10_two_lights"],
    "csg_difference_normals": ["38_csg_difference_boxes", "39_csg_difference_planes"],
    "blinn": ["02_sphere", "09_shadow"],
    "shadow_acne": ["09_shadow", "10_two_lights"],
    "feelers_past_light": ["28_occluder_beyond_light", "29_occluder_beyond_light_filtered"],
    "falloff_ignored": ["30_falloff_near_light", "31_falloff_two_lights"],
    "ior_inverted": ["32_refraction_lens", "33_tir_prism"],
    "tir_ignored": ["15_glass_tir", "33_tir_prism"],
    "lit_from_1": ["02_sphere", "04_cube"],
    "z_unnormalised": ["02_sphere", "04_cube"],
    "rows_flipped": ["02_sphere", "04_cube"],
    "ambient_missing": ["02_sphere", "09_shadow"],
    "depth_background": ["36_depth_limit_mirrors", "37_depth_limit_glass"],
}
# The likely cause the suite must print for the bug (reports.diagnosis through the pipeline), where the
# references' data carry what the rule reads (geometry, shaded renders and shadow verdicts).
EXPECTED_CAUSE = {"pixel_corners": "pixel centres or half-pixel shift",
                  "z_unnormalised": "Z along the unnormalised ray",
                  "camera_fov_vertical": "field of view or W/H convention", "rows_flipped": "row order or handedness",
                  "ambient_missing": "ambient term missing",
                  "depth_background": "depth limit returns background, expected black"}

# Gates that must fail on at least two non-showcase scenes for the bug (the issue asks for both references).
EXPECTED_GATES = {"csg_difference_normals": ("normals[povray]", "normals[mitsuba]")}

# Always on (CI): three bugs on the same two small scenes, so the honest run covers them all.
FAST = ("pixel_corners", "lit_from_1", "z_unnormalised")


def _new_scenes() -> list[str]:
    return sorted(p.stem for p in BUILTIN_SUITE.glob("*.yaml") if p.stem[:2].isdigit() and int(p.stem[:2]) >= 28)


def run_suite_with(bug: str, scenes: list[str], tmp_path: Path, causes: dict | None = None) -> tuple[int, dict]:
    """Exit status and {scene: [failed gate keys]} of the suite with the mutant as --tracer.

    ``causes``, if given, is filled with {scene: [likely causes]}.
    """
    plant = subprocess.run([sys.executable, str(MUTANT), "--plant-only", bug], capture_output=True, text=True) \
        if bug != "none" else None
    assert plant is None or plant.returncode == 0, f"{bug} no longer plants: {plant.stderr}"
    out = tmp_path / f"{bug}.json"
    tracer = f"{sys.executable} {MUTANT} {bug} {{scene}} -o {{out}}"
    r = subprocess.run([sys.executable, "-m", "raycheck", "suite", *(str(BUILTIN_SUITE / f"{s}.yaml") for s in scenes),
                        "--tracer", tracer, "--json", str(out), "-q"], capture_output=True, text=True, timeout=1500)
    assert out.exists(), r.stderr[-2000:]
    res = json.loads(out.read_text())
    fails = {sc["name"]: [f"{g['name']}[{g['reference']}]" for g in sc["gates"] if g["status"] == "fail"]
             for sc in res["scenes"] if sc["status"] == "fail"}
    if causes is not None:
        causes.update({sc["name"]: sc.get("likely_causes") or [] for sc in res["scenes"]})
    return r.returncode, fails


@pytest.fixture
def references():
    require_reference("povray")
    require_reference("mitsuba")


def _params():
    return [pytest.param(bug, scenes, id=bug, marks=[] if bug in FAST else [pytest.mark.slow])
            for bug, scenes in CASES.items()]


@pytest.mark.parametrize("bug, scenes", _params())
def test_planted_bug_is_caught_by_two_non_showcase_scenes(references, tmp_path, bug, scenes):
    causes: dict = {}
    rc, fails = run_suite_with(bug, scenes, tmp_path, causes)
    catching = [s for s in fails if s != SHOWCASE]
    assert rc == 1, f"{bug}: the suite exited {rc}; failing: {fails}"
    assert len(catching) >= 2, f"{bug}: caught only by {fails}"
    if bug in EXPECTED_CAUSE:
        named = [s for s in catching if any(c.startswith(EXPECTED_CAUSE[bug]) for c in causes.get(s, []))]
        assert named, f"{bug}: no failing scene names the likely cause {EXPECTED_CAUSE[bug]!r}: {causes}"
    for gate in EXPECTED_GATES.get(bug, ()):
        assert len([s for s in catching if gate in fails[s]]) >= 2, f"{bug}: {gate} fails on fewer than two: {fails}"


def test_honest_wrapper_passes(references, tmp_path):
    scenes = sorted({s for bug in FAST for s in CASES[bug]})
    rc, fails = run_suite_with("none", scenes, tmp_path)
    assert rc == 0 and not fails, fails


@pytest.mark.slow
def test_honest_wrapper_passes_every_matrix_scene(references, tmp_path):
    scenes = sorted({s for sc in CASES.values() for s in sc} | set(_new_scenes()))
    rc, fails = run_suite_with("none", scenes, tmp_path)
    assert rc == 0 and not fails, fails


def test_every_bug_still_plants():
    # A bug that no longer applies would make the mutant crash, which the suite reads as "caught".
    r = subprocess.run([sys.executable, str(MUTANT), "--check"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_mutant_list_covers_the_issue():
    sys.path.insert(0, str(MUTANT.parent))
    from mutant_tracer import MUTANTS

    assert set(CASES) <= set(MUTANTS)
    assert len([b for b in CASES if b not in ("rows_flipped", "ambient_missing", "depth_background")]) >= 12
