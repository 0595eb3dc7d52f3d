"""Conformance suites: scenes through our tracer, the references they need, and the gates.

For every scene the runner

1. renders it with our tracer (or any tracer given as ``--tracer CMD``) with
   all AOVs, timing it;
2. decides which references and gates the scene needs, and says what it
   leaves out and why (no Mitsuba for non-square pixels, no shadow gate
   without lights, no shading gate where an export is not faithful, ...);
3. asks the references ray-level questions on exactly our rays: POV-Ray's
   ``trace()`` and Mitsuba's AOVs for the pixel-centre primary rays, both
   renderers' shadow rays from *our* hit points, POV-Ray's native CSG along
   sampled rays; and renders shaded images where the export is faithful;
4. evaluates the gates (reports.gates), names the outlier when two of the
   three renderers agree, and writes images for the report.

The record it returns is plain data (JSON); reports.html turns it into a page.
"""

from __future__ import annotations

import datetime
import json
import os
import platform
import shlex
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from raycheck.tracer import Engine, load_scene, make_plan, primary_rays, render
from raycheck.tracer.errors import RaycheckError, ReferenceFailed, ReferenceMissing, SceneError, UsageError
from raycheck.tracer.imageio import read_exr, stack_rgb, write_image

from . import gates as G
from .progress import stage

__all__ = ["BUILTIN_SUITE", "SuiteOptions", "discover", "run_scene", "run_suite", "run_suite_cli",
           "run_compare_cli", "scene_size", "REFERENCES"]

BUILTIN_SUITE = Path(__file__).resolve().parent / "suites" / "default"
REFERENCES = ("povray", "mitsuba")
REQUIRED_CHANNELS = ("R", "G", "B", "Z", "P.X", "P.Y", "P.Z", "N.X", "N.Y", "N.Z", "id")
TLIST_RAYS = 48  # sampled pixel rays per CSG object for the t-list gate
EVT_SAMPLES = (1, 2, 4, 8)  # error against run time: samples per pixel side
EVT_CONVERGED = 16


@dataclass
class SuiteOptions:
    """How a suite runs.

    Attributes
    ----------
    references : tuple of str
        References to compare against (a scene may ask for fewer).
    strict : bool
        A reference that a gate needs but that is missing is a failure (exit 3).
    no_cache : bool
        Recompute reference results instead of using the disk cache.
    tracer_cmd : str, optional
        A command with ``{scene}`` and ``{out}``: renders a scene file to an EXR
        with raycheck's channel layout (docs/tracer-contract.md).
    report_dir : Path, optional
        Where images (and the report) go.
    error_vs_time : bool
        Measure error against run time for scenes that ask for it.
    """

    references: tuple = REFERENCES
    strict: bool = False
    no_cache: bool = False
    tracer_cmd: str | None = None
    report_dir: Path | None = None
    error_vs_time: bool = True
    quiet: bool = False
    timeout: float = 300.0


def discover(paths: list[str] | None = None, *, filter: str | None = None) -> list[Path]:
    """Scene files: the given files, every *.yaml/*.json in given folders, or the built-in suite."""
    items = [Path(p) for p in (paths or [])] or [BUILTIN_SUITE]
    out: list[Path] = []
    for p in items:
        if p.is_dir():
            out += sorted(q for q in p.iterdir() if q.suffix.lower() in (".yaml", ".yml", ".json"))
        elif p.exists():
            out.append(p)
        else:
            raise UsageError(f"{p}: no such scene file or folder")
    if filter:
        out = [p for p in out if filter in p.stem]
    if not out:
        raise UsageError("no scenes to run" + (f" (filter {filter!r} matched none)" if filter else ""))
    return out


def scene_size(scene) -> float:
    """A length scale for relative errors: the eye's distance to look_at, or the objects' extent if larger."""
    eng = Engine(scene, extents=True)
    size = float(np.linalg.norm(np.subtract(scene.camera.eye, scene.camera.look_at)))
    boxes = [(ob.lo, ob.hi) for ob in eng.objects if ob.bounded]
    if boxes:
        lo = np.min([b[0] for b in boxes], 0)
        hi = np.max([b[1] for b in boxes], 0)
        size = max(size, float(np.linalg.norm(hi - lo)))
    return size


# ---- our tracer --------------------------------------------------------------------


