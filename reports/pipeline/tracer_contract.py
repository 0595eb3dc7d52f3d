"""The contract with an external tracer: what it declares it supports, and running it.

An external tracer is any program run as ``--tracer CMD`` (docs/tracer-contract.md):

1. its **capabilities** (:class:`Capabilities`) come from a file
   (``--capabilities FILE``) or from the program itself
   (``--capabilities auto`` runs ``PROGRAM --capabilities``); missing keys
   mean "everything", except ``precision`` (float64), ``image_output`` (exr)
   and ``scene_input`` (yaml);
2. :func:`unsupported` lists what a scene needs that the tracer does not
   declare, so the suite reports NOT SUPPORTED instead of FAIL;
3. :func:`run_tracer` substitutes ``{scene}``, ``{scene_json}`` and ``{out}``,
   runs the command in its own process group under a timeout, keeps its
   stderr (also on exit 0) and reads back the frame, listing missing
   channels instead of failing on them.
"""

from __future__ import annotations

import dataclasses
import json
import shlex
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from raycheck.tracer.errors import TracerFailed, UsageError
from raycheck.tracer.spec import F, ListOf, Str

from .filespec import FILE_LIMITS, Const, Record, schema_of, validate

__all__ = ["CONTRACT_VERSION", "ALL_SHAPES", "ALL_FEATURES", "ALL_AOVS", "Capabilities", "load_capabilities",
           "parse_capabilities", "query_capabilities", "CAPABILITIES_SPEC",
           "capabilities_schema", "unsupported", "scene_features", "gates_lacking_aovs",
           "expected_channels", "TracerRun", "run_tracer", "split_command"]

CONTRACT_VERSION = 1
ALL_SHAPES = frozenset({"sphere", "cube", "tapered_cylinder", "torus", "plane", "mesh",
                        "union", "intersection", "difference"})
ALL_FEATURES = frozenset({"shadows", "filtered_shadows", "reflection", "refraction", "falloff"})
ALL_AOVS = frozenset({"R", "G", "B", "Z", "P", "N", "id", "lit"})
_PRECISIONS = ("float64", "float32")
_IMAGE_OUTPUTS = ("exr", "npy")
_SCENE_INPUTS = ("yaml", "json")
STDERR_TAIL_LINES = 5


@dataclass(frozen=True)
class Capabilities:
    """What an external tracer declares.

    Attributes
    ----------
    precision : str
        ``float64`` or ``float32``: the arithmetic the tracer computes in (chooses the tolerance class).
    shapes, features, aovs : frozenset of str
        Supported shapes (primitives and CSG operations), features (``shadows``,
        ``filtered_shadows``, ``reflection``, ``refraction``, ``falloff``) and AOV
        groups written (``R G B Z P N id lit``).
    declared : bool
        False when nothing was declared (the defaults: everything, float64).
    name : str
        The tracer's own name and version, for the report.
    image_output : str
        ``exr`` (``{out}`` ends in .exr) or ``npy`` (``{out}`` is a ``.npyd`` folder).
    scene_input : str
        ``yaml`` or ``json``: informational (the command's ``{scene}`` / ``{scene_json}`` decides).
    """

    precision: str = "float64"
    shapes: frozenset = ALL_SHAPES
    features: frozenset = ALL_FEATURES
    aovs: frozenset = ALL_AOVS
    declared: bool = False
    name: str = ""
    image_output: str = "exr"
    scene_input: str = "yaml"

    def as_dict(self) -> dict:
        return {"contract": CONTRACT_VERSION, "name": self.name, "precision": self.precision,
                "shapes": sorted(self.shapes), "features": sorted(self.features), "aovs": sorted(self.aovs),
                "image_output": self.image_output, "scene_input": self.scene_input, "declared": self.declared}


def _fail(source: str, field_: str, expected: str) -> UsageError:
    where = f"{source}: {field_}: " if field_ else f"{source}: "
    return UsageError(where + expected)


