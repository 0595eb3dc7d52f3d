# PYTHON_ARGCOMPLETE_OK  (argcomplete: this entry point supports shell completion)
"""``raycheck``: the command line.

Every command is a few lines over the library. Errors from the exception
family become one line on stderr and an exit status:

    0 success (suite: every scene PASS or NOT SUPPORTED), 1 failure (a gate
    failed, a render broke), 2 bad input or usage, 3 INCOMPLETE or ERROR
    without a failure (suite: a needed comparison could not run, or a
    renderer crashed; --allow-incomplete exits 0 on INCOMPLETE).

Set ``RAYCHECK_DEBUG=1`` to see tracebacks of unexpected errors.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from pathlib import Path

from raycheck.tracer.errors import RaycheckError, UsageError

__all__ = ["main"]


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit status 2; main() adds the "raycheck: " prefix
        where = self.prog.removeprefix("raycheck").strip()
        raise UsageError(f"{where + ': ' if where else ''}{message} (see {self.prog} --help)")


def _json_out(obj, path: str | None):
    # Standard JSON (no Infinity/NaN): +inf -> "inf", -inf -> "-inf", NaN -> null
    # (documented in docs/scene-format.md, "JSON output").
    from raycheck.tracer.safeio import dumps_json

    text = dumps_json(obj, indent=2, default=_json_default)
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
    # Through a temporary file in the same folder, renamed at the end: no 0-byte or
    # partial file, on a full disk either.
    from raycheck.tracer.errors import RenderError
    from raycheck.tracer.safeio import write_text

    try:
        write_text(path, text)
    except OSError as e:
        raise RenderError(f"{path}: cannot write ({e.strerror or e}); nothing was written") from None


def _check_outputs(*paths: str | None) -> None:
    """Refuse unwritable outputs before the work starts (exit 2), e.g. ``-o /proc/x.exr``."""
    from raycheck.tracer.imageio import is_npyd
    from raycheck.tracer.safeio import FileProblem, check_writable

    for path in paths:
        if path in (None, "-"):
            continue
        try:
            check_writable(path, replace_folder=is_npyd(path))  # a .npyd image is a folder
        except FileProblem as e:
            raise UsageError(f"{path}: cannot write the output here: {e}") from None


def _check_ray(values) -> None:
    import math

    if not all(math.isfinite(x) for x in values):
        raise UsageError(f"--ray {' '.join(repr(x) for x in values)}: expected 6 finite numbers")


# Negative numbers in any spelling (-1e-3, -.5, -inf) are values, not options: argparse's
# own pattern knows only -1 and -1.5.
_NEGATIVE_NUMBER = re.compile(r"^-(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?$|^-(?:inf|infinity|nan)$", re.I)


# ---- commands ------------------------------------------------------------------------


def cmd_render(a) -> int:
    from raycheck.tracer import RenderStats, load_scene, render
    from raycheck.tracer.imageio import write_image

    scene = load_scene(a.scene)
    out = Path(a.output)
    if out.suffix.lower() not in (".exr", ".png", ".npyd"):
        raise UsageError(f"{out}: -o must end in .exr, .png or .npyd (a folder of .npy files)")
    # A .npyd output is a folder, which the contract's harness creates empty beforehand.
    npyd_dir = out.suffix.lower() == ".npyd" and out.is_dir()
    _check_outputs(str(out / "rgb.npy") if npyd_dir else a.output, a.stats)
    stats = RenderStats()
    aovs = a.aov if a.aov is not None else ("all" if out.suffix.lower() in (".exr", ".npyd") else None)
    from raycheck.tracer.limits import check_render

    check_render(scene, samples=a.samples, aovs=aovs)
    frame = render(scene, samples=a.samples, aovs=aovs, stats=stats, progress=not a.quiet,
                   **_render_speed_kwargs(a, scene))
    if out.suffix.lower() == ".npyd":
        from raycheck.tracer.imageio import write_npyd

        write_npyd(out, frame)
    else:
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
        load = f"; kernels loaded in {d['kernel_load_seconds']:.2f} s" if d["kernel_load_seconds"] else ""
        print(f"wrote {out} ({scene.camera.resolution[0]}x{scene.camera.resolution[1]}, "
              f"{d['rays_total']} rays in {d['seconds']:.2f} s{load})", file=sys.stderr)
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
        _check_ray(a.ray)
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

    if getattr(a, "canonical", False):
        from raycheck.exporters.canonical import canonical_schema

        print(json.dumps(canonical_schema(), indent=2))
        return 0
    if a.markdown:
        print(markdown_reference())
    else:
        print(json.dumps(json_schema(), indent=2))
    return 0


def cmd_export(a) -> int:
    from raycheck.tracer import load_scene

    scene = load_scene(a.scene)
    _check_outputs(a.output)
    if a.to == "json":
        from raycheck.exporters.canonical import to_json

        _write_text(a.output, to_json(scene) + "\n")
        return 0
    if a.to == "povray":
        from raycheck.exporters.povray import to_sdl

        exp = to_sdl(scene)
        _write_text(a.output, exp.text)
        mismatches = exp.mismatches
    else:
        from raycheck.exporters.mitsuba import to_dict, to_xml

        mexp = to_dict(scene)  # once: the XML and the list of differences come from the same export
        xml, files = to_xml(mexp)
        out = Path(a.output)
        from raycheck.tracer.errors import RenderError
        from raycheck.tracer.safeio import write_bytes

        for name, data in files.items():
            try:
                write_bytes(out.parent / name, data)
            except OSError as e:
                raise RenderError(f"{out.parent / name}: cannot write ({e.strerror or e})") from None
        _write_text(a.output, xml)
        mismatches = mexp.mismatches
    for m in mismatches:
        print(f"raycheck: export differs: {m}", file=sys.stderr)
    return 0


def cmd_reference(a) -> int:
    from raycheck.reference.runner import reference_frame
    from raycheck.tracer import load_scene
    from raycheck.tracer.imageio import write_image

    scene = load_scene(a.scene)
    _check_outputs(a.output)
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


def _at_least_one(text: str) -> int:
    """argparse type: a whole number >= 1 (a usage error, exit 2, otherwise)."""
    import argparse

    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number of at least 1, got {text!r}")
    return n


# ---- render speed options (backend, threads) -----------------------------------------


def _add_speed_options(r):
    r.add_argument("--backend", choices=("numba", "numpy"),
                   help="intersection backend: compiled kernels (numba, the default) or the numpy reference")
    r.add_argument("--threads", type=int, metavar="N", help="render threads (default: every core)")


def _speed_kwargs(a) -> dict:
    if a.threads is not None and a.threads < 1:
        raise UsageError(f"--threads {a.threads}: pass a thread count of at least 1")
    return {"backend": a.backend, "threads": a.threads}


def _render_speed_kwargs(a, scene) -> dict:
    # Without --backend, a small render skips numba's ~1 s set-up (tracer.render.auto_backend).
    kw = _speed_kwargs(a)
    if kw["backend"] is None:
        from raycheck.tracer.render import auto_backend

        kw["backend"] = auto_backend(scene, samples=a.samples)
    return kw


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


# ---- conventions shared by every command (package) ------------------------------------
# Stage: the command line's conventions. They are applied to every subcommand after
# the command blocks above are built, so a command block only states its own options.

_EPILOG = """\
exit status:
  0  success
  1  failure: a gate failed, a render or a reference broke
  2  bad input or usage (one line naming the file, the field and what was expected)
  3  a reference a gate needs is missing: a scene is INCOMPLETE (0 with --allow-incomplete)
  130  interrupted