def _external_tracer(cmd: str, scene_path: Path, scene, timeout: float) -> dict:
    """Run a user's tracer: ``cmd`` with {scene} and {out}, reading back an EXR."""
    if "{scene}" not in cmd or "{out}" not in cmd:
        raise UsageError("--tracer must contain {scene} and {out}, e.g. 'mytracer {scene} -o {out}'")
    with tempfile.TemporaryDirectory(prefix="raycheck-tracer-") as tmp:
        out = Path(tmp) / "out.exr"
        argv = [a.replace("{scene}", str(scene_path)).replace("{out}", str(out)) for a in shlex.split(cmd)]
        try:
            proc = subprocess.run(argv, capture_output=True, text=True, timeout=timeout)
        except FileNotFoundError:
            raise UsageError(f"--tracer: cannot run {argv[0]!r}") from None
        except subprocess.TimeoutExpired:
            raise ReferenceFailed(f"{scene_path}: the tracer command ran past {timeout:.0f} s") from None
        if proc.returncode != 0 or not out.exists():
            tail = " ".join((proc.stderr or "").strip().splitlines()[-1:])
            raise ReferenceFailed(f"{scene_path}: the tracer command failed (exit {proc.returncode}) {tail}")
        frame = read_exr(out)
    nc, nr = scene.camera.resolution
    missing = [c for c in REQUIRED_CHANNELS if c not in frame]
    if missing:
        raise ReferenceFailed(f"{scene_path}: the tracer's EXR lacks channels {', '.join(missing)} "
                              "(see docs/tracer-contract.md)")
    if frame["R"].shape != (nr, nc):
        raise ReferenceFailed(f"{scene_path}: the tracer's image is {frame['R'].shape[1]}x{frame['R'].shape[0]}, "
                              f"expected {nc}x{nr}")
    return {k: np.asarray(v, float) if k != "id" else v for k, v in frame.items()}


def _ours(scene, path: Path, options: SuiteOptions, tracer: Callable | None):
    """Our (or the user's) frame, its time, and the position slack its storage needs (or None)."""
    t0 = time.perf_counter()
    slack = None
    if tracer is not None:
        frame = tracer(scene)
    elif options.tracer_cmd:
        frame = _external_tracer(options.tracer_cmd, path, scene, options.timeout)
        # An EXR holds float32: positions are only as exact as their storage.
        p = np.stack([frame[f"P.{c}"] for c in "XYZ"], -1)
        slack = 2.0 * np.sqrt(3.0) * np.spacing(np.abs(p).max(-1).astype(np.float32)).astype(float)
    else:
        frame = render(scene, aovs="all")
    return frame, time.perf_counter() - t0, slack


def _local_render(scene, tracer: Callable | None) -> dict:
    """Our shading without reflection and refraction rays: what Mitsuba's direct render computes."""
    plan = make_plan(scene, aovs=())
    plan.reflection = False
    plan.refraction = False
    if tracer is not None and getattr(tracer, "local", None):
        return tracer.local(scene, plan)
    return render(scene, plan=plan)


# ---- references ----------------------------------------------------------------------


class _Refs:
    """Availability of each reference, probed once per run."""

    def __init__(self, wanted):
        self.status: dict[str, tuple[bool, str]] = {}
        for name in wanted:
            try:
                mod = _module(name)
                self.status[name] = mod.available()
            except ImportError as e:  # the reference's Python package is missing
                self.status[name] = (False, f"cannot import its runner ({e})")

    def ok(self, name) -> bool:
        return self.status.get(name, (False, ""))[0]

    def reason(self, name) -> str:
        return self.status.get(name, (False, "not requested"))[1]


def _module(name):
    if name == "povray":
        from raycheck.reference import povray

        return povray
    from raycheck.reference import mitsuba

    return mitsuba


def _pov_frame(res: dict, d: np.ndarray, shape) -> dict:
    hit = np.asarray(res["hit"], bool)
    dl = np.linalg.norm(d, axis=1)
    z = np.where(hit, np.asarray(res["t"], float) * dl, np.inf)
    frame = {"Z": z.reshape(shape), "id": np.where(hit, res["object"], -1).reshape(shape)}
    for i, c in enumerate("XYZ"):
        frame[f"P.{c}"] = np.where(hit, res["P"][:, i], 0.0).reshape(shape)
        frame[f"N.{c}"] = np.where(hit, res["N"][:, i], 0.0).reshape(shape)
    return frame


# ---- one scene -----------------------------------------------------------------------


@dataclass
class _Ctx:
    name: str
    img_dir: Path | None
    images: dict = field(default_factory=dict)

    def save_rgb(self, key: str, rgb: np.ndarray):
        if self.img_dir is None:
            return
        path = self.img_dir / f"{key}.png"
        write_image(path, {"R": rgb[..., 0], "G": rgb[..., 1], "B": rgb[..., 2]})
        self.images[key] = str(path.relative_to(self.img_dir.parent.parent))

    def save_u8(self, key: str, arr: np.ndarray):
        if self.img_dir is None:
            return
        # Masks and heat maps are already display values: write them as sRGB-coded bytes.
        lin = _srgb_to_linear(arr.astype(float) / 255.0)
        self.save_rgb(key, lin)


def _srgb_to_linear(x):
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def _mask_image(a, b):
    from raycheck.reference import metrics

    return metrics.mismatch_image(a, b)


