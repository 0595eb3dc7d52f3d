"""Shadow gates: feeler verdicts against the references' shadow rays, and POV-Ray's own lights-on/off renders."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from raycheck.reference import metrics

from .base import Gate, GateInputs, GateResult
from .geometry import worst_pixels

if TYPE_CHECKING:
    from raycheck.tracer.scene import Scene

__all__ = ["SHADOWS", "SHADOWS_ON_OFF", "plain_objects"]


def _lit(ours: dict[str, Any], k: int) -> np.ndarray:
    return np.asarray(ours[f"lit.{k}"], float)


class _Shadows(Gate):
    """``extra['occluded']``: (rows, cols, L) bool, the reference's verdict for the feeler from our hit point."""

    def evaluate(self, inp: GateInputs) -> GateResult:
        scene, ours, c = inp.scene, inp.ours, inp.comparison()
        occluded = inp.extra["occluded"]
        exact = inp.extra.get("exact_normals")
        p, n = c.P_ours, c.N_ours
        assert p is not None and n is not None  # this gate's AOVs: missing_aovs checked them
        eye = np.asarray(scene.camera.eye, float)
        per_light: list[dict[str, Any]] = []
        total, masks = 0, {}
        worst_map: np.ndarray | None = None
        for k, light in enumerate(scene.lights):
            to_l = np.asarray(light.position) - p
            # Only where the surface faces the light does a feeler exist at all.
            n_face = np.where((np.einsum("...i,...i", n, eye - p) < 0)[..., None], -n, n)
            facing = np.einsum("...i,...i", n_face, to_l) > 1e-10 * np.linalg.norm(to_l, axis=-1)
            region = c.interior & c.same & facing
            if exact is not None:
                region &= exact
            ours_shadow = _lit(ours, k) < 1.0 - 1e-9
            ref_shadow = occluded[..., k]
            diff = region & (ours_shadow != ref_shadow)
            m = metrics.shadow_metrics(~ref_shadow, ~ours_shadow, hit_mask=region, threshold=0.5)
            frac = diff.sum() / max(int(region.sum()), 1)
            per_light.append({"light": k, **m, "pixels": int(region.sum()), "mismatch": int(diff.sum()),
                              "fraction": float(frac)})
            masks[k] = (region & ours_shadow, region & ref_shadow)
            total += int(region.sum())
            worst_map = diff if worst_map is None else worst_map | diff
        worst = max(per_light, key=lambda r: r["fraction"])
        if exact is not None and total == 0 and (c.interior & c.same & ~exact).any():
            return GateResult(self.name, inp.reference, "skip", pixels=0, min_pixels=self.min_pixels,
                              why="every object seen here is tessellated for this reference: its shadows are "
                                  "facet-limited")
        assert worst_map is not None  # at least one light (max() above)
        g = self.result(inp, "worst light: mismatched shadow verdicts (fraction of lit-facing interior pixels)",
                        worst["fraction"], pixels=total, details={"lights": per_light},
                        worst_pixels=worst_pixels(worst_map.astype(float), worst_map))
        g.details["_masks"] = masks  # taken off by the compare stage (images), never serialised
        return g


def plain_objects(scene: Scene) -> np.ndarray:
    """(len(objects) + 1,) bool: objects whose colour holds nothing but their own local light (last: background)."""
    plain = np.zeros(len(scene.objects) + 1, bool)
    for j, ob in enumerate(scene.objects):
        mats = [leaf.material for leaf in ob.leaves() if leaf.material is not None]  # (every leaf has one)
        plain[j] = all(m.diffuse > 0 and m.reflect == 0 and m.transmit == 0 for m in mats)
    return plain


class _ShadowsOnOff(Gate):
    """Shadows seen in POV-Ray's own renders: each light alone, with and without shadows.

    ``extra['onoff']``: ``{'dark': (rows, cols, 3), 'lights': [(shadowless, shadowed), ...]}``, linear RGB.
    For light k, C0 is the render with no light, B with light k ``shadowless``
    and A with light k casting shadows. Where the light adds something visible
    (B - C0 over 16 steps in 65535, B not clipped), POV-Ray's occlusion is
    (B - A) / (B - C0): 1 in full shadow, the filter product's complement
    under filtered shadows. Ours is 1 - lit.K. Only pixels whose object is
    diffuse, not mirror and not transparent are judged.
    """

    def evaluate(self, inp: GateInputs) -> GateResult:
        scene, ours, c = inp.scene, inp.ours, inp.comparison()
        ids = c.id_ours
        own = plain_objects(scene)[np.where(ids >= 0, ids, len(scene.objects))]
        c0 = inp.extra["onoff"]["dark"]
        worst, rows, total, masks = 0.0, [], 0, {}
        worst_map: np.ndarray | None = None
        for k, (b, a) in enumerate(inp.extra["onoff"]["lights"]):
            lit_part = (b - c0).max(-1)
            region = c.interior & c.same & own & (lit_part > 16 / 65535) & (b.max(-1) < 0.999)
            pov_occ = np.clip((b - a).max(-1) / np.where(lit_part > 0, lit_part, 1.0), 0.0, 1.0)
            our_occ = 1.0 - _lit(ours, k)
            diff = region & (np.abs(pov_occ - our_occ) > 0.1)
            frac = diff.sum() / max(int(region.sum()), 1)
            rows.append({"light": k, "pixels": int(region.sum()), "mismatch": int(diff.sum()),
                         "fraction": float(frac), "pov_shadowed": int((region & (pov_occ > 0.5)).sum()),
                         "ours_shadowed": int((region & (our_occ > 0.5)).sum())})
            masks[k] = (region & (our_occ > 0.5), region & (pov_occ > 0.5))
            total += int(region.sum())
            worst = max(worst, frac)
            worst_map = diff if worst_map is None else worst_map | diff
        assert worst_map is not None, "POV-Ray's lights-on/off renders of no light"
        g = self.result(inp, "worst light: pixels whose occlusion differs by over 0.1 from POV-Ray's lights-on/off "
                             "renders (fraction)", worst, pixels=total, details={"lights": rows},
                        worst_pixels=worst_pixels(worst_map.astype(float), worst_map))
        g.details["_masks"] = masks
        return g


SHADOWS = _Shadows(
    "shadows", ("povray", "mitsuba"), ("id", "P", "N", "lit"), 50, {"povray": 1e-3, "mitsuba": 5e-3},
    "Per light, the fraction of interior lit-facing pixels where our shadow feeler's verdict differs from the "
    "reference's shadow ray from the same hit point.",
    float32={"povray": 5e-3, "mitsuba": 5e-3})
SHADOWS_ON_OFF = _ShadowsOnOff(
    "shadows_on_off", ("povray",), ("id", "lit"), 1, {"povray": 1e-3},
    "Per light, the fraction of judged pixels where our occlusion (1 - lit.K) differs by more than 0.1 from "
    "POV-Ray's, read off its own renders with the light off, on without shadows and on with shadows (diffuse, "
    "non-mirror, non-transparent objects only).",
    float32={"povray": 5e-3})
