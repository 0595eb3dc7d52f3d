"""Stage 2, plan: which references and gates a scene needs, from declared facts only.

The facts are the scene's (lights, CSG objects, square pixels, materials),
the options', the tracer's declared capabilities, and the exports' structured
results: POV-Ray's list of mismatches (empty: the SDL is faithful) and
Mitsuba's ``direct_light_exact`` and ``tessellation_error``. Nothing here
matches message text. Everything a scene does not get is recorded in
``left_out`` with the reason.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from raycheck.tracer.errors import RaycheckError

from .model import REFERENCES, SceneTask
from .tracer_contract import unsupported

__all__ = ["RefPlan", "ScenePlan", "make_scene_plan", "probe_references", "only_direct_light"]

GEOMETRY = ("hits", "objects", "positions", "depth", "normals")



def reference_module(name):
    """The runner module of reference ``name`` ("povray" or "mitsuba"), imported on first use:
    importing Mitsuba costs seconds, and a plan that needs no reference must not pay it."""
    if name == "povray":
        from raycheck.reference import povray

        return povray
    from raycheck.reference import mitsuba

    return mitsuba


@dataclass
class RefPlan:
    """One reference's part of a plan. ``gates`` are the gates it needs; ``available`` False makes them INCOMPLETE."""

    name: str
    available: bool = True
    reason: str = ""
    gates: list = field(default_factory=list)
    export_notes: list = field(default_factory=list)   # the export's own list of what it does not express
    tessellation_error: dict = field(default_factory=dict)
    shading: str = ""          # povray: 'full'; mitsuba: 'local' (ours local) or 'full' (scene has only direct light)


@dataclass
class ScenePlan:
    references: dict = field(default_factory=dict)  # name -> RefPlan
    left_out: list = field(default_factory=list)    # {"what", "why"}
    unsupported: list = field(default_factory=list)  # what the tracer declares it lacks
    precision: str = "float64"
    external: bool = False
    tlists: bool = False
    tlist_objects: list = field(default_factory=list)  # CSG objects whose t-lists POV-Ray's oracle can give
    error_vs_time: bool = False


def _union_with_mesh(node) -> bool:
    """A union with a mesh leaf below it: merge cannot drop surfaces inside the mesh (no inside there)."""
    if not node.is_csg:
        return False
    if node.shape == "union" and any(l.shape == "mesh" for l in node.leaves()):
        return True
    return any(_union_with_mesh(c) for c in node.children)


def only_direct_light(scene) -> bool:
    """No mirror or glass material: a full render is the sum of its local terms."""
    return all(l.material is None or (l.material.reflect == 0 and l.material.transmit == 0) for l in scene.leaves())


def probe_references(wanted) -> dict:
    """Availability of each reference: name -> (ok, reason). Probed once per run, in the parent process."""

    out = {}
    for name in wanted:
        try:
            out[name] = tuple(reference_module(name).available())
        except ImportError as e:  # the reference's Python package is missing
            out[name] = (False, f"cannot import its runner ({e})")
    return out


