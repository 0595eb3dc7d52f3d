"""Shared by the POV-Ray tests: closed-form first hits and normals of the primitives (object space),
and the two-object shading scene.

Independent of raycheck's tracer (only its transform helpers are used), so the
POV-Ray oracles and renders are checked against something neither renderer computed.
"""

from __future__ import annotations

import numpy as np
from conftest import pov_camera as _cam

from raycheck.tracer.scene import scene_from_dict
from raycheck.tracer.transforms import inverse

LSB = 1.0 / 65535.0  # one step of POV-Ray's 16-bit output


def _to_object(node, o, d):
    inv = inverse(node.world_from_object)
    return o @ inv[:3, :3].T + inv[:3, 3], d @ inv[:3, :3].T, inv


def _normal_to_world(inv, n_obj):
    n = n_obj @ inv[:3, :3]
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def _quadratic(a, b, c):
    """Both roots (t0 <= t1) of a t^2 + b t + c, stable; NaN where none. Also the relative discriminant."""
    disc = b * b - 4 * a * c
    ok = disc >= 0
    sq = np.sqrt(np.where(ok, disc, 0.0))
    q = -0.5 * (b + np.copysign(sq, b))
    with np.errstate(divide="ignore", invalid="ignore"):
        r0, r1 = q / a, c / q
    t0, t1 = np.minimum(r0, r1), np.maximum(r0, r1)
    rel = np.where(ok, disc / np.maximum(b * b, 1e-300), -1.0)
    return np.where(ok, t0, np.nan), np.where(ok, t1, np.nan), rel


