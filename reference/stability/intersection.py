"""Intersection cases: slab and box tests, zero-thickness boxes, box edges, the cylinder and the cone (S05-S07,
S12, S13).
"""

from __future__ import annotations

import math
import time

import numpy as np

from raycheck.tracer.transforms import translate as _T

from .. import exact as X
from ._common import (
    _DT,
    _R,
    EPS,
    CaseInput,
    Config,
    NotAvailable,
    _case,
    _hit_config,
    _incidence_condition,
    _max,
    _node,
    _nonfinite_hits,
    _oracle,
    _oracle_config,
    _per_config,
    _rand_unit,
    _rel_err,
    _result,
    _Rgen,
    _round_rays,
    _run_intersect,
    _scene,
    _tlist_problems,
    _tlist_scale,
    _trace_intersect,
    _trace_tl,
    _unit,
)

# ---------------------------------------------------------------------------
# S05 -- slab test with zero direction components
# ---------------------------------------------------------------------------


def _s05_rays(rng, n_random):
    o, d, labels = [], [], []
    for axis in range(3):
        j, k = (axis + 1) % 3, (axis + 2) % 3
        for side in (-1.0, 1.0):
            for dz in (0.0, -0.0):
                for where, val in (("inside", 0.5 * side), ("on", 1.0 * side), ("outside", 2.0 * side)):
                    oo = np.zeros(3)
                    dd = np.zeros(3)
                    oo[axis], dd[axis] = val, dz
                    oo[j], dd[j] = -3.0, 1.0
                    oo[k], dd[k] = 0.0, 0.125
                    o.append(oo)
                    d.append(dd)
                    labels.append(f"axis {axis} side {side:+.0f} d={'-0' if math.copysign(1, dz) < 0 else '+0'} "
                                  f"origin {where}")
    vals_o = np.array([-2.0, -1.0, -0.5, -0.0, 0.0, 0.5, 1.0, 2.0])
    vals_d = np.array([-0.0, 0.0, -0.5, 0.5, -1.0, 1.0])
    ro = vals_o[rng.integers(0, len(vals_o), (n_random, 3))]
    rd = vals_d[rng.integers(0, len(vals_d), (n_random, 3))]
    keep = np.any(rd != 0, axis=1)
    return (np.concatenate([np.array(o), ro[keep]]), np.concatenate([np.array(d), rd[keep]]),
            labels + ["random"] * int(keep.sum()))


def _gen_s05(rng, *, n, precision):
    o, d, labels = _s05_rays(rng, max(0, n - 36))
    cube = _node("cube")
    sc = _scene([cube], eye=(0.0, 0.0, 0.0), precision=precision)
    cfg = Config("36 combinations + random", sc, o, d, band=0.0, data={"labels": labels})
    t0 = time.perf_counter()
    cfg.exact = X.exact_slab(o, d, [-1, -1, -1], [1, 1, 1])
    cfg.data["prim"] = X.exact_hits(cube, o, d)
    cfg.oracle_s = time.perf_counter() - t0
    cfg.margin = cfg.data["prim"]["margin"]
    return CaseInput("S05", precision, len(o), [cfg])


def _trace_s05(ci, api):
    def one(c):
        with np.errstate(all="ignore"):
            tn, tf = api.slab(c.origins, c.directions, [-1, -1, -1], [1, 1, 1], precision=ci.precision)
            try:
                bn, bf = api.bbox(c.scene, c.origins, c.directions, [-1, -1, -1], [1, 1, 1],
                                  precision=ci.precision)
                bbox_note = ""
            except NotAvailable as e:
                bn = bf = None
                bbox_note = str(e)
        prim = dict(_run_intersect(api, c, ci.precision))
        return {"t_near": tn, "t_far": tf, "bbox_near": bn, "bbox_far": bf, "bbox_note": bbox_note, "prim": prim}

    return _per_config(ci, one)


def _slab_verdicts(near, far, exact, eps):
    """Wrong closed-box verdicts, NaN count and t_near error of one slab implementation."""
    near = np.asarray(near, float)
    far = np.asarray(far, float)
    nan = int(np.count_nonzero(np.isnan(near)) + np.count_nonzero(np.isnan(far)))
    with np.errstate(invalid="ignore"):
        hit = (near <= far) & (far >= 0)
    m = exact["hit"] & hit & np.isfinite(exact["t_near"])
    err = _max(np.abs(near[m] - exact["t_near"][m]) / np.maximum(np.abs(exact["t_near"][m]), 1.0))
    return hit, nan, err


