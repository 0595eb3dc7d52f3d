"""Mitsuba 3 as a reference: variant choice, renders and ray-level oracles.

Nothing here imports Mitsuba or Dr.Jit. Every Mitsuba call runs in a worker
process (:mod:`reference._mitsuba_worker`) that exchanges numpy arrays through
``.npz`` files in a temporary folder, under a timeout, so that an LLVM abort
or a hang fails one call with :class:`~tracer.errors.ReferenceFailed` instead
of killing the harness.

The worker is kept for the next call (:class:`_Server`): starting one (Python,
Dr.Jit, Mitsuba, the variant, the plugins) costs about 1 s of CPU and 2 s of
wall time, several times the work of a small scene's call, and a suite makes a
few calls per scene. One persistent worker per process and environment takes
the calls one at a time; a call that finds it busy (references run in threads)
starts a one-shot worker, as every call did before. A worker that crashes,
hangs past a call's timeout or has served :data:`SERVER_JOBS` calls is killed
and replaced at the next call. ``RAYCHECK_MITSUBA_WORKER=fresh`` gives every
call a one-shot worker.

Variant choice (:func:`select_variant`): Dr.Jit's LLVM backend needs LLVM >= 15,
and LLVM 15 itself aborts the process on the first kernel that uses
``dr.minimum``/``dr.maximum`` (it cannot lower ``llvm.minimum``). So we point
``DRJIT_LIBLLVM_PATH`` at the newest ``libLLVM`` on the machine, run a probe
(set ``llvm_ad_rgb``, ``dr.minimum``/``dr.maximum`` on ``mi.Float``, one
``ray_intersect``) in a subprocess, and fall back to ``scalar_rgb``, which
never JIT-compiles.

Results are cached on disk (:mod:`reference.cache`) under a key made of the
exported scene (canonical JSON, mesh arrays by hash), the options, the
Mitsuba/Dr.Jit versions and the variant.
"""

from __future__ import annotations

import glob
import hashlib
import importlib.metadata
import importlib.util
import json
import math
import os
import platform
import re
import subprocess
import sys
import time
import weakref
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from raycheck.exporters import mitsuba as mx
from raycheck.tracer import procs
from raycheck.tracer.errors import ReferenceMissing
from raycheck.tracer.scene import Scene

from . import cache
from .mitsuba_workers import _SERVERS, _WORKER_LIMITS, SERVER_JOBS, _close_servers, run_job  # noqa: F401 (tests)
from .render_result import RenderResult

__all__ = [
    "ReferenceRender",
    "select_variant",
    "available",
    "version",
    "find_libllvm",
    "export",
    "render_aov",
    "render_direct",
    "render_whitted",
    "ray_oracle",
    "shadow_oracle",
    "INSTALL_HINT",
]

INSTALL_HINT = ("install it with `.venv/bin/pip install mitsuba==3.9.1 drjit==1.5.0` (and `apt-get install "
                "libllvm19` for the fast llvm_ad_rgb variant)")
LLVM_VARIANT = "llvm_ad_rgb"
SCALAR_VARIANT = "scalar_rgb"
PROBE_TIMEOUT = 120.0
DEFAULT_TIMEOUT = 300.0
_LIB_DIRS = ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib/wsl/lib", "/usr/lib64", "/usr/lib")
_VARIANTS: dict = {}  # per-process decision, by (libLLVM path probed, RAYCHECK_MITSUBA_VARIANT)


@dataclass(kw_only=True)
class ReferenceRender(RenderResult):
    """A shaded reference image and how it was made (the shared fields: :class:`reference.render_result.RenderResult`).

    Attributes
    ----------
    frame : dict
        ``R``, ``G``, ``B`` (float64, (rows, cols)), the layout of :mod:`tracer.imageio`.
    wall_time : float
        Seconds for the whole call, worker start and scene loads included
        (on a cache hit: the time of the call that filled the cache).
    trace_time : float
        Sum of the ``mi.render`` calls (one per light, plus the ambient pass).
    load_time : float
        Sum of the ``mi.load_dict`` calls.
    light_times : list of float
        ``mi.render`` time per light.
    mismatches : list of str
        What the export cannot express (the falloff note is dropped where the
        per-pixel correction made it exact).
    cached : bool
        Whether it came from the reference cache (also readable as ``cache_hit``).
    """

    variant: str
    spp: int
    load_time: float = 0.0
    light_times: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    renderer: str = "mitsuba"

    @property
    def cache_hit(self) -> bool:
        """``cached`` under its earlier Mitsuba name."""
        return self.cached


