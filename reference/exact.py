"""The exact oracle: ray/primitive answers in 50-digit arithmetic.

The oracle is fed the *exact binary values* of the float inputs
(``mpmath.mpf(float(x))`` and ``fractions.Fraction(float(x))`` are exact), so
that a comparison against it measures the tracer's algorithm and not the
rounding of the scene description (catalogue section 1).

* Linear primitives (cube, plane, mesh) and linear predicates (slabs, triangle
  edge signs) are decided with exact rationals (:class:`fractions.Fraction`);
  their answers are exact.
* Curved primitives (sphere, tapered cylinder, torus) use a private mpmath
  context at 50 significant digits (:data:`DPS`). The inverse transform is
  computed exactly (rationals, adjugate over determinant) from the float matrix
  entries and only then rounded to 50 digits; it is never taken from numpy.
* Torus roots are isolated by recursive derivative splitting (quartic -> cubic
  -> quadratic, each monotone piece solved by safeguarded Newton), after moving
  the origin to the ray's closest approach to the centre and normalising the
  direction. A real root is counted only where the quartic changes sign, so a
  double root is a touch, not a hit.

Conventions (shared by every function here)
--------------------------------------------
* Rays are ``o + t d`` in world space, ``d`` not normalised; a primitive with
  transform M is met where ``M^-1 o + t M^-1 d`` meets the object-space
  primitive (same t). Object-space definitions: sphere ``|p| = 1``; cube
  ``|x|, |y|, |z| <= 1``; tapered cylinder ``x^2 + y^2 = (1 + (s-1) z)^2`` for
  ``0 <= z <= 1`` with base disc at z = 0 (radius 1) and cap disc at z = 1
  (radius s) unless open; torus about the y axis
  ``(sqrt(x^2 + z^2) - R)^2 + y^2 = r^2``; plane ``y = 0``, inside ``y < 0``;
  mesh: triangles (world normal from the winding, ``(b - a) x (c - a)``).
* Solids are regularised (closure of the interior): a ray that only touches a
  solid (tangent, a double root, a line through a box corner) does not hit it,
  and zero-length intervals never appear. ``margin`` is then 0 or tiny.
* Along a line, a solid is a sorted list of disjoint entry/exit intervals
  (``intervals``); its surface crossings are their finite endpoints. Open
  surfaces (an open tapered cylinder, a mesh that is not closed) have no
  intervals, only crossings.
* A hit is the nearest crossing with ``t > t_min`` (strict).
* Outputs on misses: ``t = inf``, ``P`` and ``N`` are NaN.
* Ties at a box edge (two faces give the same entry t) take the first axis in
  x, y, z order; a cylinder rim takes the disc; the cone apex (s = 0, where the
  side gradient vanishes) takes the axis normal (0, 0, 1).

The oracle is deliberately slow and simple: one Python loop over rays. See
:func:`benchmark` for rays per second. The arithmetic, the transforms and the
primitives live in :mod:`raycheck.reference.exact_prims` (meshes in
``exact_mesh``); CSG, the scene build and the public functions here.
"""

from __future__ import annotations

import math
import time
from fractions import Fraction

import numpy as np

from .exact_mesh import _dot, _Mesh
from .exact_prims import (  # re-exported: DPS, mp, exact_inverse
    _INF,
    _MPF,
    DPS,
    _Cube,
    _f2f,
    _Line,
    _Plane,
    _Prim,
    _Sphere,
    _src_normal,
    _TaperedCylinder,
    _to_mp,
    _Torus,
    _true_runs,
    exact_inverse,
    mp,
)

__all__ = [
    "DPS",
    "mp",
    "exact_hits",
    "exact_csg",
    "exact_scene_hits",
    "exact_shadow",
    "exact_refraction",
    "exact_slab",
    "exact_inverse",
    "benchmark",
]

# ---------------------------------------------------------------------------
# CSG
# ---------------------------------------------------------------------------

_OPS = {
    "union": lambda s: any(s),
    "intersection": lambda s: all(s),
    "difference": lambda s: s[0] and not any(s[1:]),
}


