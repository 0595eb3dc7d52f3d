"""``raycheck warm``: it fills an empty kernel cache, says so before it starts, and what it leaves
is enough: after it, the renders the default suite makes (with every AOV, local shading,
error-against-time samples) compile nothing -- numba's own cache counters say so -- and that
holds for another install of the same source at another path too (a wheel in a fresh venv, a CI
runner's environment): the kernels are filed by module, not by install path (tracer/_jit.py).

One cold compile of every float64 kernel (about 25-45 s on 2 cores, minutes under load): slow. The
render that must compile is only watched until it has said so, then killed: no second compile.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]

AFTER_WARM = textwrap.dedent('''\
    import json, sys
    from pathlib import Path
    from raycheck.tracer import load_scene, make_plan, render
    from raycheck.tracer.warm import kernel_cache_counts

    scenes = sorted(Path(sys.argv[1]).glob("*.yaml"))
    for path in scenes:
        scene = load_scene(path)
        # Small images: which kernels run depends on the scene and the settings, not the size.
        scene = scene.with_camera(resolution=(24, 18))
        render(scene, aovs="all", backend="numba", threads=1)
        plan = make_plan(scene, aovs=())
        plan.reflection = plan.refraction = False
        render(scene, plan=plan, backend="numba", threads=1)
        render(scene, samples=4, backend="numba", threads=1)
    hits, misses = kernel_cache_counts()
    print(json.dumps({"scenes": len(scenes), "loaded": hits, "compiled": misses}))
''')


def _env(cache) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "RAYCHECK_BACKEND")}
    env["RAYCHECK_CACHE_DIR"] = str(cache)
    return env


def _raycheck(*args, env, timeout=1200):
    return subprocess.run([sys.executable, "-m", "raycheck", *args], env=env, capture_output=True, text=True,
                          timeout=timeout)


def test_warm_fills_an_empty_cache_and_the_suite_then_compiles_nothing(tmp_path):
    env = _env(tmp_path / "cache")
    r = _raycheck("warm", "--json", str(tmp_path / "w1.json"), env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    first = json.loads((tmp_path / "w1.json").read_text())
    # It says where and how long before it starts, and what it did after.
    lines = r.stderr.splitlines()
    assert "compiling" in lines[0] and str(tmp_path / "cache") in lines[0] and " s " in lines[0], lines[0]
    assert first["compiled"] > 10 and first["loaded"] == 0, first
    assert first["cache_dir"].startswith(str(tmp_path / "cache" / "numba"))
    assert f"{first['compiled']} kernel signatures compiled" in lines[-1]

    # A second warm finds them all.
    r = _raycheck("warm", "--json", str(tmp_path / "w2.json"), env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    second = json.loads((tmp_path / "w2.json").read_text())
    assert second["compiled"] == 0 and second["loaded"] > 0, second

    # The suite's renders, every default scene, from a copy of the package at another path (as a
    # wheel installed elsewhere would be): nothing left to compile.
    site = _copy_of_the_package(tmp_path / "elsewhere")
    script = tmp_path / "after_warm.py"
    script.write_text("import raycheck, sys; print(raycheck.__file__, file=sys.stderr)\n" + AFTER_WARM)
    r = subprocess.run([sys.executable, str(script), str(ROOT / "reports" / "suites" / "default")],
                       env=dict(env, PYTHONPATH=str(site)), capture_output=True, text=True, timeout=1200,
                       cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stderr.splitlines()[0] == str(site / "raycheck" / "__init__.py"), r.stderr[-2000:]
    after = json.loads(r.stdout.strip().splitlines()[-1])
    assert after["scenes"] >= 30 and after["loaded"] > 0, after
    assert after["compiled"] == 0, f"the suite's renders compiled {after['compiled']} signatures warm missed"
    # ...and they do not announce a compile.
    assert "compiling the numba kernels" not in r.stderr


def _copy_of_the_package(site: Path) -> Path:
    """The installed package's layout (raycheck/, raycheck/tracer/, ...) copied under ``site``."""
    import raycheck

    shutil.copytree(Path(raycheck.__file__).parent, site / "raycheck",
                    ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("tracer", "exporters", "reference", "reports"):
        shutil.copytree(ROOT / name, site / "raycheck" / name, ignore=shutil.ignore_patterns("__pycache__"))
    return site


def test_a_render_that_must_compile_says_so_with_an_estimate(tmp_path):
    # Without warm: the first numba render announces the compile (and its time) before it starts.
    # Only that line is waited for; the compile itself is the first test's.
    env = _env(tmp_path / "cache")
    scene = ROOT / "reports" / "suites" / "default" / "02_sphere.yaml"
    p = subprocess.Popen([sys.executable, "-m", "raycheck", "render", str(scene), "-o", str(tmp_path / "s.png"),
                          "--backend", "numba"], env=env, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL,
                         text=True, start_new_session=True)
    try:
        first = p.stderr.readline()
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(timeout=60)
    assert "compiling the numba kernels once" in first and "raycheck warm" in first and " s " in first, first
    assert str(tmp_path / "cache" / "numba") in first, first
