"""The suite's self-contained static HTML report.

``write_html(results, out_dir)`` turns a results record (the dict that
``reports/suite.py`` also saves as ``results.json``) and the PNG images it
names (paths relative to ``out_dir``) into ``out_dir/index.html``:

- one file: every image is inlined as a base64 ``data:`` URI, the CSS and the
  script are inline, nothing is fetched, so it works from ``file://``, as a CI
  artifact or as an e-mail attachment;
- a header with the verdict, the counts, the exit status and quick links to
  every failing gate;
- a summary table, scene x gate, failures first, sortable by any column, with
  a text filter and a status filter ("showing N of M"); the filter state
  lives in the URL (``index.html#status=fail&q=csg``) so a view can be shared;
- error against run time: one combined log-log plot (every scene faint, the
  geometric mean over scenes per sample count bold) and one plot per scene;
- per scene: the description, our image beside POV-Ray's and Mitsuba's
  (hover, focus or click a reference image to see ours in its place),
  difference heat maps, FLIP maps, hit/shadow/CSG mismatch masks with their
  legend, every other image grouped by the prefix of its key, the gates with
  value, threshold and why, the outlier verdict, the plan (what ran, what was
  left out and why, and what the suite itself left out), the references'
  status, versions, mismatches and times, and every metric in a table;
- provenance: versions, settings and the machine.

The results record (image paths are relative to the report folder; every
key may be missing, and unknown keys are shown where they fit)::

    {"raycheck_version": "0.1.0", "created": "2026-12-13T15:30:00Z", "command": "raycheck suite ...",
     "provenance": {"python", "numpy", "platform", "cpu", "cores",
                    "povray": {"version", "sandbox"} | None, "mitsuba": {"version", "variant"} | None,
                    "settings": {...}},
     "summary": {"scenes", "passed", "failed", "skipped", "gates": {"pass", "fail", "skip"},
                 "exit_status", "seconds", "missing_references": [...]},
     "scenes": [{"name", "file", "description", "status": "pass" | "fail" | "skip",
                 "plan": {"runs": [{"stage", "why"}], "left_out": [{"stage", "why"}]},
                 "left_out": [{"what", "why"}],
                 "references": {"povray": {"status": "ran" | "missing" | "skipped" | "error", "reason",
                                           "version", "mismatches": [...], "seconds", ...}, "mitsuba": ...},
                 "gates": [{"name", "reference", "status", "metric", "value", "threshold", "why", "details"}],
                 "outlier": None | "ours" | "povray" | "mitsuba" | "references disagree",
                 "timings": {"ours", "povray", "mitsuba", "metrics", ...},
                 "images": {"ours", "povray", "mitsuba", "diff_<ref>", "flip_<ref>", "hits_<ref>",
                            "shadows_<ref>_<light>", "csg_<ref>_<object>", ...: "img/<scene>/<key>.png"},
                 "metrics": {"<ref>": {nested numbers}},
                 "error_vs_time": [{"renderer", "samples", "seconds", "error"}]}]}

Image keys are grouped by the text before their first ``_`` (``diff``,
``flip``, ``hits``, ``shadows``, ``csg``, then any other prefix); masks are
``reference.metrics.mismatch_image`` colours (green both, red only ours, blue
only the reference) and heat maps ``reference.metrics.heatmap`` (viridis).

Every string from the record is HTML-escaped; images are read only from
inside ``out_dir`` and only when they are PNG (or JPEG/GIF) files, so a
hostile record can neither inject markup nor inline files from elsewhere.
A small script marks, after load, every ``<img>`` as decoded or not
(``data-loaded``) and shows a banner when one failed, which is what the
headless-browser test reads.
"""


from __future__ import annotations

import statistics
from functools import cache
from pathlib import Path

from ..gates.base import gate_message
from ..pipeline.outputs import write_output
from .html_common import (
    EXIT_MEANING,
    GROUP_ORDER,
    GROUP_TITLES,
    MAGMA,
    MASK_GROUPS,
    REFERENCES,
    RENDERER_LABELS,
    RENDERERS,
    STATUS_RANK,
    VERDICT_CLASS,
    VIRIDIS,
    _as_dict,
    _as_list,
    _badge,
    _details_text,
    _flatten,
    _gate_label,
    _image_key_label,
    _image_sort_key,
    _Images,
    _img_tag,
    _is_num,
    _kv_table,
    _num_attr,
    _placeholder,
    _rlabel,
    _slug,
    _status,
    esc,
    fmt,
)
from .html_plots import _combined_plot, _evt_points, _ordered, _svg_plot

__all__ = ["write_html", "render_html", "RENDERER_LABELS", "fmt", "esc"]

_TEMPLATES = Path(__file__).resolve().parent / "templates"


@cache
def _template(name: str) -> str:
    """A template file of the page (its CSS or script), read once."""
    return (_TEMPLATES / name).read_text(encoding="utf-8")

# ---------------------------------------------------------------------------
# the page
# ---------------------------------------------------------------------------