class _Csg:
    kind = "csg"
    solid = True

    def __init__(self, op, children):
        if op not in _OPS:
            raise ValueError(f"unknown CSG operation {op!r}")
        if not children:
            raise ValueError("a CSG node needs operands")
        for c in children:
            if not c.solid:
                raise ValueError(f"a CSG operand must be a closed solid, not an open {c.kind}")
        self.op = op
        self.children = children

    def leaves(self):
        return [leaf for c in self.children for leaf in c.leaves()]

    def line(self, o, d, t_min):
        lines = [c.line(o, d, t_min) for c in self.children]
        L = _Line(self)
        L.pieces = _combine(self.op, [l.pieces for l in lines])
        L.margin = min(abs(l.margin) for l in lines)
        return L


def _combine(op, lists):
    """Regularised Boolean combination of interval lists (closure of the interior)."""
    fn = _OPS[op]
    ends = []  # per operand: {value: (src_in, src_out)}
    values = set()
    conv = []
    for pieces in lists:
        cp = []
        e = {}
        for lo, hi, s_lo, s_hi in pieces:
            lo, hi = _to_mp(lo), _to_mp(hi)
            cp.append((lo, hi))
            if s_lo is not None:
                e.setdefault(lo, [None, None])[0] = s_lo
                values.add(lo)
            if s_hi is not None:
                e.setdefault(hi, [None, None])[1] = s_hi
                values.add(hi)
        conv.append(cp)
        ends.append(e)
    B = [mp.ninf] + sorted(values) + [mp.inf]
    states = []
    for j in range(len(B) - 1):
        a, b = B[j], B[j + 1]
        states.append([any(lo <= a and b <= hi for lo, hi in cp) for cp in conv])
    res = [fn(s) for s in states]
    flip_k = [op == "difference" and k > 0 for k in range(len(lists))]

    def source(j):
        # the operand whose change at B[j] alone changes the result
        x = B[j]
        left, right = states[j - 1], states[j]
        fallback = None
        for k in range(len(lists)):
            if x not in ends[k]:
                continue
            s_in, s_out = ends[k][x]
            if left[k] != right[k]:
                src = s_in if right[k] else s_out
                if src is None:
                    continue
                cand = (src[0], src[1], src[2] ^ flip_k[k])
                s = list(left)
                s[k] = right[k]
                if fn(s) != fn(left):
                    return cand
                if fallback is None:
                    fallback = cand
            elif fallback is None:
                src = s_in or s_out
                if src is not None:
                    fallback = (src[0], src[1], src[2] ^ flip_k[k])
        return fallback

    pieces = []
    for j, e in _true_runs(res):
        s_lo = source(j) if j > 0 else None
        s_hi = source(e) if e < len(B) - 1 else None
        pieces.append((B[j] if j > 0 else -_INF, B[e] if e < len(B) - 1 else _INF, s_lo, s_hi))
    return pieces


# ---------------------------------------------------------------------------
# building from nodes or specs
# ---------------------------------------------------------------------------

_KINDS = {"sphere": _Sphere, "cube": _Cube, "plane": _Plane, "tapered_cylinder": _TaperedCylinder,
          "torus": _Torus, "mesh": _Mesh}


def _get(node, key, default=None):
    if isinstance(node, dict):
        return node.get(key, default)
    return getattr(node, key, default)


def _build(node, counter=None):
    """Internal oracle object of a tracer.scene.Node or a spec dict.

    A spec dict is ``{'shape', 'world_from_object' (4x4, default identity),
    'params' (dict), 'children' (list of specs, CSG only)}``; like Node, each
    child's world_from_object is already composed with its parents'.
    """
    if counter is None:
        counter = [0]
    shape = _get(node, "shape")
    if shape in _OPS:
        return _Csg(shape, [_build(c, counter) for c in (_get(node, "children") or [])])
    if shape not in _KINDS:
        raise ValueError(f"unknown shape {shape!r}")
    m = _get(node, "world_from_object")
    m = np.eye(4) if m is None else m
    params = _get(node, "params") or {}
    leaf = _get(node, "leaf_index", -1)
    if leaf is None or leaf < 0:
        leaf = counter[0]
    counter[0] += 1
    return _KINDS[shape](shape, m, params, leaf)


