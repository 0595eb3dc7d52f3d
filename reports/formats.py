"""Machine- and log-friendly forms of a suite's results record.

- ``write_junit(results, path)``: JUnit XML, one ``<testsuite>`` named
  ``raycheck`` with one ``<testcase>`` per scene x gate, named
  ``scene::gate[reference]`` (``scene::gate`` for a gate without a reference).
  A failed gate is a ``<failure>`` whose message gives the metric, the value
  and the threshold; a skipped gate is ``<skipped>`` with its reason; a gate
  with another status is an ``<error>``. A scene without gates is one
  testcase ``scene::scene`` carrying the scene's own status. A scene's wall
  time is shared out evenly among its testcases so that the testsuite's
  ``time`` is the suite's total. Text is escaped by the XML writer, and
  characters that XML 1.0 cannot carry at all (control characters) become
  U+FFFD, so the file always parses.
- ``markdown_summary(results) -> str``: a compact table for CI logs and job
  summaries: scene, status, gate counts, failed gates with values and
  thresholds (and the outlier), then the totals and the verdict. Markdown
  punctuation in record strings is backslash-escaped, so a scene name can
  neither break the table nor inject HTML into a rendered summary.
- ``write_markdown(results, path)`` writes that summary to a file.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from pathlib import Path

from .html import fmt

__all__ = ["write_junit", "junit_xml", "markdown_summary", "write_markdown", "verdict"]

EXIT_MEANING = {
    0: "every gate passed",
    1: "a gate failed",
    2: "bad input",
    3: "a reference that a gate needs is missing (strict mode)",
}
_XML_BAD = re.compile("[^\t\n\r\x20-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")
_MD_SPECIAL = re.compile(r"([\\`*\[\]<>|&~])")
_STATUS_RANK = {"fail": 0, "error": 0, "skip": 1, "pass": 2}


def _fmt(x) -> str:
    """reports.html.fmt in plain ASCII (JUnit and Markdown are read in terminals and CI logs)."""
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


def _counts(results):
    scenes = _scenes(results)
    c = {"scenes": len(scenes), "passed": 0, "failed": 0, "skipped": 0, "gates": {"pass": 0, "fail": 0, "skip": 0}}
    for s in scenes:
        k = {"pass": "passed", "fail": "failed", "error": "failed", "skip": "skipped"}.get(s.get("status"))
        if k:
            c[k] += 1
        for g in _gates(s):
            gs = {"error": "fail"}.get(g.get("status"), g.get("status"))
            if gs in c["gates"]:
                c["gates"][gs] += 1
    return c


def verdict(results) -> str:
    """'PASS', 'FAIL', 'ERROR' (bad input) or 'INCOMPLETE' (a needed reference is missing, strict)."""
    summary = _dict(_dict(results).get("summary"))
    ex = summary.get("exit_status")
    if ex in (0, 1, 2, 3):
        return {0: "PASS", 1: "FAIL", 2: "ERROR", 3: "INCOMPLETE"}[ex]
    c = _counts(results)
    return "FAIL" if c["failed"] or c["gates"]["fail"] else "PASS"


def _skip_reason(scene, gate=None) -> str:
    if gate is not None and gate.get("why"):
        return str(gate["why"])
    refs = _dict(scene.get("references"))
    ref = refs.get(gate.get("reference")) if gate is not None else None
    if isinstance(ref, dict) and ref.get("status") not in (None, "ran"):
        return f"{ref.get('status')}: {ref.get('reason') or 'no reason given'}"
    whys = [str(x.get("why")) for x in _list(scene.get("left_out")) if isinstance(x, dict) and x.get("why")]
    return "; ".join(whys) or "skipped"


def _failure_message(g) -> str:
    metric = f"{g.get('metric')} = " if g.get("metric") else "value "
    return f"{_gate_id(g)}: {metric}{_fmt(g.get('value'))}, threshold {_fmt(g.get('threshold'))}"


def _failure_text(scene, g) -> str:
    lines = [f"scene: {scene.get('name', '?')} ({scene.get('file') or 'no file'})",
             f"gate: {_gate_id(g)}",
             f"metric: {g.get('metric') or '-'}",
             f"value: {_fmt(g.get('value'))}",
             f"threshold: {_fmt(g.get('threshold'))}"]
    if g.get("why"):
        lines.append(f"why: {g.get('why')}")
    det = _dict(g.get("details"))
    for k, v in det.items():
        lines.append(f"  {k}: {_fmt(v) if not isinstance(v, (dict, list)) else v}")
    if scene.get("outlier"):
        lines.append(f"outlier: {scene.get('outlier')}")
    return "\n".join(lines)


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
    ex = _dict(results.get("summary")).get("exit_status")
    if ex is not None:
        ET.SubElement(props, "property", name="exit_status", value=_x(ex))

    n = fails = skips = errors = 0
    total = 0.0
    for sc in scenes:
        name = str(sc.get("name") or "?")
        classname = "raycheck." + (Path(str(sc.get("file"))).parent.name or "suite") if sc.get("file") else \
            "raycheck.suite"
        t_scene = sum(_num(v) for v in _dict(sc.get("timings")).values())
        total += t_scene
        gates = _gates(sc)
        cases = gates or [None]
        each = t_scene / len(cases)
        for g in cases:
            n += 1
            case_name = f"{name}::{_gate_id(g)}" if g is not None else f"{name}::scene"
            tc = ET.SubElement(suite, "testcase", name=_x(case_name), classname=_x(classname),
                               time=f"{each:.3f}")
            st = (g or sc).get("status")
            if st == "pass":
                continue
            if st == "skip":
                skips += 1
                ET.SubElement(tc, "skipped", message=_x(_skip_reason(sc, g)))
            elif st == "fail":
                fails += 1
                if g is not None:
                    el = ET.SubElement(tc, "failure", message=_x(_failure_message(g)), type="GateFailed")
                    el.text = _x(_failure_text(sc, g))
                else:
                    el = ET.SubElement(tc, "failure", message=_x(f"scene {name} failed and records no gate"),
                                       type="SceneFailed")
                    el.text = _x(_skip_reason(sc))
            else:
                errors += 1
                el = ET.SubElement(tc, "error", message=_x(f"{case_name}: status {st!r}"), type="UnknownStatus")
                el.text = _x(_failure_text(sc, g) if g is not None else _skip_reason(sc))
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


def write_junit(results: dict, path) -> Path:
    """Write the JUnit XML file and return its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tree = junit_xml(results)
    tmp = path.with_name("." + path.name + ".tmp")
    tree.write(tmp, encoding="utf-8", xml_declaration=True)
    tmp.replace(path)
    return path


