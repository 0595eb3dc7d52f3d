"""The whole light tree compiled, generation by generation (float64, bit for bit).

Integrator.radiance walks the light tree depth-first in numpy: each call
traces a batch, shades it, and recurses into the refracted, totally
internally reflected and reflected batches. Here the same tree is grown
breadth-first, one *generation* of rays at a time, with every per-ray step
compiled:

1. a generation's nearest hits, hit records and local shading (stages 1-4:
   tracer/kernels/tile.py, :func:`direct_stages`, the highlight's power in
   numpy as everywhere);
2. :func:`spawn` -- each hit's children, exactly as Integrator.radiance
   makes them (refraction or the straight continuation of ior 1, total
   internal reflection, reflection; adaptive depth control; the depth and
   continuation limits; tracer.offsets.spawn_ray), in the order the numpy
   path adds them;
3. after the last generation, :func:`gather` -- from the deepest generation
   up, each ray's colour (its hit's local colour plus what its own children
   added, or the background) added to its parent's, scaled by the parent's
   transmit or reflect factor.

A node's colour is a sum in a fixed order (its local colour, then the
transmitted or TIR term, then the reflected one), and every term is computed
by the same operations as the numpy path, so the order in which the tree is
walked does not show: the image is bit-identical (tests/test_backends.py).
Rays deeper than max_depth are not made (numpy returns black for them, and
adding 0 changes no colour); neither are rays below the bailout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._jit import njit
from ..spec import MAX_CONTINUATIONS
from .prims import dot3
from .shade import spawn_origin

__all__ = ["tree_ok", "tree_radiance"]

# Ray kinds, as Integrator.rays counts them; and what a child's colour is scaled by.
KINDS = ("primary", "continuation", "refraction", "tir", "reflection")
BY_KT, BY_ONE, BY_KR = 1, 2, 3


@njit
def spawn(idx, p, n_out, mat, D, N, cos_out, Dn, delta, weight, depth, cont, max_depth, max_cont, bailout,
          do_refr, do_refl):
    """The children of one generation's m hits (rows of ``idx`` into the generation's rays).

    Returns o, d (c, 3), parent (c,) (a row of idx), factor (c,) BY_*, weight (c,), depth (c,),
    cont (c,), kind (c,) (an index into KINDS), in the order numpy adds them to their parents.
    """
    m = idx.shape[0]
    cap = 2 * m
    o2 = np.empty((cap, 3))
    d2 = np.empty((cap, 3))
    par = np.empty(cap, np.int64)
    fac = np.empty(cap, np.int64)
    w2 = np.empty(cap)
    dep2 = np.empty(cap, np.int64)
    cont2 = np.empty(cap, np.int64)
    kind2 = np.empty(cap, np.int64)
    c = 0
    for a in range(m):
        i = idx[a]
        w = weight[i]
        dp = depth[i]
        ct = cont[i]
        kr = mat[a, 7]
        kt = mat[a, 8]
        ior = mat[a, 9]
        tir = False
        T0 = T1 = T2 = 0.0
        kid = -1
        kid_depth = 0
        kid_cont = 0
        if do_refr and kt > 0 and kt > bailout:
            straight = ior == 1.0
            t0, t1, t2 = D[a, 0], D[a, 1], D[a, 2]  # ior 1 goes on straight (and never reflects totally)
            if not straight:
                t0, t1, t2, tir = _refract(D[a, 0], D[a, 1], D[a, 2], N[a, 0], N[a, 1], N[a, 2],
                                           (1.0 / ior) if cos_out[a] < 0 else ior)
            go = not tir
            if ct >= max_cont:
                go = go and not straight
            if go:
                T0, T1, T2 = t0, t1, t2
                kid = 1 if straight else 2
                kid_depth = dp if straight else dp + 1
                kid_cont = ct + 1 if straight else ct
            elif tir:
                T0, T1, T2 = Dn[a, 0], Dn[a, 1], Dn[a, 2]
                kid = 3
                kid_depth = dp + 1
                kid_cont = 0
        if kid >= 0:
            wk = w * kt
            if wk >= bailout and kid_depth <= max_depth:
                _child(o2, d2, c, p, n_out, delta, a, T0, T1, T2)
                par[c] = a
                fac[c] = BY_ONE if kid == 3 else BY_KT
                w2[c] = wk
                dep2[c] = kid_depth
                cont2[c] = kid_cont
                kind2[c] = kid
                c += 1
        if do_refl and kr > 0 and not tir:
            wk = w * kr
            if wk >= bailout and dp + 1 <= max_depth:
                _child(o2, d2, c, p, n_out, delta, a, Dn[a, 0], Dn[a, 1], Dn[a, 2])
                par[c] = a
                fac[c] = BY_KR
                w2[c] = wk
                dep2[c] = dp + 1
                cont2[c] = 0
                kind2[c] = 4
                c += 1
    return o2[:c], d2[:c], par[:c], fac[:c], w2[:c], dep2[:c], cont2[:c], kind2[:c]


@njit
def _refract(d0, d1, d2, n0, n1, n2, eta):
    """shading.refract for one unit direction: N turned to face the ray, Heckbert's form,
    renormalised; the mirror direction on total internal reflection. Returns (t0, t1, t2, tir)."""
    if dot3(d0, d1, d2, n0, n1, n2, True) > 0:
        n0, n1, n2 = -n0, -n1, -n2
    cc = -dot3(d0, d1, d2, n0, n1, n2, True)
    k = 1.0 + eta * eta * (cc * cc - 1.0)
    if k < 0:
        t0, t1, t2 = d0 + 2.0 * cc * n0, d1 + 2.0 * cc * n1, d2 + 2.0 * cc * n2
    else:
        g = eta * cc - math.sqrt(k)
        t0, t1, t2 = eta * d0 + g * n0, eta * d1 + g * n1, eta * d2 + g * n2
    ln = math.sqrt(dot3(t0, t1, t2, t0, t1, t2, True))
    return t0 / ln, t1 / ln, t2 / ln, k < 0


@njit
def _child(o2, d2, c, p, n_out, delta, a, x, y, z):
    o2[c, 0], o2[c, 1], o2[c, 2] = spawn_origin(p[a, 0], p[a, 1], p[a, 2], n_out[a, 0], n_out[a, 1], n_out[a, 2],
                                                delta[a], x, y, z)
    d2[c, 0], d2[c, 1], d2[c, 2] = x, y, z


@njit
def fill(color, obj, I, background):
    """color (n, 3): the background where a ray missed (obj < 0), else its hit's row of I (in ray order)."""
    a = 0
    for i in range(obj.shape[0]):
        if obj[i] >= 0:
            for q in range(3):
                color[i, q] = I[a, q]
            a += 1
        else:
            for q in range(3):
                color[i, q] = background[q]