_CACHE: dict = {}


def _prepare(node):
    """Build the oracle object (cached by identity for Node objects, not for dicts)."""
    if isinstance(node, (_Prim, _Csg)):
        return node
    if isinstance(node, dict):
        return _build(node)
    key = id(node)
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is node:
        return hit[1]
    obj = _build(node)
    if len(_CACHE) > 256:
        _CACHE.clear()
    _CACHE[key] = (node, obj)
    return obj


def _rays(origins, directions):
    O = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
    D = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    if O.shape != D.shape:
        if len(O) == 1:
            O = np.broadcast_to(O, D.shape)
        else:
            raise ValueError(f"origins {O.shape} and directions {D.shape} differ in shape")
    if not (np.all(np.isfinite(O)) and np.all(np.isfinite(D))):
        raise ValueError("the oracle needs finite ray origins and directions")
    return O, D


def _t_min_array(t_min, n):
    return np.broadcast_to(np.asarray(t_min, dtype=np.float64), (n,))


# ---------------------------------------------------------------------------
# public API
# ---------------------------------------------------------------------------


def _first(crossings, tmin):
    best = None
    for t, src in crossings:
        if t > tmin and (best is None or t < best[0]):
            best = (t, src)
    return best


def _pack(roots, O, D, tmins, *, with_tlists=True, exact=False):
    n = len(O)
    t = np.full(n, np.inf)
    hit = np.zeros(n, bool)
    P = np.full((n, 3), np.nan)
    N = np.full((n, 3), np.nan)
    margin = np.zeros(n)
    t_margin = np.full(n, np.inf)
    leaf = np.full(n, -1, np.int64)
    obj = np.full(n, -1, np.int64)
    intervals, crossings = [], []
    t_exact = [None] * n if exact else None
    for i in range(n):
        o = (float(O[i, 0]), float(O[i, 1]), float(O[i, 2]))
        d = (float(D[i, 0]), float(D[i, 1]), float(D[i, 2]))
        tmin = float(tmins[i])
        best = None
        dn = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        tm = _INF
        for k, root in enumerate(roots):
            L = root.line(o, d, tmin)
            cr = L.crossings()
            f = _first(cr, tmin)
            if f is not None and (best is None or f[0] < best[0]):
                best = (f[0], f[1], k)
            for tc, _ in cr:
                tm = min(tm, abs(_f2f(_to_mp(tc) - tmin)) * dn)
            if k == 0 or abs(L.margin) < abs(margin[i]):
                margin[i] = L.margin
            if with_tlists:
                if L.pieces is None:
                    intervals.append(np.zeros((0, 2)))
                else:
                    intervals.append(np.array([[_f2f(a), _f2f(b)] for a, b, _, _ in L.pieces],
                                              dtype=float).reshape(-1, 2))
                crossings.append(np.array([_f2f(tc) for tc, _ in cr], dtype=float))
        t_margin[i] = tm
        if best is None:
            continue
        tb, src, k = best
        if exact:
            t_exact[i] = tb
        hit[i] = True
        obj[i] = k
        t[i] = _f2f(tb)
        leaf[i] = src[0].prim.leaf
        if isinstance(tb, Fraction):
            P[i] = [float(Fraction(o[j]) + tb * Fraction(d[j])) for j in range(3)]
        else:
            tt = _to_mp(tb)
            P[i] = [_f2f(_MPF(o[j]) + tt * _MPF(d[j])) for j in range(3)]
        N[i] = [_f2f(x) for x in _src_normal(src, tb)]
    out = {"t": t, "hit": hit, "P": P, "N": N, "margin": margin, "t_margin": t_margin, "leaf": leaf}
    if len(roots) > 1:
        out["id"] = obj
    if with_tlists:
        out["intervals"] = intervals
        out["crossings"] = crossings
    if exact:
        out["t_exact"] = t_exact
    return out


