"""CSG by t-lists (Roth 1982; the seed's inside sets).

A :class:`TList` holds, for each ray, the sorted endpoints of the intervals of
t inside a solid: columns alternate entry, exit, entry, exit, ... and unused
columns hold ``inf``. Every endpoint remembers which leaf primitive and which
of its surface parts bounds it, and a sign: the outward normal of the result at
that endpoint is ``sign`` times the leaf's outward normal (a subtracted
operand's surface faces the other way).

Combining: ``T(A op B) = T(A) op T(B)``. Endpoints of both lists are merged in
t order, the inside state of each operand is tracked by counting, and an
endpoint of the result is kept wherever ``op(inside A, inside B)`` changes.
The result is then regularised (catalogue R9): intervals shorter than a few
ulps of their t -- slivers from coincident faces -- are dropped, and gaps
that short are closed, so tangent contacts never open or split an interval.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

__all__ = ["TList", "combine", "combine_all", "first_hit", "OPS"]

INF = np.inf

OPS: dict[str, Callable[[np.ndarray, np.ndarray], np.ndarray]] = {
    "union": np.logical_or,
    "intersection": np.logical_and,
    "difference": lambda a, b: a & ~b,
}

# Relative width below which an interval or a gap counts as rounding noise.
REGULARISE_ULPS = 16


@dataclass
class TList:
    """Entry/exit lists of a batch of rays.

    Attributes
    ----------
    t : (n, 2m) float
        Endpoints; even columns are entries, odd columns exits; unused = inf.
    leaf : (n, 2m) int32
        Leaf index bounding each endpoint, -1 where unused.
    part : (n, 2m) int32
        Surface part of that leaf (cube face, cylinder side/base/cap, triangle).
    sign : (n, 2m) int8
        +1 or -1: the result's outward normal is sign times the leaf's.
    """

    t: np.ndarray
    leaf: np.ndarray
    part: np.ndarray
    sign: np.ndarray

    @classmethod
    def from_intervals(cls, t: np.ndarray, part: np.ndarray, leaf_index: int) -> TList:
        used = np.isfinite(t) | (part >= 0)
        return cls(t, np.where(used, leaf_index, -1).astype(np.int32), part.astype(np.int32),
                   np.ones(t.shape, np.int8))

    @classmethod
    def empty(cls, n: int, dtype=np.float64) -> TList:
        return cls(np.full((n, 2), INF, dtype), np.full((n, 2), -1, np.int32), np.full((n, 2), -1, np.int32),
                   np.ones((n, 2), np.int8))

    def take(self, rows: np.ndarray) -> TList:
        return TList(self.t[rows], self.leaf[rows], self.part[rows], self.sign[rows])

    def intervals(self, i: int) -> np.ndarray:
        """Ray i's intervals as a (k, 2) array (for probes and reports)."""
        t = self.t[i]
        pairs = t.reshape(-1, 2)
        keep = ~(np.isinf(pairs[:, 0]) & (pairs[:, 0] > 0))
        return pairs[keep]


def combine(op: str, a: TList, b: TList) -> TList:
    """The t-list of ``a op b`` for op in union, intersection, difference."""
    n = a.t.shape[0]
    sign_b = -b.sign if op == "difference" else b.sign
    t = np.concatenate([a.t, b.t], 1)
    leaf = np.concatenate([a.leaf, b.leaf], 1)
    part = np.concatenate([a.part, b.part], 1)
    sign = np.concatenate([a.sign, sign_b], 1)
    ma, mb = a.t.shape[1], b.t.shape[1]
    # +1 on entries (even columns), -1 on exits, per operand.
    step = np.tile(np.array([1, -1], np.int8), (ma + mb) // 2)
    which = np.concatenate([np.zeros(ma, bool), np.ones(mb, bool)])
    # Stage 1: merge both lists in t order (stable keeps each entry before its exit).
    order = np.argsort(t, axis=1, kind="stable")
    t, leaf, part, sign = (np.take_along_axis(x, order, 1) for x in (t, leaf, part, sign))
    st = step[order]
    wb = which[order]
    # Stage 2: inside state of each operand after each endpoint.
    in_a = np.cumsum(np.where(wb, 0, st), axis=1, dtype=np.int32) > 0
    in_b = np.cumsum(np.where(wb, st, 0), axis=1, dtype=np.int32) > 0
    status = OPS[op](in_a, in_b)
    prev = np.concatenate([np.zeros((n, 1), bool), status[:, :-1]], 1)
    keep = status != prev
    return _regularise(_pack(keep, t, leaf, part, sign))


def _pack(keep, t, leaf, part, sign) -> TList:
    # Move kept endpoints to the front (in their t order) and trim unused columns.
    order = np.argsort(~keep, axis=1, kind="stable")
    t, leaf, part, sign, keep = (np.take_along_axis(x, order, 1) for x in (t, leaf, part, sign, keep))
    count = keep.sum(1)
    m = max(2, int(count.max()) if len(count) else 2)
    m += m % 2
    t, leaf, part, sign, keep = (x[:, :m] for x in (t, leaf, part, sign, keep))
    t = np.where(keep, t, INF)
    leaf = np.where(keep, leaf, -1).astype(np.int32)
    part = np.where(keep, part, -1).astype(np.int32)
    return TList(t, leaf, part, sign)


def _regularise(tl: TList) -> TList:
    t = tl.t
    if t.shape[1] == 0:
        return tl
    eps = np.finfo(t.dtype).eps
    start, end = t[:, 0::2], t[:, 1::2]
    with np.errstate(invalid="ignore"):
        mag = np.where(np.isfinite(start), np.abs(start), 0) + np.where(np.isfinite(end), np.abs(end), 0)
        tau = REGULARISE_ULPS * eps * mag
        # Slivers and empty intervals (including the (inf, inf) ones that padding
        # can produce) are dropped...
        sliver = ~(end - start > tau) | (np.isinf(start) & (start > 0))
        # ...and a gap of rounding size between an exit and the next entry is closed.
        gap = np.zeros_like(sliver)
        gap[:, :-1] = (start[:, 1:] - end[:, :-1] <= tau[:, :-1]) & np.isfinite(end[:, :-1])
    if not (sliver.any() or gap.any()):
        return tl
    keep = np.ones(t.shape, bool)
    keep[:, 0::2] &= ~sliver
    keep[:, 1::2] &= ~sliver
    # Closing a gap removes the exit before it and the entry after it, but only
    # where neither interval was itself dropped as a sliver.
    close = gap & ~sliver & np.concatenate([~sliver[:, 1:], np.zeros((len(t), 1), bool)], 1)
    keep[:, 1::2] &= ~close
    keep[:, 2::2] &= ~close[:, :-1]
    return _pack(keep, t, tl.leaf, tl.part, tl.sign)


def combine_all(op: str, lists: list[TList]) -> TList:
    """Fold an n-ary CSG node: difference is the first minus all the others."""
    out = lists[0]
    for other in lists[1:]:
        out = combine(op, out, other)
    return out


def first_hit(tl: TList, t_min) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The first endpoint with t > t_min: (t, leaf, part, sign), each (n,); inf/-1 on a miss."""
    t = np.where(tl.t > t_min, tl.t, INF)
    k = np.argmin(t, axis=1)
    rows = np.arange(len(t))
    tk = t[rows, k]
    ok = np.isfinite(tk)
    return (tk, np.where(ok, tl.leaf[rows, k], -1), np.where(ok, tl.part[rows, k], -1),
            np.where(ok, tl.sign[rows, k], 1))
