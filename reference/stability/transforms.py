"""Transforms: a near-singular matrix and bounding extents of transformed shapes (S14, S20)."""

from __future__ import annotations

import time

import numpy as np

from raycheck.tracer.transforms import scale as _S
from raycheck.tracer.transforms import translate as _T

from .. import exact as X
from ._common import (
    EPS,
    CaseInput,
    Config,
    _angle,
    _case,
    _hit_config,
    _incidence_condition,
    _max,
    _node,
    _nonfinite_hits,
    _oracle_config,
    _per_config,
    _rand_unit,
    _result,
    _Rgen,
    _round_rays,
    _run_intersect,
    _same,
    _scene,
    _unit,
)
from .scale import _TOR, _torus_grazing

# ---------------------------------------------------------------------------
# S14 -- near-singular transforms
# ---------------------------------------------------------------------------

_S14_S = (1e-4, 1e-6, 1e-8, 1e-10, 1e-12)


def _gen_s14(rng, *, n, precision):
    configs = []
    ss = _S14_S if precision == "float64" else (1e-20,)
    for s in ss:
        M = _T([0.25, -0.5, 1.0]) @ _Rgen((31.0, 17.0, -48.0)) @ _S([1.0, 1.0, s]) @ _Rgen((-12.0, 55.0, 7.0))
        node = _node("sphere", M)
        q = _rand_unit(rng, n) * rng.uniform(0, 1, (n, 1)) ** (1 / 3)
        tgt = (M[:3, :3] @ q.T).T + M[:3, 3]
        o = M[:3, 3] + 5.0 * _rand_unit(rng, n)
        eye = M[:3, 3]
        o, d = _round_rays(o, tgt - o, eye, precision)
        sc = _scene([node], eye=eye, precision=precision)
        cfg = _oracle_config(f"s={s:.0e}", sc, node, o, d, band=8 * EPS[precision] / s)
        configs.append(cfg)
    return CaseInput("S14", precision, n, configs)


def _trace_s14(ci, api):
    def one(c):
        try:
            with np.errstate(all="ignore"):
                r = dict(_run_intersect(api, c, ci.precision))
            r["error"] = ""
        except Exception as e:
            r = {"error": f"{type(e).__name__}: {e}", "raised": e}
        return r

    return _per_config(ci, one)


def _check_s14(ci, tr):
    from raycheck.tracer.errors import RaycheckError

    out = []
    for c in ci.configs:
        r = tr[c.label]
        if ci.precision == "float32":
            raised = r.get("raised")
            clear = isinstance(raised, (RaycheckError, ValueError, OverflowError)) and bool(str(raised).strip())
            if raised is None:
                nonf = _nonfinite_hits(r)
                res = _hit_config(c, r, t_tol=1e-4, t_mask=np.asarray(c.margin) > 1e-2)
                res["passed"] = res["passed"] and nonf == 0
                res["note"] = "no error raised; outputs checked instead"
            else:
                res = {"label": c.label, "n": len(c.origins), "error": r["error"], "clear_error": clear,
                       "wrong": 0 if clear else 1, "nonfinite": 0, "worst_error": 0.0, "passed": clear,
                       "tracer_s": r["_s"]}
            out.append(res)
            continue
        if r.get("raised") is not None:
            out.append({"label": c.label, "n": len(c.origins), "error": r["error"], "wrong": len(c.origins),
                        "nonfinite": 0, "worst_error": 0.0, "passed": False})
            continue
        mask = np.asarray(c.margin) > 1e-2
        # The 1e-12 holds for rays that cross the surface steeply; a world ray that grazes the
        # thin ellipsoid has a t no float64 answer can give to 1e-12 (one ulp of the surface
        # moves it by ulp / |cos|), so each ray's error is judged against 1e-12 times its
        # incidence condition number (1 for steep rays).
        res = _hit_config(c, r, t_tol=1e-12, t_mask=mask, cond=_incidence_condition(c.directions, c.exact["N"]))
        both = mask & np.asarray(r["hit"], bool) & c.exact["hit"]
        ang = _angle(np.asarray(r["N"], float)[both], c.exact["N"][both]) if both.any() else np.zeros(0)
        res["normal_error_rad"] = _max(ang)
        res["passed"] = res["passed"] and res["normal_error_rad"] <= 1e-6
        out.append(res)
    return _result(CASES["S14"], ci, out, error_label="rel t error / incidence condition (margin > 1e-2)")


# ---------------------------------------------------------------------------
# S20 -- bounding extents
# ---------------------------------------------------------------------------

_S20_OFF = (0.0, 1e4, 1e8)


