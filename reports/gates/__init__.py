"""Gates: what must agree between the tracer under test and each reference, and how closely.

Every gate is a declared object (reports.gates.base.Gate) in ``REGISTRY``,
with its thresholds; docs/gates.md is generated from them
(``gates_markdown``). A scene overrides a threshold in its ``suite.gates``
block, e.g. ``gates: {positions: {mitsuba: 5e-4}}``; unknown gate or
reference names there are bad input (``validate_suite_block``).
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

from raycheck.tracer.errors import SceneError

if TYPE_CHECKING:
    from raycheck.tracer.scene import Scene

from .base import PRECISIONS, STATUSES, Gate, GateInputs, GateResult, gate_message, judge, threshold
from .csg import CSG, CSG_MIN_IOU, CSG_TLISTS
from .geometry import DEPTH, HITS, NORMALS, OBJECTS, POSITIONS, Comparison, compare_frames, worst_pixels
from .shading import SHADING, SHADING_TOLERANCE, SHADING_WHITTED, shading_errors
from .shadows import SHADOWS, SHADOWS_ON_OFF

__all__ = ["REGISTRY", "REFERENCE_NAMES", "Gate", "GateInputs", "GateResult", "Comparison", "compare_frames",
           "gate_message", "judge", "threshold", "missing_aovs", "validate_suite_block", "gates_markdown",
           "STATUSES", "PRECISIONS", "CSG_MIN_IOU", "SHADING_TOLERANCE", "shading_errors", "worst_pixels",
           "HITS", "OBJECTS", "POSITIONS", "DEPTH", "NORMALS", "SHADOWS", "SHADOWS_ON_OFF", "CSG", "CSG_TLISTS",
           "SHADING", "SHADING_WHITTED", "DEFAULTS"]

REGISTRY: dict[str, Gate] = {g.name: g for g in (HITS, OBJECTS, POSITIONS, DEPTH, NORMALS, SHADOWS, SHADOWS_ON_OFF,
                                                 CSG, CSG_TLISTS, SHADING, SHADING_WHITTED)}
REFERENCE_NAMES = ("povray", "mitsuba")
# Names a scene's suite.gates block may use beyond the gates: tolerances that are not a gate's threshold.
_EXTRA_KEYS = {"shading_outliers": SHADING.thresholds}
DEFAULTS = {**{n: dict(g.thresholds) for n, g in REGISTRY.items() if n != "shading"},
            "shading": {k: v for k, v in SHADING_TOLERANCE.items()}, "shading_outliers": dict(SHADING.thresholds)}


def missing_aovs(gate: Gate, frame: dict[str, Any], n_lights: int) -> list[str]:
    """The channels ``gate`` reads that ``frame`` lacks (``lit`` means ``lit.0 .. lit.{n_lights-1}``)."""
    out: list[str] = []
    for a in gate.aovs:
        if a == "lit":
            out += [f"lit.{k}" for k in range(n_lights) if f"lit.{k}" not in frame]
        elif a in ("P", "N"):
            out += [f"{a}.{c}" for c in "XYZ" if f"{a}.{c}" not in frame]
        elif a not in frame:
            out.append(a)
    return out


def _close(word: object, options: Iterable[str]) -> str:
    m = difflib.get_close_matches(str(word), list(options), n=1, cutoff=0.5)
    return f" (did you mean {m[0]!r}?)" if m else ""


def validate_suite_block(scene: Scene, file: str) -> None:
    """Raise SceneError (exit 2) for unknown gate or reference names in the scene's ``suite:`` block."""
    suite = getattr(scene, "suite", None) or {}
    refs = suite.get("references")
    if refs is not None:
        if not isinstance(refs, (list, tuple)):
            raise SceneError(file, "suite.references", "a list of reference names: povray, mitsuba")
        for r in refs:
            if r not in REFERENCE_NAMES:
                raise SceneError(file, "suite.references", f"unknown reference {r!r}{_close(r, REFERENCE_NAMES)}; "
                                 "expected povray or mitsuba")
    gates = suite.get("gates")
    if gates is None:
        return
    if not isinstance(gates, dict):
        raise SceneError(file, "suite.gates", "a mapping of gate name to {reference: threshold}")
    known = {**{n: g.references for n, g in REGISTRY.items()}, **{n: tuple(t) for n, t in _EXTRA_KEYS.items()}}
    for name, per_ref in gates.items():
        if name not in known:
            raise SceneError(file, f"suite.gates.{name}", f"unknown gate{_close(name, known)}; expected one of "
                             + ", ".join(sorted(known)))
        if not isinstance(per_ref, dict):
            raise SceneError(file, f"suite.gates.{name}", "a mapping of reference name to a threshold, "
                             "e.g. {povray: 1e-9}")
        for ref, value in per_ref.items():
            if ref not in known[name]:
                raise SceneError(file, f"suite.gates.{name}.{ref}", f"unknown reference for this gate"
                                 f"{_close(ref, known[name])}; expected one of " + ", ".join(known[name]))
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise SceneError(file, f"suite.gates.{name}.{ref}", f"a number, got {value!r}")


