"""The Mitsuba worker process: ``python -m reference._mitsuba_worker JOBDIR``.

All Mitsuba work runs here, never in the harness process, so an LLVM abort
(rc 134) or a hang costs one worker, not the harness. :mod:`reference.mitsuba`
writes ``JOBDIR/job.json`` (operation, variant, options, the plain scene
dictionary from :mod:`exporters.mitsuba` with ``filename`` entries relative to
JOBDIR), the meshes as PLY files and ``JOBDIR/in.npz`` (rays, points); the
worker answers with ``JOBDIR/out.npz`` and ``JOBDIR/out.json``.

It also defines ``classicphong``, the unnormalised Phong BSDF of our shading
model (``eval = rho/pi cos(theta_o) + ks/pi max(0, r.wo)**n``, two-sided, zero
for a light on the far side of the surface); :func:`register_plugins`
registers it for anyone loading exported XML by hand.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

_REGISTERED: set[str] = set()  # the variants the plugins are registered with


def register_plugins() -> None:
    """Register raycheck's Python plugins with the current Mitsuba variant (idempotent)."""
    import drjit as dr
    import mitsuba as mi

    if mi.variant() in _REGISTERED:
        return

    class ClassicPhong(mi.BSDF):
        """rho/pi cos + ks/pi max(0, R.L)^n, on the side the viewer is on."""

        def __init__(self, props):
            mi.BSDF.__init__(self, props)
            rho = props.get("reflectance", 0.5)
            # An {'type': 'rgb'} entry arrives as a colour; a texture plugin as a texture.
            self.m_texture = rho if hasattr(rho, "eval") else None
            if self.m_texture is None:
                self.m_rho = mi.Color3f(rho) if not isinstance(rho, (int, float)) else mi.Color3f(float(rho))
            self.m_specular = float(props.get("specular", 0.0))
            self.m_exponent = float(props.get("exponent", 40.0))
            flags = (mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.GlossyReflection
                     | mi.BSDFFlags.FrontSide | mi.BSDFFlags.BackSide)
            self.m_components = [flags]
            self.m_flags = flags

        def _value(self, si, wo, active):
            cos_i = mi.Frame3f.cos_theta(si.wi)
            cos_o = mi.Frame3f.cos_theta(wo)
            valid = active & (cos_i * cos_o > 0)
            # Mirror of the viewing direction about the normal, dotted with the light direction.
            r_dot_l = -si.wi.x * wo.x - si.wi.y * wo.y + si.wi.z * wo.z
            spec = dr.power(dr.maximum(r_dot_l, 0.0), self.m_exponent) * (self.m_specular / math.pi)
            rho = self._rho(si, valid)
            value = rho * (dr.abs(cos_o) / math.pi) + spec
            return dr.select(valid, value, 0.0)

        def _rho(self, si, active):
            return self.m_texture.eval(si, active) if self.m_texture is not None else self.m_rho

        def _pdf(self, si, wo, active):
            cos_i = mi.Frame3f.cos_theta(si.wi)
            cos_o = mi.Frame3f.cos_theta(wo)
            valid = active & (cos_i * cos_o > 0)
            return dr.select(valid, dr.abs(cos_o) / math.pi, 0.0)

        def sample(self, ctx, si, sample1, sample2, active=True):
            cos_i = mi.Frame3f.cos_theta(si.wi)
            wo = mi.warp.square_to_cosine_hemisphere(sample2)
            wo = mi.Vector3f(wo.x, wo.y, dr.select(cos_i < 0, -wo.z, wo.z))
            bs = mi.BSDFSample3f()
            bs.wo = wo
            bs.pdf = self._pdf(si, wo, active)
            bs.eta = 1.0
            bs.sampled_type = mi.UInt32(+mi.BSDFFlags.DiffuseReflection)
            bs.sampled_component = mi.UInt32(0)
            value = self._value(si, wo, active)
            return bs, dr.select(bs.pdf > 0, value / dr.maximum(bs.pdf, 1e-30), 0.0)

        def eval(self, ctx, si, wo, active=True):
            return self._value(si, wo, active)

        def pdf(self, ctx, si, wo, active=True):
            return self._pdf(si, wo, active)

        def eval_pdf(self, ctx, si, wo, active=True):
            return self._value(si, wo, active), self._pdf(si, wo, active)

        def eval_diffuse_reflectance(self, si, active=True):
            return self._rho(si, active)

        def traverse(self, callback):
            pass

        def to_string(self):
            return f"ClassicPhong[specular={self.m_specular}, exponent={self.m_exponent}]"

    mi.register_bsdf("classicphong", lambda props: ClassicPhong(props))
    _REGISTERED.add(str(mi.variant()))


