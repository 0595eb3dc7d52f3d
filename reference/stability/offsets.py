"""Spawned rays: self-hits, acne and shadow feelers, and refraction near the critical angle (S02-S04, S17)."""

from __future__ import annotations

import math
import time

import numpy as np

from raycheck.tracer.transforms import scale as _S
from raycheck.tracer.transforms import translate as _T

from .. import exact as X
from ._common import (
    _DT,
    EPS,
    CaseInput,
    Config,
    _angle,
    _camera_rays,
    _case,
    _max,
    _node,
    _nonfinite_hits,
    _oracle,
    _per_config,
    _rand_unit,
    _rel_err,
    _result,
    _Rgen,
    _round_rays,
    _scene,
    _unit,
)

# ---------------------------------------------------------------------------
# S02 -- secondary rays spawned on a sphere
# ---------------------------------------------------------------------------


def _gen_s02(rng, *, n, precision):
    configs = []
    setups = [("unit sphere", np.eye(4), np.array([0.3, 0.4, 5.0])),
              ("ellipsoid at 1e3", _T([1e3, -2e3, 5e2]) @ _Rgen() @ _S([1.0, 2.0, 0.5]),
               np.array([1e3, -2e3, 5e2]) + np.array([2.0, 6.0, 7.0]))]
    for label, M, eye in setups:
        sph = _node("sphere", M)
        sc = _scene([sph], eye=eye, precision=precision, look_at=M[:3, 3])
        # primary rays at the visible surface; the stored hit point is the oracle's, rounded
        q = _rand_unit(rng, n)
        tgt = (M[:3, :3] @ (0.9 * q).T).T + M[:3, 3]
        o0, d0 = _round_rays(np.broadcast_to(eye, (n, 3)), tgt - eye, eye, precision)
        cfg = Config(label, sc)
        ex0 = _oracle(cfg, sph, o0, d0)
        P = ex0["P"]
        N = ex0["N"]
        if precision == "float32":
            P = eye + (P - eye).astype(np.float32).astype(float)
        # half outgoing (d.N > 0), half ingoing
        w = _rand_unit(rng, n)
        w = w - np.sum(w * N, 1)[:, None] * N
        cz = rng.uniform(0.02, 1.0, n)
        sgn = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
        d = sgn[:, None] * cz[:, None] * N + np.sqrt(1 - cz ** 2)[:, None] * _unit(w)
        if precision == "float32":
            d = d.astype(np.float32).astype(float)
        cfg.origins, cfg.directions = P, d
        t1 = time.perf_counter()
        ex = X.exact_hits(sph, P, d, t_min=-np.inf)
        cfg.oracle_s += time.perf_counter() - t1
        # expected: outgoing -> miss; ingoing -> the far root (the self root at ~0 is dropped)
        far = np.array([c[-1] if len(c) else np.inf for c in ex["crossings"]])
        scale = np.max(np.abs(P - eye), axis=1) + 1.0
        outgoing = sgn > 0
        exp_hit = ~outgoing & np.isfinite(far) & (far * np.linalg.norm(d, axis=1) > 1e-9 * scale)
        cfg.exact = {"hit": exp_hit, "t": np.where(exp_hit, far, np.inf), "margin": ex["margin"]}
        cfg.margin = ex["margin"]
        cfg.data = {"outgoing": outgoing, "N": N, "t_hit": ex0["t"], "d_hit": d0}
        configs.append(cfg)
    return CaseInput("S02", precision, n, configs)


def _trace_s02(ci, api):
    return _per_config(ci, lambda c: api.spawn_and_trace(c.scene, c.origins, c.data["N"], c.data["t_hit"],
                                                         c.data["d_hit"], c.directions, precision=ci.precision))


