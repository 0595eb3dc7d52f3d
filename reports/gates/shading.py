"""Shading gates: linear colour against POV-Ray's render, and local (direct-light) shading against Mitsuba's."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from raycheck.reference import metrics

from .base import Gate, GateInputs, GateResult, threshold
from .geometry import worst_pixels

if TYPE_CHECKING:
    from raycheck.tracer.scene import Scene

__all__ = ["SHADING", "SHADING_WHITTED", "SHADING_TOLERANCE", "shading_errors"]

# Per-pixel tolerance (override: suite.gates.shading); the gate's threshold is the fraction of pixels
# allowed over it (override: suite.gates.shading_outliers).
SHADING_TOLERANCE = {"povray": 2.0 / 65535.0, "mitsuba": 1e-4, "mitsuba_whitted": 1e-4}


def shading_errors(scene: Scene, reference: str, ours_rgb: np.ndarray,
                   ref_rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, str]:
    """Per-pixel error in units of the tolerance (>1 is over), (rows, cols); and a description of the unit."""
    tol = threshold(scene, "shading", reference, SHADING_TOLERANCE)
    if reference == "povray":
        # POV-Ray's 16-bit PNG is clipped to [0, 1]; above 1 its half-float EXR, with 11 significant bits.
        above = ref_rgb > 1.0
        a = np.where(above, ours_rgb, np.clip(ours_rgb, 0.0, 1.0))
        unit = np.where(above, np.maximum(ref_rgb * 2.0 ** -11, 1.0 / 65535.0), 1.0 / 65535.0)
        steps = (np.abs(a - ref_rgb) / unit).max(-1)
        return steps / (tol * 65535.0), steps, f"more than {tol * 65535:.3g} steps in 65535 off"
    rel = (np.abs(ours_rgb - ref_rgb) / np.maximum(np.abs(ours_rgb), 1e-3)).max(-1)
    return rel / tol, rel, f"more than {tol:.3g} relative off"


class _Shading(Gate):
    """``extra``: ``ours_rgb``, ``ref_rgb`` (rows, cols, 3) and ``region`` (rows, cols) bool."""

    def threshold(self, scene: Scene, reference: str, precision: str = "float64") -> float:
        return threshold(scene, "shading_outliers", reference, self.thresholds)

    def evaluate(self, inp: GateInputs) -> GateResult:
        ours_rgb, ref_rgb, region = inp.extra["ours_rgb"], inp.extra["ref_rgb"], inp.extra["region"]
        units, raw, unit_text = shading_errors(inp.scene, inp.reference, ours_rgb, ref_rgb)
        over = region & (units > 1.0)
        n = int(region.sum())
        details: dict[str, Any] = {"worst_in_tolerances": float(units[region].max()) if n else 0.0,
                   "pixels_over": int(over.sum()), "interior_pixels": n,
                   ("max_steps" if inp.reference == "povray" else "max_relative"):
                       float(raw[region].max()) if n else 0.0}
        if inp.reference == "povray":
            tol = threshold(inp.scene, "shading", "povray", SHADING_TOLERANCE)
            details["all_pixels"] = metrics.shading_metrics(np.clip(ref_rgb, 0, 1), np.clip(ours_rgb, 0, 1),
                                                            threshold=tol)
        thr = self.threshold(inp.scene, inp.reference)
        g = self.result(inp, f"interior pixels {unit_text} (fraction)", over.sum() / max(n, 1), pixels=n,
                        details=details, worst_pixels=worst_pixels(units, over),
                        allowance=f"{thr:.3g} of pixels may exceed the per-pixel tolerance (grazing secondary rays)")
        g.details["_error_map"] = raw
        return g


SHADING = _Shading(
    "shading", ("povray", "mitsuba", "mitsuba_whitted"), ("R", "G", "B", "id"), 10,
    {"povray": 1e-3, "mitsuba": 1e-3, "mitsuba_whitted": 1e-3},
    "The fraction of interior pixels whose colour differs by more than the tolerance: POV-Ray, 2 steps in 65535 "
    "per channel of the linear colour (half-float steps where POV-Ray's value exceeds 1); Mitsuba, 1e-4 relative "
    "on direct-light shading. At most 0.1% may (shading_outliers): secondary rays and shadow feelers that graze a "
    "silhouette legitimately land on different sides of it.")


class _WhittedShading(Gate):
    """The full light tree against Mitsuba's Whitted render (reference.mitsuba.render_whitted).

    ``extra``: ``ours_rgb``, ``ref_rgb`` (rows, cols, 3) and ``region`` (rows, cols) bool. The per-pixel
    tolerance is absolute per channel (SHADING_TOLERANCE['mitsuba_whitted'], override: suite.gates
    shading: {mitsuba_whitted: ...}); the threshold is the fraction of pixels allowed over it.
    """

    def evaluate(self, inp: GateInputs) -> GateResult:
        ours_rgb, ref_rgb, region = inp.extra["ours_rgb"], inp.extra["ref_rgb"], inp.extra["region"]
        tol = threshold(inp.scene, "shading", "mitsuba_whitted", SHADING_TOLERANCE)
        err = np.abs(np.asarray(ours_rgb, float) - np.asarray(ref_rgb, float)).max(-1)
        units = err / tol
        over = region & (units > 1.0)
        n = int(region.sum())
        details = {"max_abs": float(err[region].max()) if n else 0.0, "pixels_over": int(over.sum()),
                   "interior_pixels": n, "tolerance": tol}
        thr = self.threshold(inp.scene, inp.reference)
        return self.result(inp, f"interior pixels more than {tol:.3g} off in a channel (fraction)",
                           over.sum() / max(n, 1), pixels=n, details=details, worst_pixels=worst_pixels(units, over),
                           allowance=f"{thr:.3g} of pixels may exceed the per-pixel tolerance (grazing secondary rays)")


SHADING_WHITTED = _WhittedShading(
    "shading_whitted", ("mitsuba",), ("R", "G", "B", "id"), 10, {"mitsuba": 1e-3},
    "Scenes with mirrors or glass and exact (untessellated) Mitsuba geometry: the tracer's image against the Whitted "
    "light tree traced through Mitsuba's geometry (reference.mitsuba.render_whitted); the fraction of interior "
    "pixels more than 1e-4 off (absolute, per channel), at most 0.1%.")
