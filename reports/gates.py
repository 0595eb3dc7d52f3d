"""Gates: what must agree between our tracer and each reference, and how closely.

A gate compares one quantity against one reference and passes or fails
against a threshold. Every default is here, in one table, and
docs/gates.md explains each in a sentence; a scene overrides a threshold in
its ``suite.gates`` block, e.g. ``gates: {positions: {mitsuba: 5e-4}}``.

Tolerances are strict inside objects and widen only in a one-pixel band
around silhouettes and id changes, where the renderers' sampling legitimately
differs (reference.metrics.boundary_band): band pixels are reported, never
gated.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from raycheck.reference import metrics

__all__ = ["DEFAULTS", "GATE_DOCS", "GateResult", "threshold", "hits_gates", "shadow_gates", "csg_gates",
           "tlist_gate", "shading_gate_povray", "shading_gate_mitsuba"]

# gate -> reference -> threshold. Units in GATE_DOCS.
DEFAULTS: dict[str, dict[str, float]] = {
    "hits": {"povray": 0.0, "mitsuba": 2e-3},
    "positions": {"povray": 1e-9, "mitsuba": 1e-5},
    "normals": {"povray": 1e-6, "mitsuba": 2e-3},
    "shadows": {"povray": 1e-3, "mitsuba": 5e-3},
    "shadows_on_off": {"povray": 1e-3},
    "csg": {"povray": 1.0, "mitsuba": 1.5},
    "csg_tlists": {"povray": 1e-9},
    "shading": {"povray": 2.0 / 65535.0, "mitsuba": 1e-4},
    "shading_outliers": {"povray": 1e-3, "mitsuba": 1e-3},
}

GATE_DOCS: dict[str, str] = {
    "hits": "Fraction of interior pixels (outside the one-pixel silhouette band) where the two renderers disagree "
            "on hit or miss, or on which object is hit.",
    "positions": "Largest distance between the two first-hit points of a pixel, divided by the scene size, over "
                 "interior pixels that hit the same object (Mitsuba: plus each object's tessellation bound).",
    "normals": "Largest angle in radians between the two outward normals at the first hit, interior pixels.",
    "shadows": "Per light, the fraction of interior lit-facing pixels where our shadow feeler's verdict differs "
               "from the reference's shadow ray from the same hit point.",
    "shadows_on_off": "Per light, the fraction of judged pixels where our occlusion (1 - lit.K) differs by more "
                      "than 0.1 from POV-Ray's, read off its own renders with the light off, on without shadows "
                      "and on with shadows (diffuse, non-mirror, non-transparent objects only).",
    "csg": "For each CSG object, the Hausdorff distance in pixels between the two silhouettes' boundaries "
           "(the IoU is reported beside it and must stay above 0.99).",
    "csg_tlists": "For each CSG object, the largest relative difference between our entry/exit t-lists and "
                  "POV-Ray's native CSG along sampled pixel rays; a different number of intervals fails outright.",
    "shading": "The fraction of interior pixels whose colour differs by more than the tolerance: POV-Ray, 2 steps "
               "in 65535 per channel of the linear colour (half-float steps where POV-Ray's value exceeds 1); "
               "Mitsuba, 1e-4 relative on direct-light shading. At most 0.1% may (shading_outliers): secondary "
               "rays and shadow feelers that graze a silhouette legitimately land on different sides of it.",
}

CSG_MIN_IOU = {"povray": 0.99, "mitsuba": 0.97}


@dataclass
class GateResult:
    """The outcome of one gate of one scene against one reference."""

    name: str
    reference: str
    status: str  # "pass" | "fail" | "skip"
    metric: str = ""
    value: float | None = None
    threshold: float | None = None
    why: str = ""
    details: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        d = asdict(self)
        for k in ("value", "threshold"):
            if d[k] is not None:
                d[k] = float(d[k])
        return d


def threshold(scene, gate: str, reference: str) -> float:
    """The gate's threshold for this scene: the scene's override or the default."""
    over = (scene.suite or {}).get("gates") or {}
    if gate in over and reference in over[gate]:
        return float(over[gate][reference])
    return DEFAULTS[gate][reference]


def _judge(name, ref, metric, value, thr, *, why="", details=None, higher_is_better=False) -> GateResult:
    ok = value >= thr if higher_is_better else value <= thr
    return GateResult(name, ref, "pass" if ok else "fail", metric, float(value), float(thr), why, details or {})


def skipped(name: str, ref: str, why: str) -> GateResult:
    return GateResult(name, ref, "skip", why=why)


def _geometry(frame: dict, *, normals: str = "N") -> dict:
    return {"id": np.asarray(frame["id"]), "Z": np.asarray(frame["Z"], float),
            "P": np.stack([frame[f"P.{c}"] for c in "XYZ"], -1).astype(float),
            "N": np.stack([frame[f"{normals}.{c}"] for c in "XYZ"], -1).astype(float)}


def hits_gates(scene, ours: dict, ref: dict, reference: str, *, scene_size: float,
               tolerance_map: np.ndarray | None = None, ref_normals: str = "N",
               relative_to: str = "scene", exact_normals: np.ndarray | None = None) -> tuple[list[GateResult], dict]:
    """The hits, positions and normals gates.

    Parameters
    ----------
    ours, ref : dict
        Frames with ``id``, ``Z``, ``P.X..``, ``N.X..`` of shape (rows, cols).
    tolerance_map : (rows, cols) float, optional
        Extra allowed position error in world units per pixel (tessellation bounds).
    relative_to : {'scene', 'distance'}
        Divide position errors by the scene size (double-precision references),
        or by the hit distance over the incidence cosine ``Z / |cos|`` -- the
        scale of a float32 reference's rounding, which grows with distance and
        at grazing incidence.
    """
    a = _geometry(ours)
    b = _geometry(ref, normals=ref_normals)
    report = metrics.hit_metrics(b, a, scene_size=scene_size)
    band = metrics.boundary_band(a["id"]) | metrics.boundary_band(b["id"])
    interior = ~band
    hit_a, hit_b = a["id"] >= 0, b["id"] >= 0
    disagree = interior & ((hit_a != hit_b) | (hit_a & hit_b & (a["id"] != b["id"])))
    n_int = max(int(interior.sum()), 1)
    frac = disagree.sum() / n_int
    gates = [_judge("hits", reference, "interior hit/miss or object mismatches (fraction)", frac,
                    threshold(scene, "hits", reference),
                    details={"mismatched_pixels": int(disagree.sum()), "interior_pixels": int(interior.sum()),
                             "band_pixels": int(band.sum())})]
    same = interior & hit_a & hit_b & (a["id"] == b["id"])
    err = np.linalg.norm(a["P"] - b["P"], axis=-1)
    allowed = np.zeros(err.shape) if tolerance_map is None else np.asarray(tolerance_map, float)
    if relative_to == "distance":
        eye = np.asarray(scene.camera.eye, float)
        view = a["P"] - eye
        z = np.linalg.norm(view, axis=-1)
        cos = np.abs(np.einsum("...i,...i", view, a["N"])) / np.maximum(z, 1e-300)
        scale = np.maximum(z, 1e-300) / np.maximum(cos, 1e-3)
        label = "max |P_ours - P_ref| / (Z / |cos|) (interior)"
    else:
        scale = scene_size
        label = "max |P_ours - P_ref| / scene size (interior)"
    excess = np.where(same, np.maximum(err - allowed, 0.0) / scale, 0.0)
    gates.append(_judge("positions", reference, label,
                        float(excess.max()) if same.any() else 0.0, threshold(scene, "positions", reference),
                        details={"raw_max_error": float(err[same].max()) if same.any() else 0.0,
                                 "scene_size": scene_size, "pixels": int(same.sum())}))
    judged = same if exact_normals is None else same & exact_normals
    # atan2 of |a x b| and a.b: arccos of a dot product near 1 would turn float32
    # rounding (1e-8) into a 1e-4 rad "error".
    sin = np.linalg.norm(np.cross(a["N"], b["N"]), axis=-1)
    ang = np.where(judged, np.arctan2(sin, np.einsum("...i,...i", a["N"], b["N"])), 0.0)
    gates.append(_judge("normals", reference, "max normal angle, radians (interior" +
                        (", exactly represented objects)" if exact_normals is not None else ")"),
                        float(ang.max()) if judged.any() else 0.0, threshold(scene, "normals", reference),
                        details={"pixels": int(judged.sum())}))
    masks = {"hits": (hit_a, hit_b, disagree)}
    return gates, {"metrics": report, "masks": masks, "interior": interior, "same": same}


def shadow_gates(scene, ours: dict, occluded: np.ndarray, reference: str, *, interior: np.ndarray,
                 same: np.ndarray) -> tuple[list[GateResult], dict]:
    """Per-light shadow verdicts at our primary hits against the reference's shadow rays.

    Parameters
    ----------
    occluded : (rows, cols, L) bool
        The reference's verdict for the feeler from our hit point to each light.
    """
    p = np.stack([ours[f"P.{c}"] for c in "XYZ"], -1).astype(float)
    n = np.stack([ours[f"N.{c}"] for c in "XYZ"], -1).astype(float)
    eye = np.asarray(scene.camera.eye, float)
    out, masks, per_light = [], {}, []
    for k, light in enumerate(scene.lights):
        to_l = np.asarray(light.position) - p
        # Only where the surface faces the light does a feeler exist at all.
        view = eye - p
        n_face = np.where((np.einsum("...i,...i", n, view) < 0)[..., None], -n, n)
        facing = np.einsum("...i,...i", n_face, to_l) > 1e-10 * np.linalg.norm(to_l, axis=-1)
        region = interior & same & facing
        ours_shadow = np.asarray(ours[f"lit.{k}"]) < 1.0 - 1e-9
        ref_shadow = occluded[..., k]
        diff = region & (ours_shadow != ref_shadow)
        m = metrics.shadow_metrics(~ref_shadow, ~ours_shadow, hit_mask=region, threshold=0.5)
        frac = diff.sum() / max(int(region.sum()), 1)
        per_light.append({"light": k, **m, "mismatch": int(diff.sum()), "fraction": float(frac)})
        masks[f"shadows_{k}"] = (region & ours_shadow, region & ref_shadow, diff)
    if not per_light:
        return [], {}
    worst = max(per_light, key=lambda r: r["fraction"])
    out.append(_judge("shadows", reference, "worst light: mismatched shadow verdicts (fraction of lit-facing "
                                            "interior pixels)", worst["fraction"],
                      threshold(scene, "shadows", reference), details={"lights": per_light}))
    return out, {"masks": masks, "metrics": per_light}


def csg_gates(scene, ours: dict, ref: dict, reference: str) -> tuple[list[GateResult], dict]:
    """Silhouette agreement of every top-level CSG object."""
    ids = [i for i, o in enumerate(scene.objects) if o.is_csg]
    if not ids:
        return [], {}
    rows, masks, worst = [], {}, None
    for j in ids:
        a = np.asarray(ours["id"]) == j
        b = np.asarray(ref["id"]) == j
        m = metrics.silhouette_metrics(b, a)
        rows.append({"object": j, "name": scene.objects[j].name, **m})
        masks[f"csg_{j}"] = (a, b, a ^ b)
        bad = m["hausdorff"] if m["iou"] >= CSG_MIN_IOU[reference] else float("inf")
        if worst is None or bad > worst[0]:
            worst = (bad, m)
    thr = threshold(scene, "csg", reference)
    value = worst[0] if np.isfinite(worst[0]) else float(max(r["hausdorff"] for r in rows) + 1e6)
    g = _judge("csg", reference, f"worst CSG object: silhouette Hausdorff distance, pixels (IoU >= "
                                 f"{CSG_MIN_IOU[reference]})", value, thr, details={"objects": rows})
    if not np.isfinite(worst[0]):
        g.status = "fail"
        g.why = "an object's silhouette IoU is below the minimum"
        g.value = float(min(r["iou"] for r in rows))
        g.metric = "worst CSG object: silhouette IoU (below the minimum)"
    return [g], {"masks": masks, "metrics": rows}


def tlist_gate(scene, ours_lists: dict, ref_lists: dict, step: dict) -> GateResult:
    """Entry/exit lists along sampled rays against POV-Ray's native CSG.

    Parameters
    ----------
    ours_lists, ref_lists : dict of int to list of (k, 2) arrays
        Per CSG object, the intervals along each sampled ray.
    step : dict of int to (m,) float
        POV-Ray's re-trace step (1e-4 world units) in t units per ray: crossings
        closer than it cannot be resolved by the oracle, so rays whose lists
        have shorter pieces are left out.
    """
    worst, rows = 0.0, []
    count_bad = 0
    compared = 0
    for j, ours_j in ours_lists.items():
        ref_j = ref_lists[j]
        keep = []
        for i, (a, b) in enumerate(zip(ours_j, ref_j)):
            ends = np.sort(np.concatenate([a.ravel(), b.ravel()]))
            ends = ends[np.isfinite(ends)]
            gaps = np.diff(ends)
            if len(ends) > 1 and np.min(gaps[gaps > 0], initial=np.inf) < 4 * step[j][i]:
                continue  # crossings closer than the oracle's step: below its resolution
            keep.append(i)
        a = [ours_j[i] for i in keep]
        b = [ref_j[i] for i in keep]
        agree = metrics.tlist_agreement(b, a, rtol=threshold(scene, "csg_tlists", "povray"))
        rows.append({"object": j, "rays": len(keep), **{k: v for k, v in agree.items() if k != "count_mismatch_rays"}})
        count_bad += agree["count_mismatch"]
        compared += len(keep)
        worst = max(worst, agree["max_rel"])
    thr = threshold(scene, "csg_tlists", "povray")
    g = _judge("csg_tlists", "povray", "max relative t-list endpoint difference along sampled rays", worst, thr,
               details={"objects": rows, "rays": compared, "count_mismatch": count_bad})
    if count_bad:
        g.status = "fail"
        g.why = f"{count_bad} rays have a different number of intervals"
    return g


def _shading_result(scene, reference, err_units, interior, metric, details):
    """Fraction of interior pixels over one tolerance unit (err_units > 1)."""
    over = interior & (err_units > 1.0)
    frac = over.sum() / max(int(interior.sum()), 1)
    worst = float(err_units[interior].max()) if interior.any() else 0.0
    where = np.unravel_index(np.argmax(np.where(interior, err_units, -1)), err_units.shape)
    g = _judge("shading", reference, metric, frac, threshold(scene, "shading_outliers", reference),
               details={"worst_in_tolerances": worst, "worst_pixel": [int(where[0]), int(where[1])],
                        "pixels_over": int(over.sum()), "interior_pixels": int(interior.sum()), **details})
    return g


def shading_gate_povray(scene, ours_rgb: np.ndarray, ref_rgb: np.ndarray, interior: np.ndarray):
    """Linear colour against POV-Ray's 16-bit PNG (clipped to [0, 1]) or, above 1, its half-float EXR.

    Returns the gate and the per-pixel error in 16-bit steps.
    """
    tol = threshold(scene, "shading", "povray")
    above = ref_rgb > 1.0
    a = np.where(above, ours_rgb, np.clip(ours_rgb, 0.0, 1.0))
    err = np.abs(a - ref_rgb)
    # A half float has 11 significant bits: one step there is 2^-11 of the value.
    unit = np.where(above, np.maximum(ref_rgb * 2.0 ** -11, 1.0 / 65535.0), 1.0 / 65535.0)
    steps = (err / unit).max(-1)
    m = metrics.shading_metrics(np.clip(ref_rgb, 0, 1), np.clip(ours_rgb, 0, 1), threshold=tol)
    g = _shading_result(scene, "povray", steps / (tol * 65535.0), interior,
                        f"interior pixels more than {tol * 65535:.3g} steps in 65535 off (fraction)",
                        {"max_steps": float(steps[interior].max()) if interior.any() else 0.0, "all_pixels": m})
    return g, steps


def shading_gate_mitsuba(scene, ours_rgb: np.ndarray, ref_rgb: np.ndarray, interior: np.ndarray):
    """Direct-light shading, relative (floor 1e-3 on the denominator), on interior pixels."""
    tol = threshold(scene, "shading", "mitsuba")
    rel = (np.abs(ours_rgb - ref_rgb) / np.maximum(np.abs(ours_rgb), 1e-3)).max(-1)
    g = _shading_result(scene, "mitsuba", rel / tol, interior,
                        f"interior pixels more than {tol:.3g} relative off (fraction)",
                        {"max_relative": float(rel[interior].max()) if interior.any() else 0.0})
    return g, rel


def gates_markdown() -> str:
    """docs/gates.md, generated from DEFAULTS and GATE_DOCS (``make docs`` rewrites it)."""
    lines = ["# Gates", "", "Generated from `reports/gates.py` by `make docs`; do not edit by hand.", "",
             "A gate compares one quantity of our tracer's output with one reference, on exactly the same rays, "
             "and passes or fails against a threshold. Tolerances are strict inside objects; a one-pixel band "
             "around silhouettes and id changes (where sampling differs legitimately) is reported but never gated.",
             "", "| gate | POV-Ray | Mitsuba | what it measures |", "|---|---|---|---|"]
    for g, doc in GATE_DOCS.items():
        d = DEFAULTS[g]
        lines.append(f"| `{g}` | {d.get('povray', '—')} | {d.get('mitsuba', '—')} | {doc} |")
    d = DEFAULTS["shading_outliers"]
    lines.append(f"| `shading_outliers` | {d['povray']} | {d['mitsuba']} | The fraction of interior pixels allowed "
                 "over the shading tolerance. |")
    lines += ["", f"CSG silhouettes must also keep an IoU of at least {CSG_MIN_IOU['povray']} (POV-Ray) / "
                  f"{CSG_MIN_IOU['mitsuba']} (Mitsuba).", "", "## Which gates a scene gets", "",
              "- Every scene gets `hits`, `positions` and `normals` against each reference it asks for "
              "(`suite.references`, default both).",
              "- `shadows` (and `shadows_on_off`, POV-Ray only) only with lights and `lit.K` channels; `csg` and "
              "`csg_tlists` only with CSG objects.",
              "- `shading` against POV-Ray only where the SDL export is faithful (no inverse-square lights: POV-Ray "
              "cannot express them), against Mitsuba only where its direct-light render is exact (analytic shapes, "
              "no transmission, no filtered shadows).",
              "- No Mitsuba at all for non-square pixels. Mitsuba normals only on objects it represents exactly "
              "(not tessellated).",
              "- Every omission is listed in the scene's `left_out` with the reason, in the report and the JSON record.",
              "", "## Overriding a threshold", "", "```yaml", "suite:", "  gates:", "    positions: {mitsuba: 5e-5}",
              "    shading: {povray: 3.0e-5}", "```", "", "## Proof that each gate can fail", "",
              "`tests/test_gate_defects.py` plants defects in our tracer and requires the gate to fail while the "
              "clean tracer passes: a sphere moved by 1e-3 (`positions`), a dropped shadow feeler (`shadows`, "
              "`shadows_on_off`, `shading`), a swapped CSG operation (`csg`, `csg_tlists`), a half-pixel camera shift (`positions`; "
              "`hits` by design sees it only in the band) and an extent 20% too small (`hits`). Each also checks "
              "that the outlier is named `ours` where both references agree.", "", "## Outliers", "",
              "With both references, the suite also compares POV-Ray with Mitsuba. If our tracer disagrees with "
              "both while they agree, the outlier is `ours`; if one reference disagrees with the other two, it is "
              "named; if the references disagree with each other, the verdict is `references disagree`.", ""]
    return "\n".join(lines)