def _scene_verdict(sc) -> str:
    v = sc.get("verdict")
    if v in VERDICT_CLASS:
        return v
    return {"pass": "PASS", "fail": "FAIL", "error": "ERROR", "skip": "INCOMPLETE", "incomplete": "INCOMPLETE",
            "not_supported": "NOT SUPPORTED"}.get(_status(sc.get("status")), "ERROR")


def _counts(results):
    scenes = [s for s in _as_list(results.get("scenes")) if isinstance(s, dict)]
    c = {"scenes": len(scenes), "verdicts": {v: 0 for v in VERDICT_CLASS}, "gates": {}}
    for s in scenes:
        c["verdicts"][_scene_verdict(s)] += 1
        for g in _as_list(s.get("gates")):
            if isinstance(g, dict):
                gs = _status(g.get("status"))
                c["gates"][gs] = c["gates"].get(gs, 0) + 1
    return c


def _verdict(summary, computed):
    v = summary.get("verdict")
    if v not in VERDICT_CLASS:
        ex = summary.get("exit_status")
        vs = computed["verdicts"]
        if ex == 1 or vs["FAIL"]:
            v = "FAIL"
        elif ex == 2:
            v = "ERROR"
        elif vs["ERROR"]:
            v = "ERROR"
        elif ex == 3 or vs["INCOMPLETE"]:
            v = "INCOMPLETE"
        else:
            v = "PASS"
    return VERDICT_CLASS[v], v


def _scene_flags(sc):
    flags = {VERDICT_CLASS[_scene_verdict(sc)]}
    for g in _as_list(sc.get("gates")):
        if isinstance(g, dict):
            gs = _status(g.get("status"))
            flags.add("fail" if gs == "error" else gs)
    for r in _as_dict(sc.get("references")).values():
        if isinstance(r, dict) and r.get("status") not in (None, "ran"):
            flags.add("skip")
    flags.discard("unknown")
    return flags


def _scene_rank(sc):
    st = VERDICT_CLASS[_scene_verdict(sc)]
    return (STATUS_RANK.get(st, 0), 0 if "fail" in _scene_flags(sc) else 1)


_GATE_ORDER = ("hits", "objects", "positions", "depth", "normals", "shadows", "shadows_on_off", "csg", "csg_tlists",
               "shading", "shading_whitted")


def _gate_cols(scenes):
    """Gate columns grouped by reference (POV-Ray, Mitsuba, others), gates in the registry's order."""
    cols, seen = [], set()
    for sc in scenes:
        for g in _as_list(sc.get("gates")):
            if isinstance(g, dict):
                k = (str(g.get("name") or "?"), str(g.get("reference") or ""))
                if k not in seen:
                    seen.add(k)
                    cols.append((k, g))
    refs = list(REFERENCES) + sorted({k[1] for k, _ in cols} - set(REFERENCES))

    def key(c):
        (name, ref), _ = c
        return (refs.index(ref), _GATE_ORDER.index(name) if name in _GATE_ORDER else len(_GATE_ORDER), name)

    return sorted(cols, key=key), [r for r in refs if any(k[1] == r for k, _ in cols)]


def _rslug(ref) -> str:
    """A reference name as an attribute value: letters, digits, _ and - only."""
    import re

    return re.sub(r"[^A-Za-z0-9_-]", "", str(ref)) or "other"


def _gate_tip(sc, g):
    lines = [f"{sc.get('name', '?')} · {gate_message(g)}"]
    det = _details_text(g.get("details"))
    if det:
        lines.append(det)
    return "\n".join(lines)


def _worst(gl):
    return min(gl, key=lambda g: STATUS_RANK.get(_status(g.get("status")), 0))


def _ref_summary_cell(sc, ref):
    gl = [g for g in _as_list(sc.get("gates")) if isinstance(g, dict) and str(g.get("reference") or "") == ref]
    if not gl:
        return '<td class="g none" data-rank="4" data-val="" title="not compared"><span class="dim">–</span></td>'
    gst = _status(_worst(gl).get("status"))
    n_pass = sum(1 for g in gl if _status(g.get("status")) == "pass")
    tip = "\n".join(gate_message(g) for g in gl if _status(g.get("status")) != "pass") or "every gate passed"
    cls = gst if gst in STATUS_RANK else "fail"
    return (f'<td class="g rsum {cls}" data-rank="{STATUS_RANK.get(gst, 0)}" data-val="{len(gl) - n_pass}" '
            f'title="{esc(tip)}"><b>{esc(gst.upper().replace("_", " "))}</b>'
            f'<span class="t">{n_pass}/{len(gl)} pass</span></td>')


