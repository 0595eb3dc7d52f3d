"""After the likely causes: the shading convention behind a failed shading gate, for every output.

:func:`add_shading_convention` runs :func:`raycheck.reports.diagnosis.reshade.explain_shading`
on the references' data (the oracle geometry, shaded render and shadow verdicts, merged by
``reference_frame``) and, when an alternative convention explains the failure, records it
where the author looks: one likely-cause line (console, summary.md, HTML, JSON), the
record's ``metrics.reshade`` entry, ``timings.reshade`` and three images for the report
(``reshade_ours``, ``reshade_<reference>``, ``reshade_alternative``). A diagnosis never costs
the verdict: any failure in it is recorded as a note and the scene goes on.
"""

from __future__ import annotations

import time

import numpy as np

from raycheck.reports.diagnosis.reshade import explain_shading
from raycheck.reports.diagnosis.rules import reference_frame
from raycheck.tracer.imageio import stack_rgb

__all__ = ["add_shading_convention"]


def _tracer_gated(data, ours_rgb) -> bool:
    """Whether the shading gate compared the tracer's own image with this reference's render."""
    return data.shaded_ours is not None and ours_rgb is not None and np.shape(data.shaded_ours) == np.shape(ours_rgb) \
        and np.array_equal(data.shaded_ours, ours_rgb)


def add_shading_convention(res, out, scene, ours_frame: dict, refs: dict, failed: list) -> None:
    """Fill ``res`` (SceneResult) and ``out`` (CompareOutput) with the explaining convention, if any."""
    if not any(f.startswith("shading[") for f in failed):
        return
    t0 = time.perf_counter()
    try:
        ours_rgb = stack_rgb(ours_frame) if all(c in ours_frame for c in "RGB") else None
        frames = {k: reference_frame(v) for k, v in refs.items()
                  if v.frame is not None and v.shaded is not None and _tracer_gated(v, ours_rgb)}
        found = explain_shading(scene, ours_frame, frames, failed)
    except Exception as e:  # a diagnosis must never cost the verdict
        res.metrics["reshade"] = {"error": f"{type(e).__name__}: {e}"}
        return
    finally:
        res.timings["reshade"] = time.perf_counter() - t0
    if found is None:
        return
    res.likely_causes.append(found.line())
    res.metrics["reshade"] = found.record()
    out.rgb["reshade_ours"] = ours_rgb
    out.rgb[f"reshade_{found.reference}"] = refs[found.reference].shaded
    out.rgb["reshade_alternative"] = found.image
