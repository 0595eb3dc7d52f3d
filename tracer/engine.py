"""Intersection engine: rays against the whole scene.

The scene is compiled once into per-object runtimes (camera-relative
transforms in the working precision, world bounding boxes, CSG trees). Rays
are structure-of-arrays: origins (n, 3) and directions (n, 3), never
normalised, so t means the same in world and object space.

Intersection runs in two phases (as in pbrt):

1. :meth:`Engine.intersect` finds, per ray, the nearest t and which object,
   leaf and surface part it belongs to -- no normals, no hit records;
2. :meth:`Engine.surface` computes the hit point and outward normal only for
   the winners.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from . import transforms as tf
from .bvh import Bvh, build_bvh
from .csg import TList, combine_all, first_hit
from .errors import RenderError, UsageError
from .hits import Hits  # re-exported: its home is tracer.hits, below the kernels
from .scene import Node, Scene
from .shapes import Shape, make_shape

__all__ = ["Engine", "Hits", "ObjectStats", "intersect_rays", "object_tlists", "BACKENDS", "default_backend"]

BACKENDS = ("numba", "numpy")
_NO_COUNTS = np.zeros((0, 3), np.int64)


def default_backend() -> str:
    """``$RAYCHECK_BACKEND`` (numba or numpy), else numba."""
    b = os.environ.get("RAYCHECK_BACKEND") or "numba"
    if b not in BACKENDS:
        raise UsageError(f"RAYCHECK_BACKEND={b!r}: pass one of {', '.join(BACKENDS)}")
    return b

INF = np.inf
MATERIAL_FIELDS = ("ambient", "diffuse", "specular", "shininess", "reflect", "transmit", "ior")
FLOAT32_MAX_CONDITION = 1e6  # ~ 1 / (16 eps32): beyond it float32 object-space rays carry no correct digit


@dataclass
class ObjectStats:
    """Extent bookkeeping for one top-level object (the seed's cost model)."""

    rays: int = 0  # N: rays tested against the extent (or the primitive, extents off)
    extent_hits: int = 0  # f N: rays that hit the extent
    primitive_tests: int = 0
    t_extent: float = 0.0  # seconds spent in extent tests
    t_primitive: float = 0.0  # seconds spent in primitive tests

    def add(self, other: ObjectStats):
        self.rays += other.rays
        self.extent_hits += other.extent_hits
        self.primitive_tests += other.primitive_tests
        self.t_extent += other.t_extent
        self.t_primitive += other.t_primitive

    def summary(self) -> dict:
        f = self.extent_hits / self.rays if self.rays else 0.0
        per_box = self.t_extent / self.rays if self.rays else 0.0
        per_prim = self.t_primitive / self.primitive_tests if self.primitive_tests else 0.0
        m = per_prim / per_box if per_box > 0 else 0.0
        predicted = m / (1.0 + f * m) if m > 0 else 0.0
        if self.t_extent == 0 and self.t_primitive == 0 and self.primitive_tests:
            # Counted by the compiled kernels, which do not time single tests: no T, no m
            # (raycheck render --extents-report times them on the numpy path).
            m = predicted = None  # type: ignore[assignment]  # reported as null: not timed
        return {"N": self.rays, "f": f, "m": m, "predicted_speedup": predicted, "extent_hits": self.extent_hits,
                "t_extent_s": self.t_extent, "t_primitive_s": self.t_primitive,
                "primitive_tests": self.primitive_tests}


@dataclass
class _Leaf:
    node: Node
    shape: Shape
    object_from_world: np.ndarray  # (4, 4), camera-relative world
    index: int
    stretch: float  # largest singular value of world_from_object: object to world lengths


@dataclass
class _Csg:
    op: str
    children: list


@dataclass
class _Object:
    index: int
    node: Node
    tree: object  # _Leaf or _Csg
    lo: np.ndarray
    hi: np.ndarray
    bounded: bool
    leaves: list = field(default_factory=list)
    stats: ObjectStats = field(default_factory=ObjectStats)


class Engine:
    """A compiled scene that answers ray queries.

    Parameters
    ----------
    scene : Scene
    precision : {'float64', 'float32'}, optional
        Working precision; defaults to the scene's ``render.precision``.
    extents : bool, optional
        Bounding-box culling; defaults to the scene's ``render.extents``.
    backend : {'numba', 'numpy'}, optional
        Compiled kernels (tracer.kernels) or the numpy reference path; defaults
        to :func:`default_backend`. Both answer every query with the same hits.

    Notes
    -----
    Coordinates are camera-relative (the eye is the origin) in both
    precisions, so float32 never sees large world coordinates (catalogue R8).
    Use :meth:`to_local` / :meth:`to_world` at the boundary.
    """

    def __init__(self, scene: Scene, *, precision: str | None = None, extents: bool | None = None,
                 backend: str | None = None):
        self.scene = scene
        self.backend = backend or default_backend()
        if self.backend not in BACKENDS:
            raise UsageError(f"backend {self.backend!r}: pass one of {', '.join(BACKENDS)}")
        self._local = threading.local()
        self._compiled_lock = threading.Lock()
        self._cs = None
        self.dtype = np.dtype(precision or scene.render.precision)
        self.extents = scene.render.extents if extents is None else extents
        self.shift = np.asarray(scene.camera.eye, float)
        local_from_world = tf.translate(-self.shift)
        self.leaves: list[_Leaf] = []
        self.objects: list[_Object] = []
        self._leaf_shapes: dict = {}
        self._pre: dict = {}
        self._prepare_simple(scene.objects, local_from_world)
        for i, node in enumerate(scene.objects):
            first = len(self.leaves)
            tree = self._compile(node, local_from_world)
            lo, hi = self._bounds(node, local_from_world)
            bounded = bool(np.isfinite(lo).all() and np.isfinite(hi).all())
            ob = _Object(i, node, tree, lo.astype(self.dtype), hi.astype(self.dtype), bounded)
            # The leaves _compile just appended are this object's (one pass: O(leaves), not O(leaves^2)).
            ob.leaves = self.leaves[first:]
            self.objects.append(ob)
        if self.leaves:
            # Object to world lengths, one batched SVD for all leaves.
            lin = np.array([l.node.world_from_object[:3, :3] for l in self.leaves])
            for l, s in zip(self.leaves, np.linalg.norm(lin, 2, axis=(1, 2)), strict=True):
                l.stretch = float(s)
        self.unbounded = [ob for ob in self.objects if not ob.bounded]
        self.bvh = _build_bvh([ob for ob in self.objects if ob.bounded])
        self._material_table()

    # ---- compilation -------------------------------------------------------------

    def _prepare_simple(self, nodes, local_from_world):
        """Transforms and world boxes of every top-level primitive at once (batched numpy, not per object)."""
        simple = [n for n in nodes if not n.is_csg]
        if len(simple) < 64:
            return
        W = np.array([n.world_from_object for n in simple])
        M = local_from_world[None] @ W
        A = M[:, :3, :3]
        if self.dtype == np.float32:
            sv = np.linalg.svd(A, compute_uv=False)
            with np.errstate(divide="ignore", invalid="ignore"):
                cond = np.where(sv[:, -1] > 0, sv[:, 0] / sv[:, -1], np.inf)
            if not np.all(cond <= FLOAT32_MAX_CONDITION):
                return  # the per-object path names the offending object
        Ainv = np.linalg.inv(A)
        ofw = np.zeros((len(simple), 4, 4))
        ofw[:, :3, :3] = Ainv
        ofw[:, :3, 3] = -np.einsum("nij,nj->ni", Ainv, M[:, :3, 3])
        ofw[:, 3, 3] = 1.0
        shapes = [make_shape(n) for n in simple]
        b = [sh.bounds() for sh in shapes]
        lo = np.array([x[0] for x in b], float)
        hi = np.array([x[1] for x in b], float)
        finite = np.all(np.isfinite(lo) & np.isfinite(hi), axis=1)
        lo_f, hi_f = np.where(finite[:, None], lo, 0.0), np.where(finite[:, None], hi, 0.0)
        # tracer.transforms.aabb_of_box, batched.
        c = np.einsum("nij,nj->ni", A, (lo_f + hi_f) / 2) + M[:, :3, 3]
        h = np.einsum("nij,nj->ni", np.abs(A), (hi_f - lo_f) / 2)
        pad = 8 * np.finfo(float).eps * (np.abs(c) + h + 1e-300)
        wlo = np.where(finite[:, None], c - h - pad, -np.inf)
        whi = np.where(finite[:, None], c + h + pad, np.inf)
        for k, n in enumerate(simple):
            self._pre[id(n)] = (shapes[k], ofw[k], wlo[k], whi[k])

    def _compile(self, node: Node, local_from_world: np.ndarray):
        if node.is_csg:
            return _Csg(node.shape, [self._compile(c, local_from_world) for c in node.children])
        pre = self._pre.get(id(node))
        if pre is not None:
            leaf = _Leaf(node, pre[0], pre[1], node.leaf_index, 0.0)
            self.leaves.append(leaf)
            self._leaf_shapes[id(node)] = leaf.shape
            return leaf
        local_from_object = local_from_world @ node.world_from_object
        if self.dtype == np.float32:
            # In float32 a transform this ill-conditioned leaves no correct digit in
            # object space, and its squares overflow into inf and NaN hits (S14): say so.
            cond = tf.condition_number(local_from_object)
            if not cond <= FLOAT32_MAX_CONDITION:
                raise RenderError(f"{self.scene.source}: {node.path or 'object'}.transform: condition number "
                                  f"{cond:.3g} is beyond float32 (limit {FLOAT32_MAX_CONDITION:g}); "
                                  "render with precision: float64")
        leaf = _Leaf(node, make_shape(node), tf.inverse(local_from_object), node.leaf_index, 0.0)
        self.leaves.append(leaf)
        self._leaf_shapes[id(node)] = leaf.shape
        return leaf

    def _bounds(self, node: Node, local_from_world: np.ndarray):
        pre = self._pre.get(id(node))
        if pre is not None:
            return pre[2], pre[3]
        if not node.is_csg:
            lo, hi = self._leaf_shapes[id(node)].bounds()
            return tf.aabb_of_box(local_from_world @ node.world_from_object, lo, hi)
        boxes = [self._bounds(c, local_from_world) for c in node.children]
        if node.shape == "union":
            return np.min([b[0] for b in boxes], 0), np.max([b[1] for b in boxes], 0)
        if node.shape == "intersection":
            return np.max([b[0] for b in boxes], 0), np.min([b[1] for b in boxes], 0)
        return boxes[0]  # difference: inside the first operand

    def _material_table(self):
        mats = [leaf.node.material for leaf in sorted(self.leaves, key=lambda l: l.index)]
        self.mat_color = np.array([m.color for m in mats], float).reshape(-1, 3)
        for name in MATERIAL_FIELDS:
            setattr(self, "mat_" + name, np.array([getattr(m, name) for m in mats], float))
        # One (leaves, 10) table as well: a single gather gives a hit batch every coefficient.
        self.mat_table = np.column_stack([self.mat_color] + [getattr(self, "mat_" + n) for n in MATERIAL_FIELDS]) \
            if mats else np.zeros((0, 10))

    # ---- coordinates -------------------------------------------------------------

    def to_local(self, points: np.ndarray) -> np.ndarray:
        """World points (n, 3) float64 to the engine's camera-relative frame and dtype."""
        p = np.asarray(points, float)
        if p.ndim == 2 and len(p) > 1 and p.strides[0] == 0:
            # One point broadcast to every ray (the eye): converted once, then copied out.
            out = np.empty(p.shape, self.dtype)
            out[:] = (p[:1] - self.shift).astype(self.dtype)
            return out
        return (p - self.shift).astype(self.dtype)

    def to_world(self, points: np.ndarray) -> np.ndarray:
        return np.asarray(points, float) + self.shift

    # ---- phase 1: nearest hit ----------------------------------------------------

    def intersect(self, o: np.ndarray, d: np.ndarray, *, t_min=0.0, t_max=INF,
                  objects: list[int] | None = None, any_hit: bool = False) -> Hits:
        """Nearest hit with t_min < t < t_max for each ray.

        Parameters
        ----------
        o, d : (n, 3) engine dtype, camera-relative
        t_min, t_max : float or (n,) array
        objects : list of int, optional
            Restrict to these top-level objects (no hierarchy is used then).
        any_hit : bool
            Stop at the first hit found, not the nearest (shadow feelers): the
            returned t is then 0 for a blocked ray, and obj/leaf name some
            blocker, not necessarily the nearest.
        """
        n = len(o)
        if n and objects is None and self.backend == "numba":
            return self._kernel_intersect(o, d, t_min, t_max, any_hit)
        q = _Query(self, o, d, t_min, t_max, any_hit)
        if n == 0:
            return q.result()
        if objects is not None:
            for i in objects:
                q.test(self.objects[i], np.arange(n), cull=self.extents and self.objects[i].bounded)
        else:
            for ob in self.unbounded:
                q.test(ob, np.arange(n), cull=False)
            if self.extents:
                if self.bvh is not None:
                    self._visit(self.bvh, q, np.arange(n))
            else:
                for ob in self.objects:
                    if ob.bounded:
                        q.test(ob, np.arange(n), cull=False)
        return q.result()

    def _visit(self, bvh: _ObjectBvh, q: _Query, idx: np.ndarray, node: int = 0):
        # Depth-first over ray subsets: a node passes on only the rays that
        # meet its box before the nearest hit found so far; at a leaf, each
        # object's own extent is tested (and counted) by _Query.test.
        tr = bvh.tree
        idx = q.cull(idx, tr.lo[node], tr.hi[node])
        if not len(idx):
            return
        first, count = int(tr.first[node]), int(tr.count[node])
        if count:
            for j in tr.order[first:first + count]:
                q.test(bvh.objects[j], idx, cull=True)
            return
        self._visit(bvh, q, idx, first)
        self._visit(bvh, q, idx, first + 1)

    # ---- the numba backend -------------------------------------------------------

    def compiled(self):
        """The scene's kernel tables (tracer.kernels.CompiledScene), built on first use."""
        if self._cs is None:
            with self._compiled_lock:
                if self._cs is None:
                    from ._jit import announce_compile
                    from .kernels import CompiledScene

                    announce_compile("kernels")
                    self._cs = CompiledScene(self)
        return self._cs

    def _kernel_intersect(self, o, d, t_min, t_max, any_hit: bool) -> Hits:
        from .kernels.trace import trace

        cs = self.compiled()
        n = len(o)
        dt = self.dtype
        o = np.ascontiguousarray(o, dt)
        d = np.ascontiguousarray(d, dt)
        tmn = np.ascontiguousarray(np.broadcast_to(np.asarray(t_min, dt), (n,)))
        tmx = np.ascontiguousarray(np.broadcast_to(np.asarray(t_max, dt), (n,)))
        t = np.empty(n, dt)
        obj = np.empty(n, np.int64)
        leaf = np.empty(n, np.int64)
        part = np.empty(n, np.int64)
        # The kernels count into this thread's (objects, 3) array, folded into the sink at its end.
        counts = getattr(self._local, "counts", None)
        if counts is None:
            counts = _NO_COUNTS
        sign = np.empty(n, np.int8)
        trace(o, d, tmn, tmx, any_hit, bool(self.extents), cs.S, cs.O, cs.T, cs.M, cs.K, cs.C, t, obj, leaf, part,
              sign, counts)
        if not cs.deferred:
            if any_hit:
                t = np.where(obj >= 0, 0.0, INF).astype(dt)
            return Hits(t, obj, leaf, part, sign)
        # Objects without kernels (CSG, tori): the numpy reference code, for the rays
        # still open, against the best hits the kernels found.
        q = _Query(self, o, d, tmn, tmx, any_hit)
        hit = obj >= 0
        q.best = np.where(hit, (-INF if any_hit else t), q.best).astype(dt)
        q.obj, q.leaf, q.part, q.sign = obj, leaf, part, sign
        idx = np.nonzero(~hit)[0] if any_hit else np.arange(n)
        for ob in cs.deferred:
            if len(idx):
                q.test(ob, idx, cull=self.extents and ob.bounded)
        return q.result()

    def stats_sink(self, sink):
        """Count extent statistics of this thread's queries into ``sink``: ObjectStats by object
        index (a list, or a defaultdict that makes them on first use).

        ``None`` ends the count. Returns what the compiled kernels counted since the previous
        call: (objects, 3) int64 -- N, extent hits, primitive tests per object -- or None. They
        count into one array rather than the sink: at 10^5 objects, an ObjectStats per object
        and tile cost more than the render.
        """
        counts = getattr(self._local, "counts", None)
        self._local.sink = sink
        self._local.counts = np.zeros((len(self.objects), 3), np.int64) if sink is not None else None
        return counts

    def _stats(self, ob: _Object) -> ObjectStats:
        sink = getattr(self._local, "sink", None)
        return ob.stats if sink is None else sink[ob.index]

    def _object_hit(self, ob: _Object, o, d, t_min):
        if isinstance(ob.tree, _Leaf) and ob.tree.shape.kind == "plane":
            # A plane needs only the object-space y of the ray: one row of M^-1
            # (same operations, same bits, as the full transform).
            a = ob.tree.object_from_world.astype(self.dtype)
            oy = o[:, 0] * a[1, 0] + o[:, 1] * a[1, 1] + o[:, 2] * a[1, 2] + a[1, 3]
            dy = d[:, 0] * a[1, 0] + d[:, 1] * a[1, 1] + d[:, 2] * a[1, 2]
            with np.errstate(divide="ignore", invalid="ignore"):
                t = -oy / dy
            ok = np.isfinite(t) & (t > t_min)
            return (np.where(ok, t, INF), np.full(len(t), ob.tree.index), np.where(ok, 0, -1),
                    np.ones(len(t), np.int8))
        if isinstance(ob.tree, _Leaf):
            leaf = ob.tree
            o_obj = tf.transform_points(leaf.object_from_world, o)
            d_obj = tf.transform_vectors(leaf.object_from_world, d)
            t, part = leaf.shape.hit(o_obj, d_obj, t_min)
            return t, np.full(len(t), leaf.index), part, np.ones(len(t), np.int8)
        return first_hit(self.tlist(ob.tree, o, d), t_min[:, None])

    def tlist(self, tree, o, d) -> TList:
        """The t-list of a compiled CSG tree (or leaf) for rays o, d."""
        if isinstance(tree, _Leaf):
            o_obj = tf.transform_points(tree.object_from_world, o)
            d_obj = tf.transform_vectors(tree.object_from_world, d)
            t, part = tree.shape.intervals(o_obj, d_obj)
            return TList.from_intervals(t, part, tree.index)
        return combine_all(tree.op, [self.tlist(c, o, d) for c in tree.children])

    # ---- phase 2: hit records for the winners ------------------------------------

    def surface(self, hits: Hits, o: np.ndarray, d: np.ndarray):
        """Hit points and outward unit normals of hit rays.

        Returns
        -------
        p : (n, 3) camera-relative hit points (0 on a miss)
        n_out : (n, 3) outward unit world normals, CSG sign applied (0 on a miss)
        err : (n,) measured distance of each hit point from its surface, world units
        """
        n = len(o)
        p = np.zeros((n, 3), self.dtype)
        n_out = np.zeros((n, 3), self.dtype)
        err = np.zeros(n, self.dtype)
        hit = hits.leaf >= 0
        if not hit.any():
            return p, n_out, err
        if self.backend == "numba":
            from .kernels.surface import surface

            cs = self.compiled()
            kind, xf, par, mesh_of = cs.S
            rows = np.nonzero(hit)[0]
            pc, nc, ec = np.empty((len(rows), 3), self.dtype), np.empty((len(rows), 3), self.dtype), \
                np.empty(len(rows), self.dtype)
            surface(rows, np.ascontiguousarray(o, self.dtype), np.ascontiguousarray(d, self.dtype),
                    np.ascontiguousarray(hits.t, self.dtype), np.ascontiguousarray(hits.leaf, np.int64),
                    np.ascontiguousarray(hits.part, np.int64), np.ascontiguousarray(hits.sign, np.int8),
                    kind, xf, par, cs.stretch, mesh_of, cs.M_fn, cs.M[2], pc, nc, ec, cs.K[4])
            p[rows], n_out[rows], err[rows] = pc, nc, ec
            return p, n_out, err
        p[hit] = o[hit] + hits.t[hit, None] * d[hit]
        for li in np.unique(hits.leaf[hit]):
            leaf = self.leaves_by_index[li]
            j = np.nonzero(hits.leaf == li)[0]
            # The normal is evaluated at the object-space hit o' + t d' (no round trip
            # through world space), then taken back by M^-T.
            o_obj = tf.transform_points(leaf.object_from_world, o[j])
            d_obj = tf.transform_vectors(leaf.object_from_world, d[j])
            p_obj = o_obj + hits.t[j, None] * d_obj
            n_obj = leaf.shape.normal(p_obj, hits.part[j])
            n_w = tf.transform_normals(leaf.object_from_world, n_obj.astype(self.dtype))
            n_out[j] = n_w * hits.sign[j, None].astype(self.dtype)
            err[j] = leaf.shape.residual(p_obj, hits.part[j]) * leaf.stretch
        return p, n_out, err

    @property
    def leaves_by_index(self) -> dict[int, _Leaf]:
        if not hasattr(self, "_leaf_map"):
            self._leaf_map = {l.index: l for l in self.leaves}
        return self._leaf_map

    # ---- shadow queries ----------------------------------------------------------

    def occluded(self, o: np.ndarray, d: np.ndarray, *, t_max, objects: list[int] | None = None) -> np.ndarray:
        """Any hit with 0 < t < t_max along o + t d: (n,) bool (binary shadow feelers)."""
        return self.intersect(o, d, t_min=0.0, t_max=t_max, objects=objects, any_hit=True).obj >= 0

    def object_stats(self) -> list[dict]:
        return [{"object": ob.index, "name": ob.node.name, **ob.stats.summary()} for ob in self.objects]


@dataclass
class _ObjectBvh:
    tree: Bvh  # over objects[i]'s extents (tracer.bvh: binned SAH, O(n log n))
    objects: list


def _build_bvh(objs: list) -> _ObjectBvh | None:
    """The numpy path's hierarchy of the objects' extents (node boxes padded by a few ulps of the dtype)."""
    if not objs:
        return None
    from .bvh import pad_boxes as _pad

    lo = np.array([o.lo for o in objs], float).reshape(-1, 3)
    hi = np.array([o.hi for o in objs], float).reshape(-1, 3)
    lo, hi = _pad(lo, hi, objs[0].lo.dtype)
    return _ObjectBvh(build_bvh(lo, hi), list(objs))  # type: ignore[arg-type]  # objs is not empty: a tree


class _Query:
    """State of one intersect() call: the rays as columns, and the best hits so far."""

    def __init__(self, eng: Engine, o, d, t_min, t_max, any_hit: bool):
        n = len(o)
        self.eng = eng
        self.o, self.d = o, d
        self.any_hit = any_hit
        # Columns and reciprocal directions once per call, shared by every box.
        self.cols = [np.ascontiguousarray(o[:, k]) for k in range(3)]
        with np.errstate(divide="ignore"):
            self.inv = [1.0 / np.ascontiguousarray(d[:, k]) for k in range(3)]
        self.best = np.broadcast_to(np.asarray(t_max, eng.dtype), (n,)).copy()
        self.t_min = np.broadcast_to(np.asarray(t_min, eng.dtype), (n,))
        self.obj = np.full(n, -1, np.int64)
        self.leaf = np.full(n, -1, np.int64)
        self.part = np.full(n, -1, np.int64)
        self.sign = np.ones(n, np.int8)

    def box(self, idx, lo, hi):
        """Slab entry/exit of rays idx against [lo, hi].

        A zero direction component gives 0 * inf = NaN only for an origin
        exactly on that slab's plane, i.e. inside the closed slab: fmax/fmin
        then ignore the axis, which is the right answer (catalogue S05).
        """
        with np.errstate(invalid="ignore"):
            near = far = None
            for k in range(3):
                ok, ik = self.cols[k][idx], self.inv[k][idx]
                ta = (lo[k] - ok) * ik
                tb = (hi[k] - ok) * ik
                a = np.minimum(ta, tb)
                b = np.maximum(ta, tb)
                near = a if near is None else np.fmax(near, a)
                far = b if far is None else np.fmin(far, b)
        eps = np.finfo(far.dtype).eps
        # Ize 2013: widen by 4 ulps so rounding never loses a true hit (S07);
        # the product form keeps -inf (an empty slab) from becoming NaN (S05).
        far = far * (1 + 4 * eps * np.sign(far))
        return near, far

    def cull(self, idx, lo, hi):
        near, far = self.box(idx, lo, hi)
        keep = (near <= far) & (far > self.t_min[idx]) & (near <= self.best[idx])
        return idx[keep]

    def test(self, ob: _Object, idx: np.ndarray, *, cull: bool):
        st = self.eng._stats(ob)
        t0 = time.perf_counter()
        if self.any_hit:
            idx = idx[self.best[idx] != -INF]  # a blocked feeler is done: not counted, not tested again
        n_in = len(idx)
        if cull and n_in:
            near, far = self.box(idx, ob.lo, ob.hi)
            in_box = (near <= far) & (far > self.t_min[idx])
            st.extent_hits += int(np.count_nonzero(in_box))
            # Rays whose box entry lies beyond the nearest hit so far cannot do better
            # (an entry at it may still tie, and ties go to the lower object index).
            idx = idx[in_box & (near <= self.best[idx])]
        else:
            st.extent_hits += n_in
        t1 = time.perf_counter()
        st.rays += n_in
        st.t_extent += t1 - t0
        if len(idx) == 0:
            return
        t, leaf, part, sign = self.eng._object_hit(ob, self.o[idx], self.d[idx], self.t_min[idx])
        st.primitive_tests += len(idx)
        st.t_primitive += time.perf_counter() - t1
        # Equal t: the lower object index wins, so no visiting order can show in the image.
        better = (t < self.best[idx]) | ((t == self.best[idx]) & (ob.index < self.obj[idx]))
        if better.any():
            j = idx[better]
            self.obj[j] = ob.index
            self.leaf[j] = leaf[better]
            self.part[j] = part[better]
            self.sign[j] = sign[better]
            # Any-hit queries are done with a ray once it is blocked: -inf culls it everywhere.
            self.best[j] = -INF if self.any_hit else t[better]

    def result(self) -> Hits:
        hit = self.obj >= 0
        t = np.where(hit, self.best, INF)
        if self.any_hit:
            t = np.where(hit, 0.0, INF).astype(self.best.dtype)
        return Hits(t, self.obj, self.leaf, self.part, self.sign)


def _as_rays(engine: Engine, origins, directions):
    o = engine.to_local(np.asarray(origins, float).reshape(-1, 3))
    d = np.asarray(directions, float).reshape(-1, 3).astype(engine.dtype)
    return o, d


def intersect_rays(scene: Scene, origins, directions, *, t_min: float = 0.0, precision: str | None = None,
                   extents: bool | None = None, backend: str | None = None) -> dict:
    """Nearest hits of world rays against a scene.

    Parameters
    ----------
    scene : Scene
    origins, directions : (n, 3) float64
        World rays ``o + t d``; d is used as given (not normalised).
    t_min : float
        Only hits with t > t_min count.

    Returns
    -------
    dict
        ``t`` (n,) float64, inf on a miss; ``hit`` (n,) bool; ``id`` (n,) int64
        top-level object, -1 on a miss; ``leaf`` (n,) int64; ``P`` (n, 3) world
        hit points; ``N`` (n, 3) outward unit normals (0 on a miss).
    """
    eng = Engine(scene, precision=precision, extents=extents, backend=backend)
    o, d = _as_rays(eng, origins, directions)
    h = eng.intersect(o, d, t_min=t_min)
    p, n, err = eng.surface(h, o, d)
    hit = h.obj >= 0
    P = np.where(hit[:, None], eng.to_world(p), 0.0)
    return {"t": h.t.astype(float), "hit": hit, "id": h.obj, "leaf": h.leaf, "P": P, "N": n.astype(float),
            "err": err.astype(float)}


def object_tlists(scene: Scene, origins, directions, object_index: int, *, precision: str | None = None) -> list:
    """Entry/exit t-lists of one top-level object along world rays.

    Returns
    -------
    list of (k, 2) float64 arrays, one per ray.
    """
    eng = Engine(scene, precision=precision, extents=False)
    o, d = _as_rays(eng, origins, directions)
    tl = eng.tlist(eng.objects[object_index].tree, o, d)
    return [tl.intervals(i).astype(float) for i in range(len(o))]