def _check_s02(ci, tr):
    out = []
    for c in ci.configs:
        r = tr[c.label]
        hit = np.asarray(r["hit"], bool)
        t = np.asarray(r["t"], float)
        og = c.data["outgoing"]
        far = c.exact["t"]
        chord_ok = np.asarray(c.margin) > 2.5e-7  # object-space chord 2 sqrt(margin) > 1e-3 r
        spurious_out = og & hit
        spurious_in = ~og & hit & np.isfinite(far) & (t < 1e-6 * far)
        lost = ~og & c.exact["hit"] & chord_ok & ~hit
        m = ~og & hit & c.exact["hit"] & chord_ok & ~spurious_in
        err = _max(_rel_err(t[m], far[m]))
        tol = 1e-9 if ci.precision == "float64" else np.inf
        nonf = int(np.count_nonzero(np.isnan(t)) + np.count_nonzero(hit & ~np.isfinite(t)))
        res = {"label": c.label, "n": len(t), "spurious_self_hits": int(spurious_out.sum() + spurious_in.sum()),
               "spurious_outgoing": int(spurious_out.sum()), "spurious_ingoing": int(spurious_in.sum()),
               "lost_exits": int(lost.sum()), "wrong": int(spurious_out.sum() + spurious_in.sum() + lost.sum()),
               "worst_error": err, "t_tol": tol, "nonfinite": nonf, "tracer_s": r["_s"]}
        res["passed"] = res["wrong"] == 0 and err <= tol and nonf == 0
        out.append(res)
    return _result(CASES["S02"], ci, out, error_label="exit-root rel error (chord > 1e-3 r)")

# ---------------------------------------------------------------------------
# S03 -- lit tilted plane at offsets
# ---------------------------------------------------------------------------

_S03_OFFSETS = (0.0, 1e3, 1e6, 1e8)


def _plane_frame():
    nrm = _unit([0.3, 0.4, 1.0])
    e1 = _unit(np.cross([0.0, 1.0, 0.0], nrm))
    e2 = np.cross(e1, nrm)
    M = np.eye(4)
    M[:3, 0], M[:3, 1], M[:3, 2] = e1, nrm, e2  # object y -> the plane normal
    return M, nrm, e1, e2


def _plane_distance(M, shift, local):
    """Exact signed distance (float) of points ``shift + local`` from the transformed plane y = 0."""
    from fractions import Fraction

    inv = X.exact_inverse(M)
    row = inv[1]
    g = math.sqrt(sum(float(x) ** 2 for x in row[:3]))
    sh = [Fraction(float(x)) for x in np.asarray(shift, float)]
    out = np.empty(len(local))
    for i, p in enumerate(np.asarray(local, float)):
        y = row[3] + sum(row[k] * (sh[k] + Fraction(float(p[k]))) for k in range(3))
        out[i] = float(y) / g
    return out


def _gen_s03(rng, *, n, precision):
    M0, nrm, e1, e2 = _plane_frame()
    side = max(8, int(round(math.sqrt(n))))
    configs = []
    for off in _S03_OFFSETS:
        c = off * _unit([1.0, 0.5, 0.25])
        M = _T(c) @ M0
        plane = _node("plane", M)
        eye = c + 6.0 * nrm + 2.0 * e1
        light = c + 8.0 * nrm + 3.0 * e2
        sc = _scene([plane], eye=eye, look_at=c, precision=precision, lights=[light], resolution=(side, side),
                    half=(0.6, 0.6))
        cfg = Config(f"offset={off:.0e}", sc, band=0.0, data={"M": M, "light": light, "side": side})
        configs.append(cfg)
    return CaseInput("S03", precision, side * side, configs,
                     notes="camera hits via render(lit AOV); feeler origins via the tracer's spawn policy")


def _trace_s03(ci, api):
    def one(c):
        lit = api.lit(c.scene, precision=ci.precision)
        o, d = _camera_rays(c.scene)
        f = dict(api.primary_feelers(c.scene, o, d, c.data["light"], precision=ci.precision))
        f.update(lit=lit["lit"].ravel(), lit_id=lit["id"].ravel())
        return f

    return _per_config(ci, one)


