"""A bounding volume hierarchy: binned SAH over axis-aligned boxes, O(n log n).

One builder serves every level: the top-level objects of a scene (their world
boxes) and the triangles of each mesh (object-space boxes). The result is a
flat node table, shared by the numpy reference traversal (engine.py) and the
compiled one (kernels/):

    lo, hi   (m, 3) float64  node boxes
    first    (m,) int64      internal: index of the left child (right = first + 1);
                             leaf: start of its primitives in ``order``
    count    (m,) int64      0 for an internal node, else the primitive count
    order    (n,) int64      primitive indices, leaves' runs contiguous

Node 0 is the root. Split choice (Wald 2007, "On fast construction of
SAH-based BVHs"): centroids binned into BINS slabs along each axis, the split
plane with the lowest surface-area cost ``A_l n_l + A_r n_r`` wins; a node
becomes a leaf when splitting costs more than testing its primitives, or at
LEAF_MAX primitives or fewer. Each level partitions in place in O(n), and the
tree depth is O(log n) for any sensible scene.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Bvh", "build_bvh", "BINS", "LEAF_MAX", "SMALL_BUILD", "pad_boxes"]

BINS = 16
LEAF_MAX = 4
TRAVERSE_COST = 1.0  # one box test, in units of one primitive test
# Up to this many boxes the builder runs as plain Python (the same code, the same tree):
# a small scene then needs no numba at all on the numpy path (start-up, issue 11).
SMALL_BUILD = 64


def pad_boxes(lo, hi, dtype):
    """Node boxes in float64 around working-dtype boxes, padded by a few ulps of the dtype,
    so that a box hit in the dtype is never a miss in float64."""
    tol = 64 * float(np.finfo(dtype).eps)
    mag = np.abs(lo) + np.abs(hi) + 1e-300
    return lo - tol * mag, hi + tol * mag


@dataclass
class Bvh:
    """A flat hierarchy (see the module docstring for the fields)."""

    lo: np.ndarray
    hi: np.ndarray
    first: np.ndarray
    count: np.ndarray
    order: np.ndarray

    @property
    def nodes(self) -> int:
        return len(self.first)

    def depth(self) -> int:
        best, stack = 0, [(0, 1)]
        while stack:
            i, dep = stack.pop()
            best = max(best, dep)
            if self.count[i] == 0:
                stack += [(self.first[i], dep + 1), (self.first[i] + 1, dep + 1)]
        return best


def build_bvh(lo: np.ndarray, hi: np.ndarray, *, leaf_max: int = LEAF_MAX) -> Bvh | None:
    """Binned-SAH hierarchy over boxes lo, hi (n, 3) float64; None when n = 0."""
    lo = np.ascontiguousarray(lo, np.float64).reshape(-1, 3)
    hi = np.ascontiguousarray(hi, np.float64).reshape(-1, 3)
    if len(lo) == 0:
        return None
    if len(lo) <= SMALL_BUILD:
        build = _build
    else:
        from ._jit import announce_compile

        announce_compile("kernels")
        build = _compiled()
    nlo, nhi, first, count, order = build(lo, hi, leaf_max, BINS)
    return Bvh(nlo, nhi, first, count, order)


_jitted: list = []


def _compiled():
    """_build compiled with numba (imported only now: it costs ~0.3 s to import and ~1 s to set up)."""
    if not _jitted:
        from ._jit import njit

        area = njit(cache=True)(_area)
        g = dict(_build.__globals__, _area=area)
        import types

        fn = types.FunctionType(_build.__code__, g, "_build_jit")
        _jitted.append(njit(cache=True)(fn))
    return _jitted[0]


def _area(ex, ey, ez):
    return ex * ey + ey * ez + ez * ex


def _build(lo, hi, leaf_max, bins):
    n = lo.shape[0]
    cen = (lo + hi) * 0.5
    order = np.arange(n)
    cap = 2 * n
    nlo = np.empty((cap, 3))
    nhi = np.empty((cap, 3))
    first = np.zeros(cap, np.int64)
    count = np.zeros(cap, np.int64)
    # Work stack of (node, start, end) over ``order``.
    st_node = np.empty(cap, np.int64)
    st_a = np.empty(cap, np.int64)
    st_b = np.empty(cap, np.int64)
    sp = 0
    st_node[0], st_a[0], st_b[0] = 0, 0, n
    sp = 1
    m = 1
    bcnt = np.zeros(bins, np.int64)
    blo = np.empty((bins, 3))
    bhi = np.empty((bins, 3))
    rarea = np.empty(bins)
    rcnt = np.zeros(bins, np.int64)
    while sp > 0:
        sp -= 1
        node, a, b = st_node[sp], st_a[sp], st_b[sp]
        # Stage 1: the node's box and its centroids' box.
        bl = np.full(3, np.inf)
        bh = np.full(3, -np.inf)
        cl = np.full(3, np.inf)
        ch = np.full(3, -np.inf)
        for i in range(a, b):
            p = order[i]
            for k in range(3):
                bl[k] = min(bl[k], lo[p, k])
                bh[k] = max(bh[k], hi[p, k])
                cl[k] = min(cl[k], cen[p, k])
                ch[k] = max(ch[k], cen[p, k])
        nlo[node] = bl
        nhi[node] = bh
        cnt = b - a
        if cnt <= leaf_max:
            first[node], count[node] = a, cnt
            continue
        # Stage 2: binned SAH along each axis with extent.
        best_cost, best_axis, best_split = np.inf, -1, -1
        for k in range(3):
            ext = ch[k] - cl[k]
            if not ext > 0:
                continue
            scale = bins / ext
            for j in range(bins):
                bcnt[j] = 0
                for q in range(3):
                    blo[j, q] = np.inf
                    bhi[j, q] = -np.inf
            for i in range(a, b):
                p = order[i]
                j = min(bins - 1, int((cen[p, k] - cl[k]) * scale))
                bcnt[j] += 1
                for q in range(3):
                    blo[j, q] = min(blo[j, q], lo[p, q])
                    bhi[j, q] = max(bhi[j, q], hi[p, q])
            # Sweep from the right: area and count of bins j..bins-1.
            rx0 = ry0 = rz0 = np.inf
            rx1 = ry1 = rz1 = -np.inf
            c = 0
            for j in range(bins - 1, 0, -1):
                c += bcnt[j]
                rx0, ry0, rz0 = min(rx0, blo[j, 0]), min(ry0, blo[j, 1]), min(rz0, blo[j, 2])
                rx1, ry1, rz1 = max(rx1, bhi[j, 0]), max(ry1, bhi[j, 1]), max(rz1, bhi[j, 2])
                rcnt[j] = c
                rarea[j] = _area(rx1 - rx0, ry1 - ry0, rz1 - rz0) if c > 0 else 0.0
            lx0 = ly0 = lz0 = np.inf
            lx1 = ly1 = lz1 = -np.inf
            c = 0
            for j in range(bins - 1):
                c += bcnt[j]
                lx0, ly0, lz0 = min(lx0, blo[j, 0]), min(ly0, blo[j, 1]), min(lz0, blo[j, 2])
                lx1, ly1, lz1 = max(lx1, bhi[j, 0]), max(ly1, bhi[j, 1]), max(lz1, bhi[j, 2])
                if c == 0 or rcnt[j + 1] == 0:
                    continue
                cost = _area(lx1 - lx0, ly1 - ly0, lz1 - lz0) * c + rarea[j + 1] * rcnt[j + 1]
                if cost < best_cost:
                    best_cost, best_axis, best_split = cost, k, j
        parent_area = _area(bh[0] - bl[0], bh[1] - bl[1], bh[2] - bl[2])
        if best_axis < 0:
            # Every centroid at one point: halve the run so leaves stay small.
            mid = (a + b) // 2
        else:
            leaf_cost = cnt * parent_area
            if cnt <= 2 * leaf_max and not (TRAVERSE_COST * parent_area + best_cost < leaf_cost):
                first[node], count[node] = a, cnt
                continue
            # Stage 3: partition ``order`` in place around the chosen plane.
            k = best_axis
            scale = bins / (ch[k] - cl[k])
            i, j = a, b - 1
            while i <= j:
                p = order[i]
                if min(bins - 1, int((cen[p, k] - cl[k]) * scale)) <= best_split:
                    i += 1
                else:
                    order[i], order[j] = order[j], order[i]
                    j -= 1
            mid = i
            if mid == a or mid == b:
                mid = (a + b) // 2
        left = m
        m += 2
        first[node], count[node] = left, 0
        st_node[sp], st_a[sp], st_b[sp] = left + 1, mid, b
        sp += 1
        st_node[sp], st_a[sp], st_b[sp] = left, a, mid
        sp += 1
    return nlo[:m].copy(), nhi[:m].copy(), first[:m].copy(), count[:m].copy(), order
