"""The stability catalogue (S01-S20) as repeatable checks against the exact oracle.

Each case of ``../shared/notes/stability-catalogue.md`` is a :class:`Case`:

* ``generate(rng, *, n, precision) -> CaseInput``: scenes, rays, margins and the
  exact answers from :mod:`reference.exact` (fixed seeds; ``n`` rays per
  configuration);
* ``trace(case_input, api) -> dict``: runs our tracer through a
  :class:`TracerAPI` (the only place that knows the tracer's function names);
* ``check(case_input, tracer_result) -> CaseResult``: the catalogue's pass
  criterion -- worst error against the oracle, wrong hit/miss decisions outside
  the allowed band (``k * eps * condition number``), NaN/inf counts, timing.

:func:`run_case` and :func:`run_cases` tie the three together; ``fast=True``
uses a few hundred rays per configuration (CI), the default 10^4-10^5.

Conventions: ``eps`` is the unit round-off of the precision (2^-53, 2^-24).
A *band* is the margin below which the tracer may disagree with the oracle.
Tracer outputs follow tracer.engine: ``t`` inf on a miss, ``N`` unit normals.
Inputs for float32 runs are rounded to float32 (relative to the scene's
camera, as the tracer works camera-relative) before the oracle sees them, so
that the oracle measures the algorithm and not the rounding of the input.
"""

from __future__ import annotations

import math
import time
import traceback
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from raycheck.tracer.transforms import scale as _S, translate as _T

from . import exact as X

__all__ = [
    "EPS",
    "Case",
    "CaseInput",
    "CaseResult",
    "Config",
    "TracerAPI",
    "NotAvailable",
    "CASES",
    "run_case",
    "run_cases",
]

EPS = {"float64": 2.0 ** -53, "float32": 2.0 ** -24}
_DT = {"float64": np.float64, "float32": np.float32}


class NotAvailable(Exception):
    """The tracer does not expose what a case needs."""


# ---------------------------------------------------------------------------
# data records
# ---------------------------------------------------------------------------


@dataclass
class Config:
    """One configuration of a case: a scene, its rays and the exact answers.

    Attributes
    ----------
    label : str
        E.g. ``"D=1e+04"``.
    scene : tracer.scene.Scene or None
    origins, directions : (n, 3) float64 or None
    exact : dict
        Oracle outputs (see :func:`reference.exact.exact_hits`).
    margin : (n,) float64 or None
        Signed distance from the degenerate configuration.
    band : float
        Disagreement is allowed where ``abs(margin) <= band``.
    data : dict
        Anything else the case needs (extra scenes, masks, targets).
    oracle_s : float
        Seconds the oracle took for this configuration.
    """

    label: str
    scene: Any = None
    origins: np.ndarray | None = None
    directions: np.ndarray | None = None
    exact: dict = field(default_factory=dict)
    margin: np.ndarray | None = None
    band: float = 0.0
    data: dict = field(default_factory=dict)
    oracle_s: float = 0.0


@dataclass
class CaseInput:
    case_id: str
    precision: str
    n: int
    configs: list
    notes: str = ""

    @property
    def oracle_s(self) -> float:
        return float(sum(c.oracle_s for c in self.configs))


@dataclass
class CaseResult:
    """The outcome of one case at one precision.

    ``passed`` is None when the case was not run (``skipped`` says why).
    Every number is a plain, finite Python number (JSON-safe).
    """

    case_id: str
    title: str
    precision: str
    criterion: str
    passed: bool | None
    worst_error: float = 0.0
    error_label: str = ""
    wrong_outside_band: int = 0
    nonfinite: int = 0
    n_rays: int = 0
    tracer_s: float = 0.0
    oracle_s: float = 0.0
    configs: list = field(default_factory=list)
    message: str = ""
    skipped: str | None = None

    def to_dict(self) -> dict:
        return {
            "case": self.case_id, "title": self.title, "precision": self.precision,
            "criterion": self.criterion, "passed": self.passed, "skipped": self.skipped,
            "worst_error": _finite(self.worst_error), "error_label": self.error_label,
            "wrong_outside_band": int(self.wrong_outside_band), "nonfinite": int(self.nonfinite),
            "n_rays": int(self.n_rays), "tracer_s": _finite(self.tracer_s), "oracle_s": _finite(self.oracle_s),
            "message": self.message, "configs": [_jsonable(c) for c in self.configs],
        }

    def line(self) -> str:
        """One line for the command-line summary."""
        if self.passed is None:
            return f"{self.case_id} {self.precision:8s} SKIP  {self.skipped}"
        status = "PASS" if self.passed else "FAIL"
        return (f"{self.case_id} {self.precision:8s} {status}  {self.error_label or 'worst error'} "
                f"{self.worst_error:.3g}  wrong {self.wrong_outside_band}  nonfinite {self.nonfinite}  "
                f"rays {self.n_rays}  tracer {self.tracer_s:.2f}s  oracle {self.oracle_s:.2f}s"
                + (f"  ({self.message})" if self.message else ""))


def _finite(x):
    x = float(x)
    if math.isnan(x):
        return None
    if math.isinf(x):
        return 1e308 if x > 0 else -1e308
    return x


def _jsonable(v):
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return _finite(v)
    if v is None or isinstance(v, str):
        return v
    return str(v)