# ---- Variant ---------------------------------------------------------------------


def find_libllvm() -> tuple[str | None, int]:
    """The newest ``libLLVM`` shared library on this machine: (path, major version), or (None, -1)."""
    best: tuple[int, int, str] | None = None
    for d in _LIB_DIRS:
        for p in glob.glob(os.path.join(d, "libLLVM*.so*")):
            m = re.match(r"libLLVM(?:-(\d+)(?:\.\d+)*\.so(?:\.\d+)*|\.so\.(\d+)(?:\.\d+)*)$", os.path.basename(p))
            if not m:
                continue
            major = int(m.group(1) or m.group(2))
            key = (major, 0 if os.path.islink(p) else 1, p)
            if best is None or key > best:
                best = key
    return (best[2], best[0]) if best else (None, -1)


_PROBE = r"""
import sys
import drjit as dr
import mitsuba as mi
mi.set_variant(sys.argv[1])
x = mi.Float([1.0, 3.0, float('nan')] if sys.argv[1] != 'scalar_rgb' else 1.0)
lo = dr.minimum(x, 2.0); hi = dr.maximum(x, 2.0)
dr.eval(lo, hi)
scene = mi.load_dict({'type': 'scene', 's': {'type': 'sphere'}})
si = scene.ray_intersect(mi.Ray3f(mi.Point3f(0.0, 0.0, -5.0), mi.Vector3f(0.0, 0.0, 1.0)))
t = float(dr.slice(si.t, 0)) if sys.argv[1] != 'scalar_rgb' else float(si.t)
ver = dr.detail.llvm_version() if hasattr(dr.detail, 'llvm_version') else (-1, -1, -1)
print('RAYCHECK-PROBE', sys.argv[1], repr(t), '.'.join(str(v) for v in ver))
"""


def _probe(variant: str, env: dict, timeout: float) -> tuple[bool, str]:
    try:
        r = procs.run([sys.executable, "-P", "-c", _PROBE, variant], env=env, text=True, timeout=timeout,
                      limits=_WORKER_LIMITS)
    except subprocess.TimeoutExpired:
        return False, f"{variant} probe timed out after {timeout:g} s"
    lines = [l for l in r.stdout.splitlines() if l.startswith("RAYCHECK-PROBE")]
    if r.returncode != 0 or not lines:
        tail = " ".join((r.stderr or r.stdout).strip().splitlines()[-2:])[-300:]
        what = "aborted (rc 134: LLVM could not compile a kernel)" if r.returncode in (134, -6) else \
            f"failed (rc {r.returncode})"
        return False, f"{variant} probe {what}: {tail}"
    _, _, t, llvm = lines[-1].split()
    if abs(float(t) - 4.0) > 1e-4:
        return False, f"{variant} probe gave t = {t} for a ray at distance 4 from the unit sphere"
    return True, f"{variant} works (libLLVM {llvm})" if variant != SCALAR_VARIANT else f"{variant} works"


