"""``raycheck``: the command line.

Every command is a few lines over the library. Errors from the exception
family become one line on stderr and an exit status:

    0 success, 1 failure (a gate failed, a render broke), 2 bad input or usage,
    3 a reference a gate needs is missing (strict mode).

Set ``RAYCHECK_DEBUG=1`` to see tracebacks of unexpected errors.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from raycheck.tracer.errors import RaycheckError, UsageError

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit status 2
        raise UsageError(f"{self.prog}: {message} (see --help)")


def _json_out(obj, path: str | None):
    text = json.dumps(obj, indent=2, default=_json_default)
    if path in (None, "-"):
        print(text)
    else:
        _write_text(path, text + "\n")


def _json_default(x):
    import numpy as np

    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def _write_text(path: str, text: str):
    import tempfile

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=p.parent)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, p)


# ---- commands ------------------------------------------------------------------------


def cmd_render(a) -> int:
    from raycheck.tracer import RenderStats, load_scene, render
    from raycheck.tracer.imageio import write_image

    scene = load_scene(a.scene)
    out = Path(a.output)
    if out.suffix.lower() not in (".exr", ".png"):
        raise UsageError(f"{out}: -o must end in .exr or .png")
    stats = RenderStats()
    aovs = a.aov if a.aov is not None else ("all" if out.suffix.lower() == ".exr" else None)
    frame = render(scene, samples=a.samples, aovs=aovs, stats=stats, progress=not a.quiet, **_speed_kwargs(a))
    write_image(out, frame, metadata={"scene": a.scene, "samples": stats.samples})
    report = None
    if a.extents_report:
        from raycheck.tracer.render import extent_report

        report = extent_report(scene, samples=a.samples)
        print(f"{'object':<28} {'N':>9} {'f':>6} {'m':>7} {'predicted':>9} {'measured':>9}", file=sys.stderr)
        for r in report:
            pred = "-" if r["predicted_speedup"] is None else f"{r['predicted_speedup']:.2f}"
            meas = "-" if r["measured_speedup"] is None else f"{r['measured_speedup']:.2f}"
            m = "-" if r["m"] is None else f"{r['m']:.2f}"
            print(f"{r['name'][:28]:<28} {r['N']:>9} {r['f']:>6.3f} {m:>7} {pred:>9} {meas:>9}", file=sys.stderr)
    if a.stats:
        d = stats.as_dict()
        if report is not None:
            d["extent_report"] = report
        _json_out(d, a.stats)
    if not a.quiet:
        d = stats.as_dict()
        print(f"wrote {out} ({scene.camera.resolution[0]}x{scene.camera.resolution[1]}, "
              f"{d['rays_total']} rays in {d['seconds']:.2f} s)", file=sys.stderr)
    return 0


def cmd_probe(a) -> int:
    from raycheck.tracer import load_scene
    from raycheck.tracer.probe import pixel_ray, probe_ray

    scene = load_scene(a.scene)
    if a.pixel is not None:
        row, col = a.pixel
        nc, nr = scene.camera.resolution
        if not (0 <= row < nr and 0 <= col < nc):
            raise UsageError(f"--pixel {row} {col}: expected 0 <= ROW < {nr} and 0 <= COL < {nc}")
        o, d = pixel_ray(scene, row, col)
    else:
        o, d = a.ray[:3], a.ray[3:]
        if all(x == 0 for x in d):
            raise UsageError("--ray: the direction must not be zero")
    result = probe_ray(scene, o, d)
    if a.json:
        _json_out(result, None)
        return 0
    print(f"ray: origin {result['ray']['origin']} direction {result['ray']['direction']}")
    for i, ob in enumerate(result["objects"]):
        _print_tlist(ob, f"[{i}] ", 0)
    h = result["hit"]
    if h is None:
        print("hit: none (background)")
    else:
        print(f"hit: object {h['object']} ({h['object_name']}) t = {h['t']:.10g} point {_v(h['point'])} "
              f"normal {_v(h['normal'])}")
    print("light tree:")
    _print_tree(result["tree"], 1)
    return 0


def _v(x):
    return "(" + ", ".join(f"{c:.6g}" for c in x) + ")"


def _print_tlist(ob, prefix, depth):
    iv = " ".join(f"({a:.6g}, {b:.6g})" for a, b in ob["intervals"]) or "empty"
    print("  " * depth + f"{prefix}{ob['name']} [{ob['shape']}]: {iv}")
    for c in ob.get("children", []):
        _print_tlist(c, "- ", depth + 1)


def _print_tree(node, depth):
    pad = "  " * depth
    col = _v(node.get("color", [0, 0, 0]))
    if node.get("hit"):
        h = node["hit"]
        print(f"{pad}{node['kind']}: hits {h['object_name']} at t = {h['t']:.6g} -> colour {col}")
        print(f"{pad}  ambient {_v(node['ambient'])}")
        for l in node.get("lights", []):
            print(f"{pad}  light {l['light']}: transmittance {l['transmittance']:.3g} diffuse {_v(l['diffuse'])} "
                  f"specular {_v(l['specular'])}")
    else:
        print(f"{pad}{node['kind']}: {node.get('note', 'miss')} -> colour {col}")
    for c in node.get("children", []):
        _print_tree(c, depth + 1)


def cmd_plan(a) -> int:
    from raycheck.tracer import load_scene, make_plan

    scene = load_scene(a.scene)
    plan = make_plan(scene, aovs=tuple(a.aov.split(",")) if a.aov else ())
    if a.json:
        _json_out(plan.as_dict(), None)
    else:
        print(plan.text())
    return 0


def cmd_schema(a) -> int:
    from raycheck.tracer.spec import json_schema, markdown_reference

    if a.markdown:
        print(markdown_reference())
    else:
        print(json.dumps(json_schema(), indent=2))
    return 0


def cmd_export(a) -> int:
    from raycheck.tracer import load_scene

    scene = load_scene(a.scene)
    if a.to == "povray":
        from raycheck.exporters.povray import to_sdl

        exp = to_sdl(scene)
        _write_text(a.output, exp.text)
        mismatches = exp.mismatches
    else:
        from raycheck.exporters.mitsuba import to_dict, to_xml

        exp = to_dict(scene)  # once: the XML and the list of differences come from the same export
        xml, files = to_xml(exp)
        out = Path(a.output)
        for name, data in files.items():
            (out.parent / name).parent.mkdir(parents=True, exist_ok=True)
            (out.parent / name).write_bytes(data)
        _write_text(a.output, xml)
        mismatches = exp.mismatches
    for m in mismatches:
        print(f"raycheck: export differs: {m}", file=sys.stderr)
    return 0


def cmd_reference(a) -> int:
    from raycheck.tracer import load_scene
    from raycheck.tracer.imageio import write_image
    from raycheck.reference.runner import reference_frame

    scene = load_scene(a.scene)
    frame, info = reference_frame(scene, renderer=a.renderer, oracle=a.oracle, samples=a.samples,
                                  no_cache=a.no_cache)
    write_image(a.output, frame, metadata={"renderer": a.renderer, **{k: v for k, v in info.items()
                                                                      if isinstance(v, (str, int, float))}})
    print(f"wrote {a.output} ({a.renderer}{' oracle' if a.oracle else ''}, "
          f"{info.get('wall_time', 0):.2f} s)", file=sys.stderr)
    return 0


def cmd_suite(a) -> int:
    from raycheck.reports.suite import run_suite_cli

    return run_suite_cli(a)


def cmd_compare(a) -> int:
    from raycheck.reports.suite import run_compare_cli

    return run_compare_cli(a)


def cmd_stability(a) -> int:
    from raycheck.reports.stability import run_stability_cli

    return run_stability_cli(a)


# ---- render speed options (backend, threads) -----------------------------------------


def _add_speed_options(r):
    r.add_argument("--backend", choices=("numba", "numpy"),
                   help="intersection backend: compiled kernels (numba, the default) or the numpy reference")
    r.add_argument("--threads", type=int, metavar="N", help="render threads (default: every core)")


def _speed_kwargs(a) -> dict:
    if a.threads is not None and a.threads < 1:
        raise UsageError(f"--threads {a.threads}: pass a thread count of at least 1")
    return {"backend": a.backend, "threads": a.threads}


# ---- raycheck cache ------------------------------------------------------------------


def cmd_cache(a) -> int:
    from raycheck.reference import cache

    if a.action == "info":
        ci = cache.info()
        if a.json:
            _json_out(ci.as_dict(), None)
        else:
            print(ci.text())
    elif a.action == "clear":
        n, freed = cache.clear()
        print(f"removed {n} files ({freed / 2 ** 20:.1f} MiB) from {cache.cache_dir()}")
    else:
        limit = cache.parse_size(a.max_size) if a.max_size is not None else cache.max_size()
        if limit is None:
            raise UsageError("cache prune: there is no size cap (RAYCHECK_CACHE_MAX_SIZE is 0/none); "
                             "pass --max-size SIZE, e.g. --max-size 500M")
        n, freed = cache.prune(limit)
        left = cache.info()
        print(f"removed {n} files ({freed / 2 ** 20:.1f} MiB); {left.entries} entries "
              f"({left.bytes / 2 ** 20:.1f} MiB) left in {left.location}")
    return 0


def _add_cache_parser(sub) -> None:
    ca = sub.add_parser("cache", help="show, clear or prune the reference-render cache",
                        description="The reference cache: $RAYCHECK_CACHE_DIR, else $XDG_CACHE_HOME/raycheck, "
                                    "else ~/.cache/raycheck. Its size cap is $RAYCHECK_CACHE_MAX_SIZE "
                                    "(e.g. 500M, 2G; 0 or none: no cap; default 2G): after each write the "
                                    "least recently used entries go.")
    cs = ca.add_subparsers(dest="action", required=True, parser_class=_Parser)
    ci = cs.add_parser("info", help="location, entries and size")
    ci.add_argument("--json", action="store_true", help="print JSON")
    cs.add_parser("clear", help="remove every entry")
    cp = cs.add_parser("prune", help="remove damaged entries, then least recently used ones down to a size")
    cp.add_argument("--max-size", help="e.g. 500M or 2G (default: the cap, $RAYCHECK_CACHE_MAX_SIZE or 2G)")
    ca.set_defaults(func=cmd_cache)


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="raycheck", description="A ray tracer checked against POV-Ray and Mitsuba.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    r = sub.add_parser("render", help="render a scene to EXR (all AOVs) or PNG")
    r.add_argument("scene")
    r.add_argument("-o", "--output", required=True)
    r.add_argument("--samples", type=int, help="k: k x k rays per pixel")
    r.add_argument("--stats", help="write render statistics (JSON) to this file")
    r.add_argument("--aov", help="comma-separated AOVs: Z,P,N,id,lit or all (default: all for EXR)")
    r.add_argument("--extents-report", action="store_true",
                   help="also render without extents and print the seed's predicted and measured speedups")
    r.add_argument("-q", "--quiet", action="store_true")
    _add_speed_options(r)
    r.set_defaults(func=cmd_render)

    pr = sub.add_parser("probe", help="explain one ray: t-lists, hit and light tree")
    pr.add_argument("scene")
    g = pr.add_mutually_exclusive_group(required=True)
    g.add_argument("--pixel", type=int, nargs=2, metavar=("ROW", "COL"))
    g.add_argument("--ray", type=float, nargs=6, metavar=("OX", "OY", "OZ", "DX", "DY", "DZ"))
    pr.add_argument("--json", action="store_true")
    pr.set_defaults(func=cmd_probe)

    pl = sub.add_parser("plan", help="print what a render runs and what it leaves out")
    pl.add_argument("scene")
    pl.add_argument("--aov", help="AOVs that would be requested")
    pl.add_argument("--json", action="store_true")
    pl.set_defaults(func=cmd_plan)

    sc = sub.add_parser("schema", help="print the scene-file JSON Schema")
    sc.add_argument("--markdown", action="store_true", help="print the format reference page instead")
    sc.set_defaults(func=cmd_schema)

    ex = sub.add_parser("export", help="write a scene as POV-Ray SDL or Mitsuba 3 XML")
    ex.add_argument("scene")
    ex.add_argument("--to", choices=("povray", "mitsuba"), required=True)
    ex.add_argument("-o", "--output", required=True)
    ex.set_defaults(func=cmd_export)

    rf = sub.add_parser("reference", help="render a scene, or its ray oracle, with a reference renderer")
    rf.add_argument("scene")
    rf.add_argument("--renderer", choices=("povray", "mitsuba"), required=True)
    rf.add_argument("--oracle", action="store_true", help="ray-level oracle AOVs instead of a shaded render")
    rf.add_argument("--samples", type=int, default=1)
    rf.add_argument("--no-cache", action="store_true")
    rf.add_argument("-o", "--output", required=True)
    rf.set_defaults(func=cmd_reference)

    su = sub.add_parser("suite", help="run a conformance suite")
    su.add_argument("paths", nargs="*", help="scene files or folders (default: the built-in suite)")
    su.add_argument("-k", dest="filter", help="only scenes whose name contains this")
    su.add_argument("-j", dest="jobs", type=int, default=1)
    su.add_argument("--report", help="write an HTML report into this folder")
    su.add_argument("--json", help="write the results record (JSON)")
    su.add_argument("--junit", help="write JUnit XML")
    su.add_argument("--markdown", help="write a Markdown summary")
    su.add_argument("--strict", action="store_true", help="a missing reference is a failure (exit 3)")
    su.add_argument("--tracer", help="command with {scene} and {out} that renders a scene to EXR")
    su.add_argument("--no-cache", action="store_true")
    su.add_argument("-q", "--quiet", action="store_true")
    su.set_defaults(func=cmd_suite)

    co = sub.add_parser("compare", help="compare one scene with the references, full metric table")
    co.add_argument("scene")
    co.add_argument("--report")
    co.add_argument("--json")
    co.add_argument("--strict", action="store_true")
    co.add_argument("--tracer")
    co.add_argument("--no-cache", action="store_true")
    co.set_defaults(func=cmd_compare)

    st = sub.add_parser("stability", help="run the numerical-stability cases")
    st.add_argument("--cases", help="comma-separated case ids, e.g. S01,S05")
    st.add_argument("--precision", choices=("float64", "float32", "both"), default="both")
    st.add_argument("--fast", action="store_true", help="few rays per case (the CI subset)")
    st.add_argument("--json")
    st.add_argument("--report")
    st.set_defaults(func=cmd_stability)
    _add_cache_parser(sub)
    return p


def _process_setup() -> None:
    """Children die with us: SIGTERM/SIGINT handlers, and stale run folders of dead runs are swept."""
    import threading

    from raycheck.tracer import procs

    if threading.current_thread() is threading.main_thread():
        procs.install_signal_handlers()
    procs.sweep_stale_run_folders()


def main(argv: list[str] | None = None) -> int:
    try:
        if argv is None:  # the real command line, not a test calling main([...])
            _process_setup()
        args = _parser().parse_args(argv)
        return int(args.func(args) or 0)
    except RaycheckError as e:
        print(f"raycheck: {e}", file=sys.stderr)
        return e.exit_status
    except KeyboardInterrupt:
        print("raycheck: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 1
    except Exception as e:  # an unexpected failure: one line, unless debugging
        if os.environ.get("RAYCHECK_DEBUG"):
            raise
        print(f"raycheck: internal error: {type(e).__name__}: {' '.join(str(e).split())} "
              "(set RAYCHECK_DEBUG=1 for a traceback)", file=sys.stderr)
        return 1
