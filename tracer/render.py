"""Rendering a scene into a frame: camera rays, chunks, AOVs, statistics."""

from __future__ import annotations

import os
import sys
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field

import numpy as np

from ._malloc import gc_paused, reuse_freed_memory
from .engine import Engine, ObjectStats
from .errors import RenderError, UsageError
from .plan import AOV_GROUPS, Plan, make_plan
from .scene import Camera, Scene
from .shading import DOCUMENTED, Integrator, PrimaryInfo

__all__ = ["render", "primary_rays", "pixel_rays", "RenderStats", "CHUNK_RAYS", "extent_report", "default_threads",
           "limit_threads", "auto_backend", "SMALL_RENDER_RAYS"]

# Rays traced together. Large enough to amortise numpy's per-call overhead,
# small enough that 1920x1080 at 4x4 samples stays far below 2 GB.
CHUNK_RAYS = 1 << 15


@dataclass
class RenderStats:
    """What a render did: rays of every kind, extents, timings and the plan."""

    rays: dict = field(default_factory=dict)
    objects: list = field(default_factory=list)
    seconds: float = 0.0
    pixels: int = 0
    samples: int = 1
    plan: dict = field(default_factory=dict)
    backend: str = ""
    threads: int = 1
    # The numba backend's tables and its kernels' first calls (load from the cache, or compile),
    # before the render clock starts: a fresh process pays 0.1-0.5 s of it, and a compile, minutes.
    kernel_load_seconds: float = 0.0
    # The engine: per-object records and the hierarchy (over SMALL_BUILD objects its builder is a
    # numba kernel, so a fresh process's numba set-up lands here rather than in the kernel load).
    build_seconds: float = 0.0

    def as_dict(self) -> dict:
        total = sum(self.rays.values())
        return {"rays": dict(self.rays), "rays_total": total, "seconds": self.seconds,
                "kernel_load_seconds": self.kernel_load_seconds, "build_seconds": self.build_seconds,
                "rays_per_second": total / self.seconds if self.seconds > 0 else 0.0,
                "pixels": self.pixels, "samples": self.samples, "extents": self.objects, "plan": self.plan,
                "backend": self.backend, "threads": self.threads}


def primary_rays(scene: Scene, *, rows: np.ndarray | None = None, samples: int = 1):
    """World-space primary rays, row-major, row 0 at the top of the image.

    Parameters
    ----------
    rows : (r,) int, optional
        Image rows to generate (all by default).
    samples : int
        k: a k x k grid of sub-pixel positions at ((a + 0.5)/k, (b + 0.5)/k).

    Returns
    -------
    origins : (m, 3) float64, all equal to the eye
    directions : (m, 3) float64, unnormalised (t = 1 on the image plane)
        m = len(rows) * N_C * k * k, ordered row, column, sub-row, sub-column.
    """
    cam = scene.camera
    nc, nr = cam.resolution
    rows = np.arange(nr) if rows is None else np.asarray(rows)
    sub = (np.arange(samples) + 0.5) / samples
    rr, cc, sy, sx = np.meshgrid(rows, np.arange(nc), sub, sub, indexing="ij")
    d = cam.directions((cc + sx).ravel().astype(float), (rr + sy).ravel().astype(float))
    o = np.broadcast_to(np.asarray(cam.eye, float), d.shape)
    return o, d


def _parse_aovs(aovs) -> tuple[str, ...]:
    if aovs is None:
        return ()
    if isinstance(aovs, str):
        aovs = [a.strip() for a in aovs.split(",") if a.strip()]
    out: list[str] = []
    for a in aovs:
        if a == "all":
            out.extend(AOV_GROUPS)
        elif a in AOV_GROUPS:
            out.append(a)
        else:
            raise UsageError(f"unknown AOV {a!r}; pass a comma-separated list of {', '.join(AOV_GROUPS)} or all")
    return tuple(dict.fromkeys(out))


