"""Baselines: every gate's value per scene, and what a later run is compared with.

A gate's threshold says what is acceptable at all; a baseline says what this
tracer achieved before. A metric that worsened by more than ``factor`` (×2 by
default) and is above its noise floor is a **regression**, even while it
stays under the gate's threshold. Every gate value is "lower is better"
(fractions of pixels, relative distances, angles, Hausdorff pixels).

The baseline file (JSON, ``raycheck_baseline: 1``)::

    {"raycheck_baseline": 1, "created": "...Z", "factor": 2.0,
     "scenes": {"02_sphere": {
         "provenance": {"raycheck": "0.1.0", "povray": "3.7.0.10",
                        "mitsuba": "mitsuba 3.9.1 / drjit 1.5.0 (llvm_ad_rgb)",
                        "scene_hash": "sha256 of the scene file", "tracer": "..."},
         "status": "pass", "recorded": "...Z",
         "gates": {"shading[povray]": {"value": 0.0, "threshold": 3.05e-05, "status": "pass"}, ...}}}}

Provenance is per scene because ``bless`` replaces scenes one at a time. A
scene whose file changed (another hash) is not compared; a gate whose
reference changed version is not compared; both are reported. A different
raycheck version is reported and the scene still compared (raycheck is what
is under test).

Everything here is a pure function of plain data (the results record, the
baseline dict), except :func:`scene_hashes`, :func:`load` and :func:`save`.
"""

from __future__ import annotations

import contextlib
import datetime
import fcntl
import fnmatch
import hashlib
import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from raycheck.tracer.errors import RenderError, UsageError
from raycheck.tracer.safeio import dumps_json, write_text
from raycheck.tracer.spec import F, MapOf, Num, Str

from ..gates import GateResult
from ..pipeline.filespec import Const, Nullable, Real, Record, read_json, schema_of, validate
from ..pipeline.verdict import decide

__all__ = ["FLOORS", "DEFAULT_FACTOR", "Regression", "Comparison", "provenance_of", "scene_hashes",
           "make_baseline", "compare", "apply_regressions", "regression_gate", "bless", "load", "save", "gate_key",
           "floor_for", "BASELINE_SPEC", "baseline_schema", "locked", "lock_path"]

DEFAULT_FACTOR = 2.0

# Noise floor per metric kind (gate) and reference ("*": any other): a value at
# or below its floor is never a regression. Fractions of pixels: 1e-4 (just
# under one pixel of a 96x72 image). Relative distances, depths and angles
# against POV-Ray, which works in double precision: far above float64 rounding
# (~1e-14) and far under the gates. Against Mitsuba, which works in float32: a
# tenth of the gate. For a gate judged with ">=" (the CSG gate's IoU when it
# fails) the metric compared is the shortfall 1 - value, with the floor of
# "<gate>_shortfall".
FLOORS: dict[str, dict[str, float]] = {
    "hits": {"*": 1e-4},
    "objects": {"*": 1e-4},
    "positions": {"povray": 1e-12, "*": 1e-6},
    "depth": {"povray": 1e-12, "*": 1e-6},
    "normals": {"povray": 1e-10, "*": 2e-4},
    "shadows": {"*": 1e-4},
    "shadows_on_off": {"*": 1e-4},
    "csg": {"*": 0.5},  # pixels of Hausdorff distance
    "csg_shortfall": {"*": 1e-3},  # 1 - IoU, when the CSG gate is judged on the IoU
    "csg_tlists": {"*": 1e-12},
    "shading": {"*": 1e-4},
}
DEFAULT_FLOOR = 1e-12


def gate_key(g: dict) -> str:
    """``name[reference]`` (``name`` when the gate has no reference)."""
    return f"{g.get('name')}[{g['reference']}]" if g.get("reference") else str(g.get("name"))


def _split_key(key: str) -> tuple[str, str]:
    if key.endswith("]") and "[" in key:
        name, ref = key[:-1].split("[", 1)
        return name, ref
    return key, ""


def floor_for(name: str, reference: str, floors: dict | None = None) -> float:
    table = (floors or FLOORS).get(name, {})
    return float(table.get(reference, table.get("*", DEFAULT_FLOOR)))


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


