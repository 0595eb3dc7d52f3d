"""Mitsuba 3 XML and binary PLY writers for :mod:`raycheck.exporters.mitsuba` (which re-exports them).

Only numbers and identifiers the exporter generates reach the XML (no scene text).
"""

from __future__ import annotations

import numpy as np

from raycheck.exporters.mitsuba_mesh import MeshData

# ---- PLY and XML -----------------------------------------------------------------


def ply_bytes(mesh: MeshData) -> bytes:
    """Binary little-endian PLY (float32 positions, optional normals, uint32 faces)."""
    v = np.asarray(mesh.vertices, "<f4")
    f = np.asarray(mesh.faces, "<u4")
    head = ["ply", "format binary_little_endian 1.0", f"element vertex {len(v)}",
            "property float x", "property float y", "property float z"]
    data = v
    if mesh.normals is not None:
        head += ["property float nx", "property float ny", "property float nz"]
        data = np.hstack([v, np.asarray(mesh.normals, "<f4")])
    head += [f"element face {len(f)}", "property list uchar uint vertex_indices", "end_header"]
    rec = np.zeros(len(f), dtype=[("n", "u1"), ("i", "<u4", (3,))])
    rec["n"] = 3
    rec["i"] = f
    return ("\n".join(head) + "\n").encode("ascii") + np.ascontiguousarray(data, "<f4").tobytes() + rec.tobytes()


_TAGS = {
    "perspective": "sensor", "hdrfilm": "film", "box": "rfilter", "stratified": "sampler", "independent": "sampler",
    "direct": "integrator", "path": "integrator", "aov": "integrator",
    "sphere": "shape", "cube": "shape", "cylinder": "shape", "disk": "shape", "rectangle": "shape", "ply": "shape",
    "point": "emitter",
    "diffuse": "bsdf", "twosided": "bsdf", "classicphong": "bsdf", "conductor": "bsdf", "dielectric": "bsdf",
    "blendbsdf": "bsdf",
}


def _num(x: float) -> str:
    return repr(float(x))


def _xml_value(name: str, value, indent: str) -> list[str]:
    if isinstance(value, dict):
        if value.get("type") == "rgb":
            return [f'{indent}<rgb name="{name}" value="{", ".join(_num(c) for c in value["value"])}"/>']
        return _xml_object(value, indent, name)
    if name == "to_world":
        flat = " ".join(_num(x) for row in value for x in row)
        return [f'{indent}<transform name="to_world">', f'{indent}    <matrix value="{flat}"/>',
                f"{indent}</transform>"]
    if isinstance(value, bool):
        return [f'{indent}<boolean name="{name}" value="{"true" if value else "false"}"/>']
    if isinstance(value, int):
        return [f'{indent}<integer name="{name}" value="{value}"/>']
    if isinstance(value, float):
        return [f'{indent}<float name="{name}" value="{_num(value)}"/>']
    if isinstance(value, (list, tuple)) and len(value) == 3:
        x, y, z = (_num(c) for c in value)
        return [f'{indent}<point name="{name}" x="{x}" y="{y}" z="{z}"/>']
    if isinstance(value, str):
        if not all(c.isalnum() or c in "._-" for c in value):
            raise ValueError(f"refusing to write string {value!r} into XML")
        return [f'{indent}<string name="{name}" value="{value}"/>']
    raise TypeError(f"cannot write {name}={value!r} as Mitsuba XML")


def _xml_object(d: dict, indent: str, key: str | None) -> list[str]:
    typ = d["type"]
    tag = _TAGS[typ]
    attrs = f'type="{typ}"'
    if tag == "shape" and key is not None:
        attrs += f' id="{key}"'
    elif tag == "bsdf" and key not in (None, "bsdf") and not key.startswith("bsdf_"):
        attrs += f' id="{key}"'
    elif tag == "emitter" and key is not None:
        attrs += f' id="{key}"'
    lines = [f"{indent}<{tag} {attrs}>"]
    for k, v in d.items():
        if k == "type":
            continue
        lines += _xml_value(k, v, indent + "    ")
    lines.append(f"{indent}</{tag}>")
    return lines


def _comment_safe(text: str) -> str:
    # Mismatch sentences may quote object paths; keep them ASCII and free of "--".
    out = "".join(c if (c.isalnum() or c in " .,:;()[]'*/=+_") else " " for c in text)
    while "--" in out:
        out = out.replace("--", "-")
    return out
