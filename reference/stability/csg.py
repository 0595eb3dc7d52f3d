"""CSG: coincident faces and set identities, and parity over meshes and quadrics (S18, S19)."""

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
    _case,
    _max,
    _node,
    _nonfinite_hits,
    _oracle,
    _per_config,
    _rand_unit,
    _result,
    _Rgen,
    _round_rays,
    _run_intersect,
    _same,
    _scene,
    _tlist_problems,
    _tlist_scale,
    _trace_tl,
    _unit,
)
from .meshes import _jittered_mesh, _mesh_targets
from .scale import _TOR

# ---------------------------------------------------------------------------
# S18 -- CSG coincident faces and identities
# ---------------------------------------------------------------------------


def _gen_s18(rng, *, n, precision):
    configs = []
    eps = EPS[precision]
    th = 37.0
    Rfull = _Rgen((th, 0.3 * th, -0.7 * th))
    Rh = _Rgen((th / 2, 0.15 * th, -0.35 * th))
    c = np.array([0.3, -0.2, 0.7])
    A = _T(c) @ Rfull @ _S(3.0)
    B = _T(c) @ Rh @ (np.linalg.inv(Rh) @ Rfull) @ _S([1.5, 1.5, 3.0])  # another chain, same z faces
    # (a) cube minus a thinner cube sharing the z = +-1 faces
    for label, cutter_shape, Bm, params, hole in (
            ("cube - thinner cube", "cube", B, {}, 0.45),
            ("box - cylinder (POV-Ray docs)", "tapered_cylinder",
             _T(c) @ Rh @ (np.linalg.inv(Rh) @ Rfull) @ _T([0, 0, -3.0]) @ _S([1.5, 1.5, 6.0]),
             {"s": 1.0, "open": False}, 0.45)):
        diff = _node("difference", children=[_node("cube", A), _node(cutter_shape, Bm, params)])
        rad = hole * np.sqrt(rng.uniform(0, 1, n))
        ang = rng.uniform(0, 2 * np.pi, n)
        xy = np.c_[rad * np.cos(ang), rad * np.sin(ang)]
        tilt = rng.uniform(-1, 1, (n, 2)) * 0.01
        up = rng.uniform(size=n) < 0.5  # travelling along +z (object space) or -z
        zs = np.where(up, 1.0, -1.0)
        o_obj = np.c_[xy - 3 * zs[:, None] * tilt, -3.0 * zs]
        d_obj = np.c_[zs[:, None] * tilt, zs]
        o = (A[:3, :3] @ o_obj.T).T + A[:3, 3]
        d = (A[:3, :3] @ d_obj.T).T
        o, d = _round_rays(o, d, c, precision)
        sc = _scene([diff], eye=c, precision=precision)
        cfg = Config(label, sc, o, d, data={"kind": "hole"})
        cfg.exact = _oracle(cfg, diff, o, d)
        iv = cfg.exact["intervals"]
        dn = np.linalg.norm(d, axis=1)
        cfg.data["sliver"] = np.array([float(np.max(a[:, 1] - a[:, 0])) if len(a) else 0.0 for a in iv]) * dn
        cfg.data["tau"] = 16 * eps * np.array([float(np.max(np.abs(a))) if len(a) else 0.0 for a in iv]) * dn
        configs.append(cfg)
    # (b) identities
    Sa = _T([0.2, 0.1, -0.3]) @ _Rgen() @ _S([1.0, 0.7, 1.3])
    Cb = _T([0.9, -0.4, 0.2]) @ _Rgen((10.0, 20.0, 30.0)) @ _S(0.8)
    tgt = rng.uniform(-1.8, 1.8, (n, 3))
    o = 6.0 * _rand_unit(rng, n)
    o, d = _round_rays(o, tgt - o, (0.0, 0.0, 0.0), precision)

    def mk(sh, m):
        return _node(sh, m)

    scenes = {
        "A": _scene([mk("sphere", Sa)], precision=precision),
        "A-A": _scene([_node("difference", children=[mk("sphere", Sa), mk("sphere", Sa)])], precision=precision),
        "AuA": _scene([_node("union", children=[mk("sphere", Sa), mk("sphere", Sa)])], precision=precision),
        "AnA": _scene([_node("intersection", children=[mk("sphere", Sa), mk("sphere", Sa)])], precision=precision),
        "AuB": _scene([_node("union", children=[mk("sphere", Sa), mk("cube", Cb)])], precision=precision),
        "BuA": _scene([_node("union", children=[mk("cube", Cb), mk("sphere", Sa)])], precision=precision),
        "AnB": _scene([_node("intersection", children=[mk("sphere", Sa), mk("cube", Cb)])], precision=precision),
        "BnA": _scene([_node("intersection", children=[mk("cube", Cb), mk("sphere", Sa)])], precision=precision),
    }
    cfg = Config("identities A-A, AuA, AnA, order", scenes["A"], o, d, data={"kind": "identities", "scenes": scenes})
    cfg.exact = _oracle(cfg, scenes["AuB"].objects[0], o, d)
    cfg.margin = cfg.exact["margin"]
    configs.append(cfg)
    return CaseInput("S18", precision, n, configs)


