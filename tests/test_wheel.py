"""raycheck as a new user gets it: the built wheel, installed into a fresh virtual environment.

The wheel is built from a copy of the source tree with the installed setuptools
(no network), and must build without a warning. A fresh venv reuses this
environment's installed dependencies (a ``.pth`` file, as the worktree venvs
do: no download, no reinstall of Mitsuba) and gets the wheel with ``--no-deps``.
There, a throwaway project with its own ``reports/`` and ``tracer/`` packages
runs ``python -m pytest`` with ``raycheck_gate`` tests, ``python -m raycheck
--version``, the README quickstart's commands and docs/ci.md's commands.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import sysconfig
import textwrap
import time
import tomllib
import zipfile
from importlib.metadata import version
from pathlib import Path

import pytest
from conftest import require_reference
from test_package_docs import quickstart_blocks, raycheck_lines

pytestmark = pytest.mark.wheel

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_DIRS = {"raycheck": "raycheck", "tracer": "raycheck/tracer", "exporters": "raycheck/exporters",
                "reference": "raycheck/reference", "reports": "raycheck/reports"}
WARNING = re.compile(r"warning|deprecat|would be ignored", re.IGNORECASE)
VERSION = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]


def _env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONDONTWRITEBYTECODE", "VIRTUAL_ENV")}
    env.update(extra)
    return env


def _run(argv, *, cwd, env=None, timeout=300, shell=False):
    return subprocess.run(argv, cwd=cwd, env=env or _env(), capture_output=True, text=True, timeout=timeout,
                          shell=shell, executable="/bin/bash" if shell else None)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    """(path of the built wheel, the build's output)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    # A copy, so the build's scratch folders never land in the checkout (or race another run).
    shutil.copytree(ROOT, src, symlinks=True, ignore=shutil.ignore_patterns(
        ".git", ".venv", "out", "build", ".cache", "__pycache__", "*.egg-info", ".pytest_cache", ".hypothesis"))
    offline = int(version("setuptools").split(".")[0]) >= 77  # the build-system requirement
    argv = [sys.executable, "-m", "pip", "wheel", "-v", "--no-deps", "--disable-pip-version-check",
            "-w", str(tmp / "dist"), str(src)] + (["--no-build-isolation"] if offline else [])
    r = _run(argv, cwd=tmp)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    wheels = list((tmp / "dist").glob("raycheck-*.whl"))
    assert len(wheels) == 1
    return wheels[0], r.stdout + r.stderr


def test_wheel_builds_without_warnings(wheel):
    _, log = wheel
    noisy = [ln for ln in log.splitlines() if WARNING.search(ln)]
    assert not noisy, "the wheel build warns:\n" + "\n".join(noisy[:20])


def test_wheel_holds_every_module_and_data_file(wheel):
    path, _ = wheel
    with zipfile.ZipFile(path) as z:
        names = set(z.namelist())
        meta = z.read(f"raycheck-{VERSION}.dist-info/METADATA").decode()
        entry_points = z.read(f"raycheck-{VERSION}.dist-info/entry_points.txt").decode()
    expected = set()
    for folder, target in PACKAGE_DIRS.items():
        for f in (ROOT / folder).rglob("*"):
            if f.is_file() and "__pycache__" not in f.parts \
                    and f.suffix in (".py", ".yaml", ".ply", ".typed", ".css", ".js"):
                expected.add(f"{target}/{f.relative_to(ROOT / folder).as_posix()}")
    missing = sorted(expected - names)
    assert not missing, f"not in the wheel (declare the package or its data in pyproject.toml): {missing}"
    assert not [n for n in names if n.split("/")[0] in ("tracer", "reports", "reference", "exporters")]
    assert f"raycheck-{VERSION}.dist-info/licenses/LICENSE" in names
    assert "License-Expression: MIT" in meta
    # No home that does not exist: no project URL at all (there is no public home), and the
    # README, the long description, links inside the repository only (relative links).
    assert "Project-URL" not in meta and "github.com/raycheck" not in meta and "raw.githubusercontent" not in meta
    head, _, body = meta.partition("\n\n")
    assert "Description-Content-Type: text/markdown" in head
    assert body.strip() == (ROOT / "README.md").read_text().strip(), "the long description is not the README"
    assert "Classifier: Typing :: Typed" in meta
    assert re.search(r"Requires-Dist: mitsuba<3\.10,>=3\.9\.1|Requires-Dist: mitsuba>=3\.9\.1,<3\.10", meta)
    assert "raycheck = raycheck.reports.pytest_plugin" in entry_points


@pytest.fixture(scope="module")
def fresh(wheel, tmp_path_factory):
    """A fresh venv with the wheel installed: (its bin folder, seconds the install took)."""
    path, _ = wheel
    venv = tmp_path_factory.mktemp("fresh") / "venv"
    r = _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], cwd=venv.parent)
    assert r.returncode == 0, r.stderr
    py = venv / "bin" / "python"
    purelib = _run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                   cwd=venv.parent).stdout.strip()
    # This environment's installed dependencies, without raycheck's own source tree on the path.
    deps = [p for p in dict.fromkeys([sysconfig.get_paths()["purelib"], *sys.path])
            if p.endswith("-packages") and Path(p).is_dir() and not (Path(p) / "raycheck" / "__init__.py").exists()]
    Path(purelib, "zz_raycheck_test_deps.pth").write_text("\n".join(deps) + "\n")
    t0 = time.perf_counter()
    r = _run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index",
              "--disable-pip-version-check", "-q", str(path)], cwd=venv.parent)
    seconds = time.perf_counter() - t0
    assert r.returncode == 0, r.stdout + r.stderr
    return venv / "bin", seconds


