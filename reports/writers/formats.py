"""Machine- and log-friendly forms of a suite's results record (SuiteResult.as_dict()).

- ``write_junit(results, path)``: JUnit XML, one ``<testsuite>`` named
  ``raycheck`` with one ``<testcase>`` per scene x gate. The class is
  ``raycheck.<suite>.<scene>`` (the suite is the scene file's folder), so
  Jenkins and GitLab group the cases per scene; the name is
  ``gate[reference]``. A failed gate is a ``<failure>`` whose message is the
  gate's one-line message (value and threshold of the same metric, the
  allowance applied); an INCOMPLETE gate is an ``<error type="Incomplete">``;
  a NOT SUPPORTED or left-out gate is ``<skipped>`` with its reason. A scene
  that crashed (ERROR) or has no gates is one testcase ``scene`` carrying its
  verdict. A scene's wall time is shared out evenly among its testcases so
  that the testsuite's ``time`` is the suite's total. Text is escaped by the
  XML writer, and characters XML 1.0 cannot carry become U+FFFD.
- ``markdown_summary(results) -> str``: a ready PR comment: the verdict and
  its counts, a table of the failing gates with a repro command each, the
  scenes that are not PASS with their reasons, and the totals. Markdown
  punctuation in record strings is backslash-escaped, so a scene name can
  neither break a table nor inject HTML.
- ``write_markdown(results, path)`` writes that summary to a file.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from pathlib import Path

from ..gates.base import gate_message
from ..pipeline.outputs import write_output
from .html import fmt

__all__ = ["write_junit", "junit_xml", "markdown_summary", "write_markdown", "verdict", "scene_verdict",
           "EXIT_MEANING", "VERDICTS"]

EXIT_MEANING = {
    0: "everything passed (or is not supported by the tracer)",
    1: "a gate failed",
    2: "bad input",
    3: "incomplete or error: a needed comparison could not run, or a renderer crashed",
}
VERDICTS = ("PASS", "FAIL", "INCOMPLETE", "ERROR", "NOT SUPPORTED")
_FROM_STATUS = {"pass": "PASS", "fail": "FAIL", "incomplete": "INCOMPLETE", "error": "ERROR",
                "not_supported": "NOT SUPPORTED", "skip": "INCOMPLETE"}
_XML_BAD = re.compile("[^\t\n\r\x20-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")
_MD_SPECIAL = re.compile(r"([\\`*\[\]<>|&~_])")
_RANK = {"FAIL": 0, "ERROR": 1, "INCOMPLETE": 2, "NOT SUPPORTED": 3, "PASS": 4}


def _fmt(x) -> str:
    """reports.writers.html.fmt in plain ASCII (JUnit and Markdown are read in terminals and CI logs)."""
    return fmt(x).replace("∞", "inf").replace("−", "-")


def _x(s) -> str:
    """Text XML 1.0 can carry."""
    return _XML_BAD.sub("\ufffd", "" if s is None else str(s))


def _list(x):
    return x if isinstance(x, list) else []


def _dict(x):
    return x if isinstance(x, dict) else {}


def _scenes(results):
    return [s for s in _list(_dict(results).get("scenes")) if isinstance(s, dict)]


def _gates(scene):
    return [g for g in _list(scene.get("gates")) if isinstance(g, dict)]


def _gate_id(g) -> str:
    name = str(g.get("name") or "?")
    ref = g.get("reference")
    return f"{name}[{ref}]" if ref else name


def _num(x) -> float:
    return float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) else 0.0


def scene_verdict(scene: dict) -> str:
    """The scene's verdict: its ``verdict`` field, or one derived from an older record's ``status``."""
    v = scene.get("verdict")
    if v in VERDICTS:
        return v
    return _FROM_STATUS.get(str(scene.get("status")), "ERROR")


def _counts(results):
    c = {v: 0 for v in VERDICTS}
    gates: dict = {}
    for s in _scenes(results):
        c[scene_verdict(s)] += 1
        for g in _gates(s):
            st = str(g.get("status"))
            gates[st] = gates.get(st, 0) + 1
    return c, gates


def verdict(results) -> str:
    """The run's verdict: the summary's, else derived from the exit status, else from the scenes."""
    summary = _dict(_dict(results).get("summary"))
    if summary.get("verdict") in VERDICTS:
        return summary["verdict"]
    ex = summary.get("exit_status")
    c, _ = _counts(results)
    if ex == 1 or c["FAIL"]:
        return "FAIL"
    if ex == 2:
        return "ERROR"
    for v in ("ERROR", "INCOMPLETE"):
        if c[v]:
            return v
    if ex == 3:
        return "INCOMPLETE"
    return "PASS" if c["PASS"] or not c["NOT SUPPORTED"] else "NOT SUPPORTED"


def _reason(scene, gate=None) -> str:
    if gate is not None and gate.get("why"):
        return str(gate["why"])
    refs = _dict(scene.get("references"))
    ref = refs.get(gate.get("reference")) if gate is not None else None
    if isinstance(ref, dict) and ref.get("status") not in (None, "ran"):
        return f"{ref.get('status')}: {ref.get('reason') or 'no reason given'}"
    whys = [str(x) for x in _list(scene.get("reasons"))]
    whys += [str(x.get("why")) for x in _list(scene.get("left_out")) if isinstance(x, dict) and x.get("why")]
    return "; ".join(whys) or scene_verdict(scene).lower()


def _failure_message(g) -> str:
    return gate_message(g)


def _failure_text(scene, g) -> str:
    lines = [f"scene: {scene.get('name', '?')} ({scene.get('file') or 'no file'})",
             f"gate: {_gate_id(g)}",
             f"metric: {g.get('metric') or '-'}",
             f"value: {_fmt(g.get('value'))}",
             f"threshold: {_fmt(g.get('threshold'))} ({'minimum' if g.get('op') == '>=' else 'limit'})"]
    if g.get("allowance"):
        lines.append(f"allowance: {g['allowance']}")
    if g.get("why"):
        lines.append(f"why: {g.get('why')}")
    if g.get("worst_pixels"):
        lines.append("worst pixels (row, col): " + ", ".join(f"({r}, {c})" for r, c in g["worst_pixels"]))
    if g.get("repro"):
        lines.append(f"repro: {g['repro']}")
    det = _dict(g.get("details"))
    for k, v in det.items():
        lines.append(f"  {k}: {_fmt(v) if not isinstance(v, (dict, list)) else v}")
    if scene.get("outlier"):
        lines.append(f"outlier: {scene.get('outlier')}")
    for c in _list(scene.get("likely_causes")):
        lines.append(f"likely cause: {c}")
    err = str(_dict(scene.get("tracer")).get("stderr") or "").strip()
    if err:
        lines.append("tracer stderr (last lines):")
        lines += ["  " + t for t in err.splitlines()[-10:]]
    return "\n".join(lines)


def _classname(sc) -> str:
    suite = Path(str(sc.get("file"))).parent.name if sc.get("file") else ""
    return f"raycheck.{suite or 'suite'}.{sc.get('name') or '?'}"


def junit_xml(results: dict) -> ET.ElementTree:
    """The JUnit document as an ElementTree (see the module docstring)."""
    results = _dict(results)
    scenes = _scenes(results)
    suite = ET.Element("testsuite", name="raycheck")
    props = ET.SubElement(suite, "properties")
    prov = _dict(results.get("provenance"))
    for k in ("raycheck_version", "created", "command"):
        if results.get(k) is not None:
            ET.SubElement(props, "property", name=k, value=_x(results[k]))
    for k in ("python", "numpy", "platform", "cpu", "cores"):
        if prov.get(k) is not None:
            ET.SubElement(props, "property", name=k, value=_x(prov[k]))
    for r in ("povray", "mitsuba"):
        info = prov.get(r)
        ET.SubElement(props, "property", name=f"{r}.version",
                      value=_x(info.get("version") if isinstance(info, dict) else "not available"))
    ET.SubElement(props, "property", name="verdict", value=_x(verdict(results)))
    ex = _dict(results.get("summary")).get("exit_status")
    if ex is not None:
        ET.SubElement(props, "property", name="exit_status", value=_x(ex))

    n = fails = skips = errors = 0
    total = 0.0
    for sc in scenes:
        classname = _classname(sc)
        t_scene = sum(_num(v) for v in _dict(sc.get("timings")).values())
        total += t_scene
        gates = _gates(sc)
        v = scene_verdict(sc)
        cases = list(gates)
        if not gates or sc.get("error"):
            cases.append(None)
        each = t_scene / len(cases)
        for g in cases:
            n += 1
            tc = ET.SubElement(suite, "testcase", name=_x(_gate_id(g) if g is not None else "scene"),
                               classname=_x(classname), time=f"{each:.3f}")
            st = str((g or {}).get("status")) if g is not None else _VERDICT_STATUS.get(v, "error")
            if st == "pass":
                continue
            if st in ("skip", "not_supported"):
                skips += 1
                why = _reason(sc, g)
                ET.SubElement(tc, "skipped", message=_x(("not supported: " if st == "not_supported" else "") + why))
            elif st == "fail":
                fails += 1
                if g is not None:
                    el = ET.SubElement(tc, "failure", message=_x(_failure_message(g)), type="GateFailed")
                    el.text = _x(_failure_text(sc, g))
                else:
                    el = ET.SubElement(tc, "failure", message=_x(f"scene {sc.get('name')} failed and records no "
                                                                 "gate"), type="SceneFailed")
                    el.text = _x(_reason(sc))
            else:
                errors += 1
                kind = {"incomplete": "Incomplete", "error": "SceneError"}.get(st, "UnknownStatus")
                msg = _failure_message(g) if g is not None else (sc.get("error") or _reason(sc))
                el = ET.SubElement(tc, "error", message=_x(f"{st.upper()}: {msg}"), type=kind)
                el.text = _x(_failure_text(sc, g) if g is not None else _reason(sc))
    suite.set("tests", str(n))
    suite.set("failures", str(fails))
    suite.set("errors", str(errors))
    suite.set("skipped", str(skips))
    suite.set("time", f"{total:.3f}")
    created = results.get("created")
    if isinstance(created, str) and created:
        suite.set("timestamp", _x(created[:-1] if created.endswith("Z") else created))
    ET.indent(suite, space="  ")
    return ET.ElementTree(suite)


_VERDICT_STATUS = {"PASS": "pass", "FAIL": "fail", "INCOMPLETE": "incomplete", "ERROR": "error",
                   "NOT SUPPORTED": "not_supported"}


def write_junit(results: dict, path) -> Path:
    """Write the JUnit XML file and return its path."""
    import io

    buf = io.BytesIO()
    junit_xml(results).write(buf, encoding="utf-8", xml_declaration=True)
    return write_output(path, buf.getvalue().decode("utf-8"))


def _md(s) -> str:
    """Record text safe inside a Markdown table cell."""
    s = re.sub(r"\s+", " ", _x(s)).strip()
    return _MD_SPECIAL.sub(r"\\\1", s)


def _code(s) -> str:
    """A command in a table cell: code span, with backticks and pipes neutralised."""
    s = re.sub(r"\s+", " ", _x(s)).strip().replace("`", "'").replace("|", "\\|")
    return f"`{s}`"


def markdown_summary(results: dict, *, only_problems: bool = False) -> str:
    """A PR-comment summary (see the module docstring); ``only_problems`` omits the passing scenes' rows."""
    results = _dict(results)
    summary = _dict(results.get("summary"))
    counts, gates = _counts(results)
    v = verdict(results)
    ex = summary.get("exit_status")
    exs = f"exit status {ex}" + (f" ({EXIT_MEANING[ex]})" if ex in EXIT_MEANING else "") if ex is not None else \
        "no exit status recorded"
    scenes = _scenes(results)
    lines = [f"## raycheck: {v}", ""]
    meta = " · ".join(_md(results[k]) for k in ("raycheck_version", "created") if results.get(k))
    if meta:
        lines += [f"raycheck {meta}", ""]
    lines += [" · ".join(f"**{counts[k]}** {k}" for k in VERDICTS) + f" (of {len(scenes)} scenes)", ""]

    failing = [(s, g) for s in scenes for g in _gates(s) if g.get("status") == "fail"]
    if failing:
        lines += ["### Failing gates", "", "| scene | gate | value | threshold | repro |", "|---|---|---|---|---|"]
        for s, g in failing:
            op = "≥" if g.get("op") == ">=" else "≤"
            lines.append(f"| {_md(s.get('name', '?'))} | {_md(_gate_id(g))} | {_md(_fmt(g.get('value')))} | "
                         f"{_md(op + ' ' + _fmt(g.get('threshold')))} | "
                         f"{_code(g['repro']) if g.get('repro') else '–'} |")
        lines.append("")
    rows, hidden = [], 0
    for s in sorted(scenes, key=lambda s: _RANK.get(scene_verdict(s), 0)):
        sv = scene_verdict(s)
        if sv == "PASS":
            if only_problems:
                hidden += 1
                continue
            rows.append(f"| {_md(s.get('name', '?'))} | PASS | {len(_gates(s))} gates passed |")
            continue
        notes = [_md(r) for r in _list(s.get("reasons"))]
        if not notes:
            notes = [_md(_gate_id(g)) + " " + _md(g.get("status")) for g in _gates(s) if g.get("status") != "pass"]
        if s.get("outlier"):
            notes.append(f"outlier: {_md(s.get('outlier'))}")
        notes += [f"likely cause: {_md(c)}" for c in _list(s.get("likely_causes"))]
        if s.get("precision_note"):
            notes.append(_md(s["precision_note"]))
        label = f"**{_md(sv)}**" if sv in ("FAIL", "ERROR") else _md(sv)
        rows.append(f"| {_md(s.get('name', '?'))} | {label} | {'; '.join(notes) or _md(_reason(s))} |")
    if rows:
        lines += ["### Scenes", "", "| scene | verdict | reasons |", "|---|---|---|", *rows]
    elif not scenes:
        lines.append("No scenes were run.")
    if hidden:
        lines += ["", f"{hidden} passing scene(s) not listed."]
    gtxt = ", ".join(f"{_md(n)} {_md(k.replace('_', ' '))}" for k, n in sorted(gates.items()))
    lines += ["", f"**Totals:** {len(scenes)} scenes · gates: {gtxt or 'none'}", f"**Verdict:** {v}, {_md(exs)}", ""]
    return "\n".join(lines)


def write_markdown(results: dict, path) -> Path:
    """Write ``markdown_summary(results)`` to ``path`` and return it."""
    return write_output(path, markdown_summary(results))