@dataclass(frozen=True)
class Case:
    """A catalogue case: generator, tracer run and pass criterion."""

    id: str
    title: str
    criterion: str
    generate: Callable
    trace: Callable
    check: Callable
    precisions: tuple = ("float64", "float32")
    n_full: int = 10_000
    n_fast: int = 500
    seed: int = 0


# ---------------------------------------------------------------------------
# the tracer adapter
# ---------------------------------------------------------------------------


class TracerAPI:
    """The tracer as the stability cases call it.

    All tracer function names live here; a test can pass a subclass (e.g. a
    small float64 reference implementation). Methods raise
    :class:`NotAvailable` when the tracer lacks the feature.
    """

    def intersect(self, scene, origins, directions, *, t_min=0.0, precision="float64", extents=None) -> dict:
        """Nearest hits: dict with ``t`` (inf on a miss), ``hit``, ``id``, ``P``, ``N``."""
        from raycheck.tracer.engine import intersect_rays

        kw = {} if extents is None else {"extents": extents}
        return intersect_rays(scene, origins, directions, t_min=t_min, precision=precision, **kw)

    def tlists(self, scene, origins, directions, *, object_index=0, precision="float64") -> list:
        """Entry/exit t-lists of one top-level object: list of (k, 2) arrays."""
        from raycheck.tracer.engine import object_tlists

        return object_tlists(scene, origins, directions, object_index, precision=precision)

    def slab(self, origins, directions, lo, hi, *, precision="float64"):
        """The bounding-box slab test: (t_near, t_far), hit where t_near <= t_far."""
        from raycheck.tracer.shapes import slab

        dt = _DT[precision]
        out = slab(np.asarray(origins).astype(dt), np.asarray(directions).astype(dt),
                   np.asarray(lo).astype(dt), np.asarray(hi).astype(dt))
        return np.asarray(out[0], float), np.asarray(out[1], float)

    def bbox(self, scene, origins, directions, lo, hi, *, precision="float64"):
        """The engine's own bounding-box test (the one culling uses): (near, far)."""
        try:
            from raycheck.tracer.engine import Engine, _Query

            eng = Engine(scene, precision=precision)
            o = eng.to_local(origins)
            d = np.asarray(directions, float).astype(eng.dtype)
            q = _Query(eng, o, d, 0.0, np.inf, False)
            lo_l = eng.to_local(np.asarray(lo, float).reshape(1, 3))[0]
            hi_l = eng.to_local(np.asarray(hi, float).reshape(1, 3))[0]
            with np.errstate(invalid="ignore"):
                near, far = q.box(np.arange(len(o)), lo_l, hi_l)
        except (ImportError, TypeError, AttributeError) as e:
            raise NotAvailable(f"the engine's box test is not reachable ({type(e).__name__}: {e})") from None
        return np.asarray(near, float), np.asarray(far, float)

    @staticmethod
    def _surface(eng, h, o, d):
        out = eng.surface(h, o, d)
        return out[0], out[1]

    def spawn_and_trace(self, scene, points, normals, t_hit, d_hit, d_new, *, precision="float64") -> dict:
        """Secondary rays from stored hit points, in the tracer's camera-relative frame.

        ``points`` (world, float64) were reached by rays ``d_hit`` at ``t_hit``;
        the new rays leave along ``d_new`` from the tracer's offset origin.
        Returns ``t``, ``hit`` of the new rays and ``origin_local``, ``shift``
        (the world origin is exactly ``shift + origin_local``).
        """
        from raycheck.tracer.engine import Engine
        from raycheck.tracer.offsets import offset_distance, spawn_ray

        eng = Engine(scene, precision=precision)
        p = eng.to_local(points)
        d = np.asarray(d_hit, float).astype(eng.dtype)
        t = np.asarray(t_hit, float).astype(eng.dtype)
        nn = np.asarray(normals, float).astype(eng.dtype)
        dn = np.asarray(d_new, float).astype(eng.dtype)
        o = spawn_ray(p, nn, dn, delta=offset_distance(p, t, d))
        h = eng.intersect(o, dn, t_min=0.0)
        hit = np.asarray(h.obj) >= 0
        return {"t": np.where(hit, np.asarray(h.t, float), np.inf), "hit": hit, "origin_local": o,
                "shift": np.asarray(eng.shift, float)}

    def primary_feelers(self, scene, origins, directions, light, *, precision="float64") -> dict:
        """Camera rays, their hits, and shadow feelers to a point light, as the shader casts them.

        Returns ``hit``, ``id``, ``t``, ``p_local``, ``N``, feeler ``origin_local``,
        ``shift`` (world = shift + local, exactly) and ``occluded`` (n,) bool.
        """
        from raycheck.tracer.engine import Engine
        from raycheck.tracer.offsets import feeler_t_max, offset_distance, spawn_ray

        eng = Engine(scene, precision=precision)
        o = eng.to_local(origins)
        d = np.asarray(directions, float).astype(eng.dtype)
        h = eng.intersect(o, d, t_min=0.0)
        hit = np.asarray(h.obj) >= 0
        p, n_out = self._surface(eng, h, o, d)
        q = eng.to_local(np.asarray(light, float).reshape(1, 3))[0]
        L = q.astype(float) - p.astype(float)
        with np.errstate(invalid="ignore", divide="ignore"):
            Lh = L / np.linalg.norm(L, axis=1, keepdims=True)
            t = np.where(hit, h.t, 0).astype(eng.dtype)
            org = spawn_ray(p, n_out, Lh.astype(eng.dtype), delta=offset_distance(p, t, d))
        occ = np.zeros(len(o), bool)
        j = np.nonzero(hit)[0]
        if len(j):
            with np.errstate(invalid="ignore", divide="ignore"):
                occ[j] = eng.occluded(org[j], q[None, :] - org[j], t_max=feeler_t_max(eng.dtype))
        return {"hit": hit, "id": np.asarray(h.obj), "t": np.where(hit, np.asarray(h.t, float), np.inf),
                "p_local": p, "N": np.asarray(n_out, float), "origin_local": org, "occluded": occ,
                "shift": np.asarray(eng.shift, float)}

    def lit(self, scene, *, precision="float64", light=0) -> dict:
        """Render the scene's camera; ``lit`` (rows, cols) in [0, 1] and ``id``."""
        from raycheck.tracer import render

        f = render(scene, aovs="lit,id", precision=precision)
        return {"lit": np.asarray(f[f"lit.{light}"], float), "id": np.asarray(f["id"])}

    def refract(self, d, n, eta, *, precision="float64"):
        """Refraction (dir (n, 3), tir (n,)): the tracer's standalone function, if any."""
        for mod, name in (("raycheck.tracer.shading", "refract"), ("raycheck.tracer.optics", "refract")):
            try:
                m = __import__(mod, fromlist=[name])
            except ImportError:
                continue
            fn = getattr(m, name, None)
            if fn is not None:
                out = fn(np.asarray(d).astype(_DT[precision]), np.asarray(n).astype(_DT[precision]), eta)
                if isinstance(out, dict):
                    return np.asarray(out["dir"], float), np.asarray(out["tir"], bool)
                return np.asarray(out[0], float), np.asarray(out[1], bool)
        raise NotAvailable("the tracer exposes no refract(d, n, eta) (tracer.shading.refract)")