USER_TESTS = '''\
import reports
import tracer


def test_own_packages_are_the_projects():
    assert reports.WHO == "the user's reports" and tracer.WHO == "the user's tracer"


def test_quickstart_scene(raycheck_gate):
    rec = raycheck_gate("scenes/quickstart.yaml")   # relative to this file
    assert rec["status"] == "pass"


def test_shipped_example(raycheck_gate):
    raycheck_gate(example="quickstart")
'''

MYTRACER = '''\
"""A stand-in for the user's tracer: reads {scene}, writes the EXR {out} (docs/tracer-contract.md)."""
import sys

from raycheck.tracer import load_scene, render
from raycheck.tracer.imageio import write_image

write_image(sys.argv[2], render(load_scene(sys.argv[1]), aovs="all"))
'''


@pytest.fixture(scope="module")
def project(fresh, tmp_path_factory):
    """A user's project outside the checkout, with its own top-level reports/ and tracer/ packages."""
    bin_dir, _ = fresh
    proj = tmp_path_factory.mktemp("user") / "myproject"
    for pkg in ("reports", "tracer"):
        (proj / pkg).mkdir(parents=True)
        (proj / pkg / "__init__.py").write_text(f'WHO = "the user\'s {pkg}"\n')
    (proj / "tests" / "scenes").mkdir(parents=True)
    (proj / "tests" / "test_scenes.py").write_text(USER_TESTS)
    (proj / "mytracer.py").write_text(MYTRACER)
    (proj / "pyproject.toml").write_text(textwrap.dedent("""\
        [project]
        name = "myproject"
        version = "0.0.1"

        [tool.pytest.ini_options]
        pythonpath = ["."]

        [tool.raycheck]
        tracer = "python mytracer.py {scene} {out}"
        """))
    env = _env(PATH=f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}")
    r = _run(["raycheck", "examples", "quickstart"], cwd=proj, env=env)
    assert r.returncode == 0, r.stderr
    (proj / "tests" / "scenes" / "quickstart.yaml").write_text(r.stdout)
    (proj / "scenes").mkdir()
    (proj / "scenes" / "quickstart.yaml").write_text(r.stdout)
    return proj, env


def test_installed_raycheck_is_the_wheel_and_prints_its_version(project, fresh):
    proj, env = project
    bin_dir, seconds = fresh
    r = _run(["python", "-m", "raycheck", "--version"], cwd=proj, env=env)
    assert r.returncode == 0 and r.stdout.strip() == f"raycheck {VERSION}", r.stdout + r.stderr
    r = _run(["python", "-c", "import raycheck, raycheck.tracer as t; print(raycheck.__file__); print(t.__file__)"],
             cwd=proj, env=env)
    files = r.stdout.split()
    assert len(files) == 2 and all(f.startswith(str(bin_dir.parent)) for f in files), r.stdout + r.stderr
    print(f"wheel installed in {seconds:.2f} s")


def test_users_pytest_runs_its_raycheck_gate_tests(project):
    proj, env = project
    r = _run(["python", "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rs"], cwd=proj, env=env, timeout=600)
    out = r.stdout + r.stderr
    assert "Error while loading plugin" not in out and "ModuleNotFoundError" not in out, out[-3000:]
    m = re.search(r"(\d+) passed", out)
    skipped = int((re.search(r"(\d+) skipped", out) or [0, 0])[1])
    assert r.returncode == 0 and m and int(m[1]) + skipped == 3, out[-3000:]
    if os.environ.get("RAYCHECK_STRICT") == "1":
        assert int(m[1]) == 3, out[-3000:]


def _run_lines(lines, *, cwd, env):
    for line in dict.fromkeys(lines):
        r = _run(line, cwd=cwd, env=env, shell=True, timeout=600)
        assert r.returncode == 0, f"{line}\n{(r.stdout + r.stderr)[-3000:]}"


def _quickstart_routes() -> dict:
    """The README quickstart's blocks by role: the system packages, the two install routes
    (a checkout with ``pip install .``, a wheel built from it) and the commands run anywhere."""
    roles = {}
    for block in quickstart_blocks((ROOT / "README.md").read_text()):
        if "apt-get" in block:
            roles["system"] = block
        elif "pip install ." in block:
            roles["checkout"] = block
        elif "pip wheel" in block:
            roles["wheel"] = block
        elif "raycheck --version" in block:
            roles["anywhere"] = block
    assert set(roles) == {"system", "checkout", "wheel", "anywhere"}, f"README quickstart blocks: {sorted(roles)}"
    return roles