def _md(s) -> str:
    """Record text safe inside a Markdown table cell."""
    s = re.sub(r"\s+", " ", _x(s)).strip()
    return _MD_SPECIAL.sub(r"\\\1", s)


def markdown_summary(results: dict, *, only_problems: bool = False) -> str:
    """A compact Markdown summary; ``only_problems`` lists only scenes that failed or skipped something."""
    results = _dict(results)
    summary = _dict(results.get("summary"))
    c = _counts(results)
    g = {**c["gates"], **_dict(summary.get("gates"))}
    v = verdict(results)
    ex = summary.get("exit_status")
    exs = f"exit status {ex}" + (f" ({EXIT_MEANING[ex]})" if ex in EXIT_MEANING else "") if ex is not None else \
        "no exit status recorded"
    lines = [f"## raycheck: {v}", ""]
    meta = " · ".join(_md(results[k]) for k in ("raycheck_version", "created") if results.get(k))
    if meta:
        lines += [f"raycheck {meta}", ""]
    scenes = _scenes(results)

    def rank(s):
        gs = [x.get("status") for x in _gates(s)]
        return (_STATUS_RANK.get(s.get("status"), 0), 0 if "fail" in gs else 1 if "skip" in gs else 2)

    rows = []
    hidden = 0
    for s in sorted(scenes, key=rank):
        gates = _gates(s)
        cnt = {k: sum(1 for x in gates if x.get("status") == k) for k in ("pass", "fail", "skip")}
        refs_skipped = [r for r, x in _dict(s.get("references")).items()
                        if isinstance(x, dict) and x.get("status") not in (None, "ran")]
        if only_problems and s.get("status") == "pass" and not cnt["fail"] and not cnt["skip"] and not refs_skipped:
            hidden += 1
            continue
        failed = [f"{_md(_gate_id(x))} {_md(_fmt(x.get('value')))} (threshold {_md(_fmt(x.get('threshold')))})"
                  for x in gates if x.get("status") not in ("pass", "skip")]
        if s.get("outlier"):
            failed.append(f"outlier: {_md(s.get('outlier'))}")
        if s.get("status") == "skip" and not failed:
            failed.append(f"skipped: {_md(_skip_reason(s))}")
        for r in refs_skipped:
            x = s["references"][r]
            failed.append(f"{_md(r)} {_md(x.get('status'))}" + (f": {_md(x.get('reason'))}" if x.get("reason") else ""))
        st = str(s.get("status") or "?")
        st = f"**{_md(st.upper())}**" if st in ("fail", "error") else _md(st.upper())
        gc = f"{cnt['pass']} pass / {cnt['fail']} fail / {cnt['skip']} skip" if gates else "no gates"
        rows.append(f"| {_md(s.get('name', '?'))} | {st} | {gc} | {'; '.join(failed) or '–'} |")
    if rows:
        lines += ["| scene | status | gates | failed gates and notes |", "|---|---|---|---|", *rows]
    elif not scenes:
        lines.append("No scenes were run.")
    if hidden:
        lines += ["", f"{hidden} passing scene(s) not listed."]
    n = summary.get("scenes", c["scenes"])
    lines += ["",
              f"**Totals:** {_md(n)} scenes: {_md(summary.get('passed', c['passed']))} passed, "
              f"{_md(summary.get('failed', c['failed']))} failed, {_md(summary.get('skipped', c['skipped']))} skipped"
              f" · gates: {_md(g.get('pass'))} pass, {_md(g.get('fail'))} fail, {_md(g.get('skip'))} skip",
              f"**Verdict:** {v}, {_md(exs)}", ""]
    return "\n".join(lines)


def write_markdown(results: dict, path) -> Path:
    """Write ``markdown_summary(results)`` to ``path`` and return it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(markdown_summary(results), encoding="utf-8")
    return path
