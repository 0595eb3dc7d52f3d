"""Triangle meshes: a watertight closed tiling and degenerate triangles (S08, S09), with the mesh generators."""

from __future__ import annotations

import math

import numpy as np

from ._common import (
    EPS,
    CaseInput,
    Config,
    _case,
    _max,
    _node,
    _nonfinite_hits,
    _oracle,
    _oracle_config,
    _per_config,
    _rand_unit,
    _rel_err,
    _result,
    _round_rays,
    _run_intersect,
    _scene,
    _tlist_problems,
    _tlist_scale,
    _trace_tl,
    _unit,
)

# ---------------------------------------------------------------------------
# meshes for S08, S09, S19
# ---------------------------------------------------------------------------


def _icosphere(level=2):
    t = (1 + math.sqrt(5)) / 2
    V = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t), (0, -1, -t), (0, 1, -t),
         (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    V = [tuple(np.array(v) / np.linalg.norm(v)) for v in V]
    F = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4), (11, 10, 2),
         (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8), (3, 8, 9), (4, 9, 5), (2, 4, 11),
         (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    for _ in range(level):
        cache = {}

        def mid(a, b):
            key = (min(a, b), max(a, b))
            if key not in cache:
                m = (np.array(V[a]) + np.array(V[b])) / 2
                V.append(tuple(m / np.linalg.norm(m)))
                cache[key] = len(V) - 1
            return cache[key]

        F2 = []
        for a, b, c in F:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            F2 += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        F = F2
    V = np.array(V)
    F = np.array(F)
    # outward winding
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    flip = np.sum(n * V[F[:, 0]], 1) < 0
    F[flip] = F[flip][:, [0, 2, 1]]
    return V, F


def _jittered_mesh(rng, level=2, amount=0.1):
    V, F = _icosphere(level)
    V = V * (1 + amount * rng.uniform(-1, 1, (len(V), 1)))
    return V.astype(np.float32).astype(float), F


def _mesh_edges(F):
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def _mesh_targets(rng, V, F, n):
    E = _mesh_edges(F)
    kind = rng.integers(0, 3, n)
    tgt = np.empty((n, 3))
    e = E[rng.integers(0, len(E), n)]
    lam = np.where(kind == 0, 0.5, rng.uniform(0.05, 0.95, n))
    tgt[:] = V[e[:, 0]] + lam[:, None] * (V[e[:, 1]] - V[e[:, 0]])
    vert = kind == 2
    tgt[vert] = V[rng.integers(0, len(V), vert.sum())]
    return tgt

# ---------------------------------------------------------------------------
# S08 -- watertight closed mesh
# ---------------------------------------------------------------------------


def _gen_s08(rng, *, n, precision):
    V, F = _jittered_mesh(rng)
    node = _node("mesh", np.eye(4), {"vertices": V, "faces": F})
    tgt = _mesh_targets(rng, V, F, n)
    o = 4.0 * _rand_unit(rng, n)
    o, d = _round_rays(o, tgt - o, (0.0, 0.0, 0.0), precision)
    sc = _scene([node], eye=(0.0, 0.0, 0.0), precision=precision)
    cfg = Config("jittered icosphere, 320 triangles", sc, o, d)
    cfg.exact = _oracle(cfg, node, o, d)
    iv = cfg.exact["intervals"]
    dn = np.linalg.norm(d, axis=1)
    cfg.data["chord"] = np.array([float(np.sum(a[:, 1] - a[:, 0])) if len(a) else 0.0 for a in iv]) * dn
    cfg.data["scale"] = np.array([float(np.max(np.abs(a))) if len(a) else 0.0 for a in iv]) * dn + 1.0
    cfg.margin = cfg.exact["margin"]
    return CaseInput("S08", precision, n, [cfg])


def _mesh_condition(V, F, o, d, *, slack=1e-6):
    """Per ray (n,): the incidence condition number of its crossings with a mesh.

    The largest ``1 / |cos|`` of the ray with the faces its line meets; a
    crossing at an edge or a vertex counts every face within ``slack`` (in
    barycentric coordinates) of it, so both faces of a silhouette edge count.
    1 where the line meets no face. V (m, 3), F (k, 3), o, d (n, 3).
    """
    v0, e1, e2 = V[F[:, 0]], V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]
    nf = _unit(np.cross(e1, e2))
    out = np.ones(len(o))
    for a in range(0, len(o), 2048):
        oo, dd = o[a:a + 2048], d[a:a + 2048]
        with np.errstate(divide="ignore", invalid="ignore"):
            pv = np.cross(dd[:, None, :], e2[None])
            det = np.einsum("rfk,fk->rf", pv, e1)
            tv = oo[:, None, :] - v0[None]
            u = np.einsum("rfk,rfk->rf", tv, pv) / det
            qv = np.cross(tv, e1[None])
            v = np.einsum("rk,rfk->rf", dd, qv) / det
            near = (u >= -slack) & (v >= -slack) & (u + v <= 1 + slack)
            cos = np.abs(_unit(dd) @ nf.T)
            k = np.where(near & (cos > 0), 1.0 / cos, np.where(near, np.inf, 1.0))
        out[a:a + 2048] = np.max(k, axis=1)
    return out


