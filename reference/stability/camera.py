"""The camera far from the origin: camera-relative coordinates (S15)."""

from __future__ import annotations

import math

import numpy as np

from raycheck.tracer.transforms import scale as _S
from raycheck.tracer.transforms import translate as _T

from ._common import (
    _R,
    CaseInput,
    Config,
    _camera_rays,
    _case,
    _node,
    _nonfinite_hits,
    _oracle,
    _pixels,
    _result,
    _Rgen,
    _scene,
    _trace_intersect,
    _unit,
)

# ---------------------------------------------------------------------------
# S15 -- scene translated far from the origin
# ---------------------------------------------------------------------------

_S15_OFF = (0.0, 1e6, 1e8)


def _s15_scene(off, precision, side):
    c = off * _unit([1.0, -0.6, 0.8])
    objs = [_node("sphere", _T(c)),
            _node("cube", _T(c + [2.5, 0.0, 0.0]) @ _Rgen() @ _S(0.7)),
            _node("tapered_cylinder", _T(c + [-2.5, -0.8, 0.0]) @ _R(0, -90.0) @ _S([0.8, 0.8, 1.6]),
                  {"s": 0.5, "open": False})]
    eye = c + np.array([0.3, 1.5, 8.0])
    return _scene(objs, eye=eye, look_at=c, precision=precision, resolution=(side, side), half=(0.55, 0.55)), c


def _gen_s15(rng, *, n, precision):
    side = max(16, int(round(math.sqrt(n))))
    configs = []
    for off in _S15_OFF:
        sc, c = _s15_scene(off, precision, side)
        o, d = _camera_rays(sc)
        cfg = Config(f"offset={off:.0e}", sc, o, d, band=1e-3)
        if precision == "float32":
            cfg.exact = _oracle(cfg, None, o, d, scene_nodes=sc.objects)
            cfg.margin = cfg.exact["margin"]
        configs.append(cfg)
    return CaseInput("S15", precision, side * side, configs)


def _check_s15(ci, tr):
    out = []
    base = None
    for c in ci.configs:
        r = tr[c.label]
        pix = _pixels(c.scene, r)
        if base is None:
            base = pix
        nonf = _nonfinite_hits(r)
        agree = float(np.mean(np.abs(pix - base) <= 1 / 255))
        res = {"label": c.label, "n": len(pix), "image_agreement": agree, "nonfinite": nonf, "tracer_s": r["_s"]}
        if ci.precision == "float64":
            res["worst_error"] = 1.0 - agree
            res["wrong"] = 0 if agree >= 0.999 else int(np.count_nonzero(np.abs(pix - base) > 1 / 255))
            res["passed"] = agree >= 0.999 and nonf == 0
        else:
            hit = np.asarray(r["hit"], bool)
            ids = np.asarray(r["id"])
            ex = c.exact
            wrong = ((hit != ex["hit"]) | (hit & ex["hit"] & (ids != ex["id"]))) & (np.abs(c.margin) > c.band)
            res["wrong"] = int(wrong.sum())
            res["worst_error"] = 1.0 - agree
            res["passed"] = res["wrong"] == 0 and nonf == 0
        out.append(res)
    return _result(CASES["S15"], ci, out, error_label="1 - image agreement")


CASES: dict = {c.id: c for c in [
    _case("S15", "Scene translated by 1e6..1e8",
          "f64 renders at offsets 0/1e6/1e8 agree on >= 99.9 % of pixels within 1/255; f32 (camera-relative): "
          "no misclassification beyond 1e-3 of the silhouette.", _gen_s15, _trace_intersect, _check_s15,
          n_full=40_000, n_fast=400),
]}
