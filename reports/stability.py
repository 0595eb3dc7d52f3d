"""``raycheck stability``: the stiff and extreme cases, and where each renderer gives way.

Two parts:

1. The catalogue cases S01-S20 (reference.stability): our tracer against the
   50-digit oracle, per case and precision, with time beside error.
2. Regime sweeps with the real references: the same rays through our tracer,
   POV-Ray's ``trace()`` and Mitsuba's ``ray_intersect``, judged against the
   exact oracle, while one parameter grows (distance, offset from the origin,
   radius). They show, measured, where each renderer breaks -- and so the
   regimes the conformance suite must not gate on (REGIME_LIMITS).
"""

from __future__ import annotations

import html
import json
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["REGIMES", "REGIME_LIMITS", "measure_regimes", "run_stability", "run_stability_cli", "write_html"]

# The boundaries the notes give (POV-Ray 3.7: hits past 1e7 dropped, float32
# bounding boxes, radii <= 1e-5 vanish; Mitsuba 3.9: float32, scale-dependent
# offsets). The sweeps below measure them; the suite's scenes stay inside.
REGIME_LIMITS = {
    "povray": {"distance": 1e7, "offset": 1e7, "radius": 1e-4},
    "mitsuba": {"distance": 1e4, "offset": 1e3, "radius": 1e-3},
}

REGIMES = {
    # name: (values, description)
    "distance": ((1e1, 1e3, 1e5, 1e6, 5e6, 2e7, 1e8), "unit sphere at distance D from the eye (radius scaled D/10)"),
    "offset": ((0.0, 1e3, 1e5, 1e6, 1e7, 1e8), "unit sphere and camera both translated by X"),
    "radius": ((1e-1, 1e-3, 1e-4, 2e-5, 1e-5, 1e-6), "sphere of radius r seen from 10 r away"),
}


def _sphere_scene(centre, radius, eye, look_at):
    from raycheck.tracer import scene_from_dict

    doc = {"camera": {"eye": list(eye), "look_at": list(look_at), "fov": 30, "resolution": [24, 24]},
           "materials": {"white": {"color": [1, 1, 1], "ambient": 1.0, "diffuse": 0.0}},
           "objects": [{"shape": "sphere", "transform": [{"scale": radius}, {"translate": list(centre)}],
                        "material": "white"}]}
    return scene_from_dict(doc)


def _regime_scene(regime: str, value: float):
    if regime == "distance":
        r = value / 10.0
        return _sphere_scene((0.0, 0.0, -value), r, (0.0, 0.0, 0.0), (0.0, 0.0, -1.0)), r
    if regime == "offset":
        x = value
        return _sphere_scene((x, x, x), 1.0, (x, x, x + 8.0), (x, x, x)), 1.0
    r = value
    return _sphere_scene((0.0, 0.0, 0.0), r, (0.0, 0.0, 10.0 * r), (0.0, 0.0, 0.0)), r


def measure_regimes(*, regimes=None, references=("povray", "mitsuba"), fast: bool = False) -> list[dict]:
    """Hit/miss and position agreement with the exact oracle, per renderer, along each sweep.

    Returns
    -------
    list of dict
        ``regime``, ``value``, and per renderer (``ours``, ``povray``,
        ``mitsuba``) the fraction of pixel rays whose hit/miss matches the
        exact answer outside a 1e-6 band around the silhouette, and the worst
        position error relative to the radius (or ``None`` where the renderer
        is missing, with its reason under ``missing``).
    """
    from raycheck.reference.exact import exact_hits
    from raycheck.tracer import intersect_rays, primary_rays

    mods = {}
    missing = {}
    for name in references:
        try:
            mod = __import__(f"raycheck.reference.{name}", fromlist=["available"])
            ok, why = mod.available()
        except ImportError as e:
            ok, why = False, str(e)
        if ok:
            mods[name] = mod
        else:
            missing[name] = why
    rows = []
    for regime, (values, _) in REGIMES.items():
        if regimes and regime not in regimes:
            continue
        for value in (values[::2] if fast else values):
            scene, r = _regime_scene(regime, value)
            o, d = primary_rays(scene)
            node = scene.objects[0]
            ex = exact_hits(node, o, d)
            band = np.abs(np.asarray(ex["margin"], float)) > 1e-6
            row = {"regime": regime, "value": value, "rays": int(len(o)), "exact_hits": int(np.sum(ex["hit"])),
                   "missing": missing}
            answers = {"ours": intersect_rays(scene, o, d)}
            for name, mod in mods.items():
                try:
                    if name == "povray":
                        answers[name] = mod.trace_oracle(scene, o, d)
                    else:
                        answers[name] = mod.ray_oracle(scene, o, d)
                except Exception as e:  # a reference that fails here is itself a finding
                    row[f"{name}_error"] = " ".join(str(e).split())[:300]
            if "povray" in mods:
                # trace() and the renderer's camera rays take different paths in POV-Ray (its
                # depth limit and bounding boxes act on renders): count a flat white render too.
                try:
                    img = mods["povray"].render(scene).frame["R"].ravel()
                    agree = ((img > 0.5) == np.asarray(ex["hit"], bool))[band]
                    row["povray_render_agreement"] = float(agree.mean()) if agree.size else 1.0
                except Exception as e:
                    row["povray_render_error"] = " ".join(str(e).split())[:300]
            for name, res in answers.items():
                hit = np.asarray(res["hit"], bool)
                agree = (hit == np.asarray(ex["hit"], bool))[band]
                both = hit & np.asarray(ex["hit"], bool)
                perr = np.linalg.norm(np.asarray(res["P"], float)[both] - np.asarray(ex["P"], float)[both], axis=1)
                row[name] = {"hit_agreement": float(agree.mean()) if agree.size else 1.0,
                             "hits": int(hit.sum()),
                             "position_error_rel": float(perr.max() / r) if perr.size else 0.0}
            rows.append(row)
    return rows