def _cell(g: Gate, ref: str) -> str:
    if ref not in g.thresholds:
        return "—"
    s = f"{g.thresholds[ref]:g}"
    if ref in g.float32 and g.float32[ref] != g.thresholds[ref]:
        s += f" (float32: {g.float32[ref]:g})"
    return s


def gates_markdown() -> str:
    """docs/gates.md, generated from REGISTRY (``make docs`` rewrites it)."""
    lines = ["# Gates", "", "Generated from `reports/gates/` by `make docs`; do not edit by hand.", "",
             "A gate compares one quantity of the tracer's output with one reference, on exactly the same rays, "
             "and passes or fails against a threshold. Tolerances are strict inside objects; a one-pixel band "
             "around silhouettes and id changes (where sampling differs legitimately) is reported but never gated.",
             "Each gate declares the AOVs it reads and the fewest pixels (or rays) it must compare: under that "
             "minimum it is INCOMPLETE, never PASS; a needed AOV that the tracer did not write fails it (or makes "
             "it NOT SUPPORTED when the tracer's capabilities say it does not write that AOV).",
             "", "| gate | POV-Ray | Mitsuba | AOVs | min. pixels (rays) | what it measures |",
             "|---|---|---|---|---|---|"]
    for g in REGISTRY.values():
        lines.append(f"| `{g.name}` | {_cell(g, 'povray')} | {_cell(g, 'mitsuba')} | {', '.join(g.aovs) or '—'} | "
                     f"{g.min_pixels} | {g.doc} |")
    lines += ["", f"`shading` judges each pixel against a tolerance of {SHADING_TOLERANCE['povray'] * 65535:g} steps "
              f"in 65535 (POV-Ray) or {SHADING_TOLERANCE['mitsuba']:g} relative (Mitsuba), override "
              "`suite.gates.shading`; the thresholds above are the fraction of pixels allowed over it, override "
              "`suite.gates.shading_outliers`.", "",
              "## Precision classes", "",
              "A tracer that declares `\"precision\": \"float32\"` in its capabilities is judged with the float32 "
              "thresholds in brackets: position and depth errors are divided by Z/|cos| (the scale of float32 "
              "rounding, as for Mitsuba) instead of the scene size. The report names the class used. A float64 "
              "tracer that fails only the float64 thresholds, and would pass the float32 ones, is told so.", "",
              "## Verdicts", "",
              "Each scene and the run get one of PASS (every needed gate ran and passed), FAIL (a gate failed), "
              "INCOMPLETE (a needed comparison could not run: a missing renderer, a failed export, a gate under "
              "its minimum pixel count), ERROR (the tracer or a reference crashed or timed out) and NOT SUPPORTED "
              "(the tracer declares it lacks a feature the scene needs). `raycheck suite` exits 0 when everything "
              "is PASS or NOT SUPPORTED, 1 on any FAIL, 3 on INCOMPLETE or ERROR without FAIL, 2 on bad input; "
              "`--allow-incomplete` exits 0 on INCOMPLETE.", "",
              "## Which gates a scene gets", "",
              "- Every scene gets `hits`, `objects`, `positions`, `depth` and `normals` against each reference it "
              "asks for (`suite.references`, default both).",
              "- `shadows` (and `shadows_on_off`, POV-Ray only) only with lights; `csg` and `csg_tlists` only with "
              "CSG objects (`csg_tlists` needs t-lists, which an external tracer does not report).",
              "- `shading` against POV-Ray only where the SDL export is faithful (no inverse-square lights: POV-Ray "
              "cannot express them), against Mitsuba only where the export says its direct-light render is exact "
              "(`direct_light_exact`: analytic shapes, no transmission, no filtered shadows) and the scene has only "
              "direct light, or the tracer can render its local terms.",
              "- No Mitsuba at all for non-square pixels. Mitsuba normals only on objects it represents exactly "
              "(not tessellated).",
              "- Every omission is listed in the scene's `left_out` with the reason, in the report and the JSON "
              "record.",
              "", "## Overriding a threshold", "", "```yaml", "suite:", "  gates:", "    positions: {mitsuba: 5e-5}",
              "    shading: {povray: 3.0e-5}", "```", "",
              "An unknown gate or reference name there is bad input (exit status 2), with the closest known name.",
              "", "## Proof that each gate can fail", "",
              "`tests/test_gate_defects.py` plants defects in our tracer and requires the gate to fail while the "
              "clean tracer passes: a sphere moved by 1e-3 (`positions`), a dropped shadow feeler (`shadows`, "
              "`shadows_on_off`, `shading`), a swapped CSG operation (`csg`, `csg_tlists`), a half-pixel camera "
              "shift (`positions`; `hits` by design sees it only in the band), an extent 20% too small (`hits`), "
              "mislabelled object ids (`objects`), Z along an unnormalised ray (`depth`) and missing `lit.K` "
              "channels (`shadows` fails, never vanishes). Each also checks that the outlier is named `ours` where "
              "both references agree.", "", "## Outliers", "",
              "With both references, the suite also compares POV-Ray with Mitsuba. If our tracer disagrees with "
              "both while they agree, the outlier is `ours`; if one reference disagrees with the other two, it is "
              "named; if the references disagree with each other, the verdict is `references disagree`.", ""]
    return "\n".join(lines)