def _summary_table(scenes, ids, order, gids):
    cols, refs = _gate_cols(scenes)
    head = ['<th data-type="text" scope="col"><button type="button">Scene</button></th>',
            '<th data-type="rank" scope="col" aria-sort="ascending"><button type="button" '
            'title="failures first">Verdict</button></th>',
            '<th data-type="text" scope="col"><button type="button">Outlier</button></th>',
            '<th data-type="num" scope="col"><button type="button" title="our tracer\'s wall time">'
            'Ours (s)</button></th>']
    for ref in refs:
        label = _rlabel(ref) or "other"
        head.append(f'<th data-type="rank" scope="col" class="rsum" data-ref="{_rslug(ref)}"><button type="button" '
                    f'title="every gate against {esc(label)}: the worst status and how many passed">{esc(label)}'
                    f'<small>all gates</small></button></th>')
        for (name, r), g in cols:
            if r != ref:
                continue
            tip = f"{name} against {_rlabel(r)}" if r else name
            if g.get("metric"):
                tip += f"\nmetric: {g.get('metric')}"
            sub = f"<small>{esc(_rlabel(r))}</small>" if r else ""
            head.append(f'<th data-type="rank" scope="col" class="gcol gd" data-ref="{_rslug(r)}">'
                        f'<button type="button" title="{esc(tip)}">{esc(name)}{sub}</button></th>')
    rows = []
    for pos, i in enumerate(order):
        sc = scenes[i]
        v = _scene_verdict(sc)
        st = VERDICT_CLASS[v]
        flags = " ".join(sorted(_scene_flags(sc)))
        search = " ".join(str(sc.get(k) or "") for k in ("name", "description", "file", "outlier")).lower()
        t = _as_dict(sc.get("timings")).get("ours")
        outl = sc.get("outlier")
        cells = [
            f'<td class="name" data-sort="{esc(str(sc.get("name", "")).lower())}">'
            f'<a href="#{ids[i]}">{esc(sc.get("name", "?"))}</a></td>',
            f'<td data-rank="{STATUS_RANK.get(st, 0)}" data-val="">{_badge(st)}</td>',
            f'<td data-sort="{esc(outl or "")}">{esc(outl) if outl else "<span class=dim>–</span>"}</td>',
            f'<td class="num" data-val="{_num_attr(t)}">{esc(fmt(t)) if t is not None else ""}</td>',
        ]
        by = {}
        for j, g in enumerate(_as_list(sc.get("gates"))):
            if isinstance(g, dict):
                by.setdefault((str(g.get("name") or "?"), str(g.get("reference") or "")), []).append((j, g))
        for ref in refs:
            cells.append(_ref_summary_cell(sc, ref))
            for key, _ in cols:
                if key[1] != ref:
                    continue
                dref = f' data-ref="{_rslug(ref)}"'
                gl = by.get(key)
                if not gl:
                    cells.append(f'<td class="g gd none"{dref} data-rank="4" data-val="" title="not gated in this '
                                 'scene"><span class="dim">–</span></td>')
                    continue
                worst = min(gl, key=lambda jg: STATUS_RANK.get(_status(jg[1].get("status")), 0))
                gst = _status(worst[1].get("status"))
                parts = []
                for j, g in gl:
                    s = _status(g.get("status"))
                    val = (f'<span class="v">{esc(fmt(g.get("value")))}</span>'
                           f'<span class="t">/ {esc(fmt(g.get("threshold")))}</span>') \
                        if g.get("value") is not None else ""
                    parts.append(f'<a class="gc" href="#{gids[(i, j)]}" title="{esc(_gate_tip(sc, g))}">'
                                 f'<b>{esc(s.upper().replace("_", " "))}</b>{val}</a>')
                cls = gst if gst in STATUS_RANK else "fail"
                cells.append(f'<td class="g gd {cls}"{dref} data-rank="{STATUS_RANK.get(gst, 0)}" '
                             f'data-val="{_num_attr(worst[1].get("value"))}">{"".join(parts)}</td>')
        rows.append(f'<tr data-scene="{i}" data-order="{pos}" data-status="{esc(st)}" data-flags="{flags}" '
                    f'data-search="{esc(search)}">{"".join(cells)}</tr>')
    toggles = "".join(f'<label><input type="checkbox" class="cols" data-ref="{_rslug(r)}"> '
                      f'{esc(_rlabel(r) or "other")} gates</label>' for r in refs)
    folds = f'<p class="cols-ctl">Show the gate columns of: {toggles}</p>' if refs else ""
    return (f'{folds}<div class="tablewrap"><table id="summary" class="summary all-cols"><thead><tr>'
            f'{"".join(head)}</tr></thead><tbody>{"".join(rows)}</tbody></table></div>')


def _outlier_text(outl, st):
    if outl is None or outl == "":
        if st in ("skip", "incomplete", "not_supported", "error"):
            return "none", "No outlier named: the scene's comparisons did not all run."
        if st == "pass":
            return "pass", "No outlier: every comparison that ran agrees."
        return "none", "No outlier named (fewer than three renderers could be compared on the failing gates)."
    if outl == "ours":
        return "fail", "Our tracer is the outlier: the references agree with each other and disagree with ours."
    if outl in RENDERER_LABELS:
        return "skip", (f"{_rlabel(outl)} is the outlier: our tracer agrees with the other reference, "
                        f"{_rlabel(outl)} disagrees with both.")
    if outl == "references disagree":
        return "skip", "The references disagree with each other, so no two-of-three verdict can be given."
    return "none", f"Outlier: {outl}"