def _display_path(path: Path) -> str:
    """The scene file as a reader wants it: relative to the working folder when inside it."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def run_scene(path: Path, options: SuiteOptions, *, refs: _Refs | None = None,
              tracer: Callable | None = None, scene=None) -> dict:
    """Run one scene through our tracer, the references and the gates.

    Parameters
    ----------
    path : Path
        The scene file.
    tracer : callable, optional
        ``tracer(scene) -> frame`` replaces our tracer (tests plant defects
        with it); the references always see the scene file's own scene. It
        may also have ``tlists(scene, origins, directions, object_index)``
        (for the t-list gate) and ``local(scene, plan)`` (local shading).

    Returns
    -------
    dict
        The scene's record (see reports/html.py for the layout).
    """
    scene = scene or load_scene(path)
    refs = refs or _Refs(options.references)
    name = path.stem
    img_dir = options.report_dir / "img" / name if options.report_dir else None
    ctx = _Ctx(name, img_dir)
    rec = {"name": name, "file": _display_path(path), "description": (scene.suite or {}).get("description", ""),
           "plan": make_plan(scene, aovs=("Z", "P", "N", "id", "lit")).as_dict(),
           "left_out": [], "references": {}, "gates": [], "outlier": None, "timings": {}, "images": ctx.images,
           "metrics": {}, "error_vs_time": []}
    left = rec["left_out"]
    gates: list[G.GateResult] = []

    # Stage 1: our tracer.
    stage("rendering")
    ours, t_ours, slack = _ours(scene, path, options, tracer)
    rec["timings"]["ours"] = t_ours
    nc, nr = scene.camera.resolution
    shape = (nr, nc)
    ctx.save_rgb("ours", stack_rgb(ours))
    if slack is not None:
        left.append({"what": "double-precision positions", "why": "the tracer's EXR stores float32: position "
                                                                  "gates allow its rounding"})
    o, d = primary_rays(scene)
    size = scene_size(scene)
    have_lit = all(f"lit.{k}" in ours for k in range(len(scene.lights)))
    csg_ids = [i for i, ob in enumerate(scene.objects) if ob.is_csg]

    # Stage 2: which references and gates this scene needs.
    wanted = [r for r in options.references if r in ((scene.suite or {}).get("references") or REFERENCES)]
    for r in REFERENCES:
        if r not in wanted:
            left.append({"what": r, "why": "not requested for this scene"})
    if "mitsuba" in wanted and not scene.camera.square_pixels:
        wanted.remove("mitsuba")
        left.append({"what": "mitsuba", "why": "Mitsuba's camera has square pixels only; this scene's are not"})
    if not scene.lights:
        left.append({"what": "shadows gates", "why": "the scene has no lights"})
    elif not have_lit:
        left.append({"what": "shadows gates", "why": "the tracer wrote no lit.K channels"})
    if not csg_ids:
        left.append({"what": "csg gates", "why": "the scene has no CSG object"})

    ref_frames: dict[str, dict] = {}
    mitsuba_tolerance = None  # (allowed position error, exactly represented) maps of Mitsuba's geometry
    for ref in wanted:
        stage(f"references: {ref}")
        info = {"status": "ran", "reason": "", "version": "", "mismatches": [], "seconds": 0.0}
        rec["references"][ref] = info
        if not refs.ok(ref):
            info.update(status="missing", reason=refs.reason(ref))
            for g in ("hits", "positions", "normals", "shadows", "csg", "shading"):
                gates.append(G.skipped(g, ref, f"{ref} is missing: {refs.reason(ref)}"))
            continue
        t0 = time.perf_counter()
        try:
            if ref == "povray":
                ref_frames[ref] = _run_povray(scene, o, d, shape, ours, options, gates, rec, ctx, size,
                                              have_lit, csg_ids, info, tracer, slack)
            else:
                ref_frames[ref], *mitsuba_tolerance = _run_mitsuba(scene, shape, ours, options, gates, rec, ctx,
                                                                   size, have_lit, csg_ids, info, tracer, slack)
        except (ReferenceFailed, ReferenceMissing) as e:
            info.update(status="error", reason=str(e))
            gates.append(G.GateResult("reference", ref, "fail", why=str(e)))
        info["seconds"] = time.perf_counter() - t0
        rec["timings"][ref] = info["seconds"]

    # Stage 3: who is the odd one out?
    stage("gates")
    rec["outlier"] = _outlier(scene, gates, ref_frames, size, mitsuba_tolerance)

    # Stage 4: error against run time, for the scenes that ask for it.
    if options.error_vs_time and (scene.suite or {}).get("error_vs_time") and tracer is None \
            and not options.tracer_cmd:
        t0 = time.perf_counter()
        stage("error vs time")
        rec["error_vs_time"] = _error_vs_time(scene, refs, wanted, options)
        rec["timings"]["error_vs_time"] = time.perf_counter() - t0

    rec["gates"] = [g.as_dict() for g in gates]
    statuses = {g.status for g in gates}
    rec["status"] = "fail" if "fail" in statuses else ("pass" if "pass" in statuses else "skip")
    return _jsonable(rec)


def _run_povray(scene, o, d, shape, ours, options, gates, rec, ctx, size, have_lit, csg_ids, info, tracer, slack):
    from raycheck.exporters.povray import to_sdl
    from raycheck.reference import povray

    info["version"] = povray.version()
    info["mismatches"] = list(to_sdl(scene).mismatches)
    t0 = time.perf_counter()
    res = povray.trace_oracle(scene, o, d, no_cache=options.no_cache)
    t_oracle = time.perf_counter() - t0
    frame = _pov_frame(res, d, shape)
    hg, extra = G.hits_gates(scene, ours, frame, "povray", scene_size=size, tolerance_map=slack)
    gates += hg
    rec["metrics"]["povray"] = {"hits": extra["metrics"]}
    ctx.save_u8("hits_povray", _mask_image(*extra["masks"]["hits"][:2]))
    timings = {"trace_oracle_s": t_oracle}
    _shadow_and_csg_gates(scene, ours, frame, "povray", extra["interior"], extra, gates, rec, ctx, timings,
                          have_lit, csg_ids,
                          lambda pts, nrm: povray.shadow_oracle(scene, pts, no_cache=options.no_cache))
    if scene.lights and have_lit:
        t0 = time.perf_counter()
        g = _shadows_on_off(scene, ours, extra, options, ctx)
        timings["shadows_on_off_s"] = time.perf_counter() - t0
        gates.append(g)
    if csg_ids:
        t0 = time.perf_counter()
        if options.tracer_cmd and tracer is None:
            gates.append(G.skipped("csg_tlists", "povray", "an external tracer reports no t-lists"))
        else:
            tlister = getattr(tracer, "tlists", None)
            gates.append(_tlists_povray(scene, ours, frame, o, d, csg_ids, options, tlister))
        timings["tlist_oracle_s"] = time.perf_counter() - t0
    # Shaded render, where the export is faithful.
    if info["mismatches"]:
        gates.append(G.skipped("shading", "povray", "the POV-Ray export is not faithful: "
                               + "; ".join(info["mismatches"])))
        rec["left_out"].append({"what": "povray shading gate", "why": "; ".join(info["mismatches"])})
    else:
        t0 = time.perf_counter()
        r = povray.render(scene, samples=1, no_cache=options.no_cache)
        timings.update(render_wall_s=time.perf_counter() - t0, parse_s=r.parse_time, trace_s=r.trace_time)
        ref_rgb = stack_rgb(r.frame)
        ctx.save_rgb("povray", ref_rgb)
        g, err = G.shading_gate_povray(scene, stack_rgb(ours), ref_rgb, extra["interior"] & extra["same"])
        if getattr(r, "exceeds_one", False):
            g.why = "values above 1 were compared through POV-Ray's half-float EXR (precision 2^-11)"
        gates.append(g)
        rec["metrics"]["povray"]["shading"] = g.details
        from raycheck.reference import metrics

        ctx.save_u8("diff_povray", metrics.heatmap(err, vmax=8.0))
        try:
            fl, fmap = metrics.flip(ref_rgb, np.clip(stack_rgb(ours), 0, 1))
            rec["metrics"]["povray"]["flip_mean"] = fl
            ctx.save_u8("flip_povray", metrics.heatmap(fmap, vmax=max(float(fmap.max()), 1e-6)))
        except (ValueError, ImportError) as e:
            rec["metrics"]["povray"]["flip_error"] = str(e)
        try:
            rec["metrics"]["povray"]["delta_e2000"] = metrics.delta_e2000(ref_rgb, np.clip(stack_rgb(ours), 0, 1))
        except (ValueError, ImportError) as e:
            rec["metrics"]["povray"]["delta_e2000_error"] = str(e)
    info["times"] = timings
    return frame


def _shadow_and_csg_gates(scene, ours, frame, reference, interior, extra, gates, rec, ctx, timings, have_lit,
                          csg_ids, occluded):
    """Shadow rays from our hit points (``occluded(points, normals) -> (n, L) bool``) and CSG silhouettes."""
    if scene.lights and have_lit:
        hit = np.asarray(ours["id"]).ravel() >= 0
        pts = np.stack([np.asarray(ours[f"P.{c}"]).ravel() for c in "XYZ"], -1)
        nrm = np.stack([np.asarray(ours[f"N.{c}"]).ravel() for c in "XYZ"], -1)
        occ = np.zeros((hit.size, len(scene.lights)), bool)
        t0 = time.perf_counter()
        occ[hit] = occluded(pts[hit], nrm[hit])
        timings["shadow_oracle_s"] = time.perf_counter() - t0
        shape = np.asarray(ours["id"]).shape
        sg, sx = G.shadow_gates(scene, ours, occ.reshape(shape + (len(scene.lights),)), reference,
                                interior=interior, same=extra["same"])
        gates += sg
        rec["metrics"][reference]["shadows"] = sx.get("metrics")
        for key, (a, b, _) in sx.get("masks", {}).items():
            ctx.save_u8(key.replace("shadows", f"shadows_{reference}"), _mask_image(a, b))
    if csg_ids:
        cg, cx = G.csg_gates(scene, ours, frame, reference)
        gates += cg
        rec["metrics"][reference]["csg"] = cx["metrics"]
        for key, (a, b, _) in cx["masks"].items():
            ctx.save_u8(key.replace("csg", f"csg_{reference}"), _mask_image(a, b))


def _shadows_on_off(scene, ours, extra, options, ctx) -> G.GateResult:
    """Shadows seen in POV-Ray's own renders: each light alone, with and without shadows.

    For light k, C0 is the render with no light, B with light k ``shadowless``
    and A with light k casting shadows. Where the light adds something visible
    (B - C0 over 16 steps in 65535, B not clipped), POV-Ray's occlusion is
    (B - A) / (B - C0): 1 in full shadow, the filter product's complement
    under filtered shadows. Ours is 1 - lit.K. Only pixels whose object is
    diffuse, not mirror and not transparent are judged (their colour holds
    nothing but their own local light).
    """
    import dataclasses

    from raycheck.reference import povray

    ids = np.asarray(ours["id"])
    plain = np.zeros(len(scene.objects) + 1, bool)
    for j, ob in enumerate(scene.objects):
        mats = [leaf.material for leaf in ob.leaves()]
        plain[j] = all(m.diffuse > 0 and m.reflect == 0 and m.transmit == 0 for m in mats)
    own = plain[np.where(ids >= 0, ids, len(scene.objects))]
    c0 = stack_rgb(povray.render(dataclasses.replace(scene, lights=[]), no_cache=options.no_cache).frame)
    worst, rows = 0.0, []
    for k, light in enumerate(scene.lights):
        alone = dataclasses.replace(scene, lights=[light])
        b = stack_rgb(povray.render(alone, shadowless=True, no_cache=options.no_cache).frame)
        a = stack_rgb(povray.render(alone, no_cache=options.no_cache).frame)
        lit_part = (b - c0).max(-1)
        region = extra["interior"] & extra["same"] & own & (lit_part > 16 / 65535) & (b.max(-1) < 0.999)
        pov_occ = np.clip((b - a).max(-1) / np.where(lit_part > 0, lit_part, 1.0), 0.0, 1.0)
        our_occ = 1.0 - np.asarray(ours[f"lit.{k}"], float)
        diff = region & (np.abs(pov_occ - our_occ) > 0.1)
        frac = diff.sum() / max(int(region.sum()), 1)
        rows.append({"light": k, "pixels": int(region.sum()), "mismatch": int(diff.sum()), "fraction": float(frac),
                     "pov_shadowed": int((region & (pov_occ > 0.5)).sum()),
                     "ours_shadowed": int((region & (our_occ > 0.5)).sum())})
        ctx.save_u8(f"shadows_onoff_povray_{k}", _mask_image(region & (our_occ > 0.5), region & (pov_occ > 0.5)))
        worst = max(worst, frac)
    return G._judge("shadows_on_off", "povray", "worst light: pixels whose occlusion differs by over 0.1 from "
                    "POV-Ray's lights-on/off renders (fraction)", worst,
                    G.threshold(scene, "shadows_on_off", "povray"), details={"lights": rows})


def _tlists_povray(scene, ours, frame, o, d, csg_ids, options, tlister=None):
    from raycheck.reference import povray
    from raycheck.tracer import object_tlists

    tlister = tlister or (lambda sc, oo, dd, j: object_tlists(sc, oo, dd, j))
    rng = np.random.default_rng(1234)
    ours_lists, ref_lists, steps = {}, {}, {}
    for j in csg_ids:
        pix = np.nonzero((np.asarray(ours["id"]).ravel() == j) | (np.asarray(frame["id"]).ravel() == j))[0]
        if len(pix) == 0:
            continue
        pick = np.sort(rng.choice(pix, size=min(TLIST_RAYS, len(pix)), replace=False))
        res = povray.tlist_oracle(scene, o[pick], d[pick], j, no_cache=options.no_cache)
        ref_lists[j] = res["intervals"]
        ours_lists[j] = tlister(scene, o[pick], d[pick], j)
        steps[j] = 1e-4 / np.linalg.norm(d[pick], axis=1)
    if not ours_lists:
        return G.skipped("csg_tlists", "povray", "no pixel sees a CSG object")
    return G.tlist_gate(scene, ours_lists, ref_lists, steps)


def _run_mitsuba(scene, shape, ours, options, gates, rec, ctx, size, have_lit, csg_ids, info, tracer, slack):
    """Mitsuba's gates; returns its frame and the (allowed error, exact) maps of its geometry."""
    from raycheck.reference import mitsuba

    # Exports are remembered per scene by reference.mitsuba, so the runs below reuse them.
    exp = mitsuba.export(scene)
    info["version"] = mitsuba.version()
    info["mismatches"] = list(exp.mismatches)
    variant, why = mitsuba.select_variant()
    info["variant"] = variant
    t0 = time.perf_counter()
    frame = mitsuba.render_aov(scene, no_cache=options.no_cache)
    timings = {"aov_s": time.perf_counter() - t0}
    ids = np.asarray(frame["id"])
    tess = np.zeros(len(scene.objects) + 1)
    for j, e in exp.tessellation_error.items():
        tess[j] = e
    allowed = 2.0 * tess[np.where(ids >= 0, ids, len(scene.objects))]
    ref_normals = "Ns" if "Ns.X" in frame else "N"
    # Normals of tessellated objects are only as good as their facets: judge exact objects only.
    exact = tess[np.where(ids >= 0, ids, len(scene.objects))] == 0
    hg, extra = G.hits_gates(scene, ours, frame, "mitsuba", scene_size=size,
                             tolerance_map=allowed if slack is None else allowed + slack,
                             ref_normals=ref_normals, relative_to="distance", exact_normals=exact)
    if not exact[ids >= 0].all():
        rec["left_out"].append({"what": "mitsuba normals of tessellated objects",
                                "why": "their normals are facet-limited; positions are judged within the "
                                       "tessellation bound instead"})
    gates += hg
    rec["metrics"]["mitsuba"] = {"hits": extra["metrics"], "tessellation_error": exp.tessellation_error}
    ctx.save_u8("hits_mitsuba", _mask_image(*extra["masks"]["hits"][:2]))
    # Tessellated objects cast slightly different shadows: judge only pixels whose own object is exact.
    _shadow_and_csg_gates(scene, ours, frame, "mitsuba", extra["interior"] & exact, extra, gates, rec, ctx,
                          timings, have_lit, csg_ids,
                          lambda pts, nrm: mitsuba.shadow_oracle(scene, pts, normals=nrm, no_cache=options.no_cache))
    # Shading: Mitsuba's direct light against our local terms, only where exact.
    reasons = _direct_blockers(mitsuba.export(scene, shading="local"))
    if any(e > 0 for e in exp.tessellation_error.values()):
        reasons.append("some objects are tessellated for Mitsuba (their shading normals and silhouettes differ)")
    if options.tracer_cmd and tracer is None:
        reasons.append("an external tracer renders full shading only; Mitsuba renders direct light only")
    if reasons:
        gates.append(G.skipped("shading", "mitsuba", "; ".join(reasons)))
        rec["left_out"].append({"what": "mitsuba shading gate", "why": "; ".join(reasons)})
    else:
        t0 = time.perf_counter()
        r = mitsuba.render_direct(scene, spp=1, no_cache=options.no_cache)
        timings["direct_wall_s"] = time.perf_counter() - t0
        timings["direct_trace_s"] = r.trace_time
        ref_rgb = stack_rgb(r.frame)
        ctx.save_rgb("mitsuba", ref_rgb)
        local = stack_rgb(_local_render(scene, tracer))
        g, rel = G.shading_gate_mitsuba(scene, local, ref_rgb, extra["interior"] & extra["same"])
        gates.append(g)
        from raycheck.reference import metrics

        ctx.save_u8("diff_mitsuba", metrics.heatmap(rel, vmax=1e-3))
    info["times"] = timings
    return frame, allowed, exact