# ---- provenance ------------------------------------------------------------------------


def provenance_of(results: dict) -> dict:
    """The run-wide provenance a baseline keeps: raycheck, POV-Ray and Mitsuba versions, the tracer.

    Each is a string or None (a results record from elsewhere may hold anything).
    """
    prov = results.get("provenance")
    prov = prov if isinstance(prov, dict) else {}
    pov = prov.get("povray") or None
    mit = prov.get("mitsuba") or None
    settings = prov.get("settings")
    return {"raycheck": _str_or_none(results.get("raycheck_version")),
            "povray": _str_or_none(pov.get("version")) if isinstance(pov, dict) else None,
            "mitsuba": (f"{mit.get('version')} ({mit.get('variant')})"[:4096] if isinstance(mit, dict) else None),
            "tracer": _str_or_none(settings.get("tracer")) if isinstance(settings, dict) else None}


def _str_or_none(v) -> str | None:
    return None if v is None else str(v)[:4096]


def scene_hashes(paths) -> dict[str, str]:
    """``{scene name: sha256 of the scene file's bytes}`` (files it names are not included)."""
    return {Path(p).stem: hashlib.sha256(Path(p).read_bytes()).hexdigest() for p in paths}


# ---- making and comparing --------------------------------------------------------------


def _gate_values(scene: dict) -> dict[str, dict]:
    out = {}
    for g in scene.get("gates", []):
        if not isinstance(g, dict) or str(g.get("name", "")).startswith("regression:"):
            continue
        v = g.get("value")
        out[gate_key(g)] = {"value": float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None,
                            "threshold": g.get("threshold"), "status": g.get("status"), "op": g.get("op") or "<="}
    return out


def _scene_entry(scene: dict, prov: dict, hashes: dict) -> dict:
    return {"provenance": dict(prov, scene_hash=hashes.get(scene["name"])),
            "status": scene.get("verdict") or scene.get("status"),
            "recorded": _now(), "gates": _gate_values(scene)}


def make_baseline(results: dict, hashes: dict[str, str], *, factor: float = DEFAULT_FACTOR) -> dict:
    """A baseline holding every scene of ``results``; ``hashes`` from :func:`scene_hashes`."""
    prov = provenance_of(results)
    return {"raycheck_baseline": 1, "created": _now(), "factor": factor,
            "scenes": {s["name"]: _scene_entry(s, prov, hashes) for s in results.get("scenes", [])}}


@dataclass
class Regression:
    """One metric of one scene that worsened past the factor and the noise floor."""

    scene: str
    gate: str
    reference: str
    baseline: float
    value: float
    factor: float
    floor: float

    @property
    def key(self) -> str:
        return f"{self.gate}[{self.reference}]" if self.reference else self.gate

    def text(self) -> str:
        ratio = "from 0" if self.baseline == 0 else f"{self.value / self.baseline:.3g}x"
        return (f"{self.scene}: {self.key} regressed {self.baseline:.3g} -> {self.value:.3g} ({ratio}; limit "
                f"x{self.factor:g} and above the noise floor {self.floor:.3g})")


@dataclass
class Comparison:
    """What comparing a run with a baseline found."""

    regressions: list[Regression] = field(default_factory=list)
    provenance: list[str] = field(default_factory=list)  # mismatches, each reported
    not_compared: list[str] = field(default_factory=list)  # "scene: why" / "scene: gate[ref]: why"
    new_scenes: list[str] = field(default_factory=list)
    improved: list[str] = field(default_factory=list)
    compared: int = 0  # metrics compared

    def as_dict(self) -> dict:
        d = asdict(self)
        d["regressions"] = [dict(asdict(r), key=r.key, text=r.text()) for r in self.regressions]
        return d


def _ref_of_key(key: str) -> str:
    return _split_key(key)[1]