def _probe_memo_path(llvm_path: str) -> Path | None:
    """Where a passed llvm_ad_rgb probe is remembered: keyed by everything the probe depends on."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version

    from raycheck.reference.cache import cache_dir

    try:
        st = os.stat(os.path.realpath(llvm_path))
        parts = [dist_version("mitsuba"), dist_version("drjit"), os.path.realpath(llvm_path), str(st.st_size),
                 str(st.st_mtime_ns), sys.executable, platform.machine(), LLVM_VARIANT]
    except (OSError, PackageNotFoundError):
        return None
    digest = hashlib.sha256("\0".join(parts).encode()).hexdigest()[:24]
    return cache_dir() / f"mitsuba-probe-{digest}.json"


def _remembered_probe(llvm_path: str) -> str | None:
    path = _probe_memo_path(llvm_path)
    try:
        if path is not None and path.is_file() and path.stat().st_size < 4096:
            why = json.loads(path.read_text()).get("reason")
            return why if isinstance(why, str) else None
    except (OSError, ValueError):
        pass
    return None


def _remember_probe(llvm_path: str, why: str) -> None:
    path = _probe_memo_path(llvm_path)
    if path is None:
        return
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(json.dumps({"reason": why}))
        os.replace(tmp, path)
    except OSError:
        pass


def _mitsuba_installed() -> bool:
    return importlib.util.find_spec("mitsuba") is not None and importlib.util.find_spec("drjit") is not None


def select_variant(*, llvm_path: str | None = None, refresh: bool = False,
                   timeout: float = PROBE_TIMEOUT) -> tuple[str, str]:
    """Choose the Mitsuba variant: ``llvm_ad_rgb`` if it survives a probe, else ``scalar_rgb``.

    Parameters
    ----------
    llvm_path : str, optional
        The libLLVM to probe; by default ``$DRJIT_LIBLLVM_PATH`` if set, else
        the newest ``libLLVM*.so*`` found (which is then also put into
        ``os.environ`` for anyone importing Dr.Jit later).
    refresh : bool
        Probe again instead of using this process's earlier decision, or a passed
        llvm_ad_rgb probe remembered in the cache folder for the same Mitsuba,
        Dr.Jit, libLLVM file and Python.

    ``RAYCHECK_MITSUBA_VARIANT`` forces a variant (``scalar_rgb`` skips the
    LLVM probe; any other name must pass the probe).

    Returns
    -------
    (variant, reason)

    Raises
    ------
    ReferenceMissing
        Mitsuba is not installed, or not even ``scalar_rgb`` works.
    """
    if not _mitsuba_installed():
        raise ReferenceMissing(f"Mitsuba 3 is not installed in this Python ({sys.executable}); {INSTALL_HINT}")
    if llvm_path is None:
        llvm_path = os.environ.get("DRJIT_LIBLLVM_PATH")
        if not llvm_path:
            llvm_path, _ = find_libllvm()
            if llvm_path:
                os.environ["DRJIT_LIBLLVM_PATH"] = llvm_path
    forced = os.environ.get("RAYCHECK_MITSUBA_VARIANT")
    key = (llvm_path or "", forced or "")
    if not refresh and key in _VARIANTS:
        return _VARIANTS[key]
    env = _worker_env(llvm_path)
    reasons: list[str] = []
    why: str | None  # a probe's reason; None: no remembered probe
    if forced not in (None, "", SCALAR_VARIANT):
        ok, why = _probe(forced, env, timeout)
        if not ok:
            raise ReferenceMissing(f"RAYCHECK_MITSUBA_VARIANT={forced}: {why}")
        decision = (forced, f"{why}; forced by RAYCHECK_MITSUBA_VARIANT")
    else:
        if forced != SCALAR_VARIANT:
            if llvm_path:
                # A passed probe is remembered on disk for this exact install (the probe costs
                # about 0.5 s per process); a failed one is probed again every time.
                why = None if refresh else _remembered_probe(llvm_path)
                ok = why is not None
                if not ok:
                    ok, why = _probe(LLVM_VARIANT, env, timeout)
                    if ok:
                        _remember_probe(llvm_path, why)
                if ok:
                    decision = (LLVM_VARIANT, f"{why} at {llvm_path}")
                    _VARIANTS[key] = decision
                    return decision
                reasons.append(why)  # type: ignore[arg-type]  # a failed probe says why
            else:
                reasons.append("no libLLVM found (apt-get install libllvm19)")
        ok, why = _probe(SCALAR_VARIANT, env, timeout)
        if not ok:
            raise ReferenceMissing(f"Mitsuba 3 is installed but unusable: {why}; {INSTALL_HINT}")
        reasons.append(f"falling back to {SCALAR_VARIANT}" if forced != SCALAR_VARIANT
                       else "scalar_rgb forced by RAYCHECK_MITSUBA_VARIANT")
        decision = (SCALAR_VARIANT, "; ".join(reasons))
    _VARIANTS[key] = decision
    return decision


def available() -> tuple[bool, str]:
    """(True, reason) when Mitsuba can run here (some variant passed its probe)."""
    try:
        variant, reason = select_variant()
    except ReferenceMissing as e:
        return False, str(e)
    return True, reason


def version() -> str:
    """``'mitsuba X / drjit Y'`` from the installed package metadata (no import)."""
    try:
        return f"mitsuba {importlib.metadata.version('mitsuba')} / drjit {importlib.metadata.version('drjit')}"
    except importlib.metadata.PackageNotFoundError:
        raise ReferenceMissing(f"Mitsuba 3 is not installed; {INSTALL_HINT}") from None


# ---- Worker ----------------------------------------------------------------------

def _worker_env(llvm_path: str | None) -> dict:
    env = dict(os.environ)
    if llvm_path:
        env["DRJIT_LIBLLVM_PATH"] = llvm_path
    return env


def _run_worker(op: str, exp: mx.MitsubaExport | None, variant: str, *, options: dict | None = None,
                arrays: dict | None = None, timeout: float = DEFAULT_TIMEOUT, xml: tuple | None = None):
    """Run one operation in a worker process (the persistent one when it is idle); returns (arrays,
    meta, wall seconds)."""
    t0 = time.perf_counter()
    with procs.run_folder("mitsuba") as jobdir:
        job: dict = {"op": op, "variant": variant, "options": options or {}}
        if exp is not None:
            job["scene"] = exp.scene_dict
            for key, mesh in exp.meshes.items():
                (jobdir / f"{key}.ply").write_bytes(mx.ply_bytes(mesh))
        if xml is not None:
            text, files = xml
            (jobdir / "scene.xml").write_text(text)
            for name, data in files.items():
                (jobdir / name).write_bytes(data)
            job["xml"] = "scene.xml"
        (jobdir / "job.json").write_text(json.dumps(job))
        np.savez(jobdir / "in.npz", **(arrays or {}))
        env = _worker_env(os.environ.get("DRJIT_LIBLLVM_PATH") or find_libllvm()[0])
        run_job(jobdir, env, op=op, variant=variant, timeout=timeout)
        with np.load(jobdir / "out.npz", allow_pickle=False) as z:
            out = {k: z[k] for k in z.files}
        meta = json.loads((jobdir / "out.json").read_text())
    return out, meta, time.perf_counter() - t0


def _llvm_tag(variant: str) -> str:
    """The libLLVM an llvm variant compiles its kernels with (part of cache keys); '' otherwise."""
    if not variant.startswith("llvm"):
        return ""
    path = os.environ.get("DRJIT_LIBLLVM_PATH") or find_libllvm()[0] or ""
    return os.path.basename(os.path.realpath(path)) if path else ""


def _cache_meta(op: str, variant: str) -> dict:
    return {"kind": f"mitsuba-{op}", "version": f"{version()}, {variant}"}


_MESH_DIGESTS: dict = {}  # id(MeshData) -> (weak reference, digest): exports share remembered meshes


def _mesh_digest(m) -> str:
    got = _MESH_DIGESTS.get(id(m))
    if got is not None and got[0]() is m:
        return got[1]
    h = hashlib.sha256()
    for a in (m.vertices, m.faces, m.normals):
        if a is not None:
            h.update(np.ascontiguousarray(a).tobytes())
            h.update(str(a.shape).encode())
    digest = h.hexdigest()
    if all(a is None or not a.flags.writeable for a in (m.vertices, m.faces, m.normals)):
        # Only meshes nobody can change are remembered (exporters/mitsuba_boolean.py makes them so).
        _MESH_DIGESTS[id(m)] = (weakref.ref(m), digest)
        if len(_MESH_DIGESTS) > 4096:
            for k in [k for k, (r, _) in _MESH_DIGESTS.items() if r() is None]:
                del _MESH_DIGESTS[k]
    return digest


def _canonical(exp: mx.MitsubaExport) -> str:
    """Canonical JSON of everything that determines Mitsuba's output (mesh arrays by SHA-256)."""
    meshes = {key: _mesh_digest(m) for key, m in sorted(exp.meshes.items())}
    doc = {"scene": exp.scene_dict, "meshes": meshes, "ambient_albedo": exp.ambient_albedo,
           "ambient_light": exp.ambient_light, "background": exp.background,
           "lights": [vars(l) for l in exp.lights], "ambient_scale": exp.ambient_scale,
           "radiance_scale": exp.radiance_scale}
    return json.dumps(doc, sort_keys=True, default=_json_default)


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    return str(o)


