"""raycheck's tracer: the seed's Whitted ray tracer with CSG, vectorised with numpy.

Public API::

    from raycheck.tracer import load_scene, render, intersect_rays
    scene = load_scene("scene.yaml")
    frame = render(scene, aovs="all")          # dict of (rows, cols) arrays
"""

from .engine import Engine, intersect_rays, object_tlists
from .errors import RaycheckError, RenderError, SceneError, UsageError
from .plan import Plan, make_plan
from .render import RenderStats, primary_rays, render
from .scene import Camera, Light, Material, Node, RenderSettings, Scene, load_scene, scene_from_dict

__all__ = [
    "Camera", "Engine", "Light", "Material", "Node", "Plan", "RaycheckError", "RenderError", "RenderSettings",
    "RenderStats", "Scene", "SceneError", "UsageError", "intersect_rays", "load_scene", "make_plan",
    "object_tlists", "primary_rays", "render", "scene_from_dict",
]
