"""The supported dependency ranges (pyproject.toml) against the exact tested set (requirements.lock).

Every range must admit the locked version (so `pip install -r requirements.lock`
and `pip install raycheck` agree), Mitsuba and Dr.Jit must be ranges rather than
exact pins (users with their own Mitsuba must not clash), and the environment
the tests run in must hold the locked versions of them (we test what we lock).
"""

from __future__ import annotations

import re
import tomllib
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]


def _locked() -> dict[str, str]:
    text = (ROOT / "requirements.lock").read_text()
    return {canonicalize_name(m[1]): m[2] for m in re.finditer(r"^([A-Za-z0-9_.\-]+)==([^\s\\;]+)", text, re.M)}


def _requirements() -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = list(project["dependencies"])
    for extra in project.get("optional-dependencies", {}).values():
        reqs += extra
    return [Requirement(r) for r in reqs]


def test_every_range_admits_the_locked_version():
    locked = _locked()
    for req in _requirements():
        name = canonicalize_name(req.name)
        assert name in locked, f"{req.name} is a dependency but not in requirements.lock"
        assert req.specifier.contains(locked[name], prereleases=True), \
            f"{req}: the locked {name}=={locked[name]} is outside the range"


def test_mitsuba_and_drjit_are_compatible_ranges_not_pins():
    reqs = {canonicalize_name(r.name): r for r in _requirements()}
    for name in ("mitsuba", "drjit"):
        ops = {s.operator for s in reqs[name].specifier}
        assert "==" not in ops and ">=" in ops and "<" in ops, f"{reqs[name]}: expected a >=X,<Y range"


def test_the_tests_run_with_the_locked_renderer_versions():
    locked = _locked()
    for name in ("mitsuba", "drjit", "numpy", "numba"):
        try:
            installed = version(name)
        except PackageNotFoundError:  # pragma: no cover - the lock installs them
            raise AssertionError(f"{name} is not installed; install requirements.lock") from None
        assert installed == locked[name], f"{name} {installed} installed, {locked[name]} locked"
