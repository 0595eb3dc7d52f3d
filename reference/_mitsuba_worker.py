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

import numpy as np

_REGISTERED = False


def register_plugins() -> None:
    """Register raycheck's Python plugins with the current Mitsuba variant (idempotent)."""
    global _REGISTERED
    if _REGISTERED:
        return
    import drjit as dr
    import mitsuba as mi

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
    _REGISTERED = True


# ---- Scene building ---------------------------------------------------------------


def _convert(value, jobdir: Path):
    import mitsuba as mi

    if isinstance(value, dict):
        out = {}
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
                ray.maxt = float(maxt[i])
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


OPS = {"aov": op_aov, "direct": op_direct, "oracle": op_oracle, "shadow": op_shadow, "selftest": op_selftest}


def main(argv: list[str]) -> int:
    jobdir = Path(argv[1])
    job = json.loads((jobdir / "job.json").read_text())
    t0 = time.perf_counter()
    import drjit as dr
    import mitsuba as mi

    mi.set_variant(job["variant"])
    register_plugins()
    import_s = time.perf_counter() - t0
    with np.load(jobdir / "in.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    out, meta = OPS[job["op"]](job, jobdir, arrays)
    meta["import_s"] = import_s
    meta["variant"] = mi.variant()
    meta["llvm_version"] = list(dr.detail.llvm_version()) if hasattr(dr.detail, "llvm_version") else None
    np.savez(jobdir / "out.npz", **out)
    (jobdir / "out.json").write_text(json.dumps(meta))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