# ---------------------------------------------------------------------------
# scene helpers
# ---------------------------------------------------------------------------




def _R(axis, deg):
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    m = np.eye(4)
    m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
    return m


def _Rgen(deg=(23.0, -37.0, 61.0)):
    """A generic rotation (x, then y, then z)."""
    return _R(2, deg[2]) @ _R(1, deg[1]) @ _R(0, deg[0])


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _rand_unit(rng, n):
    return _unit(rng.normal(size=(n, 3)))


def _node(shape, m=None, params=None, children=None, name=None):
    from raycheck.tracer.scene import DEFAULT_MATERIAL, Node

    m = np.eye(4) if m is None else np.asarray(m, float)
    csg = children is not None
    return Node(shape, name or shape, m.copy(), m.copy(), None if csg else DEFAULT_MATERIAL,
                dict(params or {}), list(children or []), name or shape)


def _scene(objects, *, eye=(0.0, 0.0, 0.0), precision="float64", extents=True, lights=(), look_at=None,
           resolution=(1, 1), half=(1.0, 1.0), distance=1.0, up=(0.0, 1.0, 0.0)):
    from raycheck.tracer.scene import Camera, Light, RenderSettings, Scene

    k = 0
    for o in objects:
        for leaf in o.leaves():
            leaf.leaf_index = k
            k += 1
    eye = tuple(float(x) for x in eye)
    if look_at is None:
        look_at = (eye[0], eye[1], eye[2] - 1.0)
    view = np.subtract(eye, look_at)
    if np.linalg.norm(np.cross(up, view)) == 0:
        up = (1.0, 0.0, 0.0)
    cam = Camera(eye=eye, look_at=tuple(float(x) for x in look_at), up=tuple(up), distance=float(distance),
                 half_width=float(half[0]), half_height=float(half[1]), resolution=tuple(resolution))
    rs = RenderSettings(precision=precision, extents=extents)
    return Scene(camera=cam, render=rs, lights=[Light(position=tuple(float(x) for x in l)) for l in lights],
                 materials={}, objects=list(objects))


def _round_rays(o, d, eye, precision):
    """Rays as the tracer sees them: float32 relative to the eye for float32 runs."""
    o = np.asarray(o, float)
    d = np.asarray(d, float)
    if precision == "float64":
        return o.copy(), d.copy()
    eye = np.asarray(eye, float)
    loc = (o - eye).astype(np.float32).astype(float)
    return eye + loc, d.astype(np.float32).astype(float)


def _timed(fn, *a, **k):
    t0 = time.perf_counter()
    out = fn(*a, **k)
    return out, time.perf_counter() - t0


def _nonfinite_hits(res, hit=None) -> int:
    """NaN anywhere in t, and non-finite t/P/N on hits."""
    t = np.asarray(res["t"], float)
    h = np.asarray(res["hit"], bool) if hit is None else hit
    bad = int(np.count_nonzero(np.isnan(t)))
    bad += int(np.count_nonzero(h & ~np.isfinite(t)))
    for key in ("P", "N"):
        if key in res and res[key] is not None:
            a = np.asarray(res[key], float).reshape(len(t), -1)
            bad += int(np.count_nonzero(~np.all(np.isfinite(a[h]), axis=1)))
    return bad


def _rel_err(a, b):
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        e = np.abs(a - b) / np.maximum(np.abs(b), 1e-300)
    return np.where(np.isfinite(e), e, np.inf)