@njit
def gather(I_par, mat_par, par, fac, obj, I_kid, background):
    """Add each child ray's colour (its hit's row of I_kid, in ray order, or the background where
    obj < 0) to its parent's row of I_par, scaled by the parent's kt or kr (mat_par columns 8, 7)."""
    j = 0
    for r in range(par.shape[0]):
        a = par[r]
        f = fac[r]
        hit = obj[r] >= 0
        for q in range(3):
            col = I_kid[j, q] if hit else background[q]
            if f == BY_KT:
                I_par[a, q] += mat_par[a, 8] * col
            elif f == BY_KR:
                I_par[a, q] += mat_par[a, 7] * col
            else:
                I_par[a, q] += col
        if hit:
            j += 1


def tree_ok(integ, record=None) -> bool:
    """Whether Integrator.radiance at depth 1 can run here: every stage compiled, no probe record."""
    from .tile import stages_ok

    return stages_ok(integ, record) and integ.max_depth >= 1


def tree_radiance(integ, o, d, *, kind: str = "primary", primary=None) -> np.ndarray:
    """Integrator.radiance(o, d, 1) for scenes where :func:`tree_ok`: colour (n, 3) float64.

    Parameters
    ----------
    o, d : (n, 3) float64, camera-relative
    kind : the first generation's ray kind (``primary``, or ``aov`` for pixel-centre rays)
    primary : PrimaryInfo, optional, filled from the first generation
    """
    from .tile import direct_stages

    n = len(o)
    color = np.empty((n, 3))
    if n == 0:
        return color
    plan = integ.plan
    do_refr, do_refl = bool(plan.refraction), bool(plan.reflection)
    background = np.asarray(integ.background, float)
    weight = np.ones(n)
    depth = np.ones(n, np.int64)
    cont = np.zeros(n, np.int64)
    kinds = None  # the first generation is all of ``kind``
    gens: list[_Generation] = []
    while len(o):
        # Stage 1: count the generation's rays as the numpy path does, then trace and shade it.
        if kinds is None:
            integ.rays[kind] += len(o)
        else:
            for k, cnt in enumerate(np.bincount(kinds, minlength=len(KINDS))):
                if cnt:
                    integ.rays[KINDS[k]] += int(cnt)
        integ._check_limits(len(o))
        hits, idx, p, n_out, mat, D, N, cos_out, Dn, delta, I = direct_stages(
            integ, o, d, primary=primary if kinds is None else None)
        gen = _Generation(hits.obj, I, mat)
        gens.append(gen)
        if not (do_refr or do_refl) or len(idx) == 0:
            break
        # Stage 2: the next generation.
        o, d, gen.par, gen.fac, weight, depth, cont, kinds = spawn(
            idx, p, n_out, mat, D, N, cos_out, Dn, delta, weight, depth, cont, int(integ.max_depth),
            MAX_CONTINUATIONS, float(integ.adc_bailout), do_refr, do_refl)
    # Stage 3: colours from the deepest generation up.
    for parent, child in zip(gens[-2::-1], gens[:0:-1], strict=True):
        gather(parent.I, parent.mat, parent.par, parent.fac, child.obj, child.I, background)
    fill(color, gens[0].obj, gens[0].I, background)
    return color


@dataclass
class _Generation:
    """One generation of rays: obj (n,) their hits' objects (-1: a miss), I (m, 3) and mat (m, 10)
    of the m hits in ray order; par, fac (c,) its children's parent rows and factors (after spawn)."""

    obj: np.ndarray
    I: np.ndarray
    mat: np.ndarray
    par: np.ndarray | None = None
    fac: np.ndarray | None = None
