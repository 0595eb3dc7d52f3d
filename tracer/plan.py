"""The render plan: which stages a scene needs, and which it can leave out.

Before tracing, raycheck derives from the scene which machinery can change
the image. A stage is left out only when it provably contributes nothing:

- shadow feelers towards a light that nothing can block (a scene of a single
  convex solid or a single plane cannot shadow itself), and at hit points
  whose material has no diffuse and no specular term;
- reflection rays where no material reflects, refraction rays where none
  transmits;
- the t-list (CSG) machinery where there is no CSG node, the quartic solver
  where there is no torus, the triangle tests where there is no mesh;
- AOV channels nobody asked for.

``raycheck plan SCENE`` prints the plan; tests render each scene with the plan
and with every stage forced on and require identical images.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .scene import Scene

__all__ = ["Plan", "make_plan"]


@dataclass
class Plan:
    """What a render runs.

    Attributes
    ----------
    feel_lights : list of bool
        Per light: trace shadow feelers towards it.
    shade_only_lit_terms : bool
        Skip feelers at hit points whose material has no diffuse/specular term.
    reflection, refraction : bool
        Trace reflected / refracted rays at all.
    csg, torus, mesh : bool
        Which intersection machinery the scene contains.
    aovs : tuple of str
        AOV groups to compute (subset of Z, P, N, id, lit).
    left_out : list of (stage, reason)
    runs : list of (stage, reason)
    """

    feel_lights: list[bool]
    shade_only_lit_terms: bool = True
    reflection: bool = True
    refraction: bool = True
    csg: bool = True
    torus: bool = True
    mesh: bool = True
    aovs: tuple[str, ...] = ()
    left_out: list[tuple[str, str]] = field(default_factory=list)
    runs: list[tuple[str, str]] = field(default_factory=list)

    def as_dict(self) -> dict:
        return {"runs": [{"stage": s, "why": w} for s, w in self.runs],
                "left_out": [{"stage": s, "why": w} for s, w in self.left_out]}

    def text(self) -> str:
        lines = ["runs:"] + [f"  {s}: {w}" for s, w in self.runs]
        lines += ["left out:"] + ([f"  {s}: {w}" for s, w in self.left_out] or ["  nothing"])
        return "\n".join(lines)


AOV_GROUPS = ("Z", "P", "N", "id", "lit")


def _can_self_shadow(node) -> bool:
    if node.is_csg:
        return True
    if node.shape == "tapered_cylinder":
        return node.params["open"]
    return node.shape in ("torus", "mesh")


def make_plan(scene: Scene, *, aovs: tuple[str, ...] = (), full: bool = False) -> Plan:
    """Derive the plan of a scene.

    Parameters
    ----------
    aovs : tuple of str
        Requested AOV groups (Z, P, N, id, lit).
    full : bool
        Run every stage (the reference the omission tests compare against).
    """
    objs = scene.objects
    leaves = scene.leaves()
    mats = [l.material for l in leaves if l.material is not None]  # every leaf has one (the builder's default)
    lit_terms = any(m.diffuse > 0 or m.specular > 0 for m in mats)
    blockable = len(objs) > 1 or any(_can_self_shadow(o) for o in objs)
    runs: list[tuple[str, str]] = []
    left: list[tuple[str, str]] = []
    feel = []
    want_lit = "lit" in aovs
    for k, _light in enumerate(scene.lights):
        if full or (blockable and (lit_terms or want_lit)):
            feel.append(True)
            runs.append((f"shadow feelers to light {k}", "objects can block it"))
        else:
            feel.append(False)
            why = ("a single convex object or plane cannot shadow itself" if not blockable
                   else "no material has a diffuse or specular term")
            left.append((f"shadow feelers to light {k}", why))
    if not scene.lights:
        left.append(("shadow feelers", "the scene has no lights"))
    reflection = full or any(m.reflect > 0 for m in mats)
    refraction = full or any(m.transmit > 0 for m in mats)
    (runs if reflection else left).append(
        ("reflection rays", "a material reflects" if reflection else "no material reflects"))
    (runs if refraction else left).append(
        ("refraction rays", "a material transmits" if refraction else "no material transmits"))
    csg = any(o.is_csg for o in objs)
    torus = any(l.shape == "torus" for l in leaves)
    mesh = any(l.shape == "mesh" for l in leaves)
    (runs if csg else left).append(("CSG t-lists", "the scene has CSG nodes" if csg else "no CSG node"))
    (runs if torus else left).append(("quartic solver", "the scene has a torus" if torus else "no torus"))
    (runs if mesh else left).append(("triangle tests", "the scene has a mesh" if mesh else "no mesh"))
    ext = scene.render.extents
    runs.append(("extents", "bounding boxes cull rays")) if ext else left.append(
        ("extents", "render.extents is false"))
    for g in AOV_GROUPS:
        if g in aovs:
            runs.append((f"AOV {g}", "requested"))
        else:
            left.append((f"AOV {g}", "not requested"))
    return Plan(feel_lights=feel, shade_only_lit_terms=not full, reflection=reflection, refraction=refraction,
                csg=csg, torus=torus, mesh=mesh, aovs=tuple(aovs), left_out=left, runs=runs)
