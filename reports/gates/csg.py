"""CSG gates: silhouettes of every CSG object, and entry/exit t-lists against POV-Ray's native CSG."""

from __future__ import annotations

from typing import Any

import numpy as np

from raycheck.reference import metrics

from .base import Gate, GateInputs, GateResult, judge

__all__ = ["CSG", "CSG_TLISTS", "CSG_MIN_IOU"]

CSG_MIN_IOU = {"povray": 0.99, "mitsuba": 0.97}


class _Csg(Gate):
    """Hausdorff distance of the silhouettes; an IoU under its minimum fails the gate, shown as the IoU."""

    def evaluate(self, inp: GateInputs) -> GateResult:
        scene = inp.scene
        ids = [i for i, o in enumerate(scene.objects) if o.is_csg]
        rows, masks = [], {}
        for j in ids:
            a = np.asarray(inp.ours["id"]) == j
            b = np.asarray(inp.ref["id"]) == j
            m = metrics.silhouette_metrics(b, a)
            rows.append({"object": j, "name": scene.objects[j].name, "pixels": int((a | b).sum()), **m})
            masks[j] = (a, b)
        n = sum(r["pixels"] for r in rows)
        min_iou = CSG_MIN_IOU[inp.reference]
        low = [r for r in rows if r["iou"] < min_iou]
        if low:
            w = min(low, key=lambda r: r["iou"])
            g = judge(self.name, inp.reference, f"silhouette IoU of {w['name'] or 'object ' + str(w['object'])}",
                      w["iou"], min_iou, op=">=", pixels=n, min_pixels=self.min_pixels, details={"objects": rows})
        else:
            w = max(rows, key=lambda r: r["hausdorff"])
            g = self.result(inp, f"worst CSG object: silhouette Hausdorff distance, pixels (IoU >= {min_iou})",
                            w["hausdorff"], pixels=n, details={"objects": rows})
        if n < self.min_pixels:
            g.status = "incomplete"
        a, b = masks[w["object"]]
        xor = a ^ b
        g.worst_pixels = [[int(r), int(c)] for r, c in np.argwhere(xor)[:3]]
        g.details["_masks"] = masks
        return g


def _min_gap(intervals: Any) -> float:
    ends = np.sort(np.ravel(np.asarray(intervals, float)))
    ends = ends[np.isfinite(ends)]
    gaps = np.diff(ends)
    return float(np.min(gaps[gaps > 0], initial=np.inf))


class _CsgTlists(Gate):
    """``extra``: ``ours_lists``, ``ref_lists`` (object -> list of (k, 2) intervals per ray) and ``step``.

    ``step`` is POV-Ray's re-trace step (1e-4 world units) in t units per ray:
    crossings closer than it cannot be resolved by the oracle, so rays whose
    lists have shorter pieces are left out.
    """

    def evaluate(self, inp: GateInputs) -> GateResult:
        ours_lists, ref_lists, step = inp.extra["ours_lists"], inp.extra["ref_lists"], inp.extra["step"]
        rtol = self.threshold(inp.scene, "povray")
        worst, rows, count_bad, compared = 0.0, [], 0, 0
        for j, ours_j in ours_lists.items():
            ref_j = ref_lists[j]
            keep = []
            # Not strict: a planted tracer's `tlists` may answer fewer rays; the rays both have are compared.
            for i, (a, b) in enumerate(zip(ours_j, ref_j, strict=False)):
                # Crossings of one list closer than the oracle's step are below its resolution. (Each list on
                # its own: across the two lists, matching crossings are close by design.)
                if min(_min_gap(a), _min_gap(b)) < 4 * step[j][i]:
                    continue
                keep.append(i)
            agree = metrics.tlist_agreement([ref_j[i] for i in keep], [ours_j[i] for i in keep], rtol=rtol)
            rows.append({"object": j, "rays": len(keep),
                         **{k: v for k, v in agree.items() if k != "count_mismatch_rays"}})
            count_bad += agree["count_mismatch"]
            compared += len(keep)
            worst = max(worst, agree["max_rel"])
        g = self.result(inp, "max relative t-list endpoint difference along sampled rays", worst, pixels=compared,
                        details={"objects": rows, "rays": compared, "count_mismatch": count_bad})
        if count_bad and g.status != "incomplete":
            g.status = "fail"
            g.why = f"{count_bad} rays have a different number of intervals"
        return g


CSG = _Csg(
    "csg", ("povray", "mitsuba"), ("id",), 1, {"povray": 1.0, "mitsuba": 1.5},
    "For each CSG object, the Hausdorff distance in pixels between the two silhouettes' boundaries; an IoU "
    f"below {CSG_MIN_IOU['povray']} (POV-Ray) / {CSG_MIN_IOU['mitsuba']} (Mitsuba) fails the gate and is "
    "shown instead.")
CSG_TLISTS = _CsgTlists(
    "csg_tlists", ("povray",), (), 1, {"povray": 1e-9},
    "For each CSG object, the largest relative difference between our entry/exit t-lists and POV-Ray's native "
    "CSG along sampled pixel rays; a different number of intervals fails outright.", unit="rays")