def _ref_why(sc, r):
    ref = _as_dict(sc.get("references")).get(r)
    label = _rlabel(r)
    if isinstance(ref, dict):
        st = ref.get("status")
        reason = ref.get("reason") or ""
        if st == "ran":
            return f"{label} ran, but the record has no '{r}' image" + (
                f" ({ref['direct_render']})" if ref.get("direct_render") else "")
        return f"{label} {st or 'did not run'}" + (f": {reason}" if reason else "")
    for lo in _as_list(_as_dict(sc.get("plan")).get("left_out")) + _as_list(sc.get("left_out")):
        if isinstance(lo, dict):
            what = str(lo.get("stage") or lo.get("what") or "")
            if r in what.lower() or label.lower() in what.lower():
                return f"{label} left out: {lo.get('why') or what}"
    return f"no {label} reference for this scene"


def _images_html(sc, images: _Images, sid):
    imgs = _as_dict(sc.get("images"))
    groups: dict[str, list] = {}
    for k in imgs:
        k = str(k)
        g = "renders" if k in RENDERERS else (k.split("_", 1)[0] or "other")
        groups.setdefault(g, []).append(k)
    # renders: ours, then each reference; hovering a reference shows ours in its place
    ours_id = f"{sid}-ours"
    figs, live = [], []
    uri, w0, h0, why = images.load(imgs.get("ours")) if "ours" in imgs else (None, None, None,
                                                                               "the record has no image of ours")
    has_ours = bool(uri)
    if has_ours:
        ours_img = _img_tag(uri, w0, h0, alt="ours", attrs=f' id="{ours_id}"')
        figs.append(f'<figure class="fig" data-key="ours">{ours_img}<figcaption>ours</figcaption></figure>')
    else:
        figs.append(_placeholder("ours", why, key="ours"))
    size = (w0, h0)
    refs_present = set(_as_dict(sc.get("references"))) | {k for k in imgs if k in REFERENCES}
    for r in REFERENCES + tuple(sorted(k for k in groups.get("renders", []) if k not in RENDERERS)):
        label = _rlabel(r)
        if r in imgs:
            uri, w, h, why = images.load(imgs.get(r))
        else:
            uri, why = None, _ref_why(sc, r)
        if not uri:
            if r in refs_present or r in REFERENCES:
                figs.append(_placeholder(label, why, key=r, size=size))
            continue
        if not has_ours:
            figs.append(f'<figure class="fig" data-key="{esc(r)}">{_img_tag(uri, w, h, alt=label)}'
                        f'<figcaption>{esc(label)}</figcaption></figure>')
            continue
        rid = f"{sid}-{_slug(r, 0)}"
        attrs = f' id="{rid}" data-swap="{ours_id}" data-label="{esc(label)}"'
        figs.append(f'<figure class="fig swap" tabindex="0" data-key="{esc(r)}" '
                    f'title="hover, focus or click to show ours in place of {esc(label)}">'
                    f'{_img_tag(uri, w, h, alt=label, attrs=attrs)}'
                    f'<figcaption><span class="cur">{esc(label)}</span> '
                    f'<span class="hint">· hover: ours</span></figcaption></figure>')
        cw = f' width="{w}" height="{h}" style="--w:{w}"' if w and h else ""
        live.append(f'<figure class="fig live" data-a="{ours_id}" data-b="{rid}">'
                    f'<canvas class="px"{cw}></canvas><figcaption>ours vs {esc(label)}: '
                    f'<label>over <input type="range" min="0" max="64" value="2" aria-label="threshold"> '
                    f'<span class="thr">2</span>/255</label> <output class="res">needs JavaScript</output>'
                    f'</figcaption></figure>')
    out = [f'<div class="group wide"><h4>{GROUP_TITLES["renders"]}</h4><div class="figs">{"".join(figs)}</div></div>']
    if live:
        out.append('<div class="group"><h4>Live difference</h4><p class="legend">'
                   '<i class="sw" style="background:#ff00ff"></i>a channel differs by more than the threshold '
                   '(8-bit levels of the PNGs), over a dimmed copy of ours</p>'
                   f'<div class="figs">{"".join(live)}</div></div>')
    names = [g for g in GROUP_ORDER if g in groups and g != "renders"] + \
        sorted(g for g in groups if g not in GROUP_ORDER)
    for g in names:
        figs, shown = [], 0
        for k in sorted(groups[g], key=_image_sort_key):
            caption = _image_key_label(k, g)
            uri, w, h, why = images.load(imgs.get(k))
            if uri:
                shown += 1
                figs.append(f'<figure class="fig" data-key="{esc(k)}" title="{esc(k)}">'
                            f'{_img_tag(uri, w, h, alt=f"{g}: {caption}")}'
                            f'<figcaption>{esc(caption)}</figcaption></figure>')
            else:
                figs.append(_placeholder(caption, why, key=k, size=size))
        legend = ""
        if not shown:
            pass
        elif g in MASK_GROUPS or "mask" in g:
            legend = ('<p class="legend"><i class="sw" style="background:#00ff00"></i>both '
                      '<i class="sw" style="background:#ff0000"></i>only ours '
                      '<i class="sw" style="background:#0000ff"></i>only the reference '
                      '<i class="sw" style="background:#000"></i>neither</p>')
        elif g == "diff":
            legend = (f'<p class="legend"><i class="ramp" '
                      f'style="background:linear-gradient(90deg,{",".join(VIRIDIS)})">'
                      '</i> 0 → top of the scale: |ours − reference| '
                      '<i class="sw" style="background:#ff00ff"></i>NaN</p>')
        elif g == "flip":
            legend = (f'<p class="legend"><i class="ramp" '
                      f'style="background:linear-gradient(90deg,{",".join(MAGMA)})">'
                      '</i> FLIP error 0 → 1</p>')
        title = GROUP_TITLES.get(g, g.replace("-", " ").capitalize())
        out.append(f'<div class="group"><h4>{esc(title)}</h4>{legend}<div class="figs">{"".join(figs)}</div></div>')
    return f'<div class="groups">{"".join(out)}</div>'