def exact_hits(node_or_spec, origins, directions, *, t_min=0.0, exact=False) -> dict:
    """Exact nearest hits of world rays with one object (primitive or CSG).

    Parameters
    ----------
    node_or_spec : tracer.scene.Node or dict
        A primitive or CSG node; a dict ``{'shape': 'sphere',
        'world_from_object': (4, 4), 'params': {...}, 'children': [...]}`` works
        the same (children's matrices are world_from_object, as in Node).
    origins, directions : (n, 3) array_like of float
        World rays ``o + t d`` (d not normalised). float32 input is taken at its
        exact value.
    t_min : float or (n,) array_like, keyword-only
        Only crossings with ``t > t_min`` count (strict).
    exact : bool, keyword-only
        Also return ``t_exact``: the unrounded t of each hit (Fraction or a
        50-digit mpf of :data:`mp`), None on a miss.

    Returns
    -------
    dict
        ``t`` (n,) float64: nearest crossing after t_min, rounded to nearest
        from 50 digits (exact rationals for cube, plane and mesh); inf on a miss.
        ``hit`` (n,) bool.
        ``P`` (n, 3) float64: world hit point ``o + t d`` from the exact t; NaN on a miss.
        ``N`` (n, 3) float64: outward unit world normal (``M^-T`` of the object
        gradient; flipped on surfaces a CSG difference subtracts); NaN on a miss.
        ``margin`` (n,) float64: signed distance from the degenerate
        configuration, positive where the *line* meets the solid: sphere
        ``1 - p^2/r^2`` in object space (p: distance of the line from the
        centre); cube and tapered cylinder: the object-space chord (cube) or
        ``-q_min / radius^2`` of the side quadratic over the slab 0 <= z <= 1
        (1 - rho^2 for s = 1); torus: the object-space chord of the first
        interval the ray reaches (minus the line-to-tube gap on a miss); plane:
        sine of the angle between ray and plane (>= 0); mesh: the smallest
        barycentric coordinate of the crossings (largest negative one on a
        miss); CSG: the smallest ``abs(margin)`` over the operands.
        ``t_margin`` (n,) float64: world distance from ``o + t_min d`` to the
        nearest crossing on either side (inf when none).
        ``leaf`` (n,) int64: leaf index (Node.leaf_index, else depth-first
        order) of the surface hit, -1 on a miss.
        ``intervals`` list of n (k, 2) float64 arrays: entry/exit t of the solid
        along the whole line (ends may be +-inf); (0, 2) for open surfaces.
        ``crossings`` list of n (m,) float64 arrays: all surface crossings.

    Raises
    ------
    ValueError
        Singular or non-affine transform, zero direction, unknown shape, or a
        CSG operand that is not a closed solid.
    """
    O, D = _rays(origins, directions)
    root = _prepare(node_or_spec)
    return _pack([root], O, D, _t_min_array(t_min, len(O)), exact=exact)


def exact_csg(node, origins, directions, *, t_min=0.0, exact=False) -> dict:
    """Exact combined t-lists and first hits of a CSG tree.

    Regularised set operations (closure of the interior) on the operands'
    exact intervals: coincident faces give no slivers, touching pieces merge,
    ``A - A`` is empty. Same parameters and results as :func:`exact_hits`;
    ``leaf`` says which primitive the first hit lies on, and ``N`` is flipped
    on subtracted surfaces.
    """
    return exact_hits(node, origins, directions, t_min=t_min, exact=exact)


def exact_scene_hits(nodes, origins, directions, *, t_min=0.0) -> dict:
    """Exact nearest hits against several top-level objects.

    Parameters
    ----------
    nodes : list of Node or dict, or a tracer.scene.Scene
    origins, directions : (n, 3) array_like of float
    t_min : float or (n,) array_like, keyword-only

    Returns
    -------
    dict
        As :func:`exact_hits` plus ``id`` (n,) int64, the index of the nearest
        object (-1 on a miss); ``margin`` is the operand margin of smallest
        magnitude; ``intervals`` and ``crossings`` are left out.
    """
    objs = getattr(nodes, "objects", nodes)
    O, D = _rays(origins, directions)
    roots = [_prepare(n) for n in objs]
    out = _pack(roots, O, D, _t_min_array(t_min, len(O)), with_tlists=False)
    if "id" not in out:
        out["id"] = np.where(out["hit"], 0, -1).astype(np.int64)
    return out


