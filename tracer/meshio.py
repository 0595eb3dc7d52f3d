"""Reading triangle meshes: PLY (ASCII and binary) and Wavefront OBJ.

Mesh files are untrusted input: sizes are checked before reading, every index
is checked, and every problem is a one-line :class:`SceneError`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import SceneError
from .spec import LIMITS

__all__ = ["read_mesh"]

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


def read_mesh(path: Path, *, file_label: str, field: str, scene_file: str) -> tuple[np.ndarray, np.ndarray]:
    """Read a mesh file.

    Returns
    -------
    vertices : (m, 3) float64
    faces : (k, 3) int64
        Polygons with more than three vertices are split into fans.
    """

    def fail(expected: str) -> SceneError:
        return SceneError(scene_file, field, f"{file_label}: {expected}")

    try:
        size = path.stat().st_size
    except OSError as e:
        raise fail(f"cannot read the mesh file ({e.strerror})") from None
    if not path.is_file():
        raise fail("expected a regular file")
    if size > LIMITS["mesh_file_bytes"]:
        raise fail(f"the mesh file is {size} bytes; the limit is {LIMITS['mesh_file_bytes']}")
    try:
        data = path.read_bytes()
    except OSError as e:
        raise fail(f"cannot read the mesh file ({e.strerror})") from None
    suffix = path.suffix.lower()
    try:
        if suffix == ".ply":
            v, f = _read_ply(data)
        elif suffix == ".obj":
            v, f = _read_obj(data)
        else:
            raise ValueError("expected a .ply or .obj file")
    except (ValueError, IndexError, UnicodeDecodeError) as e:
        raise fail(str(e) or "malformed mesh file") from None
    if len(f) == 0:
        raise fail("the mesh has no faces")
    if not np.all(np.isfinite(v)):
        raise fail("the mesh has NaN or infinite vertex coordinates")
    if f.min() < 0 or f.max() >= len(v):
        raise fail(f"a face refers to a vertex outside 0..{len(v) - 1}")
    return v.astype(float), f.astype(np.int64)


def _fan(polys: list[list[int]]) -> np.ndarray:
    tris = []
    for p in polys:
        if len(p) < 3:
            raise ValueError("a face has fewer than 3 vertices")
        for k in range(1, len(p) - 1):
            tris.append((p[0], p[k], p[k + 1]))
    return np.asarray(tris, np.int64).reshape(-1, 3)


def _read_obj(data: bytes):
    verts, polys = [], []
    for lineno, raw in enumerate(data.decode("utf-8").splitlines(), 1):
        parts = raw.split()
        if not parts or parts[0].startswith("#"):
            continue
        if parts[0] == "v":
            try:
                verts.append([float(x) for x in parts[1:4]])
            except ValueError:
                raise ValueError(f"line {lineno}: expected 'v x y z'") from None
        elif parts[0] == "f":
            idx = []
            for tok in parts[1:]:
                i = int(tok.split("/")[0])
                idx.append(i - 1 if i > 0 else len(verts) + i)
            polys.append(idx)
    v = np.asarray(verts, float).reshape(-1, 3)
    return v, _fan(polys)


def _read_ply(data: bytes):
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise ValueError("expected a PLY header starting with 'ply' and ending with 'end_header'")
    nl = data.find(b"\n", end)
    header = data[:end].decode("ascii").splitlines()
    body = data[nl + 1:]
    fmt = None
    elements: list[tuple[str, int, list]] = []
    for line in header[1:]:
        parts = line.split()
        if not parts or parts[0] in ("comment", "obj_info"):
            continue
        if parts[0] == "format":
            fmt = parts[1]
        elif parts[0] == "element":
            elements.append((parts[1], int(parts[2]), []))
        elif parts[0] == "property":
            if parts[1] == "list":
                elements[-1][2].append((parts[4], "list", _PLY_TYPES[parts[2]], _PLY_TYPES[parts[3]]))
            else:
                elements[-1][2].append((parts[2], _PLY_TYPES[parts[1]], None, None))
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise ValueError(f"unsupported PLY format {fmt!r}")
    verts = None
    polys: list[list[int]] = []
    if fmt == "ascii":
        tokens = body.decode("ascii").split()
        pos = 0
        for name, count, props in elements:
            rows = []
            for _ in range(count):
                row = []
                for pname, ptype, ctype, itype in props:
                    if ptype == "list":
                        n = int(tokens[pos])
                        pos += 1
                        row.append([int(t) for t in tokens[pos:pos + n]])
                        pos += n
                    else:
                        row.append(float(tokens[pos]))
                        pos += 1
                rows.append(row)
            if name == "vertex":
                names = [p[0] for p in props]
                verts = np.asarray([[r[names.index(a)] for a in "xyz"] for r in rows], float)
            elif name == "face":
                polys = [r[[p[1] for p in props].index("list")] for r in rows]
    else:
        order = "<" if fmt == "binary_little_endian" else ">"
        pos = 0
        for name, count, props in elements:
            if all(p[1] != "list" for p in props):
                dt = np.dtype([(p[0], order + p[1]) for p in props])
                arr = np.frombuffer(body, dt, count=count, offset=pos)
                pos += dt.itemsize * count
                if name == "vertex":
                    verts = np.stack([arr[a].astype(float) for a in "xyz"], axis=1)
                continue
            for _ in range(count):
                row_list = None
                for pname, ptype, ctype, itype in props:
                    if ptype == "list":
                        cdt = np.dtype(order + ctype)
                        n = int(np.frombuffer(body, cdt, 1, pos)[0])
                        pos += cdt.itemsize
                        idt = np.dtype(order + itype)
                        row_list = np.frombuffer(body, idt, n, pos).astype(int).tolist()
                        pos += idt.itemsize * n
                    else:
                        pos += np.dtype(ptype).itemsize
                if name == "face":
                    polys.append(row_list)
    if verts is None:
        raise ValueError("the PLY file has no vertex element with x, y, z")
    return verts, _fan(polys)