# Export notes that do not affect a 1-spp, one-light-at-a-time direct render
# compared with our local terms (reflection is left out on both sides).
_DIRECT_OK = ("lights: with the jitter-free sampler", "render_direct undoes it per pixel at 1 spp",
              "not rendered (local shading export: ambient")


def _direct_blockers(exp) -> list[str]:
    return [m for m in exp.mismatches if not any(k in m for k in _DIRECT_OK)]


def _outlier(scene, gates, ref_frames, size, mitsuba_tolerance):
    from raycheck.reference import metrics

    geometric = {"hits", "positions", "normals", "shadows", "csg", "csg_tlists"}
    fails = {}
    for ref in REFERENCES:
        mine = [g for g in gates if g.reference == ref and g.name in geometric and g.status != "skip"]
        if mine:
            fails[("ours", ref)] = any(g.status == "fail" for g in mine)
    if "povray" in ref_frames and "mitsuba" in ref_frames:
        mf = ref_frames["mitsuba"]
        pg, _ = G.hits_gates(scene, ref_frames["povray"], mf, "mitsuba", scene_size=size,
                             ref_normals="Ns" if "Ns.X" in mf else "N", relative_to="distance",
                             tolerance_map=mitsuba_tolerance[0], exact_normals=mitsuba_tolerance[1])
        fails[("povray", "mitsuba")] = any(g.status == "fail" for g in pg)
    if len(fails) < 3:
        if fails.get(("ours", "povray")) or fails.get(("ours", "mitsuba")):
            return "ours"
        return None
    return metrics.outlier(fails)