# ---- Scene building ---------------------------------------------------------------


def _convert(value, jobdir: Path):
    import mitsuba as mi

    if isinstance(value, dict):
        out: dict[str, Any] = {}
        for k, v in value.items():
            if k == "to_world":
                out[k] = mi.ScalarTransform4f(np.asarray(v, float).tolist())
            elif k == "filename":
                out[k] = str(jobdir / v)
            else:
                out[k] = _convert(v, jobdir)
        return out
    if isinstance(value, list):
        return [_convert(v, jobdir) for v in value]
    return value


def _without_emitters(sd: dict, keep: str | None) -> dict:
    return {k: v for k, v in sd.items()
            if not (isinstance(v, dict) and v.get("type") == "point" and k != keep)}


def load_scene(sd: dict, jobdir: Path):
    import mitsuba as mi

    return mi.load_dict(_convert(sd, jobdir), optimize=False)  # no merging: one shape per key


def shape_table(scene, variant: str):
    """Shape keys in ``scene.shapes()`` order and a lookup from the shape AOV value to that order."""
    import drjit as dr
    import mitsuba as mi

    keys = [s.id() for s in scene.shapes()]
    if variant.startswith("scalar"):
        ids = np.arange(1, len(keys) + 1, dtype=np.int64)  # 1 + index; 0 = miss
    else:
        ids = np.array(dr.reinterpret_array(mi.UInt32, scene.shapes_dr()), dtype=np.int64)  # registry IDs
    lut = {int(r): i for i, r in enumerate(ids)}
    return keys, lut


def _map_ids(values: np.ndarray, lut: dict) -> np.ndarray:
    """Shape AOV values (or registry IDs) to positions in ``scene.shapes()``; -1 for anything else."""
    v = np.rint(np.asarray(values, np.float64)).astype(np.int64)
    table = np.full(max(lut, default=0) + 2, -1, np.int64)
    for reg, pos in lut.items():
        table[reg] = pos
    ok = (v >= 0) & (v < len(table))
    return np.where(ok, table[np.clip(v, 0, len(table) - 1)], -1)


def _render(scene, spp: int) -> tuple[np.ndarray, float]:
    import mitsuba as mi

    t0 = time.perf_counter()
    img = np.array(mi.render(scene, spp=spp), dtype=np.float32)
    return img, time.perf_counter() - t0


# ---- Operations ---------------------------------------------------------------------


def op_aov(job: dict, jobdir: Path, arrays: dict) -> tuple[dict, dict]:
    sd = dict(job["scene"])
    sensor = json.loads(json.dumps(sd["sensor"]))
    sensor["film"]["pixel_format"] = "rgb"
    sd["sensor"] = sensor
    sd["integrator"] = {"type": "aov", "aovs": "pp:position,dd:depth,nn:geo_normal,sn:sh_normal,ii:shape_index"}
    t0 = time.perf_counter()
    scene = load_scene(_without_emitters(sd, None), jobdir)
    load_s = time.perf_counter() - t0
    keys, lut = shape_table(scene, job["variant"])
    img, render_s = _render(scene, 1)
    if img.shape[-1] != 11:
        raise RuntimeError(f"unexpected AOV channel count {img.shape[-1]}")
    out = {"P": img[..., 0:3], "depth": img[..., 3], "N": img[..., 4:7], "Ns": img[..., 7:10],
           "shape": _map_ids(img[..., 10], lut)}
    return out, {"shape_keys": keys, "load_s": load_s, "render_s": render_s}