def _check_s05(ci, tr):
    c = ci.configs[0]
    r = tr[c.label]
    ex = c.exact
    eps = EPS[ci.precision]
    hit_s, nan_s, err_s = _slab_verdicts(r["t_near"], r["t_far"], ex, eps)
    wrong_slab = hit_s != ex["hit"]
    res = {"label": c.label, "n": len(hit_s), "wrong_slab": int(wrong_slab.sum()),
           "wrong_slab_36": int(wrong_slab[:36].sum()), "nan_slab": nan_s}
    wrong_box = np.zeros(len(hit_s), bool)
    nan_b, err_b = 0, 0.0
    if r["bbox_near"] is not None:
        hit_b, nan_b, err_b = _slab_verdicts(r["bbox_near"], r["bbox_far"], ex, eps)
        wrong_box = hit_b != ex["hit"]
        res.update(wrong_bbox=int(wrong_box.sum()), wrong_bbox_36=int(wrong_box[:36].sum()), nan_bbox=nan_b)
    else:
        res["bbox_note"] = r["bbox_note"]
    # the cube primitive: regularised (a ray that only touches an edge is no hit), strict t > 0
    prim = r["prim"]
    wrong_prim = (np.asarray(prim["hit"], bool) != c.data["prim"]["hit"]) & (np.abs(c.margin) > 0)
    nonf = nan_s + nan_b + _nonfinite_hits(prim)
    res.update(wrong_primitive=int(wrong_prim.sum()), wrong_primitive_36=int(wrong_prim[:36].sum()),
               nonfinite=nonf, worst_error=max(err_s, err_b), tracer_s=r["_s"],
               wrong=int(wrong_slab.sum() + wrong_box.sum() + wrong_prim.sum()))
    failing = np.nonzero((wrong_slab | wrong_box | wrong_prim)[:36])[0]
    res["failing_combinations"] = [c.data["labels"][i] for i in failing]
    res["passed"] = res["wrong"] == 0 and nonf == 0 and res["worst_error"] <= 8 * eps
    return _result(CASES["S05"], ci, [res], error_label="t_near error")

# ---------------------------------------------------------------------------
# S06 -- zero-thickness bounding boxes
# ---------------------------------------------------------------------------


def _gen_s06(rng, *, n, precision):
    tri = {"vertices": np.array([[-1.0, -1.0, 0.5], [1.0, -1.0, 0.5], [0.0, 1.0, 0.5]]),
           "faces": np.array([[0, 1, 2]])}
    quad = {"vertices": np.array([[-1.0, -0.25, -1.0], [1.0, -0.25, -1.0], [1.0, -0.25, 1.0], [-1.0, -0.25, 1.0]]),
            "faces": np.array([[0, 1, 2], [0, 2, 3]])}
    setups = [("triangle z=0.5", tri, np.eye(4)), ("square y=-0.25 at 1e3", quad, _T([1e3, 0.0, 0.0])),
              ("triangle x=const (rotated 90)", tri, _R(1, 90.0))]
    configs = []
    for label, mesh, M in setups:
        node = _node("mesh", M, mesh)
        V = (M[:3, :3] @ mesh["vertices"].T).T + M[:3, 3]
        F = mesh["faces"]
        k = rng.integers(0, len(F), n)
        w = rng.dirichlet([1.0, 1.0, 1.0], n) * 0.97 + 0.01
        tgt = np.einsum("ni,nij->nj", w, V[F[k]])
        nrm = np.cross(V[F[0, 1]] - V[F[0, 0]], V[F[0, 2]] - V[F[0, 0]])
        nrm = _unit(nrm)
        side = np.where(rng.uniform(size=n) < 0.5, -1.0, 1.0)
        dirs = _rand_unit(rng, n)
        dirs = dirs - np.sum(dirs * nrm, 1)[:, None] * nrm * 0.5  # oblique
        o = tgt + side[:, None] * 3.0 * (nrm + 0.7 * _unit(dirs))
        eye = V.mean(0)
        o, d = _round_rays(o, tgt - o, eye, precision)
        sc = _scene([node], eye=eye, precision=precision, extents=True)
        cfg = _oracle_config(label, sc, node, o, d, band=1e-9)
        configs.append(cfg)
    return CaseInput("S06", precision, n, configs)


def _check_s06(ci, tr):
    out = []
    for c in ci.configs:
        r = tr[c.label]
        crossing = c.exact["hit"] & (np.asarray(c.margin) > c.band)
        rejected = crossing & ~np.asarray(r["hit"], bool)
        res = _hit_config(c, r, t_tol=1e-12 if ci.precision == "float64" else 1e-5)
        res["crossing"] = int(crossing.sum())
        res["rejected_crossing"] = int(rejected.sum())
        res["accepted_fraction"] = 1.0 - rejected.sum() / max(1, crossing.sum())
        res["passed"] = res["passed"] and rejected.sum() == 0
        out.append(res)
    return _result(CASES["S06"], ci, out, error_label="rel t error")

