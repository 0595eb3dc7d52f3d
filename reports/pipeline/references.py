"""Stage 4, references: the questions each planned reference answers, on exactly our rays.

POV-Ray's ``trace()`` and Mitsuba's AOVs for the pixel-centre primary rays,
both renderers' shadow rays from *our* hit points, POV-Ray's native CSG
along sampled rays, POV-Ray's lights-on/off renders, and shaded renders
where the plan gates shading. Only what the plan's gates need is computed.
A reference that crashes or times out is recorded (status ``error``); the
scene is then ERROR.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from raycheck.tracer import primary_rays
from raycheck.tracer.errors import ReferenceFailed, ReferenceMissing
from raycheck.tracer.imageio import stack_rgb

from .ours import OursOutput, local_render
from .plan import ScenePlan, reference_module

__all__ = ["RefData", "reference_module", "query_references", "TLIST_RAYS"]

TLIST_RAYS = 48  # sampled pixel rays per CSG object for the t-list gate
POVRAY_PARALLEL = 4  # a scene's independent POV-Ray (and Mitsuba) processes at once (see _povray)


@dataclass
class RefData:
    """What one reference answered. Arrays have shape (rows, cols[, 3|L])."""

    name: str
    info: dict = field(default_factory=dict)       # status, reason, version, mismatches, seconds, times, ...
    frame: dict | None = None                       # the oracle frame (Z, P, N[, Ns], id)
    occluded: np.ndarray | None = None              # (rows, cols, L) bool
    onoff: dict | None = None                       # shadows_on_off renders
    tlists: dict | None = None                      # ours_lists, ref_lists, step
    shaded: np.ndarray | None = None                # the reference's shaded render, linear RGB
    shaded_ours: np.ndarray | None = None           # what it is compared with (ours full or local)
    shaded_gated: bool = False
    allowed: np.ndarray | None = None               # extra allowed position error, world units
    exact: np.ndarray | None = None                 # pixels whose object the reference represents exactly
    exceeds_one: bool = False
    whitted: np.ndarray | None = None               # Mitsuba's Whitted render (shading_whitted), linear RGB


def _hit_points(ours: dict):
    if not all(k in ours for k in ("id", "P.X", "P.Y", "P.Z", "N.X", "N.Y", "N.Z")):
        return None
    hit = np.asarray(ours["id"]).ravel() >= 0
    pts = np.stack([np.asarray(ours[f"P.{c}"], float).ravel() for c in "XYZ"], -1)
    nrm = np.stack([np.asarray(ours[f"N.{c}"], float).ravel() for c in "XYZ"], -1)
    return hit, pts, nrm


def _occluded(scene, ours, oracle, timings):
    hp = _hit_points(ours)
    if hp is None or not scene.lights:
        return None
    hit, pts, nrm = hp
    occ = np.zeros((hit.size, len(scene.lights)), bool)
    t0 = time.perf_counter()
    if hit.any():
        occ[hit] = oracle(pts[hit], nrm[hit])
    timings["shadow_oracle_s"] = time.perf_counter() - t0
    return occ.reshape(np.asarray(ours["id"]).shape + (len(scene.lights),))


def _pov_frame(res: dict, d: np.ndarray, shape) -> dict:
    hit = np.asarray(res["hit"], bool)
    dl = np.linalg.norm(d, axis=1)
    frame = {"Z": np.where(hit, np.asarray(res["t"], float) * dl, np.inf).reshape(shape),
             "id": np.where(hit, res["object"], -1).reshape(shape)}
    for i, c in enumerate("XYZ"):
        frame[f"P.{c}"] = np.where(hit, res["P"][:, i], 0.0).reshape(shape)
        frame[f"N.{c}"] = np.where(hit, res["N"][:, i], 0.0).reshape(shape)
    return frame


def _povray(scene, plan: ScenePlan, ours: OursOutput, task, data: RefData):
    from concurrent.futures import ThreadPoolExecutor

    from raycheck.reference import povray

    rp = plan.references[data.name]
    no_cache = task.options.no_cache
    data.info.update(version=povray.version(), mismatches=list(rp.export_notes))
    t = data.info.setdefault("times", {})
    o, d = primary_rays(scene)
    nc, nr = scene.camera.resolution
    # The scene's POV-Ray runs that do not depend on each other (the trace() oracle, the
    # lights-on/off renders, the shaded render) run as separate processes at the same time:
    # each spends much of its life starting up and parsing (about 0.65 s) on one core, so one
    # after another they left the machine idle (issue 18). Each time below is its own run's
    # wall clock, and they overlap.
    with ThreadPoolExecutor(POVRAY_PARALLEL, thread_name_prefix="raycheck-povray") as pool:
        def timed(key, fn, *args, **kw):
            def run():
                t0 = time.perf_counter()
                r = fn(*args, **kw)
                t[key] = t.get(key, 0.0) + time.perf_counter() - t0
                return r
            return pool.submit(run)

        f_trace = timed("trace_oracle_s", povray.trace_oracle, scene, o, d, no_cache=no_cache)
        f_onoff = None
        if "shadows_on_off" in rp.gates:
            f_onoff = (timed("shadows_on_off_s", povray.render, dataclasses.replace(scene, lights=[]),
                             no_cache=no_cache),
                       [(timed("shadows_on_off_s", povray.render, dataclasses.replace(scene, lights=[light]),
                               shadowless=True, no_cache=no_cache),
                         timed("shadows_on_off_s", povray.render, dataclasses.replace(scene, lights=[light]),
                               no_cache=no_cache)) for light in scene.lights])
        f_shade = None
        if "shading" in rp.gates:
            f_shade = timed("render_wall_s", povray.render, scene, samples=1, no_cache=no_cache)
        if "shadows" in rp.gates:  # from our hit points: needs nothing of the above
            data.occluded = _occluded(scene, ours.frame,
                                      lambda p, n: povray.shadow_oracle(scene, p, no_cache=no_cache), t)
        data.frame = _pov_frame(f_trace.result(), d, (nr, nc))
        if f_onoff is not None:
            dark, lights = f_onoff
            data.onoff = {"dark": stack_rgb(dark.result().frame),
                          "lights": [(stack_rgb(a.result().frame), stack_rgb(b.result().frame)) for a, b in lights]}
        if "csg_tlists" in rp.gates and "id" in ours.frame:
            t0 = time.perf_counter()
            data.tlists = _tlists(scene, ours.frame, data.frame, (o, d), task, objects=plan.tlist_objects)
            t["tlist_oracle_s"] = time.perf_counter() - t0
        if f_shade is not None:
            r = f_shade.result()
            t.update(parse_s=r.parse_time, trace_s=r.trace_time)
            data.shaded = stack_rgb(r.frame)
            data.shaded_gated = True
            data.exceeds_one = bool(getattr(r, "exceeds_one", False))
            if all(c in ours.frame for c in "RGB"):
                data.shaded_ours = stack_rgb(ours.frame)


def _tlists(scene, ours, frame, rays, task, *, objects):
    from raycheck.reference import povray
    from raycheck.tracer import object_tlists

    o, d = rays
    tlister = getattr(task.tracer, "tlists", None) or (lambda sc, oo, dd, j: object_tlists(sc, oo, dd, j))
    rng = np.random.default_rng(1234)
    ours_lists, ref_lists, steps = {}, {}, {}
    for j in objects:
        pix = np.nonzero((np.asarray(ours["id"]).ravel() == j) | (np.asarray(frame["id"]).ravel() == j))[0]
        if len(pix) == 0:
            continue
        pick = np.sort(rng.choice(pix, size=min(TLIST_RAYS, len(pix)), replace=False))
        ref_lists[j] = povray.tlist_oracle(scene, o[pick], d[pick], j, no_cache=task.options.no_cache)["intervals"]
        ours_lists[j] = tlister(scene, o[pick], d[pick], j)
        steps[j] = 1e-4 / np.linalg.norm(d[pick], axis=1)
    return {"ours_lists": ours_lists, "ref_lists": ref_lists, "step": steps}


def _mitsuba(scene, plan: ScenePlan, ours: OursOutput, task, data: RefData):
    from concurrent.futures import ThreadPoolExecutor

    from raycheck.reference import mitsuba

    rp = plan.references[data.name]
    no_cache = task.options.no_cache
    data.info.update(version=mitsuba.version(), mismatches=list(rp.export_notes),
                     variant=mitsuba.select_variant()[0])
    t = data.info.setdefault("times", {})
    # Each Mitsuba call is a worker process of its own (reference.mitsuba), and these four do not
    # depend on each other: they run at the same time, as the POV-Ray runs do (_povray).
    with ThreadPoolExecutor(POVRAY_PARALLEL, thread_name_prefix="raycheck-mitsuba") as pool:
        def timed(fn, *args, **kw):
            def run():
                t0 = time.perf_counter()
                return fn(*args, **kw), time.perf_counter() - t0
            return pool.submit(run)

        f_aov = timed(mitsuba.render_aov, scene, no_cache=no_cache)
        f_whitted = timed(mitsuba.render_whitted, scene, no_cache=no_cache) if "shading_whitted" in rp.gates else None
        f_direct = timed(mitsuba.render_direct, scene, spp=1, no_cache=no_cache)
        if "shadows" in rp.gates:  # from our hit points
            data.occluded = _occluded(scene, ours.frame,
                                      lambda p, n: mitsuba.shadow_oracle(scene, p, normals=n, no_cache=no_cache), t)
        data.frame, t["aov_s"] = f_aov.result()
        if f_whitted is not None:
            w, t["whitted_wall_s"] = f_whitted.result()
            t["whitted_trace_s"] = w.trace_time
            data.whitted = stack_rgb(w.frame)
        try:
            r, t["direct_wall_s"] = f_direct.result()
        except (ReferenceFailed, ReferenceMissing) as e:
            if "shading" in rp.gates:
                raise
            data.info["direct_render"] = f"not rendered: {e}"
            r = None
    ids = np.asarray(data.frame["id"])
    tess = np.zeros(len(scene.objects) + 1)
    for j, err in rp.tessellation_error.items():
        tess[j] = err
    per_pixel = tess[np.where(ids >= 0, ids, len(scene.objects))]
    data.allowed = 2.0 * per_pixel
    # Normals (and shadows) of tessellated objects are only as good as their facets: judge exact objects only.
    data.exact = per_pixel == 0
    if r is None:
        return
    # The direct-light render: gated where the plan says it is exact, and shown whenever Mitsuba rendered.
    t["direct_trace_s"] = r.trace_time
    data.shaded = stack_rgb(r.frame)
    if "shading" in rp.gates:
        data.shaded_gated = True
        if rp.shading == "full":  # the scene has only direct light: the tracer's own image is its local terms
            if all(c in ours.frame for c in "RGB"):
                data.shaded_ours = stack_rgb(ours.frame)
        else:
            data.shaded_ours = stack_rgb(local_render(scene, task.tracer))
    else:
        data.info["direct_render"] = "shown, not gated (see left out)"


def query_references(scene, plan: ScenePlan, ours: OursOutput, task) -> dict:
    """name -> RefData for every planned reference (missing ones carry status 'missing')."""
    out = {}
    for name, rp in plan.references.items():
        data = RefData(name, {"status": "ran", "reason": "", "version": "", "mismatches": [], "seconds": 0.0})
        out[name] = data
        if not rp.available:
            data.info.update(status="missing", reason=rp.reason)
            continue
        t0 = time.perf_counter()
        try:
            (_povray if name == "povray" else _mitsuba)(scene, plan, ours, task, data)
        except ReferenceMissing as e:
            data.info.update(status="missing", reason=str(e))
            data.frame = None
        except ReferenceFailed as e:
            data.info.update(status="error", reason=str(e))
            data.frame = None
        data.info["seconds"] = time.perf_counter() - t0
    return out