def _cache_base() -> str:
    # The shared reference and kernel cache (tests/README: POV-Ray and Mitsuba answers are reused),
    # named explicitly because HOME is a scratch folder below.
    if os.environ.get("RAYCHECK_CACHE_DIR"):
        return os.environ["RAYCHECK_CACHE_DIR"]
    root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(root, "raycheck")


def _bash(block: str, *, cwd, env, timeout=1800):  # a cold kernel cache compiles (minutes under load)
    # A block as one script, as a user pastes it: `. .venv/bin/activate` lasts to its end.
    r = _run(["/bin/bash", "-euo", "pipefail", "-c", block], cwd=cwd, env=env, timeout=timeout)
    assert r.returncode == 0, f"{block}\n{(r.stdout + r.stderr)[-4000:]}"
    return r


@pytest.fixture(scope="module")
def checkout(tmp_path_factory):
    """A copy of the repository, as a user's checkout (no .venv, no build output), and a scratch HOME."""
    tmp = tmp_path_factory.mktemp("readme")
    src = tmp / "raycheck"
    shutil.copytree(ROOT, src, symlinks=True, ignore=shutil.ignore_patterns(
        ".git", ".venv", "out", "build", "dist", ".cache", "__pycache__", "*.egg-info", ".pytest_cache",
        ".hypothesis"))
    (tmp / "home").mkdir()
    return src, tmp / "home"


def _readme_env(home, bin_dir=None) -> dict:
    path = os.environ.get("PATH", "")
    # The fresh venvs use python3 from the PATH, as a user's shell would; not this test's venv.
    path = os.pathsep.join(p for p in path.split(os.pathsep) if not p.startswith(str(ROOT / ".venv")))
    if bin_dir is not None:
        path = f"{bin_dir}{os.pathsep}{path}"
    return _env(HOME=str(home), PATH=path, RAYCHECK_CACHE_DIR=_cache_base(), PIP_DISABLE_PIP_VERSION_CHECK="1")


def _run_anywhere(block, *, bin_dir, home, folder):
    folder.mkdir()
    _bash(block, cwd=folder, env=_readme_env(home, bin_dir))
    r = _run(["raycheck", "--version"], cwd=folder, env=_readme_env(home, bin_dir))
    assert r.stdout.strip() == f"raycheck {VERSION}", r.stdout + r.stderr
    for f in ("showcase.png", "quickstart.yaml", "out/report/index.html", "out/report/summary.md"):
        assert (folder / f).is_file() and (folder / f).stat().st_size > 0, f


def test_readme_system_packages_are_the_references():
    # The apt-get line is not run here (it needs root): what it installs must be what raycheck runs.
    system = _quickstart_routes()["system"]
    assert "povray" in system and "libllvm19" in system
    require_reference("povray")
    require_reference("mitsuba")


def test_readme_quickstart_from_a_checkout(checkout):
    """The checkout route verbatim (a fresh venv, ``pip install .`` resolving every dependency from
    the package index pip is configured with), then the commands in an empty folder."""
    require_reference("povray")
    require_reference("mitsuba")
    routes = _quickstart_routes()
    src, home = checkout
    _bash(routes["checkout"], cwd=src, env=_readme_env(home))
    bin_dir = src / ".venv" / "bin"
    r = _run([str(bin_dir / "python"), "-c", "import raycheck; print(raycheck.__file__)"], cwd=home,
             env=_readme_env(home))
    assert str(src / ".venv") in r.stdout, r.stdout + r.stderr  # installed, not run from the source tree
    _run_anywhere(routes["anywhere"], bin_dir=bin_dir, home=home, folder=home / "empty-checkout")


def test_readme_quickstart_from_a_wheel(checkout):
    """The wheel route verbatim: the wheel built in the checkout, installed into a fresh venv, then
    the commands in an empty folder."""
    require_reference("povray")
    require_reference("mitsuba")
    routes = _quickstart_routes()
    src, home = checkout
    _bash(routes["wheel"], cwd=src, env=_readme_env(home))
    wheels = list((src / "dist").glob("raycheck-*.whl"))
    assert [w.name for w in wheels] == [f"raycheck-{VERSION}-py3-none-any.whl"]
    envs = [p for p in home.iterdir() if (p / "bin" / "raycheck").is_file()]
    assert len(envs) == 1, f"the wheel block made no venv with raycheck in {home}"
    _run_anywhere(routes["anywhere"], bin_dir=envs[0] / "bin", home=home, folder=home / "empty-wheel")


def test_ci_page_commands_work_in_the_project(project):
    require_reference("povray")
    require_reference("mitsuba")
    proj, env = project
    ci = (ROOT / "docs" / "ci.md").read_text()
    lines = raycheck_lines(ci) + [ln.strip() for ln in ci.splitlines() if ln.strip().startswith("python -m pytest")]
    assert any(" suite " in ln for ln in lines) and any("pytest" in ln for ln in lines)
    _run_lines(lines, cwd=proj, env=env)
    for f in ("out/report/index.html", "out/report/summary.md", "out/junit.xml"):
        assert (proj / f).is_file() and (proj / f).stat().st_size > 0, f
