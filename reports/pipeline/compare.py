"""Stage 5, compare: evaluate exactly the gates the plan lists, and name the outlier.

A gate whose reference is missing, or whose export failed, is INCOMPLETE
with the reason; a gate that needs an AOV the tracer did not write FAILS
(NOT SUPPORTED when its capabilities say it does not write it). Images for
the report (masks, heat maps, crops at the worst pixels) are collected as
arrays here and written by the outputs stage.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from raycheck.reference import metrics
from raycheck.reports import gates as G
from raycheck.tracer.imageio import stack_rgb

from .ours import OursOutput
from .plan import ScenePlan
from .references import RefData

__all__ = ["CompareOutput", "compare", "scene_size", "GEOMETRIC"]

GEOMETRIC = ("hits", "objects", "positions", "depth", "normals", "shadows", "csg", "csg_tlists")
CROP = 7  # half-width of the crops at a failing gate's worst pixel
CROP_ZOOM = 6


@dataclass
class CompareOutput:
    gates: list = field(default_factory=list)
    rgb: dict = field(default_factory=dict)   # image key -> (rows, cols, 3) linear RGB
    u8: dict = field(default_factory=dict)    # image key -> (rows, cols, 3) uint8 display values
    metrics: dict = field(default_factory=dict)
    outlier: str | None = None
    precision_note: str = ""
    left_out: list = field(default_factory=list)


def scene_size(scene) -> float:
    """A length scale for relative errors: the eye's distance to look_at, or the objects' extent if larger."""
    from raycheck.tracer import Engine

    eng = Engine(scene, extents=True)
    size = float(np.linalg.norm(np.subtract(scene.camera.eye, scene.camera.look_at)))
    boxes = [(ob.lo, ob.hi) for ob in eng.objects if ob.bounded]
    if boxes:
        lo = np.min([b[0] for b in boxes], 0)
        hi = np.max([b[1] for b in boxes], 0)
        size = max(size, float(np.linalg.norm(hi - lo)))
    return size


def _aov_group(channel: str) -> str:
    return channel.split(".")[0]


def _missing_result(gate, ref, miss, ours_frame, caps) -> G.GateResult:
    groups = sorted({_aov_group(m) for m in miss})
    if caps is not None and getattr(caps, "declared", False) and any(g not in caps.aovs for g in groups):
        return G.GateResult(gate.name, ref, "not_supported",
                            why=f"the tracer declares it does not write {', '.join(groups)}")
    why = f"the tracer's image lacks channels {', '.join(miss)}"
    if any(m.startswith("lit.") for m in miss):
        found = sorted(k for k in ours_frame if k.startswith("lit."))
        why += (" (lit.K is numbered from 0 in the order of the scene's lights; found "
                + (", ".join(found) if found else "no lit channel") + ")")
    why += "; see docs/tracer-contract.md"
    return G.GateResult(gate.name, ref, "fail", why=why)


def _tolerance(data: RefData, ours: OursOutput):
    parts = [x for x in (data.allowed, ours.slack) if x is not None]
    if not parts:
        return None
    return sum(parts[1:], parts[0])


def _allowance(data: RefData, ours: OursOutput) -> str:
    out = []
    if data.name == "mitsuba" and data.allowed is not None and np.any(data.allowed > 0):
        out.append("twice each object's tessellation bound")
    if ours.allowance:
        out.append(ours.allowance)
    return "; ".join(out)


def _comparison(scene, ours, data, size, precision):
    relative = "distance" if data.name == "mitsuba" or precision == "float32" else "scene"
    return G.compare_frames(scene, ours.frame, data.frame, scene_size=size, relative_to=relative,
                            tolerance_map=_tolerance(data, ours),
                            ref_normals="Ns" if "Ns.X" in data.frame else "N")


def _extra(name, data: RefData, comp, ours, out: CompareOutput):
    ex: dict[str, Any] = {"position_allowance": _allowance(data, ours)}
    if data.name == "mitsuba":
        ex["exact_normals"] = data.exact
    if name == "shadows":
        ex["occluded"] = data.occluded
    elif name == "shadows_on_off":
        ex["onoff"] = data.onoff
    elif name == "csg_tlists":
        ex.update(data.tlists or {})
    elif name == "shading":
        region = comp.interior & comp.same
        ex.update(ours_rgb=data.shaded_ours, ref_rgb=data.shaded, region=region)
    elif name == "shading_whitted":
        ex.update(ours_rgb=stack_rgb(ours.frame), ref_rgb=data.whitted, region=comp.interior & comp.same)
    return ex


def _take_images(g: G.GateResult, ref: str, out: CompareOutput):
    masks = g.details.pop("_masks", None) or {}
    emap = g.details.pop("_error_map", None)
    prefix = {"shadows": f"shadows_{ref}", "shadows_on_off": f"shadows_onoff_{ref}", "csg": f"csg_{ref}"}.get(g.name)
    for k, (a, b) in masks.items():
        out.u8[f"{prefix}_{k}"] = metrics.mismatch_image(a, b)
    if emap is not None:
        out.u8[f"diff_{ref}"] = metrics.heatmap(emap, vmax=8.0 if ref == "povray" else 1e-3)


def _crop(img: np.ndarray, rc) -> np.ndarray:
    r, c = rc
    h, w = img.shape[:2]
    r0, c0 = max(0, min(r - CROP, h - 2 * CROP - 1)), max(0, min(c - CROP, w - 2 * CROP - 1))
    crop = img[r0:r0 + 2 * CROP + 1, c0:c0 + 2 * CROP + 1]
    # Enlarged (nearest neighbour) so that single pixels read at a glance in the report.
    return np.repeat(np.repeat(crop, CROP_ZOOM, 0), CROP_ZOOM, 1)


def _gate_one(gate, inp, ref, out) -> G.GateResult:
    g = gate.evaluate(inp)
    _take_images(g, ref, out)
    return g


def compare(scene, plan: ScenePlan, ours: OursOutput, refs: dict, *, caps=None, file: str = "") -> CompareOutput:
    """Evaluate the plan's gates; ``refs`` is query_references' answer."""
    out = CompareOutput()
    size = scene_size(scene)
    have_id = "id" in ours.frame and not ours.problems
    if all(c in ours.frame for c in "RGB") and not ours.problems:
        out.rgb["ours"] = stack_rgb(ours.frame)
    comps = {}
    for name, rp in plan.references.items():
        data: RefData = refs[name]
        info = data.info
        if data.shaded is not None:
            out.rgb[name] = data.shaded  # shown whenever the reference rendered
        if info.get("status") != "ran":
            verb = "is missing" if info.get("status") == "missing" else "failed"
            out.gates += [G.GateResult(g, name, "incomplete", why=f"{name} {verb}: {info.get('reason')}")
                          for g in rp.gates]
            continue
        if ours.problems:
            out.gates.append(G.GateResult("image", name, "fail", why="; ".join(ours.problems)))
            continue
        comp = _comparison(scene, ours, data, size, plan.precision) if have_id else None
        comps[name] = comp
        out.metrics[name] = {"hits": comp.report if comp is not None else {}}
        if name == "mitsuba":
            out.metrics[name]["tessellation_error"] = dict(rp.tessellation_error)
        if comp is not None:
            out.u8[f"hits_{name}"] = metrics.mismatch_image(comp.id_ours >= 0, comp.id_ref >= 0)
        for gname in rp.gates:
            gate = G.REGISTRY[gname]
            miss = G.missing_aovs(gate, ours.frame, len(scene.lights))
            if miss:
                out.gates.append(_missing_result(gate, name, miss, ours.frame, caps))
                continue
            if gname == "csg_tlists" and not (data.tlists or {}).get("ours_lists"):
                out.gates.append(G.GateResult(gname, name, "incomplete", why="no pixel sees a CSG object"))
                continue
            inp = G.GateInputs(scene, name, ours.frame, data.frame, comp, plan.precision,  # type: ignore[arg-type]
                               _extra(gname, data, comp, ours, out))  # (a reference that reached the gates has a frame)
            g = _gate_one(gate, inp, name, out)
            if gname == "shading" and name == "povray" and data.exceeds_one:
                g.why = "values above 1 were compared through POV-Ray's half-float EXR (precision 2^-11)"
            if gname == "shading" and name == "mitsuba" and rp.shading == "full":
                g.allowance = "; ".join(x for x in (g.allowance, "the scene has only direct light: the tracer's "
                                                    "own image against Mitsuba's direct render") if x)
            out.gates.append(g)
            _metric(out, name, g)
        if name == "povray" and data.shaded_gated and data.shaded_ours is not None:
            _perceptual(out, data)
    _repro(out, file, refs)
    out.outlier = _outlier(scene, out.gates, refs, size)
    return out


def _metric(out, ref, g):
    m = out.metrics.setdefault(ref, {})
    if g.name in ("shadows", "shadows_on_off") and "lights" in g.details:
        m[g.name] = g.details["lights"]
    elif g.name == "csg":
        m["csg"] = g.details.get("objects")
    elif g.name == "shading":
        m["shading"] = g.details


def _perceptual(out, data):
    ours = np.clip(data.shaded_ours, 0, 1)
    m = out.metrics["povray"]
    try:
        fl, fmap = metrics.flip(data.shaded, ours)
        m["flip_mean"] = fl
        out.u8["flip_povray"] = metrics.heatmap(fmap, vmax=max(float(fmap.max()), 1e-6))
    except (ValueError, ImportError) as e:
        m["flip_error"] = str(e)
    try:
        m["delta_e2000"] = metrics.delta_e2000(data.shaded, ours)
    except (ValueError, ImportError) as e:
        m["delta_e2000_error"] = str(e)


def _repro(out: CompareOutput, file: str, refs: dict):
    """A probe command and crops at each failing gate's worst pixel."""
    for g in out.gates:
        if g.status != "fail" or not g.worst_pixels:
            continue
        r, c = g.worst_pixels[0]
        g.repro = f"raycheck probe {file} --pixel {r} {c}"
        key = f"crop_{g.name}_{g.reference}"
        if "ours" in out.rgb:
            out.rgb[f"{key}_ours"] = _crop(out.rgb["ours"], (r, c))
        if g.reference in out.rgb:
            out.rgb[f"{key}_{g.reference}"] = _crop(out.rgb[g.reference], (r, c))