def _gates_table(sc, i, gids):
    gates = [(j, g) for j, g in enumerate(_as_list(sc.get("gates"))) if isinstance(g, dict)]
    if not gates:
        return '<p class="dim">This scene has no gates.</p>'
    gates.sort(key=lambda jg: (STATUS_RANK.get(_status(jg[1].get("status")), 0), jg[0]))
    rows = []
    for j, g in gates:
        st = _status(g.get("status"))
        op = "≥ " if g.get("op") == ">=" else ""
        why = " · ".join(esc(x) for x in (g.get("why"), ("allowance: " + g["allowance"]) if g.get("allowance") else "",
                                           (f"compared {g.get('pixels')} (minimum {g.get('min_pixels')})"
                                            if st == "incomplete" and g.get("min_pixels") is not None
                                            and g.get("pixels") is not None else "")) if x)
        repro = f'<code class="repro">{esc(g["repro"])}</code>' if g.get("repro") else ""
        rows.append(f'<tr id="{gids[(i, j)]}" class="st-{esc(st)}"><td>{_badge(st)}</td><td>{esc(g.get("name"))}</td>'
                    f'<td>{esc(_rlabel(g.get("reference")))}</td><td>{esc(g.get("metric"))}</td>'
                    f'<td class="num">{esc(fmt(g.get("value")))}</td>'
                    f'<td class="num">{esc(op + fmt(g.get("threshold")))}</td>'
                    f'<td>{why}{"<br>" if why and repro else ""}{repro}</td>'
                    f'<td class="det">{esc(_details_text(g.get("details")))}</td></tr>')
    return ('<table class="gates"><thead><tr><th>status</th><th>gate</th><th>reference</th><th>metric</th>'
            '<th>value</th><th>threshold</th><th>why · allowance · repro</th><th>details</th></tr></thead>'
            f'<tbody>{"".join(rows)}</tbody></table>')


def _verdict_html(sc):
    """Why the scene is not PASS, the likely causes, the precision class and the tracer's stderr."""
    out = []
    reasons = [str(x) for x in _as_list(sc.get("reasons"))]
    if reasons:
        out.append('<ul class="reasons">' + "".join(f"<li>{esc(r)}</li>" for r in reasons) + "</ul>")
    causes = [str(x) for x in _as_list(sc.get("likely_causes"))]
    if causes:
        out.append('<p class="causes"><b>Likely cause:</b> ' + "; ".join(esc(c) for c in causes) + "</p>")
    if sc.get("precision_note"):
        out.append(f'<p class="note">{esc(sc["precision_note"])}</p>')
    tr = _as_dict(sc.get("tracer"))
    if tr.get("stderr"):
        lines = str(tr["stderr"]).rstrip().splitlines()
        out.append(f'<details class="stderr" open><summary>The tracer\'s stderr ({len(lines)} lines'
                   f'{", exit 0" if not sc.get("error") else ""})</summary><pre>{esc(chr(10).join(lines[-200:]))}'
                   '</pre></details>')
    if sc.get("precision") and (tr or sc.get("precision") != "float64"):
        out.append(f'<p class="dim">Judged as a {esc(sc["precision"])} tracer.</p>')
    return "".join(out)


