"""The HTML report's SVG plots: error against run time, per scene and combined (log-log)."""

from __future__ import annotations

import math
import statistics

from .html_common import EXTRA_COLOURS, RENDERERS, SERIES_STYLE, _as_list, _is_num, _rlabel, esc, fmt


def _series_style(name, idx):
    if name in SERIES_STYLE:
        return SERIES_STYLE[name]
    return EXTRA_COLOURS[idx % len(EXTRA_COLOURS)], "diamond"


def _marker(shape, x, y, r, colour, *, extra="", inner=""):
    if shape == "square":
        tag, geo = "rect", f'x="{x - r:.1f}" y="{y - r:.1f}" width="{2 * r:.1f}" height="{2 * r:.1f}"'
    elif shape == "triangle":
        tag = "polygon"
        geo = (f'points="{x:.1f},{y - r * 1.2:.1f} {x - r * 1.1:.1f},{y + r * 0.8:.1f} '
               f'{x + r * 1.1:.1f},{y + r * 0.8:.1f}"')
    elif shape == "diamond":
        tag = "polygon"
        geo = f'points="{x:.1f},{y - r * 1.2:.1f} {x + r:.1f},{y:.1f} {x:.1f},{y + r * 1.2:.1f} {x - r:.1f},{y:.1f}"'
    else:
        tag, geo = "circle", f'cx="{x:.1f}" cy="{y:.1f}" r="{r:.1f}"'
    if inner:
        return f'<{tag} {geo} fill="{colour}"{extra}>{inner}</{tag}>'
    return f'<{tag} {geo} fill="{colour}"{extra}/>'


def _log_range(values):
    lo, hi = min(values), max(values)
    a, b = math.log10(lo), math.log10(hi)
    span = b - a
    pad = max(span * 0.08, 0.12)
    return a - pad, b + pad


def _log_ticks(a, b):
    """Major tick values in [10^a, 10^b]: decades, or 1-2-5 steps within a short range."""
    ks = range(math.floor(a), math.ceil(b) + 1)
    decades = [10.0 ** k for k in ks if a <= k <= b]
    if len(decades) >= 2:
        step = max(1, math.ceil(len(decades) / 7))
        return decades[::step], True
    ticks = [m * 10.0 ** k for k in range(math.floor(a) - 1, math.ceil(b) + 1) for m in (1, 2, 5)
             if a <= math.log10(m * 10.0 ** k) <= b]
    if len(ticks) < 2:
        ticks = [10 ** a, 10 ** ((a + b) / 2), 10 ** b]
    return ticks, False


def _samples_key(s):
    return (0, float(s)) if _is_num(s) else (1, str(s))