def make_scene_plan(scene, task: SceneTask, *, available: dict) -> ScenePlan:
    """The scene's plan. ``available`` is ``probe_references``' answer."""
    opts = task.options
    plan = ScenePlan(external=bool(opts.tracer_cmd) and task.tracer is None)
    caps = task.caps
    if caps is not None:
        plan.precision = getattr(caps, "precision", "float64")
        plan.unsupported = list(unsupported(scene, caps))
    left = plan.left_out
    asked = (scene.suite or {}).get("references") or REFERENCES
    wanted = [r for r in opts.references if r in asked]
    for r in REFERENCES:
        if r not in wanted:
            left.append({"what": r, "why": "not requested for this scene"})
    if "mitsuba" in wanted and not scene.camera.square_pixels:
        wanted.remove("mitsuba")
        left.append({"what": "mitsuba", "why": "Mitsuba's camera has square pixels only; this scene's are not"})
    csg = any(ob.is_csg for ob in scene.objects)
    if not scene.lights:
        left.append({"what": "shadows gates", "why": "the scene has no lights"})
    if not csg:
        left.append({"what": "csg gates", "why": "the scene has no CSG object"})
    plan.tlist_objects = [j for j, ob in enumerate(scene.objects) if ob.is_csg and not _union_with_mesh(ob)]
    plan.tlists = bool(plan.tlist_objects) and not plan.external
    if csg and plan.external:
        left.append({"what": "csg_tlists gate", "why": "an external tracer reports no t-lists"})
    elif csg and len(plan.tlist_objects) < sum(ob.is_csg for ob in scene.objects):
        left.append({"what": "csg_tlists of CSG objects with a union holding a mesh",
                     "why": "the t-list oracle writes union as merge, but a mesh is standalone triangles with no "
                            "inside there, so POV-Ray's trace() would report crossings inside the solid"})
    plan.error_vs_time = bool(opts.error_vs_time and (scene.suite or {}).get("error_vs_time")
                              and task.tracer is None and not opts.tracer_cmd)
    if (scene.suite or {}).get("error_vs_time") and not opts.error_vs_time:
        left.append({"what": "error against run time",
                     "why": "a report's plot, measured with --report or --error-vs-time"})

    for ref in wanted:
        ok, why = available.get(ref, (False, "not probed"))
        rp = RefPlan(ref, bool(ok), "" if ok else str(why))
        rp.gates = list(GEOMETRY)
        if scene.lights:
            rp.gates.append("shadows")
            if ref == "povray":
                rp.gates.append("shadows_on_off")
        if csg:
            rp.gates.append("csg")
            if ref == "povray" and plan.tlists:
                rp.gates.append("csg_tlists")
        if ok:
            try:
                _plan_shading(scene, plan, rp)
            except RaycheckError as e:  # a failed export: the comparison cannot run
                rp.available = False
                rp.reason = f"the {ref} export failed: {e}"
                if "shading" not in rp.gates:
                    rp.gates.append("shading")
        plan.references[ref] = rp
    return plan


def _plan_shading(scene, plan: ScenePlan, rp: RefPlan) -> None:
    if rp.name == "povray":
        from raycheck.exporters.povray import to_sdl

        rp.export_notes = list(to_sdl(scene).mismatches)
        if rp.export_notes:
            plan.left_out.append({"what": "povray shading gate", "why": "the POV-Ray export is not faithful: "
                                  + "; ".join(rp.export_notes)})
        else:
            rp.gates.append("shading")
            rp.shading = "full"
        return
    from raycheck.reference import mitsuba

    exp = mitsuba.export(scene)
    rp.export_notes = list(exp.mismatches)
    rp.tessellation_error = dict(exp.tessellation_error)
    _plan_whitted(scene, plan, rp, exp)
    local = mitsuba.export(scene, shading="local")
    reasons = []
    exact = getattr(local, "direct_light_exact", None)
    if exact is None:  # an exporter without the structured flag: nothing is claimed exact
        reasons.append("the Mitsuba export states no direct_light_exact flag")
    elif not exact:
        reasons += list(getattr(local, "direct_light_blockers", []) or ["the direct-light export is not exact"])
    if any(e > 0 for e in exp.tessellation_error.values()):
        reasons.append("some objects are tessellated for Mitsuba (their shading normals and silhouettes differ)")
    if plan.external and not only_direct_light(scene):
        reasons.append("an external tracer renders full shading only, and this scene has mirrors or glass; "
                       "Mitsuba renders direct light only")
    if reasons:
        plan.left_out.append({"what": "mitsuba shading gate", "why": "; ".join(reasons)})
        return
    rp.gates.append("shading")
    rp.shading = "full" if plan.external else "local"


def _plan_whitted(scene, plan: ScenePlan, rp: RefPlan, exp) -> None:
    """Mirrors and glass: gate the whole light tree against Mitsuba's Whitted render where its geometry is exact."""
    leaves = [l.material for l in scene.leaves() if l.material is not None]
    if not any(m.reflect > 0 or m.transmit > 0 for m in leaves):
        return
    if any(e > 0 for e in exp.tessellation_error.values()):
        plan.left_out.append({"what": "mitsuba shading_whitted gate",
                              "why": "some objects are tessellated for Mitsuba (their shading normals and "
                                     "silhouettes differ)"})
        return
    rp.gates.append("shading_whitted")