def _array_hash(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        if a is None:
            h.update(b"none")
            continue
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.tobytes())
    return h.hexdigest()


_EXPORTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # scene -> {options: export}


def _boolean_store(key: str, compute) -> dict:
    # CSG mesh booleans (exporters/mitsuba_boolean.py) in the disk cache: a warm run skips them.
    from raycheck.reference.cache import cache_key, cached

    return cached(cache_key(kind="csg-boolean", key=key), compute,
                  meta={"kind": "csg-boolean", "renderer": "manifold3d"})[0]


def export(scene: Scene, **export_options) -> mx.MitsubaExport:
    """:func:`exporters.mitsuba.to_dict`, remembered per scene object and options (scenes are not mutated).

    CSG mesh booleans are kept in the reference cache (``boolean_store``).
    """
    key = json.dumps(export_options, sort_keys=True, default=str)
    per_scene = _EXPORTS.setdefault(scene, {})
    if key not in per_scene:
        per_scene[key] = mx.to_dict(scene, boolean_store=_boolean_store, **export_options)
    return per_scene[key]


def _resolve(scene, variant: str | None, **export_options) -> tuple[mx.MitsubaExport, str]:
    exp = scene if isinstance(scene, mx.MitsubaExport) else export(scene, **export_options)
    if variant is None:
        variant, _ = select_variant()
    return exp, variant