def _svg_plot(series, *, title, width=520, height=330, labels=True, note="", faint=None, show_title=True) -> str:
    """A log-log plot. ``series``: [(name, [point])], point = dict(x, y, label, tip, href).

    ``faint``: optional [(name, [point])] drawn thin and light under the main series.
    """
    faint = faint or []
    pts_all = [p for _, pts in list(series) + list(faint) for p in pts]
    good = [p for p in pts_all if _is_num(p["x"]) and _is_num(p["y"]) and p["x"] > 0 and p["y"] > 0
            and math.isfinite(p["x"]) and math.isfinite(p["y"])]
    dropped = len(pts_all) - len(good)
    good_ids = {id(p) for p in good}
    if not good:
        why = "no point has a positive, finite time and error, so nothing can be drawn on log axes"
        return f'<div class="ph plotph"><span>{esc(title)}: {esc(why)}</span></div>'
    ml, mr, mt, mb = 62, 14, 40, 42
    pw, ph = width - ml - mr, height - mt - mb
    xa, xb = _log_range([p["x"] for p in good])
    ya, yb = _log_range([p["y"] for p in good])

    def X(v):
        return ml + (math.log10(v) - xa) / (xb - xa) * pw

    def Y(v):
        return mt + ph - (math.log10(v) - ya) / (yb - ya) * ph

    out = [f'<svg class="plot" xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {width} {height}" '
           f'width="{width}" height="{height}" role="img" aria-label="{esc(title)}">',
           f'<title>{esc(title)}</title>',
           f'<rect class="pbg" x="{ml}" y="{mt}" width="{pw}" height="{ph}"/>']
    # grid and ticks
    for axis, (lo, hi) in (("x", (xa, xb)), ("y", (ya, yb))):
        ticks, decades = _log_ticks(lo, hi)
        if decades and hi - lo <= 6:
            for k in range(math.floor(lo), math.ceil(hi) + 1):
                for m in range(2, 10):
                    v = m * 10.0 ** k
                    if lo <= math.log10(v) <= hi:
                        if axis == "x":
                            out.append(f'<line class="gmin" x1="{X(v):.1f}" x2="{X(v):.1f}" y1="{mt}" y2="{mt + ph}"/>')
                        else:
                            out.append(f'<line class="gmin" x1="{ml}" x2="{ml + pw}" y1="{Y(v):.1f}" y2="{Y(v):.1f}"/>')
        for v in ticks:
            if axis == "x":
                x = X(v)
                out.append(f'<line class="gmaj" x1="{x:.1f}" x2="{x:.1f}" y1="{mt}" y2="{mt + ph}"/>')
                out.append(f'<text class="tick" x="{x:.1f}" y="{mt + ph + 14}" text-anchor="middle">'
                           f'{esc(fmt(v))}</text>')
            else:
                y = Y(v)
                out.append(f'<line class="gmaj" x1="{ml}" x2="{ml + pw}" y1="{y:.1f}" y2="{y:.1f}"/>')
                out.append(f'<text class="tick" x="{ml - 5}" y="{y + 3.5:.1f}" text-anchor="end">{esc(fmt(v))}</text>')
    out.append(f'<text class="axl" x="{ml + pw / 2:.1f}" y="{height - 8}" text-anchor="middle">'
               'wall time (s, log)</text>')
    out.append(f'<text class="axl" transform="translate(13 {mt + ph / 2:.1f}) rotate(-90)" '
               'text-anchor="middle">error (log)</text>')
    if show_title:
        out.append(f'<text class="ptitle" x="{ml}" y="15">{esc(title)}</text>')
    # legend
    lx: float = ml
    names = []
    for name, _ in list(series) + list(faint):
        if name not in names:
            names.append(name)
    for i, name in enumerate(names):
        colour, shape = _series_style(name, i)
        out.append(_marker(shape, lx + 5, 29, 4, colour))
        label = _rlabel(name)
        out.append(f'<text class="leg" x="{lx + 13}" y="32.5">{esc(label)}</text>')
        lx += 22 + 6.5 * len(label)
    if labels:
        out.append(f'<text class="leg dim" x="{ml + pw}" y="32.5" text-anchor="end">labels: samples</text>')

    def draw(name, pts, idx, *, thin):
        colour, shape = _series_style(name, idx)
        ok = [p for p in pts if id(p) in good_ids]
        if len(ok) >= 2:
            path = " ".join(f"{X(p['x']):.1f},{Y(p['y']):.1f}" for p in ok)
            out.append(f'<polyline class="{"sline thin" if thin else "sline"}" points="{path}" stroke="{colour}"/>')
        for p in ok:
            x, y = X(p["x"]), Y(p["y"])
            mk = _marker(shape, x, y, 2.6 if thin else 4, colour,
                         extra=' class="pt thin"' if thin else ' class="pt"',
                         inner=f"<title>{esc(p.get('tip', ''))}</title>")
            if p.get("href"):
                mk = f'<a href="{esc(p["href"])}">{mk}</a>'
            out.append(mk)
            if labels and not thin and p.get("label") not in (None, ""):
                out.append(f'<text class="plab" x="{x + 5:.1f}" y="{y - 5:.1f}" fill="{colour}">'
                           f'{esc(p["label"])}</text>')

    for name, pts in faint:
        draw(name, pts, names.index(name), thin=True)
    for name, pts in series:
        draw(name, pts, names.index(name), thin=False)
    out.append("</svg>")
    notes = []
    if dropped:
        notes.append(f"{dropped} point(s) with a zero, negative or non-finite time or error are not drawn")
    if note:
        notes.append(note)
    cap = f'<figcaption>{esc("; ".join(notes))}</figcaption>' if notes else ""
    return f'<figure class="plotfig">{"".join(out)}{cap}</figure>'


