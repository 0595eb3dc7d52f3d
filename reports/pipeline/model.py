"""The one results model of a suite run: what every output reads.

``SceneTask`` goes in (picklable: a path, the options, optionally a tracer
object), ``SceneResult`` comes out (picklable plain data plus GateResults).
Verdicts are decided once, here, from the gates and the stage reports; the
summary line, JSON, JUnit, HTML and Markdown all read ``SuiteResult``.
"""

from __future__ import annotations

import enum
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # annotations only: the records stay importable without numpy
    from raycheck.reports.gates.base import GateResult

    from .tracer_contract import Capabilities

__all__ = ["Verdict", "SuiteOptions", "SceneTask", "SceneResult", "SuiteResult", "REFERENCES",
           "scene_verdict", "run_verdict", "exit_status", "EXIT_MEANING"]

REFERENCES = ("povray", "mitsuba")


class Verdict(str, enum.Enum):
    """One verdict per scene and per run."""

    PASS = "PASS"
    FAIL = "FAIL"
    INCOMPLETE = "INCOMPLETE"
    ERROR = "ERROR"
    NOT_SUPPORTED = "NOT SUPPORTED"

    @property
    def status(self) -> str:
        """The record's lower-case form: pass, fail, incomplete, error, not_supported."""
        return self.value.lower().replace(" ", "_")

    @classmethod
    def from_status(cls, s: str) -> Verdict:
        return {v.status: v for v in cls}.get(str(s).lower(), cls.ERROR)


EXIT_MEANING = {
    0: "everything passed (or is not supported by the tracer)",
    1: "a gate failed",
    2: "bad input",
    3: "incomplete or error: a needed comparison could not run, or a renderer crashed",
}


@dataclass
class SuiteOptions:
    """How a suite runs (picklable: it travels with every SceneTask).

    Attributes
    ----------
    references : tuple of str
        References to compare against (a scene may ask for fewer).
    allow_incomplete : bool
        INCOMPLETE scenes do not make the exit status non-zero (laptops without POV-Ray).
    strict : bool
        Kept for the pytest plugin: a missing reference fails the test instead of skipping it.
    no_cache : bool
        Recompute reference results instead of using the disk cache.
    tracer_cmd : str, optional
        A command with ``{scene}`` (or ``{scene_json}``) and ``{out}`` (docs/tracer-contract.md).
    capabilities : str, optional
        A capabilities file, or ``'auto'`` to ask the tracer (``CMD --capabilities``).
    report_dir : Path, optional
        Where images (and the report) go.
    error_vs_time : bool
        Measure error against run time for scenes that ask for it.
    timeout : float
        Seconds the tracer under test may take per scene.
    maxfail : int, optional
        Stop starting scenes once this many have FAILed (``--maxfail N``, as pytest's): the scenes
        left are listed in the record as not run. A mutant killed by its first two scenes need not
        run the other 37.
    tracer_sandbox : str
        ``auto``, ``require`` or ``off``: the external tracer's sandbox (reports.pipeline.tracer_sandbox).
    tracer_readable : tuple of str, optional
        Folders the tracer may read; None: its installation (tracer_sandbox.default_readable).
    tracer_hidden : tuple of str
        More paths the tracer must not see (other tracers' folders); the report folder is added.
    frames_dir : Path, optional
        Keep each scene's tracer frame there as ``NAME.npz`` (the A/B view compares them).
    """

    references: tuple[str, ...] = REFERENCES
    allow_incomplete: bool = False
    strict: bool = False
    no_cache: bool = False
    tracer_cmd: str | None = None
    capabilities: str | None = None
    report_dir: Path | None = None
    error_vs_time: bool = True
    quiet: bool = False
    timeout: float = 300.0
    maxfail: int | None = None
    tracer_sandbox: str = "auto"
    tracer_readable: tuple[str, ...] | None = None
    tracer_hidden: tuple[str, ...] = ()
    frames_dir: Path | None = None


@dataclass
class SceneTask:
    """One scene's work: everything ``run_scene`` needs, picklable.

    ``tracer`` replaces our tracer (``tracer(scene) -> frame``; tests plant
    defects with it); it must be picklable to travel to another process.
    ``caps`` is the tracer's declared capabilities (reports.pipeline.tracer_contract.Capabilities), if any.
    """

    path: str
    options: SuiteOptions
    tracer: Callable[..., Any] | None = None
    caps: Capabilities | None = None
    index: int = 0
    available: dict[str, Any] | None = None  # reference -> (ok, reason), probed once by run_suite; None: probe here