def _check_s08(ci, tr):
    c = ci.configs[0]
    r = tr[c.label]
    eps = EPS[ci.precision]
    hit = np.asarray(r["hit"], bool)
    # Rays aimed at edges and vertices cross faces at every angle; where one of those faces is
    # nearly parallel to the ray, its crossing's t is only good to eps |p| / |cos| (the
    # incidence condition number), so the allowances below grow with it (1 for steep rays).
    node = c.scene.objects[0]
    cond = _mesh_condition(node.params["vertices"], node.params["faces"], c.origins, c.directions)
    # a leak: the oracle's ray enters the closed mesh by more than a graze (64 eps of the scale, times cond)
    tau = 64 * eps * c.data["scale"] * cond
    leak = c.exact["hit"] & ~hit & (c.data["chord"] > tau)
    dn = np.linalg.norm(c.directions, axis=1)
    sc = _tlist_scale(c.exact["intervals"], dn)
    bad, zero, differ = _tlist_problems(r["tlists"], c.exact["intervals"], eps, tol=1e3 * eps * sc * cond,
                                        short=1e3 * eps * sc * cond)
    _, _, differ_unscaled = _tlist_problems(r["tlists"], c.exact["intervals"], eps, tol=1e3 * eps * sc,
                                            short=1e3 * eps * sc)
    leak_unscaled = c.exact["hit"] & ~hit & (c.data["chord"] > 64 * eps * c.data["scale"])
    m = hit & c.exact["hit"]
    err = _max(_rel_err(np.asarray(r["t"])[m], c.exact["t"][m]))
    nonf = _nonfinite_hits(r)
    excused = (leak_unscaled | differ_unscaled) & ~(leak | differ)
    res = {"label": c.label, "n": len(hit), "leaks": int(leak.sum()), "malformed_tlists": int(bad.sum()),
           "zero_length_pieces": int(zero.sum()), "tlists_differ_from_oracle": int(differ.sum()),
           "wrong": int(leak.sum() + bad.sum() + zero.sum() + differ.sum()), "worst_error": err,
           "nonfinite": nonf, "tracer_s": r["_s"],
           "excused_by_condition_info": int(excused.sum()),
           "worst_condition_excused_info": _max(cond[excused]),
           "least_condition_excused_info": float(np.min(cond[excused])) if excused.any() else 0.0}
    res["passed"] = res["wrong"] == 0 and nonf == 0
    return _result(CASES["S08"], ci, [res], error_label="rel t error (info: grazes allowed)")


# ---------------------------------------------------------------------------
# S09 -- degenerate triangles
# ---------------------------------------------------------------------------