# The capabilities file, declared like a scene file (reports.pipeline.filespec): one
# declaration validates it (one line naming the key, with a "did you mean") and gives
# the JSON Schema the fuzz tests generate files from.
CAPABILITIES_SPEC = Record({
    "contract": F(Const(CONTRACT_VERSION, f"this raycheck speaks contract {CONTRACT_VERSION}"),
                  "The contract version the tracer speaks."),
    "name": F(Str(max_len=200), "The tracer's own name and version, for the report."),
    "precision": F(Str(_PRECISIONS), "The arithmetic the tracer computes in (chooses the tolerance class)."),
    "shapes": F(ListOf(Str(tuple(sorted(ALL_SHAPES))), max_items=64), "Supported shapes and CSG operations."),
    "features": F(ListOf(Str(tuple(sorted(ALL_FEATURES))), max_items=64), "Supported features."),
    "aovs": F(ListOf(Str(tuple(sorted(ALL_AOVS))), max_items=64), "AOV groups written."),
    "image_output": F(Str(_IMAGE_OUTPUTS), "exr ({out} ends in .exr) or npy ({out} is a .npyd folder)."),
    "scene_input": F(Str(_SCENE_INPUTS), "yaml or json (informational)."),
}, doc="What an external tracer declares (docs/tracer-contract.md).")


def capabilities_schema() -> dict:
    """The JSON Schema of a capabilities file."""
    return schema_of(CAPABILITIES_SPEC, title="raycheck tracer capabilities")


def parse_capabilities(doc, *, source: str = "capabilities") -> Capabilities:
    """Capabilities from a parsed JSON/YAML object; bad input is one UsageError line naming the field."""
    if not isinstance(doc, dict):
        raise _fail(source, "", "expected a JSON object such as {\"contract\": 1, \"shapes\": [\"sphere\"]}")
    d = validate(CAPABILITIES_SPEC, doc, file=source)
    return Capabilities(precision=d.get("precision", _PRECISIONS[0]),
                        shapes=frozenset(d.get("shapes", ALL_SHAPES)),
                        features=frozenset(d.get("features", ALL_FEATURES)),
                        aovs=frozenset(d.get("aovs", ALL_AOVS)),
                        declared=True, name=d.get("name", ""),
                        image_output=d.get("image_output", _IMAGE_OUTPUTS[0]),
                        scene_input=d.get("scene_input", _SCENE_INPUTS[0]))


def _parse_text(text: str, source: str):
    try:
        return json.loads(text)
    except RecursionError:
        raise _fail(source, "", "expected a JSON or YAML object, got one nested too deeply") from None
    except json.JSONDecodeError:
        import yaml

        try:
            return yaml.safe_load(text)
        except RecursionError:
            raise _fail(source, "", "expected a JSON or YAML object, got one nested too deeply") from None
        except yaml.YAMLError as e:
            raise _fail(source, "", f"expected a JSON or YAML object ({' '.join(str(e).split())[:120]})") from None


def load_capabilities(path) -> Capabilities:
    """Read a capabilities file (JSON or YAML): a bounded regular file, validated against :data:`CAPABILITIES_SPEC`."""
    from raycheck.tracer.safeio import FileProblem, read_bytes

    p = Path(path)
    try:
        text = read_bytes(p, limit=FILE_LIMITS["capabilities"]).decode("utf-8")
    except FileProblem as e:
        raise UsageError(f"{p}: cannot read the capabilities file ({e})") from None
    except UnicodeDecodeError:
        raise UsageError(f"{p}: expected a capabilities file in UTF-8 JSON or YAML") from None
    return parse_capabilities(_parse_text(text, str(p)), source=str(p))


def split_command(cmd: str) -> list[str]:
    """The command split like a shell line (it is run without a shell)."""
    try:
        argv = shlex.split(cmd)
    except ValueError as e:
        raise UsageError(f"--tracer: cannot split the command ({e}); quote it like a shell command line") from None
    if not argv:
        raise UsageError("--tracer: the command is empty; pass e.g. 'mytracer {scene} -o {out}'")
    return argv


# ---- children --------------------------------------------------------------------------


def _run_child(argv: list[str], *, timeout: float, cwd=None, limits=None, env=None) -> tuple[int, str, str, float]:
    """Run a child through raycheck.tracer.procs: its own process group, a parent-death
    signal and the limits table's rlimits; on timeout the whole group is killed.

    Returns (exit status, stdout, stderr, seconds). Raises subprocess.TimeoutExpired
    (after the kill) with the output gathered so far.
    """
    from raycheck.tracer import procs

    t0 = time.perf_counter()
    res = procs.run(argv, timeout=timeout, cwd=cwd, text=True, errors="replace", limits=limits, env=env)
    return res.returncode, res.stdout or "", res.stderr or "", time.perf_counter() - t0