def _object_ids(shape: np.ndarray, keys: list[str], exp: mx.MitsubaExport) -> np.ndarray:
    lut = np.array([exp.shape_ids.get(k, -1) for k in keys] + [-1], np.int64)
    return lut[np.where(shape < 0, len(keys), shape)]


# ---- Renders ---------------------------------------------------------------------


def _pixel_dirs(scene: Scene) -> np.ndarray:
    nc, nr = scene.camera.resolution
    rows, cols = np.mgrid[0:nr, 0:nc]
    d = scene.camera.directions(cols.ravel() + 0.5, rows.ravel() + 0.5)
    return d.reshape(nr, nc, 3)


def render_aov(scene: Scene, *, timeout: float = DEFAULT_TIMEOUT, variant: str | None = None,
               no_cache: bool = False, with_info: bool = False, **export_options):
    """Mitsuba's primary-hit AOVs at pixel centres, in our frame layout.

    Box filter, stratified sampler without jitter, 1 spp: each pixel is the
    ray through its centre. Channels: ``Z`` (distance from the eye: Mitsuba's
    depth is measured from the near-clip origin ``E + d near/cos``, so we add
    ``near/cos``; +inf on a miss), ``P.X..`` (``E + Z d``, which is more
    precise than Mitsuba's ``si.p`` on the large plane rectangle; 0 on a miss),
    ``N.X..`` (geometric normal, outward, 0 on a miss), ``Ns.X..`` (Mitsuba's
    shading normal: analytic on tessellated primitives) and ``id`` (our
    top-level object index, -1 on a miss).

    Returns
    -------
    dict, or (dict, info) with ``with_info``
    """
    export_options.setdefault("shading", "local")  # materials do not change the AOVs
    exp, variant = _resolve(scene, variant, **export_options)
    key = cache.cache_key(renderer="mitsuba", op="aov", scene=_canonical(exp), version=version(), variant=variant,
                          llvm=_llvm_tag(variant))
    info: dict = {"variant": variant}

    def compute():
        out, meta, wall = _run_worker("aov", exp, variant, timeout=timeout)
        info.update(meta)
        out["wall_s"] = np.float64(wall)
        out["render_s"] = np.float64(meta["render_s"])
        out["keys"] = np.array(meta["shape_keys"])
        return out

    res, hit = cache.cached(key, compute, no_cache=no_cache, meta=_cache_meta("aov", variant))
    keys = [str(k) for k in res["keys"]]
    d = _pixel_dirs(scene)
    dn = np.linalg.norm(d, axis=-1)
    near = exp.camera["near_clip"]
    cos = scene.camera.distance / dn
    ids = _object_ids(res["shape"], keys, exp)
    hitm = ids >= 0
    z = np.where(hitm, res["depth"].astype(np.float64) + near / cos, np.inf)
    eye = np.asarray(scene.camera.eye, float)
    p = np.where(hitm[..., None], eye + d / dn[..., None] * np.where(hitm, z, 0.0)[..., None], 0.0)
    n = np.where(hitm[..., None], res["N"].astype(np.float64), 0.0)
    ns = np.where(hitm[..., None], res["Ns"].astype(np.float64), 0.0)
    frame = {"Z": z, "id": ids}
    for i, c in enumerate("XYZ"):
        frame[f"P.{c}"] = p[..., i]
        frame[f"N.{c}"] = n[..., i]
        frame[f"Ns.{c}"] = ns[..., i]
    if with_info:
        info.update(cache_hit=hit, wall_time=float(res["wall_s"]), trace_time=float(res["render_s"]),
                    mismatches=list(exp.mismatches), tessellation_error=dict(exp.tessellation_error))
        return frame, info
    return frame