def analytic_hits(node, o_w, d_w, t_min=1e-4, edge_tol=1e-7):
    """Nearest hit (t, P, N_world, robust) of world rays with one primitive node, in closed form.

    ``robust`` is False for rays too close to a tangent, an edge or a rim for
    a 1e-9 comparison to be meaningful.
    """
    o, d, inv = _to_object(node, o_w, d_w)
    tmin = t_min / np.linalg.norm(d_w, axis=1)
    shape, p = node.shape, node.params
    cands = []
    if shape == "sphere":
        t0, t1, rel = _quadratic((d * d).sum(1), 2 * (o * d).sum(1), (o * o).sum(1) - 1)
        for t in (t0, t1):
            cands.append((t, o + t[:, None] * d, np.abs(rel) > 1e-6))
    elif shape == "plane":
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -o[:, 1] / d[:, 1]
        cands.append((t, np.tile([0.0, 1.0, 0.0], (len(o), 1)), np.abs(d[:, 1]) > 1e-6 * np.linalg.norm(d, axis=1)))
    elif shape == "cube":
        for ax in range(3):
            for side in (-1.0, 1.0):
                with np.errstate(divide="ignore", invalid="ignore"):
                    t = (side - o[:, ax]) / d[:, ax]
                q = o + t[:, None] * d
                others = [a for a in range(3) if a != ax]
                inside = np.all(np.abs(q[:, others]) <= 1, axis=1)
                edge = np.any(np.abs(np.abs(q[:, others]) - 1) < 1e-7, axis=1)
                nrm = np.zeros((len(o), 3))
                nrm[:, ax] = side
                cands.append((np.where(inside, t, np.nan), nrm, ~edge))
    elif shape == "tapered_cylinder":
        s = float(p["s"])
        k = s - 1.0
        a = d[:, 0] ** 2 + d[:, 1] ** 2 - (k * d[:, 2]) ** 2
        b = 2 * (o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1] - k * d[:, 2] * (1 + k * o[:, 2]))
        c = o[:, 0] ** 2 + o[:, 1] ** 2 - (1 + k * o[:, 2]) ** 2
        t0, t1, rel = _quadratic(a, b, c)
        for t in (t0, t1):
            q = o + t[:, None] * d
            r = 1 + k * q[:, 2]
            ok = (q[:, 2] >= 0) & (q[:, 2] <= 1) & (r >= 0)
            rim = (np.abs(q[:, 2]) < 1e-7) | (np.abs(q[:, 2] - 1) < 1e-7)
            nrm = np.column_stack([q[:, 0], q[:, 1], -k * r])
            cands.append((np.where(ok, t, np.nan), nrm, (np.abs(rel) > 1e-6) & ~rim))
        if not p.get("open"):
            for z, rad, nz in ((0.0, 1.0, -1.0), (1.0, s, 1.0)):
                with np.errstate(divide="ignore", invalid="ignore"):
                    t = (z - o[:, 2]) / d[:, 2]
                q = o + t[:, None] * d
                rr = np.hypot(q[:, 0], q[:, 1])
                nrm = np.tile([0.0, 0.0, nz], (len(o), 1))
                cands.append((np.where(rr <= rad, t, np.nan), nrm, np.abs(rr - rad) > 1e-7))
    elif shape == "torus":
        R, r = float(p["major_radius"]), float(p["minor_radius"])
        ts = np.full((len(o), 4), np.nan)
        rb = np.ones(len(o), bool)
        for i in range(len(o)):
            oo, dd = o[i], d[i]
            al, be, ga = dd @ dd, 2 * oo @ dd, oo @ oo
            c0 = ga + R * R - r * r
            r2, r1, r0 = dd[0] ** 2 + dd[2] ** 2, 2 * (oo[0] * dd[0] + oo[2] * dd[2]), oo[0] ** 2 + oo[2] ** 2
            coef = [al * al, 2 * al * be, be * be + 2 * al * c0 - 4 * R * R * r2, 2 * be * c0 - 4 * R * R * r1,
                    c0 * c0 - 4 * R * R * r0]
            roots = np.roots(coef)
            real = np.sort(roots[np.abs(roots.imag) < 1e-7 * max(1.0, np.abs(roots).max())].real)

            def f(t):
                q = oo + t * dd
                return (q @ q + R * R - r * r) ** 2 - 4 * R * R * (q[0] ** 2 + q[2] ** 2)

            def fp(t):
                q = oo + t * dd
                g = 4 * (q @ q + R * R - r * r) * q - 8 * R * R * np.array([q[0], 0.0, q[2]])
                return g @ dd

            pol = []
            for t in real:
                for _ in range(6):
                    der = fp(t)
                    if der == 0:
                        break
                    t = t - f(t) / der
                pol.append(t)
            if len(real) and (np.min(np.diff(real)) < 1e-3 if len(real) > 1 else False):
                rb[i] = False
            near = np.abs(roots.imag) < 1e-2 * max(1.0, np.abs(roots).max())
            if near.sum() != len(real):
                rb[i] = False  # a nearly real pair: grazing
            ts[i, :len(pol)] = pol
        for j in range(4):
            t = ts[:, j]
            q = o + np.nan_to_num(t)[:, None] * d
            g = 4 * ((q * q).sum(1) + R * R - r * r)[:, None] * q - 8 * R * R * q * np.array([1.0, 0.0, 1.0])
            cands.append((t, g, rb))
    elif shape == "mesh":
        V = np.asarray(p["vertices"], float)
        for a_, b_, c_ in np.asarray(p["faces"]):
            v0, v1, v2 = V[a_], V[b_], V[c_]
            e1, e2 = v1 - v0, v2 - v0
            h = np.cross(d, e2)
            det = h @ e1
            with np.errstate(divide="ignore", invalid="ignore"):
                f_ = 1.0 / det
                sv = o - v0
                u = f_ * (sv * h).sum(1)
                qv = np.cross(sv, e1)
                v = f_ * (d * qv).sum(1)
                t = f_ * (qv @ e2)
            ok = (u >= 0) & (v >= 0) & (u + v <= 1)
            edge = (np.minimum(np.minimum(u, v), 1 - u - v) < edge_tol)
            nrm = np.tile(np.cross(e1, e2), (len(o), 1))
            cands.append((np.where(ok, t, np.nan), nrm, ~edge))
    else:
        raise ValueError(shape)
    # t_min per ray (world units of the normalised direction)
    n = len(o)
    best_t = np.full(n, np.inf)
    best_n = np.zeros((n, 3))
    robust = np.ones(n, bool)
    for t, nrm, rbst in cands:
        good = np.isfinite(t) & (t > tmin)
        closer = good & (t < best_t)
        best_t = np.where(closer, t, best_t)
        best_n = np.where(closer[:, None], nrm, best_n)
        robust &= rbst | ~good
    hit = np.isfinite(best_t)
    P = np.where(hit[:, None], o_w + np.where(hit, best_t, 0)[:, None] * d_w, 0.0)
    N = np.where(hit[:, None], _normal_to_world(inv, np.where(hit[:, None], best_n, 1.0)), 0.0)
    return best_t, P, N, robust


def shading_scene(**render):
    doc = {
        "camera": _cam(eye=[0.6, 2.2, 6.5], look_at=[0, 0.3, 0], up=[0.05, 1, 0], half_width=0.62, half_height=0.45,
                       resolution=[48, 36]),
        "render": {"background": [0.1, 0.2, 0.3], "ambient_light": [0.9, 1.0, 0.8], **render},
        "lights": [{"position": [4, 6, 5], "color": [0.7, 0.7, 0.7]},
                   {"position": [-5, 4, 2], "color": [0.2, 0.25, 0.3]}],
        "materials": {"ball": {"color": [0.8, 0.3, 0.2], "ambient": 0.1, "diffuse": 0.6, "specular": 0.3,
                               "shininess": 25},
                      "floor": {"color": [0.6, 0.6, 0.5], "ambient": 0.2, "diffuse": 0.5}},
        "objects": [
            {"shape": "sphere", "material": "ball",
             "transform": [{"scale": [0.8, 1.0, 0.6]}, {"rotate": [20, 30, 10]}, {"translate": [0, 0.3, 0]}]},
            {"shape": "plane", "material": "floor", "transform": [{"translate": [0, -1, 0]}]},
        ],
    }
    return scene_from_dict(doc)