def _check_s03(ci, tr):
    out = []
    for c in ci.configs:
        r = tr[c.label]
        hitpix = r["lit_id"] >= 0
        acne_render = int(np.count_nonzero(hitpix & (r["lit"] < 1.0)))
        hit = r["hit"]
        acne_feeler = int(np.count_nonzero(hit & r["occluded"]))
        p_loc = np.asarray(r["p_local"], float)[hit]
        dist = _plane_distance(c.data["M"], r["shift"], np.asarray(r["origin_local"], float)[hit])
        ulp = np.spacing(np.max(np.abs(p_loc), axis=1).astype(_DT[ci.precision])).astype(float)
        ratio = np.abs(dist) / np.maximum(ulp, 1e-300)
        wrong_side = int(np.count_nonzero(dist <= 0))
        worst = _max(ratio)
        nonf = _nonfinite_hits({"t": r["t"], "hit": hit, "P": r["p_local"], "N": r["N"]}) + int(
            np.count_nonzero(~np.all(np.isfinite(np.asarray(r["origin_local"], float)[hit]), axis=1)))
        nonf += int(np.count_nonzero(~np.isfinite(r["lit"])))
        res = {"label": c.label, "n": int(hitpix.size), "acne_render": acne_render, "acne_feeler": acne_feeler,
               "acne_fraction": (acne_render + acne_feeler) / max(1, 2 * int(hitpix.sum())),
               "camera_hits": int(hitpix.sum()), "worst_error": worst, "offset_ulps_max": worst,
               "offset_ulps_median": float(np.median(ratio)) if ratio.size else 0.0,
               "feeler_wrong_side": wrong_side, "wrong": acne_render + acne_feeler + wrong_side, "nonfinite": nonf,
               "tracer_s": r["_s"]}
        res["passed"] = res["wrong"] == 0 and worst <= 512 and nonf == 0 and hitpix.sum() > 0
        out.append(res)
    return _result(CASES["S03"], ci, out, error_label="feeler offset, ulp(max|p|)")

# ---------------------------------------------------------------------------
# S04 -- shadow-feeler bookkeeping
# ---------------------------------------------------------------------------

_S04_H = (1e-9, 1e-6, 1e-3, 1.0, 1e3)


def _gen_s04(rng, *, n, precision):
    side = max(8, int(round(math.sqrt(n))))

    def plane():
        return _node("plane")

    configs = []
    eye = (0.0, 3.0, 2.0)
    for h in _S04_H:
        light = (0.1, h, -0.2)
        sc = _scene([plane()], eye=eye, look_at=(0.0, 0.0, 0.0), precision=precision, lights=[light],
                    resolution=(side, side), half=(0.4, 0.4))
        gated = h >= 1e3 * float(np.spacing(_DT[precision](2.0)))
        configs.append(Config(f"light h={h:.0e}", sc, data={"kind": "height", "h": h, "gated": gated}))
    # light exactly at a visible point of the plane (zero-length feelers); odd side: a ray aims at it
    light = (0.25, 0.0, -0.5)
    sz = side | 1
    sc = _scene([plane()], eye=eye, look_at=light, precision=precision, lights=[light], resolution=(sz, sz),
                half=(0.05, 0.05))
    configs.append(Config("light on the surface", sc, data={"kind": "zero"}))
    # an occluder 1e-6 * dist from the light, on every feeler's path
    light = np.array([0.0, 2.0, 0.0])
    foot = np.array([0.0, 0.0, 0.0])
    dist = float(np.linalg.norm(light - foot))
    gap = 1e-6 * dist
    rad = 1e-3
    cen = light + (foot - light) / dist * (gap + rad)
    occ = _node("sphere", _T(cen) @ _S(rad))
    sc = _scene([plane(), occ], eye=eye, look_at=foot, precision=precision, lights=[light],
                resolution=(side, side), half=(1e-4, 1e-4), distance=1.0)
    cfg = Config("occluder 1e-6 dist from the light", sc, data={"kind": "occluder"})
    configs.append(cfg)
    # the exact verdict, per camera ray, at the exact hit point on the plane
    o, d = _camera_rays(sc)
    t0 = time.perf_counter()
    exh = X.exact_hits(sc.objects[0], o, d)
    blocked = np.zeros(len(o), bool)
    blocked[exh["hit"]] = X.exact_shadow(exh["P"][exh["hit"]], light, [occ])
    cfg.oracle_s += time.perf_counter() - t0
    cfg.exact = {"hit": exh["hit"], "occluded": blocked}
    return CaseInput("S04", precision, side * side, configs)


