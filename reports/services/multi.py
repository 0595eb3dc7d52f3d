"""Several tracers in one suite run: ``--tracers FILE``, ``--tracer NAME=CMD`` (repeated), ``--ab``, ``--matrix-only``.

Every tracer gets the verdicts of a normal run (its own SuiteResult, its own
report pages under ``REPORT/tracers/NAME/``). The references are computed once
per run and shared: each scene has one reference task
(:func:`warm_references`: every reference that does not depend on the tracer's
own hit points, written to the cache, recomputed once there under
``--no-cache``), and that scene's tracer tasks depend on it (Dask sees the
dependency; the local pool submits them once it has ended), reading them from
the cache. Shadow feelers start at each tracer's own hit points; tracers that
agree on those share those entries too.

The tracers file (YAML or JSON), validated by :data:`SCHEMA`::

    tracers:
      - name: alice                      # [A-Za-z0-9_.-]+, unique
        command: ./rt {scene_json} -o {out}
        capabilities: auto               # optional: auto, a file, or the object itself
        workdir: submissions/alice       # optional: relative words of the command resolve here
        readable: [submissions/alice]    # optional: the sandbox's readable folders (default: its installation)

Paths are relative to the file's folder. Exit status: 1 when any tracer has a
FAIL, else 3 when any is INCOMPLETE/ERROR (unless ``--allow-incomplete``),
else 0; with ``--matrix-only`` 0 whenever the run completed.
"""

from __future__ import annotations

import dataclasses
import json
import re
import shlex
from dataclasses import dataclass
from pathlib import Path

from raycheck.tracer.errors import UsageError

__all__ = ["SCHEMA", "TracerSpec", "load_tracers", "wanted", "specs_from_args", "warm_references",
           "run_multi", "run_task", "ReferenceTask", "exit_status"]

_NAME = r"^[A-Za-z0-9_.-]+$"
SCHEMA = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "raycheck tracers file",
    "type": "object",
    "required": ["tracers"],
    "additionalProperties": False,
    "properties": {"tracers": {"type": "array", "minItems": 1, "items": {
        "type": "object", "required": ["name", "command"], "additionalProperties": False,
        "properties": {
            "name": {"type": "string", "pattern": _NAME},
            "command": {"type": "string", "minLength": 1},
            "capabilities": {"type": ["string", "object"]},
            "workdir": {"type": "string"},
            "readable": {"type": "array", "items": {"type": "string"}},
        }}}},
}


@dataclass(frozen=True)
class TracerSpec:
    """One named tracer of a multi-tracer run (paths absolute)."""

    name: str
    command: str
    capabilities: object = None  # None, "auto", a file path, or a dict
    workdir: str | None = None
    readable: tuple | None = None


def _fail(source, where: str, expected: str) -> UsageError:
    return UsageError(f"{source}: {where or '(top level)'}: {expected}")


def load_tracers(path) -> list[TracerSpec]:
    """Read and validate a tracers file; bad input raises UsageError in one line (file, key path, expected)."""
    import jsonschema
    import yaml

    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise UsageError(f"{p}: cannot read the tracers file ({getattr(e, 'strerror', None) or e})") from None
    try:
        doc = json.loads(text) if p.suffix.lower() == ".json" else yaml.safe_load(text)
    except (ValueError, yaml.YAMLError) as e:
        raise _fail(p, "", f"expected a JSON or YAML object ({' '.join(str(e).split())[:120]})") from None
    errors = sorted(jsonschema.Draft202012Validator(SCHEMA).iter_errors(doc), key=lambda e: list(e.absolute_path))
    if errors:
        first = errors[0]
        where = "".join(f"[{k}]" if isinstance(k, int) else f".{k}" for k in first.absolute_path).lstrip(".")
        raise _fail(p, where, f"expected {_expected(first)}")
    base = p.resolve().parent
    out, seen = [], set()
    for i, t in enumerate(doc["tracers"]):
        if t["name"] in seen:
            raise _fail(p, f"tracers[{i}].name", f"expected a unique name ({t['name']!r} is given twice)")
        seen.add(t["name"])
        caps = t.get("capabilities")
        if isinstance(caps, str) and caps != "auto":
            caps = str(base / caps)
        wd = str(base / t["workdir"]) if t.get("workdir") else None
        rd = tuple(str(base / r) for r in t["readable"]) if "readable" in t else None
        out.append(TracerSpec(t["name"], _resolve(t["command"], wd), caps, wd, rd))
    return out