def op_direct(job: dict, jobdir: Path, arrays: dict) -> tuple[dict, dict]:
    sd = job["scene"]
    spp = int(job["options"]["spp"])
    lights = job["options"]["lights"]
    out: dict = {}
    times = []
    load_s = 0.0
    for key in lights:
        one = _without_emitters(sd, key)
        one["integrator"] = {"type": "aov", "aovs": "pp:position",
                             "img": {"type": "direct", "emitter_samples": 1, "bsdf_samples": 0}}
        t0 = time.perf_counter()
        scene = load_scene(one, jobdir)
        load_s += time.perf_counter() - t0
        img, dt = _render(scene, spp)
        times.append(dt)
        out[f"L_{key}"] = img[..., 0:3]
        out[f"P_{key}"] = img[..., 4:7]
    # Ambient pass: every BSDF replaced by diffuse(k_a alpha C); its albedo AOV is that colour.
    amb = _without_emitters(sd, None)
    albedo = job["options"]["ambient_albedo"]  # already divided by the ambient scale
    for key, entry in list(amb.items()):
        if isinstance(entry, dict) and key in albedo:
            amb[key] = dict(entry, bsdf={"type": "diffuse", "reflectance": {"type": "rgb", "value": albedo[key]}})
    amb["integrator"] = {"type": "aov", "aovs": "aa:albedo", "img": {"type": "direct"}}
    t0 = time.perf_counter()
    scene = load_scene(amb, jobdir)
    load_s += time.perf_counter() - t0
    img, dt = _render(scene, spp)
    out["albedo"] = img[..., 4:7]
    out["alpha"] = img[..., 3]
    return out, {"light_s": times, "ambient_s": dt, "load_s": load_s, "render_s": sum(times) + dt}


def _rays(mi, dr, o: np.ndarray, d: np.ndarray):
    return mi.Ray3f(mi.Point3f(*(mi.Float(np.ascontiguousarray(o[:, i], np.float32)) for i in range(3))),
                    mi.Vector3f(*(mi.Float(np.ascontiguousarray(d[:, i], np.float32)) for i in range(3))))


def op_oracle(job: dict, jobdir: Path, arrays: dict) -> tuple[dict, dict]:
    import drjit as dr
    import mitsuba as mi

    t0 = time.perf_counter()
    if "xml" in job:
        scene = mi.load_file(str(jobdir / job["xml"]), optimize=False)
    else:
        scene = load_scene(_without_emitters(job["scene"], None), jobdir)
    load_s = time.perf_counter() - t0
    keys, lut = shape_table(scene, job["variant"])
    key_pos = {k: i for i, k in enumerate(keys)}
    o = arrays["origins"].astype(np.float64)
    d = arrays["directions"].astype(np.float64)
    n = len(o)
    t = np.full(n, np.inf)
    P = np.zeros((n, 3))
    N = np.zeros((n, 3))
    Ns = np.zeros((n, 3))
    shape = np.full(n, -1, np.int64)
    trace_s = 0.0
    t0 = time.perf_counter()
    if job["variant"].startswith("scalar"):
        for i in range(n):
            si = scene.ray_intersect(mi.Ray3f(mi.Point3f(*o[i].tolist()), mi.Vector3f(*d[i].tolist())))
            if si.is_valid():
                t[i] = si.t
                P[i] = list(si.p)
                N[i] = list(si.n)
                Ns[i] = list(si.sh_frame.n)
                shape[i] = key_pos[si.shape.id()]
        trace_s = time.perf_counter() - t0
    else:
        batch = int(job["options"].get("batch", 1 << 22))
        for s in range(0, n, batch):
            sl = slice(s, min(n, s + batch))
            t1 = time.perf_counter()
            si = scene.ray_intersect(_rays(mi, dr, o[sl], d[sl]))
            valid_dr = si.is_valid()
            reg_dr = dr.reinterpret_array(mi.UInt32, si.shape)
            dr.eval(si.t, si.p, si.n, si.sh_frame.n, valid_dr, reg_dr)  # one kernel, not one per field
            dr.sync_thread()
            trace_s += time.perf_counter() - t1
            valid = np.array(valid_dr, bool)
            tt = np.array(si.t, np.float64)
            t[sl] = np.where(valid, tt, np.inf)
            P[sl] = np.array(si.p, np.float64).T
            N[sl] = np.array(si.n, np.float64).T
            Ns[sl] = np.array(si.sh_frame.n, np.float64).T
            reg = np.array(reg_dr, np.int64)
            shape[sl] = np.where(valid, _map_ids(reg, lut), -1)
    return ({"t": t, "P": P, "N": N, "Ns": Ns, "shape": shape},
            {"shape_keys": keys, "load_s": load_s, "trace_s": trace_s, "oracle_s": time.perf_counter() - t0})