def run_stability(*, cases=None, precisions=("float64", "float32"), fast=False, regimes=True) -> dict:
    """Run the catalogue cases (and the regime sweeps): the stability record."""
    from raycheck.reference.stability import CASES, run_cases

    ids = list(CASES) if not cases else cases
    t0 = time.perf_counter()
    results = [r.to_dict() for r in run_cases(ids, precisions=precisions, fast=fast)]
    t_cases = time.perf_counter() - t0
    rec = {"cases": results, "fast": fast, "seconds_cases": t_cases, "limits": REGIME_LIMITS,
           "regimes": [], "regime_descriptions": {k: v[1] for k, v in REGIMES.items()}}
    if regimes:
        t0 = time.perf_counter()
        rec["regimes"] = measure_regimes(fast=fast)
        rec["seconds_regimes"] = time.perf_counter() - t0
    failed = [f"{r['case']} {r['precision']}" for r in results if r["passed"] is False]
    rec["summary"] = {"failed": failed, "passed": sum(r["passed"] is True for r in results),
                      "skipped": sum(r["passed"] is None for r in results), "exit_status": 1 if failed else 0}
    return rec


def _fmt(x):
    if x is None:
        return "—"
    if isinstance(x, float):
        return f"{x:.3g}"
    return str(x)


