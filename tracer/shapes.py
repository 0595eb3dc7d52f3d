"""Generic primitives in object space, vectorised over rays.

Every primitive answers three questions for a batch of object-space rays
``o + t d`` (``o``, ``d`` of shape (n, 3); ``d`` is *not* normalised, so t is
the world ray's parameter too):

1. :meth:`Shape.candidates` -- every t where the ray crosses the surface, with
   the surface *part* that was crossed (cube face, cylinder side/base/cap,
   triangle index). Invalid slots hold ``inf`` and part ``-1``.
2. :meth:`Shape.intervals` -- the sorted entry/exit t-list of a solid (for CSG).
3. :meth:`Shape.normal` -- the outward object-space normal at hit points
   (phase two: computed only for the winning hit).

Phase one (candidates) is cheap and has no per-hit records; the engine keeps
only the nearest and asks for a normal once.
"""

from __future__ import annotations

import numpy as np

from .roots import BOUND_PAD, TUBE_PAD, _roots_from_disc, quartic_roots, solve_quadratic  # noqa: F401 (re-exported)

__all__ = ["Shape", "Sphere", "Cube", "TaperedCylinder", "Torus", "Plane", "Mesh", "make_shape",
           "solve_quadratic", "slab"]

INF = np.inf
CLUSTER = 32  # triangles per cluster of a large mesh
CLUSTER_MIN = 256  # meshes with more triangles than this are clustered


def slab(o, d, lo, hi):
    """Entry and exit t of rays against the axis-aligned box [lo, hi].

    Robust where a direction component is zero (catalogue S05): that axis
    constrains nothing when ``lo <= o <= hi`` and empties the slab otherwise,
    so no ``0 * inf`` NaN can reach the result. The exit is widened by a few
    ulps so rounding never turns a true hit into a miss (S07, Ize 2013).

    Parameters
    ----------
    o, d : (n, 3) float
    lo, hi : (3,) float

    Returns
    -------
    t_near, t_far : (n,) float; the box is hit where ``t_near <= t_far``.
    near_axis, far_axis : (n,) int, the axis that bounds each end.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        ta = (lo - o) * inv
        tb = (hi - o) * inv
    t_lo = np.fmin(ta, tb)
    t_hi = np.fmax(ta, tb)
    zero = d == 0
    if zero.any():
        inside = (o >= lo) & (o <= hi)
        t_lo = np.where(zero, np.where(inside, -INF, INF), t_lo)
        t_hi = np.where(zero, np.where(inside, INF, -INF), t_hi)
    near_axis = np.argmax(t_lo, axis=1)
    far_axis = np.argmin(t_hi, axis=1)
    rows = np.arange(len(o))
    t_near = t_lo[rows, near_axis]
    t_far = t_hi[rows, far_axis]
    eps = np.finfo(t_far.dtype).eps
    t_far = t_far * (1 + 4 * eps * np.sign(t_far))  # t + |t| 4 eps, and no inf - inf
    return t_near, t_far, near_axis, far_axis


class Shape:
    """Base class; subclasses fill in candidates and normal."""

    kind = "shape"
    convex = True  # a convex solid: one interval per ray
    solid = True  # has an inside (may be a CSG operand)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Object-space bounding box (lo, hi), each (3,)."""
        return np.full(3, -1.0), np.full(3, 1.0)

    def candidates(self, o, d):
        raise NotImplementedError

    def normal(self, p, part):
        raise NotImplementedError

    def residual(self, p, part):
        """Distance (n,) of object-space hit points from the true surface.

        A posteriori: how far rounding put each hit off its surface. The
        offset policy moves spawned rays further than this (tracer.offsets).
        Flat parts are exact to rounding and return 0.
        """
        return np.zeros(len(p), p.dtype)

    def hit(self, o, d, t_min):
        """Nearest crossing with t > t_min: (t (n,), part (n,)); inf/-1 on a miss."""
        t, part = self.candidates(o, d)
        t = np.where(t > np.reshape(t_min, (-1, 1)), t, INF)
        k = np.argmin(t, axis=1)
        rows = np.arange(len(t))
        tk = t[rows, k]
        return tk, np.where(np.isfinite(tk), part[rows, k], -1)

    def intervals(self, o, d):
        """Entry/exit t-list: (t (n, 2m), part (n, 2m)), padded with inf/-1."""
        t, part = self.candidates(o, d)
        if self.convex:
            # A convex solid is entered once and left once: first and last crossing.
            rows = np.arange(len(t))
            k0 = np.argmin(t, axis=1)
            tf = np.where(np.isfinite(t), t, -INF)
            k1 = np.argmax(tf, axis=1)
            t0, t1 = t[rows, k0], tf[rows, k1]
            # One crossing, or entry = exit: a touch, not a piece of the solid (S13, S19).
            with np.errstate(invalid="ignore"):
                miss = ~np.isfinite(t0) | ~(t1 - t0 > 4 * np.finfo(t.dtype).eps * np.abs(t1))
            t0 = np.where(miss, INF, t0)
            t1 = np.where(miss, INF, t1)
            return np.stack([t0, t1], 1), np.stack([np.where(miss, -1, part[rows, k0]),
                                                    np.where(miss, -1, part[rows, k1])], 1)
        return _pair_sorted(t, part, self.facing(d, part))

    def facing(self, d, part):
        """sign(d . n) per crossing for shapes that know it (meshes), else None."""
        return None