def op_shadow(job: dict, jobdir: Path, arrays: dict) -> tuple[dict, dict]:
    import drjit as dr
    import mitsuba as mi

    t0 = time.perf_counter()
    scene = load_scene(_without_emitters(job["scene"], None), jobdir)
    load_s = time.perf_counter() - t0
    pts = arrays["points"].astype(np.float64)
    lights = arrays["lights"].astype(np.float64)
    normals = arrays["normals"].astype(np.float64) if "normals" in arrays else None
    ray_eps = float(mi.math.RayEpsilon)
    shadow_eps = float(mi.math.ShadowEpsilon)
    n, L = len(pts), len(lights)
    occluded = np.zeros((n, L), bool)
    trace_s = 0.0
    t0 = time.perf_counter()
    scalar = job["variant"].startswith("scalar")
    for j in range(L):
        to = lights[j] - pts
        dist = np.linalg.norm(to, axis=1)
        d = to / np.maximum(dist, 1e-300)[:, None]
        scale_eps = (1.0 + np.max(np.abs(pts), axis=1)) * ray_eps
        if normals is not None:
            # spawn_ray_to's rule: offset along the normal, to the side the light is on.
            side = np.sign(np.einsum("ij,ij->i", normals, d))
            side[side == 0] = 1.0
            o = pts + normals * (side * scale_eps)[:, None]
        else:
            o = pts + d * scale_eps[:, None]
        seg = lights[j] - o
        maxt = np.linalg.norm(seg, axis=1) * (1.0 - shadow_eps)
        dd = seg / np.maximum(np.linalg.norm(seg, axis=1), 1e-300)[:, None]
        if scalar:
            for i in range(n):
                ray = mi.Ray3f(mi.Point3f(*o[i].tolist()), mi.Vector3f(*dd[i].tolist()))
                ray.maxt = float(maxt[i])  # type: ignore[assignment]  # the stub says drjit Float; a float converts
                occluded[i, j] = bool(scene.ray_test(ray))
        else:
            t1 = time.perf_counter()
            ray = _rays(mi, dr, o, dd)
            ray.maxt = mi.Float(maxt.astype(np.float32))
            hit = scene.ray_test(ray)
            dr.eval(hit)
            dr.sync_thread()
            trace_s += time.perf_counter() - t1
            occluded[:, j] = np.array(hit, bool)
    if scalar:
        trace_s = time.perf_counter() - t0
    return {"occluded": occluded}, {"load_s": load_s, "trace_s": trace_s, "oracle_s": time.perf_counter() - t0}


def op_selftest(job: dict, jobdir: Path, arrays: dict) -> tuple[dict, dict]:
    """The variant probe's kernel (NaN-propagating min/max), inside a worker: LLVM 15 aborts on it."""
    import drjit as dr
    import mitsuba as mi

    x = mi.Float([1.0, 3.0, float("nan")]) if not job["variant"].startswith("scalar") else mi.Float(1.0)
    lo, hi = dr.minimum(x, 2.0), dr.maximum(x, 2.0)
    dr.eval(lo, hi)
    return {"lo": np.array(lo, np.float64).ravel(), "hi": np.array(hi, np.float64).ravel()}, {}


# ---- The Whitted light tree ----------------------------------------------------------
#
# A deterministic Whitted integrator over Mitsuba's own geometry: every ray of the tree is
# intersected by ``scene.ray_intersect`` and every shadow feeler by ``ray_test`` (or, for
# filtered shadows, by successive intersections), camera rays come from the exported sensor
# at pixel centres, and the shading is our model (ambient, Phong per light, reflection,
# refraction with TIR, adaptive depth control) evaluated in float64 from a side table of
# materials per shape. The tree is followed as a wavefront: each generation of rays is one
# batch, so the llvm variant compiles a handful of kernels whatever the depth.

