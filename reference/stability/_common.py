"""Shared records and helpers of the stability cases: the data classes, scene builders, and the
generic generate/trace/check pieces (oracle configurations, timed per-configuration traces, hit/miss
and t checks, t-list comparisons).

Conventions: ``eps`` is the unit round-off of the precision (2^-53, 2^-24). A *band* is the margin
below which the tracer may disagree with the oracle. Tracer outputs follow tracer.engine: ``t`` inf
on a miss, ``N`` unit normals.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import exact as X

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


def _incidence_condition(directions, normals):
    """Condition number of a crossing's t: ``1 / |cos|`` of the ray with the surface normal, at least 1.

    directions, normals : (n, 3). A perturbation of the surface by ``delta`` along
    its normal moves the crossing by ``delta / |cos|`` along the ray, so near a
    graze no t can be more accurate than ``eps |p| / |cos|``. inf where the cosine
    is 0 or the normal undefined (an apex).
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        c = np.abs(np.sum(_unit(directions) * _unit(normals), axis=-1))
        k = np.where(np.isfinite(c) & (c > 0), 1.0 / c, np.inf)
    return np.maximum(k, 1.0)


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


def _hit_config(cfg: Config, tr: dict, *, t_tol: float, t_mask=None, band=None, extra=None, cond=None) -> dict:
    """Generic hit/miss + t check of one configuration.

    ``cond`` (n,) >= 1, optional: the condition number of each ray's t (see
    :func:`_incidence_condition`); the relative t error of a ray is then judged
    against ``t_tol * cond`` and ``worst_error`` reports ``max(error / cond)``.
    """
    ex = cfg.exact
    band = cfg.band if band is None else band
    hit_t = np.asarray(tr["hit"], bool)
    hit_x = np.asarray(ex["hit"], bool)
    margin = np.asarray(cfg.margin, float)
    wrong = (hit_t != hit_x) & (np.abs(margin) > band)
    both = hit_t & hit_x
    mask = both if t_mask is None else both & t_mask
    raw = _rel_err(tr["t"], ex["t"])[mask]
    err = raw if cond is None else raw / np.asarray(cond, float)[mask]
    worst = _max(err)
    nonfinite = _nonfinite_hits(tr)
    out = {"label": cfg.label, "n": int(len(hit_x)), "band": band, "wrong": int(wrong.sum()),
           "worst_wrong_margin": _max(np.abs(margin[wrong])), "worst_error": worst, "t_tol": t_tol,
           "nonfinite": nonfinite, "tracer_s": float(tr.get("_s", 0.0)),
           "hits_oracle": int(hit_x.sum()), "hits_tracer": int(hit_t.sum())}
    if cond is not None:
        k = np.asarray(cond, float)[mask]
        out.update(worst_raw_error=_max(raw), worst_condition=_max(k),
                   rays_over_t_tol_unscaled=int(np.count_nonzero(raw > t_tol)))
    out["passed"] = out["wrong"] == 0 and worst <= t_tol and nonfinite == 0
    if extra:
        out.update(extra)
    return out


def _run_intersect(api, cfg: Config, precision, **kw):
    return api.intersect(cfg.scene, cfg.origins, cfg.directions, precision=precision, **kw)


def _trace_intersect(ci: CaseInput, api) -> dict:
    return _per_config(ci, lambda c: _run_intersect(api, c, ci.precision))


def _oracle_config(label, scene, node, o, d, *, band=0.0, data=None) -> Config:
    """A configuration whose exact answers and margin come from the oracle on ``node``."""
    cfg = Config(label, scene, o, d, band=band, data=dict(data or {}))
    cfg.exact = _oracle(cfg, node, o, d)
    cfg.margin = cfg.exact["margin"]
    return cfg


def _per_config(ci: CaseInput, fn) -> dict:
    """The trace shape every case shares: ``fn(config)`` for each configuration, timed.

    Returns ``{label: dict(fn(config), _s=seconds)}``.
    """
    out = {}
    for c in ci.configs:
        t0 = time.perf_counter()
        res = dict(fn(c))
        res["_s"] = time.perf_counter() - t0
        out[c.label] = res
    return out


def _case(id, title, criterion, gen, trace, check, **kw):
    return Case(id=id, title=title, criterion=criterion, generate=gen, trace=trace, check=check,
                seed=1000 + int(id[1:]), **kw)


# ---------------------------------------------------------------------------
# camera rays and pixels (S03, S04, S11, S15)
# ---------------------------------------------------------------------------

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


# ---------------------------------------------------------------------------
# t-lists (S08, S13, S19)
# ---------------------------------------------------------------------------


def _trace_tl(ci, api):
    def one(c):
        res = dict(_run_intersect(api, c, ci.precision))
        res["tlists"] = api.tlists(c.scene, c.origins, c.directions, object_index=0, precision=ci.precision)
        return res

    return _per_config(ci, one)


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


def _same(a, b):
    ha, hb = np.asarray(a["hit"], bool), np.asarray(b["hit"], bool)
    ta, tb = np.asarray(a["t"], float), np.asarray(b["t"], float)
    return int(np.count_nonzero((ha != hb) | (ha & hb & (ta != tb))))