def _trace_s04(ci, api):
    def one(c):
        r = {}
        try:
            if c.data["kind"] == "zero":
                r = api.lit(c.scene, precision=ci.precision)
                r = {"lit": np.asarray(r["lit"], float).ravel(), "id": np.asarray(r["id"]).ravel()}
            else:
                o, d = _camera_rays(c.scene)
                f = api.primary_feelers(c.scene, o, d, c.scene.lights[0].position, precision=ci.precision)
                r = {"hit": np.asarray(f["hit"], bool), "id": np.asarray(f["id"]), "occluded": f["occluded"],
                     "origin": np.asarray(f["origin_local"], float), "P": np.asarray(f["p_local"], float),
                     "N": f["N"], "t": f["t"]}
        except Exception as e:  # an exception is a failure here (the zero-length guard)
            return {"error": f"{type(e).__name__}: {e}"}
        r["error"] = ""
        return r

    return _per_config(ci, one)


def _check_s04(ci, tr):
    out = []
    for c in ci.configs:
        r = tr[c.label]
        kind = c.data["kind"]
        res = {"label": c.label, "tracer_s": r["_s"], "wrong": 0, "worst_error": 0.0, "error": r["error"]}
        if r["error"]:
            res.update(n=0, nonfinite=0, passed=False)
            out.append(res)
            continue
        if kind == "zero":
            lit, ids = r["lit"], r["id"]
            res.update(n=int(lit.size), nonfinite=int(np.count_nonzero(~np.isfinite(lit))),
                       camera_hits=int(np.count_nonzero(ids >= 0)))
            res["passed"] = res["nonfinite"] == 0 and res["camera_hits"] > 0
            out.append(res)
            continue
        on_plane = r["hit"] & (r["id"] == 0)
        occ = r["occluded"]
        nonf = _nonfinite_hits({"t": r["t"], "hit": r["hit"], "P": r["P"], "N": r["N"]}) + int(
            np.count_nonzero(~np.all(np.isfinite(r["origin"][on_plane]), axis=1)))
        res.update(n=int(len(occ)), nonfinite=nonf, camera_hits=int(on_plane.sum()))
        if kind == "height":
            frac = 1.0 - float(occ[on_plane].mean()) if on_plane.any() else 0.0
            res.update(lit_fraction=frac, gated=bool(c.data["gated"]))
            if c.data["gated"]:
                res["wrong"] = int(np.count_nonzero(on_plane & occ))
                res["worst_error"] = 1.0 - frac
        else:
            want = c.exact["occluded"]
            both = on_plane & c.exact["hit"]
            res.update(exact_occluded=int(want[both].sum()), tracer_occluded=int(occ[both].sum()))
            if ci.precision == "float64":
                res["wrong"] = int(np.count_nonzero(both & (want != occ)))
                res["worst_error"] = res["wrong"] / max(1, int(both.sum()))
        res["passed"] = nonf == 0 and res["wrong"] == 0 and bool(on_plane.any())
        out.append(res)
    return _result(CASES["S04"], ci, out, error_label="wrong feeler fraction (gated configs)")

# ---------------------------------------------------------------------------
# S17 -- refraction near the critical angle
# ---------------------------------------------------------------------------