def _pair_sorted(t, part, facing=None):
    """Sorted crossings to entry/exit intervals: (t (n, 2m), part (n, 2m)).

    With ``facing`` (n, k) = sign(d . n_face) (meshes), crossings are counted
    like a winding number: entering faces (-1) step in, leaving faces (+1)
    step out, and an interval is where the count is positive. A ray grazing a
    silhouette edge enters and leaves at the same t and opens nothing; a ray
    through a shared edge, reported by both triangles facing the same way,
    counts once (catalogue S08, S19). Without it (the torus), crossings pair
    up in order.
    """
    order = np.argsort(t, axis=1, kind="stable")
    t = np.take_along_axis(t, order, 1)
    part = np.take_along_axis(part, order, 1)
    n = len(t)
    if facing is not None:
        fac = np.take_along_axis(facing, order, 1)
        step = np.where(np.isfinite(t), -fac, 0).astype(np.int32)
        # Crossings at one t (a shared edge, a vertex: several triangles report the
        # same point) are one event: its net step says enter (+), leave (-) or a
        # touch (0). Only the last crossing of each cluster carries it.
        eps = np.finfo(t.dtype).eps
        with np.errstate(invalid="ignore"):
            same = np.zeros(t.shape, bool)
            same[:, 1:] = np.isfinite(t[:, 1:]) & (t[:, 1:] - t[:, :-1] <= 4 * eps * np.abs(t[:, 1:]))
        if same.any():
            new = ~same
            last = np.ones(t.shape, bool)
            last[:, :-1] = new[:, 1:]
            cs = np.cumsum(step, axis=1)
            first = np.maximum.accumulate(np.where(new, np.arange(t.shape[1])[None, :], 0), axis=1)
            before = np.take_along_axis(cs - step, first, 1)
            step = np.where(last, np.sign(cs - before), 0).astype(np.int32)
            t = np.where(last & (step != 0), t, np.where(np.isfinite(t), INF, t))
            step = np.where(np.isfinite(t), step, 0)
            order = np.argsort(t, axis=1, kind="stable")
            t, part, step = (np.take_along_axis(x, order, 1) for x in (t, part, step))
        depth = np.cumsum(step, axis=1)
        # A ray that starts inside meets a leaving face first: it was inside from -inf.
        base = np.maximum(0, -np.min(np.concatenate([np.zeros((n, 1), np.int32), depth], 1), axis=1))
        depth = depth + base[:, None]
        prev = np.concatenate([base[:, None], depth[:, :-1]], 1)
        keep = ((prev <= 0) & (depth > 0)) | ((prev > 0) & (depth <= 0))
        starts_inside = base > 0
        t = np.concatenate([np.where(starts_inside, -INF, INF)[:, None], t], 1)
        part = np.concatenate([np.full((n, 1), -1, part.dtype), part], 1)
        keep = np.concatenate([starts_inside[:, None], keep], 1)
        order = np.argsort(~keep, axis=1, kind="stable")
        t, part, keep = (np.take_along_axis(x, order, 1) for x in (t, part, keep))
        t = np.where(keep, t, INF)
        part = np.where(keep, part, -1)
    count = (np.isfinite(t) | (t < 0)).sum(1)
    # An odd count means a tangent crossing was lost or doubled; drop the last
    # crossing so that the parity stays even (catalogue S19).
    odd = count % 2 == 1
    if odd.any():
        rows = np.nonzero(odd)[0]
        t[rows, count[rows] - 1] = INF
        count = count - odd
    m = int(count.max()) if len(count) else 0
    m += m % 2
    m = max(m, 2)
    if t.shape[1] < m:
        pad = m - t.shape[1]
        t = np.concatenate([t, np.full((len(t), pad), INF, t.dtype)], 1)
        part = np.concatenate([part, np.full((len(t), pad), -1, part.dtype)], 1)
    t = t[:, :m]
    part = np.where(np.isfinite(t), part[:, :m], -1)
    # Zero-length intervals are touches, not solid (catalogue S19).
    t0, t1 = t[:, 0::2], t[:, 1::2]
    with np.errstate(invalid="ignore"):
        touch = np.isfinite(t0) & (t1 - t0 <= 16 * np.finfo(t.dtype).eps * np.abs(t1))
    if touch.any():
        t0 = np.where(touch, INF, t0)
        t1 = np.where(touch, INF, t1)
        t = np.stack([t0, t1], 2).reshape(len(t), -1)
        part = np.where(np.isfinite(t), part, -1)
        gone = np.isposinf(t0)  # dropped touches and padding; a -inf start stays
        order = np.argsort(np.repeat(gone, 2, axis=1), axis=1, kind="stable")
        t, part = (np.take_along_axis(x, order, 1) for x in (t, part))
    return t, part


