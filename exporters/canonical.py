"""The canonical JSON scene: a scene flattened for tracers written in any language.

Everything a tracer would otherwise have to derive from the YAML is spelled
out: every default filled in, each object's transform steps composed into
``world_from_object`` (4x4, row-major, acting on column vectors) with its
inverse, PLY/OBJ meshes resolved to vertex and index arrays, materials
resolved per leaf (CSG inheritance applied), the camera's orthonormal frame
u, v, n and the pixel mapping, and CSG as a tree. A tracer needs only a JSON
parser (docs/tracer-contract.md).

``to_canonical(scene)`` is a pure function of the scene model; the schema is
``canonical_schema()`` (``raycheck schema --canonical``).
"""

from __future__ import annotations

import json
import math

import numpy as np

from raycheck.tracer import transforms as tf
from raycheck.tracer.scene import CSG_OPS, PRIMITIVE_SHAPES, Material, Node, Scene

__all__ = ["FORMAT", "VERSION", "to_canonical", "to_json", "canonical_schema", "pixel_direction"]

FORMAT = "raycheck-canonical-scene"
VERSION = 1


def _vec(x) -> list[float]:
    return [float(v) for v in x]


def _mat(m: np.ndarray) -> list[list[float]]:
    return [[float(v) for v in row] for row in np.asarray(m, float)]


def _material(m: Material | None) -> dict | None:
    if m is None:
        return None
    return {"name": m.name, "color": _vec(m.color), "ambient": float(m.ambient), "diffuse": float(m.diffuse),
            "specular": float(m.specular), "shininess": float(m.shininess), "reflect": float(m.reflect),
            "transmit": float(m.transmit), "ior": float(m.ior)}


def _node(node: Node, top_index: int) -> dict:
    out = {"shape": node.shape, "name": node.name, "path": node.path, "object_index": top_index,
           "leaf_index": int(node.leaf_index),
           "parent_from_object": _mat(node.parent_from_object),
           "world_from_object": _mat(node.world_from_object),
           "object_from_world": _mat(tf.inverse(node.world_from_object)),
           "material": _material(node.material)}
    if node.shape == "tapered_cylinder":
        out["s"] = float(node.params["s"])
        out["open"] = bool(node.params["open"])
    elif node.shape == "torus":
        out["major_radius"] = float(node.params["major_radius"])
        out["minor_radius"] = float(node.params["minor_radius"])
    elif node.shape == "mesh":
        out["vertices"] = [_vec(v) for v in np.asarray(node.params["vertices"], float)]
        out["faces"] = [[int(i) for i in f] for f in np.asarray(node.params["faces"])]
    if node.is_csg:
        out["children"] = [_node(c, top_index) for c in node.children]
    return out


def pixel_direction(scene: Scene, col: float, row: float) -> np.ndarray:
    """The unnormalised primary direction (3,) through image position (col, row), row 0 at the top.

    Pixel centres are at ``(c + 0.5, i + 0.5)``; this restates the formula the
    canonical export spells out (``camera.pixel``), from the camera frame.
    """
    cam = scene.camera
    u, v, n = cam.frame()
    nc, nr = cam.resolution
    uc = cam.half_width * (2.0 * col / nc - 1.0)
    vr = cam.half_height * (1.0 - 2.0 * row / nr)
    return uc * u + vr * v - cam.distance * n


def _camera(scene: Scene) -> dict:
    cam = scene.camera
    u, v, n = cam.frame()
    nc, nr = cam.resolution
    d00 = pixel_direction(scene, 0.5, 0.5)
    dcol = (2.0 * cam.half_width / nc) * u
    drow = -(2.0 * cam.half_height / nr) * v
    return {"eye": _vec(cam.eye), "look_at": _vec(cam.look_at), "up": _vec(cam.up),
            "distance": float(cam.distance), "half_width": float(cam.half_width),
            "half_height": float(cam.half_height), "resolution": [int(nc), int(nr)],
            "square_pixels": bool(cam.square_pixels),
            "u": _vec(u), "v": _vec(v), "n": _vec(n),
            "pixel": {
                "formula": "dir(c, i) = u_c*u + v_r*v - distance*n, u_c = half_width*(2*(c+0.5)/N_C - 1), "
                           "v_r = half_height*(1 - 2*(i+0.5)/N_R); column c from the left, row i from the top; "
                           "dir is not normalised (t = 1 on the image plane); origin = eye",
                "dir_top_left_centre": _vec(d00),
                "dir_per_column": _vec(dcol),
                "dir_per_row": _vec(drow),
            }}