NL_MIN = 1e-10  # a light is skipped where N.L < 1e-10 (as our tracer and POV-Ray)
MAX_SHADOW_CROSSINGS = 64
MAX_CONTINUATIONS = 64
_MATERIAL_FIELDS = ("ambient", "diffuse", "specular", "shininess", "reflect", "transmit", "ior")


class _Geometry:
    """Batched ``ray_intersect`` / ``ray_test`` in either variant, numpy in and out (float64)."""

    def __init__(self, scene, variant: str, lut: dict, keys: list):
        self.scene = scene
        self.scalar = variant.startswith("scalar")
        self.lut = lut
        self.key_pos = {k: i for i, k in enumerate(keys)}
        self.trace_s = 0.0

    def intersect(self, o: np.ndarray, d: np.ndarray, maxt: np.ndarray | None = None) -> dict:
        """Nearest hits: ``t`` (inf on a miss), ``p``, ``n`` (geometric), ``ns`` (shading), ``shape`` (-1 on a miss)."""
        import drjit as dr
        import mitsuba as mi

        n = len(o)
        out = {"t": np.full(n, np.inf), "p": np.zeros((n, 3)), "n": np.zeros((n, 3)), "ns": np.zeros((n, 3)),
               "shape": np.full(n, -1, np.int64)}
        if n == 0:
            return out
        t0 = time.perf_counter()
        if self.scalar:
            for i in range(n):
                ray = mi.Ray3f(mi.Point3f(*o[i].tolist()), mi.Vector3f(*d[i].tolist()))
                if maxt is not None:
                    ray.maxt = float(maxt[i])  # type: ignore[assignment]  # the stub says drjit Float; a float converts
                si = self.scene.ray_intersect(ray)
                if si.is_valid():
                    out["t"][i] = si.t
                    out["p"][i] = list(si.p)
                    out["n"][i] = list(si.n)
                    out["ns"][i] = list(si.sh_frame.n)
                    out["shape"][i] = self.key_pos[si.shape.id()]
        else:
            ray = _rays(mi, dr, o, d)
            if maxt is not None:
                ray.maxt = mi.Float(np.ascontiguousarray(maxt, np.float32))
            si = self.scene.ray_intersect(ray)
            valid_dr = si.is_valid()
            reg_dr = dr.reinterpret_array(mi.UInt32, si.shape)
            dr.eval(si.t, si.p, si.n, si.sh_frame.n, valid_dr, reg_dr)
            valid = np.array(valid_dr, bool)
            out["t"] = np.where(valid, np.array(si.t, np.float64), np.inf)
            out["p"] = np.array(si.p, np.float64).T
            out["n"] = np.array(si.n, np.float64).T
            out["ns"] = np.array(si.sh_frame.n, np.float64).T
            out["shape"] = np.where(valid, _map_ids(np.array(reg_dr, np.int64), self.lut), -1)
        self.trace_s += time.perf_counter() - t0
        return out

    def occluded(self, o: np.ndarray, d: np.ndarray, maxt: np.ndarray) -> np.ndarray:
        import drjit as dr
        import mitsuba as mi

        if len(o) == 0:
            return np.zeros(0, bool)
        t0 = time.perf_counter()
        if self.scalar:
            res = np.zeros(len(o), bool)
            for i in range(len(o)):
                ray = mi.Ray3f(mi.Point3f(*o[i].tolist()), mi.Vector3f(*d[i].tolist()))
                ray.maxt = float(maxt[i])  # type: ignore[assignment]  # the stub says drjit Float; a float converts
                res[i] = bool(self.scene.ray_test(ray))
        else:
            ray = _rays(mi, dr, o, d)
            ray.maxt = mi.Float(np.ascontiguousarray(maxt, np.float32))
            hit = self.scene.ray_test(ray)
            dr.eval(hit)
            res = np.array(hit, bool)
        self.trace_s += time.perf_counter() - t0
        return res