class Sphere(Shape):
    kind = "sphere"

    def _roots(self, o, d):
        a = np.einsum("ij,ij->i", d, d)
        b = np.einsum("ij,ij->i", o, d)
        c = np.einsum("ij,ij->i", o, o) - 1.0
        # Discriminant from the closest-approach point (Haines et al., RTG ch. 7):
        # b^2 - a c = a (1 - |o - (b/a) d|^2) loses no digits far from the sphere.
        f = o - (b / a)[:, None] * d
        disc = a * (1.0 - np.einsum("ij,ij->i", f, f))
        return _roots_from_disc(a, b, c, disc)

    def candidates(self, o, d):
        t = np.stack(self._roots(o, d), 1)
        return t, np.where(np.isfinite(t), 0, -1).astype(np.int32)

    def hit(self, o, d, t_min):
        # The nearest root > t_min without stacking candidates (the hot path of
        # every sphere): the same roots, so the same bits as candidates().
        t0, t1 = self._roots(o, d)
        t_min = np.reshape(t_min, (-1,)) if np.ndim(t_min) else t_min
        t = np.where(t0 > t_min, t0, np.where(t1 > t_min, t1, INF))
        return t, np.where(np.isfinite(t), 0, -1)

    def normal(self, p, part):
        return p

    def residual(self, p, part):
        return np.abs(np.sqrt(np.einsum("ij,ij->i", p, p)) - 1.0)


# The seed's cube faces: 0 top y=1, 1 bottom y=-1, 2 right x=1, 3 left x=-1, 4 front z=1, 5 back z=-1.
_FACE_OF = {(1, 1): 0, (1, -1): 1, (0, 1): 2, (0, -1): 3, (2, 1): 4, (2, -1): 5}
_FACE_NORMALS = np.array([[0, 1, 0], [0, -1, 0], [1, 0, 0], [-1, 0, 0], [0, 0, 1], [0, 0, -1]], float)
_AXIS_SIDE_TO_FACE = np.array([[3, 2], [1, 0], [5, 4]])  # [axis][side (0 low, 1 high)]