def render_direct(scene: Scene, *, spp: int = 1, timeout: float = DEFAULT_TIMEOUT, variant: str | None = None,
                  no_cache: bool = False, correct_falloff: bool = True, **export_options) -> ReferenceRender:
    """Mitsuba's local shading: direct light, one light at a time and summed, plus ambient.

    ``R, G, B = sum_k direct_k + I_a * albedo + background * (1 - alpha)``,
    where ``direct_k`` is a ``direct`` render with light k only (the
    jitter-free sampler would otherwise always pick the same light), the
    albedo comes from a pass whose BSDFs are ``diffuse`` with reflectance
    ``k_a alpha C``, and alpha is the film's coverage. Reflection and
    refraction are not included (``shading='local'`` export): compare against
    our local terms.

    Lights with falloff ``'none'``: at 1 spp each pixel is one hit point, so
    with ``correct_falloff`` its light-k radiance is multiplied by ``d_k**2``
    (from the position AOV of that pass), which undoes Mitsuba's 1/d**2 exactly.
    At more spp this is impossible and stays a mismatch.
    """
    export_options.setdefault("shading", "local")
    export_options["spp"] = spp
    exp, variant = _resolve(scene, variant, **export_options)
    lights = [l.key for l in exp.lights]
    key = cache.cache_key(renderer="mitsuba", op="direct", scene=_canonical(exp), spp=spp, version=version(),
                          variant=variant, llvm=_llvm_tag(variant))

    def compute():
        out, meta, wall = _run_worker("direct", exp, variant, timeout=timeout,
                                      options={"spp": spp, "lights": lights,
                                               "ambient_albedo": {k: [c / exp.ambient_scale for c in v]
                                                                  for k, v in exp.ambient_albedo.items()}})
        out["wall_s"] = np.float64(wall)
        out["render_s"] = np.float64(meta["render_s"])
        out["load_s"] = np.float64(meta["load_s"])
        out["light_s"] = np.asarray(meta["light_s"], np.float64)
        return out

    res, hit = cache.cached(key, compute, no_cache=no_cache, meta=_cache_meta("direct", variant))
    nc, nr = scene.camera.resolution
    rgb = np.zeros((nr, nc, 3))
    mismatches = list(exp.mismatches)
    notes = []
    for light in exp.lights:
        li = res[f"L_{light.key}"].astype(np.float64)
        if light.falloff == "none":
            if correct_falloff and spp == 1:
                d2 = np.sum((res[f"P_{light.key}"].astype(np.float64) - np.asarray(light.position)) ** 2, axis=-1)
                li = li * d2[..., None]
                notes.append(f"lights[{light.index}]: falloff 'none' undone per pixel by d**2 from the hit position")
                mismatches = [m for m in mismatches if not m.startswith(f"lights[{light.index}]: falloff")]
            else:
                notes.append(f"lights[{light.index}]: falloff 'none' left as Mitsuba's 1/d**2 (spp {spp})")
        rgb += li
    mismatches = [m for m in mismatches if not m.startswith("lights: with the jitter-free sampler")]
    alpha = res["alpha"].astype(np.float64)
    rgb += res["albedo"].astype(np.float64) * exp.ambient_scale * np.asarray(exp.ambient_light)
    rgb += (1.0 - alpha)[..., None] * np.asarray(exp.background)
    frame = {"R": rgb[..., 0], "G": rgb[..., 1], "B": rgb[..., 2]}
    return ReferenceRender(frame=frame, variant=variant, version=version(), spp=spp,
                           wall_time=float(res["wall_s"]), trace_time=float(res["render_s"]),
                           load_time=float(res["load_s"]),
                           light_times=[float(x) for x in np.atleast_1d(res["light_s"])],
                           mismatches=mismatches, notes=notes, cached=hit)


WHITTED_OFFSET = 1e-6  # secondary-ray offset, times (1 + max|p|), along the geometric normal
# The worker's Whitted algorithm, in the cache key: bump it when the worker changes what it computes
# (2: shadow feelers with unit directions; Mitsuba misreported sphere hits on unnormalised ones).
WHITTED_REVISION = 2


