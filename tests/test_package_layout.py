"""pyproject.toml's package list against the source folders, without building a wheel.

setuptools is told every package by name (a package-dir mapping: ``tracer/`` is
``raycheck.tracer``), so a new subpackage that is not added to the list is
silently left out of the wheel and only fails for users. This test reads the
folders: each one holding a ``__init__.py`` or a data file is a package the list
must name, and each data file must match a package-data pattern.
tests/test_wheel.py checks the built wheel itself (slower).
"""

from __future__ import annotations

import fnmatch
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONFIG = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def _source_packages() -> dict[str, list[Path]]:
    """Dotted package name -> the non-Python files in that folder, for every folder that ships."""
    out: dict[str, list[Path]] = {}
    for name, folder in CONFIG["package-dir"].items():
        for d in [ROOT / folder, *sorted(p for p in (ROOT / folder).rglob("*") if p.is_dir())]:
            if "__pycache__" in d.parts or d.name.startswith("."):
                continue
            files = [f for f in d.iterdir() if f.is_file() and f.suffix not in (".pyc",)]
            data = [f for f in files if f.suffix != ".py"]
            if (d / "__init__.py").exists() or data:
                rel = d.relative_to(ROOT / folder).parts
                out[".".join((name, *rel))] = data
    return out


def test_every_source_folder_is_a_declared_package():
    missing = sorted(set(_source_packages()) - set(CONFIG["packages"]))
    assert not missing, f"add to [tool.setuptools] packages in pyproject.toml: {missing}"


def _folder(package: str) -> Path:
    top = max((n for n in CONFIG["package-dir"] if package == n or package.startswith(n + ".")), key=len)
    return ROOT / CONFIG["package-dir"][top] / Path(*package[len(top):].split(".")[1:])


def test_declared_packages_exist():
    gone = sorted(p for p in CONFIG["packages"] if not _folder(p).is_dir())
    assert not gone, f"[tool.setuptools] packages names folders that are not there: {gone}"


def test_every_data_file_matches_package_data():
    patterns = CONFIG.get("package-data", {})
    unmatched = [f"{pkg}: {f.name}" for pkg, data in _source_packages().items() for f in data
                 if not any(fnmatch.fnmatch(f.name, pat) for pat in patterns.get(pkg, []))]
    assert not unmatched, f"add to [tool.setuptools.package-data] in pyproject.toml: {unmatched}"