class Cube(Shape):
    kind = "cube"

    def _faces(self, o, d):
        lo = np.full(3, -1.0, o.dtype)
        hi = np.full(3, 1.0, o.dtype)
        t_near, t_far, ax_n, ax_f = slab(o, d, lo, hi)
        rows = np.arange(len(o))
        dn = d[rows, ax_n]
        df = d[rows, ax_f]
        # Entering through the low face when moving up that axis, and vice versa.
        face_n = _AXIS_SIDE_TO_FACE[ax_n, (dn < 0).astype(int)]
        face_f = _AXIS_SIDE_TO_FACE[ax_f, (df > 0).astype(int)]
        hit = (t_near <= t_far) & np.isfinite(t_near) & np.isfinite(t_far)
        return np.where(hit, t_near, INF), np.where(hit, t_far, INF), face_n, face_f, hit

    def candidates(self, o, d):
        t0, t1, face_n, face_f, hit = self._faces(o, d)
        part = np.stack([np.where(hit, face_n, -1), np.where(hit, face_f, -1)], 1).astype(np.int32)
        return np.stack([t0, t1], 1), part

    def hit(self, o, d, t_min):
        # Nearest face > t_min straight from the slab (no stacking): same bits as candidates().
        t0, t1, face_n, face_f, _ = self._faces(o, d)
        t_min = np.reshape(t_min, (-1,)) if np.ndim(t_min) else t_min
        first = t0 > t_min
        t = np.where(first, t0, np.where(t1 > t_min, t1, INF))
        return t, np.where(np.isfinite(t), np.where(first, face_n, face_f), -1)

    def normal(self, p, part):
        return _FACE_NORMALS[part].astype(p.dtype)


class TaperedCylinder(Shape):
    """Radius 1 at z = 0, radius s at z = 1; part 0 side, 1 base (z=0), 2 cap (z=1)."""

    kind = "tapered_cylinder"

    def __init__(self, s: float = 1.0, open: bool = False):
        self.s = float(s)
        self.open = bool(open)
        self.convex = not self.open
        self.solid = not self.open

    def bounds(self):
        r = max(1.0, self.s)
        return np.array([-r, -r, 0.0]), np.array([r, r, 1.0])

    def candidates(self, o, d):
        s = self.s
        dtype = o.dtype
        # The side's quadratic degenerates near a cone's apex (a double root whose
        # error grows like sqrt(eps)): solve it in float64 even for float32 rays (S13).
        o = o.astype(np.float64, copy=False)
        d = d.astype(np.float64, copy=False)
        sx, sy, sz = o[:, 0], o[:, 1], o[:, 2]
        dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
        # Side: the seed's A t^2 + 2 B t + C = 0 with e = (s-1) dz, F = 1 + (s-1) Sz.
        e = (s - 1.0) * dz
        F = 1.0 + (s - 1.0) * sz
        A = dx * dx + dy * dy - e * e
        B = sx * dx + sy * dy - F * e
        C = sx * sx + sy * sy - F * F
        t0, t1 = solve_quadratic(A, B, C)
        cols = [t0, t1]
        parts = [0, 0]
        # z in [0, 1], closed, with a few ulps of slack: a ray through the cone's
        # apex (z = 1 exactly, rounded either way) must keep its exit (S13).
        zt = 8 * np.finfo(dtype).eps
        with np.errstate(invalid="ignore"):
            for k in range(2):
                z = sz + dz * cols[k]
                cols[k] = np.where((z >= -zt) & (z <= 1 + zt) & np.isfinite(cols[k]), cols[k], INF)
        if not self.open:
            with np.errstate(divide="ignore", invalid="ignore"):
                for zc, rad, part in ((0.0, 1.0, 1), (1.0, s, 2)):
                    tc = (zc - sz) / dz
                    x = sx + dx * tc
                    y = sy + dy * tc
                    ok = np.isfinite(tc) & (x * x + y * y <= rad * rad) & (rad > 0)
                    cols.append(np.where(ok, tc, INF))
                    parts.append(part)
        t = np.stack(cols, 1).astype(dtype)
        part = np.where(np.isfinite(t), np.array(parts, np.int32)[None, :], -1).astype(np.int32)
        return t, part

    def normal(self, p, part):
        s = self.s
        z = p[:, 2]
        side = np.stack([p[:, 0], p[:, 1], -(s - 1.0) * (1.0 + (s - 1.0) * z)], 1)
        # The cone's apex has no gradient; fall back to the axis there (S13).
        degenerate = ~np.any(side != 0, axis=1)
        side = np.where(degenerate[:, None], np.array([0.0, 0.0, 1.0], p.dtype), side)
        base = np.broadcast_to(np.array([0.0, 0.0, -1.0], p.dtype), p.shape)
        cap = np.broadcast_to(np.array([0.0, 0.0, 1.0], p.dtype), p.shape)
        return np.where((part == 1)[:, None], base, np.where((part == 2)[:, None], cap, side))

    def residual(self, p, part):
        slope = np.sqrt(1.0 + (self.s - 1.0) ** 2)
        side = np.abs(np.hypot(p[:, 0], p[:, 1]) - (1.0 + (self.s - 1.0) * p[:, 2])) / slope
        return np.where(part == 1, np.abs(p[:, 2]), np.where(part == 2, np.abs(p[:, 2] - 1.0), side))