def _plan_html(sc):
    plan = _as_dict(sc.get("plan"))
    runs = [x for x in _as_list(plan.get("runs")) if isinstance(x, dict)]
    left = [("plan", x.get("stage"), x.get("why")) for x in _as_list(plan.get("left_out")) if isinstance(x, dict)]
    left += [("suite", x.get("what"), x.get("why")) for x in _as_list(sc.get("left_out")) if isinstance(x, dict)]
    ran = "".join(f'<li><b>{esc(x.get("stage"))}</b>{" — " + esc(x.get("why")) if x.get("why") else ""}</li>'
                  for x in runs) or '<li class="dim">the record lists no stages</li>'
    lo = "".join(f'<li><b>{esc(what)}</b> — {esc(why) or "<span class=dim>no reason given</span>"} '
                 f'<span class="src">({src})</span></li>' for src, what, why in left) or \
        '<li class="dim">nothing was left out</li>'
    return (f'<div class="cols"><div><h4>What ran</h4><ul class="plan">{ran}</ul></div>'
            f'<div><h4>Left out, and why</h4><ul class="plan">{lo}</ul></div></div>')


def _refs_html(sc):
    refs = _as_dict(sc.get("references"))
    if not refs:
        return '<p class="dim">No reference renderer was planned for this scene.</p>'
    rows = []
    for r, ref in refs.items():
        if not isinstance(ref, dict):
            continue
        st = ref.get("status") or "unknown"
        cls = {"ran": "pass", "error": "fail", "missing": "fail", "skipped": "skip"}.get(st, "unknown")
        mism = [m for m in _as_list(ref.get("mismatches"))]
        mm = ("<ul>" + "".join(f"<li>{esc(m)}</li>" for m in mism) + "</ul>") if mism else \
            '<span class="dim">none reported</span>'
        extra = {k: v for k, v in ref.items() if k not in ("status", "reason", "version", "mismatches", "seconds")}
        rows.append(f'<tr><td>{esc(_rlabel(r))}</td><td><span class="badge {cls}">{esc(st)}</span></td>'
                    f'<td>{esc(ref.get("version"))}</td><td class="num">{esc(fmt(ref.get("seconds")))}</td>'
                    f'<td>{esc(ref.get("reason"))}</td><td>{mm}</td>'
                    f'<td class="det">{esc(_details_text(extra))}</td></tr>')
    return ('<table class="refs"><thead><tr><th>reference</th><th>status</th><th>version</th><th>seconds</th>'
            '<th>reason</th><th>export mismatches</th><th>details</th></tr></thead>'
            f'<tbody>{"".join(rows)}</tbody></table>')


def _timings_html(sc):
    t = _as_dict(sc.get("timings"))
    if not t:
        return ""
    cells = "".join(f'<span class="tm"><b>{esc(_rlabel(k))}</b> {esc(fmt(v))} s</span>' for k, v in t.items())
    return f'<p class="timings">Wall time: {cells}</p>'


def _metrics_html(sc):
    m = sc.get("metrics")
    if not isinstance(m, dict) or not m:
        return ""
    rows = [f'<tr><td>{esc(" › ".join(p))}</td><td class="num">{esc(fmt(v))}</td></tr>'
            for p, v in _flatten(m)]
    return (f'<details class="metrics"><summary>All metrics ({len(rows)})</summary>'
            f'<table class="kv mt"><tbody>{"".join(rows)}</tbody></table></details>')


def _scene_html(sc, i, sid, images, gids):
    st = VERDICT_CLASS[_scene_verdict(sc)]
    flags = " ".join(sorted(_scene_flags(sc)))
    search = " ".join(str(sc.get(k) or "") for k in ("name", "description", "file", "outlier")).lower()
    ocls, otext = _outlier_text(sc.get("outlier"), st)
    evt = _evt_points(sc)
    plot = ""
    if evt:
        plot = ('<h3>Error against run time</h3>' +
                _svg_plot(_ordered(evt), title=f"{sc.get('name', '?')}: error against run time"))
    refs_missing = [f"{_rlabel(r)} {ref.get('status')}" + (f": {ref.get('reason')}" if ref.get("reason") else "")
                    for r, ref in _as_dict(sc.get("references")).items()
                    if isinstance(ref, dict) and ref.get("status") not in (None, "ran")]
    warn = "".join(f'<p class="note">{esc(m)}</p>' for m in refs_missing)
    return (
        f'<section class="scene st-{esc(st)}" id="{sid}" data-scene="{i}" data-status="{esc(st)}" '
        f'data-flags="{flags}" data-search="{esc(search)}">'
        f'<h2>{_badge(st)} {esc(sc.get("name", "?"))} <a class="anchor" href="#{sid}" title="link to this scene">#</a>'
        f' <a class="anchor" href="#top" title="back to the summary">↑</a></h2>'
        f'<p class="file">{esc(sc.get("file"))}</p>'
        f'<p class="desc">{esc(sc.get("description")) or "<span class=dim>no description</span>"}</p>'
        f'{_verdict_html(sc)}'
        f'<p class="outlier o-{ocls}"><b>Outlier verdict:</b> {esc(otext)}</p>{warn}'
        f'{_images_html(sc, images, sid)}'
        f'<h3>Gates</h3>{_gates_table(sc, i, gids)}'
        f'{plot}'
        f'<h3>Plan</h3>{_plan_html(sc)}'
        f'<h3>References</h3>{_refs_html(sc)}{_timings_html(sc)}'
        f'{_metrics_html(sc)}'
        '</section>')