def _outlier(scene, gates, refs, size):
    fails = {}
    for ref in ("povray", "mitsuba"):
        mine = [g for g in gates if g.reference == ref and g.name in GEOMETRIC and g.status in ("pass", "fail")]
        if mine:
            fails[("ours", ref)] = any(g.status == "fail" for g in mine)
    pov, mit = refs.get("povray"), refs.get("mitsuba")
    if pov is not None and mit is not None and pov.frame is not None and mit.frame is not None:
        comp = G.compare_frames(scene, pov.frame, mit.frame, scene_size=size, relative_to="distance",
                                tolerance_map=mit.allowed, ref_normals="Ns" if "Ns.X" in mit.frame else "N")
        inp = G.GateInputs(scene, "mitsuba", pov.frame, mit.frame, comp, "float64", {"exact_normals": mit.exact})
        pg = [gate.evaluate(inp) for gate in (G.HITS, G.OBJECTS, G.POSITIONS, G.NORMALS)]
        fails[("povray", "mitsuba")] = any(g.status == "fail" for g in pg)
    if len(fails) < 3:
        if fails.get(("ours", "povray")) or fails.get(("ours", "mitsuba")):
            return "ours"
        return None
    return metrics.outlier(fails)


def float32_note(scene, plan: ScenePlan, ours: OursOutput, refs: dict, gates: list) -> str:
    """One line when every failure would pass in the float32 class (an undeclared float32 tracer)."""
    if plan.precision == "float32":
        return ""
    failed = [g for g in gates if g.status == "fail"]
    if not failed or any(g.name not in ("positions", "depth", "normals", "shadows") for g in failed):
        return ""
    size = scene_size(scene)
    for g in failed:
        data = refs[g.reference]
        comp = _comparison(scene, ours, data, size, "float32")
        inp = G.GateInputs(scene, g.reference, ours.frame, data.frame, comp, "float32",
                           _extra(g.name, data, comp, ours, CompareOutput()))
        if G.REGISTRY[g.name].evaluate(inp).status != "pass":
            return ""
    return ("every failure here is within the float32 thresholds: if the tracer computes in float32, declare "
            "\"precision\": \"float32\" in its capabilities (--capabilities)")