def _max(x, default=0.0):
    x = np.asarray(x, float)
    return float(np.max(x)) if x.size else default


def _angle(a, b):
    a = _unit(np.asarray(a, float))
    b = _unit(np.asarray(b, float))
    c = np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)
    s = np.linalg.norm(np.cross(a, b), axis=-1)
    return np.arctan2(s, c)


def _result(case: Case, ci: CaseInput, configs: list, *, error_label: str, message: str = "") -> CaseResult:
    passed = all(c["passed"] for c in configs)
    failing = [c["label"] for c in configs if not c["passed"]]
    msg = message or (f"failing: {', '.join(failing)}" if failing else "")
    return CaseResult(
        case_id=case.id, title=case.title, precision=ci.precision, criterion=case.criterion, passed=passed,
        worst_error=max((float(c.get("worst_error", 0.0)) for c in configs), default=0.0),
        error_label=error_label,
        wrong_outside_band=int(sum(int(c.get("wrong", 0)) for c in configs)),
        nonfinite=int(sum(int(c.get("nonfinite", 0)) for c in configs)),
        n_rays=int(sum(int(c.get("n", 0)) for c in configs)),
        tracer_s=float(sum(float(c.get("tracer_s", 0.0)) for c in configs)),
        oracle_s=ci.oracle_s, configs=configs, message=msg)


def _oracle(cfg: Config, node, o, d, *, t_min=0.0, scene_nodes=None):
    t0 = time.perf_counter()
    if scene_nodes is not None:
        ex = X.exact_scene_hits(scene_nodes, o, d, t_min=t_min)
    else:
        ex = X.exact_hits(node, o, d, t_min=t_min)
    cfg.oracle_s += time.perf_counter() - t0
    return ex


def _hit_config(cfg: Config, tr: dict, *, t_tol: float, t_mask=None, band=None, extra=None) -> dict:
    """Generic hit/miss + t check of one configuration."""
    ex = cfg.exact
    band = cfg.band if band is None else band
    hit_t = np.asarray(tr["hit"], bool)
    hit_x = np.asarray(ex["hit"], bool)
    margin = np.asarray(cfg.margin, float)
    wrong = (hit_t != hit_x) & (np.abs(margin) > band)
    both = hit_t & hit_x
    mask = both if t_mask is None else both & t_mask
    err = _rel_err(tr["t"], ex["t"])[mask]
    worst = _max(err)
    nonfinite = _nonfinite_hits(tr)
    out = {"label": cfg.label, "n": int(len(hit_x)), "band": band, "wrong": int(wrong.sum()),
           "worst_wrong_margin": _max(np.abs(margin[wrong])), "worst_error": worst, "t_tol": t_tol,
           "nonfinite": nonfinite, "tracer_s": float(tr.get("_s", 0.0)),
           "hits_oracle": int(hit_x.sum()), "hits_tracer": int(hit_t.sum())}
    out["passed"] = out["wrong"] == 0 and worst <= t_tol and nonfinite == 0
    if extra:
        out.update(extra)
    return out


def _run_intersect(api, cfg: Config, precision, **kw):
    res, s = _timed(api.intersect, cfg.scene, cfg.origins, cfg.directions, precision=precision, **kw)
    res = dict(res)
    res["_s"] = s
    return res


def _trace_intersect(ci: CaseInput, api) -> dict:
    return {c.label: _run_intersect(api, c, ci.precision) for c in ci.configs}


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
        cfg = Config(f"D={D:.0e}", sc, o, d, band=8 * eps * max(1.0, D))
        cfg.exact = _oracle(cfg, sphere, o, d)
        cfg.margin = cfg.exact["margin"]
        configs.append(cfg)
    return CaseInput("S01", precision, n, configs)


def _check_s01(ci, tr):
    tol = 1e-13 if ci.precision == "float64" else 1e-5
    out = [_hit_config(c, tr[c.label], t_tol=tol, t_mask=np.asarray(c.margin) > 1e-2) for c in ci.configs]
    return _result(CASES["S01"], ci, out, error_label="rel t error (margin > 1e-2)")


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
    out = {}
    for c in ci.configs:
        t0 = time.perf_counter()
        res = api.spawn_and_trace(c.scene, c.origins, c.data["N"], c.data["t_hit"], c.data["d_hit"], c.directions,
                                  precision=ci.precision)
        res = dict(res)
        res["_s"] = time.perf_counter() - t0
        out[c.label] = res
    return out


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
    out = {}
    for c in ci.configs:
        t0 = time.perf_counter()
        lit = api.lit(c.scene, precision=ci.precision)
        o, d = _camera_rays(c.scene)
        f = dict(api.primary_feelers(c.scene, o, d, c.data["light"], precision=ci.precision))
        f.update(lit=lit["lit"].ravel(), lit_id=lit["id"].ravel(), _s=time.perf_counter() - t0)
        out[c.label] = f
    return out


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
    plane = lambda: _node("plane")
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
    out = {}
    for c in ci.configs:
        t0 = time.perf_counter()
        err = ""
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
            err = f"{type(e).__name__}: {e}"
        r["error"] = err
        r["_s"] = time.perf_counter() - t0
        out[c.label] = r
    return out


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
    c = ci.configs[0]
    t0 = time.perf_counter()
    with np.errstate(all="ignore"):
        tn, tf = api.slab(c.origins, c.directions, [-1, -1, -1], [1, 1, 1], precision=ci.precision)
        try:
            bn, bf = api.bbox(c.scene, c.origins, c.directions, [-1, -1, -1], [1, 1, 1], precision=ci.precision)
            bbox_note = ""
        except NotAvailable as e:
            bn = bf = None
            bbox_note = str(e)
    prim = dict(api.intersect(c.scene, c.origins, c.directions, precision=ci.precision))
    return {c.label: {"t_near": tn, "t_far": tf, "bbox_near": bn, "bbox_far": bf, "bbox_note": bbox_note,
                      "prim": prim, "_s": time.perf_counter() - t0}}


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
        cfg = Config(label, sc, o, d, band=1e-9)
        cfg.exact = _oracle(cfg, node, o, d)
        cfg.margin = cfg.exact["margin"]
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