def pixel_rays(scene: Scene, start: int, stop: int, *, samples: int = 1):
    """World-space primary rays of the pixels start..stop-1 in row-major order.

    The same rays as :func:`primary_rays` (pixel by pixel, sub-row, sub-column),
    for a run of pixels that need not be whole rows: tiles are cut by rays.

    Returns
    -------
    origins, directions : (m, 3) float64, m = (stop - start) * samples**2
    """
    cam = scene.camera
    nc = cam.resolution[0]
    pix = np.arange(start, stop)
    sub = (np.arange(samples) + 0.5) / samples
    r = (pix // nc)[:, None, None]
    c = (pix % nc)[:, None, None]
    x = np.broadcast_to(c + sub[None, None, :], (len(pix), samples, samples))
    y = np.broadcast_to(r + sub[None, :, None], (len(pix), samples, samples))
    d = cam.directions(x.ravel().astype(float), y.ravel().astype(float))
    o = np.broadcast_to(np.asarray(cam.eye, float), d.shape)
    return o, d


# A render this small is over before numba has set itself up (~1 s per process, even with
# every kernel cached): the CLI renders it on the numpy path, which gives the same bits.
SMALL_RENDER_RAYS = 2 * CHUNK_RAYS
# Up to this many camera rays, a scene of at most SIMPLE_OBJECTS plain objects (spheres, planes,
# cubes; no CSG, mesh or torus, no mirror or glass) also renders faster on the numpy path than
# numba sets itself up in a fresh process: 02_sphere and 09_shadow at 512 wide (issue 18,
# benchmarks/RESULTS.md: the numpy render is 3.5-4x the numba one there, while numba's
# set-up in a fresh process is several times both).
SIMPLE_RENDER_RAYS = 8 * CHUNK_RAYS
SIMPLE_OBJECTS = 2


def auto_backend(scene: Scene, *, samples: int | None = None) -> str:
    """The backend for one render in a fresh process (the CLI): ``$RAYCHECK_BACKEND`` if set,
    else numpy for a small render (at most SMALL_RENDER_RAYS camera rays, at most
    tracer.bvh.SMALL_BUILD objects, no mesh over that many faces) or a simple one (at most
    SIMPLE_RENDER_RAYS camera rays over at most SIMPLE_OBJECTS plain objects), else numba.
    Both backends give the same image (tests/test_backends.py)."""
    from .bvh import SMALL_BUILD
    from .engine import default_backend

    if os.environ.get("RAYCHECK_BACKEND"):
        return default_backend()
    nc, nr = scene.camera.resolution
    k = int(samples or scene.render.samples)
    big_mesh = any(n.shape == "mesh" and len(n.params.get("faces", ())) > SMALL_BUILD
                   for ob in scene.objects for n in ob.leaves())
    rays = nc * nr * k * k
    if rays <= SMALL_RENDER_RAYS and len(scene.objects) <= SMALL_BUILD and not big_mesh:
        return "numpy"
    plain = all(not ob.is_csg and ob.shape in ("sphere", "plane", "cube")
                and (ob.material is None or (ob.material.reflect == 0 and ob.material.transmit == 0))
                for ob in scene.objects)
    if rays <= SIMPLE_RENDER_RAYS and len(scene.objects) <= SIMPLE_OBJECTS and plain:
        return "numpy"
    return "numba"


def default_threads() -> int:
    """Render threads: ``$RAYCHECK_THREADS``, else every core of this process."""
    env = os.environ.get("RAYCHECK_THREADS")
    if env and env.isdigit() and int(env) > 0:
        return int(env)
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def limit_threads(n: int = 1) -> None:
    """For pool and Dask workers: at most ``n`` render threads per process.

    Sets ``RAYCHECK_THREADS`` (render's default), ``NUMBA_NUM_THREADS`` and the
    BLAS/OpenMP counts, so that k workers on k cores do not each start a thread
    per core. Call it first in a worker (e.g. a pool's ``initializer``).
    """
    for var in ("RAYCHECK_THREADS", "NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                "MKL_NUM_THREADS"):
        os.environ[var] = str(int(n))


def render(scene: Scene, *, samples: int | None = None, aovs=None, plan: Plan | None = None,
           precision: str | None = None, extents: bool | None = None, progress: bool = False,
           stats: RenderStats | None = None, backend: str | None = None, threads: int | None = None) -> dict:
    """Render a scene.

    Parameters
    ----------
    scene : Scene
    samples : int, optional
        Overrides ``render.samples`` (k x k rays per pixel, box filter).
    aovs : str or sequence of str, optional
        AOV groups: ``Z``, ``P``, ``N``, ``id``, ``lit`` or ``all``.
    plan : Plan, optional
        Defaults to :func:`tracer.plan.make_plan` (stages the scene needs).
    progress : bool
        Print progress to stderr.
    stats : RenderStats, optional
        Filled with ray counts, extent statistics and timings.
    backend : {'numba', 'numpy'}, optional
        Intersection backend (tracer.engine.default_backend by default).
    threads : int, optional
        Tiles traced at once, in threads of this process (default: every core,
        or ``$RAYCHECK_THREADS``). The image does not depend on it: tiles are
        cut by a fixed number of rays, whatever the thread count.

    Returns
    -------
    dict of str to (N_R, N_C) arrays
        ``R, G, B`` float64 and the requested AOV channels (see tracer.imageio).

    Raises
    ------
    RenderError
        If any output channel holds NaN (never written out).
    """
    aov_groups = _parse_aovs(aovs)
    k = int(samples or scene.render.samples)
    if not 1 <= k <= 64:
        raise UsageError("samples must be between 1 and 64")
    n_threads = default_threads() if threads is None else int(threads)
    if n_threads < 1:
        raise UsageError("threads must be at least 1")
    plan = plan or make_plan(scene, aovs=aov_groups)
    if aov_groups and plan.aovs != aov_groups:
        plan.aovs = aov_groups
    t_build = time.perf_counter()
    with gc_paused():  # 10^5 objects' records, none of them garbage
        eng = Engine(scene, precision=precision, extents=extents, backend=backend)
    build = time.perf_counter() - t_build
    nc, nr = scene.camera.resolution
    n_lights = len(scene.lights)
    rgb = np.zeros((nr, nc, 3))
    frame_aov = {}
    if aov_groups:
        frame_aov = {"Z": np.full((nr, nc), np.inf), "P": np.zeros((nr, nc, 3)), "N": np.zeros((nr, nc, 3)),
                     "id": np.full((nr, nc), -1, np.int64), "lit": np.zeros((nr, nc, n_lights))}
    flat_rgb = rgb.reshape(-1, 3)
    flat_aov = {key: arr.reshape((nr * nc,) + arr.shape[2:]) for key, arr in frame_aov.items()}
    # Tiles of a fixed number of rays (not rows): memory is bounded by the tile,
    # and the cut does not depend on the thread count.
    per_tile = max(1, CHUNK_RAYS // (k * k))
    tiles = [(p0, min(nr * nc, p0 + per_tile)) for p0 in range(0, nr * nc, per_tile)]
    job = _TileJob(scene, eng, plan, k, aov_groups, n_lights, count=stats is not None)
    kernel_load = 0.0
    if eng.backend == "numba" and tiles:
        tk = time.perf_counter()
        # The kernels' tables are part of building the engine (not of the render time), once,
        # before the threads start (the first call may compile).
        eng.compiled()
        # So is a kernel's first call in a process, which loads it from the cache (or compiles
        # it): a few pixels from the middle row, rendered and thrown away, load what the render
        # calls, so that the render seconds are the tracing (within a few ms of a warm process).
        mid = (nr // 2) * nc
        _TileJob(scene, eng, plan, k, aov_groups, n_lights, count=False).run((mid, mid + min(nc, 64)))
        kernel_load = time.perf_counter() - tk
    t0 = time.perf_counter()
    progress_state = [t0, 0]
    rays_total: Counter = Counter()
    obj_stats: defaultdict = defaultdict(ObjectStats)  # by object index, made on first use (numpy path)
    obj_counts = [None]  # the kernels' counts, (objects, 3), summed over tiles

    def collect(res):
        (p0, p1), col, aov, rays, ostats, counts = res
        flat_rgb[p0:p1] = col
        if aov is not None:
            for key, arr in aov.items():
                flat_aov[key][p0:p1] = arr
        rays_total.update(rays)
        for i, st in (ostats or {}).items():
            obj_stats[i].add(st)
        if counts is not None:
            obj_counts[0] = counts if obj_counts[0] is None else obj_counts[0] + counts
        progress_state[1] += (p1 - p0) / nc
        _progress(progress, progress_state, nr, t0)

    n_workers = max(1, min(n_threads, len(tiles)))
    # Each tile frees what the next allocates again: keep it in the heap (tracer/_malloc.py).
    with reuse_freed_memory():
        if n_workers > 1:
            from concurrent.futures import ThreadPoolExecutor

            # Threads, not processes: the kernels release the GIL, numpy does for its
            # large loops, and a killed render leaves no child behind.
            with ThreadPoolExecutor(n_workers, thread_name_prefix="raycheck-tile") as pool:
                for res in pool.map(job.run, tiles):
                    collect(res)
        else:
            for tile in tiles:
                collect(job.run(tile))
        # Tracing and shading only: building the engine is before t0, giving memory back after this.
        elapsed = time.perf_counter() - t0
    frame = {"R": rgb[..., 0], "G": rgb[..., 1], "B": rgb[..., 2]}
    if aov_groups:
        if "Z" in aov_groups:
            frame["Z"] = frame_aov["Z"]
        if "P" in aov_groups:
            frame.update({f"P.{a}": frame_aov["P"][..., i] for i, a in enumerate("XYZ")})
        if "N" in aov_groups:
            frame.update({f"N.{a}": frame_aov["N"][..., i] for i, a in enumerate("XYZ")})
        if "id" in aov_groups:
            frame["id"] = frame_aov["id"]
        if "lit" in aov_groups:
            frame.update({f"lit.{i}": frame_aov["lit"][..., i] for i in range(n_lights)})
    for name, arr in frame.items():
        bad = np.isnan(arr) if name == "Z" else ~np.isfinite(arr)
        if np.any(bad):
            r, c = np.argwhere(bad)[0]
            raise RenderError(f"{scene.source}: channel {name} is not finite at row {r}, column {c}; "
                              "nothing was written (please report this scene)")
    if stats is not None:
        stats.rays = dict(rays_total)
        none = ObjectStats()
        if obj_counts[0] is not None:
            for i in np.nonzero(obj_counts[0][:, 0])[0]:
                st = obj_stats[int(i)]
                st.rays += int(obj_counts[0][i, 0])
                st.extent_hits += int(obj_counts[0][i, 1])
                st.primitive_tests += int(obj_counts[0][i, 2])
        stats.objects = [{"object": ob.index, "name": ob.node.name, "bounded": ob.bounded,
                          **obj_stats.get(ob.index, none).summary()} for ob in eng.objects]
        stats.seconds = elapsed
        stats.kernel_load_seconds = kernel_load
        stats.build_seconds = build
        stats.pixels = nc * nr
        stats.samples = k
        stats.plan = plan.as_dict()
        stats.backend = eng.backend
        stats.threads = n_workers
    return frame


def _progress(enabled, state, nr, t0):
    if not enabled:
        return
    now = time.perf_counter()
    tty = sys.stderr.isatty()
    done = state[1] / nr
    if now - state[0] > (0.5 if tty else 5.0) or (tty and done >= 1 - 1e-9):
        state[0] = now
        lead = "\r" if tty else ""
        end = "" if (tty and done < 1 - 1e-9) else "\n"
        print(f"{lead}rendering {100 * min(done, 1.0):5.1f}%  {now - t0:6.1f} s", end=end, file=sys.stderr,
              flush=True)


class _TileJob:
    """Renders a run of pixels: colours, AOVs, ray counts and extent statistics.

    Thread-safe: each call has its own Integrator (ray counters) and its own
    extent-statistics sink; the engine is read-only.
    """

    def __init__(self, scene, eng, plan, k, aov_groups, n_lights, *, count: bool):
        self.scene, self.eng, self.plan = scene, eng, plan
        self.k, self.aov_groups, self.n_lights = k, aov_groups, n_lights
        self.count = count

    def run(self, tile):
        scene, eng, k = self.scene, self.eng, self.k
        p0, p1 = tile
        integ = Integrator(eng, self.plan)
        # One ObjectStats per object this tile's rays reach (made on first use: 10^5 objects).
        sink = defaultdict(ObjectStats) if self.count else None
        eng.stats_sink(sink)
        rays = pixel_rays
        radiance = integ.radiance
        if eng.backend == "numba":
            from .kernels.tree import tree_ok, tree_radiance

            if type(scene.camera).directions is Camera.directions:
                # Camera.directions compiled (a camera that brings its own keeps it).
                from .kernels.camera import pixel_rays as rays

            # Convention switches (shading.Conventions) live on the numpy path only.
            if tree_ok(integ) and integ.conventions == DOCUMENTED:
                # The light tree compiled, a generation at a time (tracer/kernels/tree.py).
                def radiance(o, d, depth, **kw):
                    return tree_radiance(integ, o, d, **kw)
        try:
            o, d = rays(scene, p0, p1, samples=k)
            info = PrimaryInfo(len(o), self.n_lights, eng.dtype) if (self.aov_groups and k == 1) else None
            col = radiance(eng.to_local(o), d.astype(eng.dtype, copy=False), 1, primary=info)
            if k > 1:
                col = col.reshape(p1 - p0, k * k, 3).mean(axis=1)
            aov = None
            if self.aov_groups:
                if info is None:
                    # The AOVs belong to the pixel-centre ray, which a k x k grid
                    # with even k does not contain: trace it separately.
                    oc, d = rays(scene, p0, p1, samples=1)
                    info = PrimaryInfo(len(oc), self.n_lights, eng.dtype)
                    radiance(eng.to_local(oc), d.astype(eng.dtype, copy=False), 1, primary=info, kind="aov")
                aov = _aovs(p1 - p0, info, eng, d)
        finally:
            counts = eng.stats_sink(None)
        return tile, col, aov, dict(integ.rays), sink, counts


def _aovs(n_pix, info: PrimaryInfo, eng: Engine, d_world) -> dict:
    h = info.hits
    assert h is not None  # the primary pass has filled it in
    hit = h.obj >= 0
    shape = (n_pix,)
    dl = np.sqrt(np.einsum("ij,ij->i", d_world, d_world))
    z = np.where(hit, h.t.astype(float) * dl, np.inf)
    p = np.where(hit[:, None], eng.to_world(info.p.astype(float)), 0.0)
    return {"Z": z.reshape(shape), "P": p.reshape(shape + (3,)),
            "N": np.where(hit[:, None], info.n_out.astype(float), 0.0).reshape(shape + (3,)),
            "id": h.obj.reshape(shape),
            "lit": np.where(hit[:, None], info.lit, 0.0).reshape(shape + (info.lit.shape[1],))}


def extent_report(scene: Scene, *, samples: int | None = None) -> list[dict]:
    """The seed's extent cost model, predicted and measured, per top-level object.

    Renders twice, with extents and without. With extents, N rays meet the
    object's box (T each) and a fraction f of them go on to the primitive (mT
    each): t_E = NT(1 + fm). Without, every ray is tested against the
    primitive: t_N = NmT. The seed's slide writes the ratio t_E/t_N as
    m/(1 + fm); that is the speedup t_N/t_E, reported here beside the measured
    t_N/t_E (the object's own intersection time in the two renders).

    Returns
    -------
    list of dict
        ``object``, ``name``, ``N``, ``f``, ``m``, ``predicted_speedup``,
        ``measured_speedup``, ``t_with_s``, ``t_without_s``. Unbounded objects
        (planes) have no extent and report neither speedup.
    """
    with_ext, without = RenderStats(), RenderStats()
    # The model needs T and mT, timed per object: only the numpy reference path
    # times its box and primitive tests (the compiled kernels count them only).
    render(scene.with_render(extents=True), samples=samples, stats=with_ext, backend="numpy", threads=1)
    render(scene.with_render(extents=False), samples=samples, stats=without, backend="numpy", threads=1)
    rows = []
    for a, b in zip(with_ext.objects, without.objects, strict=True):
        t_e = a["t_extent_s"] + a["t_primitive_s"]
        t_n = b["t_primitive_s"]
        n_all = b["N"]  # every ray is tested when there are no extents
        if not a["bounded"] or n_all == 0:
            rows.append({"object": a["object"], "name": a["name"], "N": n_all, "f": 1.0, "m": None,
                         "predicted_speedup": None, "measured_speedup": None, "t_with_s": t_e, "t_without_s": t_n,
                         "note": "unbounded: no extent"})
            continue
        # The seed's model, per object: T per box test and mT per primitive test,
        # both measured with extents on; f over all N rays of the render.
        per_box = a["t_extent_s"] / a["N"] if a["N"] else 0.0
        per_prim = a["t_primitive_s"] / a["primitive_tests"] if a["primitive_tests"] else 0.0
        m = per_prim / per_box if per_box > 0 else 0.0
        f = a["extent_hits"] / n_all if "extent_hits" in a else a["f"] * a["N"] / n_all
        rows.append({"object": a["object"], "name": a["name"], "N": n_all, "f": f, "m": m,
                     "predicted_speedup": m / (1 + f * m) if m > 0 else None,
                     "measured_speedup": t_n / t_e if t_e > 0 else None, "t_with_s": t_e, "t_without_s": t_n,
                     "note": "measured includes the hierarchy: only rays that reach an object's box test it"})
    return rows