def _camera_rays(scene, variant: str) -> tuple[np.ndarray, np.ndarray]:
    """The exported sensor's rays through pixel centres, row-major from the top row: (o, d), (rows*cols, 3)."""
    import drjit as dr
    import mitsuba as mi

    sensor = scene.sensors()[0]
    nc, nr = (int(x) for x in sensor.film().size())
    rows, cols = np.mgrid[0:nr, 0:nc]
    u = ((cols.ravel() + 0.5) / nc).astype(np.float64)
    v = ((rows.ravel() + 0.5) / nr).astype(np.float64)
    if variant.startswith("scalar"):
        o = np.zeros((len(u), 3))
        d = np.zeros((len(u), 3))
        for i in range(len(u)):
            ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(float(u[i]), float(v[i])), mi.Point2f(0.5, 0.5))
            o[i] = list(ray.o)
            d[i] = list(ray.d)
        return o, d
    ray, _ = sensor.sample_ray(mi.Float(0.0), mi.Float(0.5), mi.Point2f(mi.Float(u.astype(np.float32)),
                                                                        mi.Float(v.astype(np.float32))),
                               mi.Point2f(0.5, 0.5))
    dr.eval(ray.o, ray.d)
    return np.array(ray.o, np.float64).T, np.array(ray.d, np.float64).T


def _offset(p: np.ndarray, n: np.ndarray, d: np.ndarray, rel: float) -> np.ndarray:
    """Origins of rays leaving ``p`` along ``d``: ``rel (1 + max|p|)`` along the normal, on ``d``'s side."""
    side = np.where(np.einsum("ij,ij->i", n, d) >= 0, 1.0, -1.0)
    return p + n * (side * rel * (1.0 + np.max(np.abs(p), axis=1)))[:, None]