def to_canonical(scene: Scene) -> dict:
    """The canonical JSON document of a scene (plain dicts, lists and numbers; see canonical_schema())."""
    r = scene.render
    return {
        "format": FORMAT, "version": VERSION, "source": str(scene.source),
        "camera": _camera(scene),
        "render": {"samples": int(r.samples), "max_depth": int(r.max_depth), "background": _vec(r.background),
                   "ambient_light": _vec(r.ambient_light), "transparent_shadows": bool(r.transparent_shadows),
                   "precision": r.precision, "extents": bool(r.extents),
                   "adc_bailout": float(getattr(r, "adc_bailout", 0.0))},
        "lights": [{"index": k, "position": _vec(l.position), "color": _vec(l.color), "falloff": l.falloff}
                   for k, l in enumerate(scene.lights)],
        "materials": {name: _material(m) for name, m in scene.materials.items()},
        "objects": [_node(o, i) for i, o in enumerate(scene.objects)],
    }


def to_json(scene: Scene, *, indent: int | None = 1) -> str:
    """The canonical document as JSON text (numbers are finite: scenes hold no inf or NaN)."""
    return json.dumps(to_canonical(scene), indent=indent, allow_nan=False)


# ---- schema ---------------------------------------------------------------------------

_NUM = {"type": "number"}
_VEC3 = {"type": "array", "items": _NUM, "minItems": 3, "maxItems": 3}
_MAT4 = {"type": "array", "items": {"type": "array", "items": _NUM, "minItems": 4, "maxItems": 4},
         "minItems": 4, "maxItems": 4}


def canonical_schema() -> dict:
    """JSON Schema (draft 2020-12) of :func:`to_canonical`'s output."""
    material = {"type": "object", "additionalProperties": False,
                "required": ["name", "color", "ambient", "diffuse", "specular", "shininess", "reflect",
                             "transmit", "ior"],
                "properties": {"name": {"type": "string"}, "color": _VEC3,
                               "ambient": {"type": "number", "minimum": 0},
                               "diffuse": {"type": "number", "minimum": 0},
                               "specular": {"type": "number", "minimum": 0},
                               "shininess": {"type": "number", "exclusiveMinimum": 0},
                               "reflect": {"type": "number", "minimum": 0},
                               "transmit": {"type": "number", "minimum": 0, "maximum": 1},
                               "ior": {"type": "number", "exclusiveMinimum": 0}}}
    node_props = {
        "shape": {"enum": list(PRIMITIVE_SHAPES + CSG_OPS)},
        "name": {"type": "string"}, "path": {"type": "string"},
        "object_index": {"type": "integer", "minimum": 0,
                         "description": "index of the top-level object this node belongs to (the id AOV)"},
        "leaf_index": {"type": "integer", "minimum": -1, "description": "depth-first leaf number; -1 on CSG nodes"},
        "parent_from_object": _MAT4, "world_from_object": _MAT4, "object_from_world": _MAT4,
        "material": {"oneOf": [{"$ref": "#/$defs/material"}, {"type": "null"}],
                     "description": "effective material; null only on CSG nodes that give none"},
        "s": {"type": "number", "minimum": 0}, "open": {"type": "boolean"},
        "major_radius": {"type": "number", "exclusiveMinimum": 0},
        "minor_radius": {"type": "number", "exclusiveMinimum": 0},
        "vertices": {"type": "array", "items": _VEC3},
        "faces": {"type": "array", "items": {"type": "array", "items": {"type": "integer", "minimum": 0},
                                             "minItems": 3, "maxItems": 3}},
        "children": {"type": "array", "items": {"$ref": "#/$defs/node"}, "minItems": 2},
    }
    node = {"type": "object", "additionalProperties": False, "properties": node_props,
            "required": ["shape", "name", "path", "object_index", "leaf_index", "parent_from_object",
                         "world_from_object", "object_from_world", "material"],
            "allOf": [
                {"if": {"properties": {"shape": {"enum": list(CSG_OPS)}}},
                 "then": {"required": ["children"]}, "else": {"not": {"required": ["children"]}}},
                {"if": {"properties": {"shape": {"const": "tapered_cylinder"}}},
                 "then": {"required": ["s", "open"]}},
                {"if": {"properties": {"shape": {"const": "torus"}}},
                 "then": {"required": ["major_radius", "minor_radius"]}},
                {"if": {"properties": {"shape": {"const": "mesh"}}}, "then": {"required": ["vertices", "faces"]}},
                {"if": {"properties": {"shape": {"enum": list(PRIMITIVE_SHAPES)}}},
                 "then": {"properties": {"material": {"$ref": "#/$defs/material"}}}},
            ]}
    camera = {"type": "object", "additionalProperties": False,
              "required": ["eye", "look_at", "up", "distance", "half_width", "half_height", "resolution",
                           "square_pixels", "u", "v", "n", "pixel"],
              "properties": {"eye": _VEC3, "look_at": _VEC3, "up": _VEC3,
                             "distance": {"type": "number", "exclusiveMinimum": 0},
                             "half_width": {"type": "number", "exclusiveMinimum": 0},
                             "half_height": {"type": "number", "exclusiveMinimum": 0},
                             "resolution": {"type": "array", "items": {"type": "integer", "minimum": 1},
                                            "minItems": 2, "maxItems": 2,
                                            "description": "[columns N_C, rows N_R]"},
                             "square_pixels": {"type": "boolean"},
                             "u": _VEC3, "v": _VEC3, "n": _VEC3,
                             "pixel": {"type": "object", "additionalProperties": False,
                                       "required": ["formula", "dir_top_left_centre", "dir_per_column",
                                                    "dir_per_row"],
                                       "properties": {"formula": {"type": "string"},
                                                      "dir_top_left_centre": _VEC3, "dir_per_column": _VEC3,
                                                      "dir_per_row": _VEC3}}}}
    render = {"type": "object", "additionalProperties": False,
              "required": ["samples", "max_depth", "background", "ambient_light", "transparent_shadows",
                           "precision", "extents", "adc_bailout"],
              "properties": {"samples": {"type": "integer", "minimum": 1},
                             "max_depth": {"type": "integer", "minimum": 1},
                             "background": _VEC3, "ambient_light": _VEC3,
                             "transparent_shadows": {"type": "boolean"},
                             "precision": {"enum": ["float64", "float32"]}, "extents": {"type": "boolean"},
                             "adc_bailout": {"type": "number", "minimum": 0,
                                             "description": "a ray whose weight (product of the reflect and "
                                                            "transmit factors along its path) falls below this "
                                                            "returns black without being traced"}}}
    light = {"type": "object", "additionalProperties": False, "required": ["index", "position", "color", "falloff"],
             "properties": {"index": {"type": "integer", "minimum": 0}, "position": _VEC3, "color": _VEC3,
                            "falloff": {"enum": ["none", "inverse_square"]}}}
    return {"$schema": "https://json-schema.org/draft/2020-12/schema",
            "$id": "https://raycheck.invalid/schema/canonical-scene-1.json",
            "title": "raycheck canonical scene (version 1)",
            "type": "object", "additionalProperties": False,
            "required": ["format", "version", "source", "camera", "render", "lights", "materials", "objects"],
            "properties": {"format": {"const": FORMAT}, "version": {"const": VERSION},
                           "source": {"type": "string"}, "camera": camera, "render": render,
                           "lights": {"type": "array", "items": light},
                           "materials": {"type": "object", "additionalProperties": {"$ref": "#/$defs/material"}},
                           "objects": {"type": "array", "items": {"$ref": "#/$defs/node"}}},
            "$defs": {"material": material, "node": node}}