def _header(results, computed):
    summary = _as_dict(results.get("summary"))
    vcls, vtext = _verdict(summary, computed)
    n = summary.get("scenes", computed["scenes"])
    ex = summary.get("exit_status")
    exs = f'exit status {esc(ex)}' + (f' — {esc(EXIT_MEANING[ex])}' if ex in EXIT_MEANING else "") \
        if ex is not None else "no exit status recorded"
    vs = {**computed["verdicts"], **{k: v for k, v in _as_dict(summary.get("verdicts")).items() if k in VERDICT_CLASS}}
    counts = f'<span class="c">{esc(fmt(n))} scenes</span>' + "".join(
        f'<span class="c {VERDICT_CLASS[k]}">{esc(fmt(vs[k]))} {esc(k)}</span>' for k in VERDICT_CLASS)
    g = {**computed["gates"], **_as_dict(summary.get("gates"))}
    if g:
        counts += '<span class="sep">gates:</span>' + "".join(
            f'<span class="c {esc(k)}">{esc(fmt(g[k]))} {esc(str(k).replace("_", " "))}</span>'
            for k in sorted(g, key=lambda k: STATUS_RANK.get(k, 9)))
    extra = []
    if _is_num(summary.get("seconds")):
        extra.append(f'suite wall time {esc(fmt(float(summary["seconds"])))} s')
    missing = [str(x) for x in _as_list(summary.get("missing_references"))]
    if missing:
        extra.append(f'<b>missing references:</b> {esc(", ".join(missing))}')
    if extra:
        exs += " · " + " · ".join(extra)
    warn = ""
    mism = [f"verdicts.{k}" for k, v in _as_dict(summary.get("verdicts")).items()
            if k in VERDICT_CLASS and v != computed["verdicts"][k]]
    mism += [f"gates.{k}" for k, v in _as_dict(summary.get("gates")).items() if v != computed["gates"].get(k, 0)]
    if "scenes" in summary and summary["scenes"] != computed["scenes"]:
        mism.insert(0, "scenes")
    if mism:
        warn = (f'<p class="note">The summary\'s counts ({esc(", ".join(mism))}) differ from the scenes listed '
                'below; the scene sections are what was recorded per scene.</p>')
    meta = " · ".join(x for x in (
        f'raycheck {esc(results.get("raycheck_version"))}' if results.get("raycheck_version") else "",
        f'created {esc(results.get("created"))}' if results.get("created") else "",
        f'<code>{esc(results.get("command"))}</code>' if results.get("command") else "") if x)
    return vcls, vtext, (
        f'<header id="top" class="verdict v-{vcls}"><h1>raycheck report: <span class="vt">{esc(vtext)}</span></h1>'
        f'<p class="counts">{counts}</p><p class="exit">{exs}</p><p class="meta">{meta}</p>{warn}</header>')


def _failing_links(scenes, ids, order, gids):
    """Every scene that is not PASS (or NOT SUPPORTED), grouped: its failing gates, else its reasons."""
    items = []
    for i in order:
        sc = scenes[i]
        v = _scene_verdict(sc)
        if v in ("PASS", "NOT SUPPORTED"):
            continue
        gl = [(j, g) for j, g in enumerate(_as_list(sc.get("gates")))
              if isinstance(g, dict) and _status(g.get("status")) in ("fail", "error")]
        sub = [f'<li><a href="#{gids[(i, j)]}">{esc(_gate_label(g))}</a> {esc(fmt(g.get("value")))} '
               f'<span class="dim">/ {esc(fmt(g.get("threshold")))}</span>'
               f'{" — " + esc(g.get("metric")) if g.get("metric") else ""}</li>' for j, g in gl]
        if not gl:
            sub = [f'<li>{esc(r)}</li>' for r in _as_list(sc.get("reasons"))[:6]] or \
                ['<li>no failing gate (see its section)</li>']
        outl = f' <span class="dim">· outlier: {esc(sc.get("outlier"))}</span>' if sc.get("outlier") else ""
        items.append(f'<li data-scene="{i}">{_badge(VERDICT_CLASS[v])} <a href="#{ids[i]}">'
                     f'{esc(sc.get("name", "?"))}</a>{outl}<ul>{"".join(sub)}</ul></li>')
    if not items:
        return ""
    return f'<nav class="failing"><h2>Not passing</h2><ul>{"".join(items)}</ul></nav>'


def _provenance(results):
    prov = _as_dict(results.get("provenance"))
    rows = dict(prov)
    for r in REFERENCES:
        if r in rows and rows[r] is None:
            rows[r] = f"not available on this machine (no {_rlabel(r)} ran)"
    meta = {k: results.get(k) for k in ("raycheck_version", "created", "command") if results.get(k) is not None}
    return (f'<section id="provenance" class="prov"><h2>Provenance</h2>{_kv_table({**meta, **rows})}</section>')