def exact_shadow(points, light, occluder_nodes, *, t_lo=0.0, t_hi=1.0) -> np.ndarray:
    """Exact shadow-feeler verdicts.

    The feeler from ``p`` to the light is ``p + t (L - p)`` with the direction
    ``L - p`` taken exactly (not rounded); it is blocked when some occluder's
    surface crossing lies in the open interval ``(t_lo, t_hi)``. Touching a
    solid (tangent) does not block.

    Parameters
    ----------
    points : (n, 3) array_like of float
    light : (3,) array_like of float
    occluder_nodes : list of Node or dict
    t_lo, t_hi : float, keyword-only
        The open t interval (default (0, 1)).

    Returns
    -------
    (n,) bool
        True where occluded. A zero-length feeler (p = L) is never occluded.
    """
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    Lf = [Fraction(float(x)) for x in np.asarray(light, dtype=np.float64).reshape(3)]
    roots = [_prepare(n) for n in occluder_nodes]
    out = np.zeros(len(P), bool)
    for i in range(len(P)):
        o = (float(P[i, 0]), float(P[i, 1]), float(P[i, 2]))
        d = tuple(Lf[j] - Fraction(o[j]) for j in range(3))
        if not any(d):
            continue
        for root in roots:
            L = root.line(o, d, t_lo)
            if any(t_lo < tc < t_hi for tc, _ in L.crossings()):
                out[i] = True
                break
    return out


def exact_slab(origins, directions, lo, hi, *, t_min=0.0) -> dict:
    """The exact closed-box predicate of the slab test.

    Parameters
    ----------
    origins, directions : (n, 3) array_like of float
    lo, hi : (3,) array_like of float
        The box ``[lo, hi]`` (closed; ``lo == hi`` on an axis is a flat box).
    t_min : float, keyword-only

    Returns
    -------
    dict
        ``hit_line`` (n,) bool: the line meets the closed box (touching
        counts); ``hit`` (n,) bool: also ``t_far >= t_min``; ``t_near``,
        ``t_far`` (n,) float64 (+-inf where unbounded; ``t_near > t_far`` on a
        miss). A zero direction component constrains nothing when
        ``lo_i <= o_i <= hi_i`` and empties the slab otherwise (no 0 * inf).
    """
    O, D = _rays(origins, directions)
    lo = [Fraction(float(x)) for x in np.asarray(lo, float).reshape(3)]
    hi = [Fraction(float(x)) for x in np.asarray(hi, float).reshape(3)]
    n = len(O)
    hit = np.zeros(n, bool)
    hit_line = np.zeros(n, bool)
    tn_out = np.full(n, -np.inf)
    tf_out = np.full(n, np.inf)
    tmin = Fraction(float(t_min))
    for i in range(n):
        tn, tf = -_INF, _INF
        empty = False
        for k in range(3):
            o, d = Fraction(float(O[i, k])), Fraction(float(D[i, k]))
            if d == 0:
                if not (lo[k] <= o <= hi[k]):
                    empty = True
                continue
            a, b = (lo[k] - o) / d, (hi[k] - o) / d
            if a > b:
                a, b = b, a
            tn, tf = max(tn, a), min(tf, b)
        if empty:
            tn_out[i], tf_out[i] = np.inf, -np.inf
            continue
        tn_out[i], tf_out[i] = _f2f(tn), _f2f(tf)
        hit_line[i] = tn <= tf
        hit[i] = hit_line[i] and tf >= tmin
    return {"hit": hit, "hit_line": hit_line, "t_near": tn_out, "t_far": tf_out}