def _trace_s18(ci, api):
    def one(c):
        if c.data["kind"] != "identities":
            return _run_intersect(api, c, ci.precision)
        return {"scenes": {k: dict(api.intersect(sc, c.origins, c.directions, precision=ci.precision))
                           for k, sc in c.data["scenes"].items()}}

    return _per_config(ci, one)


def _check_s18(ci, tr):
    out = []
    for c in ci.configs:
        r = tr[c.label]
        if c.data["kind"] == "hole":
            hit = np.asarray(r["hit"], bool)
            sliver_exact = c.data["sliver"]
            res = {"label": c.label, "n": len(hit), "speckles": int(hit.sum()), "wrong": int(hit.sum()),
                   "oracle_longest_sliver": _max(sliver_exact), "oracle_slivers_over_tau":
                       int(np.count_nonzero(sliver_exact > c.data["tau"])), "nonfinite": _nonfinite_hits(r),
                   "worst_error": 0.0, "tracer_s": r["_s"]}
            res["passed"] = res["speckles"] == 0 and res["nonfinite"] == 0
        else:
            s = r["scenes"]
            checks = {"A-A empty": int(np.count_nonzero(np.asarray(s["A-A"]["hit"], bool))),
                      "AuA = A": _same(s["AuA"], s["A"]), "AnA = A": _same(s["AnA"], s["A"]),
                      "AuB = BuA": _same(s["AuB"], s["BuA"]), "AnB = BnA": _same(s["AnB"], s["BnA"])}
            wrong_union = (np.asarray(s["AuB"]["hit"], bool) != c.exact["hit"]) & (
                np.abs(c.margin) > 8 * EPS[ci.precision] * 10)
            nonf = sum(_nonfinite_hits(v) for v in s.values())
            res = {"label": c.label, "n": len(c.origins), **checks, "wrong": int(sum(checks.values())),
                   "AuB_vs_oracle_outside_band_info": int(wrong_union.sum()), "nonfinite": nonf,
                   "worst_error": 0.0, "tracer_s": r["_s"]}
            res["passed"] = res["wrong"] == 0 and nonf == 0
        out.append(res)
    return _result(CASES["S18"], ci, out, error_label="-")

# ---------------------------------------------------------------------------
# S19 -- parity of CSG over meshes and quadrics
# ---------------------------------------------------------------------------