def _signal_note(rc: int, limit: int | None) -> str:
    """Why a tracer died of a signal that one of its limits sends."""
    import signal

    if rc == -signal.SIGXFSZ:
        return f" (killed: it wrote a file larger than its limit{f' of {limit >> 20} MiB' if limit else ''})"
    if rc in (-signal.SIGXCPU, -signal.SIGKILL):
        return " (killed: CPU time or memory limit, or the timeout)" if rc == -signal.SIGXCPU else ""
    return ""


class _Sandboxed:
    """One tracer run's sandbox (reports.pipeline.tracer_sandbox): the run folder and the command as run."""

    def __init__(self, mode, words, *, workdir, scene_path=None, readable=None, hidden=(), scene=None):
        from raycheck.tracer import procs

        from . import tracer_sandbox as TS

        self.folder = procs.make_run_folder("tracer")
        try:
            self.work = Path(workdir) if workdir is not None else self.folder / "work"
            self.work.mkdir(parents=True, exist_ok=True)
            self.prep = TS.prepare(mode, self.folder, self.work, words=words, scene_path=scene_path,
                                   readable=readable, hidden=hidden)
        except BaseException:
            procs.remove_run_folder(self.folder)
            raise
        self.file_limit = TS.file_limit(scene) if scene is not None else 32 * 1024 ** 2

    def limits(self):
        from raycheck.tracer import procs

        return dataclasses.replace(procs.default_limits(), file_size=self.file_limit)

    def close(self):
        from raycheck.tracer import procs

        procs.remove_run_folder(self.folder)


def _sandbox_mode(sandbox: str) -> str:
    from raycheck.tracer.sandbox import MODES

    from .tracer_sandbox import resolve, warn_once

    if sandbox in MODES or sandbox == "none":
        return sandbox
    mode, note = resolve(sandbox)
    warn_once(note)
    return mode


def _program_words(words: list[str]) -> list[str]:
    """The command's words as run in a sandbox: relative paths made absolute, the program looked up on PATH."""
    import os
    import shutil

    from .tracer_sandbox import absolute_words

    words = absolute_words(words)
    if words and os.sep not in words[0]:
        words[0] = shutil.which(words[0]) or words[0]
    if not os.path.isfile(words[0]) or not os.access(words[0], os.X_OK):
        err = "No such file or directory" if not os.path.exists(words[0]) else "Permission denied"
        raise _start_error(words, OSError(2, err))
    return words


def _tail(text: str, lines: int = STDERR_TAIL_LINES) -> str:
    kept = [l.strip() for l in (text or "").strip().splitlines() if l.strip()][-lines:]
    return " | ".join(kept)


def _start_error(argv: list[str], e: OSError) -> UsageError:
    return UsageError(f"--tracer: cannot run {argv[0]!r} ({e.strerror or e}); give a path to an executable")


def query_capabilities(cmd: str, *, timeout: float, sandbox: str = "off", readable=None,
                       hidden=()) -> Capabilities:
    """``--capabilities auto``: run the command's program with the argument ``--capabilities``.

    The program is the command's words before the first one holding a
    placeholder: ``./rt {scene_json} -o {out}`` asks ``./rt --capabilities``, and
    ``python3 rt.py {scene} {out}`` asks ``python3 rt.py --capabilities``.
    """
    words = split_command(cmd)
    head = []
    for w in words:
        if "{scene}" in w or "{scene_json}" in w or "{out}" in w:
            break
        head.append(w)
    argv = (head or words[:1]) + ["--capabilities"]
    mode = _sandbox_mode(sandbox)
    box = None
    try:
        if mode != "none":
            argv = _program_words(argv)
            box = _Sandboxed(mode, argv, workdir=None, readable=readable, hidden=hidden)
            rc, out, err, _ = _run_child(box.prep.argv(argv), timeout=timeout, limits=box.limits(),
                                         env={"PATH": "/usr/bin:/bin:/usr/sbin:/sbin"})
        else:
            rc, out, err, _ = _run_child(argv, timeout=timeout)
    except subprocess.TimeoutExpired as e:
        raise TracerFailed(f"`{shlex.join(argv)}` ran past {timeout:g} s", stderr=str(e.stderr or ""),
                           argv=argv) from None
    except OSError as e:
        raise _start_error(argv, e) from None
    finally:
        if box is not None:
            box.close()
    if rc != 0:
        raise TracerFailed(f"`{shlex.join(argv)}` failed (exit {rc}); a tracer that does not answer --capabilities "
                           f"needs --capabilities FILE{': ' + _tail(err) if err.strip() else ''}",
                           stderr=err, argv=argv, returncode=rc)
    return parse_capabilities(_parse_text(out, f"`{shlex.join(argv)}`"), source=f"`{shlex.join(argv)}` output")


