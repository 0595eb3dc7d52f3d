"""One ray, explained: t-lists, the nearest hit and the light tree (``raycheck probe``)."""

from __future__ import annotations

import numpy as np

from .engine import Engine, _Csg
from .plan import make_plan
from .scene import Scene
from .shading import Integrator

__all__ = ["probe_ray", "pixel_ray"]


def pixel_ray(scene: Scene, row: int, col: int) -> tuple[np.ndarray, np.ndarray]:
    """The pixel-centre primary ray of image row ``row`` (0 at the top), column ``col``."""
    d = scene.camera.directions(np.array([col + 0.5]), np.array([row + 0.5]))[0]
    return np.asarray(scene.camera.eye, float), d


def _intervals(tl) -> list:
    return [[float(a), float(b)] for a, b in tl.intervals(0)]


def _describe(eng: Engine, tree, node, o, d) -> dict:
    tl = eng.tlist(tree, o, d)
    out = {"name": node.name, "shape": node.shape, "intervals": _intervals(tl)}
    if isinstance(tree, _Csg):
        out["children"] = [_describe(eng, ct, cn, o, d) for ct, cn in zip(tree.children, node.children, strict=True)]
    return out


def probe_ray(scene: Scene, origin, direction) -> dict:
    """Everything raycheck knows about one world ray.

    Parameters
    ----------
    origin, direction : (3,) float
        The ray ``origin + t direction``; the direction is used as given.

    Returns
    -------
    dict
        ``ray``, ``objects`` (each with its t-list ``intervals`` and, for CSG
        nodes, the children's lists), ``hit`` (nearest, or None) and ``tree``
        (the light tree: each node's hit, ambient, per-light terms, children).
    """
    eng = Engine(scene, extents=False)
    o = eng.to_local(np.asarray(origin, float)[None])
    d = np.asarray(direction, float)[None].astype(eng.dtype)
    objects = [_describe(eng, ob.tree, ob.node, o, d) for ob in eng.objects]
    h = eng.intersect(o, d, t_min=0.0)
    hit = None
    if h.obj[0] >= 0:
        p, n, _ = eng.surface(h, o, d)
        hit = {"t": float(h.t[0]), "point": eng.to_world(p.astype(float))[0].tolist(),
               "normal": n[0].astype(float).tolist(), "object": int(h.obj[0]),
               "object_name": scene.objects[int(h.obj[0])].name}
    plan = make_plan(scene)
    integ = Integrator(eng, plan)
    root = {"kind": "primary", "children": []}
    integ.radiance(o, d, 1, record=[root])
    _add_rays(root, origin, direction)
    return {"ray": {"origin": [float(x) for x in origin], "direction": [float(x) for x in direction]},
            "objects": objects, "hit": hit, "tree": root, "rays": dict(integ.rays)}


def _add_rays(node, origin, direction):
    node.setdefault("origin", [float(x) for x in origin])
    node.setdefault("direction", [float(x) for x in direction])