def _gen_s09(rng, *, n, precision):
    configs = []
    # zero area: collinear vertices, repeated vertices
    V = np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.5, 1.0, 0.0], [0.5, 1.0, 0.0],
                  [0.0, -1.0, 0.5]])
    F = np.array([[0, 1, 2], [0, 0, 1], [3, 4, 5], [3, 3, 3]])
    node = _node("mesh", np.eye(4), {"vertices": V, "faces": F})
    k = rng.integers(0, 3, n)
    tgt = np.where((k == 0)[:, None], V[0] + rng.uniform(0, 1, (n, 1)) * (V[1] - V[0]),
                   np.where((k == 1)[:, None], V[3] + rng.uniform(0, 1, (n, 1)) * (V[5] - V[3]), V[3]))
    o = tgt + 3 * _rand_unit(rng, n)
    o, d = _round_rays(o, tgt - o, (0.0, 0.0, 0.0), precision)
    sc = _scene([node], precision=precision)
    cfg = _oracle_config("zero-area and repeated-vertex triangles", sc, node, o, d, data={"kind": "degenerate"})
    configs.append(cfg)
    # needles, aspect 1e8
    V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, 1e-8, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 1.0],
                  [1e-8, 0.5, 1.0]])
    F = np.array([[0, 1, 2], [3, 4, 5]])
    node = _node("mesh", np.eye(4), {"vertices": V, "faces": F})
    j = rng.integers(0, 2, n)
    lo = np.where((j == 0)[:, None], [0.0, -1e-8, 0.0], [-1e-8, 0.0, 1.0])
    hi = np.where((j == 0)[:, None], [1.0, 2e-8, 0.0], [2e-8, 1.0, 1.0])
    tgt = lo + rng.uniform(size=(n, 3)) * (hi - lo)
    o = tgt + np.array([0.3, -0.2, 2.0]) + 0.3 * _rand_unit(rng, n)
    o, d = _round_rays(o, tgt - o, (0.0, 0.0, 0.0), precision)
    sc = _scene([node], precision=precision)
    cfg = _oracle_config("needles (aspect 1e8)", sc, node, o, d, band=64 * EPS[precision] * 1e8,
                         data={"kind": "needle"})
    configs.append(cfg)
    # rays in the triangle's plane
    V = np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [0.0, 1.0, 0.0]])
    node = _node("mesh", np.eye(4), {"vertices": V, "faces": np.array([[0, 1, 2]])})
    ang = rng.uniform(0, 2 * np.pi, n)
    tgt = np.c_[rng.uniform(-0.3, 0.3, (n, 2)), np.zeros(n)]
    o = tgt - 3 * np.c_[np.cos(ang), np.sin(ang), np.zeros(n)]
    o, d = _round_rays(o, tgt - o, (0.0, 0.0, 0.0), precision)
    o[:, 2] = 0.0
    d[:, 2] = 0.0
    sc = _scene([node], precision=precision)
    cfg = _oracle_config("rays in the triangle plane", sc, node, o, d, data={"kind": "in-plane"})
    configs.append(cfg)
    # uniform scaling by 2^-20, 1, 2^20 (exact): identical hit sets
    Vj, Fj = _jittered_mesh(rng, level=1)
    tgt = _mesh_targets(rng, Vj, Fj, n) + 0.02 * rng.normal(size=(n, 3))
    o0 = 4.0 * _rand_unit(rng, n)
    o0, d0 = _round_rays(o0, tgt - o0, (0.0, 0.0, 0.0), precision)
    scenes = {}
    for k in (-20, 0, 20):
        s = 2.0 ** k
        nd = _node("mesh", np.eye(4), {"vertices": Vj * s, "faces": Fj})
        scenes[k] = (_scene([nd], precision=precision), o0 * s, d0 * s)
    cfg = Config("uniform scale 2^-20, 1, 2^20", scenes[0][0], o0, d0, data={"kind": "scale", "scenes": scenes})
    node = scenes[0][0].objects[0]
    cfg.exact = _oracle(cfg, node, o0, d0)
    cfg.margin = cfg.exact["margin"]
    configs.append(cfg)
    return CaseInput("S09", precision, n, configs)


def _trace_s09(ci, api):
    def one(c):
        with np.errstate(all="ignore"):
            if c.data["kind"] == "scale":
                return {"scales": {k: dict(api.intersect(sc, o, d, precision=ci.precision))
                                   for k, (sc, o, d) in c.data["scenes"].items()}}
            return _run_intersect(api, c, ci.precision)

    return _per_config(ci, one)


def _check_s09(ci, tr):
    out = []
    for c in ci.configs:
        r = tr[c.label]
        kind = c.data["kind"]
        if kind == "scale":
            base = r["scales"][0]
            diff = 0
            nonf = 0
            for _k, rk in r["scales"].items():
                diff += int(np.count_nonzero(np.asarray(rk["hit"], bool) != np.asarray(base["hit"], bool)))
                nonf += _nonfinite_hits(rk)
            wrong_oracle = (np.asarray(base["hit"], bool) != c.exact["hit"]) & (
                np.abs(c.margin) > 64 * EPS[ci.precision])
            res = {"label": c.label, "n": len(c.origins), "hit_set_changes": diff, "wrong": diff,
                   "wrong_vs_oracle_info": int(wrong_oracle.sum()), "nonfinite": nonf, "worst_error": 0.0,
                   "tracer_s": r["_s"]}
            res["passed"] = diff == 0 and nonf == 0
        else:
            hit = np.asarray(r["hit"], bool)
            nonf = _nonfinite_hits(r)
            res = {"label": c.label, "n": len(hit), "nonfinite": nonf, "tracer_s": r["_s"], "worst_error": 0.0}
            if kind in ("degenerate", "in-plane"):
                res["hits"] = int(hit.sum())
                res["wrong"] = int(hit.sum())
                res["passed"] = nonf == 0 and hit.sum() == 0
            else:
                wrong = (hit != c.exact["hit"]) & (np.abs(c.margin) > c.band)
                res["wrong_outside_band_info"] = int(wrong.sum())
                res["wrong"] = 0
                res["passed"] = nonf == 0
        out.append(res)
    return _result(CASES["S09"], ci, out, error_label="-")


CASES: dict = {c.id: c for c in [
    _case("S08", "Closed jittered triangle mesh, rays at shared edges and vertices",
          "0 leaks; multi-hits at equal t merged (t-lists match the oracle's, no zero-length pieces); the "
          "graze and t allowances scale with each ray's incidence condition number 1/|cos| (1 for steep rays).",
          _gen_s08, _trace_tl, _check_s08, n_full=20_000, n_fast=400),
    _case("S09", "Degenerate triangles",
          "No non-finite output; degenerate triangles (and rays in a triangle's plane) never hit; hit set "
          "unchanged by uniform scaling.", _gen_s09, _trace_s09, _check_s09, n_full=10_000, n_fast=400),
]}