# ---------------------------------------------------------------------------
# S07 -- rays at box edges and corners
# ---------------------------------------------------------------------------


def _gen_s07(rng, *, n, precision):
    dt = _DT[precision]
    kind = rng.integers(0, 3, n)  # 0, 1: an edge; 2: a corner
    tgt = rng.choice([-1.0, 1.0], (n, 3))
    free = rng.integers(0, 3, n)
    edge = kind < 2
    tgt[edge, free[edge]] = rng.uniform(-1, 1, edge.sum())
    tgt = tgt.astype(dt)
    jit = rng.integers(-4, 5, (n, 3))
    tgt = tgt + jit * np.spacing(np.abs(tgt).astype(dt)).astype(float)
    o = 1e3 * _rand_unit(rng, n)
    o, d = _round_rays(o, tgt - o, (0.0, 0.0, 0.0), precision)
    if precision == "float32":
        o = o.astype(np.float32).astype(float)
    cube = _node("cube")
    sc = _scene([cube], eye=(0.0, 0.0, 0.0), precision=precision)
    cfg = Config("cube edges and corners from 1e3", sc, o, d, band=0.0)
    t0 = time.perf_counter()
    cfg.exact = X.exact_slab(o, d, [-1, -1, -1], [1, 1, 1])
    cfg.data["prim"] = X.exact_hits(cube, o, d)
    cfg.oracle_s = time.perf_counter() - t0
    cfg.margin = cfg.data["prim"]["margin"]
    return CaseInput("S07", precision, n, [cfg])


def _check_s07(ci, tr):
    c = ci.configs[0]
    r = tr[c.label]
    eps = EPS[ci.precision]
    hit_s, nan_s, _ = _slab_verdicts(r["t_near"], r["t_far"], c.exact, eps)
    fm_slab = c.exact["hit"] & ~hit_s
    res = {"label": c.label, "n": len(hit_s), "false_misses_slab": int(fm_slab.sum()),
           "false_hits_slab": int((~c.exact["hit"] & hit_s).sum())}
    fm_box = np.zeros(len(hit_s), bool)
    nan_b = 0
    if r["bbox_near"] is not None:
        hit_b, nan_b, _ = _slab_verdicts(r["bbox_near"], r["bbox_far"], c.exact, eps)
        fm_box = c.exact["hit"] & ~hit_b
        res.update(false_misses_bbox=int(fm_box.sum()), false_hits_bbox=int((~c.exact["hit"] & hit_b).sum()))
    else:
        res["bbox_note"] = r["bbox_note"]
    prim = r["prim"]
    hp = np.asarray(prim["hit"], bool)
    ex = c.data["prim"]
    fm_prim = ex["hit"] & ~hp
    m = ex["hit"] & hp
    err = _max(_rel_err(np.asarray(prim["t"])[m], ex["t"][m]))
    nonf = _nonfinite_hits(prim) + nan_s + nan_b
    res.update(false_misses_primitive=int(fm_prim.sum()), false_hits_primitive=int((~ex["hit"] & hp).sum()),
               wrong=int(fm_slab.sum() + fm_box.sum() + fm_prim.sum()), worst_error=err, nonfinite=nonf,
               tracer_s=r["_s"], worst_false_miss_chord=_max(np.asarray(c.margin)[fm_prim]))
    res["passed"] = res["wrong"] == 0 and nonf == 0
    return _result(CASES["S07"], ci, [res], error_label="rel t error (primitive)")

# ---------------------------------------------------------------------------
# S12 -- cylinder with axis-parallel rays
# ---------------------------------------------------------------------------


def _gen_s12(rng, *, n, precision):
    configs = []
    xy = rng.uniform(-1.5, 1.5, (n, 2))
    zc = rng.choice([-2.0, 0.5, 3.0], n)
    sgn = np.where(zc > 1, -1.0, np.where(zc < 0, 1.0, rng.choice([-1.0, 1.0], n)))
    o_obj = np.c_[xy, zc]
    tilt = 1e-12 * _unit(rng.normal(size=(n, 2)))
    setups = [("s=1 axis-parallel", np.eye(4), {"s": 1.0, "open": False}, 0.0),
              ("s=1 tilt 1e-12", np.eye(4), {"s": 1.0, "open": False}, 1.0),
              ("open s=1 axis-parallel", np.eye(4), {"s": 1.0, "open": True}, 0.0),
              ("s=1 rotated, world-axis-parallel", _T([0.5, -1.0, 2.0]) @ _Rgen(), {"s": 1.0, "open": False}, 0.0)]
    for label, M, params, tl in setups:
        node = _node("tapered_cylinder", M, params)
        d_obj = np.c_[tl * tilt, sgn]
        o = (M[:3, :3] @ o_obj.T).T + M[:3, 3]
        d = (M[:3, :3] @ d_obj.T).T
        eye = M[:3, 3]
        o, d = _round_rays(o, d, eye, precision)
        sc = _scene([node], eye=eye, precision=precision)
        cfg = _oracle_config(label, sc, node, o, d, band=1e-9 if precision == "float64" else 1e-5)
        configs.append(cfg)
    return CaseInput("S12", precision, n, configs)


