"""Our tracer beside POV-Ray 3.7 on the same exported scenes, at equal thread counts (issue 11).

    python benchmarks/vs_povray.py [--repeats 3] [--threads 1,2] [--out benchmarks/RESULTS.md] [--quick]

Extends bench_references.py's approach: every POV-Ray run is real (no cache),
AA off; ours and POV-Ray's runs are interleaved and the minimum of REPEATS is
kept. Ours is render()'s own render seconds (RenderStats.seconds: tracing and
shading, after the scene is loaded and the engine built); POV-Ray's is its
own Trace Time. POV-Ray +WT1 is set against --threads 1, +WT2 against
--threads 2, and so on, stated in every table.

Sections:
1. the six suite scenes at 512 wide (their own aspect ratio);
2. N non-overlapping random spheres over a floor at 256x256, N = 10 .. 10^5,
   radii ~ 1/sqrt(N), with the growth ratio from 10 to 10^4, and our wall time
   (YAML load + engine build + render, default threads) at 10^4;
3. a 10^5-triangle mesh at 512x512;
4. Mrays/s for primary and shadow rays;
5. peak RSS of a 1920x1080, 4x4-sample render with every AOV (a fresh process);
6. ``--wall`` (section ``wall``, issue 18): whole processes, as a user at the shell meets them --
   ``raycheck render SCENE -o out.png --threads n`` against ``povray`` on the same export
   (the same options as the reference runs, outside the sandbox), wall clock from start to
   exit, the six scenes at 512 wide, one thread each and every core each; and 10^4 random
   spheres from YAML in one ``raycheck render`` call.

The machine is shared: figures are noisy (POV-Ray's Trace Time is wall-clock).
Speed lives here, never in the tests.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from raycheck.reports.suite import BUILTIN_SUITE
from raycheck.tracer import RenderStats, load_scene, render, scene_from_dict

SCENES = ["02_sphere", "09_shadow", "13_mirror", "19_csg_drilled_cube", "26_showcase", "27_many_objects"]
SPHERE_COUNTS = [10, 100, 1000, 10000, 99_999]  # objects with the floor: at most 10^5 (tracer.spec LIMITS)


def machine() -> str:
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg() if hasattr(os, "getloadavg") else ("?",)
    import numba

    return (f"{platform.node()}: {cpu}, {os.cpu_count()} logical cores, Python {platform.python_version()}, "
            f"numpy {np.__version__}, numba {numba.__version__}; load average at start "
            f"{', '.join(f'{x:.1f}' for x in load)} (shared machine: the figures are noisy)")


def resized(scene, width: int, height: int | None = None):
    cam = scene.camera
    nc, nr = cam.resolution
    h = height or max(1, round(width * nr / nc))
    cam = dataclasses.replace(cam, resolution=(width, h))
    return dataclasses.replace(scene, camera=cam, render=dataclasses.replace(scene.render, samples=1))


def sphere_field(n: int, *, res: int = 256, seed: int = 1) -> dict:
    """N non-overlapping spheres on a jittered grid over a floor; radii ~ 1/sqrt(N)."""
    rng = np.random.default_rng(seed)
    g = int(np.ceil(np.sqrt(n)))
    cell = 8.0 / g
    r = min(1.5 / np.sqrt(n), 0.45 * cell)
    idx = rng.permutation(g * g)[:n]
    x = -4 + (idx % g + 0.5) * cell + rng.uniform(-1, 1, n) * (0.5 * cell - r)
    z = -4 + (idx // g + 0.5) * cell + rng.uniform(-1, 1, n) * (0.5 * cell - r)
    objs = [{"name": "floor", "shape": "plane", "material": "floor", "transform": [{"translate": [0, -1, 0]}]}]
    objs += [{"shape": "sphere", "material": "ball",
              "transform": [{"scale": round(float(r), 6)}, {"translate": [round(float(x[i]), 6),
                                                                           round(-1 + float(r), 6),
                                                                           round(float(z[i]), 6)]}]}
             for i in range(n)]
    return {"camera": {"eye": [0, 5, 7], "look_at": [0, -1, 0], "fov": 50, "resolution": [res, res]},
            "lights": [{"position": [4, 9, 6]}],
            "materials": {"floor": {"color": [0.8, 0.8, 0.7]},
                          "ball": {"color": [0.9, 0.3, 0.2], "specular": 0.4, "shininess": 30}},
            "objects": objs}


def mesh_scene(n_tri: int = 100_000, *, res: int = 512) -> dict:
    """A UV sphere of about n_tri triangles over a floor."""
    nu = int(np.sqrt(n_tri / 2))
    nv = max(3, n_tri // (2 * nu))
    th = np.linspace(0, np.pi, nv + 1)
    ph = np.linspace(0, 2 * np.pi, nu + 1)[:-1]
    T, P = np.meshgrid(th, ph, indexing="ij")
    v = np.stack([np.sin(T) * np.cos(P), np.cos(T), np.sin(T) * np.sin(P)], -1).reshape(-1, 3)
    faces = []
    for i in range(nv):
        for j in range(nu):
            a, b = i * nu + j, i * nu + (j + 1) % nu
            c, d = a + nu, b + nu
            faces += [[a, c, b], [b, c, d]]
    return {"camera": {"eye": [0, 1.5, 4], "look_at": [0, 0, 0], "fov": 45, "resolution": [res, res]},
            "lights": [{"position": [4, 7, 5]}],
            "materials": {"floor": {"color": [0.75, 0.75, 0.7]}, "m": {"color": [0.2, 0.5, 0.9],
                                                                         "specular": 0.3, "shininess": 20}},
            "objects": [{"name": "floor", "shape": "plane", "material": "floor",
                         "transform": [{"translate": [0, -1, 0]}]},
                        {"name": "mesh", "shape": "mesh", "material": "m", "vertices": v.round(9).tolist(),
                         "faces": faces}]}


def ours(scene, threads: int) -> tuple[float, RenderStats]:
    st = RenderStats()
    render(scene, stats=st, threads=threads)
    return st.seconds, st


def pov(scene, threads: int) -> float:
    from raycheck.reference import povray

    return povray.render(scene, samples=1, no_cache=True, threads=threads).trace_time


def side_by_side(scene, threads: int, repeats: int, pov_ok: bool):
    """Interleaved runs, minimum of each side: (ours s, POV-Ray trace s, our stats of the best run)."""
    best_o, best_st, best_p = np.inf, None, np.inf
    for _ in range(repeats):
        t, st = ours(scene, threads)
        if t < best_o:
            best_o, best_st = t, st
        if pov_ok:
            best_p = min(best_p, pov(scene, threads))
    return best_o, (best_p if pov_ok else float("nan")), best_st


def mrays(st: RenderStats) -> str:
    prim = st.rays.get("primary", 0)
    sh = st.rays.get("shadow", 0)
    return (f"{prim / st.seconds / 1e6:.2f} primary, {sh / st.seconds / 1e6:.2f} shadow, "
            f"{sum(st.rays.values()) / st.seconds / 1e6:.2f} all")


def wall_from_yaml(d: dict) -> tuple[float, float, float, float]:
    """(load s, build+render wall s, render s, total) of a scene written as YAML, default threads."""
    import yaml

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scene.yaml"
        dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)
        path.write_text(yaml.dump(d, Dumper=dumper, default_flow_style=True))
        t0 = time.perf_counter()
        scene = load_scene(path)
        t1 = time.perf_counter()
        st = RenderStats()
        render(scene, stats=st)
        t2 = time.perf_counter()
    return t1 - t0, t2 - t1, st.seconds, t2 - t0


MEMORY_PROBE = """
import resource, sys, time
sys.path.insert(0, {bench!r})
from vs_povray import sphere_field
from raycheck.tracer import render, scene_from_dict
d = sphere_field(10, res=256)
d["camera"]["resolution"] = [1920, 1080]
scene = scene_from_dict(d)
t0 = time.perf_counter()
frame = render(scene, samples=4, aovs="all")
rss_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(f"{{time.perf_counter() - t0:.1f}} {{rss_mib:.0f}} {{len(frame)}}")
"""


def _povray_whole_run(text: str, width: int, height: int, threads: int, tmp: Path) -> float:
    """Wall seconds of one ``povray`` process rendering ``text`` (the reference options, no sandbox)."""
    from raycheck.reference.povray_sandbox import _pov_args

    (tmp / "scene.pov").write_text(text)
    (tmp / "empty.ini").write_text("")
    (tmp / "home").mkdir(exist_ok=True)
    env = {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": str(tmp / "home"),
           "POVINI": str(tmp / "empty.ini")}
    argv = ["povray"] + _pov_args("scene.pov", "out.png", width, height, threads=threads)
    t0 = time.perf_counter()
    r = subprocess.run(argv, cwd=tmp, env=env, capture_output=True, timeout=600)
    t = time.perf_counter() - t0
    if r.returncode != 0 or not (tmp / "out.png").exists():
        raise RuntimeError(f"povray failed: {r.stderr.decode(errors='replace')[-500:]}")
    return t


def _raycheck_whole_run(yaml_path: Path, threads: int | None, tmp: Path, *, stats: bool = False) -> tuple[float, dict]:
    """Wall seconds of one ``raycheck render`` process (and its --stats JSON when asked)."""
    import json

    exe = Path(sys.executable).with_name("raycheck")
    argv = [str(exe) if exe.exists() else "raycheck", "render", str(yaml_path), "-o", str(tmp / "ours.png"), "-q"]
    if threads:
        argv += ["--threads", str(threads)]
    if stats:
        argv += ["--stats", str(tmp / "stats.json")]
    t0 = time.perf_counter()
    r = subprocess.run(argv, capture_output=True, text=True, timeout=600)
    t = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"raycheck render failed: {r.stderr[-500:]}")
    return t, (json.loads((tmp / "stats.json").read_text()) if stats else {})


def _scene_yaml_at(name: str, width: int, folder: Path) -> tuple[Path, object]:
    """The suite scene's YAML with camera.resolution at ``width`` (its aspect kept) and 1 sample,
    written into ``folder`` beside copies of the suite's mesh files."""
    import shutil

    import yaml

    for ply in BUILTIN_SUITE.glob("*.ply"):
        if not (folder / ply.name).exists():
            shutil.copy(ply, folder / ply.name)
    doc = yaml.safe_load((BUILTIN_SUITE / f"{name}.yaml").read_text())
    nc, nr = doc["camera"]["resolution"]
    doc["camera"]["resolution"] = [width, max(1, round(width * nr / nc))]
    doc.setdefault("render", {})["samples"] = 1
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(doc, default_flow_style=None, sort_keys=False))
    return path, load_scene(path)


