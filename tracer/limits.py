"""Size checks against the documented limits table (``tracer.spec.LIMITS``).

Every check here runs before the thing it bounds is allocated:

- :func:`check_document` walks a parsed document before validation: nesting
  depth (a 250-deep CSG or 100,000-deep lists would otherwise overflow the
  recursive validator) and cycles (a recursive alias);
- :func:`check_render` runs at load time with the scene's own settings and
  again before a render with the caller's samples and AOVs: the output frame's
  bytes, the number of rays, the expected light-tree size, and whether the
  brightest possible radiance still fits the float32 that images store.

Each raises a one-line :class:`~tracer.errors.SceneError` naming the field.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .errors import SceneError
from .materials import DEFAULT_MATERIAL
from .spec import LIMITS

__all__ = ["check_document", "check_render", "frame_channels", "light_tree_nodes", "radiance_bound",
           "FLOAT32_MAX"]

FLOAT32_MAX = float(np.finfo(np.float32).max)


def check_document(doc: Any, *, file: str) -> None:
    """Refuse a parsed document that nests deeper than ``LIMITS['document_depth']``.

    Iterative, so it cannot overflow the stack itself; a cyclic structure (a
    recursive alias, or a dict that contains itself) is infinitely deep and
    is refused the same way.
    """
    limit = LIMITS["document_depth"]
    stack: list[tuple[Any, int, str]] = [(doc, 0, "")]
    while stack:
        obj, depth, path = stack.pop()
        if depth > limit:
            raise SceneError(file, _short(path), f"the document nests deeper than {limit} levels of lists and "
                                         f"mappings (CSG is limited to {LIMITS['csg_depth']} levels); "
                                         "flatten it")
        if isinstance(obj, dict):
            for k, v in obj.items():
                if isinstance(v, (dict, list)):
                    stack.append((v, depth + 1, f"{path}.{k}" if path else str(k)))
        elif isinstance(obj, list):
            for i, v in enumerate(obj):
                if isinstance(v, (dict, list)):
                    stack.append((v, depth + 1, f"{path}[{i}]"))


def _short(path: str) -> str:
    return path if len(path) <= 120 else f"{path[:60]}...{path[-50:]}"


def frame_channels(scene, aovs=None) -> int:
    """Channels of the output frame: 3 for RGB plus those of the AOV groups.

    ``aovs`` as :func:`tracer.render.render` takes it: None, "all", or names.
    """
    groups = {"Z": 1, "P": 3, "N": 3, "id": 1, "lit": len(scene.lights)}
    if aovs is None:
        return 3
    names = [a.strip() for a in aovs.split(",")] if isinstance(aovs, str) else list(aovs)
    chosen: set[str] = set()
    for a in names:
        if a == "all":
            chosen.update(groups)
        elif a in groups:
            chosen.add(a)
    return 3 + sum(groups[g] for g in chosen)


def light_tree_nodes(scene, *, bailout: float | None = None) -> float:
    """Expected worst-case light-tree nodes per primary ray.

    Each hit may spawn a reflected ray (weight x reflect) and a transmitted one
    (weight x transmit). A path ends at ``max_depth`` surface interactions or
    where its weight falls below ``bailout`` (POV-Ray's adc_bailout; taken from
    ``scene.render.adc_bailout`` where the scene has one, else 0). Worst case:
    the largest reflect and transmit of any material at every bounce. Counted
    over (reflections, transmissions) pairs, so O(max_depth^2).
    """
    if bailout is None:
        bailout = float(getattr(scene.render, "adc_bailout", 0.0) or 0.0)
    mats = list(scene.materials.values()) or []

    mats.append(DEFAULT_MATERIAL)
    r = max(m.reflect for m in mats)
    t = max(m.transmit for m in mats)
    depth = int(scene.render.max_depth)
    total = 0.0
    # Paths with i reflections and j transmissions: C(i + j, i) of them, weight r^i t^j.
    for n in range(depth):  # n = bounces before this node
        for i in range(n + 1):
            j = n - i
            if (i and r == 0.0) or (j and t == 0.0):
                continue
            w = _power(r, i) * _power(t, j)
            if bailout > 0.0 and w < bailout:
                continue
            total += math.comb(n, i)
        if total > 1e30:
            break
    return total


def _power(x: float, k: int) -> float:
    try:
        return x ** k
    except OverflowError:
        return math.inf


def radiance_bound(scene) -> tuple[float, str]:
    """An upper bound on any pixel's radiance, and the field that dominates it.

    ambient x colour x ambient_light plus, per light, its colour x (diffuse x
    colour + specular), summed over the light tree with weight
    reflect + transmit x colour per bounce, plus the background. Lights with
    inverse-square falloff are counted at distance 1.
    """
    mats = list(scene.materials.values())

    mats.append(DEFAULT_MATERIAL)
    amb = max(scene.render.ambient_light)
    lights = sum(max(l.color) for l in scene.lights)
    emit = 0.0
    weight = 0.0
    for m in mats:
        c = max(m.color)
        emit = max(emit, m.ambient * c * amb + lights * (m.diffuse * c + m.specular))
        weight = max(weight, m.reflect + m.transmit * max(1.0, c))
    depth = int(scene.render.max_depth)
    series = float(depth) if weight <= 1.0 else sum(_power(weight, k) for k in range(depth))
    bound = max(scene.render.background) + emit * series
    # The field most likely to blame: the largest value among the inputs.
    candidates = [(max(l.color), f"lights[{i}].color") for i, l in enumerate(scene.lights)]
    candidates += [(max(v), f"render.{k}") for k, v in (("ambient_light", scene.render.ambient_light),
                                                         ("background", scene.render.background))]
    for name, m in scene.materials.items():
        candidates += [(max(m.color), f"materials.{name}.color")]
        candidates += [(getattr(m, k), f"materials.{name}.{k}") for k in ("ambient", "diffuse", "specular",
                                                                           "reflect", "transmit")]
    field = max(candidates)[1] if candidates else "lights"
    return bound, field


def check_render(scene, *, samples: int | None = None, aovs=None) -> None:
    """Refuse, before any allocation, a render past the limits table.

    Parameters
    ----------
    scene : Scene
    samples : int, optional
        k of k x k rays per pixel; default the scene's.
    aovs : None, "all" or names, optional
        The AOV groups the render will keep (for the frame's size).

    Raises
    ------
    SceneError
        Naming ``camera.resolution``, ``render.samples``, ``render.max_depth`` or
        the brightest value, with the limit.
    """
    file = scene.source
    nc, nr = scene.camera.resolution
    pixels = int(nc) * int(nr)
    k = int(samples or scene.render.samples)
    channels = frame_channels(scene, aovs)
    frame = pixels * channels * 8
    if frame > LIMITS["frame_bytes"]:
        raise SceneError(file, "camera.resolution",
                         f"the frame would take {frame / 2**30:.2f} GiB ({nc}x{nr} pixels x {channels} channels "
                         f"x 8 bytes), above the limit of {LIMITS['frame_bytes'] / 2**30:g} GiB; lower the "
                         "resolution or ask for fewer AOVs")
    rays = pixels * k * k
    if rays > LIMITS["rays"]:
        raise SceneError(file, "render.samples", f"{nc}x{nr} pixels x {k}x{k} samples is {rays} rays, above the "
                                                 f"limit of {LIMITS['rays']}; lower samples or the resolution")
    tree = light_tree_nodes(scene)
    if tree > LIMITS["light_tree_nodes"]:
        raise SceneError(file, "render.max_depth",
                         f"reflection and refraction would make up to {tree:.3g} light-tree nodes per ray "
                         f"(limit {LIMITS['light_tree_nodes']}); lower max_depth or the reflect/transmit "
                         "coefficients")
    if rays * tree > LIMITS["trace_work"]:
        raise SceneError(file, "render.max_depth",
                         f"{rays} rays x {tree:.3g} light-tree nodes per ray is above the work limit of "
                         f"{LIMITS['trace_work']:.3g}; lower max_depth, samples or the resolution")
    bound, field = radiance_bound(scene)
    if not bound <= FLOAT32_MAX:
        raise SceneError(file, field, f"the radiance could reach {bound:.3g}, beyond float32's largest value "
                                      f"{FLOAT32_MAX:.3g} that images store; lower the light and material values")