def _trace_tl(ci, api):
    out = {}
    for c in ci.configs:
        t0 = time.perf_counter()
        res = dict(api.intersect(c.scene, c.origins, c.directions, precision=ci.precision))
        res["tlists"] = api.tlists(c.scene, c.origins, c.directions, object_index=0, precision=ci.precision)
        res["_s"] = time.perf_counter() - t0
        out[c.label] = res
    return out


def _symdiff(a, b):
    """Length of the symmetric difference of two sorted, disjoint interval lists."""
    pts = np.unique(np.concatenate([np.ravel(a), np.ravel(b)]))
    pts = pts[np.isfinite(pts)]
    if len(pts) < 2:
        return 0.0
    mid = (pts[1:] + pts[:-1]) / 2

    def inside(iv):
        iv = np.asarray(iv, float).reshape(-1, 2)
        return np.any((iv[:, :1] <= mid[None, :]) & (mid[None, :] <= iv[:, 1:]), axis=0) if len(iv) else \
            np.zeros(len(mid), bool)

    return float(np.sum((pts[1:] - pts[:-1])[inside(a) != inside(b)]))


def _tlist_problems(tl, ex_iv, eps, *, tol=None, short=None):
    """Per-ray flags of tracer t-lists against the oracle's.

    ``malformed``: NaN, an entry after its exit, or overlapping pieces.
    ``zero``: a piece of length <= 4 eps max|t| (a tangent contact opened an interval).
    ``differ``: the symmetric difference with the oracle's intervals exceeds ``tol``
    (per ray, in t), after dropping pieces shorter than ``short`` on both sides
    (grazing contacts inside the band). ``ex_iv`` None: no oracle comparison.
    """
    n = len(tl)
    bad = np.zeros(n, bool)
    zero = np.zeros(n, bool)
    differ = np.zeros(n, bool)
    for i, a in enumerate(tl):
        a = np.asarray(a, float).reshape(-1, 2)
        fin = np.isfinite(a)
        scale = float(np.max(np.abs(a[fin]))) if fin.any() else 1.0
        if a.size:
            if np.any(np.isnan(a)) or np.any(a[:, 0] > a[:, 1]) or np.any(a[1:, 0] < a[:-1, 1]):
                bad[i] = True
            if np.any(a[:, 1] - a[:, 0] <= 4 * eps * max(scale, 1e-300)):
                zero[i] = True
        if ex_iv is not None and i < len(ex_iv):
            b = np.asarray(ex_iv[i], float).reshape(-1, 2)
            sh = short[i] if short is not None else 0.0
            aa = a[(a[:, 1] - a[:, 0]) > sh] if len(a) else a
            bb = b[(b[:, 1] - b[:, 0]) > sh] if len(b) else b
            if _symdiff(aa, bb) > tol[i]:
                differ[i] = True
    return bad, zero, differ


def _tlist_scale(ex_iv, dn):
    return np.array([float(np.max(np.abs(a[np.isfinite(a)]))) if np.isfinite(a).any() else 1.0
                     for a in ex_iv]) + 1.0 / np.maximum(dn, 1e-300)


def _check_s08(ci, tr):
    c = ci.configs[0]
    r = tr[c.label]
    eps = EPS[ci.precision]
    hit = np.asarray(r["hit"], bool)
    # a leak: the oracle's ray enters the closed mesh by more than a graze (64 eps of the scale)
    tau = 64 * eps * c.data["scale"]
    leak = c.exact["hit"] & ~hit & (c.data["chord"] > tau)
    dn = np.linalg.norm(c.directions, axis=1)
    sc = _tlist_scale(c.exact["intervals"], dn)
    bad, zero, differ = _tlist_problems(r["tlists"], c.exact["intervals"], eps, tol=1e3 * eps * sc,
                                        short=1e3 * eps * sc)
    m = hit & c.exact["hit"]
    err = _max(_rel_err(np.asarray(r["t"])[m], c.exact["t"][m]))
    nonf = _nonfinite_hits(r)
    res = {"label": c.label, "n": len(hit), "leaks": int(leak.sum()), "malformed_tlists": int(bad.sum()),
           "zero_length_pieces": int(zero.sum()), "tlists_differ_from_oracle": int(differ.sum()),
           "wrong": int(leak.sum() + bad.sum() + zero.sum() + differ.sum()), "worst_error": err,
           "nonfinite": nonf, "tracer_s": r["_s"]}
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
    cfg = Config("zero-area and repeated-vertex triangles", sc, o, d, data={"kind": "degenerate"})
    cfg.exact = _oracle(cfg, node, o, d)
    cfg.margin = cfg.exact["margin"]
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
    cfg = Config("needles (aspect 1e8)", sc, o, d, band=64 * EPS[precision] * 1e8, data={"kind": "needle"})
    cfg.exact = _oracle(cfg, node, o, d)
    cfg.margin = cfg.exact["margin"]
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
    cfg = Config("rays in the triangle plane", sc, o, d, data={"kind": "in-plane"})
    cfg.exact = _oracle(cfg, node, o, d)
    cfg.margin = cfg.exact["margin"]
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
    out = {}
    for c in ci.configs:
        t0 = time.perf_counter()
        if c.data["kind"] == "scale":
            res = {}
            for k, (sc, o, d) in c.data["scenes"].items():
                with np.errstate(all="ignore"):
                    res[k] = dict(api.intersect(sc, o, d, precision=ci.precision))
            out[c.label] = {"scales": res, "_s": time.perf_counter() - t0}
        else:
            with np.errstate(all="ignore"):
                r = dict(api.intersect(c.scene, c.origins, c.directions, precision=ci.precision))
            r["_s"] = time.perf_counter() - t0
            out[c.label] = r
    return out