def wall_section(out, table_head, *, threads: list[int], repeats: int, pov_ok: bool, scenes=SCENES) -> None:
    """Section 6: whole processes, ours against POV-Ray's, interleaved, minimum of ``repeats``."""
    from raycheck.exporters.povray import to_sdl

    out("## Whole processes: `raycheck render` against `povray`, 512 wide (issue 18)")
    out()
    out("Wall clock from process start to exit on both sides (ours: the CLI with its imports, scene load, "
        "kernel load from a warm cache and PNG write; POV-Ray: its start, parse, bounding, trace and PNG "
        "write), interleaved, minimum of "
        f"{repeats}. Ours' `--stats` render seconds and kernel-load seconds are from the best run.")
    out()
    table_head(["scene", "threads", "ours wall s", "POV-Ray wall s", "ours / POV-Ray", "ours render s (--stats)",
                "ours kernel load s", "ours build s", "backend"])
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        for name in scenes:
            path, scene = _scene_yaml_at(name, 512, tmp)
            nc, nr = scene.camera.resolution
            text = to_sdl(scene, samples=1).text
            _raycheck_whole_run(path, 1, tmp)  # the kernel cache filled for this scene's kernels
            for th in threads:
                best_o, best_p, best_st = np.inf, np.inf, {}
                for _ in range(repeats):
                    t, st = _raycheck_whole_run(path, th, tmp, stats=True)
                    if t < best_o:
                        best_o, best_st = t, st
                    if pov_ok:
                        best_p = min(best_p, _povray_whole_run(text, nc, nr, th, tmp))
                ratio = best_o / best_p if pov_ok else float("nan")
                load = best_st.get("kernel_load_seconds")
                out(f"| {name} | {th} | {best_o:.2f} | {best_p:.2f} | {ratio:.2f} | {best_st.get('seconds', 0):.3f} | "
                    f"{'-' if load is None else f'{load:.3f}'} | {best_st.get('build_seconds', 0) or 0:.3f} | "
                    f"{best_st.get('backend', '?')} |")
        out()
        import yaml

        path = tmp / "spheres_1e4.yaml"
        dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)
        path.write_text(yaml.dump(sphere_field(10_000), Dumper=dumper, default_flow_style=True))
        # Plain calls timed (--stats would add writing 10^4 objects' extent counts as JSON), then
        # one call with --stats for the split.
        best = min(_raycheck_whole_run(path, None, tmp)[0] for _ in range(repeats))
        _, st = _raycheck_whole_run(path, None, tmp, stats=True)
        out(f"10^4 random spheres over a floor, 256x256, from YAML: one `raycheck render` process, default threads, "
            f"{best:.2f} s wall (minimum of {repeats}; in a --stats call: engine build "
            f"{st.get('build_seconds', 0) or 0:.3f} s, kernel load {st.get('kernel_load_seconds', 0) or 0:.3f} s, "
            f"render {st.get('seconds', 0):.3f} s; target < 2 s).")
        out()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", default="1,2", help="comma-separated thread counts (both sides)")
    ap.add_argument("--out", default=str(Path(__file__).with_name("RESULTS.md")))
    ap.add_argument("--quick", action="store_true", help="spheres up to 10^4, no mesh, no memory probe")
    ap.add_argument("--skip", default="", help="comma-separated sections to skip: scenes,spheres,mesh,memory,wall")
    ap.add_argument("--wall", action="store_true",
                    help="only the whole-process section (raycheck render against povray, one thread and every "
                         "core each); with --append, added to --out")
    ap.add_argument("--scenes", default=",".join(SCENES), help="comma-separated suite scenes (--wall and scenes)")
    ap.add_argument("--append", action="store_true", help="add to the --out file instead of starting it")
    ap.add_argument("--runs", type=int, default=1,
                    help="run the scene section this many times and add each run's ratio and the medians "
                         "(the VM is noisy: one run's ratio near a target means little)")
    a = ap.parse_args(argv)
    from raycheck.reference import povray

    pov_ok, pov_why = povray.available()
    threads = [int(t) for t in a.threads.split(",")]
    skip = set(filter(None, a.skip.split(",")))
    if a.wall:
        skip |= {"scenes", "spheres", "mesh", "memory"}
    lines = ["# raycheck vs POV-Ray 3.7 (benchmarks/vs_povray.py)", "",
             f"Machine: {machine()}", "",
             f"POV-Ray: {pov_why if pov_ok else 'not available: ' + pov_why}. AA off, no cache; runs interleaved, "
             f"minimum of {a.repeats}. Ours: render() seconds (backend numba) after load and build; POV-Ray: its "
             "Trace Time. Thread counts are equal on both sides (POV-Ray +WTn vs --threads n).", ""]

    def out(s=""):
        print(s, flush=True)
        lines.append(s)
        Path(a.out).write_text("\n".join(lines) + "\n")  # as it goes: a long run keeps what it measured

    def table_head(cols):
        out("| " + " | ".join(cols) + " |")
        out("|" + "---|" * len(cols))

    if a.append and Path(a.out).exists():
        lines = Path(a.out).read_text().rstrip("\n").split("\n") + ["", f"(appended; load average now "
                                                                      f"{os.getloadavg()[0]:.1f})", ""]
    for line in lines:
        print(line)
    if "scenes" not in skip:
        out("## Suite scenes at 512 wide")
        out()
        table_head(["scene", "size", "threads", "ours s", "POV-Ray trace s", "ours / POV-Ray", "Mrays/s (ours)"])
        scenes = {name: resized(load_scene(BUILTIN_SUITE / f"{name}.yaml"), 512) for name in a.scenes.split(",")}
        runs: dict = {}  # (scene, threads) -> [(ours s, POV-Ray s), ...], one per run
        for name, scene in scenes.items():
            render(resized(scene, 32), threads=1)  # warm: kernels loaded
            for th in threads:
                t_o, t_p, st = side_by_side(scene, th, a.repeats, pov_ok)
                runs[name, th] = [(t_o, t_p)]
                nc, nr = scene.camera.resolution
                out(f"| {name} | {nc}x{nr} | {th} | {t_o:.3f} | {t_p:.3f} | {t_o / t_p:.2f} | {mrays(st)} |")
        out()
        if a.runs > 1:
            # The whole section again, run after run (not scene after scene), so that a slow spell
            # of the machine lands in one run of every scene rather than in every run of one.
            for _ in range(a.runs - 1):
                for name, scene in scenes.items():
                    for th in threads:
                        t_o, t_p, _st = side_by_side(scene, th, a.repeats, pov_ok)
                        runs[name, th].append((t_o, t_p))
            out(f"## The scene section {a.runs} times: each run's ratio, and the medians")
            out()
            table_head(["scene", "threads", "ours / POV-Ray, per run", "median", "best ours s", "best POV-Ray s"])
            for (name, th), v in runs.items():
                r = [o / p for o, p in v]
                out(f"| {name} | {th} | {', '.join(f'{x:.2f}' for x in r)} | {float(np.median(r)):.2f} | "
                    f"{min(o for o, _ in v):.3f} | {min(p for _, p in v):.3f} |")
            out()
    if "spheres" not in skip:
        counts = [n for n in SPHERE_COUNTS if not (a.quick and n > 10_000)]
        out("## Random spheres over a floor, 256x256 (growth with N)")
        out()
        th = threads[0]
        table_head(["N", "threads", "ours s", "POV-Ray trace s", "ours / POV-Ray", "Mrays/s (ours)"])
        res = {}
        for n in counts:
            scene = scene_from_dict(sphere_field(n))
            t_o, t_p, st = side_by_side(scene, th, a.repeats if n <= 10_000 else 1, pov_ok)
            res[n] = (t_o, t_p)
            out(f"| {n} | {th} | {t_o:.3f} | {t_p:.3f} | {t_o / t_p:.2f} | {mrays(st)} |")
        if 10 in res and 10_000 in res:
            out()
            out(f"Growth 10 -> 10^4: ours {res[10_000][0] / res[10][0]:.2f}x, POV-Ray "
                f"{res[10_000][1] / res[10][1]:.2f}x (target: ours <= 3x).")
        load, rest, rsec, total = wall_from_yaml(sphere_field(10_000))
        out()
        out(f"Wall time at 10^4 spheres, default threads, from the YAML file: {total:.2f} s "
            f"(load {load:.2f} s, build + render {rest:.2f} s of which render {rsec:.2f} s; target < 3 s).")
        out()
    if "mesh" not in skip and not a.quick:
        out("## A 10^5-triangle mesh, 512x512")
        out()
        d = mesh_scene()
        t0 = time.perf_counter()
        scene = scene_from_dict(d)
        t_load = time.perf_counter() - t0
        table_head(["triangles", "threads", "ours s", "POV-Ray trace s", "ours / POV-Ray", "Mrays/s (ours)"])
        for th in threads:
            t_o, t_p, st = side_by_side(scene, th, a.repeats, pov_ok)
            out(f"| {len(d['objects'][1]['faces'])} | {th} | {t_o:.3f} | {t_p:.3f} | {t_o / t_p:.2f} | {mrays(st)} |")
        out(f"(scene from a dict in {t_load:.2f} s)")
        out()
    if "memory" not in skip and not a.quick:
        out("## Peak memory: 1920x1080, 4x4 samples, every AOV (fresh process, default threads)")
        out()
        code = MEMORY_PROBE.format(bench=str(Path(__file__).parent))
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=1800)
        if r.returncode == 0:
            secs, rss, _ = r.stdout.split()
            out(f"Peak RSS {rss} MB (target <= 2048 MB), render {secs} s.")
        else:
            out(f"memory probe failed: {r.stderr.strip().splitlines()[-1:]}")
        out()
    if "wall" not in skip:
        wall_section(out, table_head, threads=sorted({1, os.cpu_count() or 1}) if a.wall else threads,
                     repeats=a.repeats, pov_ok=pov_ok, scenes=a.scenes.split(","))
    Path(a.out).write_text("\n".join(lines) + "\n")
    print(f"wrote {a.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