def compare(results: dict, baseline: dict, hashes: dict[str, str], *, factor: float | None = None,
            floors: dict | None = None) -> Comparison:
    """Compare a run's gate values with a baseline's.

    A metric regresses when ``value > factor * baseline`` and ``value > floor``
    (floors per gate and reference, :data:`FLOORS`). Scenes whose file hash
    differs, and gates whose reference version differs, are listed in
    ``not_compared`` and ``provenance``, never compared.
    """
    factor = float(factor or baseline.get("factor") or DEFAULT_FACTOR)
    out = Comparison()
    run_prov = provenance_of(results)
    base_scenes = baseline.get("scenes") or {}
    seen_mismatch = set()
    for scene in results.get("scenes", []):
        name = scene["name"]
        entry = base_scenes.get(name)
        if entry is None:
            out.new_scenes.append(name)
            continue
        bprov = entry.get("provenance") or {}
        if bprov.get("scene_hash") and hashes.get(name) and bprov["scene_hash"] != hashes[name]:
            out.not_compared.append(f"{name}: the scene file changed since the baseline (another hash)")
            out.provenance.append(f"{name}: scene hash {bprov['scene_hash'][:12]} (baseline) != "
                                  f"{hashes[name][:12]} (run)")
            continue
        stale_refs = set()
        for what in ("povray", "mitsuba", "raycheck"):
            a, b = bprov.get(what), run_prov.get(what)
            if a is not None and b is not None and a != b:
                note = f"{what} {a} (baseline) != {b} (run)"
                if (what, a, b) not in seen_mismatch:
                    seen_mismatch.add((what, a, b))
                    out.provenance.append(note + ("" if what == "raycheck" else f": {what} gates not compared"))
                if what != "raycheck":
                    stale_refs.add(what)
        now = _gate_values(scene)
        for key, old in (entry.get("gates") or {}).items():
            gate, ref = _split_key(key)
            new = now.get(key)
            if ref in stale_refs:
                continue
            if new is None or new["value"] is None:
                if old.get("value") is not None:
                    why = "gone" if new is None else f"now {new['status']}"
                    out.not_compared.append(f"{name}: {key}: {why} (baseline {old['value']:.3g})")
                continue
            if old.get("value") is None:
                continue
            if (old.get("op") or "<=") != new["op"]:
                out.not_compared.append(f"{name}: {key}: judged on another metric than in the baseline "
                                        f"({old.get('op') or '<='} then, {new['op']} now)")
                continue
            a, b = float(old["value"]), float(new["value"])
            if new["op"] == ">=":  # higher is better: compare the shortfall
                a, b = 1.0 - a, 1.0 - b
            if not (math.isfinite(a) and math.isfinite(b)):
                continue
            out.compared += 1
            fl = floor_for(gate + ("_shortfall" if new["op"] == ">=" else ""), ref, floors)
            if b > factor * a and b > fl:
                out.regressions.append(Regression(name, gate, ref, a, b, factor, fl))
            elif a > factor * b and a > fl:
                out.improved.append(f"{name}: {key} {a:.3g} -> {b:.3g}")
    return out


def regression_gate(r: Regression):
    """A regression as a failed gate ``regression:GATE[reference]`` of the results model."""
    return GateResult(f"regression:{r.gate}", r.reference, "fail",
                      metric=f"{r.key} against its baseline {r.baseline:.3g} (x{r.factor:g}, noise floor "
                             f"{r.floor:.3g})",
                      value=r.value, threshold=max(r.factor * r.baseline, r.floor),
                      why=f"regression: {r.text()}", details={"baseline": r.baseline})


def apply_regressions(result, comparison: Comparison, *, fail: bool) -> dict:
    """The results record of ``result`` (a pipeline SuiteResult) with the comparison in it.

    Always: ``record["baseline"]`` (the comparison), each scene's
    ``regressions`` and ``summary["regressions"]``. With ``fail``, first each
    regression becomes a failed gate ``regression:GATE`` of its scene and the
    scene's verdict is decided again (FAIL), so the terminal, JSON, JUnit,
    Markdown and HTML name it like any failure and the run exits 1.
    """
    by_scene: dict[str, list[Regression]] = {}
    for r in comparison.regressions:
        by_scene.setdefault(r.scene, []).append(r)
    if fail and by_scene:
        for scene in result.scenes:
            for r in by_scene.get(scene.name, []):
                scene.gates.append(regression_gate(r))
            if scene.name in by_scene:
                decide(scene)
    record = result.as_dict()
    record["baseline"] = comparison.as_dict()
    for scene in record["scenes"]:
        scene["regressions"] = [dict(asdict(r), key=r.key, text=r.text()) for r in by_scene.get(scene["name"], [])]
    record["summary"]["regressions"] = len(comparison.regressions)
    return record