def _check_s09(ci, tr):
    out = []
    for c in ci.configs:
        r = tr[c.label]
        kind = c.data["kind"]
        if kind == "scale":
            base = r["scales"][0]
            diff = 0
            nonf = 0
            for k, rk in r["scales"].items():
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
        cfg = Config(f"D={D:g}", sc, o, d, band=1e-3 * r)
        cfg.exact = _oracle(cfg, node, o, d)
        cfg.margin = cfg.exact["margin"]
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
        cfg = Config(f"grazing x1e{k:+d}", sc, o, d, band=1e-6 * r)
        cfg.exact = _oracle(cfg, node, o, d)
        cfg.margin = cfg.exact["margin"]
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


_LIGHT_DIR = _unit([1.0, 2.0, 1.5])


def _pixels(scene, res):
    v = np.clip(np.asarray(res["N"], float) @ _LIGHT_DIR, 0.0, 1.0)
    ids = np.asarray(res["id"]) if "id" in res else np.where(res["hit"], 0, -1)
    return np.where(np.asarray(res["hit"], bool), (0.25 + 0.75 * v) * (1 + np.maximum(ids, 0)) / (
        1 + len(scene.objects)), 0.0)


def _camera_rays(scene):
    cam = scene.camera
    nc, nr = cam.resolution
    rr, cc = np.meshgrid(np.arange(nr) + 0.5, np.arange(nc) + 0.5, indexing="ij")
    d = cam.directions(cc.ravel(), rr.ravel())
    return np.broadcast_to(np.asarray(cam.eye, float), d.shape).copy(), d


def _trace_s11(ci, api):
    out = {}
    for c in ci.configs:
        t0 = time.perf_counter()
        if "images" in c.data:
            pix = {}
            for k, sc in c.data["images"].items():
                o, d = _camera_rays(sc)
                with np.errstate(all="ignore"):
                    res = api.intersect(sc, o, d, precision=ci.precision)
                pix[k] = {"pixels": _pixels(sc, res), "nonfinite": _nonfinite_hits(res)}
            out[c.label] = {"images": pix, "_s": time.perf_counter() - t0}
        else:
            out[c.label] = _run_intersect(api, c, ci.precision)
    return out


def _check_s11(ci, tr):
    r = _TOR["minor_radius"]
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
        cfg = Config(label, sc, o, d, band=1e-9 if precision == "float64" else 1e-5)
        cfg.exact = _oracle(cfg, node, o, d)
        cfg.margin = cfg.exact["margin"]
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
    cfg = Config("generator-parallel (A = 0)", sc, o, d, band=1e-9 if precision == "float64" else 1e-4)
    cfg.exact = _oracle(cfg, node, o, d)
    cfg.margin = cfg.exact["margin"]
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
        # apex contacts may be reported as zero-length pairs (consistent); slivers inside the band may differ
        bad, zero, differ = _tlist_problems(r["tlists"], c.exact["intervals"], eps, tol=c.band * sc + 1e3 * eps * sc,
                                            short=c.band * sc + 1e3 * eps * sc)
        res.update(nan_t_or_n=n_nan, malformed_tlists=int(bad.sum()), zero_length_pieces_info=int(zero.sum()),
                   tlists_differ_from_oracle=int(differ.sum()))
        res["wrong"] = int(res["wrong"] + bad.sum() + differ.sum())
        res["passed"] = res["wrong"] == 0 and res["nonfinite"] == 0 and n_nan == 0
        out.append(res)
    return _result(CASES["S13"], ci, out, error_label="-")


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
        cfg = Config(f"s={s:.0e}", sc, o, d, band=8 * EPS[precision] / s)
        cfg.exact = _oracle(cfg, node, o, d)
        cfg.margin = cfg.exact["margin"]
        configs.append(cfg)
    return CaseInput("S14", precision, n, configs)