def _evt_points(scene):
    """{renderer: [point]} from a scene's error_vs_time rows."""
    by = {}
    for row in _as_list(scene.get("error_vs_time")):
        if not isinstance(row, dict):
            continue
        r = str(row.get("renderer") or "?")
        s, t, e = row.get("samples"), row.get("seconds"), row.get("error")
        tip = (f"{scene.get('name', '?')} · {_rlabel(r)} · samples {fmt(s)}\n"
               f"time {fmt(t)} s · error {fmt(e)}")
        by.setdefault(r, []).append({"x": t, "y": e, "label": fmt(s) if s is not None else "",
                                     "samples": s, "tip": tip})
    for pts in by.values():
        pts.sort(key=lambda p: (_samples_key(p["samples"]), p["x"] if _is_num(p["x"]) else 0))
    return by


def _ordered(by):
    names = [r for r in RENDERERS if r in by] + sorted(r for r in by if r not in RENDERERS)
    return [(r, by[r]) for r in names]


def _combined_plot(scenes, ids) -> str:
    """Every scene thin; bold, per renderer, the geometric mean over its scenes at the sample
    counts that all of them have (so each bold point averages the same scenes)."""
    faint: list = []
    agg: dict = {}
    for i, sc in enumerate(scenes):
        for r, pts in _evt_points(sc).items():
            for p in pts:
                p["href"] = f"#{ids[i]}"
            faint.append((r, pts))
            per = agg.setdefault(r, {}).setdefault(i, {})
            for p in pts:
                if _is_num(p["x"]) and _is_num(p["y"]) and p["x"] > 0 and p["y"] > 0 \
                        and math.isfinite(p["x"]) and math.isfinite(p["y"]):
                    per.setdefault(p["samples"] if p["samples"] is not None else "?", (p["x"], p["y"]))
    if not faint:
        return ""
    bold, notes = {}, []
    for r, by_scene in agg.items():
        by_scene = {i: d for i, d in by_scene.items() if d}
        if not by_scene:
            continue
        common = set.intersection(*(set(d) for d in by_scene.values()))
        if not common:
            continue
        pts = []
        for s in sorted(common, key=_samples_key):
            xs = [d[s][0] for d in by_scene.values()]
            ys = [d[s][1] for d in by_scene.values()]
            gx, gy = statistics.geometric_mean(xs), statistics.geometric_mean(ys)
            pts.append({"x": gx, "y": gy, "label": fmt(s), "samples": s,
                        "tip": f"{_rlabel(r)} · samples {fmt(s)}: geometric mean over {len(xs)} scene(s)\n"
                               f"time {fmt(gx)} s · error {fmt(gy)}"})
        bold[r] = pts
        notes.append(f"{_rlabel(r)}: {len(by_scene)} scene{'s' if len(by_scene) != 1 else ''}")
    note = "thin: one line per scene and renderer (click a point to open its scene)"
    if bold:
        note += ("; bold: geometric mean over the scenes, at the sample counts all of them have ("
                 + ", ".join(notes) + ")")
    return _svg_plot(_ordered(bold), faint=[(r, p) for r, p in faint], title="All scenes",
                     width=640, height=400, note=note)


# ---------------------------------------------------------------------------
# tables
# ---------------------------------------------------------------------------