def _check_s12(ci, tr):
    out = []
    tol = 1e-12 if ci.precision == "float64" else 1e-5
    for c in ci.configs:
        res = _hit_config(c, tr[c.label], t_tol=tol, t_mask=np.abs(c.margin) > 1e-6)
        out.append(res)
    # continuity: tilt 1e-12 against tilt 0 (same rays otherwise)
    a, b = tr["s=1 axis-parallel"], tr["s=1 tilt 1e-12"]
    m0 = ci.configs[0].margin
    away = np.abs(m0) > 1e-6
    ha, hb = np.asarray(a["hit"], bool), np.asarray(b["hit"], bool)
    jump = away & ((ha != hb) | (ha & hb & (_rel_err(b["t"], a["t"]) > 1e-9)))
    out.append({"label": "continuity tilt 0 -> 1e-12", "n": int(len(ha)), "wrong": int(jump.sum()),
                "worst_error": _max(_rel_err(np.asarray(b["t"])[away & ha & hb], np.asarray(a["t"])[away & ha & hb])),
                "nonfinite": 0, "passed": int(jump.sum()) == 0})
    return _result(CASES["S12"], ci, out, error_label="rel t error (margin > 1e-6)")

# ---------------------------------------------------------------------------
# S13 -- cone: generator-parallel and apex rays
# ---------------------------------------------------------------------------

_TRIPLES = np.array([[3, 4, 5], [4, 3, 5], [5, 12, 13], [12, 5, 13], [8, 15, 17], [15, 8, 17], [1, 0, 1], [0, 1, 1]],
                    float)


def _gen_s13(rng, *, n, precision):
    configs = []
    cone = {"s": 0.0, "open": False}
    node = _node("tapered_cylinder", np.eye(4), cone)
    # generator-parallel: (dx, dy, dz) with dx^2 + dy^2 = dz^2 exactly
    tr_ = _TRIPLES[rng.integers(0, len(_TRIPLES), n)]
    sx, sy = rng.choice([-1.0, 1.0], (2, n))
    d = np.c_[sx * tr_[:, 0], sy * tr_[:, 1], tr_[:, 2]] * (2.0 ** rng.integers(-3, 3, n))[:, None]
    d = d * rng.choice([-1.0, 1.0], n)[:, None]
    o = rng.uniform(-1.2, 1.2, (n, 3)) * [1, 1, 0.6] + [0, 0, 0.5] - 3.0 * d / np.linalg.norm(d, axis=1)[:, None]
    o, d = _round_rays(o, d, (0.0, 0.0, 0.0), precision)
    sc = _scene([node], precision=precision)
    cfg = _oracle_config("generator-parallel (A = 0)", sc, node, o, d, band=1e-9 if precision == "float64" else 1e-4)
    configs.append(cfg)
    # exact apex rays: o = apex - 2 d with small integer d
    node = _node("tapered_cylinder", np.eye(4), cone)
    dint = rng.integers(-5, 6, (n, 3)).astype(float)
    dint[np.all(dint == 0, axis=1)] = [0.0, 0.0, 1.0]
    half = n // 2
    o = np.array([0.0, 0.0, 1.0]) - 2.0 * dint
    # and rays aimed at the apex from random points (rounded: within ulps of it)
    o2 = 3.0 * _rand_unit(rng, n - half) + [0, 0, 0.5]
    o[half:] = o2
    dint[half:] = np.array([0.0, 0.0, 1.0]) - o2
    o, d = _round_rays(o, dint, (0.0, 0.0, 0.0), precision)
    sc = _scene([node], precision=precision)
    cfg = Config("through the apex", sc, o, d, band=1e-9 if precision == "float64" else 1e-4)
    cfg.exact = _oracle(cfg, node, o, d)
    dn = np.linalg.norm(d, axis=1)
    cfg.margin = np.array([float(np.sum(a[:, 1] - a[:, 0])) if len(a) else 0.0
                           for a in cfg.exact["intervals"]]) * dn
    configs.append(cfg)
    return CaseInput("S13", precision, n, configs)