environment variables (docs/configuration.md; each overrides [tool.raycheck] in pyproject.toml):
  RAYCHECK_CACHE_DIR        folder of the reference-render cache (default $XDG_CACHE_HOME/raycheck)
  RAYCHECK_CACHE_MAX_SIZE   size cap of that cache, e.g. 500M or 2G (0 or none: no cap; default 2G)
  RAYCHECK_POVRAY           the POV-Ray 3.7 program (default: povray on PATH)
  RAYCHECK_POVRAY_SANDBOX   auto (default), require, namespace, userns or off
  RAYCHECK_MITSUBA_VARIANT  force a Mitsuba variant, e.g. scalar_rgb (default: llvm_ad_rgb if libLLVM loads)
  RAYCHECK_MITSUBA_WORKER=fresh  a new Mitsuba worker process per call (default: one kept per process)
  RAYCHECK_THREADS          threads raycheck's own tracer renders with (default: every core)
  RAYCHECK_BACKEND          numba (default) or numpy: the intersection backend of raycheck's own tracer
  RAYCHECK_ALLOW_INCOMPLETE=1  as --allow-incomplete, for suite and compare
  RAYCHECK_STRICT=1         as --raycheck-strict, for the pytest fixture (a missing reference fails)
  RAYCHECK_DEBUG=1          a traceback instead of one line for unexpected errors (as -vv)