def _gen_s17(rng, *, n, precision):
    dt = _DT[precision]
    eps = EPS[precision]
    configs = []
    for eta in (1.5, 1 / 1.5):
        crit = math.sqrt(max(0.0, 1 - 1 / eta ** 2))  # cos of the critical angle (eta > 1)
        cs = [0.0, 1.0, -1.0, 1e-300, 5e-324]
        if eta > 1:
            c0 = dt(crit)
            cs += [float(np.nextafter(c0, dt(k))) for k in (0.0, 2.0)] + [float(c0)]
            for k in range(1, 9):
                cs += [float(c0) + k * float(np.spacing(c0)), float(c0) - k * float(np.spacing(c0))]
        m = max(0, n - len(cs))
        band = rng.uniform(-1e-6, 1e-6, m // 2) + (crit if eta > 1 else 0.5)
        rest = np.concatenate([band, rng.uniform(-1, 1, m - m // 2), rng.uniform(0, 1e-8, 0)])
        c = np.concatenate([np.array(cs), np.clip(rest, -1, 1)]).astype(dt).astype(float)
        nrm = _rand_unit(rng, len(c))
        w = _rand_unit(rng, len(c))
        w = _unit(w - np.sum(w * nrm, 1)[:, None] * nrm)
        s = np.sqrt(np.maximum(0.0, 1 - c * c))
        d = -c[:, None] * nrm + s[:, None] * w
        d = d.astype(dt).astype(float)
        nrm = nrm.astype(dt).astype(float)
        cfg = Config(f"eta={eta:.4g}", None, None, d, band=8 * eps, data={"n": nrm, "eta": eta})
        t0 = time.perf_counter()
        dirs, tir, k = X.exact_refraction(d, nrm, eta)
        cfg.oracle_s = time.perf_counter() - t0
        cfg.exact = {"dir": dirs, "tir": tir, "k": k}
        cfg.margin = k
        configs.append(cfg)
    return CaseInput("S17", precision, n, configs)


def _trace_s17(ci, api):
    def one(c):
        with np.errstate(all="ignore"):
            dirs, tir = api.refract(c.directions, c.data["n"], c.data["eta"], precision=ci.precision)
        return {"dir": dirs, "tir": tir}

    return _per_config(ci, one)


def _check_s17(ci, tr):
    out = []
    eps = EPS[ci.precision]
    for c in ci.configs:
        r = tr[c.label]
        dirs = np.asarray(r["dir"], float)
        tir = np.asarray(r["tir"], bool)
        nonf = int(np.count_nonzero(~np.all(np.isfinite(dirs), axis=1)))
        norm_err = np.abs(np.linalg.norm(dirs, axis=1) - 1)
        ok = ~tir & ~c.exact["tir"]  # both transmit
        wrong = (tir != c.exact["tir"]) & (np.abs(c.margin) >= c.band)
        ang = _angle(dirs[ok], c.exact["dir"][ok]) if ok.any() else np.zeros(0)
        res = {"label": c.label, "n": len(tir), "nonfinite": nonf, "wrong": int(wrong.sum()),
               "norm_error": _max(norm_err[np.isfinite(norm_err)]), "worst_error": _max(ang),
               "tracer_s": r["_s"]}
        res["passed"] = nonf == 0 and res["wrong"] == 0 and res["norm_error"] <= 4 * eps
        out.append(res)
    return _result(CASES["S17"], ci, out, error_label="direction error, rad (info)",
                   message="R + T = 1 is not checked: the tracer has no Fresnel term")


CASES: dict = {c.id: c for c in [
    _case("S02", "Secondary rays spawned on a sphere",
          "0 spurious self-hits; exit-root relative error <= 1e-9 (f64) for chords > 1e-3 r.",
          _gen_s02, _trace_s02, _check_s02, n_full=10_000, n_fast=500),
    _case("S03", "Lit tilted plane translated by 0/1e3/1e6/1e8",
          "Acne fraction exactly 0 at every offset and precision, and feeler origin <= 512 ulp(max abs p) from "
          "the plane.", _gen_s03, _trace_s03, _check_s03, n_full=100_000, n_fast=900),
    _case("S04", "Shadow-feeler bookkeeping",
          "No NaN; lit fraction 1 when the light is >= 1e3 ulp above the plane; an occluder 1e-6 dist from the "
          "light still casts a shadow (f64).", _gen_s04, _trace_s04, _check_s04, n_full=10_000, n_fast=400),
    _case("S17", "Refraction near the critical angle",
          "No NaN; |t| = 1 +- 4 eps; TIR agrees with the oracle except where |k| < 8 eps.",
          _gen_s17, _trace_s17, _check_s17, n_full=20_000, n_fast=500),
]}