def op_whitted(job: dict, jobdir: Path, arrays: dict) -> tuple[dict, dict]:
    """RGB of the Whitted light tree at pixel centres, (rows, cols, 3) float64."""
    o_ = job["options"]
    t0 = time.perf_counter()
    scene = load_scene(_without_emitters(job["scene"], None), jobdir)
    load_s = time.perf_counter() - t0
    keys, lut = shape_table(scene, job["variant"])
    geo = _Geometry(scene, job["variant"], lut, keys)
    # The side table: one row per shape in scene.shapes() order, the last row for a miss.
    mats = o_["materials"]
    missing = [k for k in keys if k not in mats]
    if missing:
        raise RuntimeError(f"no material recorded for shape keys {missing[:5]}")
    colour = np.array([mats[k]["color"] for k in keys] + [[0.0, 0.0, 0.0]], np.float64)
    table = {f: np.array([float(mats[k][f]) for k in keys] + [0.0], np.float64) for f in _MATERIAL_FIELDS}
    lights = [(np.asarray(l["position"], float), np.asarray(l["color"], float), l["falloff"] == "inverse_square")
              for l in o_["lights"]]
    ambient = np.asarray(o_["ambient_light"], float)
    background = np.asarray(o_["background"], float)
    max_depth = int(o_["max_depth"])
    bailout = float(o_["adc_bailout"])
    rel = float(o_["offset"])
    filtered = bool(o_["transparent_shadows"])
    sensor_film = scene.sensors()[0].film().size()
    nc, nr = int(sensor_film[0]), int(sensor_film[1])
    img = np.zeros((nr * nc, 3))
    o, d = _camera_rays(scene, job["variant"])
    d = d / np.linalg.norm(d, axis=1)[:, None]
    # One generation: rays with their pixel, multiplier (the product of kr / kt factors that
    # scales what they bring back), adaptive-depth weight, depth and ior-1 continuation count.
    gen = {"o": o, "d": d, "pix": np.arange(len(o)), "mult": np.ones(len(o)), "w": np.ones(len(o)),
           "depth": np.ones(len(o), np.int64), "cont": np.zeros(len(o), np.int64)}
    generations, rays = 0, 0
    t1 = time.perf_counter()
    while len(gen["o"]):
        generations += 1
        rays += len(gen["o"])
        nxt: dict[str, list] = {k: [] for k in gen}
        h = geo.intersect(gen["o"], gen["d"])
        hit = h["shape"] >= 0
        np.add.at(img, gen["pix"][~hit], gen["mult"][~hit, None] * background)
        sel = np.nonzero(hit)[0]
        if len(sel) == 0:
            break
        D = gen["d"][sel]
        p = h["p"][sel]
        ng = h["n"][sel]
        ns = h["ns"][sel]
        row = h["shape"][sel]
        C = colour[row]
        ka, kd, ks, shin, kr, kt, ior = (table[f][row] for f in _MATERIAL_FIELDS)
        alpha = 1.0 - kt
        cos_out = np.einsum("ij,ij->i", ns, D)
        N = np.where((cos_out > 0)[:, None], -ns, ns)  # facing the ray
        I = (alpha * ka)[:, None] * C * ambient
        Dn = D - 2.0 * np.einsum("ij,ij->i", D, N)[:, None] * N
        for q, lc, inv_sq in lights:
            L = q - p
            dist = np.linalg.norm(L, axis=1)
            Lh = L / np.maximum(dist, 1e-300)[:, None]
            nl = np.einsum("ij,ij->i", N, Lh)
            facing = nl >= NL_MIN
            s = facing.astype(float)
            j = np.nonzero(facing & ((kd > 0) | (ks > 0)))[0]
            if len(j):
                s[j] = _feeler(geo, _offset(p[j], ng[j], Lh[j], rel), q, table["transmit"], filtered=filtered,
                                 rel=rel)
            lcs = lc[None, :] * s[:, None]
            if inv_sq:
                lcs = lcs / (dist * dist)[:, None]
            I += np.where(facing, kd * nl, 0.0)[:, None] * alpha[:, None] * C * lcs
            c = np.einsum("ij,ij->i", Dn, Lh)
            spec = np.zeros(len(sel))
            hl = np.nonzero(facing & (c > 0) & (ks > 0))[0]
            with np.errstate(over="ignore", under="ignore"):
                spec[hl] = ks[hl] * np.power(c[hl], shin[hl])
            I += spec[:, None] * lcs
        np.add.at(img, gen["pix"][sel], gen["mult"][sel, None] * I)
        # Children: refraction (continuation at ior 1, TIR), then reflection, as our tracer.
        w, m, dep, cont, pix = gen["w"][sel], gen["mult"][sel], gen["depth"][sel], gen["cont"][sel], gen["pix"][sel]

        def spawn(j, dirs, *, mult, weight, depth, conts):
            keep = (weight >= bailout) & (depth <= max_depth)
            j = j[keep]
            if len(j) == 0:
                return
            nxt["o"].append(_offset(p[j], ng[j], dirs[keep], rel))
            nxt["d"].append(dirs[keep])
            nxt["pix"].append(pix[j])
            nxt["mult"].append(mult[keep])
            nxt["w"].append(weight[keep])
            nxt["depth"].append(depth[keep])
            nxt["cont"].append(conts[keep])

        tir = np.zeros(len(sel), bool)
        tr = np.nonzero((kt > 0) & (kt > bailout))[0]
        if len(tr):
            entering = cos_out[tr] < 0
            eta = np.where(entering, 1.0 / ior[tr], ior[tr])
            straight = ior[tr] == 1.0
            Dt, Nt = D[tr], N[tr]
            cc = -np.einsum("ij,ij->i", Dt, Nt)
            k = 1.0 + eta * eta * (cc * cc - 1.0)
            tir_here = (k < 0) & ~straight
            tir[tr] = tir_here
            T = eta[:, None] * Dt + (eta * cc - np.sqrt(np.maximum(k, 0.0)))[:, None] * Nt
            T = T / np.linalg.norm(T, axis=1)[:, None]
            T = np.where(straight[:, None], Dt, T)
            go = ~tir_here & ~(straight & (cont[tr] >= MAX_CONTINUATIONS))
            a = go & straight
            spawn(tr[a], T[a], mult=m[tr[a]] * kt[tr[a]], weight=w[tr[a]] * kt[tr[a]], depth=dep[tr[a]],
                  conts=cont[tr[a]] + 1)
            b = go & ~straight
            spawn(tr[b], T[b], mult=m[tr[b]] * kt[tr[b]], weight=w[tr[b]] * kt[tr[b]], depth=dep[tr[b]] + 1,
                  conts=cont[tr[b]])
            jt = tr[tir_here]
            spawn(jt, Dn[jt], mult=m[jt], weight=w[jt] * kt[jt], depth=dep[jt] + 1, conts=cont[jt])  # TIR: unfiltered
        jr = np.nonzero((kr > 0) & ~tir)[0]
        spawn(jr, Dn[jr], mult=m[jr] * kr[jr], weight=w[jr] * kr[jr], depth=dep[jr] + 1, conts=cont[jr])
        gen = {k: (np.concatenate(v) if v else np.zeros((0, 3) if k in ("o", "d") else 0,
                                                       np.int64 if k in ("pix", "depth", "cont") else float))
               for k, v in nxt.items()}
    walk_s = time.perf_counter() - t1
    return ({"rgb": img.reshape(nr, nc, 3)},
            {"load_s": load_s, "trace_s": geo.trace_s, "render_s": walk_s, "generations": generations,
             "rays": rays, "shape_keys": keys})