def exact_refraction(d, n, eta):
    """Exact refraction directions (Snell's law) at 50 digits.

    Parameters
    ----------
    d : (n, 3) array_like of float
        Incident directions (any length, not zero).
    n : (n, 3) array_like of float
        Surface normals (any length, either side: the oracle uses the side
        facing the incident ray).
    eta : float or (n,) array_like
        Ratio of refractive indices ``n_incident / n_transmitted``.

    Returns
    -------
    dir : (n, 3) float64
        Unit transmitted direction ``eta d + (eta c - sqrt(k)) n`` with
        ``c = -d.n`` (unit vectors, n facing the ray); the mirror direction
        ``d + 2 c n`` under total internal reflection.
    tir : (n,) bool
        ``k < 0``.
    k : (n,) float64
        ``1 + eta^2 (c^2 - 1)`` (= cos^2 of the transmitted angle), rounded
        from 50 digits.
    """
    Dv = np.asarray(d, dtype=np.float64).reshape(-1, 3)
    Nv = np.asarray(n, dtype=np.float64).reshape(-1, 3)
    E = np.broadcast_to(np.asarray(eta, dtype=np.float64), (len(Dv),))
    m = len(Dv)
    out = np.zeros((m, 3))
    tir = np.zeros(m, bool)
    kk = np.zeros(m)
    for i in range(m):
        dv = [_MPF(float(x)) for x in Dv[i]]
        nv = [_MPF(float(x)) for x in Nv[i]]
        dl, nl = mp.sqrt(_dot(dv, dv)), mp.sqrt(_dot(nv, nv))
        if not dl or not nl:
            raise ValueError("zero direction or normal")
        dv = [x / dl for x in dv]
        nv = [x / nl for x in nv]
        c = -_dot(dv, nv)
        if c < 0:
            nv = [-x for x in nv]
            c = -c
        e = _MPF(float(E[i]))
        k = 1 + e * e * (c * c - 1)
        kk[i] = _f2f(k)
        if k < 0:
            tir[i] = True
            w = [dv[j] + 2 * c * nv[j] for j in range(3)]
        else:
            f = e * c - mp.sqrt(k)
            w = [e * dv[j] + f * nv[j] for j in range(3)]
        s = mp.sqrt(_dot(w, w))
        out[i] = [_f2f(x / s) for x in w]
    return out, tir, kk


def benchmark(*, n: int = 400, seed: int = 0) -> dict:
    """Oracle speed, rays per second per primitive kind (random rays at the object).

    Parameters
    ----------
    n : int, keyword-only
        Rays per primitive.
    seed : int, keyword-only

    Returns
    -------
    dict
        ``{kind: rays_per_second}``.
    """
    rng = np.random.default_rng(seed)
    ang = np.radians(25.0)
    rot = np.array([[np.cos(ang), 0, np.sin(ang), 0], [0, 1, 0, 0], [-np.sin(ang), 0, np.cos(ang), 0],
                    [0, 0, 0, 1]])
    m = rot @ np.diag([1.0, 2.0, 0.5, 1.0])
    m[:3, 3] = [0.5, -1.0, 2.0]
    # a closed octahedron for the mesh
    V = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    Fc = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    specs = {
        "sphere": {"shape": "sphere", "world_from_object": m},
        "cube": {"shape": "cube", "world_from_object": m},
        "plane": {"shape": "plane", "world_from_object": m},
        "tapered_cylinder": {"shape": "tapered_cylinder", "world_from_object": m, "params": {"s": 0.5}},
        "torus": {"shape": "torus", "world_from_object": m,
                  "params": {"major_radius": 1.0, "minor_radius": 0.25}},
        "mesh": {"shape": "mesh", "world_from_object": m, "params": {"vertices": V, "faces": Fc}},
    }
    out = {}
    for kind, spec in specs.items():
        target = m[:3, 3] + rng.normal(size=(n, 3)) * 0.8
        o = m[:3, 3] + rng.normal(size=(n, 3)) * 0 + np.array([6.0, 5.0, 7.0])
        t0 = time.perf_counter()
        exact_hits(spec, np.broadcast_to(o[0], (n, 3)), target - o[0], t_min=0.0)
        out[kind] = n / (time.perf_counter() - t0)
    return out
