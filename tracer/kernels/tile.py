"""One compiled pass per batch of rays: nearest hit to local shading (stages 1-4).

Where every stage can run compiled (binary shadows, float64, every object
compiled), this module runs Integrator.radiance's stages 1-4 for a batch of
rays without numpy glue between them:

1. :func:`direct_a` -- the nearest hits (trace), the hit records of the
   winners (surface), stage 3, the feeler set-up and the highlights' cosines
   (shade.prepare), and every light's shadow feelers as one any-hit batch
   (trace);
2. the highlights' powers in numpy (its SIMD pow differs from libm's in the
   last bit, as in shade.local_shading);
3. stage 4 (shade.finish).

tracer/kernels/tree.py runs it for every generation of the light tree.

The same kernels as the staged path, on the same values in the same order:
the image is bit-identical (tests/test_backends.py renders both).
"""

from __future__ import annotations

import numpy as np

from .._jit import njit
from .shade import finish, highlight_weights, light_tables, prepare, prepare_outputs
from .surface import surface
from .trace import trace

__all__ = ["direct_stages", "stages_ok"]


@njit
def direct_a(o, d, S, O, T, M, K, C, extents, counts, L_stretch, M_fn, mat_table, amb, lq, need_rule, eps, tiny,
             ftmax, h_t, h_obj, h_leaf, h_part, h_sign):
    n = o.shape[0]
    nl_ = lq.shape[0]
    tmn = np.zeros(n)
    tmx = np.full(n, np.inf)
    # Stage 1: nearest hits. ``any_hit`` as a run-time flag, not a literal: both queries then
    # share the one compiled trace that Engine.intersect uses too (a literal compiles it again).
    closest = n < 0
    trace(o, d, tmn, tmx, closest, extents, S, O, T, M, K, C, h_t, h_obj, h_leaf, h_part, h_sign, counts)
    m = 0
    for i in range(n):
        if h_obj[i] >= 0:
            m += 1
    idx = np.empty(m, np.int64)
    j = 0
    for i in range(n):
        if h_obj[i] >= 0:
            idx[j] = i
            j += 1
    mat = np.empty((m, mat_table.shape[1]))
    for a in range(m):
        for q in range(mat_table.shape[1]):
            mat[a, q] = mat_table[h_leaf[idx[a]], q]
    # Stage 2: hit records of the winners (read through idx, not copied out).
    p = np.empty((m, 3))
    n_out = np.empty((m, 3))
    err = np.empty(m)
    L_kind, L_xf, L_par, L_mesh = S
    surface(idx, o, d, h_t, h_leaf, h_part, h_sign, L_kind, L_xf, L_par, L_stretch, L_mesh, M_fn, M[2], p, n_out,
            err, True)
    # Stage 3, the feelers' rays (already in one batch) and the highlights' cosines.
    D, N, cos_out, Dn, delta, I, dist, nl, facing, need, c, fo, fd = prepare_outputs(m, nl_)
    nf = prepare(idx, d, h_t, p, n_out, err, mat, amb, lq, need_rule, eps, tiny, D, N, cos_out, Dn, delta, I, dist,
                 nl, facing, need, c, fo, fd)
    # Stage 4a: every light's feelers, one any-hit batch (each ray's answer is its own).
    fo = fo[:nf]
    fd = fd[:nf]
    f_t = np.empty(nf)
    f_obj = np.empty(nf, np.int64)
    f_leaf = np.empty(nf, np.int64)
    f_part = np.empty(nf, np.int64)
    f_sign = np.empty(nf, np.int8)
    trace(fo, fd, np.zeros(nf), np.full(nf, ftmax), not closest, extents, S, O, T, M, K, C, f_t, f_obj, f_leaf, f_part,
          f_sign, counts)
    s = np.empty((m, nl_))
    f = 0
    for a in range(m):
        for k in range(nl_):
            s[a, k] = 1.0 if facing[a, k] else 0.0
            if need[a, k]:
                s[a, k] = 0.0 if f_obj[f] >= 0 else 1.0
                f += 1
    return idx, mat, p, n_out, I, dist, nl, facing, s, c, nf, D, N, cos_out, Dn, delta


def stages_ok(integ, record=None) -> bool:
    """Whether every stage of Integrator.radiance can run compiled (:func:`direct_stages`)."""
    eng = integ.engine
    return (record is None and eng.backend == "numba" and eng.dtype == np.float64
            and not integ.transparent_shadows and not eng.compiled().deferred)


def direct_stages(integ, o, d, *, primary=None):
    """Integrator.radiance's stages 1-4 in one compiled pass (rays already counted).

    Returns
    -------
    hits : Hits of all n rays; idx (m,) the rays that hit; p, n_out (m, 3); mat (m, 10);
    D, N (m, 3), cos_out (m,), Dn (m, 3), delta (m,), I (m, 3): as Integrator._local.
    """
    from ..hits import Hits
    from ..offsets import feeler_t_max

    eng = integ.engine
    cs = eng.compiled()
    n = len(o)
    need_rule, lq, lc, inv_sq = light_tables(integ, primary)
    counts = getattr(eng._local, "counts", None)
    if counts is None:
        counts = np.zeros((0, 3), np.int64)
    h_t = np.empty(n)
    h_obj = np.empty(n, np.int64)
    h_leaf = np.empty(n, np.int64)
    h_part = np.empty(n, np.int64)
    h_sign = np.empty(n, np.int8)
    fi = np.finfo(np.float64)
    idx, mat, p, n_out, I, dist, nl, facing, s, c, nf, D, N, cos_out, Dn, delta = direct_a(
        np.ascontiguousarray(o, float), np.ascontiguousarray(d, float), cs.S, cs.O, cs.T, cs.M, cs.K, cs.C,
        bool(eng.extents), counts, cs.stretch, cs.M_fn, np.ascontiguousarray(eng.mat_table),
        np.asarray(integ.ambient_light, float), lq, need_rule, float(fi.eps), float(fi.tiny),
        float(feeler_t_max(np.float64)), h_t, h_obj, h_leaf, h_part, h_sign)
    if nf:
        integ.rays["shadow"] += int(nf)
    sw = highlight_weights(mat, facing, c)
    lit = np.empty(s.shape)
    finish(mat, lc, inv_sq, sw, dist, nl, facing, s, I, lit)
    hits = Hits(h_t, h_obj, h_leaf, h_part, h_sign)
    if primary is not None:
        primary.hits = hits
        primary.p[idx] = p
        primary.n_out[idx] = n_out
        primary.lit[idx] = lit
    return hits, idx, p, n_out, mat, D, N, cos_out, Dn, delta, I