def render_whitted(scene: Scene, *, timeout: float = DEFAULT_TIMEOUT, variant: str | None = None,
                   no_cache: bool = False, offset: float = WHITTED_OFFSET) -> ReferenceRender:
    """Mitsuba's geometry under our Whitted light tree: a second reference for mirrors and glass.

    Every ray of the tree (camera rays from the exported sensor at pixel
    centres, reflected, refracted, totally internally reflected and ior-1
    continuation rays, shadow feelers) is traced by Mitsuba's ``ray_intersect``
    / ``ray_test``; the shading is our model, evaluated in float64 in the
    worker from ``MitsubaExport.shape_materials`` (one material per shape key,
    CSG leaves included) and the scene's lights, ambient light and background:
    ambient, Phong per light (N.L < 1e-10 skipped), ``reflect`` and
    ``transmit`` children, TIR added unfiltered, black past ``max_depth``,
    ``render.adc_bailout`` (default 1/255: a branch whose weight falls below it
    ends) and binary or filtered (``transparent_shadows``) feelers. Secondary
    rays start ``offset (1 + max|p|)`` along the geometric normal on the side
    they leave (Mitsuba's own spawn offset, 8.9e-5 (1 + max|p|), moves glass
    images by about 2e-3).

    Returns
    -------
    ReferenceRender
        ``frame`` ``R``, ``G``, ``B`` (float64, (rows, cols)); ``notes`` give
        the rays traced and the generations of the tree.
    """
    exp, variant = _resolve(scene, variant, shading="local")
    rs = scene.render
    options = {"materials": exp.shape_materials,
               "lights": [{"position": [float(x) for x in l.position], "color": [float(c) for c in l.color],
                           "falloff": l.falloff} for l in scene.lights],
               "ambient_light": [float(x) for x in rs.ambient_light], "background": [float(x) for x in rs.background],
               "max_depth": int(rs.max_depth), "adc_bailout": float(getattr(rs, "adc_bailout", 1 / 255)),
               "transparent_shadows": bool(rs.transparent_shadows), "offset": float(offset)}
    key = cache.cache_key(renderer="mitsuba", op="whitted", revision=WHITTED_REVISION, scene=_canonical(exp),
                          options=json.dumps(options, sort_keys=True), version=version(), variant=variant)

    def compute():
        out, meta, wall = _run_worker("whitted", exp, variant, timeout=timeout, options=options)
        out["wall_s"] = np.float64(wall)
        out["render_s"] = np.float64(meta["render_s"])
        out["trace_s"] = np.float64(meta["trace_s"])
        out["load_s"] = np.float64(meta["load_s"])
        out["rays"] = np.int64(meta["rays"])
        out["generations"] = np.int64(meta["generations"])
        return out

    res, hit = cache.cached(key, compute, no_cache=no_cache)
    rgb = res["rgb"].astype(np.float64)
    frame = {"R": rgb[..., 0], "G": rgb[..., 1], "B": rgb[..., 2]}
    mismatches = [m for m in exp.mismatches if m.startswith("coordinates:") or "tessellat" in m]
    return ReferenceRender(frame=frame, variant=variant, version=version(), spp=1,
                           wall_time=float(res["wall_s"]), trace_time=float(res["trace_s"]),
                           load_time=float(res["load_s"]), mismatches=mismatches,
                           notes=[f"{int(res['rays'])} rays in {int(res['generations'])} generations of the tree"],
                           cached=hit, renderer="mitsuba-whitted")


# ---- Oracles ---------------------------------------------------------------------