def _trace_s14(ci, api):
    out = {}
    for c in ci.configs:
        t0 = time.perf_counter()
        try:
            with np.errstate(all="ignore"):
                r = dict(api.intersect(c.scene, c.origins, c.directions, precision=ci.precision))
            r["error"] = ""
        except Exception as e:
            r = {"error": f"{type(e).__name__}: {e}", "raised": e}
        r["_s"] = time.perf_counter() - t0
        out[c.label] = r
    return out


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
        res = _hit_config(c, r, t_tol=1e-12, t_mask=mask)
        both = mask & np.asarray(r["hit"], bool) & c.exact["hit"]
        ang = _angle(np.asarray(r["N"], float)[both], c.exact["N"][both]) if both.any() else np.zeros(0)
        res["normal_error_rad"] = _max(ang)
        res["passed"] = res["passed"] and res["normal_error_rad"] <= 1e-6
        out.append(res)
    return _result(CASES["S14"], ci, out, error_label="rel t error (margin > 1e-2)")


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
    out = {}
    for c in ci.configs:
        t0 = time.perf_counter()
        with np.errstate(all="ignore"):
            dirs, tir = api.refract(c.directions, c.data["n"], c.data["eta"], precision=ci.precision)
        out[c.label] = {"dir": dirs, "tir": tir, "_s": time.perf_counter() - t0}
    return out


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
    mk = lambda sh, m: _node(sh, m)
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
    out = {}
    for c in ci.configs:
        t0 = time.perf_counter()
        if c.data["kind"] == "identities":
            res = {k: dict(api.intersect(sc, c.origins, c.directions, precision=ci.precision))
                   for k, sc in c.data["scenes"].items()}
            out[c.label] = {"scenes": res, "_s": time.perf_counter() - t0}
        else:
            out[c.label] = _run_intersect(api, c, ci.precision)
    return out


def _same(a, b):
    ha, hb = np.asarray(a["hit"], bool), np.asarray(b["hit"], bool)
    ta, tb = np.asarray(a["t"], float), np.asarray(b["t"], float)
    return int(np.count_nonzero((ha != hb) | (ha & hb & (ta != tb))))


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
    out = {}
    for c in ci.configs:
        t0 = time.perf_counter()
        on = dict(api.intersect(c.scene, c.origins, c.directions, precision=ci.precision, extents=True))
        off = dict(api.intersect(c.scene, c.origins, c.directions, precision=ci.precision, extents=False))
        out[c.label] = {"on": on, "off": off, "_s": time.perf_counter() - t0}
    return out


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


# ---------------------------------------------------------------------------
# the catalogue
# ---------------------------------------------------------------------------


def _case(id, title, criterion, gen, trace, check, **kw):
    return Case(id=id, title=title, criterion=criterion, generate=gen, trace=trace, check=check,
                seed=1000 + int(id[1:]), **kw)


