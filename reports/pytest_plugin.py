"""A pytest plugin: gate your own scenes with raycheck.

Installed raycheck registers this plugin (entry point ``pytest11``), so any
pytest suite can use the ``raycheck_gate`` fixture::

    def test_my_scene(raycheck_gate):
        raycheck_gate("scenes/my_scene.yaml")                     # our tracer
        raycheck_gate("scenes/my_scene.yaml", tracer="./mytracer {scene} {out}")

The fixture runs the scene through the tracer, the references it needs and
every gate, and fails the test with the failing gates' values and thresholds.
A reference that is missing skips the test with the reason -- unless
``--raycheck-strict`` is given or ``RAYCHECK_STRICT=1`` is set, when it fails.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest


def pytest_addoption(parser):
    group = parser.getgroup("raycheck")
    group.addoption("--raycheck-strict", action="store_true", default=False,
                    help="a reference a gate needs but that is missing fails the test (default: skip)")
    group.addoption("--raycheck-report", default=None, help="write images of gated scenes under this folder")


def _strict(config) -> bool:
    return bool(config.getoption("--raycheck-strict")) or os.environ.get("RAYCHECK_STRICT") == "1"


def format_failures(rec: dict) -> str:
    lines = [f"{rec['name']}: {rec['status']}" + (f" (outlier: {rec['outlier']})" if rec.get("outlier") else "")]
    for g in rec["gates"]:
        if g["status"] == "fail":
            val = "" if g.get("value") is None else f" value {g['value']:.4g} > threshold {g['threshold']:.4g}"
            lines.append(f"  {g['name']}[{g['reference']}]:{val} {g.get('metric', '')} {g.get('why', '')}".rstrip())
    return "\n".join(lines)


def check_scene(path, *, strict: bool = False, tracer=None, tracer_cmd: str | None = None,
                report_dir: str | None = None) -> dict:
    """Run one scene through every gate; raise AssertionError or skip, return the record."""
    from raycheck.reports.suite import SuiteOptions, run_scene

    options = SuiteOptions(strict=strict, tracer_cmd=tracer_cmd, error_vs_time=False,
                           report_dir=Path(report_dir) if report_dir else None)
    rec = run_scene(Path(path), options, tracer=tracer)
    failed = [g for g in rec["gates"] if g["status"] == "fail"]
    if failed:
        raise AssertionError(format_failures(rec))
    missing = sorted({g["reference"] for g in rec["gates"] if g["status"] in ("skip", "incomplete")
                      and "is missing" in g["why"]})
    if missing:
        why = "; ".join(rec["references"][r]["reason"] for r in missing)
        if strict:
            raise AssertionError(f"{rec['name']}: references missing in strict mode: {why}")
        pytest.skip(f"{rec['name']}: {why}")
    return rec


@pytest.fixture
def raycheck_gate(request):
    """``raycheck_gate(scene_path, *, tracer=None)``: run every gate on a scene; fail on any failure."""
    strict = _strict(request.config)
    report = request.config.getoption("--raycheck-report")

    def gate(path, *, tracer: str | None = None):
        return check_scene(path, strict=strict, tracer_cmd=tracer, report_dir=report)

    return gate
