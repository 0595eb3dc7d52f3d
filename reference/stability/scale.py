"""Conditioning that grows with distance or scale: a sphere and a torus at distance, a torus scaled 10^k (S01,
S10, S11).
"""

from __future__ import annotations

import math

import numpy as np

from raycheck.tracer.transforms import scale as _S
from raycheck.tracer.transforms import translate as _T

from ._common import (
    EPS,
    CaseInput,
    Config,
    _camera_rays,
    _case,
    _hit_config,
    _node,
    _nonfinite_hits,
    _oracle_config,
    _per_config,
    _pixels,
    _rand_unit,
    _result,
    _round_rays,
    _run_intersect,
    _scene,
    _trace_intersect,
    _unit,
)

# ---------------------------------------------------------------------------
# S01 -- sphere at distance
# ---------------------------------------------------------------------------

_S01_D = (1e2, 1e3, 1e4, 1e5, 1e6, 1e7)


def _gen_s01(rng, *, n, precision):
    eps = EPS[precision]
    u = _unit([1.0, 0.7, 0.35])
    e1 = _unit(np.cross(u, [0.0, 0.0, 1.0]))
    e2 = np.cross(u, e1)
    configs = []
    for D in _S01_D:
        c = D * u
        if precision == "float32":
            c = c.astype(np.float32).astype(float)
        sphere = _node("sphere", _T(c))
        sc = _scene([sphere], eye=(0.0, 0.0, 0.0), precision=precision, look_at=c)
        k_rim = n // 5
        b = np.concatenate([rng.uniform(0.0, 1.2, n - k_rim), 1.0 + 1e-6 * rng.uniform(-1, 1, k_rim)])
        phi = rng.uniform(0, 2 * np.pi, n)
        tgt = c + b[:, None] * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
        o, d = _round_rays(np.zeros((n, 3)), tgt, (0, 0, 0), precision)
        cfg = _oracle_config(f"D={D:.0e}", sc, sphere, o, d, band=8 * eps * max(1.0, D))
        configs.append(cfg)
    return CaseInput("S01", precision, n, configs)


def _check_s01(ci, tr):
    tol = 1e-13 if ci.precision == "float64" else 1e-5
    out = [_hit_config(c, tr[c.label], t_tol=tol, t_mask=np.asarray(c.margin) > 1e-2) for c in ci.configs]
    return _result(CASES["S01"], ci, out, error_label="rel t error (margin > 1e-2)")

# ---------------------------------------------------------------------------
# S10 -- torus at distance
# ---------------------------------------------------------------------------

_TOR = {"major_radius": 1.0, "minor_radius": 0.25}
_S10_D = (4.0, 1e2, 1e3, 1.25e4)


def _torus_points(rng, n, R=1.0, r=0.25):
    th = rng.uniform(0, 2 * np.pi, n)
    ph = rng.uniform(0, 2 * np.pi, n)
    p = np.c_[(R + r * np.cos(ph)) * np.cos(th), r * np.sin(ph), (R + r * np.cos(ph)) * np.sin(th)]
    nrm = np.c_[np.cos(ph) * np.cos(th), np.sin(ph), np.cos(ph) * np.sin(th)]
    e_th = np.c_[-np.sin(th), np.zeros(n), np.cos(th)]
    e_ph = np.c_[-np.sin(ph) * np.cos(th), np.cos(ph), -np.sin(ph) * np.sin(th)]
    return p, nrm, e_th, e_ph, ph


def _gen_s10(rng, *, n, precision):
    configs = []
    r = _TOR["minor_radius"]
    for D in _S10_D:
        node = _node("torus", np.eye(4), _TOR)
        p, nrm, *_ = _torus_points(rng, n)
        tgt = p + nrm * (0.02 * r * rng.uniform(-1, 1, (n, 1)))
        o = D * _rand_unit(rng, n)
        eye = np.zeros(3)
        o, d = _round_rays(o, tgt - o, eye, precision)
        sc = _scene([node], eye=eye, precision=precision)
        cfg = _oracle_config(f"D={D:g}", sc, node, o, d, band=1e-3 * r)
        configs.append(cfg)
    return CaseInput("S10", precision, n, configs)


def _check_s10(ci, tr):
    r = _TOR["minor_radius"]
    out = []
    for c in ci.configs:
        res = _hit_config(c, tr[c.label], t_tol=1e-9, t_mask=np.asarray(c.margin) > 1e-3 * r)
        hit = np.asarray(tr[c.label]["hit"], bool)
        res["false_misses"] = int(np.count_nonzero(c.exact["hit"] & ~hit & (c.margin > 1e-3 * r)))
        res["false_hits"] = int(np.count_nonzero(~c.exact["hit"] & hit & (c.margin < -1e-3 * r)))
        out.append(res)
    return _result(CASES["S10"], ci, out, error_label="rel t error (chord > 1e-3 r)")

# ---------------------------------------------------------------------------
# S11 -- torus grazing rays and scale invariance
# ---------------------------------------------------------------------------