def _error_vs_time(scene, refs, wanted, options) -> list[dict]:
    """Error against run time: ours and POV-Ray at k x k samples, Mitsuba at k^2 spp.

    The converged reference is our tracer at 16 x 16 samples per pixel; it is
    cross-checked against POV-Ray at the same sampling (the difference is
    recorded as the 'povray' point at 16). Mitsuba renders direct light only, so
    its errors are against our local shading at 16 x 16. Reference times come
    from the disk cache when the result does (they are the times measured when
    it was computed, on this machine), and say so.
    """
    out = []
    conv = stack_rgb(render(scene, samples=EVT_CONVERGED))
    for k in EVT_SAMPLES:
        t0 = time.perf_counter()
        img = stack_rgb(render(scene, samples=k))
        out.append({"renderer": "ours", "samples": k, "seconds": time.perf_counter() - t0,
                    "error": float(np.sqrt(np.mean((img - conv) ** 2)))})
    if "povray" in wanted and refs.ok("povray"):
        from raycheck.exporters.povray import to_sdl
        from raycheck.reference import povray

        if not to_sdl(scene).mismatches:
            for k in EVT_SAMPLES + (EVT_CONVERGED,):
                r = povray.render(scene, samples=k, no_cache=options.no_cache)
                out.append({"renderer": "povray", "samples": k, "seconds": r.wall_time, "cached": bool(r.cached),
                            "error": float(np.sqrt(np.mean((stack_rgb(r.frame) - np.clip(conv, 0, 1)) ** 2)))})
    # Mitsuba's point lights always fall off as 1/d^2; only at 1 spp can that be
    # undone per pixel, so a curve over sample counts needs inverse-square lights.
    inverse_square = all(l.falloff == "inverse_square" for l in scene.lights)
    if "mitsuba" in wanted and refs.ok("mitsuba") and scene.camera.square_pixels and inverse_square:
        from raycheck.reference import mitsuba

        exp = mitsuba.export(scene, shading="local")
        if not _direct_blockers(exp) and not any(e > 0 for e in exp.tessellation_error.values()):
            plan = make_plan(scene)
            plan.reflection = plan.refraction = False
            conv_local = stack_rgb(render(scene, samples=EVT_CONVERGED, plan=plan))
            for k in EVT_SAMPLES:
                r = mitsuba.render_direct(scene, spp=k * k, no_cache=options.no_cache)
                out.append({"renderer": "mitsuba", "samples": k, "seconds": r.wall_time, "cached": bool(r.cache_hit),
                            "error": float(np.sqrt(np.mean((stack_rgb(r.frame) - conv_local) ** 2)))})
    return out


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, (float, np.floating)):
        v = float(x)
        return v if np.isfinite(v) else (1e300 if v > 0 else (-1e300 if v < 0 else 0.0))
    return x