configuration: [tool.raycheck] in the nearest pyproject.toml; precedence: options > environment >
[tool.raycheck] > defaults. Shell completion: eval "$(raycheck completion bash)" (or zsh).
"""

# The tracer contract (docs/tracer-contract.md): what a --tracer command is given and must write.
_TRACER_HELP = ("the tracer to check: a command with {scene} (the scene file) or {scene_json} (the scene as "
                "canonical JSON), and {out}, where it writes a multi-channel EXR, or a .npyd folder when its "
                "capabilities say image_output: npy (docs/tracer-contract.md)")

# Help for options that a command block adds without any (the text every such option gets).
_DEFAULT_HELP = {
    "scene": "the scene file (YAML or JSON; docs/scene-format.md), or --example NAME",
    "-o": "the output file",
    "--json": "write JSON (to this file where the option takes one)",
    "--report": "write an HTML report into this folder",
    "--strict": "a missing reference is a failure (exit 3), not a skip",
    "--tracer": _TRACER_HELP,
    "--no-cache": "recompute reference results instead of reading the reference-render cache",
    "-j": "scenes to run at once (processes; default: every core, or jobs in [tool.raycheck])",
    "--samples": "k: k x k rays per pixel",
    "--pixel": "the pixel whose primary ray to explain (row, column from the top left)",
    "--ray": "an explicit ray: origin and direction",
    "--to": "the exporter",
    "--renderer": "the reference renderer",
    "--precision": "the arithmetic to check: float64, float32 or both",
}


def verbosity(args) -> int:
    """``-v`` counts up, ``-q`` counts down, as in pytest: 0 normal, 1 more detail, -1 quiet, -2 errors only."""
    return int(getattr(args, "verbose", 0) or 0) - int(getattr(args, "quiet", 0) or 0)


def _conventions(p: argparse.ArgumentParser, sub) -> None:
    from raycheck import config

    for _name, sp in sub.choices.items():
        sp.formatter_class = argparse.RawDescriptionHelpFormatter
        sp.epilog = sp.epilog or _EPILOG
        have = sp._option_string_actions
        if "-v" not in have:
            sp.add_argument("-v", "--verbose", action="count", default=0,
                            help="more output where a command has more to say; "
                                 "-vv also: tracebacks of unexpected errors")
        if "-q" not in have:
            sp.add_argument("-q", "--quiet", action="count", default=0,
                            help="less output (no progress lines); -qq: errors only (nothing on stdout)")
        for act in sp._actions:
            if act.help is None:
                key = act.option_strings[0] if act.option_strings else act.dest
                act.help = _DEFAULT_HELP.get(key)
        # A scene-taking command also takes a shipped example: `raycheck render --example showcase -o x.png`.
        scene = next((a for a in sp._actions if a.dest == "scene" and not a.option_strings), None)
        if scene is not None and "--example" not in have:
            scene.nargs, scene.default, scene.required = "?", None, False
            ex = sp.add_argument("--example", metavar="NAME",
                                 help="use a scene shipped with raycheck instead of a file (list: raycheck examples)")
            ex.completer = _example_names  # argcomplete offers the shipped names
        # Settings that [tool.raycheck] and the environment may give: "not given" must be None.
        for s in config.SETTINGS:
            if s.arg and any(a.dest == s.arg for a in sp._actions) and s.kind is not bool:
                sp.set_defaults(**{s.arg: None})


def _example_names(**_kw) -> list[str]:
    from raycheck.examples import examples

    return list(examples())


def _apply_settings(args) -> None:
    from raycheck import config

    if getattr(args, "example", None) is not None or (hasattr(args, "example") and args.scene is None):
        from raycheck.examples import example_path

        if args.scene is not None and args.example is not None:
            raise UsageError(f"{args.command}: give a scene file or --example NAME, not both")
        if args.example is None:
            raise UsageError(f"{args.command}: give a scene file, or --example NAME (list: raycheck examples)")
        args.scene = str(example_path(args.example))
    cfg = config.load_config()
    config.apply_environment(cfg)
    config.apply_to_args(args, cfg)


def _autocomplete(parser) -> None:
    if "_ARGCOMPLETE" not in os.environ:  # the shell's completion hook asks; a normal run skips the import
        return
    import argcomplete

    argcomplete.autocomplete(parser)


def cmd_examples(a) -> int:
    from raycheck.examples import example_path, examples

    if a.name:
        sys.stdout.write(example_path(a.name).read_text(encoding="utf-8"))
        return 0
    for name, description in examples().items():
        print(f"{name:<12} {description}")
    if verbosity(a) >= 0:
        print("\nrender one: raycheck render --example NAME -o out.png; copy one: raycheck examples NAME > my.yaml",
              file=sys.stderr)
    return 0


def cmd_completion(a) -> int:
    import argcomplete

    print(argcomplete.shellcode(["raycheck"], shell=a.shell))
    return 0


def cmd_warm(a) -> int:
    from raycheck.tracer.warm import warm_kernels

    precisions = ("float64", "float32") if a.float32 else ("float64",)
    rep = warm_kernels(quiet=bool(a.quiet), threads=a.threads, precisions=precisions)
    if a.json:
        _json_out(rep.as_dict(), a.json)
    return 0


def _package_commands(sub) -> None:
    wm = sub.add_parser("warm", help="compile the tracer's numba kernels into their cache now (make setup, CI)")
    wm.add_argument("--json", metavar="FILE", help="also write what was compiled and loaded, and the seconds (JSON)")
    wm.add_argument("--float32", action="store_true",
                    help="also the float32 kernels (scenes with render.precision float32, raycheck stability)")
    wm.add_argument("--threads", type=int, default=1, metavar="N", help="render threads of the warm-up (default: 1)")
    wm.set_defaults(func=cmd_warm)

    exm = sub.add_parser("examples", help="list the example scenes shipped with raycheck, or print one")
    exm.add_argument("name", nargs="?", help="print this example's scene file (e.g. > my_scene.yaml)"
                     ).completer = _example_names
    exm.set_defaults(func=cmd_examples)

    cp = sub.add_parser("completion", help="print the shell-completion hook (eval it in your shell's rc file)")
    cp.add_argument("shell", choices=("bash", "zsh", "fish", "tcsh"), help="the shell")
    cp.set_defaults(func=cmd_completion)


class _TracerAction(argparse.Action):
    """``--tracer [NAME=]CMD``, repeatable: the first command in ``tracer``, every value in ``tracer_list``."""

    def __call__(self, parser, ns, value, option_string=None):
        lst = list(getattr(ns, "tracer_list", None) or [])
        lst.append(value)
        ns.tracer_list = lst
        m = re.match(r"^([A-Za-z0-9_.-]+)=(.+)$", value)
        if getattr(ns, self.dest, None) is None:
            setattr(ns, self.dest, m.group(2) if m else value)


def _multi_tracer_arguments(p) -> None:
    p.add_argument("--tracer", action=_TracerAction, metavar="[NAME=]CMD",
                   help=_TRACER_HELP + "; repeat it as NAME=CMD for several tracers")
    p.add_argument("--tracers", metavar="FILE", help="a YAML/JSON file of named tracers (docs/multi-tracer.md)")
    p.add_argument("--ab", nargs=2, metavar=("A=CMD", "B=CMD"),
                   help="two tracers: per scene, the gates where they disagree and the pixels that differ beyond "
                        "the gates' tolerances")
    p.add_argument("--matrix-only", action="store_true",
                   help="with several tracers: exit 0 when the run completed (the matrix is the product)")


def _tracer_sandbox_argument(p) -> None:
    p.add_argument("--tracer-sandbox", choices=("auto", "require", "off"), default="auto",
                   help="run --tracer in an OS sandbox (docs/tracer-contract.md, The sandbox): auto (default: where "
                        "namespaces work, else one warning line), require (else exit 3), off")


def _suite_verdict_arguments(p) -> None:
    """Options of suite and compare for verdicts, capabilities and the report (reports.pipeline)."""
    p.add_argument("--allow-incomplete", action="store_true",
                   help="exit 0 when scenes are INCOMPLETE (a renderer missing, e.g. a laptop without POV-Ray); "
                        "FAIL still exits 1")
    p.add_argument("--capabilities", metavar="FILE|auto",
                   help="the --tracer's capabilities (JSON/YAML), or 'auto' to run its program with --capabilities")
    p.add_argument("--keep-images", action="store_true",
                   help="keep the report's img/ folder beside the self-contained index.html")


def _parser() -> argparse.ArgumentParser:
    from raycheck import __version__

    p = _Parser(prog="raycheck", description="A ray tracer checked against POV-Ray and Mitsuba.",
                epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action="version", version=f"raycheck {__version__}",
                   help="print raycheck's version and exit")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND")

    r = sub.add_parser("render", help="render a scene to EXR (all AOVs) or PNG")
    r.add_argument("scene")
    r.add_argument("-o", "--output", required=True)
    r.add_argument("--samples", type=int, help="k: k x k rays per pixel")
    r.add_argument("--stats", help="write render statistics (JSON) to this file")
    r.add_argument("--aov", help="comma-separated AOVs: Z,P,N,id,lit or all (default: all for EXR)")
    r.add_argument("--extents-report", action="store_true",
                   help="also render without extents and print the seed's predicted and measured speedups")
    _add_speed_options(r)
    r.set_defaults(func=cmd_render)

    pr = sub.add_parser("probe", help="explain one ray: t-lists, hit and light tree")
    pr.add_argument("scene")
    g = pr.add_mutually_exclusive_group(required=True)
    g.add_argument("--pixel", type=int, nargs=2, metavar=("ROW", "COL"))
    g.add_argument("--ray", type=float, nargs=6, metavar=("OX", "OY", "OZ", "DX", "DY", "DZ"))
    pr._negative_number_matcher = _NEGATIVE_NUMBER  # --ray 0 0 5 0 0 -1e-3
    pr.add_argument("--json", action="store_true")
    pr.set_defaults(func=cmd_probe)

    pl = sub.add_parser("plan", help="print what a render runs and what it leaves out")
    pl.add_argument("scene")
    pl.add_argument("--aov", help="AOVs that would be requested")
    pl.add_argument("--json", action="store_true")
    pl.set_defaults(func=cmd_plan)

    sc = sub.add_parser("schema", help="print the scene-file JSON Schema")
    sc.add_argument("--markdown", action="store_true", help="print the format reference page instead")
    sc.add_argument("--canonical", action="store_true",
                    help="print the JSON Schema of the canonical JSON scene (raycheck export --to json)")
    sc.set_defaults(func=cmd_schema)

    ex = sub.add_parser("export", help="write a scene as POV-Ray SDL, Mitsuba 3 XML or canonical JSON")
    ex.add_argument("scene")
    ex.add_argument("--to", choices=("povray", "mitsuba", "json"), required=True)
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
    su.add_argument("-j", dest="jobs", type=int, default=None)
    su.add_argument("--report", help="write an HTML report into this folder")
    su.add_argument("--json", help="write the results record (JSON)")
    su.add_argument("--junit", help="write JUnit XML")
    su.add_argument("--markdown", help="write a Markdown summary")
    su.add_argument("--strict", action="store_true",
                    help="kept for compatibility: INCOMPLETE already exits 3 unless --allow-incomplete")
    _multi_tracer_arguments(su)
    _tracer_sandbox_argument(su)
    su.add_argument("--no-cache", action="store_true")
    su.add_argument("--error-vs-time", action=argparse.BooleanOptionalAction, default=None,
                    help="measure error against run time for the scenes that ask for it (suite.error_vs_time): "
                         "it re-times our own renders on every run, for the report's plot, and is on by default "
                         "only with --report")
    su.add_argument("--maxfail", type=_at_least_one, metavar="N",
                    help="stop starting scenes after N have failed (as pytest's --maxfail); the rest are "
                         "listed as not run")
    _suite_verdict_arguments(su)
    _add_distributed_and_baseline_args(su)
    su.set_defaults(func=cmd_suite)

    co = sub.add_parser("compare", help="compare one scene with the references, full metric table")
    co.add_argument("scene")
    co.add_argument("--report")
    co.add_argument("--json")
    co.add_argument("--strict", action="store_true")
    co.add_argument("--tracer")
    _tracer_sandbox_argument(co)
    co.add_argument("--no-cache", action="store_true")
    _suite_verdict_arguments(co)
    co.set_defaults(func=cmd_compare)

    st = sub.add_parser("stability", help="run the numerical-stability cases")
    st.add_argument("--cases", help="comma-separated case ids, e.g. S01,S05")
    st.add_argument("--precision", choices=("float64", "float32", "both"), default="both")
    st.add_argument("--fast", action="store_true", help="few rays per case (the CI subset)")
    st.add_argument("--json")
    st.add_argument("--report")
    st.set_defaults(func=cmd_stability)
    _add_history_and_bless(sub)
    _add_cache_parser(sub)

    _package_commands(sub)
    _conventions(p, sub)
    return p


# ---- distributed runs, baselines, history and bless (reports.services, reports.commands) ----


def _add_distributed_and_baseline_args(su) -> None:
    su.add_argument("--dask", metavar="ADDRESS",
                    help="run scenes on Dask: tcp://HOST:PORT (an existing scheduler) or local[:N] "
                         "(a LocalCluster of N single-thread workers); see docs/distributed.md")
    su.add_argument("--save-baseline", metavar="FILE",
                    help="record every gate's value per scene, with provenance, in FILE (or DIR/baseline.json)")
    su.add_argument("--baseline", metavar="FILE", help="compare the run with this baseline and report regressions")
    su.add_argument("--fail-on-regression", action="store_true",
                    help="a regression against --baseline fails the scene and the run (exit 1)")
    su.add_argument("--regression-factor", type=float, metavar="X",
                    help="a metric worse than X times its baseline (and above its noise floor) regressed "
                         "(default: the baseline's, 2)")
    su.add_argument("--history", metavar="DIR", help="append this run to DIR/history.sqlite; --report then "
                                                     "plots each scene's key metrics over the last runs")
    su.add_argument("--history-runs", type=int, default=20, metavar="N", help="runs the report plots (default 20)")


def _add_history_and_bless(sub) -> None:
    hi = sub.add_parser("history", help="show, or add to, the run history in DIR/history.sqlite")
    hi.add_argument("dir", help="the history folder (or a .sqlite file)")
    hi.add_argument("--add", nargs="+", metavar="RESULTS", help="append results records (raycheck suite --json)")
    hi.add_argument("--last", type=int, default=20, help="how many recent runs to show (default 20)")
    hi.add_argument("-k", dest="filter", help="only scenes whose name contains this")
    hi.add_argument("--html", metavar="FILE", help="write the sparkline page to FILE")
    hi.set_defaults(func=cmd_history)

    bl = sub.add_parser("bless", help="accept the current gate values of the named scenes into a baseline")
    bl.add_argument("paths", nargs="*", help="scene files or folders to run (default: the built-in suite)")
    bl.add_argument("--baseline", required=True, metavar="FILE", help="the baseline to update (created if absent)")
    bl.add_argument("-k", dest="filter", help="only scenes whose name contains this (or a glob)")
    bl.add_argument("--results", metavar="FILE", help="take the values from this results record instead of "
                                                      "running the scenes")
    bl.add_argument("--force", action="store_true", help="bless even scenes that FAIL or ERROR")
    bl.add_argument("--tracer", help="as for suite: the tracer command to run")
    bl.add_argument("--no-cache", action="store_true")
    bl.add_argument("-j", dest="jobs", type=int, default=None)
    bl.add_argument("--dask", metavar="ADDRESS",
                    help="as for suite: run the scenes on Dask (tcp://HOST:PORT or local[:N])")
    bl.set_defaults(func=cmd_bless)


def cmd_history(a) -> int:
    from raycheck.reports.commands import history_cli

    return history_cli(a)


def cmd_bless(a) -> int:
    from raycheck.reports.commands import bless_cli

    return bless_cli(a)


def _process_setup() -> None:
    """Children die with us: SIGTERM/SIGINT handlers, and stale run folders of dead runs are swept."""
    import threading

    from raycheck.tracer import procs

    if threading.current_thread() is threading.main_thread():
        procs.install_signal_handlers()
    procs.sweep_stale_run_folders()


def main(argv: list[str] | None = None) -> int:
    args = None
    try:
        if argv is None:  # the real command line, not a test calling main([...])
            _process_setup()
        parser = _parser()
        _autocomplete(parser)
        args = parser.parse_args(argv)
        _apply_settings(args)
        if verbosity(args) <= -2:  # -qq: errors only (stderr stays; stdout goes nowhere)
            import contextlib

            with open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
                return int(args.func(args) or 0)
        return int(args.func(args) or 0)
    except SystemExit as e:  # --help and --version
        return e.code if isinstance(e.code, int) else 0
    except RaycheckError as e:
        print(f"raycheck: {e}", file=sys.stderr)
        return e.exit_status
    except KeyboardInterrupt:
        print("raycheck: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 1
    except Exception as e:  # an unexpected failure: one line, unless debugging
        if os.environ.get("RAYCHECK_DEBUG") or verbosity(args) >= 2:
            raise
        print(f"raycheck: internal error: {type(e).__name__}: {' '.join(str(e).split())} "
              "(set RAYCHECK_DEBUG=1 for a traceback)", file=sys.stderr)
        return 1