def render_html(results: dict, out_dir) -> str:
    """The report page as a string (images are read from under ``out_dir``)."""
    out_dir = Path(out_dir)
    results = results if isinstance(results, dict) else {}
    images = _Images(out_dir)
    scenes = [s for s in _as_list(results.get("scenes")) if isinstance(s, dict)]
    ids = [_slug(s.get("name"), i) for i, s in enumerate(scenes)]
    gids = {(i, j): f"{ids[i]}-g{j}" for i, s in enumerate(scenes) for j, _ in enumerate(_as_list(s.get("gates")))}
    order = sorted(range(len(scenes)), key=lambda i: (_scene_rank(scenes[i]), i))
    computed = _counts(results)
    vcls, vtext, header = _header(results, computed)

    widths = []
    for s in scenes:
        u, w, _, _ = images.load(_as_dict(s.get("images")).get("ours")) if "ours" in _as_dict(s.get("images")) \
            else (None, None, None, None)
        if w:
            widths.append(w)
    zoom = max(1, min(8, round(240 / statistics.median(widths)))) if widths else 1

    evt_scenes = [i for i in order if _evt_points(scenes[i])]
    timing = ""
    if evt_scenes:
        small = "".join(
            f'<div class="mult" data-scene="{i}"><a href="#{ids[i]}">{esc(scenes[i].get("name", "?"))}</a>'
            + _svg_plot(_ordered(_evt_points(scenes[i])), title=str(scenes[i].get("name", "?")), width=380, height=260,
                        show_title=False)
            + '</div>' for i in evt_scenes)
        timing = (f'<section id="timing"><h2>Error against run time</h2>'
                  f'<p class="dim">Error against a converged reference, against wall time, per renderer and sample '
                  f'count; {len(evt_scenes)} of {len(scenes)} scenes have this data.</p>'
                  f'{_combined_plot(scenes, ids)}<div class="mults">{small}</div></section>')
    else:  # an empty section is left out, with its link
        timing = ""

    zoom_opts = "".join(f'<option value="{z}"{" selected" if z == zoom else ""}>{z}×</option>'
                        for z in (1, 2, 3, 4, 6, 8))
    toolbar = (
        '<div class="toolbar" id="toolbar" role="search">'
        '<label>Filter <input id="q" type="search" placeholder="scene name or description" autocomplete="off"></label>'
        '<label>Show <select id="status"><option value="all">all</option><option value="fail">failures</option>'
        '<option value="error">errors</option><option value="incomplete">incomplete</option>'
        '<option value="not_supported">not supported</option>'
        '<option value="skip" title="a scene, gate or reference was skipped">skipped</option>'
        '<option value="pass">passed</option>'
        '</select></label>'
        f'<span id="shown" aria-live="polite">showing {len(scenes)} of {len(scenes)} scenes</span>'
        f'<label>Zoom <select id="zoom">{zoom_opts}</select></label>'
        '<label><input id="pixelated" type="checkbox" checked> pixelated</label>'
        '<nav class="jump"><a href="#summary">summary</a> ' + ('<a href="#timing">timing</a> ' if timing else "") +
        '<a href="#scenes">scenes</a> <a href="#provenance">provenance</a></nav></div>')
    body = "".join([
        header,
        _failing_links(scenes, ids, order, gids),
        toolbar,
        '<noscript><p class="note">Sorting, filtering and hover-swap need JavaScript; everything is shown.'
        '</p></noscript>',
        '<p id="imgwarn" class="note" hidden></p>',
        '<section id="summary-sec"><h2>Summary</h2><p class="dim">Per reference, the worst status of its gates; '
        'tick a reference to show its gate columns (status, value / threshold; hover for the metric and why). '
        'Failures first; click a header to sort.</p>',
        _summary_table(scenes, ids, order, gids) if scenes else '<p class="note">The record lists no scenes.</p>',
        '</section>', timing,
        '<div id="scenes">', "".join(_scene_html(scenes[i], i, ids[i], images, gids) for i in order), '</div>',
        _provenance(results),
        f'<footer>{images.inlined} image(s) inlined. Written by raycheck\'s reports.html.</footer>',
    ])
    title = f"raycheck report: {vtext}"
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">'
            f'<title>{esc(title)}</title><style>{_template("report.css")}</style></head>'
            f'<body class="pixelated" style="--zoom:{zoom}" data-verdict="{vcls}">{body}'
            f'<script>{_template("report.js")}</script></body></html>\n')


def write_html(results: dict, out_dir, *, keep_images: bool = True) -> Path:
    """Write ``out_dir/index.html`` (self-contained) and return its path.

    With ``keep_images=False`` the ``img/`` folder the images were read from
    is removed afterwards: the page carries them all.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = write_output(out_dir / "index.html", render_html(results, out_dir))
    if not keep_images and (out_dir / "img").is_dir():
        import shutil

        shutil.rmtree(out_dir / "img")
    return path


