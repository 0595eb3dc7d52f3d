"""Compiled local shading (Integrator._local, stages 3-4), float64, bit for bit.

Two passes around the shadow feelers, so that the feelers themselves go
through Engine.occluded / Integrator._transmittance exactly as on the numpy
path (CSG and tori included, filtered shadows included):

1. :func:`prepare` -- per hit: unit direction D, cos_out, N facing the ray,
   ambient, the offset delta, the mirror direction Dn, and per light the
   distance, N.L, facing, the highlight's cosine Dn.L/|L|, whether a feeler
   is needed, and if so its origin (tracer.offsets.spawn_ray) and direction,
   appended to one compact batch;
2. the feelers (numpy glue, one batched query per light);
3. the highlights' powers (numpy: its SIMD pow differs from libm's in the last
   bit), one call over the pairs a kernel gathers (:func:`highlight_weights`);
4. :func:`finish` -- per hit and light: diffuse and highlight from the
   feeler's transmittance, added in the numpy order.

Every dot product follows np.einsum's float64 order of additions (dot3).
The per-hit work stays in one loop per stage: a helper called per hit with
the stage's twenty arrays (tried, inlined or not) made 09_shadow twice as slow.
"""

from __future__ import annotations

import math

import numpy as np

from .._jit import njit
from .prims import dot3

NL_MIN = 1e-10  # shading.NL_MIN


@njit(inline="always")
def spawn_origin(p0, p1, p2, n0, n1, n2, delta, x, y, z):
    """tracer.offsets.spawn_ray for one hit: the origin of a new ray along (x, y, z) leaving the hit
    point p by ``delta`` along the geometric normal n_out, to the side the ray leaves on. Every
    compiled secondary ray starts here (feelers in :func:`prepare`, children in tree.spawn)."""
    sd = dot3(n0, n1, n2, x, y, z, True)
    sdel = (-1.0 if sd < 0 else 1.0) * delta
    return p0 + sdel * n0, p1 + sdel * n1, p2 + sdel * n2


@njit
def prepare(rows, d, t, p, n_out, err, mat, amb, lq, need_rule, eps, tiny,
            D, N, cos_out, Dn, delta, I, dist, nl, facing, need, c, fo, fd):
    """Stage 3 and the feelers' rays for m hits: hit i is ray rows[i] of d, t (n, ...) and row i of
    p, n_out, err, mat and of every output. Returns nf, the feelers written to fo, fd (capacity
    m L, in (hit, light) row-major order, where ``need``)."""
    nlights = lq.shape[0]
    nf = 0
    for i in range(rows.shape[0]):
        r = rows[i]
        dx, dy, dz = d[r, 0], d[r, 1], d[r, 2]
        ln = math.sqrt(dot3(dx, dy, dz, dx, dy, dz, True))
        D0, D1, D2 = dx / ln, dy / ln, dz / ln
        D[i, 0], D[i, 1], D[i, 2] = D0, D1, D2
        n0, n1, n2 = n_out[i, 0], n_out[i, 1], n_out[i, 2]
        co = dot3(n0, n1, n2, D0, D1, D2, True)
        cos_out[i] = co
        if co > 0:
            N0, N1, N2 = -n0, -n1, -n2
        else:
            N0, N1, N2 = n0, n1, n2
        N[i, 0], N[i, 1], N[i, 2] = N0, N1, N2
        kt = mat[i, 8]
        alpha = 1.0 - kt
        ka = mat[i, 3]
        for q in range(3):
            I[i, q] = ((alpha * ka) * mat[i, q]) * amb[q]
        # tracer.offsets.offset_distance
        mp = max(abs(p[i, 0]), abs(p[i, 1]), abs(p[i, 2]))
        md = max(abs(dx), abs(dy), abs(dz))
        de = ((64 * eps) * (mp + abs(t[r]) * md) + tiny) + 4.0 * err[i]
        delta[i] = de
        w = 2.0 * dot3(D0, D1, D2, N0, N1, N2, True)
        R0, R1, R2 = D0 - w * N0, D1 - w * N1, D2 - w * N2
        Dn[i, 0], Dn[i, 1], Dn[i, 2] = R0, R1, R2
        kd = mat[i, 4]
        ks = mat[i, 5]
        for k in range(nlights):
            L0 = lq[k, 0] - p[i, 0]
            L1 = lq[k, 1] - p[i, 1]
            L2 = lq[k, 2] - p[i, 2]
            ds = math.sqrt(dot3(L0, L1, L2, L0, L1, L2, True))
            dist[i, k] = ds
            h0, h1, h2 = L0 / ds, L1 / ds, L2 / ds
            v = dot3(N0, N1, N2, h0, h1, h2, True)
            nl[i, k] = v
            # The highlight's cosine: the mirror direction against L/|L| (shading._local's R.L).
            c[i, k] = dot3(R0, R1, R2, h0, h1, h2, True)
            fa = v >= NL_MIN
            facing[i, k] = fa
            # need_rule: 0 only where diffuse or specular, 1 wherever facing (plan flags, lit AOV)
            ne = fa and (need_rule[k] == 1 or kd > 0 or ks > 0) and need_rule[k] >= 0
            need[i, k] = ne
            if ne:
                # tracer.offsets.spawn_ray towards the light, then the feeler o + t (q - o).
                o0, o1, o2 = spawn_origin(p[i, 0], p[i, 1], p[i, 2], n0, n1, n2, de, h0, h1, h2)
                fo[nf, 0], fo[nf, 1], fo[nf, 2] = o0, o1, o2
                fd[nf, 0], fd[nf, 1], fd[nf, 2] = lq[k, 0] - o0, lq[k, 1] - o1, lq[k, 2] - o2
                nf += 1
    return nf