def _expected(e) -> str:
    v = e.validator
    if v == "required":
        return f"the key {e.message.split()[0]}"
    if v == "additionalProperties":
        return f"only the keys {', '.join(e.schema.get('properties', {}))} ({e.message})"
    if v == "pattern":
        return f"a name matching {e.validator_value} (letters, digits, _ . -)"
    if v == "type":
        return f"{' or '.join(e.validator_value) if isinstance(e.validator_value, list) else e.validator_value}"
    return e.message


def _resolve(command: str, workdir: str | None) -> str:
    """The command with words that name paths under ``workdir`` made absolute."""
    if not workdir:
        return command
    try:
        words = shlex.split(command)
    except ValueError as e:
        raise UsageError(f"--tracers: cannot split the command {command!r} ({e})") from None
    out = [str(Path(workdir) / w) if w and not w.startswith(("/", "-")) and "{" not in w
           and (Path(workdir) / w).exists() else w for w in words]
    return shlex.join(out)


def specs_from_args(a) -> list[TracerSpec]:
    """The tracers of a command line: ``--tracers FILE`` plus every ``--tracer [NAME=]CMD``."""
    specs = load_tracers(a.tracers) if getattr(a, "tracers", None) else []
    for i, value in enumerate(getattr(a, "ab", None) or []):
        m = re.match(r"^([A-Za-z0-9_.-]+)=(.+)$", value)
        specs.append(TracerSpec(m.group(1), m.group(2), getattr(a, "capabilities", None)) if m
                     else TracerSpec("AB"[i], value, getattr(a, "capabilities", None)))
    for i, value in enumerate(getattr(a, "tracer_list", None) or []):
        m = re.match(r"^([A-Za-z0-9_.-]+)=(.+)$", value)
        name, cmd = (m.group(1), m.group(2)) if m else (f"tracer{i + 1}", value)
        caps = getattr(a, "capabilities", None)
        specs.append(TracerSpec(name, cmd, caps))
    names = [s.name for s in specs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise UsageError(f"--tracer: the name {dup[0]!r} is given twice; name each tracer once (NAME=CMD)")
    return specs


def wanted(a) -> bool:
    """A multi-tracer run: a tracers file, or more than one --tracer."""
    return (bool(getattr(a, "tracers", None)) or bool(getattr(a, "ab", None))
            or len(getattr(a, "tracer_list", None) or []) > 1)


# ---- the run ------------------------------------------------------------------------------------


def warm_references(task):
    """The reference task of one scene: every tracer-independent reference, into the cache. Returns its name."""
    from raycheck.tracer import load_scene

    from ..pipeline.ours import OursOutput
    from ..pipeline.plan import make_scene_plan, probe_references
    from ..pipeline.references import query_references

    scene = load_scene(task.path)
    available = task.available if task.available is not None else probe_references(task.options.references)
    plan = make_scene_plan(scene, dataclasses.replace(task, caps=None), available=available)
    # No frame: the shadow feelers and t-lists, which start at a tracer's own hit points, are left to its tasks.
    from raycheck.reference import cache

    with cache.refreshing():  # under --no-cache: recompute once, and write it for the tracers' tasks
        query_references(scene, plan, OursOutput(frame={}, seconds=0.0), task)
    return Path(task.path).stem


def _caps(spec: TracerSpec, sandbox: str):
    from ..pipeline.tracer_contract import load_capabilities, parse_capabilities, query_capabilities

    if spec.capabilities is None:
        return None
    if spec.capabilities == "auto":
        return query_capabilities(spec.command, timeout=60.0, sandbox=sandbox, readable=spec.readable)
    if isinstance(spec.capabilities, dict):
        return parse_capabilities(spec.capabilities, source=f"tracer {spec.name}: capabilities")
    return load_capabilities(spec.capabilities)


@dataclass(frozen=True)
class ReferenceTask:
    """The reference task of one scene (its SceneTask), run before that scene's tracer tasks."""

    scene: object

    @property
    def path(self):  # the executors' default key and lost-task name
        return self.scene.path


def run_task(task):
    """The one function of a multi-tracer run's tasks: a scene's references, or one tracer on one scene."""
    from ..pipeline import run_scene

    if isinstance(task, ReferenceTask):
        try:
            return warm_references(task.scene)
        except Exception as e:  # the tracers' tasks then meet the same failure, each with its own verdict
            if getattr(e, "exit_status", 1) == 2:
                raise
            return f"references not warmed: {type(e).__name__}: {' '.join(str(e).split())}"
    return run_scene(task)


def run_multi(paths, options, specs: list[TracerSpec], *, executor, report_dir: Path | None = None,
              frames_dir: Path | None = None) -> dict:
    """Run every tracer over every scene; ``{name: SuiteResult}`` in the order of ``specs``.

    One batch of tasks: per scene, one reference task, and one task per tracer that waits for it
    (``after``): a scene's tracers start as soon as its references are in the cache.
    """
    from ..pipeline import load_tasks
    from ..pipeline import run_suite as _run_tasks
    from .executors import lost_scene

    base = load_tasks(paths, options)  # validates every scene once (exit 2 before anything runs)
    # The tracers read what the reference tasks wrote (under --no-cache too: they recomputed it once).
    shared = dataclasses.replace(options, no_cache=False)
    workdirs = [s.workdir for s in specs if s.workdir]
    tasks: list = []
    owners: list[str] = []
    for spec in specs:
        opts = dataclasses.replace(
            shared, tracer_cmd=spec.command, capabilities=spec.capabilities if isinstance(spec.capabilities, str)
            else None, tracer_readable=spec.readable,
            tracer_hidden=tuple(w for w in workdirs if w != spec.workdir) + tuple(options.tracer_hidden),
            report_dir=(report_dir / "tracers" / spec.name) if report_dir else None,
            frames_dir=(frames_dir / spec.name) if frames_dir else None)
        caps = _caps(spec, options.tracer_sandbox)
        for t in base:
            tasks.append(dataclasses.replace(t, options=opts, caps=caps, index=len(tasks)))
            owners.append(spec.name)

    class _Staged:
        """The executor, with each scene's reference task put before its tracer tasks."""

        def map(self, fn, ts, on_result=None, *, stop=None):
            # Scene by scene: its reference task, then its tracers' tasks, so that the pool and the
            # scheduler (both take ready tasks in submission order) start tracers early.
            where = {t.index: j for j, t in enumerate(ts)}
            by_scene: dict[int, list] = {}
            for t in ts:
                by_scene.setdefault(t.index % len(base), []).append(t)
            batch: list = []
            after: list = []
            keys: list[str] = []
            pos: dict[int, int] = {}  # batch index -> index in ts
            for s, t in enumerate(base):
                ref = len(batch)
                batch.append(ReferenceTask(t))
                after.append(None)
                keys.append(f"references/{Path(t.path).stem}")
                for u in by_scene.get(s, []):
                    pos[len(batch)] = where[u.index]
                    batch.append(u)
                    after.append(ref)
                    keys.append(f"{owners[u.index]}/{Path(u.path).stem}")

            def done(i, res):
                if i in pos and on_result is not None:
                    on_result(pos[i], res)

            def lost(task, why):
                return why if isinstance(task, ReferenceTask) else lost_scene(task, why)

            out = executor.map(run_task, batch, done, stop=stop, keys=keys, lost=lost, after=after)
            res = [None] * len(ts)
            for i, j in pos.items():
                res[j] = out[i]
            return res

    whole = _run_tasks(tasks, executor=_Staged())
    out = {}
    for spec in specs:
        scenes = [r for r, o in zip(whole.scenes, owners, strict=True) if o == spec.name]
        res = dataclasses.replace(whole, scenes=scenes)
        res.provenance = dict(whole.provenance, settings=dict(whole.provenance.get("settings", {}),
                                                             tracer=spec.command, tracer_name=spec.name))
        out[spec.name] = res
    return out


def exit_status(results: dict, *, matrix_only: bool = False) -> int:
    """1 if any tracer FAILs, else 3 if any run is INCOMPLETE/ERROR, else 0; ``matrix_only``: 0."""
    if matrix_only:
        return 0
    codes = [r.exit_status for r in results.values()]
    return 1 if 1 in codes else (3 if 3 in codes else 0)