def _tube_reached(c, n, R, r, near2):
    """Whether rays c + s n (c the closest approach, n unit; (m, 3) float64) can meet the torus's
    tube inside its bounding sphere |x|^2 <= near2: (m,) bool. Conservative by TUBE_PAD (R + r)."""
    pad = TUBE_PAD * (R + r)
    rt = r + pad
    rin = R - r - pad
    with np.errstate(invalid="ignore", divide="ignore"):
        h = np.sqrt(np.maximum(near2 - np.einsum("ij,ij->i", c, c), 0.0))
        cy, ny = c[:, 1], n[:, 1]
        flat = ny == 0
        sa = np.where(flat, -h, np.maximum(-h, np.minimum((-rt - cy) / ny, (rt - cy) / ny)))
        sb = np.where(flat, h, np.minimum(h, np.maximum((-rt - cy) / ny, (rt - cy) / ny)))
        ok = np.where(flat, np.abs(cy) <= rt, sa <= sb)
        if rin > 0:
            ra = (c[:, 0] + sa * n[:, 0]) ** 2 + (c[:, 2] + sa * n[:, 2]) ** 2
            rb = (c[:, 0] + sb * n[:, 0]) ** 2 + (c[:, 2] + sb * n[:, 2]) ** 2
            ok &= ~(np.maximum(ra, rb) < rin * rin)
    return ok