@dataclass
class SceneResult:
    """One scene's outcome. ``as_dict()`` is its JSON record (reports/writers/html.py documents the layout)."""

    name: str
    file: str
    verdict: Verdict = Verdict.PASS
    reasons: list[Any] = field(default_factory=list)  # why the verdict is not PASS, one line each
    gates: list[GateResult] = field(default_factory=list)
    description: str = ""
    plan: dict[str, Any] = field(default_factory=dict)
    left_out: list[Any] = field(default_factory=list)  # {"what", "why"}
    references: dict[str, Any] = field(default_factory=dict)  # name -> {"status", "reason", "version", ...}
    outlier: str | None = None
    timings: dict[str, Any] = field(default_factory=dict)
    images: dict[str, Any] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)
    error_vs_time: list[Any] = field(default_factory=list)
    precision: str = "float64"
    precision_note: str = ""
    tracer: dict[str, Any] = field(default_factory=dict)  # {"command", "argv", "stderr", "seconds"}: external
    likely_causes: list[Any] = field(default_factory=list)
    error: str = ""

    @property
    def status(self) -> str:
        return self.verdict.status

    def count(self) -> dict[str, int]:
        c: dict[str, int] = {}
        for g in self.gates:
            c[g.status] = c.get(g.status, 0) + 1
        return c

    def as_dict(self) -> dict[str, Any]:
        from .outputs import jsonable

        d = {k: getattr(self, k) for k in ("name", "file", "description", "plan", "left_out", "references",
                                           "outlier", "timings", "images", "metrics", "error_vs_time", "reasons",
                                           "precision", "precision_note", "tracer", "likely_causes")}
        d["status"] = self.verdict.status
        d["verdict"] = self.verdict.value
        d["gates"] = [g.as_dict() for g in self.gates]
        if self.error:
            d["error"] = self.error
        out: dict[str, Any] = jsonable(d)
        return out


def scene_verdict(res: SceneResult) -> Verdict:
    """The scene's verdict from its gates and stage reports (reasons already recorded in ``res.reasons``).

    ERROR when the tracer under test or a reference crashed; else FAIL if a gate
    failed; else NOT SUPPORTED when the tracer declares it lacks what the scene
    needs; else INCOMPLETE when a needed comparison could not run; else PASS.
    """
    if res.error:
        return Verdict.ERROR
    st = {g.status for g in res.gates}
    if "fail" in st:
        return Verdict.FAIL
    if any(r.get("status") == "error" for r in res.references.values()):
        return Verdict.ERROR
    if "not_supported" in st and not (st & {"pass", "incomplete"}):
        return Verdict.NOT_SUPPORTED
    if "incomplete" in st:
        return Verdict.INCOMPLETE
    if "pass" not in st:
        return Verdict.NOT_SUPPORTED if "not_supported" in st else Verdict.INCOMPLETE
    return Verdict.PASS


def run_verdict(verdicts: Iterable[Verdict]) -> Verdict:
    """FAIL, else ERROR, else INCOMPLETE; else PASS (NOT SUPPORTED when no scene passed)."""
    vs = set(verdicts)
    for v in (Verdict.FAIL, Verdict.ERROR, Verdict.INCOMPLETE):
        if v in vs:
            return v
    return Verdict.PASS if Verdict.PASS in vs or not vs else Verdict.NOT_SUPPORTED


def exit_status(verdicts: Iterable[Verdict], *, allow_incomplete: bool = False) -> int:
    """0 only when everything is PASS or NOT SUPPORTED; 1 on any FAIL; 3 on INCOMPLETE or ERROR without FAIL."""
    vs = set(verdicts)
    if Verdict.FAIL in vs:
        return 1
    if Verdict.ERROR in vs:
        return 3
    if Verdict.INCOMPLETE in vs:
        return 0 if allow_incomplete else 3
    return 0


@dataclass
class SuiteResult:
    """Every scene's result, the provenance and the timing of a run: built once, read by every output."""

    scenes: list[SceneResult]         # in the order of the tasks
    provenance: dict[str, Any] = field(default_factory=dict)
    seconds: float = 0.0
    created: str = ""
    command: str = ""
    raycheck_version: str = ""
    allow_incomplete: bool = False
    not_run: list[str] = field(default_factory=list)  # scene names not started after --maxfail was reached

    @property
    def verdict(self) -> Verdict:
        return run_verdict(s.verdict for s in self.scenes) if self.scenes else Verdict.INCOMPLETE

    @property
    def exit_status(self) -> int:
        return exit_status([s.verdict for s in self.scenes], allow_incomplete=self.allow_incomplete)

    def verdict_counts(self) -> dict[str, int]:
        c = {v.value: 0 for v in Verdict}
        for s in self.scenes:
            c[s.verdict.value] += 1
        return c

    def gate_counts(self) -> dict[str, int]:
        c: dict[str, int] = {}
        for s in self.scenes:
            for k, n in s.count().items():
                c[k] = c.get(k, 0) + n
        return c

    def summary(self) -> dict[str, Any]:
        v = self.verdict_counts()
        return {"scenes": len(self.scenes), "verdict": self.verdict.value, "verdicts": v,
                "passed": v["PASS"], "failed": v["FAIL"], "incomplete": v["INCOMPLETE"], "errors": v["ERROR"],
                "not_supported": v["NOT SUPPORTED"], "gates": self.gate_counts(), "exit_status": self.exit_status,
                "seconds": self.seconds, "not_run": list(self.not_run),
                "missing_references": sorted({r for s in self.scenes for r, i in s.references.items()
                                              if i.get("status") == "missing"})}

    def as_dict(self) -> dict[str, Any]:
        return {"raycheck_version": self.raycheck_version, "created": self.created, "command": self.command,
                "provenance": self.provenance, "summary": self.summary(),
                "scenes": [s.as_dict() for s in self.scenes]}
