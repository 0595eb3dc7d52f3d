"""Reading triangle meshes: PLY (ASCII and binary) and Wavefront OBJ.

Mesh files are untrusted input: sizes are checked before reading, every index
is checked, and every problem is a one-line :class:`SceneError`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import SceneError
from .safeio import FileProblem, read_bytes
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
        data = read_bytes(path, limit=LIMITS["mesh_file_bytes"])
    except FileProblem as e:
        raise fail(f"cannot read the mesh file: {e}") from None
    suffix = path.suffix.lower()
    try:
        if suffix == ".ply":
            v, f = _read_ply(data)
        elif suffix == ".obj":
            v, f = _read_obj(data)
        else:
            raise ValueError("expected a .ply or .obj file")
    except (ValueError, IndexError, UnicodeDecodeError, OverflowError) as e:
        raise fail(" ".join(str(e).split())[:200] or "malformed mesh file") from None
    if len(f) == 0:
        raise fail("the mesh has no faces")
    if not np.all(np.isfinite(v)):
        raise fail("the mesh has NaN or infinite vertex coordinates")
    if v.size and np.max(np.abs(v)) > LIMITS["magnitude"]:
        raise fail(f"the mesh has vertex coordinates of magnitude above {LIMITS['magnitude']:g} (the magnitude "
                   "limit)")
    if f.min() < 0 or f.max() >= len(v):
        raise fail(f"a face refers to a vertex outside 0..{len(v) - 1}")
    return v.astype(float), f.astype(np.int64)


def _fan(polys: list[list[int]]) -> np.ndarray:
    n_tris = 0
    for p in polys:
        if len(p) < 3:
            raise ValueError("a face has fewer than 3 vertices")
        n_tris += len(p) - 2
    if n_tris > LIMITS["mesh_triangles"]:
        raise ValueError(f"the faces make {n_tris} triangles; the limit is {LIMITS['mesh_triangles']}")
    out = np.empty((n_tris, 3), np.int64)
    row = 0
    for p in polys:
        a = np.asarray(p, np.int64)  # every index was checked to fit below
        m = len(a) - 2
        out[row:row + m, 0] = a[0]
        out[row:row + m, 1] = a[1:-1]
        out[row:row + m, 2] = a[2:]
        row += m
    return out


def _check_count(kind: str, n: int) -> int:
    limit = {"vertices": LIMITS["mesh_vertices"], "faces": LIMITS["mesh_triangles"],
             "face vertices": LIMITS["face_vertices"]}[kind]
    if n < 0:
        raise ValueError(f"a negative count of {kind} ({n})")
    if n > limit:
        raise ValueError(f"{n} {kind} declared; the limit is {limit}")
    return n


def _index(tok, n_verts: int) -> int:
    # A vertex index that fits int64 and points at a vertex (checked again on the array).
    i = int(tok)
    if not -(2**62) < i < 2**62:
        raise ValueError(f"a face index {str(tok)[:30]} beyond any vertex")
    return i


def _read_obj(data: bytes):
    verts: list = []
    polys: list = []
    face_limit = LIMITS["face_vertices"]
    for lineno, raw in enumerate(data.split(b"\n"), 1):
        # At most face_limit + 1 fields are split off: a 30 M-index polygon is refused
        # without making 30 M strings.
        parts = raw.split(None, face_limit + 1)
        if not parts or parts[0].startswith(b"#"):
            continue
        if parts[0] == b"v":
            if len(verts) >= LIMITS["mesh_vertices"]:
                raise ValueError(f"more than {LIMITS['mesh_vertices']} vertices; the limit is "
                                 f"{LIMITS['mesh_vertices']}")
            try:
                verts.append([float(x) for x in parts[1:4]])
            except ValueError:
                raise ValueError(f"line {lineno}: expected 'v x y z'") from None
            if len(verts[-1]) != 3:
                raise ValueError(f"line {lineno}: expected 'v x y z'")
        elif parts[0] == b"f":
            if len(parts) > face_limit + 1:
                raise ValueError(f"line {lineno}: a face of more than {face_limit} vertices; the limit is "
                                 f"{face_limit}")
            idx = []
            for tok in parts[1:]:
                try:
                    i = _index(tok.split(b"/")[0], len(verts))
                except ValueError:
                    raise ValueError(f"line {lineno}: expected 'f i j k ...' with vertex indices") from None
                idx.append(i - 1 if i > 0 else len(verts) + i)
            polys.append(idx)
    v = np.asarray(verts, float).reshape(-1, 3)
    return v, _fan(polys)


def _ply_type(name: str) -> str:
    if name not in _PLY_TYPES:
        raise ValueError(f"unsupported PLY property type {name!r} (expected one of "
                         f"{', '.join(sorted(set(_PLY_TYPES)))})")
    return _PLY_TYPES[name]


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
            fmt = parts[1] if len(parts) > 1 else None
        elif parts[0] == "element":
            if len(parts) != 3:
                raise ValueError(f"expected 'element NAME COUNT' in the PLY header, got {line[:60]!r}")
            kind = "vertices" if parts[1] == "vertex" else "faces"
            elements.append((parts[1], _check_count(kind, int(parts[2])), []))
        elif parts[0] == "property":
            if not elements:
                raise ValueError("a PLY property before any element")
            if parts[1] == "list" and len(parts) == 5:
                elements[-1][2].append((parts[4], "list", _ply_type(parts[2]), _ply_type(parts[3])))
            elif len(parts) == 3:
                elements[-1][2].append((parts[2], _ply_type(parts[1]), None, None))
            else:
                raise ValueError(f"expected 'property TYPE NAME' in the PLY header, got {line[:60]!r}")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise ValueError(f"unsupported PLY format {fmt!r}")
    # Every declared row takes some bytes, so the counts are checked against the
    # body's size before anything of that count is allocated.
    need = 0
    for name, count, props in elements:
        if count and not props:
            raise ValueError(f"the PLY element {name!r} declares {count} rows but no properties")
        if fmt == "ascii":
            row_bytes = 2 * len(props)  # a token and a separator each
        else:
            row_bytes = sum(np.dtype(p[2]).itemsize if p[1] == "list" else np.dtype(p[1]).itemsize for p in props)
        need += count * row_bytes
    if need > len(body):
        raise ValueError(f"the PLY header declares {', '.join(f'{c} {n}' for n, c, _ in elements)}, which need at "
                         f"least {need} bytes; the file has {len(body)} after the header")
    verts: np.ndarray | None = None
    polys: list[list[int]] = []
    if fmt == "ascii":
        tokens = body.decode("ascii").split()
        pos = 0
        for name, count, props in elements:
            rows = []
            for _ in range(count):
                row: list = []
                for _pname, ptype, _ctype, _itype in props:
                    if ptype == "list":
                        n = _check_count("face vertices", int(tokens[pos]))
                        pos += 1
                        if pos + n > len(tokens):
                            raise ValueError(f"the PLY element {name!r} ends early")
                        row.append([_index(t, 0) for t in tokens[pos:pos + n]])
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
                for _pname, ptype, ctype, itype in props:
                    if ptype == "list":
                        cdt = np.dtype(order + ctype)
                        n = _check_count("face vertices", int(np.frombuffer(body, cdt, 1, pos)[0]))
                        pos += cdt.itemsize
                        idt = np.dtype(order + itype)
                        row_list = np.frombuffer(body, idt, n, pos).astype(int).tolist()
                        pos += idt.itemsize * n
                    else:
                        pos += np.dtype(ptype).itemsize
                if name == "face":
                    polys.append(row_list)  # type: ignore[arg-type]  # None only for a face without a list property
    if verts is None:
        raise ValueError("the PLY file has no vertex element with x, y, z")
    return verts, _fan(polys)