@njit
def prepare_outputs(n, nlights):
    """The arrays :func:`prepare` fills, for ``n`` hits and ``nlights`` lights, in its argument order:
    D, N (n, 3), cos_out (n,), Dn (n, 3), delta (n,), I (n, 3), dist, nl (n, L),
    facing, need (n, L) bool, c (n, L), fo, fd (n L, 3)."""
    return (np.empty((n, 3)), np.empty((n, 3)), np.empty(n), np.empty((n, 3)), np.empty(n), np.empty((n, 3)),
            np.empty((n, nlights)), np.empty((n, nlights)),
            np.empty((n, nlights), np.bool_), np.empty((n, nlights), np.bool_), np.empty((n, nlights)),
            np.empty((n * nlights, 3)), np.empty((n * nlights, 3)))


@njit
def finish(mat, lc, inv_sq, sw_all, dist, nl, facing, s, I, lit):
    n = mat.shape[0]
    for i in range(n):
        kd = mat[i, 4]
        alpha = 1.0 - mat[i, 8]
        for k in range(lc.shape[0]):
            fa = facing[i, k]
            sk = s[i, k]
            lit[i, k] = sk if fa else 0.0
            ds = dist[i, k]
            wd = ((kd * nl[i, k]) if fa else 0.0) * alpha
            sw = sw_all[i, k]
            for q in range(3):
                lcs = lc[k, q] * sk
                if inv_sq[k]:
                    lcs = lcs / (ds * ds)
                I[i, q] += (wd * mat[i, q]) * lcs + sw * lcs


def light_tables(integ, primary):
    """The lights as the kernels take them: need_rule (L,) int64 (see prepare), positions lq and
    colours lc (L, 3) float64, inverse-square flags (L,) bool."""
    lights = integ.lights
    nlights = len(lights)
    plan = integ.plan
    lit_aov = primary is not None and "lit" in plan.aovs
    need_rule = np.array([(1 if (lit_aov or not plan.shade_only_lit_terms) else 0) if plan.feel_lights[k] else -1
                          for k in range(nlights)], np.int64)
    lq = np.array([q.astype(float) for q, _, _ in lights], float).reshape(nlights, 3)
    lc = np.array([c for _, c, _ in lights], float).reshape(nlights, 3)
    inv_sq = np.array([b for _, _, b in lights], np.bool_)
    return need_rule, lq, lc, inv_sq


@njit
def _highlight_inputs(mat, facing, c):
    """The (hit, light) pairs whose highlight needs a power, in row-major order: their c and
    shininess (q,), and flat positions (q,) into (n, L)."""
    n, nl_ = c.shape
    q = 0
    for i in range(n):
        if mat[i, 5] > 0:
            for k in range(nl_):
                if facing[i, k] and c[i, k] > 0:
                    q += 1
    base = np.empty(q)
    expo = np.empty(q)
    pos = np.empty(q, np.int64)
    q = 0
    for i in range(n):
        if mat[i, 5] > 0:
            for k in range(nl_):
                if facing[i, k] and c[i, k] > 0:
                    base[q] = c[i, k]
                    expo[q] = mat[i, 6]
                    pos[q] = i * nl_ + k
                    q += 1
    return base, expo, pos


@njit
def _highlight_scatter(mat, pw, pos, sw):
    nl_ = sw.shape[1]
    for q in range(pos.shape[0]):
        i = pos[q] // nl_
        sw[i, pos[q] - i * nl_] = mat[i, 5] * pw[q]


def highlight_weights(mat, facing, c):
    """ks c^shininess (n, L) where a highlight can be, else 0: the power in numpy, whose SIMD pow
    is not libm's (one call over every pair that needs it; elementwise, so the same bits as the
    numpy path's per-light calls)."""
    base, expo, pos = _highlight_inputs(mat, facing, c)
    with np.errstate(over="ignore", under="ignore"):
        pw = np.power(base, expo)
    sw = np.zeros(c.shape)
    _highlight_scatter(mat, pw, pos, sw)
    return sw


def local_shading(integ, h, oo, dd, p, n_out, err, mat, primary, idx):
    """Integrator._local, compiled: the same (D, N, cos_out, Dn, delta, I)."""
    n = len(h.t)
    nlights = len(integ.lights)
    need_rule, lq, lc, inv_sq = light_tables(integ, primary)
    D, N, cos_out, Dn, delta, I, dist, nl, facing, need, c, fo, fd = prepare_outputs(n, nlights)
    fi = np.finfo(np.float64)
    prepare(np.arange(n), np.ascontiguousarray(dd, float), np.ascontiguousarray(h.t, float),
            np.ascontiguousarray(p, float), np.ascontiguousarray(n_out, float),
            np.ascontiguousarray(err, float), np.ascontiguousarray(mat),
            np.asarray(integ.ambient_light, float), lq, need_rule, float(fi.eps), float(fi.tiny),
            D, N, cos_out, Dn, delta, I, dist, nl, facing, need, c, fo, fd)
    # The feelers, as the numpy path sends them: one batch per light (fo, fd hold them by hit, then light).
    s = facing.astype(float)
    row = (np.cumsum(need.ravel()) - 1).reshape(need.shape)
    for k in range(nlights):
        j = np.nonzero(need[:, k])[0]
        if len(j):
            s[j, k] = integ._transmittance(fo[row[j, k]], fd[row[j, k]])
    # The highlight's power in numpy (its pow is not libm's), only where a highlight can be.
    sw = highlight_weights(mat, facing, c)
    lit = np.empty((n, nlights))
    finish(np.ascontiguousarray(mat), lc, inv_sq, sw, dist, nl, facing, s, I, lit)
    if primary is not None:
        primary.lit[idx] = lit
    return D, N, cos_out, Dn, delta, I
