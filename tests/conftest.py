"""Shared fixtures: small scene builders and a seeded RNG."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from raycheck.tracer import scene_from_dict


def require_reference(name: str):
    """The runner module of a reference ('povray' or 'mitsuba'), or skip with the reason.

    Under RAYCHECK_STRICT=1 (CI) a missing reference fails the test instead.
    """
    import importlib

    mod = importlib.import_module(f"raycheck.reference.{name}")
    ok, why = mod.available()
    if not ok:
        missing(f"{name}: {why}")
    return mod


def missing(what: str):
    """Skip because a part the project installs (scripts/install-system-deps) is absent; under
    RAYCHECK_STRICT=1 (CI) fail instead."""
    import os

    if os.environ.get("RAYCHECK_STRICT") == "1":
        pytest.fail(f"required (RAYCHECK_STRICT=1): {what}")
    pytest.skip(what)


def scene_doc(objects, *, lights=None, materials=None, camera=None, render=None):
    """A scene document with sensible defaults (a camera on +z looking at the origin)."""
    doc = {
        "camera": camera or {"eye": [0, 0, 5], "look_at": [0, 0, 0], "half_width": 0.5, "half_height": 0.5,
                             "resolution": [32, 32]},
        "lights": lights if lights is not None else [{"position": [4, 6, 8]}],
        "materials": materials or {"m": {"color": [0.8, 0.6, 0.4], "ambient": 0.1, "diffuse": 0.7,
                                         "specular": 0.3, "shininess": 20}},
        "objects": objects,
    }
    if render:
        doc["render"] = render
    return doc


def make_scene(objects, **kw):
    return scene_from_dict(copy.deepcopy(scene_doc(objects, **kw)))


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)


@pytest.fixture(scope="session")
def povray():
    """POV-Ray 3.7, or a skip (a failure under RAYCHECK_STRICT=1)."""
    return require_reference("povray")


@pytest.fixture
def private_cache(tmp_path, monkeypatch):
    """A reference cache of the test's own, so the real renderer runs."""
    monkeypatch.setenv("RAYCHECK_CACHE_DIR", str(tmp_path / "cache"))


def pov_camera(**kw) -> dict:
    """The POV-Ray tests' camera: off-axis eye, rolled up vector, non-square window."""
    c = {"eye": [0.4, 1.5, 6.0], "look_at": [0.0, 0.2, 0.0], "up": [0.15, 1.0, 0.0], "distance": 1.3,
         "half_width": 0.55, "half_height": 0.4, "resolution": [48, 36]}
    c.update(kw)
    return c


# The longest test files first. `make test` runs pytest with xdist workers, --dist loadfile and
# --no-loadscope-reorder: a file is one unit of work, handed out in collection order, so a long file
# collected last would run alone at the end while the other worker idles. Measured with
# `--durations` (CONTRIBUTING.md).
# xdist starts each worker with two files (the first worker the 1st and 3rd, the second the 2nd and 4th).
LONGEST_FIRST = ("test_wheel.py", "test_mutation_sample.py", "test_mutations.py", "test_warm.py",
                 "test_suite_files.py", "test_fuzz_suite_files.py", "test_dask.py", "test_executors.py")


def pytest_collection_modifyitems(session, config, items):
    from pathlib import Path

    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(Path(str(item.fspath)).name, len(rank)))  # stable for the rest