# ---- bless -------------------------------------------------------------------------------


def _matches(name: str, filter: str | None) -> bool:
    if not filter:
        return True
    return fnmatch.fnmatchcase(name, filter) if any(c in filter for c in "*?[") else filter in name


def bless(baseline: dict | None, results: dict, hashes: dict[str, str], *, filter: str | None = None,
          force: bool = False) -> tuple[dict, list[str]]:
    """Accept the run's values for the scenes named by ``filter`` (substring or glob; all if None).

    Refuses (UsageError) while any named scene is FAIL or ERROR, unless ``force``.
    Returns the new baseline and one line per change.
    """
    new: dict[str, Any] = json.loads(json.dumps(baseline)) if baseline else {"raycheck_baseline": 1, "created": _now(),
                                                               "factor": DEFAULT_FACTOR, "scenes": {}}
    chosen = [s for s in results.get("scenes", []) if _matches(s["name"], filter)]
    if not chosen:
        raise UsageError(f"bless: no scene of the run matches -k {filter!r}; pass a name the run contains")
    bad = [f"{s['name']} ({s.get('verdict') or s.get('status')})" for s in chosen
           if str(s.get("status", "")).lower() in ("fail", "error")
           or any(str(g.get("name", "")).startswith("regression:") for g in s.get("gates", []))]
    if bad and not force:
        raise UsageError(f"bless: refusing while {', '.join(bad)} failed or errored; fix them, narrow -k, "
                         "or pass --force")
    prov = provenance_of(results)
    changes = []
    for s in chosen:
        entry = _scene_entry(s, prov, hashes)
        old = new["scenes"].get(s["name"])
        if old is None:
            changes.append(f"{s['name']}: added ({len(entry['gates'])} gate values)")
        else:
            diffs = []
            for key, g in entry["gates"].items():
                was = (old.get("gates") or {}).get(key)
                if was is None:
                    diffs.append(f"{key} new {_f(g['value'])}")
                elif was.get("value") != g["value"]:
                    diffs.append(f"{key} {_f(was.get('value'))} -> {_f(g['value'])}")
            for key in (old.get("gates") or {}):
                if key not in entry["gates"]:
                    diffs.append(f"{key} dropped")
            for what, v in entry["provenance"].items():
                if (old.get("provenance") or {}).get(what) != v:
                    diffs.append(f"{what} {_f((old.get('provenance') or {}).get(what))} -> {_f(v)}")
            changes.append(f"{s['name']}: " + ("; ".join(diffs) if diffs else "unchanged"))
        new["scenes"][s["name"]] = entry
    new["updated"] = _now()
    return new, changes


def _f(v) -> str:
    if isinstance(v, float):
        return f"{v:.3g}"
    if isinstance(v, str) and len(v) == 64:
        return v[:12]
    return str(v)


# ---- files ---------------------------------------------------------------------------------


# The baseline file, declared like a scene file (reports.pipeline.filespec): one declaration
# validates it (FILE: scenes.NAME.gates: expected ..., with a "did you mean") and gives the
# JSON Schema the fuzz tests generate baselines from.
_OPT_TEXT = Nullable(Str(max_len=4096))
_GATE_SPEC = Record({
    "value": F(Nullable(Real()), "The gate's value in the run blessed (null: it had none)."),
    "threshold": F(Nullable(Real()), "The gate's threshold then."),
    "status": F(_OPT_TEXT, "The gate's status then (pass, fail, ...)."),
    "op": F(Str(("<=", ">=")), "How the value is judged: <= (lower is better) or >= (the shortfall 1 - value)."),
}, doc="One gate's value.")
_PROVENANCE_SPEC = Record({k: F(_OPT_TEXT, doc) for k, doc in (
    ("raycheck", "raycheck's version."), ("povray", "POV-Ray's version."),
    ("mitsuba", "Mitsuba's version and variant."), ("tracer", "The --tracer command."),
    ("scene_hash", "sha256 of the scene file."))}, doc="Where the values came from.")