def _gen_s19(rng, *, n, precision):
    V, F = _jittered_mesh(rng, level=1)
    mesh = {"vertices": V, "faces": F}
    Mg = _T([0.1, -0.2, 0.3]) @ _Rgen() @ _S([1.0, 0.8, 1.2])
    objs = {
        "mesh": lambda: _node("mesh", np.eye(4), mesh),
        "sphere": lambda: _node("sphere", Mg),
        "cube": lambda: _node("cube", Mg),
        "cylinder s=0.5": lambda: _node("tapered_cylinder", Mg, {"s": 0.5, "open": False}),
        "torus": lambda: _node("torus", Mg, _TOR),
        "mesh u sphere": lambda: _node("union", children=[_node("mesh", np.eye(4), mesh),
                                                          _node("sphere", _T([0.6, 0.0, 0.0]) @ _S(0.7))]),
        "cube - sphere": lambda: _node("difference", children=[_node("cube", Mg), _node("sphere", Mg @ _S(1.1))]),
    }
    n_oracle = min(n, 600)
    configs = []
    for label, mk in objs.items():
        node = mk()
        if label.startswith("mesh"):
            tgt = _mesh_targets(rng, V, F, n)
        elif label == "sphere":
            q = _rand_unit(rng, n)
            tgt = (Mg[:3, :3] @ q.T).T + Mg[:3, 3]
        else:
            tgt = (Mg[:3, :3] @ rng.uniform(-1.1, 1.1, (n, 3)).T).T + Mg[:3, 3]
        o = 5.0 * _rand_unit(rng, n)
        if label == "sphere":  # tangent rays: object-space lines grazing the unit sphere
            q = _rand_unit(rng, n)
            t = _unit(np.cross(q, rng.normal(size=(n, 3))))
            dl = 10.0 ** rng.uniform(-15, -3, n) * rng.choice([-1, 1], n)
            oo = q * (1 + dl)[:, None] - 3 * t
            o = (Mg[:3, :3] @ oo.T).T + Mg[:3, 3]
            tgt = (Mg[:3, :3] @ (oo + t).T).T + Mg[:3, 3]
        o, d = _round_rays(o, tgt - o, (0.0, 0.0, 0.0), precision)
        sc = _scene([node], precision=precision)
        cfg = Config(label, sc, o, d, band=8 * EPS[precision] * 16)
        t0 = time.perf_counter()
        cfg.exact = X.exact_hits(node, o[:n_oracle], d[:n_oracle])
        cfg.oracle_s = time.perf_counter() - t0
        cfg.margin = cfg.exact["margin"]
        configs.append(cfg)
    return CaseInput("S19", precision, n, configs, notes=f"oracle on the first {n_oracle} rays of each object")


def _check_s19(ci, tr):
    out = []
    eps = EPS[ci.precision]
    for c in ci.configs:
        r = tr[c.label]
        tl = r["tlists"]
        n_or = len(c.exact["t"])
        bad, zero, _ = _tlist_problems(tl, None, eps)
        dn = np.linalg.norm(c.directions[:n_or], axis=1)
        sc = _tlist_scale(c.exact["intervals"], dn)
        inband = np.abs(c.margin) <= c.band
        # endpoint conditioning: near a tangency an endpoint moves by ~ eps / sqrt(margin)
        cond = 1.0 / np.sqrt(np.maximum(np.abs(np.asarray(c.margin, float)), eps))
        tol = 1e3 * eps * sc * cond
        _, _, differ = _tlist_problems(tl[:n_or], c.exact["intervals"], eps, tol=tol, short=tol)
        differ &= ~inband
        hit = np.asarray(r["hit"], bool)
        N = np.asarray(r["N"], float)
        no_normal = int(np.count_nonzero(hit & ~np.all(np.isfinite(N), axis=1)))
        with np.errstate(invalid="ignore"):
            no_normal += int(np.count_nonzero(hit & np.all(np.isfinite(N), axis=1)
                                              & (np.abs(np.linalg.norm(N, axis=1) - 1) > 1e3 * eps)))
        res = {"label": c.label, "n": len(tl), "malformed_tlists": int(bad.sum()), "zero_length_pieces":
               int(zero.sum()), "tlists_differ_from_oracle": int(differ.sum()), "hits_without_normal": no_normal,
               "wrong": int(bad.sum() + zero.sum() + differ.sum() + no_normal), "nonfinite": _nonfinite_hits(r),
               "worst_error": 0.0, "tracer_s": r["_s"]}
        res["passed"] = res["wrong"] == 0 and res["nonfinite"] == 0
        out.append(res)
    return _result(CASES["S19"], ci, out, error_label="-")


CASES: dict = {c.id: c for c in [
    _case("S18", "CSG coincident faces; A-A, AuA, AnA; operand order",
          "0 speckle rays; A-A empty, AuA = A and AnA = A exactly; union and intersection independent of "
          "operand order.", _gen_s18, _trace_s18, _check_s18, n_full=10_000, n_fast=300),
    _case("S19", "CSG over meshes and quadrics: parity",
          "Even parity and well-formed t-lists for every ray and closed object; no hit without a defined normal.",
          _gen_s19, _trace_tl, _check_s19, n_full=100_000, n_fast=300),
]}
