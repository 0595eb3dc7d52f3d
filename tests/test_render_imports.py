"""``raycheck render`` imports only what a render needs: no Mitsuba or Dr.Jit, no Dask, and none
of the report, reference or exporter code (each costs a CLI call time, drjit its own LLVM).
Checked in a fresh process through ``sys.modules`` after a whole render, on both backends."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = """
import json, sys
from raycheck.cli import main
rc = main(sys.argv[1:])
print(json.dumps({"rc": rc, "modules": sorted(sys.modules)}))
"""

FORBIDDEN = ("mitsuba", "drjit", "distributed", "dask", "raycheck.reports", "raycheck.reference",
             "raycheck.exporters", "manifold3d", "flip_evaluator", "colour")


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_render_imports_no_reference_report_or_dask_code(tmp_path, backend):
    scene = ROOT / "reports" / "suites" / "default" / "19_csg_drilled_cube.yaml"
    out = tmp_path / "r.exr"
    r = subprocess.run([sys.executable, "-c", SCRIPT, "render", str(scene), "-o", str(out), "-q",
                        "--backend", backend], capture_output=True, text=True, timeout=600,
                       env={**os.environ, "RAYCHECK_DEBUG": "1"})
    assert r.returncode == 0, r.stderr[-3000:]
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got["rc"] == 0 and out.exists()
    modules = got["modules"]
    assert "raycheck.tracer.render" in modules  # the check sees the render's own imports
    assert ("raycheck.tracer.kernels.trace" in modules) == (backend == "numba")
    bad = sorted(m for m in modules if any(m == f or m.startswith(f + ".") for f in FORBIDDEN))
    assert not bad, f"raycheck render --backend {backend} imported {bad[:12]}"


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_stats_report_the_kernel_load_apart_from_the_render(tmp_path, backend):
    # A fresh process loads the compiled kernels on their first call: --stats reports that as
    # kernel_load_seconds, before the render clock starts (benchmarks/vs_povray.py --wall has the
    # figures); the numpy backend loads none.
    scene = ROOT / "reports" / "suites" / "default" / "09_shadow.yaml"
    st = tmp_path / "st.json"
    r = subprocess.run([sys.executable, "-m", "raycheck", "render", str(scene), "-o", str(tmp_path / "r.png"),
                        "--stats", str(st), "--backend", backend], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    d = json.loads(st.read_text())
    assert d["backend"] == backend and d["seconds"] > 0
    if backend == "numba":
        assert d["kernel_load_seconds"] > 0 and "kernels loaded in" in r.stderr, r.stderr
    else:
        assert d["kernel_load_seconds"] == 0 and "kernels loaded" not in r.stderr, r.stderr