def _s20_rays(rng, n, objs):
    """Grazing rays, rays at the object boxes' corners, and random rays."""
    o_all, d_all = [], []
    per = max(1, n // (len(objs) * 3))
    for shape, M, params in objs:
        A, T = M[:3, :3], M[:3, 3]
        # grazing (object space), then mapped to world
        if shape == "sphere":
            q = _rand_unit(rng, per)
            t = _unit(np.cross(q, rng.normal(size=(per, 3))))
            oo = q * (1 + 10.0 ** rng.uniform(-15, -4, per) * rng.choice([-1, 1], per))[:, None] - 3 * t
        elif shape == "torus":
            oo, t = _torus_grazing(rng, per)
        elif shape == "tapered_cylinder":
            s = params["s"]
            phi = rng.uniform(0, 2 * np.pi, per)
            z = rng.uniform(0, 1, per)
            rad = (1 + (s - 1) * z) * (1 + 10.0 ** rng.uniform(-15, -4, per) * rng.choice([-1, 1], per))
            p = np.c_[rad * np.cos(phi), rad * np.sin(phi), z]
            t = np.c_[-np.sin(phi), np.cos(phi), np.zeros(per)]
            oo = p - 3 * t
        else:  # cube: lines in and next to the face planes
            ax = rng.integers(0, 3, per)
            oo = rng.uniform(-1, 1, (per, 3))
            oo[np.arange(per), ax] = rng.choice([-1, 1], per) * (1 + 10.0 ** rng.uniform(-15, -4, per)
                                                                * rng.choice([-1, 1], per))
            t = _rand_unit(rng, per)
            t[np.arange(per), ax] = 0
            t = _unit(t)
            oo = oo - 3 * t
        o_all.append((A @ oo.T).T + T)
        d_all.append((A @ t.T).T)
        # box corners, object space +-1 (+-1.25 in x, z for the torus), jittered by a few ulps
        corner = rng.choice([-1.0, 1.0], (per, 3)) * (np.array([1.25, 0.25, 1.25]) if shape == "torus" else 1.0)
        if shape == "tapered_cylinder":
            corner[:, 2] = (corner[:, 2] + 1) / 2
        cw = (A @ corner.T).T + T
        cw = cw + rng.integers(-3, 4, (per, 3)) * np.spacing(np.abs(cw))
        src = cw + 4 * _rand_unit(rng, per)
        o_all.append(src)
        d_all.append(cw - src)
        tg = (A @ rng.uniform(-1.3, 1.3, (per, 3)).T).T + T
        src = T + 6 * _rand_unit(rng, per)
        o_all.append(src)
        d_all.append(tg - src)
    return np.concatenate(o_all), np.concatenate(d_all)


def _gen_s20(rng, *, n, precision):
    configs = []
    for off in _S20_OFF:
        c = off * _unit([0.6, 0.8, -0.3])
        objs = [("sphere", _T(c) @ _Rgen() @ _S([1.0, 0.4, 1.7]), {}),
                ("tapered_cylinder", _T(c + [3.0, 0.0, 0.0]) @ _Rgen((50.0, 10.0, 5.0)) @ _S([0.6, 0.6, 2.0]),
                 {"s": 0.5, "open": False}),
                ("torus", _T(c + [-3.0, 0.5, 0.0]) @ _Rgen((70.0, -20.0, 15.0)), _TOR),
                ("cube", _T(c + [0.0, 3.0, 0.5]) @ _Rgen((5.0, 40.0, -25.0)) @ _S([1.0, 0.2, 0.6]), {})]
        nodes = [_node(s, M, p) for s, M, p in objs]
        o, d = _s20_rays(rng, n, objs)
        o, d = _round_rays(o, d, c, precision)
        sc = _scene(nodes, eye=c, precision=precision, extents=True)
        cfg = Config(f"offset={off:.0e}", sc, o, d, band=1e-9)
        cfg.data["n_oracle"] = min(len(o), 400)
        t0 = time.perf_counter()
        k = cfg.data["n_oracle"]
        cfg.exact = X.exact_scene_hits(nodes, o[:k], d[:k])
        cfg.oracle_s = time.perf_counter() - t0
        cfg.margin = cfg.exact["margin"]
        configs.append(cfg)
    return CaseInput("S20", precision, n, configs)


def _trace_s20(ci, api):
    return _per_config(ci, lambda c: {"on": dict(_run_intersect(api, c, ci.precision, extents=True)),
                                      "off": dict(_run_intersect(api, c, ci.precision, extents=False))})


def _check_s20(ci, tr):
    out = []
    for c in ci.configs:
        r = tr[c.label]
        on, off = r["on"], r["off"]
        diff = _same(on, off) + int(np.count_nonzero(np.asarray(on["id"]) != np.asarray(off["id"])))
        k = c.data["n_oracle"]
        hit = np.asarray(off["hit"], bool)[:k]
        wrong = (hit != c.exact["hit"]) & (np.abs(c.margin) > c.band)
        nonf = _nonfinite_hits(on) + _nonfinite_hits(off)
        res = {"label": c.label, "n": len(c.origins), "culling_changes": diff, "wrong": diff,
               "wrong_vs_oracle_info": int(wrong.sum()), "nonfinite": nonf, "worst_error": 0.0,
               "tracer_s": r["_s"]}
        res["passed"] = diff == 0 and nonf == 0
        out.append(res)
    return _result(CASES["S20"], ci, out, error_label="-")


CASES: dict = {c.id: c for c in [
    _case("S14", "Near-singular transform R1 diag(1, 1, s) R2",
          "f64: relative t error <= 1e-12 times the ray's incidence condition number 1/|cos| (1 for steep "
          "rays) for s >= 1e-12 (margin > 1e-2); normal error <= 1e-6 rad. f32 with "
          "s = 1e-20: a clear error instead of NaN.", _gen_s14, _trace_s14, _check_s14,
          n_full=10_000, n_fast=300),
    _case("S20", "Bounding extents of transformed quadrics and the torus",
          "Results with and without bbox culling identical (hit, id, t) including grazing rays, at offsets up to "
          "1e8 (f64).", _gen_s20, _trace_s20, _check_s20, precisions=("float64",), n_full=100_000, n_fast=600),
]}