# ---- what a scene needs -----------------------------------------------------------------


def scene_features(scene) -> tuple[set[str], set[str]]:
    """(shapes, features) a scene uses: every node's shape, and the features its materials and lights need."""
    shapes: set[str] = set()
    mats = []

    def walk(node):
        shapes.add(node.shape)
        if node.material is not None:
            mats.append(node.material)
        for c in node.children:
            walk(c)

    for o in scene.objects:
        walk(o)
    feats: set[str] = set()
    if scene.lights and scene.objects:
        feats.add("shadows")
    if any(m.reflect > 0 for m in mats):
        feats.add("reflection")
    if any(m.transmit > 0 for m in mats):
        feats.add("refraction")
        if scene.render.transparent_shadows and scene.lights:
            feats.add("filtered_shadows")
    if any(l.falloff != "none" for l in scene.lights):
        feats.add("falloff")
    return shapes, feats


def unsupported(scene, caps: Capabilities) -> list[str]:
    """One short phrase per shape or feature the scene needs that ``caps`` lacks; [] = supported.

    AOVs are not judged here (a scene can be rendered without them): see
    :func:`gates_lacking_aovs` for the gates that a missing AOV group rules out.
    """
    shapes, feats = scene_features(scene)
    out = [f"shape {s}" for s in sorted(shapes - caps.shapes)]
    out += [f"feature {f}" for f in sorted(feats - caps.features)]
    return out


# Which AOV groups each gate reads (besides R, G, B for shading).
GATE_AOVS = {"hits": ("id",), "positions": ("id", "P", "N"), "normals": ("id", "N"), "z": ("id", "Z"),
             "shadows": ("id", "P", "N", "lit"), "shadows_on_off": ("id", "P", "N", "lit"), "csg": ("id",),
             "shading": ("R", "G", "B", "id")}


def gates_lacking_aovs(caps: Capabilities) -> dict[str, list[str]]:
    """Gate name -> AOV groups it needs that the tracer does not declare (only gates with some)."""
    return {g: [a for a in need if a not in caps.aovs] for g, need in GATE_AOVS.items()
            if any(a not in caps.aovs for a in need)}


def expected_channels(scene, caps: Capabilities) -> list[str]:
    """Frame channels the declared AOV groups promise for this scene (lit.0 .. lit.{L-1} in `lights` order)."""
    out = []
    for group, names in (("R", ["R"]), ("G", ["G"]), ("B", ["B"]), ("Z", ["Z"]),
                         ("P", ["P.X", "P.Y", "P.Z"]), ("N", ["N.X", "N.Y", "N.Z"]), ("id", ["id"]),
                         ("lit", [f"lit.{k}" for k in range(len(scene.lights))])):
        if group in caps.aovs:
            out += names
    return out


# ---- running the tracer ------------------------------------------------------------------


@dataclass
class TracerRun:
    """One run of an external tracer on one scene.

    Attributes
    ----------
    frame : dict of str to (rows, cols) array
        Channels as read (floats as float64 values, ``id`` int64); missing channels are absent.
    stderr : str
        Everything the tracer wrote to stderr, kept also on exit 0.
    seconds : float
        Wall time of the command.
    argv : list of str
        The command as run.
    missing : list of str
        Channels the capabilities promise (:func:`expected_channels`) that the output lacks.
    unexpected : list of str
        Channels present that the contract does not define (e.g. ``lit.L`` from numbering at 1).
    storage : str
        ``float32`` or ``float64``: how the positions were stored.
    out_path : str
        Where ``{out}`` is on this host (in a sandbox the tracer saw ``/raycheck-work/...``).
    sandbox : str
        The sandbox mode it ran in: ``namespace``, ``userns`` or ``none``.
    """

    frame: dict
    stderr: str
    seconds: float
    argv: list
    missing: list = field(default_factory=list)
    unexpected: list = field(default_factory=list)
    storage: str = "float32"
    out_path: str = ""
    sandbox: str = "none"


