"""The tracer as the stability cases call it (:class:`TracerAPI`)."""

from __future__ import annotations

import numpy as np

from ._common import _DT, NotAvailable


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