_SCENE_SPEC = Record({
    "provenance": F(_PROVENANCE_SPEC, "Where the values came from."),
    "status": F(_OPT_TEXT, "The scene's verdict then."),
    "recorded": F(_OPT_TEXT, "When it was blessed (UTC)."),
    "gates": F(MapOf(_GATE_SPEC, max_items=10_000), "Per gate[reference], its value.", required=True),
}, doc="One scene of a baseline.")
BASELINE_SPEC = Record({
    "raycheck_baseline": F(Const(1, "the baseline format version"), "Format version.", required=True),
    "created": F(_OPT_TEXT, "When the baseline was made (UTC)."),
    "updated": F(_OPT_TEXT, "When it was last blessed (UTC)."),
    "factor": F(Nullable(Num(minimum=1.0, exclusive_min=True)), "The regression factor (default 2)."),
    "scenes": F(MapOf(_SCENE_SPEC, max_items=100_000), "Per scene, its gate values.", required=True),
}, doc="A baseline (raycheck suite --save-baseline, raycheck bless).")


def baseline_schema() -> dict:
    """The JSON Schema of a baseline file."""
    return schema_of(BASELINE_SPEC, title="raycheck baseline")


def load(path) -> dict:
    """Read and validate a baseline file; a missing, unreadable or malformed one is one UsageError line naming it."""
    p = Path(path)
    doc = read_json(p, kind="baseline", hint=f"make one with 'raycheck suite --save-baseline {p}'")
    if not isinstance(doc, dict) or doc.get("raycheck_baseline") != 1 or not isinstance(doc.get("scenes"), dict):
        raise UsageError(f"{p}: raycheck_baseline: expected 1 and a 'scenes' object (a file written by "
                         "--save-baseline)")
    return validate(BASELINE_SPEC, doc, file=str(p))


# How long a second bless or --save-baseline waits for the first one's lock.
LOCK_TIMEOUT_S = 60.0


def lock_path(path) -> Path:
    """The lock file beside a baseline: ``baseline.json.lock`` (left in place; only its lock matters)."""
    p = Path(path)
    return p.with_name(p.name + ".lock")


@contextlib.contextmanager
def locked(path, *, timeout: float | None = None):
    """Hold the baseline's lock (``fcntl.flock`` on :func:`lock_path`) while reading, merging and writing it.

    Two ``bless`` runs at once serialise here: the second reads the file the first
    one wrote. One that waits past ``timeout`` refuses in one line (UsageError).
    """
    timeout = LOCK_TIMEOUT_S if timeout is None else timeout
    lp = lock_path(path)
    try:
        lp.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(lp, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o666)
    except OSError as e:
        raise UsageError(f"{lp}: cannot create the baseline's lock file ({e.strerror})") from None
    try:
        deadline = time.monotonic() + timeout
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise UsageError(f"{path}: another raycheck has held its lock {lp.name} for {timeout:g} s; "
                                     "try again when it has finished") from None
                time.sleep(0.05)
        yield
    finally:
        os.close(fd)  # releases the lock


def save(path, baseline: dict) -> Path:
    """Write a baseline atomically: a temporary file in the same folder, fsync'd and renamed onto ``path``.

    A writer killed at any point leaves the old file or the new one, never a
    mixture; a full disk leaves the old one. Standard JSON (inf as "inf").

    Raises
    ------
    RenderError
        The file could not be written (one line; the old file is unchanged).
    """
    p = Path(path)
    try:
        write_text(p, dumps_json(baseline, indent=1, sort_keys=True) + "\n")
    except OSError as e:
        raise RenderError(f"{p}: cannot write the baseline ({e.strerror or e}); the old file is unchanged") from None
    return p
