"""The external-tracer contract as the pipeline uses it.

The interface (Capabilities, load_capabilities, query_capabilities,
unsupported, run_tracer) belongs to reports.contract; until that module is
present this file provides the same names with today's behaviour (EXR out,
``{scene}``/``{out}`` substitution), so the pipeline is written against the
interface either way.
"""

from __future__ import annotations

import json
import shlex
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from raycheck.tracer.errors import ReferenceFailed, SceneError, UsageError

__all__ = ["Capabilities", "TracerRun", "load_capabilities", "query_capabilities", "unsupported", "run_tracer",
           "TracerFailed", "FROM_CONTRACT"]

try:  # the contract helper's module, when merged
    from raycheck.reports.contract import (Capabilities, TracerRun, load_capabilities,  # noqa: F401
                                           query_capabilities, run_tracer, unsupported)
    FROM_CONTRACT = True
except ImportError:
    FROM_CONTRACT = False

try:
    from raycheck.tracer.errors import TracerFailed  # noqa: F401
except ImportError:
    TracerFailed = ReferenceFailed

if not FROM_CONTRACT:
    ALL_SHAPES = frozenset(("sphere", "cube", "tapered_cylinder", "torus", "plane", "mesh", "union",
                            "intersection", "difference"))
    ALL_FEATURES = frozenset(("shadows", "filtered_shadows", "reflection", "refraction", "falloff"))
    ALL_AOVS = frozenset(("R", "G", "B", "Z", "P", "N", "id", "lit"))

    @dataclass(frozen=True)
    class Capabilities:
        """What an external tracer declares it supports; missing keys mean everything (precision: float64)."""

        precision: str = "float64"
        shapes: frozenset = ALL_SHAPES
        features: frozenset = ALL_FEATURES
        aovs: frozenset = ALL_AOVS
        declared: bool = False
        name: str = ""

    def _caps(obj, where) -> Capabilities:
        if not isinstance(obj, dict):
            raise SceneError(where, "", "a JSON object with precision, shapes, features and aovs")
        prec = obj.get("precision", "float64")
        if prec not in ("float64", "float32"):
            raise SceneError(where, "precision", f"float64 or float32, got {prec!r}")
        return Capabilities(precision=prec, shapes=frozenset(obj.get("shapes", ALL_SHAPES)),
                            features=frozenset(obj.get("features", ALL_FEATURES)),
                            aovs=frozenset(obj.get("aovs", ALL_AOVS)), declared=True, name=str(obj.get("name", "")))

    def load_capabilities(path) -> Capabilities:
        p = Path(path)
        try:
            text = p.read_text()
        except OSError as e:
            raise UsageError(f"--capabilities {p}: cannot read it ({e.strerror})") from None
        try:
            obj = json.loads(text)
        except ValueError:
            import yaml

            try:
                obj = yaml.safe_load(text)
            except yaml.YAMLError as e:
                raise SceneError(str(p), "", f"JSON or YAML capabilities ({type(e).__name__})") from None
        return _caps(obj, str(p))

    def query_capabilities(cmd: str, *, timeout: float) -> Capabilities:
        argv = shlex.split(cmd)
        exe = []
        for a in argv:  # the program and its fixed arguments, up to the first placeholder
            if "{" in a:
                break
            exe.append(a)
        try:
            proc = subprocess.run(exe + ["--capabilities"], capture_output=True, text=True, timeout=timeout)
        except (OSError, subprocess.TimeoutExpired) as e:
            raise UsageError(f"--capabilities auto: cannot ask {exe[0]!r} ({type(e).__name__})") from None
        try:
            obj = json.loads(proc.stdout)
        except ValueError:
            raise UsageError(f"--capabilities auto: {' '.join(exe)} --capabilities printed no JSON object "
                             f"(exit {proc.returncode})") from None
        return _caps(obj, f"{' '.join(exe)} --capabilities")

    def unsupported(scene, caps: Capabilities) -> list[str]:
        out = []
        shapes = set()
        for ob in scene.objects:
            stack = [ob]
            while stack:
                n = stack.pop()
                shapes.add(n.shape)
                stack += list(getattr(n, "children", None) or [])
        for s in sorted(shapes - set(caps.shapes)):
            out.append(f"shape {s}")
        mats = [l.material for l in scene.leaves() if l.material is not None]
        need = {"shadows": bool(scene.lights), "reflection": any(m.reflect > 0 for m in mats),
                "refraction": any(m.transmit > 0 for m in mats),
                "filtered_shadows": bool(scene.render.transparent_shadows) and any(m.transmit > 0 for m in mats),
                "falloff": any(l.falloff != "none" for l in scene.lights)}
        out += [f"feature {f}" for f, n in need.items() if n and f not in caps.features]
        return out

    @dataclass
    class TracerRun:
        frame: dict
        stderr: str
        seconds: float
        argv: list = field(default_factory=list)

    def run_tracer(cmd: str, scene_path, scene, *, timeout: float, workdir=None, caps=None) -> TracerRun:
        from raycheck.tracer.imageio import read_exr

        if "{out}" not in cmd or ("{scene}" not in cmd and "{scene_json}" not in cmd):
            raise UsageError("--tracer must contain {scene} and {out}, e.g. 'mytracer {scene} -o {out}'")
        with tempfile.TemporaryDirectory(prefix="raycheck-tracer-", dir=workdir) as tmp:
            out = Path(tmp) / "out.exr"
            argv = [a.replace("{scene}", str(scene_path)).replace("{out}", str(out)) for a in shlex.split(cmd)]
            t0 = time.perf_counter()
            try:
                proc = subprocess.run(argv, capture_output=True, text=True, timeout=timeout)
            except FileNotFoundError:
                raise UsageError(f"--tracer: cannot run {argv[0]!r}") from None
            except subprocess.TimeoutExpired:
                raise TracerFailed(f"{scene_path}: the tracer command ran past {timeout:.0f} s") from None
            secs = time.perf_counter() - t0
            if proc.returncode != 0 or not out.exists():
                tail = " ".join((proc.stderr or "").strip().splitlines()[-1:])
                raise TracerFailed(f"{scene_path}: the tracer command failed (exit {proc.returncode}) {tail}")
            frame = read_exr(out)
        return TracerRun({k: np.asarray(v, float) if k != "id" else v for k, v in frame.items()},
                         proc.stderr or "", secs, argv)