def _known(name: str, n_lights: int) -> bool:
    if name in ("R", "G", "B", "Z", "P.X", "P.Y", "P.Z", "N.X", "N.Y", "N.Z", "id", "A"):
        return True
    if name.startswith("lit."):
        k = name[4:]
        return k.isdigit() and int(k) < n_lights
    return False


def run_tracer(cmd: str, scene_path, scene, *, timeout: float, workdir=None,
               caps: Capabilities | None = None, sandbox: str = "off", readable=None, hidden=()) -> TracerRun:
    """Run ``cmd`` on one scene and read back its frame.

    ``{scene}`` becomes the scene file, ``{scene_json}`` a canonical JSON export
    written into ``workdir``, and ``{out}`` ``workdir/out.exr`` or, with
    ``image_output: npy``, the folder ``workdir/out.npyd`` (created empty beforehand,
    so a tracer needs no mkdir). ``workdir`` None: a temporary folder, removed after
    the frame is read. ``caps`` None: the undeclared defaults.

    Raises
    ------
    UsageError
        The command lacks ``{out}`` or a scene placeholder, or cannot be started.
    TracerFailed
        Non-zero exit, timeout (the process group is killed), no or unreadable
        image, or an image of the wrong size; the message names the command, the
        exit status and the stderr tail.
    """
    if "{out}" not in cmd or ("{scene}" not in cmd and "{scene_json}" not in cmd):
        raise UsageError("--tracer must contain {out} and {scene} or {scene_json}, "
                         "e.g. 'mytracer {scene_json} -o {out}'")
    mode = _sandbox_mode(sandbox)
    if workdir is None and mode == "none":
        # A private folder for this run; the frame is read into memory before it goes.
        import tempfile

        with tempfile.TemporaryDirectory(prefix="raycheck-tracer-") as tmp:
            return run_tracer(cmd, scene_path, scene, timeout=timeout, workdir=tmp, caps=caps, sandbox=mode)
    caps = caps if caps is not None else Capabilities()
    words = split_command(cmd)
    box = None
    if mode != "none":
        words = _program_words(words)
        box = _Sandboxed(mode, words, workdir=workdir, scene_path=scene_path if "{scene}" in cmd else None,
                         readable=readable, hidden=hidden, scene=scene)
    try:
        work = box.work if box is not None else Path(workdir)
        return _run_in(cmd, words, work, box, scene_path, scene, timeout=timeout, caps=caps)
    finally:
        if box is not None:
            box.close()


