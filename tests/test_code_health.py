"""The import contracts of pyproject.toml ([tool.importlinter]) hold, and fail when broken.

lint-imports runs on a non-editable install (scripts/lint-imports): the repository maps its folders
into ``raycheck`` through package-dir, which grimp cannot follow. Each planted import below is one
a reviewer should never see merge; the contract named must report it.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import missing

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "lint-imports"


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    if shutil.which("lint-imports", path=str(Path(sys.executable).parent)) is None:
        missing("import-linter (in requirements.lock: make setup)")
    site = tmp_path_factory.mktemp("site")
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--no-compile",
                    "--target", str(site), str(ROOT)], check=True, capture_output=True, timeout=600)
    return site


def _lint(tree: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, TREE=str(tree), PYTHON=sys.executable)
    return subprocess.run([str(SCRIPT)], env=env, capture_output=True, text=True, timeout=300)


def _planted(installed: Path, tmp_path: Path, module: str, line: str) -> Path:
    tree = tmp_path / "site"
    shutil.copytree(installed / "raycheck", tree / "raycheck")
    path = tree / "raycheck" / module  # installed paths: raycheck/tracer/..., raycheck/cli.py
    path.write_text(path.read_text() + f"\n{line}\n")
    return tree


def test_contracts_hold(installed):
    r = _lint(installed)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "4 kept, 0 broken" in r.stdout


@pytest.mark.parametrize("module, line, contract", [
    # A lower layer importing a higher one: the tracer reaching up into the reports.
    ("tracer/offsets.py", "import raycheck.reports.suite", "Packages: cli > reports"),
    # Inside reports: a gate importing the pipeline that runs it.
    ("reports/gates/csg.py", "import raycheck.reports.pipeline.plan", "Inside reports"),
    # The CLI reaching past the entry modules into the gates.
    ("cli.py", "import raycheck.reports.gates.base", "The CLI uses the reports' entry modules"),
    # A circle inside one layer: spec is imported by shading, and would import it back.
    ("tracer/spec.py", "import raycheck.tracer.shading", "No import circles"),
])
def test_planted_import_breaks_its_contract(installed, tmp_path, module, line, contract):
    r = _lint(_planted(installed, tmp_path, module, line))
    assert r.returncode != 0, r.stdout
    broken = r.stdout.split("Broken contracts", 1)[-1]
    assert contract in broken, r.stdout