class Torus(Shape):
    """Around the y axis: (sqrt(x^2 + z^2) - R)^2 + y^2 = r^2."""

    kind = "torus"
    convex = False

    def __init__(self, major_radius: float = 1.0, minor_radius: float = 0.25):
        self.R = float(major_radius)
        self.r = float(minor_radius)

    def bounds(self):
        R, r = self.R, self.r
        return np.array([-(R + r), -r, -(R + r)]), np.array([R + r, r, R + r])

    @property
    def near2(self) -> float:
        """Squared radius of the bounding sphere that rays must meet, (R + r)^2 padded by 1e-9
        relative (both backends test against this one value)."""
        return (self.R + self.r) ** 2 * (1 + 1e-9)

    def candidates(self, o, d):
        n = len(o)
        out = np.full((n, 4), INF, o.dtype)
        R, r = self.R, self.r
        # Only rays that reach the bounding sphere can hit; the rest stay inf.
        dl = np.sqrt(np.einsum("ij,ij->i", d, d))
        dn = d / dl[:, None]
        # Move the origin to the point of closest approach before forming the
        # quartic (catalogue R2): coefficients stay of unit size far away.
        t_shift = -np.einsum("ij,ij->i", o, dn)
        oc = o + t_shift[:, None] * dn
        near2 = self.near2
        near = np.einsum("ij,ij->i", oc, oc) <= near2
        # ... and that meet the tube's padded shell along their chord of it: the slab
        # |y| <= r, and not only the hole (rho < R - r) while in the slab (rho^2 is
        # convex along a ray, so its ends decide). The rest have no root to find.
        idx = np.nonzero(near)[0]
        idx = idx[_tube_reached(oc[idx].astype(np.float64), dn[idx].astype(np.float64), R, r, near2)]
        if len(idx) == 0:
            return out, np.full((n, 4), -1, np.int32)
        ocn = oc[idx].astype(np.float64)
        dd = dn[idx].astype(np.float64)
        k = np.einsum("ij,ij->i", ocn, ocn) + R * R - r * r
        a = np.einsum("ij,ij->i", ocn, dd)
        dxz = dd[:, 0] ** 2 + dd[:, 2] ** 2
        oxz = ocn[:, 0] * dd[:, 0] + ocn[:, 2] * dd[:, 2]
        pxz = ocn[:, 0] ** 2 + ocn[:, 2] ** 2
        c3 = 4 * a
        c2 = 4 * a * a + 2 * k - 4 * R * R * dxz
        c1 = 4 * a * k - 8 * R * R * oxz
        c0 = k * k - 4 * R * R * pxz
        roots = quartic_roots(c3, c2, c1, c0, BOUND_PAD * (R + r))
        # Convert back: the shift along the unit direction, then the length of d.
        t = (roots + t_shift[idx, None].astype(np.float64)) / dl[idx, None].astype(np.float64)
        out[idx] = t.astype(o.dtype)
        return out, np.where(np.isfinite(out), 0, -1).astype(np.int32)

    def normal(self, p, part):
        rho = np.sqrt(p[:, 0] ** 2 + p[:, 2] ** 2)
        rho = np.where(rho == 0, 1.0, rho)
        ring = np.stack([self.R * p[:, 0] / rho, np.zeros_like(rho), self.R * p[:, 2] / rho], 1)
        return p - ring

    def residual(self, p, part):
        return np.abs(np.hypot(np.hypot(p[:, 0], p[:, 2]) - self.R, p[:, 1]) - self.r)


class Plane(Shape):
    """y = 0, normal +y; the half-space y < 0 is the inside."""

    kind = "plane"
    convex = True

    def bounds(self):
        return np.array([-INF, 0.0, -INF]), np.array([INF, 0.0, INF])

    def candidates(self, o, d):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -o[:, 1] / d[:, 1]
        t = np.where(np.isfinite(t), t, INF)
        return t[:, None], np.where(np.isfinite(t), 0, -1).astype(np.int32)[:, None]

    def intervals(self, o, d):
        t = self.candidates(o, d)[0][:, 0]
        oy, dy = o[:, 1], d[:, 1]
        hit = np.isfinite(t)
        # Rising rays are inside before the crossing, falling rays after it;
        # parallel rays are inside everywhere or nowhere.
        t0 = np.where(hit, np.where(dy > 0, -INF, t), np.where(oy < 0, -INF, INF))
        t1 = np.where(hit, np.where(dy > 0, t, INF), INF)
        p0 = np.where(hit & (dy < 0), 0, -1)
        p1 = np.where(hit & (dy > 0), 0, -1)
        return np.stack([t0, t1], 1), np.stack([p0, p1], 1).astype(np.int32)

    def normal(self, p, part):
        return np.broadcast_to(np.array([0.0, 1.0, 0.0], p.dtype), p.shape).copy()