def write_html(rec: dict, out_dir) -> Path:
    """A self-contained page: cases x precision with time beside error, then the regime sweeps."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    esc = html.escape
    rows = []
    for r in rec["cases"]:
        status = "skip" if r["passed"] is None else ("pass" if r["passed"] else "fail")
        rows.append(f"<tr class='{status}'><td>{esc(r['case'])}</td><td>{esc(r['title'])}</td>"
                    f"<td>{esc(r['precision'])}</td><td>{status.upper()}</td>"
                    f"<td>{esc(_fmt(r['worst_error']))} <small>{esc(r['error_label'])}</small></td>"
                    f"<td>{r['wrong_outside_band']}</td><td>{r['nonfinite']}</td><td>{r['n_rays']}</td>"
                    f"<td>{r['tracer_s']:.3f}</td><td>{r['oracle_s']:.2f}</td>"
                    f"<td><small>{esc(r['criterion'])}<br>{esc(r.get('skipped') or r.get('message') or '')}"
                    "</small></td></tr>")
    reg_rows = []
    for g in rec.get("regimes", []):
        cells = []
        for name in ("ours", "povray", "mitsuba"):
            v = g.get(name)
            if v is None:
                cells.append(f"<td class='skip'>{esc(g.get(name + '_error') or g['missing'].get(name, '—'))}</td>")
            else:
                ok = v["hit_agreement"] == 1.0 and v["position_error_rel"] < 1e-6
                cells.append(f"<td class='{'pass' if ok else 'fail'}'>{v['hit_agreement'] * 100:.1f}% · "
                             f"{v['position_error_rel']:.2g}</td>")
        ra = g.get("povray_render_agreement")
        cells.append("<td>—</td>" if ra is None
                     else f"<td class='{'pass' if ra == 1.0 else 'fail'}'>{ra * 100:.1f}%</td>")
        reg_rows.append(f"<tr><td>{esc(g['regime'])}</td><td>{g['value']:g}</td><td>{g['exact_hits']}/{g['rays']}"
                        f"</td>{''.join(cells)}</tr>")
    lim = "".join(f"<li>{esc(n)}: " + ", ".join(f"{esc(k)} {v:g}" for k, v in d.items()) + "</li>"
                  for n, d in rec["limits"].items())
    desc = "".join(f"<li><b>{esc(k)}</b>: {esc(v)}</li>" for k, v in rec.get("regime_descriptions", {}).items())
    s = rec["summary"]
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>raycheck stability</title><style>
body{{font-family:sans-serif;margin:2em;max-width:1400px}} table{{border-collapse:collapse;font-size:13px}}
td,th{{border:1px solid #ccc;padding:3px 6px;vertical-align:top}} .pass{{background:#e6f4ea}}
.fail{{background:#fce8e6}} .skip{{background:#fef7e0}} small{{color:#555}}</style></head><body>
<h1>raycheck stability: {'FAIL' if s['failed'] else 'PASS'}</h1>
<p>{s['passed']} passed, {len(s['failed'])} failed, {s['skipped']} skipped
{'(fast subset)' if rec['fast'] else ''}; failing: {esc(', '.join(s['failed']) or 'none')}.
Cases took {rec['seconds_cases']:.1f} s.</p>
<h2>Catalogue cases against the 50-digit oracle</h2>
<p>Time beside error: the tracer's own seconds per case and precision, next to its worst error.</p>
<table><tr><th>case</th><th>title</th><th>precision</th><th>status</th><th>worst error</th><th>wrong outside band</th>
<th>NaN/inf</th><th>rays</th><th>tracer s</th><th>oracle s</th><th>criterion</th></tr>{''.join(rows)}</table>
<h2>Where each renderer gives way</h2>
<p>Pixel rays of a 24×24 image against one sphere, judged by the exact oracle: hit/miss agreement outside a 1e-6
band around the silhouette, and the worst position error relative to the radius.</p><ul>{desc}</ul>
<table><tr><th>regime</th><th>value</th><th>exact hits</th><th>ours</th><th>POV-Ray trace()</th><th>Mitsuba</th>
<th>POV-Ray render</th></tr>
{''.join(reg_rows)}</table>
<p>Limits the conformance suite keeps inside (from the notes, checked by the sweeps):</p><ul>{lim}</ul>
</body></html>"""
    from .pipeline.outputs import write_output

    return write_output(out / "index.html", page)


def run_stability_cli(a) -> int:
    from raycheck.reference.stability import CASES
    from raycheck.tracer.errors import UsageError

    cases = [c.strip().upper() for c in a.cases.split(",")] if a.cases else None
    for c in cases or []:
        if c not in CASES:
            raise UsageError(f"--cases: unknown case {c!r}; known: {', '.join(CASES)}")
    precisions = ("float64", "float32") if a.precision == "both" else (a.precision,)
    from .services.preflight import check_suite

    check_suite(a)  # --json and --report writable, before the cases run (exit 2)
    rec = run_stability(cases=cases, precisions=precisions, fast=a.fast, regimes=bool(a.report or a.json))
    for r in rec["cases"]:
        status = "SKIP" if r["passed"] is None else ("PASS" if r["passed"] else "FAIL")
        extra = r.get("skipped") or ""
        print(f"{r['case']} {r['precision']:<8} {status:<5} {r['error_label'] or 'error'} {_fmt(r['worst_error'])}  "
              f"wrong {r['wrong_outside_band']}  nonfinite {r['nonfinite']}  rays {r['n_rays']}  "
              f"tracer {r['tracer_s']:.2f}s {extra}".rstrip())
    for g in rec["regimes"]:
        parts = []
        for name in ("ours", "povray", "mitsuba"):
            v = g.get(name)
            parts.append(f"{name} " + ("—" if v is None
                                       else f"{v['hit_agreement'] * 100:.1f}%/{v['position_error_rel']:.1g}"))
        ra = g.get("povray_render_agreement")
        parts.append("povray-render " + ("—" if ra is None else f"{ra * 100:.1f}%"))
        print(f"regime {g['regime']:<8} {g['value']:<8g} " + "  ".join(parts))
    s = rec["summary"]
    print(f"{s['passed']} passed, {len(s['failed'])} failed, {s['skipped']} skipped")
    if a.json:
        from .pipeline.outputs import write_output

        write_output(a.json, json.dumps(rec, indent=1))
    if a.report:
        print(f"report: {write_html(rec, a.report)}", file=sys.stderr)
    return s["exit_status"]