def _run_in(cmd, words, work: Path, box, scene_path, scene, *, timeout, caps) -> TracerRun:
    work.mkdir(parents=True, exist_ok=True)
    scene_json = work / "scene.json"
    if "{scene_json}" in cmd:
        from raycheck.exporters.canonical import to_json

        scene_json.write_text(to_json(scene) + "\n")
        scene_json.chmod(0o644)
    if caps.image_output == "npy":
        out = work / "out.npyd"
        out.mkdir(exist_ok=True)
        if box is not None and box.prep.mode == "namespace":
            import os

            os.chown(out, box.prep.layout.uid, box.prep.layout.uid)
    else:
        out = work / "out.exr"
    if box is not None:
        from .tracer_sandbox import WORK

        subs = {**box.prep.subs, "{out}": f"{WORK}/{out.name}"}
    else:
        subs = {"{scene_json}": str(scene_json), "{scene}": str(scene_path), "{out}": str(out)}
    argv = []
    for a in words:
        for k, v in subs.items():
            a = a.replace(k, v)
        argv.append(a)
    shown = shlex.join(argv)
    try:
        if box is not None:
            rc, _, err, secs = _run_child(box.prep.argv(argv), timeout=timeout, limits=box.limits(),
                                          env={"PATH": "/usr/bin:/bin:/usr/sbin:/sbin"})
        else:
            rc, _, err, secs = _run_child(argv, timeout=timeout)
    except subprocess.TimeoutExpired as e:
        err = e.stderr if isinstance(e.stderr, str) else (e.stderr or b"").decode("utf-8", "replace")
        raise TracerFailed(f"{scene_path}: `{shown}` ran past {timeout:g} s and was killed"
                           f"{'; stderr: ' + _tail(err) if err.strip() else ''}", stderr=err, argv=argv) from None
    except OSError as e:
        raise _start_error(argv, e) from None
    if rc != 0:
        note = _signal_note(rc, box.file_limit if box is not None else None)
        raise TracerFailed(f"{scene_path}: `{shown}` failed with exit status {rc}{note}"
                           f"{'; stderr: ' + _tail(err) if err.strip() else ' (no stderr)'}",
                           stderr=err, argv=argv, returncode=rc)
    frame = _read_output(out, scene_path, shown, err, argv)
    nc, nr = scene.camera.resolution
    shape = next(iter(frame.values())).shape
    if shape != (nr, nc):
        raise TracerFailed(f"{scene_path}: `{shown}` wrote a {shape[1]}x{shape[0]} image, expected {nc}x{nr} "
                           "(camera.resolution is [columns, rows])", stderr=err, argv=argv, returncode=rc)
    missing = [c for c in expected_channels(scene, caps) if c not in frame]
    unexpected = sorted(c for c in frame if not _known(c, len(scene.lights)))
    p_dtypes = {frame[c].dtype for c in ("P.X", "P.Y", "P.Z") if c in frame}
    storage = "float64" if p_dtypes == {np.dtype(np.float64)} else "float32"
    frame = {k: (np.asarray(v, np.int64) if k == "id" else np.asarray(v, float)) for k, v in frame.items()}
    return TracerRun(frame=frame, stderr=err, seconds=secs, argv=argv, missing=missing, unexpected=unexpected,
                     storage=storage, out_path=str(out), sandbox=box.prep.mode if box is not None else "none")


def _read_output(out: Path, scene_path, shown: str, err: str, argv) -> dict:
    from raycheck.tracer.errors import RaycheckError
    from raycheck.tracer.imageio import read_frame

    empty_folder = out.is_dir() and not any(out.iterdir())
    if (not out.exists()) or empty_folder:
        raise TracerFailed(f"{scene_path}: `{shown}` exited 0 but wrote no image at {out}"
                           f"{'; stderr: ' + _tail(err) if err.strip() else ''}", stderr=err, argv=argv, returncode=0)
    try:
        frame = read_frame(out)
    except RaycheckError as e:
        raise TracerFailed(f"{scene_path}: `{shown}` wrote an unreadable image: {e}", stderr=err, argv=argv,
                           returncode=0) from None
    if not frame:
        raise TracerFailed(f"{scene_path}: `{shown}` wrote an image with no channels", stderr=err, argv=argv,
                           returncode=0)
    return frame


# ---- the contract page's tolerance table ------------------------------------------------------


def tolerance_table_markdown() -> str:
    """The gates an external tracer meets, per precision class (docs/tracer-contract.md section 7).

    Generated from the gate registry (reports.gates) so that the contract page cannot drift from it.
    """
    from raycheck.reports import gates as G

    def cell(g, ref, cls):
        if ref not in g.thresholds:
            return "—"
        v = g.float32.get(ref, g.thresholds[ref]) if cls == "float32" else g.thresholds[ref]
        return f"{v:g}"

    lines = ["| gate | POV-Ray, float64 | POV-Ray, float32 | Mitsuba, float64 | Mitsuba, float32 | reads | "
             "min. pixels |", "|---|---|---|---|---|---|---|"]
    for g in G.REGISTRY.values():
        lines.append(f"| `{g.name}` | {cell(g, 'povray', 'float64')} | {cell(g, 'povray', 'float32')} | "
                     f"{cell(g, 'mitsuba', 'float64')} | {cell(g, 'mitsuba', 'float32')} | "
                     f"{', '.join(g.aovs) or '—'} | {g.min_pixels} |")
    tol = G.DEFAULTS["shading"]
    lines += ["", f"`shading`'s per-pixel tolerance: {tol['povray'] * 65535:g} steps in 65535 per channel against "
                  f"POV-Ray, {tol['mitsuba']:g} relative against Mitsuba; the threshold above is the fraction of "
                  "interior pixels allowed over it."]
    return "\n".join(lines)