def _feeler(geo: _Geometry, o: np.ndarray, q: np.ndarray, transmit: np.ndarray, *, filtered: bool,
            rel: float) -> np.ndarray:
    """Light (n,) in [0, 1] reaching the light at ``q`` from origins ``o``: binary, or filtered by transmit.

    Feelers are unit directions with ``maxt`` just short of the light: Mitsuba's
    ``Ray3f.d`` must be normalised (with the segment itself as direction, t = 1 at
    the light, ``ray_intersect`` reported sphere hits far from the sphere on long
    grazing feelers: floor points 300-1800 units away came back shadowed).
    """

    def towards(origins):
        seg = q[None, :] - origins
        dist = np.linalg.norm(seg, axis=1)
        return seg / np.maximum(dist, 1e-300)[:, None], dist * (1.0 - 1e-6)

    dd, maxt = towards(o)
    if not filtered:
        return np.where(geo.occluded(o, dd, maxt), 0.0, 1.0)
    s = np.ones(len(o))
    active = np.arange(len(o))
    oo = o
    for _ in range(MAX_SHADOW_CROSSINGS):
        if len(active) == 0:
            break
        h = geo.intersect(oo, dd, maxt)
        hit = h["shape"] >= 0
        k = np.where(hit, transmit[np.where(hit, h["shape"], -1)], 1.0)
        s[active[hit]] *= k[hit]
        go = hit & (k > 0)
        if not go.any():
            break
        active = active[go]
        oo = _offset(h["p"][go], h["n"][go], dd[go], rel)
        dd, maxt = towards(oo)
    return s


OPS = {"aov": op_aov, "direct": op_direct, "oracle": op_oracle, "shadow": op_shadow, "selftest": op_selftest,
       "whitted": op_whitted}


def run_job(jobdir: Path) -> None:
    """One job: ``job.json`` and ``in.npz`` in ``jobdir`` -> ``out.npz`` and ``out.json`` there."""
    job = json.loads((jobdir / "job.json").read_text())
    t0 = time.perf_counter()
    import drjit as dr
    import mitsuba as mi

    if mi.variant() != job["variant"]:
        mi.set_variant(job["variant"])
    register_plugins()  # once per variant
    import_s = time.perf_counter() - t0
    with np.load(jobdir / "in.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    out, meta = OPS[job["op"]](job, jobdir, arrays)
    meta["import_s"] = import_s
    meta["variant"] = mi.variant()
    meta["llvm_version"] = list(dr.detail.llvm_version()) if hasattr(dr.detail, "llvm_version") else None
    np.savez(jobdir / "out.npz", **out)
    (jobdir / "out.json").write_text(json.dumps(meta))


def serve() -> int:
    """``--serve``: run the jobs whose folders arrive on stdin, one line each, answering ``ok`` or
    ``error`` on a line of its own (the traceback in the job folder's ``error.txt``).

    The protocol has the original stdout to itself: file descriptor 1 is pointed at stderr, so
    whatever Mitsuba, Dr.Jit or an operation prints cannot be mistaken for an answer.
    """
    import traceback

    answers = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    for line in sys.stdin:
        jobdir = Path(line.rstrip("\n"))
        try:
            run_job(jobdir)
        except Exception:
            try:
                (jobdir / "error.txt").write_text(traceback.format_exc())
            except OSError:
                pass
            answers.write("error\n")
        else:
            answers.write("ok\n")
    return 0


def main(argv: list[str]) -> int:
    if argv[1:] == ["--serve"]:
        return serve()
    run_job(Path(argv[1]))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
