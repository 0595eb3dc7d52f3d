"""Compiled hit records (Engine.surface): hit points, outward unit normals, residuals.

Per hit, as the numpy path does per leaf: the object-space hit o' + t d',
the primitive's normal there (shapes.*.normal), taken back by M^-T and
normalised (transforms.transform_normals), and the residual (shapes.*.residual)
times the leaf's stretch. Sphere, cube, plane and mesh work in the working
dtype; cylinder and torus formulas in float64, rounded to it at the end.
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import njit
from .prims import dot3, to_object, to_object_vec
from .trace import CUBE, CYLINDER, MESH, PLANE, SPHERE

# shapes._FACE_NORMALS
_FN = np.array([[0, 1, 0], [0, -1, 0], [1, 0, 0], [-1, 0, 0], [0, 0, 1], [0, 0, -1]], np.float64)


@njit
def surface(rows, o, d, t, leaf, part, sign, L_kind, L_xf, L_par, L_stretch, L_mesh, M_fn, M_tri, p, n_out, err,
            pairwise):
    """Hit records of the rays ``rows`` (m,) of o, d, t, leaf, part, sign (n, ...; each has a hit):
    fill row j of p (m, 3), n_out (m, 3), err (m,) for ray rows[j]."""
    fn = _FN.astype(p.dtype)
    tmp = np.empty(4, p.dtype)
    for j in range(rows.shape[0]):
        i = rows[j]
        li = leaf[i]
        ti = t[i]
        for k in range(3):
            p[j, k] = o[i, k] + ti * d[i, k]
        ox, oy, oz = to_object(o[i, 0], o[i, 1], o[i, 2], L_xf, li)
        dx, dy, dz = to_object_vec(d[i, 0], d[i, 1], d[i, 2], L_xf, li)
        a = L_xf[li]
        px = ox + ti * dx
        py = oy + ti * dy
        pz = oz + ti * dz
        kind = L_kind[li]
        r = 0.0
        if kind == SPHERE:
            nx, ny, nz = px, py, pz
            tmp[3] = abs(math.sqrt(dot3(px, py, pz, px, py, pz, pairwise)) - fn[0, 1])
        elif kind == CUBE:
            nx, ny, nz = fn[part[i], 0], fn[part[i], 1], fn[part[i], 2]
            tmp[3] = 0
        elif kind == PLANE:
            nx, ny, nz = fn[0, 0], fn[0, 1], fn[0, 2]
            tmp[3] = 0
        elif kind == MESH:
            q = M_tri[L_mesh[li]] + part[i]
            tmp[0], tmp[1], tmp[2] = M_fn[q, 0], M_fn[q, 1], M_fn[q, 2]
            nx, ny, nz = tmp[0], tmp[1], tmp[2]
            tmp[3] = 0
        elif kind == CYLINDER:
            s = L_par[li, 0]
            pr = part[i]
            if pr == 1:
                tmp[0], tmp[1], tmp[2] = 0.0, 0.0, -1.0
            elif pr == 2:
                tmp[0], tmp[1], tmp[2] = 0.0, 0.0, 1.0
            else:
                tmp[0], tmp[1], tmp[2] = px, py, -(s - 1.0) * (1.0 + (s - 1.0) * pz)
                if tmp[0] == 0 and tmp[1] == 0 and tmp[2] == 0:
                    tmp[0], tmp[1], tmp[2] = 0.0, 0.0, 1.0
            nx, ny, nz = tmp[0], tmp[1], tmp[2]
            if pr == 1:
                r = abs(float(pz))
            elif pr == 2:
                r = abs(float(pz) - 1.0)
            else:
                slope = math.sqrt(1.0 + (s - 1.0) ** 2)
                r = abs(math.hypot(float(px), float(py)) - (1.0 + (s - 1.0) * float(pz))) / slope
            tmp[3] = r
        else:  # TORUS
            R = L_par[li, 0]
            rr = L_par[li, 1]
            rho = math.sqrt(float(px) * float(px) + float(pz) * float(pz))
            if rho == 0:
                rho = 1.0
            tmp[0], tmp[1], tmp[2] = px - R * px / rho, py, pz - R * pz / rho
            nx, ny, nz = tmp[0], tmp[1], tmp[2]
            tmp[3] = abs(math.hypot(math.hypot(float(px), float(pz)) - R, float(py)) - rr)
        # transforms.transform_normals: M^-T, then unit length (a zero normal stays zero).
        wx = nx * a[0, 0] + ny * a[1, 0] + nz * a[2, 0]
        wy = nx * a[0, 1] + ny * a[1, 1] + nz * a[2, 1]
        wz = nx * a[0, 2] + ny * a[1, 2] + nz * a[2, 2]
        ln = math.sqrt(wx * wx + wy * wy + wz * wz)
        sg = sign[i]
        if ln > 0:
            n_out[j, 0] = wx / ln * sg
            n_out[j, 1] = wy / ln * sg
            n_out[j, 2] = wz / ln * sg
        else:
            n_out[j, 0] = 0
            n_out[j, 1] = 0
            n_out[j, 2] = 0
        err[j] = tmp[3] * L_stretch[li]