CASES: dict = {c.id: c for c in [
    _case("S01", "Unit sphere at distance D = 1e2..1e7",
          "Hit/miss equals the oracle for every ray with margin > 8 eps max(1, D/r); relative t error <= 1e-13 "
          "(f64) / 1e-5 (f32) for margin > 1e-2.", _gen_s01, _trace_intersect, _check_s01,
          n_full=10_000, n_fast=300),
    _case("S02", "Secondary rays spawned on a sphere",
          "0 spurious self-hits; exit-root relative error <= 1e-9 (f64) for chords > 1e-3 r.",
          _gen_s02, _trace_s02, _check_s02, n_full=10_000, n_fast=500),
    _case("S03", "Lit tilted plane translated by 0/1e3/1e6/1e8",
          "Acne fraction exactly 0 at every offset and precision, and feeler origin <= 512 ulp(max abs p) from "
          "the plane.", _gen_s03, _trace_s03, _check_s03, n_full=100_000, n_fast=900),
    _case("S04", "Shadow-feeler bookkeeping",
          "No NaN; lit fraction 1 when the light is >= 1e3 ulp above the plane; an occluder 1e-6 dist from the "
          "light still casts a shadow (f64).", _gen_s04, _trace_s04, _check_s04, n_full=10_000, n_fast=400),
    _case("S05", "Slab test with d_i = +-0 and the origin on a slab plane",
          "Equals the exact closed-box predicate for all 36 combinations; no NaN reaches t_min/t_max.",
          _gen_s05, _trace_s05, _check_s05, n_full=10_000, n_fast=500),
    _case("S06", "Zero-thickness bounding boxes",
          "100 % of crossing rays accepted.", _gen_s06, _trace_intersect, _check_s06, n_full=10_000, n_fast=400),
    _case("S07", "Rays at box edges and corners from 1e3 away",
          "0 false misses in f32 and f64 (bounding-box slab and cube primitive); extra false hits allowed.",
          _gen_s07, _trace_s05, _check_s07, n_full=20_000, n_fast=1000),
    _case("S08", "Closed jittered triangle mesh, rays at shared edges and vertices",
          "0 leaks; multi-hits at equal t merged (t-lists match the oracle's, no zero-length pieces).",
          _gen_s08, _trace_tl, _check_s08, n_full=20_000, n_fast=400),
    _case("S09", "Degenerate triangles",
          "No non-finite output; degenerate triangles (and rays in a triangle's plane) never hit; hit set "
          "unchanged by uniform scaling.", _gen_s09, _trace_s09, _check_s09, n_full=10_000, n_fast=400),
    _case("S10", "Torus R = 1, r = 0.25 from D = 4..1.25e4",
          "0 false misses for exact chords > 1e-3 r up to D = 1e4 (R + r) (and no false hits with a gap > 1e-3 r); "
          "relative t error <= 1e-9; no NaN.", _gen_s10, _trace_intersect, _check_s10,
          precisions=("float64",), n_full=1500, n_fast=150),
    _case("S11", "Torus grazing and inner-silhouette rays; scales 10^k",
          "Images at scales 10^k (k = -4..4) agree on >= 99.9 % of pixels within 1/255; hit/miss matches the "
          "oracle except for chords < 1e-6 r.", _gen_s11, _trace_s11, _check_s11,
          precisions=("float64",), n_full=2000, n_fast=150),
    _case("S12", "Tapered cylinder s = 1: axis-parallel rays and a 1e-12 tilt",
          "No NaN; caps still found; a 1e-12 tilt gives results continuous with tilt 0.",
          _gen_s12, _trace_intersect, _check_s12, n_full=10_000, n_fast=400),
    _case("S13", "Cone s = 0: generator-parallel and apex rays",
          "No NaN in t or n; apex rays give consistent entry/exit pairs.", _gen_s13, _trace_tl, _check_s13,
          n_full=10_000, n_fast=400),
    _case("S14", "Near-singular transform R1 diag(1, 1, s) R2",
          "f64: relative t error <= 1e-12 for s >= 1e-12 (margin > 1e-2); normal error <= 1e-6 rad. f32 with "
          "s = 1e-20: a clear error instead of NaN.", _gen_s14, _trace_s14, _check_s14,
          n_full=10_000, n_fast=300),
    _case("S15", "Scene translated by 1e6..1e8",
          "f64 renders at offsets 0/1e6/1e8 agree on >= 99.9 % of pixels within 1/255; f32 (camera-relative): "
          "no misclassification beyond 1e-3 of the silhouette.", _gen_s15, _trace_intersect, _check_s15,
          n_full=40_000, n_fast=400),
    _case("S17", "Refraction near the critical angle",
          "No NaN; |t| = 1 +- 4 eps; TIR agrees with the oracle except where |k| < 8 eps.",
          _gen_s17, _trace_s17, _check_s17, n_full=20_000, n_fast=500),
    _case("S18", "CSG coincident faces; A-A, AuA, AnA; operand order",
          "0 speckle rays; A-A empty, AuA = A and AnA = A exactly; union and intersection independent of "
          "operand order.", _gen_s18, _trace_s18, _check_s18, n_full=10_000, n_fast=300),
    _case("S19", "CSG over meshes and quadrics: parity",
          "Even parity and well-formed t-lists for every ray and closed object; no hit without a defined normal.",
          _gen_s19, _trace_tl, _check_s19, n_full=100_000, n_fast=300),
    _case("S20", "Bounding extents of transformed quadrics and the torus",
          "Results with and without bbox culling identical (hit, id, t) including grazing rays, at offsets up to "
          "1e8 (f64).", _gen_s20, _trace_s20, _check_s20, precisions=("float64",), n_full=100_000, n_fast=600),
]}


def run_case(case_id: str, *, precision: str = "float64", fast: bool = False, api: TracerAPI | None = None,
             seed: int | None = None, n: int | None = None) -> CaseResult:
    """Generate, trace and check one case.

    Parameters
    ----------
    case_id : str
        ``"S01"`` .. ``"S20"``.
    precision : {'float64', 'float32'}, keyword-only
    fast : bool, keyword-only
        A few hundred rays per configuration (CI).
    api : TracerAPI, optional
        The tracer adapter (default: our tracer).
    seed : int, optional
        Overrides the case's fixed seed.
    n : int, optional
        Overrides the ray count per configuration.

    Returns
    -------
    CaseResult
        ``passed`` None (with ``skipped``) when the precision is not one the
        catalogue gates for this case, or the tracer lacks a feature; False
        with ``message`` when the tracer raised.
    """
    case = CASES[case_id]
    if precision not in EPS:
        raise ValueError(f"precision must be float64 or float32, not {precision!r}")
    if precision not in case.precisions:
        return CaseResult(case.id, case.title, precision, case.criterion, None,
                          skipped=f"the catalogue has no {precision} criterion for {case.id}")
    api = api or TracerAPI()
    rng = np.random.default_rng(case.seed if seed is None else seed)
    count = n or (case.n_fast if fast else case.n_full)
    ci = case.generate(rng, n=count, precision=precision)
    try:
        tr = case.trace(ci, api)
    except NotAvailable as e:
        return CaseResult(case.id, case.title, precision, case.criterion, None, oracle_s=ci.oracle_s,
                          skipped=str(e))
    except Exception as e:
        return CaseResult(case.id, case.title, precision, case.criterion, False, oracle_s=ci.oracle_s,
                          message=f"tracer raised {type(e).__name__}: {e}",
                          configs=[{"traceback": traceback.format_exc(limit=4)}])
    return case.check(ci, tr)


def run_cases(ids=None, *, precisions=("float64",), fast: bool = False, api: TracerAPI | None = None) -> list:
    """Run several cases at several precisions: list of :class:`CaseResult`."""
    ids = list(CASES) if ids is None else list(ids)
    out = []
    for cid in ids:
        if cid not in CASES:
            raise ValueError(f"unknown case {cid!r}; known: {', '.join(CASES)}")
        for p in precisions:
            out.append(run_case(cid, precision=p, fast=fast, api=api))
    return out