class Mesh(Shape):
    """Triangles, intersected watertight (Woop, Benthin and Wald 2013)."""

    kind = "mesh"
    convex = False

    def __init__(self, vertices, faces):
        self.vertices = np.asarray(vertices, float)
        self.faces = np.asarray(faces, np.int64)
        tri = self.vertices[self.faces]
        self.v0, self.v1, self.v2 = tri[:, 0], tri[:, 1], tri[:, 2]
        n = np.cross(self.v1 - self.v0, self.v2 - self.v0)
        # Zero-area faces bound nothing and are never hit (S09); the rest keep
        # their indices.
        self.live = np.nonzero(np.any(n != 0, axis=1))[0]
        self.face_normals = n

    def bounds(self):
        return self.vertices.min(0), self.vertices.max(0)

    def _ray_space(self, o, d):
        # Per ray: the dominant axis becomes z, winding kept by swapping x and y.
        n = len(o)
        kz = np.argmax(np.abs(d), axis=1)
        kx = (kz + 1) % 3
        ky = (kx + 1) % 3
        rows = np.arange(n)
        dz = d[rows, kz]
        swap = dz < 0
        kx, ky = np.where(swap, ky, kx), np.where(swap, kx, ky)
        return kx, ky, kz, d[rows, kx] / dz, d[rows, ky] / dz, 1.0 / dz

    def _test(self, o, rs, faces):
        """Rays (with ray-space data ``rs``) against ``faces``: t (r, c), inf where missed."""
        kx, ky, kz, sx, sy, sz = rs
        dt = o.dtype
        comps = []
        for v in (self.v0, self.v1, self.v2):
            rel = v[faces].astype(dt)[None, :, :] - o[:, None, :]  # (r, c, 3)
            vx = np.take_along_axis(rel, kx[:, None, None].repeat(rel.shape[1], 1), 2)[..., 0]
            vy = np.take_along_axis(rel, ky[:, None, None].repeat(rel.shape[1], 1), 2)[..., 0]
            vz = np.take_along_axis(rel, kz[:, None, None].repeat(rel.shape[1], 1), 2)[..., 0]
            comps.append((vx - sx[:, None] * vz, vy - sy[:, None] * vz, sz[:, None] * vz))
        (ax, ay, az), (bx, by, bz), (cx, cy, cz) = comps
        u = cx * by - cy * bx
        v = ax * cy - ay * cx
        w = bx * ay - by * ax
        det = u + v + w
        # Orient every triangle counter-clockwise in ray space, then count a
        # point on an edge or vertex for exactly one triangle of each sheet
        # (the top-left rule): a shared edge is counted once, a silhouette
        # graze opens nothing (S08). Neighbours compute the same edge
        # functions with opposite signs, bit for bit.
        flip = np.where(det < 0, -1.0, 1.0).astype(dt)
        u, v, w = u * flip, v * flip, w * flip
        inside = (_edge_ok(u, (cx - bx) * flip, (cy - by) * flip) & _edge_ok(v, (ax - cx) * flip, (ay - cy) * flip)
                  & _edge_ok(w, (bx - ax) * flip, (by - ay) * flip))
        u, v, w = u * flip, v * flip, w * flip
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (u * az + v * bz + w * cz) / det
        return np.where(inside & (det != 0) & np.isfinite(t), t, INF)

    def _clusters(self):
        # Spatially sorted groups of CLUSTER faces with their boxes: rays test a
        # cluster's triangles only when they meet its box. Built on first use.
        if not hasattr(self, "_cl"):
            live = self.live
            cen = (self.v0[live] + self.v1[live] + self.v2[live]) / 3
            lo, hi = cen.min(0), cen.max(0)
            q = np.clip(((cen - lo) / np.where(hi > lo, hi - lo, 1) * 1023).astype(np.int64), 0, 1023)
            code = np.zeros(len(live), np.int64)
            for bit in range(10):  # Morton order: interleave the bits of the three axes
                for axis in range(3):
                    code |= ((q[:, axis] >> bit) & 1) << (3 * bit + axis)
            order = live[np.argsort(code, kind="stable")]
            groups = [order[i:i + CLUSTER] for i in range(0, len(order), CLUSTER)]
            tri = np.stack([self.v0, self.v1, self.v2], 1)
            clusters = [(g, tri[g].min((0, 1)), tri[g].max((0, 1))) for g in groups]
            # A second level: runs of CLUSTER consecutive clusters (still Morton-coherent).
            self._cl = []
            for i in range(0, len(clusters), CLUSTER):
                run = clusters[i:i + CLUSTER]
                lo = np.min([c[1] for c in run], 0)
                hi = np.max([c[2] for c in run], 0)
                self._cl.append((lo, hi, run))
        return self._cl

    def candidates(self, o, d):
        n = len(o)
        live = self.live
        k = len(live)
        dt = o.dtype
        rs = self._ray_space(o, d)
        if k == 0 or n == 0:
            return np.full((n, 1), INF, dt), np.full((n, 1), -1, np.int32)
        if k <= CLUSTER_MIN:
            # Few triangles: every ray against every triangle, in blocks.
            ts, parts = [], []
            chunk = max(1, min(k, 2_000_000 // max(n, 1)))
            for start in range(0, k, chunk):
                sl = live[start:start + chunk]
                t = self._test(o, rs, sl)
                ts.append(t)
                parts.append(np.where(np.isfinite(t), sl[None, :], -1))
            t = np.concatenate(ts, 1)
            part = np.concatenate(parts, 1).astype(np.int32)
        else:
            # Many triangles: clusters first, triangles only for the rays that meet a cluster's box.
            hit_ray, hit_t, hit_tri = [], [], []

            def meets(rows, lo, hi):
                # Rays that meet the box ahead of them (closed test: a flat cluster is a box of zero width).
                t_near, t_far, _, _ = slab(o[rows], d[rows], lo.astype(dt), hi.astype(dt))
                return rows[(t_near <= t_far) & (t_far >= 0)]

            everyone = np.arange(n)
            for lo2, hi2, run in self._clusters():
                near = meets(everyone, lo2, hi2)
                for faces, lo, hi in run if len(near) else ():
                    rows = meets(near, lo, hi)
                    if len(rows) == 0:
                        continue
                    t = self._test(o[rows], tuple(x[rows] for x in rs), faces)
                    r, c = np.nonzero(np.isfinite(t))
                    hit_ray.append(rows[r])
                    hit_t.append(t[r, c])
                    hit_tri.append(faces[c])
            if not hit_ray:
                return np.full((n, 1), INF, dt), np.full((n, 1), -1, np.int32)
            ray = np.concatenate(hit_ray)
            tt = np.concatenate(hit_t)
            tri = np.concatenate(hit_tri)
            # Scatter the sparse hits into (n, m) columns, in a fixed (ray, triangle) order.
            order = np.lexsort((tri, ray))
            ray, tt, tri = ray[order], tt[order], tri[order]
            counts = np.bincount(ray, minlength=n)
            start = np.concatenate([[0], np.cumsum(counts)[:-1]])
            col = np.arange(len(ray)) - start[ray]
            m = int(counts.max())
            t = np.full((n, m), INF, dt)
            part = np.full((n, m), -1, np.int32)
            t[ray, col] = tt
            part[ray, col] = tri
            return t, part
        # Keep only columns that some ray uses; a mesh usually has few hits per ray.
        hits = np.isfinite(t)
        m = int(hits.sum(1).max()) if n else 0
        if m < t.shape[1]:
            order = np.argsort(~hits, axis=1, kind="stable")[:, :max(m, 1)]
            t = np.take_along_axis(t, order, 1)
            part = np.take_along_axis(part, order, 1)
        return t, part

    def normal(self, p, part):
        return self.face_normals[part].astype(p.dtype)

    def facing(self, d, part):
        nf = self.face_normals[np.maximum(part, 0)].astype(d.dtype)
        f = np.sign(np.einsum("ijk,ik->ij", nf, d)).astype(np.int32)
        return np.where(part >= 0, f, 0)


def _edge_ok(e, ex, ey):
    """Inside an edge: strictly, or exactly on it when it is a top-left edge."""
    top_left = (ey < 0) | ((ey == 0) & (ex > 0))
    return (e > 0) | ((e == 0) & top_left)


def make_shape(node) -> Shape:
    """The object-space primitive of a leaf :class:`~tracer.scene.Node`."""
    kind = node.shape
    if kind == "sphere":
        return Sphere()
    if kind == "cube":
        return Cube()
    if kind == "tapered_cylinder":
        return TaperedCylinder(node.params["s"], node.params["open"])
    if kind == "torus":
        return Torus(node.params["major_radius"], node.params["minor_radius"])
    if kind == "plane":
        return Plane()
    if kind == "mesh":
        return Mesh(node.params["vertices"], node.params["faces"])
    raise ValueError(f"not a primitive: {kind!r}")
