"""Stage 3, render ours: the tracer under test renders the scene with every AOV.

Our tracer, a planted-defect stand-in (``task.tracer``), or an external
tracer through the contract (``reports.pipeline.tracer_contract.run_tracer``). A crash or a
timeout of the tracer is raised (the scene becomes ERROR); a missing channel
is not -- each gate that needs it fails (or is NOT SUPPORTED when the
tracer's capabilities say it does not write it).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from raycheck.tracer import make_plan, render

from .tracer_contract import Capabilities, run_tracer

__all__ = ["OursOutput", "render_ours", "local_render"]


@dataclass
class OursOutput:
    """The tracer's frame (channel -> (rows, cols) array) and what the later stages need to know about it."""

    frame: dict
    seconds: float
    slack: np.ndarray | None = None  # (rows, cols) extra allowed position error, world units (float32 storage)
    allowance: str = ""
    stderr: str = ""
    argv: list = field(default_factory=list)
    problems: list = field(default_factory=list)  # the image's own defects (wrong size), one line each
    sandbox: str = ""  # the external tracer's sandbox mode (namespace, userns, none)


def render_ours(scene, path, task) -> OursOutput:
    """Render ``scene`` (loaded from ``path``) with the tracer the task names."""
    opts = task.options
    t0 = time.perf_counter()
    if task.tracer is not None:
        return OursOutput(task.tracer(scene), time.perf_counter() - t0)
    if not opts.tracer_cmd:
        return OursOutput(render(scene, aovs="all"), time.perf_counter() - t0)
    caps = task.caps if task.caps is not None else Capabilities()
    hidden = tuple(opts.tracer_hidden) + ((str(opts.report_dir),) if opts.report_dir else ())
    run = run_tracer(opts.tracer_cmd, path, scene, timeout=opts.timeout, workdir=None, caps=caps,
                     sandbox=opts.tracer_sandbox, readable=opts.tracer_readable, hidden=hidden)
    frame = {k: (np.asarray(v) if k == "id" else np.asarray(v, float)) for k, v in run.frame.items()}
    out = OursOutput(frame, run.seconds, stderr=run.stderr or "", argv=list(run.argv or []), sandbox=run.sandbox)
    nc, nr = scene.camera.resolution
    shapes = {k: np.shape(v) for k, v in frame.items()}
    bad = sorted(k for k, s in shapes.items() if s[:2] != (nr, nc))
    if bad:
        s = shapes[bad[0]]
        out.problems.append(f"the tracer's image is {s[1] if len(s) > 1 else '?'}x{s[0] if s else '?'} "
                            f"({', '.join(bad[:4])}), expected {nc}x{nr}")
    if all(f"P.{c}" in frame for c in "XYZ") and not bad:
        p = np.stack([frame[f"P.{c}"] for c in "XYZ"], -1)
        storage = getattr(run, "storage", None)  # the contract's reader says how P was stored
        if storage == "float32" or (storage is None and np.array_equal(p, p.astype(np.float32).astype(float))):
            # A float32 image (EXR) holds positions and depths only as exact as their storage.
            out.slack = 2.0 * np.sqrt(3.0) * np.spacing(np.abs(p).max(-1).astype(np.float32)).astype(float)
            if "Z" in frame:
                z = np.where(np.isfinite(frame["Z"]), frame["Z"], 0.0)
                out.slack = out.slack + np.spacing(np.abs(z).astype(np.float32)).astype(float)
            out.allowance = "float32 storage of P and Z (2*sqrt(3) ulp of |P| plus 1 ulp of Z per pixel)"
    return out


def local_render(scene, tracer=None) -> dict:
    """Our shading without reflection and refraction rays: what Mitsuba's direct render computes."""
    plan = make_plan(scene, aovs=())
    plan.reflection = False
    plan.refraction = False
    if tracer is not None and getattr(tracer, "local", None):
        return tracer.local(scene, plan)
    return render(scene, plan=plan)