def _check_finite(doc) -> bool:  # used by tests: the document never holds inf/NaN
    if isinstance(doc, dict):
        return all(_check_finite(v) for v in doc.values())
    if isinstance(doc, list):
        return all(_check_finite(v) for v in doc)
    if isinstance(doc, float):
        return math.isfinite(doc)
    return True


def camera_worked_example(scene: Scene, pixels=((0, 0), None)) -> str:
    """The camera basis and pixel mapping of a scene, written out with numbers (docs/tracer-contract.md).

    ``pixels`` lists (row, col) pairs; None means the pixel below-right of the image centre.
    """
    cam = scene.camera
    u, v, n = cam.frame()
    nc, nr = cam.resolution
    f = lambda x: "(" + ", ".join(f"{c:.10f}" for c in x) + ")"  # noqa: E731
    lines = [f"eye = {f(cam.eye)}, look_at = {f(cam.look_at)}, up = {f(cam.up)}",
             f"N_C x N_R = {nc} x {nr}, distance N = {cam.distance:.10f}",
             f"n = normalize(eye - look_at) = {f(n)}",
             f"u = normalize(up x n)        = {f(u)}",
             f"v = n x u                    = {f(v)}",
             f"W = N tan(fov/2) = {cam.half_width:.10f}, H = W N_R / N_C = {cam.half_height:.10f}"]
    for px in pixels:
        i, c = px if px is not None else (nr // 2, nc // 2)
        uc = cam.half_width * (2 * (c + 0.5) / nc - 1)
        vr = cam.half_height * (1 - 2 * (i + 0.5) / nr)
        d = pixel_direction(scene, c + 0.5, i + 0.5)
        lines.append(f"pixel row {i}, column {c}: u_c = {uc:.10f}, v_r = {vr:.10f}, dir = {f(d)}, "
                     f"|dir| = {float(np.linalg.norm(d)):.10f}")
    return "\n".join(lines)
