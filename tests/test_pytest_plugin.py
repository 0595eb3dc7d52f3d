"""The ``raycheck_gate`` fixture as a user meets it: through pytester, in a throwaway project.

Each test writes a small test file and scene, runs pytest on it, and reads
the outcome: relative scene paths resolve against the test file (from any
working folder), failures name the gate, its value and threshold and the
report images, the plugin's frames are hidden, the report is keyed by test id
with an index page, and strictness follows --raycheck-strict > RAYCHECK_STRICT
> [tool.raycheck] strict.
"""

from __future__ import annotations

import textwrap

import pytest
from conftest import require_reference

pytest_plugins = ["pytester"]

SCENE = """\
suite: {description: "plugin test: one sphere", references: [povray]}
camera: {eye: [0, 1.5, 5], look_at: [0, 0, 0], fov: 40, resolution: [32, 24]}
lights:
  - {position: [4, 7, 5]}
materials:
  red: {color: [0.9, 0.2, 0.15], ambient: 0.1, diffuse: 0.7}
objects:
  - {name: ball, shape: sphere, transform: [{scale: 0.8}, {translate: [0.1, 0, 0]}], material: red}
"""

# A "user's tracer" with a planted defect: raycheck's tracer on the scene with the ball moved by 0.3.
BROKEN_TRACER = """\
import sys
from raycheck.tracer import load_scene, render, scene_from_dict
from raycheck.tracer.imageio import write_image
import yaml
doc = yaml.safe_load(open(sys.argv[1]))
doc["objects"][0]["transform"][1]["translate"][0] += 0.3
write_image(sys.argv[2], render(scene_from_dict(doc), aovs="all"))
"""


def _project(pytester, test_body: str):
    (pytester.path / "proj" / "tests" / "scenes").mkdir(parents=True)
    (pytester.path / "proj" / "tests" / "scenes" / "ball.yaml").write_text(SCENE)
    (pytester.path / "proj" / "tests" / "broken_tracer.py").write_text(BROKEN_TRACER)
    (pytester.path / "proj" / "tests" / "test_user.py").write_text(textwrap.dedent(test_body))


@pytest.fixture
def no_strict(monkeypatch):
    monkeypatch.delenv("RAYCHECK_STRICT", raising=False)


def test_relative_path_resolves_against_the_test_file(pytester, no_strict):
    require_reference("povray")
    _project(pytester, """
        def test_ball(raycheck_gate):
            rec = raycheck_gate("scenes/ball.yaml")
            assert rec["status"] == "pass"
            assert any(g["status"] == "pass" for g in rec["gates"])

        def test_missing(raycheck_gate):
            raycheck_gate("scenes/nope.yaml")
        """)
    # pytest runs from two folders above the test file: the path must still resolve.
    result = pytester.runpytest_subprocess("proj/tests", "-q", "-p", "no:cacheprovider")
    result.assert_outcomes(passed=1, failed=1)
    result.stdout.fnmatch_lines(["*no such scene file*proj/tests/scenes/nope.yaml*relative to the test file*"])


def test_failure_names_gate_threshold_and_images_and_hides_plugin_frames(pytester, no_strict):
    require_reference("povray")
    _project(pytester, """
        import sys
        from pathlib import Path
        TRACER = f"{sys.executable} {Path(__file__).parent / 'broken_tracer.py'} {{scene}} {{out}}"

        def test_moved(raycheck_gate):
            raycheck_gate("scenes/ball.yaml", tracer=TRACER)

        def test_ours(raycheck_gate):
            raycheck_gate("scenes/ball.yaml")
        """)
    report = pytester.path / "rep"
    result = pytester.runpytest_subprocess("proj/tests", "-q", "-p", "no:cacheprovider", "--tb=long",
                                f"--raycheck-report={report}")
    result.assert_outcomes(passed=1, failed=1)
    out = result.stdout.str()
    # The message: the failed gate with its value and threshold, then the image paths, which exist.
    result.stdout.fnmatch_lines(["*ball: fail*", "*hits[[]povray[]]: value * > threshold *", "*images:*"])
    images = [ln.split()[-1] for ln in out.splitlines() if ln.rstrip().endswith(".png")]
    assert images and all(p.startswith(str(report)) for p in images)
    assert all((pytester.path / p).exists() for p in images)
    # The traceback shows the user's line, not the plugin's internals.
    assert "pytest_plugin.py" not in out
    assert 'raycheck_gate("scenes/ball.yaml", tracer=TRACER)' in out
    # Keyed by test id: one folder per test on the same scene, and an index page naming both.
    dirs = sorted(p.name for p in report.iterdir() if p.is_dir())
    assert dirs == ["proj_tests_test_user.py_test_moved", "proj_tests_test_user.py_test_ours"]
    for d in dirs:
        assert list((report / d).rglob("ours.png")), d
    index = (report / "index.html").read_text()
    assert "proj/tests/test_user.py::test_moved" in index and "proj/tests/test_user.py::test_ours" in index
    assert index.index("test_moved") < index.index("test_ours")  # failures first
    assert f"{dirs[0]}/img/ball/ours.png" in index


@pytest.mark.parametrize("config_strict, env, flag, expect", [
    ("true", None, False, "failed"),         # [tool.raycheck] strict = true
    ("true", "0", False, "skipped"),         # the environment overrides the config
])
def test_strictness_precedence_on_a_shipped_example(pytester, monkeypatch, config_strict, env, flag, expect):
    """Both references made unavailable: the shipped example is found and gated, and strictness decides."""
    pytester.makepyfile(test_ex="""
        def test_example(raycheck_gate):
            raycheck_gate(example="quickstart")
        """)
    (pytester.path / "pyproject.toml").write_text(f"[tool.raycheck]\nstrict = {config_strict}\n")
    monkeypatch.setenv("RAYCHECK_POVRAY", str(pytester.path / "no-povray-here"))
    monkeypatch.setenv("RAYCHECK_MITSUBA_VARIANT", "no_such_variant")
    if env is None:
        monkeypatch.delenv("RAYCHECK_STRICT", raising=False)
    else:
        monkeypatch.setenv("RAYCHECK_STRICT", env)
    args = ["-q", "-p", "no:cacheprovider", "-rs"] + (["--raycheck-strict"] if flag else [])
    result = pytester.runpytest_subprocess(*args)
    result.assert_outcomes(**{expect: 1})
    result.stdout.fnmatch_lines(["*quickstart*POV-Ray is not installed*"])
