"""Geometry gates: hit versus miss, the object hit, positions, depth (Z) and normals.

Tolerances are strict inside objects and widen only in a one-pixel band
around silhouettes and id changes, where the renderers' sampling legitimately
differs (reference.metrics.boundary_band): band pixels are reported, never
gated.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from raycheck.reference import metrics

if TYPE_CHECKING:
    from raycheck.tracer.scene import Scene

from .base import Comparison, Gate, GateInputs, GateResult

__all__ = ["Comparison", "compare_frames", "HITS", "OBJECTS", "POSITIONS", "DEPTH", "NORMALS", "worst_pixels"]


def worst_pixels(err: np.ndarray, mask: np.ndarray, n: int = 3) -> list[list[int]]:
    """Up to ``n`` (row, col) pixels of ``mask`` with the largest ``err`` (shape (rows, cols)), worst first."""
    if not mask.any():
        return []
    e = np.where(mask, np.nan_to_num(err.astype(float), nan=0.0, posinf=1e300), -np.inf).ravel()
    idx = np.argsort(-e, kind="stable")[:n]
    return [[int(i // err.shape[1]), int(i % err.shape[1])] for i in idx if np.isfinite(e[i])]


def _vec(frame: dict[str, Any], name: str) -> np.ndarray | None:
    keys = [f"{name}.{c}" for c in "XYZ"]
    if not all(k in frame for k in keys):
        return None
    return np.stack([np.asarray(frame[k], float) for k in keys], -1)


def compare_frames(scene: Scene, ours: dict[str, Any], ref: dict[str, Any], *, scene_size: float,
                   relative_to: str = "scene", tolerance_map: np.ndarray | None = None,
                   ref_normals: str = "N") -> Comparison:
    """Classify pixels once: band, interior, same object; and the position scale.

    relative_to : {'scene', 'distance'}
        Divide position errors by the scene size (double-precision
        comparisons), or by the hit distance over the incidence cosine
        ``Z / |cos|`` -- the scale of float32 rounding, which grows with
        distance and at grazing incidence.
    """
    ia, ib = np.asarray(ours["id"]), np.asarray(ref["id"])
    band = metrics.boundary_band(ia) | metrics.boundary_band(ib)
    interior = ~band
    same = interior & (ia >= 0) & (ib >= 0) & (ia == ib)
    pa, pb = _vec(ours, "P"), _vec(ref, "P")
    na, nb = _vec(ours, "N"), _vec(ref, ref_normals)
    za = np.asarray(ours["Z"], float) if "Z" in ours else None
    zb = np.asarray(ref["Z"], float) if "Z" in ref else None
    report: dict[str, Any] = {}
    if pa is not None and na is not None and za is not None:
        report = metrics.hit_metrics({"id": ib, "Z": zb, "P": pb, "N": nb}, {"id": ia, "Z": za, "P": pa, "N": na},
                                     scene_size=scene_size)
    if relative_to == "distance" and pa is not None and na is not None:
        view = pa - np.asarray(scene.camera.eye, float)
        z = np.linalg.norm(view, axis=-1)
        cos = np.abs(np.einsum("...i,...i", view, na)) / np.maximum(z, 1e-300)
        scale, label = np.maximum(z, 1e-300) / np.maximum(cos, 1e-3), "Z / |cos|"
    else:
        scale, label = float(scene_size), "scene size"
    return Comparison(ia, ib, band, interior, same, pa, pb, na, nb, za, zb, scale, label,
                      None if tolerance_map is None else np.asarray(tolerance_map, float), report)


class _HitMiss(Gate):
    def evaluate(self, inp: GateInputs) -> GateResult:
        c = inp.comparison()
        bad = c.interior & ((c.id_ours >= 0) != (c.id_ref >= 0))
        n = int(c.interior.sum())
        return self.result(inp, "interior pixels where one renderer hits and the other misses (fraction)",
                           bad.sum() / max(n, 1), pixels=n, worst_pixels=worst_pixels(bad.astype(float), bad),
                           details={"mismatched_pixels": int(bad.sum()), "interior_pixels": n,
                                    "band_pixels": int(c.band.sum()),
                                    "ours_only": int((bad & (c.id_ours >= 0)).sum()),
                                    "reference_only": int((bad & (c.id_ref >= 0)).sum())})


class _Objects(Gate):
    def evaluate(self, inp: GateInputs) -> GateResult:
        c = inp.comparison()
        both = c.interior & (c.id_ours >= 0) & (c.id_ref >= 0)
        bad = both & (c.id_ours != c.id_ref)
        n = int(both.sum())
        pairs: dict[str, int] = {}
        for a, b in zip(c.id_ours[bad].tolist(), c.id_ref[bad].tolist(), strict=True):
            pairs[f"{a}->{b}"] = pairs.get(f"{a}->{b}", 0) + 1
        why = ""
        if bad.any():
            top = sorted(pairs.items(), key=lambda kv: -kv[1])[:3]
            why = "ours -> reference object ids: " + ", ".join(f"{k} ({v} px)" for k, v in top)
        return self.result(inp, "interior pixels hit by both where the object differs (fraction)",
                           bad.sum() / max(n, 1), pixels=n, why=why, worst_pixels=worst_pixels(bad.astype(float), bad),
                           details={"mismatched_pixels": int(bad.sum()), "pixels_hit_by_both": n, "id_pairs": pairs})


def _allowance(inp: GateInputs) -> str:
    return str(inp.extra.get("position_allowance", ""))


class _Positions(Gate):
    def evaluate(self, inp: GateInputs) -> GateResult:
        c = inp.comparison()
        assert c.P_ours is not None and c.P_ref is not None  # this gate's AOVs: missing_aovs checked them
        err = np.linalg.norm(c.P_ours - c.P_ref, axis=-1)
        allowed = 0.0 if c.allowed is None else c.allowed
        excess = np.where(c.same, np.maximum(err - allowed, 0.0) / c.scale, 0.0)
        n = int(c.same.sum())
        return self.result(inp, f"max |P_ours - P_ref| / {c.scale_label} (interior)",
                           float(excess.max()) if n else 0.0, pixels=n, allowance=_allowance(inp),
                           worst_pixels=worst_pixels(excess, c.same & (excess > 0)),
                           details={"raw_max_error": float(err[c.same].max()) if n else 0.0, "pixels": n})


class _Depth(Gate):
    def evaluate(self, inp: GateInputs) -> GateResult:
        c = inp.comparison()
        assert c.Z_ours is not None and c.Z_ref is not None  # this gate's AOVs: missing_aovs checked them
        finite = c.same & np.isfinite(c.Z_ours) & np.isfinite(c.Z_ref)
        err = np.abs(np.where(finite, c.Z_ours, 0.0) - np.where(finite, c.Z_ref, 0.0))
        allowed = 0.0 if c.allowed is None else c.allowed
        excess = np.where(finite, np.maximum(err - allowed, 0.0) / c.scale, 0.0)
        n = int(finite.sum())
        why = ""
        if n and inp.ours is not None:
            ratio = float(np.median(c.Z_ours[finite] / np.maximum(c.Z_ref[finite], 1e-300)))
            # Only a Z convention error when the hit points themselves agree: a shifted or zoomed
            # camera moves P and Z alike, and the hint would then point the wrong way.
            p_err = (np.median(np.linalg.norm(c.P_ours[finite] - c.P_ref[finite], axis=-1))
                     if c.P_ours is not None and c.P_ref is not None else np.inf)
            if abs(ratio - 1.0) > 1e-3 and p_err < 0.1 * float(np.median(err[finite])):
                why = f"ours / reference Z has median {ratio:.4g} while the hit points agree: " \
                      "Z must be the distance along the unit ray"
        return self.result(inp, f"max |Z_ours - Z_ref| / {c.scale_label} (interior)",
                           float(excess.max()) if n else 0.0, pixels=n, why=why, allowance=_allowance(inp),
                           worst_pixels=worst_pixels(excess, finite & (excess > 0)),
                           details={"raw_max_error": float(err.max()) if n else 0.0, "pixels": n})


class _Normals(Gate):
    def evaluate(self, inp: GateInputs) -> GateResult:
        c = inp.comparison()
        exact = inp.extra.get("exact_normals")
        judged = c.same if exact is None else c.same & exact
        # atan2 of |a x b| and a.b: arccos of a dot product near 1 would turn float32
        # rounding (1e-8) into a 1e-4 rad "error".
        assert c.N_ours is not None and c.N_ref is not None  # this gate's AOVs: missing_aovs checked them
        sin = np.linalg.norm(np.cross(c.N_ours, c.N_ref), axis=-1)
        ang = np.where(judged, np.arctan2(sin, np.einsum("...i,...i", c.N_ours, c.N_ref)), 0.0)
        n = int(judged.sum())
        if exact is not None and n == 0 and c.same.any():
            return GateResult(self.name, inp.reference, "skip", pixels=0, min_pixels=self.min_pixels,
                              why="every object seen here is tessellated for this reference: its normals are "
                                  "facet-limited, so positions are judged within the tessellation bound instead")
        return self.result(inp, "max normal angle, radians (interior" +
                           (", exactly represented objects)" if exact is not None else ")"),
                           float(ang.max()) if n else 0.0, pixels=n,
                           worst_pixels=worst_pixels(ang, judged & (ang > 0)), details={"pixels": n})


HITS = _HitMiss(
    "hits", ("povray", "mitsuba"), ("id",), 50, {"povray": 0.0, "mitsuba": 2e-3},
    "Fraction of interior pixels (outside the one-pixel silhouette band) where one renderer hits and the "
    "other misses.")
OBJECTS = _Objects(
    "objects", ("povray", "mitsuba"), ("id",), 10, {"povray": 0.0, "mitsuba": 2e-3},
    "Fraction of interior pixels hit by both renderers where the object hit differs (an id-labelling bug "
    "reads as this gate alone).")
POSITIONS = _Positions(
    "positions", ("povray", "mitsuba"), ("id", "P", "N"), 10, {"povray": 1e-9, "mitsuba": 1e-5},
    "Largest distance between the two first-hit points of a pixel, divided by the scene size, over interior "
    "pixels that hit the same object (Mitsuba, and the float32 class: divided by Z/|cos|, plus each object's "
    "tessellation bound).",
    float32={"povray": 1e-5, "mitsuba": 1e-5})
DEPTH = _Depth(
    "depth", ("povray", "mitsuba"), ("id", "Z", "P", "N"), 10, {"povray": 1e-9, "mitsuba": 1e-5},
    "Largest difference of Z (the distance from the eye along the unit ray) over interior pixels that hit the "
    "same object, scaled as positions.",
    float32={"povray": 1e-5, "mitsuba": 1e-5})
NORMALS = _Normals(
    "normals", ("povray", "mitsuba"), ("id", "N", "P"), 10, {"povray": 1e-6, "mitsuba": 2e-3},
    "Largest angle in radians between the two outward normals at the first hit, interior pixels.",
    float32={"povray": 2e-3, "mitsuba": 2e-3})