# ---- whole suites --------------------------------------------------------------------


def _provenance(options: SuiteOptions, refs: _Refs) -> dict:
    prov = {"python": platform.python_version(), "numpy": np.__version__, "platform": platform.platform(),
            "cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
            "settings": {"strict": options.strict, "cache": not options.no_cache,
                         "tracer": options.tracer_cmd or "raycheck (built in)"}}
    for name in REFERENCES:
        if name in refs.status and refs.ok(name):
            mod = _module(name)
            entry = {"version": mod.version()}
            if name == "povray":
                entry["sandbox"] = " ".join(str(x) for x in mod.sandbox_status())
            else:
                entry["variant"] = mod.select_variant()[0]
            prov[name] = entry
        else:
            prov[name] = None
    return prov


def _run_one(args):
    path, options = args
    try:
        return run_scene(Path(path), options)
    except RaycheckError as e:
        return _failed_record(path, str(e))


def _lost_record(args, why: str, *, status: str = "error") -> dict:
    """The record of a scene whose worker died twice, or whose run raised: ERROR."""
    return _failed_record(args[0], why, status=status)


def _failed_record(path, why: str, *, status: str = "fail") -> dict:
    return {"name": Path(path).stem, "file": str(path), "status": status, "error": why,
            "gates": [{"name": "run", "reference": "", "status": status, "why": why}],
            "left_out": [], "references": {}, "images": {}, "metrics": {}, "timings": {},
            "error_vs_time": [], "plan": {"runs": [], "left_out": []}, "outlier": None, "description": ""}