def _cone_condition(o, d, crossings):
    """Per ray (n,): the largest incidence condition number over its crossings with the s = 0 cone.

    The side x^2 + y^2 = (1 - z)^2 has the gradient (x, y, 1 - z) (0 at the apex: inf there), the base
    z = 0 the normal (0, 0, -1). o, d (n, 3); crossings: n arrays of t. 1 where there are none.
    """
    out = np.ones(len(o))
    for i, ts in enumerate(crossings):
        ts = np.asarray(ts, float)
        ts = ts[np.isfinite(ts)]
        if not len(ts):
            continue
        p = o[i] + ts[:, None] * d[i]
        base = np.abs(p[:, 2]) <= 1e-9 * (1 + np.abs(p).max(1))
        n = np.where(base[:, None], [0.0, 0.0, -1.0], np.c_[p[:, 0], p[:, 1], 1.0 - p[:, 2]])
        out[i] = float(np.max(_incidence_condition(np.broadcast_to(d[i], n.shape), n)))
    return out


def _check_s13(ci, tr):
    out = []
    eps = EPS[ci.precision]
    for c in ci.configs:
        r = tr[c.label]
        res = _hit_config(c, r, t_tol=np.inf)
        n_nan = int(np.count_nonzero(np.isnan(np.asarray(r["t"], float))))
        hit = np.asarray(r["hit"], bool)
        n_nan += int(np.count_nonzero(~np.all(np.isfinite(np.asarray(r["N"], float)[hit]), axis=1)))
        dn = np.linalg.norm(c.directions, axis=1)
        sc = _tlist_scale(c.exact["intervals"], dn)
        # apex contacts may be reported as zero-length pairs (consistent); slivers inside the band may differ.
        # A ray that leaves the side nearly along it (next to the apex) has an exit t good only to
        # eps |p| / |cos|: the rounding allowance grows with that incidence condition number.
        cond = _cone_condition(c.origins, c.directions, c.exact["crossings"])
        tol = c.band * sc + 1e3 * eps * sc * cond
        bad, zero, differ = _tlist_problems(r["tlists"], c.exact["intervals"], eps, tol=tol, short=tol)
        _, _, differ_unscaled = _tlist_problems(r["tlists"], c.exact["intervals"], eps,
                                                tol=c.band * sc + 1e3 * eps * sc, short=c.band * sc + 1e3 * eps * sc)
        excused = differ_unscaled & ~differ
        res.update(nan_t_or_n=n_nan, malformed_tlists=int(bad.sum()), zero_length_pieces_info=int(zero.sum()),
                   tlists_differ_from_oracle=int(differ.sum()), excused_by_condition_info=int(excused.sum()),
                   least_condition_excused_info=float(np.min(cond[excused])) if excused.any() else 0.0)
        res["wrong"] = int(res["wrong"] + bad.sum() + differ.sum())
        res["passed"] = res["wrong"] == 0 and res["nonfinite"] == 0 and n_nan == 0
        out.append(res)
    return _result(CASES["S13"], ci, out, error_label="-")


CASES: dict = {c.id: c for c in [
    _case("S05", "Slab test with d_i = +-0 and the origin on a slab plane",
          "Equals the exact closed-box predicate for all 36 combinations; no NaN reaches t_min/t_max.",
          _gen_s05, _trace_s05, _check_s05, n_full=10_000, n_fast=500),
    _case("S06", "Zero-thickness bounding boxes",
          "100 % of crossing rays accepted.", _gen_s06, _trace_intersect, _check_s06, n_full=10_000, n_fast=400),
    _case("S07", "Rays at box edges and corners from 1e3 away",
          "0 false misses in f32 and f64 (bounding-box slab and cube primitive); extra false hits allowed.",
          _gen_s07, _trace_s05, _check_s07, n_full=20_000, n_fast=1000),
    _case("S12", "Tapered cylinder s = 1: axis-parallel rays and a 1e-12 tilt",
          "No NaN; caps still found; a 1e-12 tilt gives results continuous with tilt 0.",
          _gen_s12, _trace_intersect, _check_s12, n_full=10_000, n_fast=400),
    _case("S13", "Cone s = 0: generator-parallel and apex rays",
          "No NaN in t or n; apex rays give consistent entry/exit pairs (t-lists match the oracle's within the "
          "band plus rounding scaled by the incidence condition number 1/|cos|).", _gen_s13, _trace_tl, _check_s13,
          n_full=10_000, n_fast=400),
]}
