"""POV-Ray 3.7 as a reference: sandboxed renders and ``trace()`` ray oracles.

Everything here runs SDL that raycheck generated itself
(:mod:`exporters.povray`); no scene text ever reaches it. Each run gets a
fresh temporary folder, a sandbox ``HOME`` holding a copy of the system
``povray.conf`` (which silences the "cannot open the user configuration
file" message), ``POVINI`` pointing at an empty INI, every option given
explicitly, a wall-clock timeout and resource limits (address space, file
size, no core files).

Sandbox (POV-Ray's own I/O
restrictions do not work in Debian's 3.7 build). The strongest mode that works is
used, probed once per process; :func:`sandbox_status` says which:

``namespace``
    (run as root) new mount, network, PID, IPC and UTS namespaces; a fresh
    read-only tmpfs root holding read-only binds of ``/usr``, ``/etc/povray``,
    ``/etc/ld.so.cache``, ``/dev/null`` and the sandbox home, plus the run
    folder read-write; ``chroot`` into it and drop to uid/gid 65534 with no
    capabilities and ``no_new_privs``. Nothing outside the run folder can be
    written (or read, beyond system binaries and libraries), and there is no
    network.
``userns``
    (not root, unprivileged user namespaces allowed) the same namespaces and
    chroot inside a user namespace; the process stays the namespace's root
    but owns nothing outside it.
``none``
    neither works: fresh folder, controlled environment and resource limits
    only; writes anywhere the calling user may write are possible. Set
    ``RAYCHECK_POVRAY_SANDBOX=require`` to refuse running in this mode.

``RAYCHECK_POVRAY_SANDBOX`` = ``auto`` (default), ``require``, ``namespace``,
``userns`` or ``off`` (see :func:`sandbox_status`); ``RAYCHECK_POVRAY`` names
the executable (default: ``povray`` on PATH).

What the ``namespace`` sandbox enforces, checked by
``tests/test_povray.py::test_sandbox_blocks_writes_and_reads_outside_the_run_folder``
(``#fopen ... write`` to a host folder, ``../``, ``/usr`` and ``#fopen ... read``
of a host file all fail; the same write succeeds with the sandbox off): no
writes outside the run folder, no reads outside ``/usr``, ``/etc/povray``,
``/etc/ld.so.cache``, the sandbox home and the run folder, no network, no
view of host processes, no capabilities. Also enforced, through
:mod:`tracer.procs`: ``RLIMIT_AS`` (``memory``, default 8 GiB),
``RLIMIT_CPU`` (``LIMITS["child_cpu_seconds"]``), ``RLIMIT_FSIZE`` 2 GiB per
file, no core files (each clamped to the hard limit raycheck runs under), a
wall-clock timeout after which the whole process group is killed, and a
parent-death signal: POV-Ray is killed when raycheck dies, however it dies
(the sandbox script sets it again after ``setpriv``'s uid change, which
clears it), and its run folder is removed. Not enforced: the number of threads, total disk
use inside the run folder (each file <= 2 GiB), and there is no seccomp
filter. Shell-outs (``Pre_Scene_Command`` etc.) are off anyway: no INI file
sets them, the command line never does, and the system ``povray.conf``
forbids them.

The runner (finding POV-Ray, the sandbox, :func:`run_sdl`) lives in
:mod:`raycheck.reference.povray_sandbox`; this module re-exports its public names.
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from dataclasses import dataclass, field

import numpy as np

from raycheck.exporters.povray import fmt_num, object_identifier, objects_sdl, to_sdl
from raycheck.tracer import procs
from raycheck.tracer.errors import ReferenceFailed, UsageError

from . import cache
from .povray_sandbox import (  # re-exported: callers use raycheck.reference.povray.run_sdl etc.
    DEFAULT_MEMORY,
    DEFAULT_TIMEOUT,
    INSTALL_HINT,
    _finish,
    _Job,
    _mode,
    _pov_args,
    _probe_mode,  # noqa: F401  (tests/test_povray.py probes userns through this module)
    _start,
    available,
    run_sdl,
    sandbox_status,
    version,
)
from .render_result import RenderResult

__all__ = [
    "available",
    "version",
    "sandbox_status",
    "ReferenceRender",
    "render",
    "trace_oracle",
    "shadow_oracle",
    "tlist_oracle",
    "tlist_intervals",
    "run_sdl",
    "INSTALL_HINT",
    "DEFAULT_TIMEOUT",
    "DEFAULT_MEMORY",
]

#: Rays per POV-Ray process in the oracles.
BATCH_RAYS = 65536
#: Scale of the second copy of every oracle vector (exact: a power of two).
_SCALE_EXP = 60


# ---- Renders -----------------------------------------------------------------------


@dataclass(kw_only=True)
class ReferenceRender(RenderResult):
    """A POV-Ray render of a scene (the shared fields: :class:`reference.render_result.RenderResult`).

    Attributes
    ----------
    frame : dict
        ``R``, ``G``, ``B``: (rows, cols) float64 linear radiance.
    parse_time, trace_time, wall_time : float
        Seconds: POV-Ray's own Parse Time and Trace Time, and our wall clock
        around the process (of the PNG pass).
    version : str
    command : str
        The POV-Ray command line (inside the sandbox).
    samples : int
        k: the image was rendered at kW x kH with ``-A`` and k x k blocks
        averaged (a true box filter over sub-pixel centres).
    encoding : str
        ``png16``: every value is round(clip(v, 0, 1) * 65535) / 65535.
        ``png16+exr-half``: some values reached 1, those samples were taken
        from a second, half-float EXR render instead (relative precision
        about 2^-11 there; see ``half_float_samples``).
    exceeds_one : bool
        Whether any sample exceeds 1 (only known exactly when an EXR pass ran).
    half_float_samples : int
        Sub-samples x channels taken from the half-float pass.
    mismatches : list of str
        The exporter's list of what the SDL cannot express exactly.
    sandbox : str
    warnings : list of str
        POV-Ray warnings printed while parsing or rendering.
    cached : bool
    """

    parse_time: float
    command: str
    samples: int = 1
    encoding: str = "png16"
    exceeds_one: bool = False
    half_float_samples: int = 0
    sandbox: str = ""
    warnings: list = field(default_factory=list)


def _read_png16(data: bytes) -> np.ndarray:
    import OpenImageIO as oiio

    with tempfile.NamedTemporaryFile(suffix=".png") as f:
        f.write(data)
        f.flush()
        inp = oiio.ImageInput.open(f.name)
        if inp is None:
            raise ReferenceFailed(f"cannot read POV-Ray's PNG ({oiio.geterror()})")
        try:
            spec = inp.spec()
            if spec.format != oiio.UINT16:
                raise ReferenceFailed(f"POV-Ray's PNG is {spec.format}, expected 16 bits per channel")
            px = inp.read_image(format=oiio.UINT16)
        finally:
            inp.close()
    return np.asarray(px).reshape(spec.height, spec.width, spec.nchannels)[..., :3]


def _read_exr(data: bytes) -> np.ndarray:
    from raycheck.tracer.imageio import read_exr, stack_rgb

    with tempfile.NamedTemporaryFile(suffix=".exr") as f:
        f.write(data)
        f.flush()
        try:
            return stack_rgb(read_exr(f.name))
        except (UsageError, KeyError) as e:
            raise ReferenceFailed(f"cannot read POV-Ray's EXR ({e})") from None


def render(scene, *, samples: int | None = 1, timeout: float = DEFAULT_TIMEOUT, no_cache: bool = False,
           threads: int | None = None, memory: int = DEFAULT_MEMORY, shadowless: bool = False) -> ReferenceRender:
    """Render ``scene`` with POV-Ray, AA off, pixel-centre (or k x k box-filtered) samples.

    Parameters
    ----------
    scene : tracer.scene.Scene
    samples : int or None
        k; None takes ``scene.render.samples``. k > 1 renders kW x kH with
        ``-A`` and averages k x k blocks.
    timeout : float
        Seconds for each POV-Ray process.
    no_cache : bool
        Recompute (and do not store) instead of using the disk cache.
    threads : int, optional
        ``+WT`` (the image does not depend on it with AA off).

    Returns
    -------
    ReferenceRender

    Raises
    ------
    ReferenceMissing
        POV-Ray is not installed.
    ReferenceFailed
        POV-Ray failed, timed out, or wrote no image.
    """
    k = int(scene.render.samples if samples is None else samples)
    if k < 1:
        raise UsageError("samples must be at least 1")
    exp = to_sdl(scene, samples=k, shadowless=shadowless)
    ver = version()
    nc, nr = scene.camera.resolution
    w, h = nc * k, nr * k
    mode = _mode()
    key = cache.cache_key(kind="povray-render", v=2, text=exp.text, width=w, height=h, samples=k, version=ver,
                          options=_pov_args("scene.pov", "out.png", w, h, threads=1))
    threads = threads or (os.cpu_count() or 1)

    def compute() -> dict:
        run = run_sdl(exp.text, width=w, height=h, output="out.png", fmt="png16", threads=threads,
                      timeout=timeout, memory=memory)
        q = _read_png16(run.outputs["out.png"])
        if q.shape[:2] != (h, w):
            raise ReferenceFailed(f"POV-Ray's image is {q.shape[1]} x {q.shape[0]}, expected {w} x {h}")
        img = q.astype(np.float64) / 65535.0
        sat = q == 65535
        encoding, n_half, exceeds = "png16", 0, False
        if sat.any():
            run2 = run_sdl(exp.text, width=w, height=h, output="out.exr", fmt="exr", threads=threads,
                           timeout=timeout, memory=memory)
            hf = _read_exr(run2.outputs["out.exr"])
            if hf.shape[:2] != (h, w):
                raise ReferenceFailed("POV-Ray's EXR has the wrong size")
            exceeds = bool((hf[sat] > 1.0).any())
            img[sat] = np.maximum(hf[sat], 65534.5 / 65535.0)
            encoding, n_half = "png16+exr-half", int(sat.sum())
        if k > 1:
            img = img.reshape(nr, k, nc, k, 3).mean(axis=(1, 3))
        return {"R": img[..., 0], "G": img[..., 1], "B": img[..., 2], "parse_time": run.parse_time,
                "trace_time": run.trace_time, "wall_time": run.wall_time, "command": run.command,
                "encoding": encoding, "half_float_samples": n_half, "exceeds_one": exceeds,
                "warnings": np.array(run.warnings, dtype=str)}

    res, hit = cache.cached(key, compute, no_cache=no_cache,
                            meta={"kind": "povray-render", "version": f"POV-Ray {ver}"})
    frame = {c: np.asarray(res[c], np.float64) for c in ("R", "G", "B")}
    return ReferenceRender(frame=frame, parse_time=float(res["parse_time"]), trace_time=float(res["trace_time"]),
                           wall_time=float(res["wall_time"]), version=ver, command=str(res["command"]), samples=k,
                           encoding=str(res["encoding"]), exceeds_one=bool(res["exceeds_one"]),
                           half_float_samples=int(res["half_float_samples"]), mismatches=list(exp.mismatches),
                           sandbox=mode, warnings=[str(x) for x in np.atleast_1d(res["warnings"])], cached=hit)


# ---- trace() oracles ---------------------------------------------------------------

# The body writes each hit vector twice with %0.17f: as is, and times 2^60.
# Python takes the plain value where |x| >= 0.1 (17 significant digits there)
# and the scaled one divided by 2^60 (exact) elsewhere, so every component of
# magnitude >= 1e-19 keeps 17 significant digits and smaller ones are good to
# 1e-35 absolute (tests/test_povray.py::test_oracle_numbers_are_exact). Rays
# go in through a data file read with #read, every number with 17
# significant digits (read back exactly).


def _write_vec(name: str) -> str:
    return f'vstr(3, {name}, " ", 0, 17), " ", vstr(3, {name}*RC_S, " ", 0, 17)'


def _rays_file(origins: np.ndarray, directions: np.ndarray) -> str:
    rows = np.concatenate([origins, directions], axis=1)
    return "".join("<{},{},{}>,<{},{},{}>,\n".format(*tuple(fmt_num(v) for v in r)) for r in rows)


def _nearest_sdl(n_objects: int, object_ids: list[str]) -> str:
    """Per-ray SDL: nearest hit over the given object identifiers -> RC_B, RC_P, RC_N."""
    out = ["#declare RC_B = -1; #declare RC_BT = 0; #declare RC_P = <0,0,0>; #declare RC_N = <0,0,0>;"]
    for j, ident in enumerate(object_ids):
        out.append(f"#declare RC_NJ = <0,0,0>; #declare RC_PJ = trace({ident}, RC_O, RC_D, RC_NJ);")
        out.append("#if (vlength(RC_NJ) > 0.5) #declare RC_T = vlength(RC_PJ - RC_O); "
                   f"#if (RC_B < 0 | RC_T < RC_BT) #declare RC_B = {j}; #declare RC_BT = RC_T; "
                   "#declare RC_P = RC_PJ; #declare RC_N = RC_NJ; #end #end")
    return "\n".join(out)


def _oracle_program(geometry: str, n_rays: int, per_ray: str) -> str:
    return "\n".join([
        "// raycheck trace() oracle (generated: numbers and keywords only)",
        "#version 3.7;",
        "global_settings { assumed_gamma 1.0 }",
        geometry.rstrip("\n"),
        f"#declare RC_S = pow(2, {_SCALE_EXP});",
        '#fopen RC_IN "rays.txt" read',
        '#fopen RC_F "hits.txt" write',
        "#declare RC_I = 0;",
        f"#while (RC_I < {int(n_rays)})",
        "#read (RC_IN, RC_O, RC_D)",
        per_ray,
        "#declare RC_I = RC_I + 1;",
        "#end",
        "#fclose RC_F",
        "#fclose RC_IN",
        "camera { location <0,0,-1> direction <0,0,1> right <1,0,0> up <0,1,0> }",
        "",
    ])


def _decode(fields: list[str]) -> np.ndarray:
    """3 plain + 3 scaled %0.17f numbers -> (3,) float64 with 17 significant digits."""
    plain = np.array([float(x) for x in fields[:3]])
    scaled = np.array([float(x) for x in fields[3:6]])
    return np.where(np.abs(plain) >= 0.1, plain, np.ldexp(scaled, -_SCALE_EXP))


def _check_rays(origins, directions) -> tuple[np.ndarray, np.ndarray]:
    o = np.ascontiguousarray(np.asarray(origins, np.float64))
    d = np.ascontiguousarray(np.asarray(directions, np.float64))
    if o.ndim != 2 or o.shape[1] != 3 or d.shape != o.shape:
        raise UsageError(f"origins and directions must both be (n, 3); got {o.shape} and {d.shape}")
    if not (np.isfinite(o).all() and np.isfinite(d).all()):
        raise UsageError("origins and directions must be finite")
    if (np.linalg.norm(d, axis=1) == 0).any():
        raise UsageError("ray directions must be non-zero")
    return o, d


def _run_batches(make, n: int, *, timeout: float, memory: int, jobs: int | None,
                 batch: int = BATCH_RAYS) -> tuple[list[bytes], float, float]:
    """Run ``make(lo, hi) -> (sdl_text, files)`` for batches of rays in parallel processes.

    Returns the ``hits.txt`` bytes of each batch (in order), the summed Parse
    Time and the wall time of the whole call.
    """
    jobs = max(1, int(jobs or os.cpu_count() or 1))
    if n > 4096:
        batch = min(batch, max(1024, math.ceil(n / jobs)))
    bounds = [(lo, min(n, lo + batch)) for lo in range(0, n, batch)] or [(0, 0)]
    mode = _mode()
    results: list[bytes | None] = [None] * len(bounds)
    parse = 0.0
    t0 = time.perf_counter()
    pending = list(enumerate(bounds))
    running: list[tuple[int, _Job]] = []
    try:
        while pending or running:
            while pending and len(running) < jobs:
                i, (lo, hi) = pending.pop(0)
                text, files = make(lo, hi)
                job = _Job(files={**files, "scene.pov": text},
                           args=_pov_args("scene.pov", None, 1, 1, threads=1), timeout=timeout,
                           memory=memory, mode=mode)
                _start(job)
                running.append((i, job))
            i, job = running.pop(0)
            r = _finish(job, ["hits.txt"])
            results[i] = r.outputs["hits.txt"]
            parse += r.parse_time
    finally:
        for _, job in running:
            if job.proc is not None:
                procs.release(job.proc)
            if job.tmp is not None:
                procs.remove_run_folder(job.tmp)
    return [r or b"" for r in results], parse, time.perf_counter() - t0


def _cached_batches(kind: str, geometry: str, per_ray: str, o: np.ndarray, d: np.ndarray, parse, *,
                    timeout: float, memory: int, jobs: int | None, no_cache: bool) -> dict:
    """The oracles' shared stage: run ``per_ray`` SDL over rays (n, 3) in batches, cached.

    The cache key is (``kind``, the geometry SDL, ``per_ray``, the POV-Ray
    version, a hash of the rays); ``parse(outs) -> dict`` turns the batches'
    ``hits.txt`` bytes (in order) into arrays. The result also holds the
    floats ``parse_time`` (summed Parse Time) and ``wall_time``.
    """
    ver = version()
    key = cache.cache_key(kind=kind, v=1, geometry=geometry, per_ray=per_ray, version=ver,
                          rays=cache_hash(o, d))

    def compute() -> dict:
        def make(lo, hi):
            return _oracle_program(geometry, hi - lo, per_ray), {"rays.txt": _rays_file(o[lo:hi], d[lo:hi])}

        outs, parse_time, wall = _run_batches(make, len(o), timeout=timeout, memory=memory, jobs=jobs)
        return {**parse(outs), "parse_time": parse_time, "wall_time": wall}

    res, _ = cache.cached(key, compute, no_cache=no_cache, meta={"kind": kind, "version": f"POV-Ray {ver}"})
    return res


def _geometry(scene, *, merge: bool = False) -> tuple[str, list[str]]:
    text, _ = objects_sdl(scene, textured=False, merge=merge)
    return text, [object_identifier(i, geometry_only=True) for i in range(len(scene.objects))]


def trace_oracle(scene, origins, directions, *, timeout: float = DEFAULT_TIMEOUT, no_cache: bool = False,
                 jobs: int | None = None, memory: int = DEFAULT_MEMORY, objects: list[int] | None = None,
                 any_object: bool = False) -> dict:
    """Nearest hits of rays against the scene's top-level objects, by POV-Ray's ``trace()``.

    One generated SDL program per batch of rays calls ``trace()`` on every
    top-level object (each declared as its own identifier, bare geometry:
    ``trace()`` ignores textures and object flags) and keeps the nearest hit
    (the lower object index on exact ties). Batches run as parallel POV-Ray
    processes (``trace()`` runs in the single-threaded parser).

    ``trace()`` normalises the direction and ignores hits closer than 1e-4
    (MIN_ISECT_DEPTH, world units); ``t`` is returned in units of the *given*
    direction: ``t = |P - o| / |d|``.

    Parameters
    ----------
    scene : tracer.scene.Scene
    origins, directions : (n, 3) float64
        E.g. ``eye`` and ``scene.camera.directions(cols + 0.5, rows + 0.5)``
        for the pixel-centre primary rays, row-major from the top row.
    objects : list of int, optional
        Only these top-level objects (indices keep their scene meaning).
    any_object : bool
        Trace once per ray against a ``union`` of the objects instead of once per object: the same
        nearest hit (a POV-Ray union keeps every child's surfaces, unlike ``merge``), found by POV-Ray's
        own code with its per-child bounding boxes rather than by one block of SDL per object, so a
        scene of hundreds of objects costs about what one object does. ``object`` is then 0 for every
        hit (which object was hit is not known). The shadow oracle uses it.

    Returns
    -------
    dict
        ``t`` (n,) (+inf on a miss), ``P`` (n, 3), ``N`` (n, 3) outward unit
        normals as ``trace()`` returns them (not flipped toward the ray; 0 on
        a miss), ``hit`` (n,) bool, ``object`` (n,) int (-1 on a miss), and
        the floats ``parse_time`` (summed POV-Ray Parse Time), ``wall_time``
        and ``rays_per_second`` (rays / wall time of the batches).
    """
    o, d = _check_rays(origins, directions)
    n = len(o)
    geometry, ids = _geometry(scene)
    which = list(range(len(ids))) if objects is None else [int(i) for i in objects]
    if any(i < 0 or i >= len(ids) for i in which):
        raise UsageError(f"objects: indices must be below {len(ids)}")
    chosen = [ids[i] for i in which]
    if any_object and len(chosen) > 1:
        geometry += "\n#declare RC_ALL = union {\n" + "\n".join(f"  object {{ {i} }}" for i in chosen) + "\n}\n"
        chosen, which = ["RC_ALL"], [0]
    elif any_object:
        which = [0]
    per_ray = _nearest_sdl(len(chosen), chosen) + "\n" + "\n".join([
        "#if (RC_B >= 0)",
        f'#write(RC_F, str(RC_B,0,0), " ", {_write_vec("RC_P")}, " ", {_write_vec("RC_N")}, "\\n")',
        "#else",
        '#write(RC_F, "-1\\n")',
        "#end",
    ])

    def parse(outs: list[bytes]) -> dict:
        P = np.zeros((n, 3))
        N = np.zeros((n, 3))
        obj = np.full(n, -1, np.int64)
        i = 0
        for blob in outs:
            for line in blob.decode().splitlines():
                f = line.split()
                if not f:
                    continue
                if i >= n:
                    raise ReferenceFailed("POV-Ray's trace() oracle wrote more results than rays")
                b = int(f[0])
                if b >= 0:
                    obj[i] = which[b]
                    P[i] = _decode(f[1:7])
                    N[i] = _decode(f[7:13])
                i += 1
        if i != n:
            raise ReferenceFailed(f"POV-Ray's trace() oracle wrote {i} results for {n} rays")
        return {"P": P, "N": N, "object": obj}

    res = _cached_batches("povray-trace", geometry, per_ray, o, d, parse, timeout=timeout, memory=memory,
                          jobs=jobs, no_cache=no_cache)
    hit = res["object"] >= 0
    t = np.where(hit, np.linalg.norm(res["P"] - o, axis=1) / np.linalg.norm(d, axis=1), np.inf)
    wall = float(res["wall_time"])
    return {"t": t, "P": res["P"], "N": res["N"], "hit": hit, "object": res["object"],
            "parse_time": float(res["parse_time"]), "wall_time": wall,
            "rays_per_second": n / wall if wall > 0 else float("inf")}


def cache_hash(*arrays) -> str:
    import hashlib

    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str(a.dtype).encode() + str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


#: Shadow-oracle segment: an occluder counts when 1e-6 < t < 1 - 1e-9 (t in units of light - point).
SHADOW_T_MIN = 1e-6
SHADOW_T_MAX = 1.0 - 1e-9


def shadow_oracle(scene, points, *, timeout: float = DEFAULT_TIMEOUT, no_cache: bool = False,
                  jobs: int | None = None) -> np.ndarray:
    """Occlusion of the segments from each point to each light, by ``trace()``.

    For point p and light q the ray p + t (q - p) is traced against every
    top-level object (:func:`trace_oracle`, once per ray against their union); the light is occluded when the
    nearest hit has ``1e-6 < t < 1 - 1e-9`` (the seed's open segment). This
    is geometric occlusion: every object blocks, transparent or not, and
    POV-Ray's own shadow tolerances (1e-3) are not applied. ``trace()``
    cannot see hits closer than 1e-4 (world units) to p; where the nearest
    hit is at t <= 1e-6 (possible only for segments longer than 100) the ray
    is traced again from that hit, up to 4 times.

    Returns
    -------
    (n, L) bool
        True where light L is occluded from point n. A point at a light's
        position is not occluded.
    """
    p = np.asarray(points, np.float64).reshape(-1, 3)
    lights = np.array([l.position for l in scene.lights], np.float64).reshape(-1, 3)
    n, nl = len(p), len(lights)
    occ = np.zeros((n, nl), bool)
    if n == 0 or nl == 0:
        return occ
    o = np.repeat(p, nl, axis=0)
    q = np.tile(lights, (n, 1))
    d = q - o
    live = np.linalg.norm(d, axis=1) > 0
    idx = np.flatnonzero(live)
    result = np.zeros(len(o), bool)
    orig = o.copy()
    for _ in range(5):
        if idx.size == 0:
            break
        r = trace_oracle(scene, o[idx], d[idx], timeout=timeout, no_cache=no_cache, jobs=jobs, any_object=True)
        # t measured from the original point, in units of d
        t = np.where(r["hit"], np.linalg.norm(r["P"] - orig[idx], axis=1) / np.linalg.norm(d[idx], axis=1), np.inf)
        blocked = r["hit"] & (t > SHADOW_T_MIN) & (t < SHADOW_T_MAX)
        result[idx[blocked]] = True
        again = r["hit"] & (t <= SHADOW_T_MIN)
        o[idx[again]] = r["P"][again]
        d[idx[again]] = q[idx[again]] - orig[idx[again]]  # keep the direction and its length
        idx = idx[again]
    return result.reshape(n, nl)


def tlist_oracle(scene, origins, directions, object_index: int, *, max_hits: int = 32,
                 timeout: float = DEFAULT_TIMEOUT, no_cache: bool = False, jobs: int | None = None,
                 memory: int = DEFAULT_MEMORY) -> dict:
    """All surface crossings of one top-level object along each ray, by repeated ``trace()``.

    After each hit at P the ray is traced again from P itself (same
    direction). ``trace()`` ignores hits closer than 1e-4 (world units) to
    the new origin, so that is the step: two crossings less than 1e-4 apart
    show up as one. POV-Ray evaluates the CSG afresh for every call, so each
    hit is a true boundary point of the solid (native CSG inside tests).

    Returns
    -------
    dict
        ``t`` (n, max_hits) in units of the given direction, sorted, +inf
        padded; ``N`` (n, max_hits, 3) outward normals; ``entering`` (n,
        max_hits) bool (N . d < 0); ``count`` (n,) int; ``truncated`` (n,)
        bool (max_hits reached); ``intervals``: list of (k, 2) arrays of
        (entry, exit) t, see :func:`tlist_intervals`.
    """
    o, d = _check_rays(origins, directions)
    n = len(o)
    K = int(max_hits)
    if K < 1:
        raise UsageError("max_hits must be at least 1")
    if not 0 <= int(object_index) < len(scene.objects):
        raise UsageError(f"object_index must be below {len(scene.objects)}")
    geometry, ids = _geometry(scene, merge=True)  # unions as merge: boundary crossings only
    ident = ids[int(object_index)]
    per_ray = "\n".join([
        "#declare RC_K = 0; #declare RC_GO = 1; #declare RC_Q = RC_O;",
        f"#while (RC_GO & (RC_K < {K}))",
        f"#declare RC_N = <0,0,0>; #declare RC_P = trace({ident}, RC_Q, RC_D, RC_N);",
        "#if (vlength(RC_N) > 0.5)",
        f'#write(RC_F, {_write_vec("RC_P")}, " ", {_write_vec("RC_N")}, " ")',
        "#declare RC_Q = RC_P; #declare RC_K = RC_K + 1;",
        "#else #declare RC_GO = 0; #end",
        "#end",
        '#write(RC_F, "\\n")',
    ])

    def parse(outs: list[bytes]) -> dict:
        P = np.zeros((n, K, 3))
        N = np.zeros((n, K, 3))
        count = np.zeros(n, np.int64)
        i = 0
        for blob in outs:
            for line in blob.decode().split("\n")[:-1] if blob else []:
                f = line.split()
                if i >= n:
                    raise ReferenceFailed("POV-Ray's t-list oracle wrote more results than rays")
                if len(f) % 12:
                    raise ReferenceFailed("POV-Ray's t-list oracle wrote a malformed line")
                c = len(f) // 12
                for j in range(c):
                    P[i, j] = _decode(f[12 * j:12 * j + 6])
                    N[i, j] = _decode(f[12 * j + 6:12 * j + 12])
                count[i] = c
                i += 1
        if i != n:
            raise ReferenceFailed(f"POV-Ray's t-list oracle wrote {i} results for {n} rays")
        return {"P": P, "N": N, "count": count}

    res = _cached_batches("povray-tlist", geometry, per_ray, o, d, parse, timeout=timeout, memory=memory,
                          jobs=jobs, no_cache=no_cache)
    count = res["count"]
    valid = np.arange(K)[None, :] < count[:, None]
    dn = np.linalg.norm(d, axis=1)
    t = np.where(valid, np.linalg.norm(res["P"] - o[:, None, :], axis=2) / dn[:, None], np.inf)
    entering = valid & (np.einsum("nkj,nj->nk", res["N"], d) < 0)
    out = {"t": t, "N": res["N"], "P": res["P"], "entering": entering, "count": count, "truncated": count >= K,
           "parse_time": float(res["parse_time"]), "wall_time": float(res["wall_time"])}
    out["intervals"] = tlist_intervals(t, entering, count)
    return out


def tlist_intervals(t: np.ndarray, entering: np.ndarray, count: np.ndarray) -> list[np.ndarray]:
    """(entry, exit) intervals from sorted crossings.

    An entry opens an interval and the next exit closes it; an exit with no
    open interval (the ray starts inside) closes one opened at -inf, and an
    interval still open after the last crossing closes at +inf (planes,
    half-spaces, or a truncated list). A repeated entry or exit (grazing
    hits) is ignored.
    """
    out = []
    for ti, ei, c in zip(t, entering, count, strict=True):
        iv: list[tuple[float, float]] = []
        start = None
        for j in range(int(c)):
            if ei[j]:
                if start is None:
                    start = ti[j]
            else:
                if start is None:
                    if not iv:
                        iv.append((-np.inf, ti[j]))
                else:
                    iv.append((start, ti[j]))
                    start = None
        if start is not None:
            iv.append((start, np.inf))
        out.append(np.array(iv, np.float64).reshape(-1, 2))
    return out