def run_suite(paths: list[Path], options: SuiteOptions, *, jobs: int = 1,
              progress: Callable[[int, int, dict], None] | None = None, executor=None, on_event=None) -> dict:
    """Run every scene; returns the results record (reports/html.py documents it)."""
    # Bad input stops the run before anything is rendered (exit status 2).
    for p in paths:
        load_scene(p)
    refs = _Refs(options.references)
    t0 = time.perf_counter()
    # Where the scenes run: reports.executors (inline, local pool, Dask); results in scene order.
    from .executors import make_executor

    done = [0]

    def events(kind, key, info):
        if on_event:
            on_event(kind, key, info)
        if kind == "done" and progress:
            done[0] += 1
            progress(done[0], len(paths), info["result"])

    own = executor is None
    executor = executor or make_executor(None, jobs=jobs if len(paths) > 1 else 1)
    try:
        scenes = executor.map(_run_one, [(str(p), options) for p in paths], keys=[p.stem for p in paths],
                              lost=_lost_record, on_event=events)
    finally:
        if own:
            executor.close()
    counts = {"pass": 0, "fail": 0, "skip": 0}
    for s in scenes:
        for g in s["gates"]:
            counts[g["status"]] = counts.get(g["status"], 0) + 1
    missing_needed = [s["name"] for s in scenes for g in s["gates"] if g["status"] == "skip"
                      and "is missing" in g.get("why", "")]
    exit_status = 1 if counts["fail"] else (3 if counts.get("error") else 0)
    if options.strict and missing_needed and exit_status == 0:
        exit_status = 3
    summary = {"scenes": len(scenes), "passed": sum(s["status"] == "pass" for s in scenes),
               "failed": sum(s["status"] == "fail" for s in scenes),
               "skipped": sum(s["status"] == "skip" for s in scenes), "gates": counts,
               "exit_status": exit_status, "seconds": time.perf_counter() - t0,
               "missing_references": sorted({r for s in scenes for r, i in s["references"].items()
                                             if i.get("status") == "missing"})}
    return {"raycheck_version": "0.1.0",
            "created": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "command": "raycheck " + " ".join(sys.argv[1:]) if sys.argv else "raycheck suite",
            "provenance": _provenance(options, refs), "summary": summary, "scenes": scenes}