def ray_oracle(scene, origins: np.ndarray, directions: np.ndarray, *, timeout: float = DEFAULT_TIMEOUT,
               variant: str | None = None, no_cache: bool = False, **export_options) -> dict:
    """First hits of the given rays in Mitsuba (``scene.ray_intersect`` in batches).

    Parameters
    ----------
    scene : Scene or MitsubaExport
    origins, directions : (n, 3) float64
        Rays ``o + t d``; directions need not be unit (they are normalised for
        Mitsuba, which works in float32, and t is given back in units of d).

    Returns
    -------
    dict
        ``t`` (n,) in units of the given direction, inf on a miss; ``P`` (n, 3)
        Mitsuba's hit point; ``N`` (n, 3) geometric normal (outward); ``Ns``
        shading normal; ``hit`` (n,) bool; ``object`` (n,) top-level object
        index, -1 on a miss; and ``variant``, ``trace_time`` (building the
        rays and ``ray_intersect`` until its kernel finished; in scalar_rgb
        the whole per-ray Python loop), ``oracle_time`` (the worker's
        operation with conversions), ``wall_time`` (worker start, scene load
        and transfers included), ``rays_per_second`` (rays / trace_time) and
        ``cache_hit``.
    """
    o = np.asarray(origins, np.float64).reshape(-1, 3)
    d = np.asarray(directions, np.float64).reshape(-1, 3)
    if o.shape != d.shape:
        raise ValueError(f"origins {o.shape} and directions {d.shape} differ in shape")
    dn = np.linalg.norm(d, axis=1)
    exp, variant = _resolve(scene, variant, **export_options)
    key = cache.cache_key(renderer="mitsuba", op="oracle", scene=_canonical(exp), rays=_array_hash(o, d),
                          version=version(), variant=variant, llvm=_llvm_tag(variant))

    def compute():
        out, meta, wall = _run_worker("oracle", exp, variant, timeout=timeout,
                                      arrays={"origins": o, "directions": d / np.maximum(dn, 1e-300)[:, None]})
        out["keys"] = np.array(meta["shape_keys"])
        out["trace_s"] = np.float64(meta["trace_s"])
        out["oracle_s"] = np.float64(meta["oracle_s"])
        out["wall_s"] = np.float64(wall)
        return out

    res, hit = cache.cached(key, compute, no_cache=no_cache, meta=_cache_meta("oracle", variant))
    keys = [str(k) for k in res["keys"]]
    obj = _object_ids(res["shape"], keys, exp)
    ok = obj >= 0
    trace = float(res["trace_s"])
    return {"t": np.where(ok, res["t"] / np.maximum(dn, 1e-300), np.inf), "P": np.where(ok[:, None], res["P"], 0.0),
            "N": np.where(ok[:, None], res["N"], 0.0), "Ns": np.where(ok[:, None], res["Ns"], 0.0),
            "hit": ok, "object": obj, "variant": variant, "trace_time": trace, "oracle_time": float(res["oracle_s"]),
            "wall_time": float(res["wall_s"]),
            "rays_per_second": len(o) / trace if trace > 0 else math.inf, "cache_hit": hit}


def shadow_oracle(scene, points: np.ndarray, *, normals: np.ndarray | None = None,
                  timeout: float = DEFAULT_TIMEOUT, variant: str | None = None, no_cache: bool = False,
                  **export_options) -> np.ndarray:
    """Which lights each point sees, by Mitsuba's ``ray_test``.

    The feeler from P to light L starts at ``P + e n`` with ``n`` the given
    normal turned to the light's side (``spawn_ray_to``'s rule), or at
    ``P + e d`` along the feeler without normals, ``e = (1 + max|P_i|) *
    RayEpsilon`` (8.9e-5); it ends at ``|L - origin| (1 - ShadowEpsilon)``.
    Points on tessellated objects may lie up to their tessellation bound
    inside Mitsuba's mesh: pass normals, and expect disagreements within that
    distance of a silhouette.

    Returns
    -------
    (n, L) bool
        True where light L is occluded from point n (as ``reference.povray.shadow_oracle``).
    """
    p = np.asarray(points, np.float64).reshape(-1, 3)
    nrm = None if normals is None else np.asarray(normals, np.float64).reshape(-1, 3)
    exp, variant = _resolve(scene, variant, **export_options)
    lights = np.array([l.position for l in exp.lights], np.float64).reshape(-1, 3)
    key = cache.cache_key(renderer="mitsuba", op="shadow", scene=_canonical(exp), points=_array_hash(p, nrm),
                          version=version(), variant=variant, llvm=_llvm_tag(variant))

    def compute():
        arrays = {"points": p, "lights": lights}
        if nrm is not None:
            arrays["normals"] = nrm
        out, meta, wall = _run_worker("shadow", exp, variant, timeout=timeout, arrays=arrays)
        return out

    res, _ = cache.cached(key, compute, no_cache=no_cache, meta=_cache_meta("shadow", variant))
    return res["occluded"].astype(bool)


def xml_oracle(scene: Scene, origins: np.ndarray, directions: np.ndarray, *, variant: str | None = None,
               timeout: float = DEFAULT_TIMEOUT, **export_options) -> dict:
    """Like :func:`ray_oracle` but through ``to_xml`` and ``mi.load_file`` (checks the XML export). Not cached."""
    o = np.asarray(origins, np.float64).reshape(-1, 3)
    d = np.asarray(directions, np.float64).reshape(-1, 3)
    dn = np.linalg.norm(d, axis=1)
    exp, variant = _resolve(scene, variant, **export_options)
    out, meta, _ = _run_worker("oracle", None, variant, timeout=timeout, xml=mx.to_xml(exp),
                               arrays={"origins": o, "directions": d / dn[:, None]})
    obj = _object_ids(out["shape"], meta["shape_keys"], exp)
    return {"t": np.where(obj >= 0, out["t"] / dn, np.inf), "N": out["N"], "object": obj, "hit": obj >= 0}