def _torus_grazing(rng, n, r=0.25):
    p, nrm, e_th, e_ph, ph = _torus_points(rng, n)
    inner = np.arange(n) % 2 == 1
    ph2 = np.where(inner, np.pi + rng.uniform(-0.6, 0.6, n), ph)
    p2, nrm2, e_th2, e_ph2, _ = _torus_points_at(np.arctan2(p[:, 2], p[:, 0]), ph2)
    a = rng.uniform(0, 2 * np.pi, n)
    t = np.cos(a)[:, None] * e_th2 + np.sin(a)[:, None] * e_ph2
    delta = r * np.where(rng.uniform(size=n) < 0.5, -1, 1) * 10.0 ** rng.uniform(-12, -2, n)
    o = p2 + delta[:, None] * nrm2 - 3.0 * t
    return o, t


def _torus_points_at(th, ph, R=1.0, r=0.25):
    p = np.c_[(R + r * np.cos(ph)) * np.cos(th), r * np.sin(ph), (R + r * np.cos(ph)) * np.sin(th)]
    nrm = np.c_[np.cos(ph) * np.cos(th), np.sin(ph), np.cos(ph) * np.sin(th)]
    e_th = np.c_[-np.sin(th), np.zeros(len(th)), np.cos(th)]
    e_ph = np.c_[-np.sin(ph) * np.cos(th), np.cos(ph), -np.sin(ph) * np.sin(th)]
    return p, nrm, e_th, e_ph, ph


_S11_K = tuple(range(-4, 5))


def _gen_s11(rng, *, n, precision):
    r = _TOR["minor_radius"]
    configs = []
    o0, d0 = _torus_grazing(rng, n)
    for k in (-4, 0, 4):
        s = 10.0 ** k
        node = _node("torus", _S(s), _TOR)
        o, d = _round_rays(o0 * s, d0 * s, (0.0, 0.0, 0.0), precision)
        sc = _scene([node], precision=precision)
        cfg = _oracle_config(f"grazing x1e{k:+d}", sc, node, o, d, band=1e-6 * r)
        configs.append(cfg)
    side = max(16, int(round(math.sqrt(n))))
    eye0 = np.array([0.6, 1.4, 2.6])
    images = {}
    for k in _S11_K:
        s = 10.0 ** k
        node = _node("torus", _S(s), _TOR)
        sc = _scene([node], eye=eye0 * s, look_at=(0.0, 0.0, 0.0), precision=precision, resolution=(side, side),
                    half=(0.55, 0.55), distance=1.0)
        images[k] = sc
    configs.append(Config("images x10^k, k=-4..4", images[0], data={"images": images, "side": side}))
    return CaseInput("S11", precision, n, configs)


def _trace_s11(ci, api):
    def one(c):
        if "images" not in c.data:
            return _run_intersect(api, c, ci.precision)
        pix = {}
        for k, sc in c.data["images"].items():
            o, d = _camera_rays(sc)
            with np.errstate(all="ignore"):
                res = api.intersect(sc, o, d, precision=ci.precision)
            pix[k] = {"pixels": _pixels(sc, res), "nonfinite": _nonfinite_hits(res)}
        return {"images": pix}

    return _per_config(ci, one)


def _check_s11(ci, tr):
    out = []
    for c in ci.configs:
        res_t = tr[c.label]
        if "images" in c.data:
            base = res_t["images"][0]["pixels"]
            worst = 1.0
            nonf = 0
            agree = {}
            for k, im in res_t["images"].items():
                a = float(np.mean(np.abs(im["pixels"] - base) <= 1 / 255))
                agree[f"1e{k:+d}"] = a
                worst = min(worst, a)
                nonf += im["nonfinite"]
            res = {"label": c.label, "n": int(base.size * len(_S11_K)), "agreement": agree,
                   "worst_error": 1.0 - worst, "wrong": 0 if worst >= 0.999 else 1, "nonfinite": nonf,
                   "tracer_s": res_t["_s"]}
            res["passed"] = worst >= 0.999 and nonf == 0
        else:
            res = _hit_config(c, res_t, t_tol=np.inf)
        out.append(res)
    return _result(CASES["S11"], ci, out, error_label="1 - image agreement")


CASES: dict = {c.id: c for c in [
    _case("S01", "Unit sphere at distance D = 1e2..1e7",
          "Hit/miss equals the oracle for every ray with margin > 8 eps max(1, D/r); relative t error <= 1e-13 "
          "(f64) / 1e-5 (f32) for margin > 1e-2.", _gen_s01, _trace_intersect, _check_s01,
          n_full=10_000, n_fast=300),
    _case("S10", "Torus R = 1, r = 0.25 from D = 4..1.25e4",
          "0 false misses for exact chords > 1e-3 r up to D = 1e4 (R + r) (and no false hits with a gap > 1e-3 r); "
          "relative t error <= 1e-9; no NaN.", _gen_s10, _trace_intersect, _check_s10,
          precisions=("float64",), n_full=1500, n_fast=150),
    _case("S11", "Torus grazing and inner-silhouette rays; scales 10^k",
          "Images at scales 10^k (k = -4..4) agree on >= 99.9 % of pixels within 1/255; hit/miss matches the "
          "oracle except for chords < 1e-6 r.", _gen_s11, _trace_s11, _check_s11,
          precisions=("float64",), n_full=2000, n_fast=150),
]}