# ---- command line ---------------------------------------------------------------------


def _print_progress(i, n, rec):
    failed = [f"{g['name']}[{g['reference']}]" for g in rec["gates"] if g["status"] == "fail"]
    extra = ("  fails: " + ", ".join(failed)) if failed else ""
    secs = sum(v for v in rec.get("timings", {}).values() if isinstance(v, (int, float)))
    print(f"[{i:>3}/{n}] {rec['name']:<28} {rec['status']:<5} {secs:6.1f} s{extra}", file=sys.stderr, flush=True)


def print_summary(results: dict):
    s = results["summary"]
    gates = s["gates"]
    print(f"{s['scenes']} scenes: {s['passed']} passed, {s['failed']} failed, {s['skipped']} skipped; "
          f"gates {gates.get('pass', 0)} passed, {gates.get('fail', 0)} failed, {gates.get('skip', 0)} skipped "
          f"in {s['seconds']:.1f} s")
    if s["missing_references"]:
        print("missing references: " + ", ".join(s["missing_references"]))
    for sc in results["scenes"]:
        for g in sc["gates"]:
            if g["status"] == "fail":
                val = "" if g.get("value") is None else f" {g['value']:.3g} > {g.get('threshold', 0):.3g}"
                print(f"FAIL {sc['name']}: {g['name']}[{g['reference']}]{val} {g.get('why', '')}".rstrip())


def _finish_outputs(results: dict, a) -> None:
    if a.json:
        _write_json(a.json, results)
    if getattr(a, "junit", None):
        from .formats import write_junit

        write_junit(results, a.junit)
    if getattr(a, "markdown", None):
        from .formats import write_markdown

        write_markdown(results, a.markdown)
    if a.report:
        from .html import write_html

        _write_json(Path(a.report) / "results.json", results)
        page = write_html(results, Path(a.report))
        print(f"report: {page}", file=sys.stderr)


def _write_json(path, obj):
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1))
    os.replace(tmp, p)


def _options(a) -> SuiteOptions:
    return SuiteOptions(strict=a.strict or os.environ.get("RAYCHECK_STRICT") == "1", no_cache=a.no_cache,
                        tracer_cmd=a.tracer, report_dir=Path(a.report) if a.report else None,
                        quiet=getattr(a, "quiet", False))


def run_suite_cli(a) -> int:
    paths = discover(a.paths, filter=a.filter)
    options = _options(a)
    if options.report_dir and (options.report_dir / "img").exists():
        import shutil

        shutil.rmtree(options.report_dir / "img")
    from . import runextras

    with runextras.running(a, len(paths)) as (ex, on_event):  # -j / --dask, and the progress display
        results = run_suite(paths, options, executor=ex, on_event=on_event)
    runextras.before_outputs(results, paths, a)  # --baseline / --fail-on-regression / --history
    print_summary(results)
    _finish_outputs(results, a)
    runextras.after_outputs(results, paths, a)  # --save-baseline, the report's history section
    return results["summary"]["exit_status"]


def run_compare_cli(a) -> int:
    path = Path(a.scene)
    options = _options(a)
    options.error_vs_time = False
    results = run_suite([path], options)
    sc = results["scenes"][0]
    print(f"{sc['name']}: {sc['status']}" + (f" (outlier: {sc['outlier']})" if sc.get("outlier") else ""))
    print(f"{'gate':<12} {'reference':<9} {'status':<6} {'value':>12} {'threshold':>12}  metric")
    for g in sc["gates"]:
        v = "" if g.get("value") is None else f"{g['value']:.4g}"
        t = "" if g.get("threshold") is None else f"{g['threshold']:.4g}"
        print(f"{g['name']:<12} {g['reference']:<9} {g['status']:<6} {v:>12} {t:>12}  {g.get('metric') or g.get('why', '')}")
    for item in sc["left_out"]:
        print(f"left out: {item['what']}: {item['why']}")
    for ref, info in sc["references"].items():
        if info.get("status") != "ran":
            print(f"{ref}: {info.get('status')}: {info.get('reason')}")
    _finish_outputs(results, a)
    return results["summary"]["exit_status"]
