"""The scene model: the single source of truth for the tracer and the exporters.

A :class:`Scene` is plain data: the camera, render settings, lights, resolved
materials and a tree of :class:`Node` objects. Exporters read it and never
touch the tracer's engine; :func:`load_scene` builds it from a YAML/JSON file
and rejects bad input with a one-line :class:`~tracer.errors.SceneError`.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from . import transforms as tf
from .errors import SceneError
from .spec import LIMITS, validate_document

__all__ = [
    "Camera",
    "RenderSettings",
    "Light",
    "Material",
    "Node",
    "Scene",
    "DEFAULT_MATERIAL",
    "PRIMITIVE_SHAPES",
    "CSG_OPS",
    "load_scene",
    "scene_from_dict",
]

PRIMITIVE_SHAPES = ("sphere", "cube", "tapered_cylinder", "torus", "plane", "mesh")
CSG_OPS = ("union", "intersection", "difference")


@dataclass(frozen=True)
class Camera:
    """The seed's pinhole camera.

    ``n = normalize(eye - look_at)``, ``u = normalize(up x n)``, ``v = n x u``;
    the image plane lies at distance ``distance`` along ``-n`` with half
    extents ``half_width`` and ``half_height``.
    """

    eye: tuple[float, float, float]
    look_at: tuple[float, float, float]
    up: tuple[float, float, float]
    distance: float
    half_width: float
    half_height: float
    resolution: tuple[int, int]  # (columns N_C, rows N_R)

    def frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The orthonormal camera frame ``(u, v, n)``, each (3,) float64."""
        eye = np.asarray(self.eye, float)
        n = eye - np.asarray(self.look_at, float)
        n = n / np.linalg.norm(n)
        u = np.cross(np.asarray(self.up, float), n)
        u = u / np.linalg.norm(u)
        v = np.cross(n, u)
        return u, v, n

    @property
    def square_pixels(self) -> bool:
        nc, nr = self.resolution
        return math.isclose(self.half_width / nc, self.half_height / nr, rel_tol=1e-9)

    def directions(self, cols: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Unnormalised ray directions through image positions.

        Parameters
        ----------
        cols, rows : (n,) float64
            Continuous image coordinates: the pixel in column c and image row i
            (row 0 at the top) has its centre at ``(c + 0.5, i + 0.5)``.

        Returns
        -------
        (n, 3) float64
            ``dir = u_c u + v_r v - N n``, so that t = 1 lies on the image plane.
        """
        u, v, n = self.frame()
        nc, nr = self.resolution
        uc = self.half_width * (2.0 * cols / nc - 1.0)
        vr = self.half_height * (1.0 - 2.0 * rows / nr)
        return uc[:, None] * u + vr[:, None] * v - self.distance * n


@dataclass(frozen=True)
class RenderSettings:
    samples: int = 1
    max_depth: int = 5
    adc_bailout: float = 1 / 255
    background: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ambient_light: tuple[float, float, float] = (1.0, 1.0, 1.0)
    transparent_shadows: bool = False
    precision: str = "float64"
    extents: bool = True


@dataclass(frozen=True)
class Light:
    position: tuple[float, float, float]
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    falloff: str = "none"  # "none" | "inverse_square"


@dataclass(frozen=True)
class Material:
    """A classic finish (POV-Ray 3.7's model, see docs/shading.md)."""

    name: str = "default"
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.1
    diffuse: float = 0.6
    specular: float = 0.0
    shininess: float = 40.0
    reflect: float = 0.0
    transmit: float = 0.0
    ior: float = 1.0


DEFAULT_MATERIAL = Material()


@dataclass(eq=False)
class Node:
    """One object of the scene tree: a primitive (leaf) or a CSG node.

    Attributes
    ----------
    shape : str
        One of :data:`PRIMITIVE_SHAPES` or :data:`CSG_OPS`.
    name : str
        A label (user text: never pasted into exported SDL).
    parent_from_object : (4, 4) float64
        This node's own transform M; for a top-level node it is world_from_object.
    world_from_object : (4, 4) float64
        The composed transform of this node and all its ancestors.
    material : Material or None
        Effective material (inherited from the CSG parent where not given);
        None only on CSG nodes that give none.
    params : dict
        Shape parameters: ``s`` and ``open`` (tapered_cylinder), ``major_radius``
        and ``minor_radius`` (torus), ``vertices`` (m, 3) and ``faces`` (k, 3) (mesh).
    children : list of Node
        Operands of a CSG node (empty for primitives).
    path : str
        Field path in the scene file, e.g. ``objects[2].children[0]``.
    leaf_index : int
        Index among all leaves of the scene (depth-first), -1 for CSG nodes.
    """

    shape: str
    name: str
    parent_from_object: np.ndarray
    world_from_object: np.ndarray
    material: Material | None
    params: dict = field(default_factory=dict)
    children: list["Node"] = field(default_factory=list)
    path: str = ""
    leaf_index: int = -1

    @property
    def is_csg(self) -> bool:
        return self.shape in CSG_OPS

    def leaves(self) -> list["Node"]:
        if not self.is_csg:
            return [self]
        return [leaf for c in self.children for leaf in c.leaves()]


@dataclass(eq=False)
class Scene:
    """A whole scene.

    Attributes
    ----------
    objects : list of Node
        Top-level objects; the ``id`` AOV is an index into this list.
    source : str
        The file the scene came from (for messages), or ``"<dict>"``.
    suite : dict
        Conformance metadata from the file's ``suite`` block (may be empty).
    """

    camera: Camera
    render: RenderSettings
    lights: list[Light]
    materials: dict[str, Material]
    objects: list[Node]
    source: str = "<dict>"
    suite: dict = field(default_factory=dict)

    def leaves(self) -> list[Node]:
        return [leaf for o in self.objects for leaf in o.leaves()]

    def with_render(self, **changes: Any) -> "Scene":
        """A copy with some render settings changed (the node tree is shared)."""
        return replace(self, render=replace(self.render, **changes))

    def with_camera(self, **changes: Any) -> "Scene":
        return replace(self, camera=replace(self.camera, **changes))


# ---- Loading ---------------------------------------------------------------------


class _SafeLoader(yaml.SafeLoader):
    """PyYAML's safe loader; aliases are counted before construction."""


def _expanded_size(node, memo: dict) -> int:
    # Aliases share nodes, so the expanded size is computed with memoisation:
    # an alias bomb is rejected before anything is constructed.
    key = id(node)
    if key in memo:
        return memo[key]
    memo[key] = 1  # guards recursive aliases
    if isinstance(node, yaml.SequenceNode):
        size = 1 + sum(_expanded_size(c, memo) for c in node.value)
    elif isinstance(node, yaml.MappingNode):
        size = 1 + sum(_expanded_size(k, memo) + _expanded_size(v, memo) for k, v in node.value)
    else:
        size = 1
    memo[key] = size
    return size


def _parse_text(text: str, file: str, *, is_json: bool) -> Any:
    if is_json:
        try:
            return json.loads(text, parse_constant=lambda c: float(c))
        except json.JSONDecodeError as e:
            raise SceneError(file, "", f"JSON syntax error: {e.msg} (column {e.colno})", line=e.lineno) from None
    try:
        loader = _SafeLoader(text)
        try:
            node = loader.get_single_node()
            if node is None:
                raise SceneError(file, "", "the file is empty; expected a mapping with camera and objects")
            if _expanded_size(node, {}) > LIMITS["yaml_nodes"]:
                raise SceneError(file, "", f"the document expands to more than {LIMITS['yaml_nodes']} YAML nodes "
                                           "(aliases nested too deep?); write the scene out or split it")
            return loader.construct_document(node)
        finally:
            loader.dispose()
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        line = mark.line + 1 if mark else None
        msg = (e.problem or str(e)).strip()
        raise SceneError(file, "", f"YAML syntax error: {msg}", line=line) from None
    except yaml.YAMLError as e:
        raise SceneError(file, "", f"YAML error: {e}") from None
    except RecursionError:
        raise SceneError(file, "", "the document nests too deeply") from None


def load_scene(path: str | os.PathLike) -> Scene:
    """Load, validate and build a scene from a YAML or JSON file.

    Raises
    ------
    SceneError
        One line naming the file, the field and what was expected.
    """
    p = Path(path)
    file = str(path)
    try:
        size = p.stat().st_size
    except OSError as e:
        raise SceneError(file, "", f"cannot read the scene file ({e.strerror})") from None
    if size > LIMITS["scene_file_bytes"]:
        raise SceneError(file, "", f"the file is {size} bytes; scene files are limited to "
                                   f"{LIMITS['scene_file_bytes']} bytes (put large meshes in mesh files)")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise SceneError(file, "", f"cannot read the scene file as UTF-8 text ({e})") from None
    doc = _parse_text(text, file, is_json=p.suffix.lower() == ".json")
    return scene_from_dict(doc, file=file, base_dir=p.resolve().parent)


def scene_from_dict(doc: Any, *, file: str = "<dict>", base_dir: str | os.PathLike | None = None) -> Scene:
    """Build a scene from an already parsed document (same rules as files)."""
    d = validate_document(doc, file=file)
    base = Path(base_dir).resolve() if base_dir is not None else None
    camera = _build_camera(d["camera"], file)
    render = RenderSettings(**d["render"])
    lights = [Light(**l) for l in d["lights"]]
    materials = {name: Material(name=name, **m) for name, m in d["materials"].items()}
    builder = _Builder(file, base, materials)
    objects = [builder.node(o, f"objects[{i}]", np.eye(4), None, 0) for i, o in enumerate(d["objects"])]
    for i, leaf in enumerate(l for o in objects for l in o.leaves()):
        leaf.leaf_index = i
    return Scene(camera=camera, render=render, lights=lights, materials=materials, objects=objects,
                 source=file, suite=d["suite"] or {})


def _build_camera(c: dict, file: str) -> Camera:
    eye = np.asarray(c["eye"])
    view = eye - np.asarray(c["look_at"])
    if np.linalg.norm(view) == 0.0:
        raise SceneError(file, "camera.look_at", "expected a point different from camera.eye")
    up = np.asarray(c["up"])
    if np.linalg.norm(np.cross(up, view)) <= 1e-12 * np.linalg.norm(up) * np.linalg.norm(view):
        raise SceneError(file, "camera.up", "expected an up vector not parallel to the view direction")
    nc, nr = c["resolution"]
    if nc * nr > LIMITS["resolution_pixels"]:
        raise SceneError(file, "camera.resolution",
                         f"expected at most {LIMITS['resolution_pixels']} pixels in all, got {nc * nr}")
    have_w = c["half_width"] is not None
    have_h = c["half_height"] is not None
    if c["fov"] is not None:
        if have_w or have_h:
            raise SceneError(file, "camera.fov", "give either fov or half_width and half_height, not both")
        w = c["distance"] * math.tan(math.radians(c["fov"]) / 2)
        h = w * nr / nc
    elif have_w and have_h:
        w, h = c["half_width"], c["half_height"]
    else:
        missing = "camera.half_height" if have_w else "camera.half_width"
        raise SceneError(file, missing, "missing: give half_width and half_height, or fov")
    return Camera(eye=tuple(c["eye"]), look_at=tuple(c["look_at"]), up=tuple(c["up"]), distance=c["distance"],
                  half_width=w, half_height=h, resolution=(int(nc), int(nr)))


class _Builder:
    def __init__(self, file: str, base: Path | None, materials: dict[str, Material]):
        self.file = file
        self.base = base
        self.materials = materials

    def fail(self, path: str, expected: str) -> SceneError:
        return SceneError(self.file, path, expected)

    def matrix(self, steps: list[dict], path: str) -> np.ndarray:
        mats = []
        for i, step in enumerate(steps):
            sub = f"{path}.transform[{i}]"
            if step["scale"] is not None:
                mats.append(tf.scale(step["scale"]))
            elif step["rotate"] is not None:
                mats.append(tf.rotate_xyz(step["rotate"]))
            elif step["translate"] is not None:
                mats.append(tf.translate(step["translate"]))
            else:
                m = np.asarray(step["matrix"], float)
                if not np.array_equal(m[3], [0.0, 0.0, 0.0, 1.0]):
                    raise self.fail(f"{sub}.matrix[3]", "expected the last row [0, 0, 0, 1] (affine transforms only)")
                if tf.condition_number(m) > LIMITS["condition_number"]:
                    raise self.fail(f"{sub}.matrix", "expected an invertible matrix (this one is singular or "
                                                     f"its condition number exceeds {LIMITS['condition_number']:g})")
                mats.append(m)
        return tf.compose(mats)

    def material(self, name: str | None, path: str, inherited: Material | None) -> Material | None:
        if name is None:
            return inherited
        if name not in self.materials:
            import difflib

            hint = difflib.get_close_matches(name, list(self.materials), n=1)
            extra = f" (did you mean {hint[0]!r}?)" if hint else (
                f" (defined: {', '.join(self.materials)})" if self.materials else " (no materials are defined)")
            raise self.fail(f"{path}.material", f"undefined material {name!r}{extra}")
        return self.materials[name]

    def node(self, o: dict, path: str, world_from_parent: np.ndarray, inherited: Material | None,
             depth: int) -> Node:
        if depth > LIMITS["csg_depth"]:
            raise self.fail(path, f"CSG nested deeper than {LIMITS['csg_depth']} levels")
        shape = o["shape"]
        m = self.matrix(o["transform"], path)
        world = world_from_parent @ m
        if tf.condition_number(world) > LIMITS["condition_number"]:
            raise self.fail(f"{path}.transform", "the composed transform is singular or near-singular "
                                                 f"(condition number above {LIMITS['condition_number']:g}); "
                                                 "use scales of a similar size")
        mat = self.material(o["material"], path, inherited)
        name = o["name"] or path
        if shape in CSG_OPS:
            children = [self.node(c, f"{path}.children[{i}]", world, mat, depth + 1)
                        for i, c in enumerate(o["children"])]
            for c, child in zip(o["children"], children):
                if child.shape == "tapered_cylinder" and child.params["open"]:
                    raise self.fail(f"{child.path}.open", "expected false: an open cylinder is not a solid and "
                                                          "cannot be a CSG operand")
            return Node(shape, name, m, world, mat, {}, children, path)
        params: dict = {}
        if shape == "tapered_cylinder":
            params = {"s": o["s"], "open": o["open"]}
        elif shape == "torus":
            if o["minor_radius"] >= o["major_radius"]:
                raise self.fail(f"{path}.minor_radius", f"expected a value below major_radius "
                                                        f"({o['major_radius']:g}); spindle tori are not supported")
            params = {"major_radius": o["major_radius"], "minor_radius": o["minor_radius"]}
        elif shape == "mesh":
            params = self.mesh(o, path)
        return Node(shape, name, m, world, mat or DEFAULT_MATERIAL, params, [], path)

    def mesh(self, o: dict, path: str) -> dict:
        from .meshio import read_mesh

        inline = o["vertices"] is not None or o["faces"] is not None
        if o["file"] is not None:
            if inline:
                raise self.fail(path, "give either file or vertices and faces, not both")
            if self.base is None:
                raise self.fail(f"{path}.file", "mesh files need a scene loaded from a file")
            target = (self.base / o["file"]).resolve()
            try:
                target.relative_to(self.base)
            except ValueError:
                raise self.fail(f"{path}.file", "expected a mesh file inside the scene's folder "
                                                f"({self.base}); copy it there") from None
            vertices, faces = read_mesh(target, file_label=str(o["file"]), field=f"{path}.file",
                                        scene_file=self.file)
        else:
            if o["vertices"] is None or o["faces"] is None:
                missing = "vertices" if o["vertices"] is None else "faces"
                raise self.fail(f"{path}.{missing}", "missing: give file, or vertices and faces")
            vertices = np.asarray(o["vertices"], float)
            faces = np.asarray(o["faces"], np.int64)
            bad = np.argwhere(faces >= len(vertices))
            if bad.size:
                i, j = bad[0]
                raise self.fail(f"{path}.faces[{i}][{j}]", f"expected a vertex index below {len(vertices)}")
        if len(faces) > LIMITS["mesh_triangles"]:
            raise self.fail(path, f"expected at most {LIMITS['mesh_triangles']} triangles")
        return {"vertices": vertices, "faces": faces}
