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

import base64
import html as _html
import math
import re
import statistics
from pathlib import Path

__all__ = ["write_html", "render_html", "RENDERER_LABELS"]

RENDERERS = ("ours", "povray", "mitsuba")
RENDERER_LABELS = {"ours": "ours", "povray": "POV-Ray", "mitsuba": "Mitsuba"}
REFERENCES = ("povray", "mitsuba")
STATUS_RANK = {"fail": 0, "error": 0, "skip": 1, "pass": 2}
EXIT_MEANING = {
    0: "every gate passed",
    1: "a gate failed",
    2: "bad input",
    3: "a reference that a gate needs is missing (strict mode)",
}
SERIES_STYLE = {  # colour, marker
    "ours": ("#d62f3a", "circle"),
    "povray": ("#2f6db5", "square"),
    "mitsuba": ("#e08a00", "triangle"),
}
EXTRA_COLOURS = ("#7a4fa8", "#2a9d8f", "#8c6d31", "#c2549b", "#555555")
GROUP_ORDER = ("renders", "diff", "flip", "hits", "shadows", "csg")
GROUP_TITLES = {
    "renders": "Renders",
    "diff": "Difference heat maps",
    "flip": "FLIP error maps",
    "hits": "Hit masks",
    "shadows": "Shadow masks",
    "csg": "CSG silhouettes",
}
MASK_GROUPS = ("hits", "shadows", "csg")
# reference.metrics.heatmap's ramp (viridis samples), for the heat-map legend.
VIRIDIS = ("#440154", "#472c7a", "#3b518b", "#2c718e", "#21908d", "#27ad81", "#5cc863", "#aadc32", "#fde725")
MAGMA = ("#000004", "#1c1044", "#4f127b", "#812581", "#b5367a", "#e55964", "#fb8761", "#fec287", "#fcfdbf")
MAX_IMAGE_BYTES = 64 * 1024 * 1024
_BAD_CHARS = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\x7f\ud800-\udfff]")


# ---------------------------------------------------------------------------
# small helpers
# ---------------------------------------------------------------------------

def esc(x) -> str:
    """HTML-escape anything (None -> ''); control characters become U+FFFD."""
    if x is None:
        return ""
    return _html.escape(_BAD_CHARS.sub("\ufffd", str(x)), quote=True)


def _is_num(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def fmt(x) -> str:
    """A number for people: 4 significant digits, scientific when tiny or huge."""
    if x is None:
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        if math.isnan(x):
            return "NaN"
        if math.isinf(x):
            return "∞" if x > 0 else "−∞"
        if x == 0:
            return "0"
        a = abs(x)
        if 1e-3 <= a < 1e5:
            return f"{x:.4g}"
        m, e = f"{x:.2e}".split("e")
        m = m.rstrip("0").rstrip(".")
        return f"{m}e{int(e)}"
    return str(x)


def _num_attr(x) -> str:
    """A sort key for data-val: a number, or '' (sorted last)."""
    if _is_num(x) and not (isinstance(x, float) and math.isnan(x)):
        return repr(float(x))
    return ""


def _slug(s, i) -> str:
    part = re.sub(r"[^A-Za-z0-9_-]+", "-", str(s))[:60].strip("-")
    return f"s{i}-{part}" if part else f"s{i}"


def _as_list(x):
    return x if isinstance(x, list) else []


def _as_dict(x):
    return x if isinstance(x, dict) else {}


def _status(x) -> str:
    return x if isinstance(x, str) and x else "unknown"


def _badge(status) -> str:
    s = _status(status)
    cls = s if s in STATUS_RANK else "unknown"
    return f'<span class="badge {cls}">{esc(s.upper())}</span>'


def _rlabel(name) -> str:
    return RENDERER_LABELS.get(name, str(name)) if name is not None else ""


def _gate_label(g) -> str:
    name = str(g.get("name") or "?")
    ref = g.get("reference")
    return f"{name}[{ref}]" if ref else name


# ---------------------------------------------------------------------------
# images
# ---------------------------------------------------------------------------

class _Images:
    """Reads images named by the record, only from inside the report folder."""

    def __init__(self, out_dir: Path):
        self.root = out_dir.resolve()
        self.cache: dict[Path, tuple] = {}
        self.inlined = 0

    def load(self, rel):
        """(data_uri, width, height, None) or (None, None, None, why)."""
        if not isinstance(rel, str) or not rel:
            return None, None, None, "the record names no file for it"
        p = Path(rel)
        if p.is_absolute():
            return None, None, None, f"refused: {rel!r} is not a path relative to the report folder"
        try:
            full = (self.root / p).resolve()
        except (OSError, RuntimeError) as e:
            return None, None, None, f"cannot resolve {rel!r}: {e}"
        if full != self.root and self.root not in full.parents:
            return None, None, None, f"refused: {rel!r} points outside the report folder"
        if full in self.cache:
            return self.cache[full]
        res = self._read(full, rel)
        self.cache[full] = res
        return res

    def _read(self, full: Path, rel: str):
        if not full.is_file():
            return None, None, None, f"image file missing: {rel}"
        try:
            size = full.stat().st_size
            if size > MAX_IMAGE_BYTES:
                return None, None, None, f"image too large to inline ({size} bytes): {rel}"
            data = full.read_bytes()
        except OSError as e:
            return None, None, None, f"cannot read {rel}: {e.strerror or e}"
        w = h = None
        if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) >= 24 and data[12:16] == b"IHDR":
            mime = "image/png"
            w, h = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
        elif data[:3] == b"\xff\xd8\xff":
            mime = "image/jpeg"
        elif data[:6] in (b"GIF87a", b"GIF89a"):
            mime = "image/gif"
            w, h = int.from_bytes(data[6:8], "little"), int.from_bytes(data[8:10], "little")
        else:
            return None, None, None, f"not a PNG image: {rel}"
        self.inlined += 1
        return f"data:{mime};base64,{base64.b64encode(data).decode('ascii')}", w, h, None


def _img_tag(uri, w, h, *, alt, attrs="") -> str:
    size = ""
    if w and h:
        size = f' width="{w}" height="{h}" style="--w:{w}"'
    return f'<img class="px" src="{uri}" alt="{esc(alt)}"{size}{attrs}>'


def _placeholder(caption, why, *, key=None, size=(None, None)) -> str:
    k = f' data-key="{esc(key)}"' if key else ""
    w, h = size
    st = f' sized" style="--w:{w};aspect-ratio:{w}/{h}"' if w and h else '"'
    return (f'<figure class="fig missing"{k}><div class="ph{st} role="img" aria-label="{esc(why)}">'
            f'<span>{esc(why)}</span></div><figcaption>{esc(caption)}</figcaption></figure>')


def _image_sort_key(key: str):
    """Renderers in their usual order (ours, POV-Ray, Mitsuba), numbers numerically."""
    out = []
    for p in re.split(r"[_]", key):
        if p in RENDERERS:
            out.append((0, RENDERERS.index(p), ""))
        elif p.isdigit():
            out.append((1, int(p), ""))
        else:
            out.append((2, 0, p))
    return out


def _image_key_label(key: str, prefix: str) -> str:
    rest = key[len(prefix) + 1:] if key.startswith(prefix + "_") else key
    parts = [p for p in rest.split("_") if p]
    out = []
    for p in parts:
        if p in RENDERER_LABELS:
            out.append(("vs " if p != "ours" else "") + _rlabel(p))
        elif p.isdigit():
            out.append({"shadows": "light ", "csg": "object "}.get(prefix, "#") + p)
        else:
            out.append(p)
    return ", ".join(out) or key


# ---------------------------------------------------------------------------
# error against run time (inline SVG, log-log)
# ---------------------------------------------------------------------------

def _series_style(name, idx):
    if name in SERIES_STYLE:
        return SERIES_STYLE[name]
    return EXTRA_COLOURS[idx % len(EXTRA_COLOURS)], "diamond"


def _marker(shape, x, y, r, colour, extra="", inner=""):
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
    lx = ml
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
                         ' class="pt thin"' if thin else ' class="pt"',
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
    faint, agg = [], {}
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

def _kv_table(d, *, depth=0) -> str:
    """A nested dict as a two-column table."""
    if not isinstance(d, dict):
        return esc(fmt(d))
    if not d:
        return '<span class="dim">none</span>'
    rows = []
    for k, v in d.items():
        if isinstance(v, dict) and depth < 4:
            val = _kv_table(v, depth=depth + 1)
        elif isinstance(v, list):
            val = esc(", ".join(fmt(x) if not isinstance(x, (dict, list)) else str(x) for x in v)) or \
                '<span class="dim">none</span>'
        elif v is None:
            val = '<span class="dim">not available</span>'
        else:
            val = esc(fmt(v))
        rows.append(f"<tr><th>{esc(k)}</th><td>{val}</td></tr>")
    return f'<table class="kv">{"".join(rows)}</table>'


def _flatten(d, prefix=()):
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _flatten(v, prefix + (str(k),))
    elif isinstance(d, list) and d and all(_is_num(x) for x in d) and len(d) <= 16:
        yield prefix, ", ".join(fmt(x) for x in d)
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield from _flatten(v, prefix + (str(i),))
    else:
        yield prefix, d


def _compact(v, depth=0) -> str:
    """Nested numbers in one line, each number formatted by ``fmt``."""
    if isinstance(v, dict):
        if depth > 3:
            return "{…}"
        return "{" + ", ".join(f"{k}: {_compact(x, depth + 1)}" for k, x in v.items()) + "}"
    if isinstance(v, (list, tuple)):
        if depth > 3:
            return "[…]"
        return "[" + ", ".join(_compact(x, depth + 1) for x in v) + "]"
    return fmt(v)


def _details_text(details) -> str:
    if not isinstance(details, dict) or not details:
        return ""
    return "; ".join(f"{k} = {_compact(v)}" for k, v in details.items())


# ---------------------------------------------------------------------------
# the page
# ---------------------------------------------------------------------------

def _counts(results):
    scenes = [s for s in _as_list(results.get("scenes")) if isinstance(s, dict)]
    c = {"scenes": len(scenes), "passed": 0, "failed": 0, "skipped": 0,
         "gates": {"pass": 0, "fail": 0, "skip": 0}}
    for s in scenes:
        st = _status(s.get("status"))
        key = {"pass": "passed", "fail": "failed", "skip": "skipped", "error": "failed"}.get(st)
        if key:
            c[key] += 1
        for g in _as_list(s.get("gates")):
            if isinstance(g, dict):
                gs = {"error": "fail"}.get(_status(g.get("status")), _status(g.get("status")))
                if gs in c["gates"]:
                    c["gates"][gs] += 1
    return c


def _verdict(summary, computed):
    ex = summary.get("exit_status")
    failed = summary.get("failed", computed["failed"])
    gfail = _as_dict(summary.get("gates")).get("fail", computed["gates"]["fail"])
    if ex == 0:
        return "pass", "PASS"
    if ex == 1:
        return "fail", "FAIL"
    if ex == 2:
        return "fail", "ERROR"
    if ex == 3:
        return "skip", "INCOMPLETE"
    if (_is_num(failed) and failed) or (_is_num(gfail) and gfail):
        return "fail", "FAIL"
    return "pass", "PASS"


def _scene_flags(sc):
    flags = set()
    st = _status(sc.get("status"))
    if st in ("fail", "error"):
        flags.add("fail")
    elif st == "skip":
        flags.add("skip")
    elif st == "pass":
        flags.add("pass")
    for g in _as_list(sc.get("gates")):
        if isinstance(g, dict):
            gs = _status(g.get("status"))
            if gs in ("fail", "error"):
                flags.add("fail")
            elif gs == "skip":
                flags.add("skip")
    for r in _as_dict(sc.get("references")).values():
        if isinstance(r, dict) and r.get("status") not in (None, "ran"):
            flags.add("skip")
    return flags


def _scene_rank(sc):
    flags = _scene_flags(sc)
    st = _status(sc.get("status"))
    return (STATUS_RANK.get(st, 0) if st in STATUS_RANK else 0, 0 if "fail" in flags else 1)


def _gate_cols(scenes):
    cols, seen = [], {}
    for sc in scenes:
        for g in _as_list(sc.get("gates")):
            if isinstance(g, dict):
                k = (str(g.get("name") or "?"), str(g.get("reference") or ""))
                if k not in seen:
                    seen[k] = len(cols)
                    cols.append((k, g))
    return cols


def _gate_tip(sc, g):
    lines = [f"{sc.get('name', '?')} · {_gate_label(g)}: {_status(g.get('status')).upper()}"]
    if g.get("metric"):
        lines.append(f"metric: {g.get('metric')}")
    lines.append(f"value {fmt(g.get('value'))} · threshold {fmt(g.get('threshold'))}")
    if g.get("why"):
        lines.append(f"why: {g.get('why')}")
    det = _details_text(g.get("details"))
    if det:
        lines.append(det)
    return "\n".join(lines)


def _summary_table(scenes, ids, order, gids):
    cols = _gate_cols(scenes)
    head = ['<th data-type="text" scope="col"><button type="button">Scene</button></th>',
            '<th data-type="rank" scope="col" aria-sort="ascending"><button type="button" '
            'title="failures first">Status</button></th>',
            '<th data-type="text" scope="col"><button type="button">Outlier</button></th>',
            '<th data-type="num" scope="col"><button type="button" title="our tracer\'s wall time">'
            'Ours (s)</button></th>']
    for (name, ref), g in cols:
        tip = f"{name} against {_rlabel(ref)}" if ref else name
        if g.get("metric"):
            tip += f"\nmetric: {g.get('metric')}"
        sub = f"<small>{esc(_rlabel(ref))}</small>" if ref else ""
        head.append(f'<th data-type="rank" scope="col" class="gcol"><button type="button" title="{esc(tip)}">'
                    f'{esc(name)}{sub}</button></th>')
    rows = []
    for pos, i in enumerate(order):
        sc = scenes[i]
        st = _status(sc.get("status"))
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
        for key, _ in cols:
            gl = by.get(key)
            if not gl:
                cells.append('<td class="g none" data-rank="3" data-val="" title="not gated in this scene">'
                             '<span class="dim">–</span></td>')
                continue
            worst = min(gl, key=lambda jg: STATUS_RANK.get(_status(jg[1].get("status")), 0))
            gst = _status(worst[1].get("status"))
            parts = []
            for j, g in gl:
                s = _status(g.get("status"))
                val = (f'<span class="v">{esc(fmt(g.get("value")))}</span>'
                       f'<span class="t">/ {esc(fmt(g.get("threshold")))}</span>') \
                    if s != "skip" or g.get("value") is not None else ""
                parts.append(f'<a class="gc" href="#{gids[(i, j)]}" title="{esc(_gate_tip(sc, g))}">'
                             f'<b>{esc(s.upper())}</b>{val}</a>')
            cls = gst if gst in STATUS_RANK else "fail"
            cells.append(f'<td class="g {cls}" data-rank="{STATUS_RANK.get(gst, 0)}" '
                         f'data-val="{_num_attr(worst[1].get("value"))}">{"".join(parts)}</td>')
        rows.append(f'<tr data-scene="{i}" data-order="{pos}" data-status="{esc(st)}" data-flags="{flags}" '
                    f'data-search="{esc(search)}">{"".join(cells)}</tr>')
    return (f'<div class="tablewrap"><table id="summary" class="summary"><thead><tr>{"".join(head)}</tr></thead>'
            f'<tbody>{"".join(rows)}</tbody></table></div>')


def _outlier_text(outl, st):
    if outl is None or outl == "":
        if st == "skip":
            return "none", "No verdict: the scene was skipped."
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
            return f"{label} ran, but the record has no '{r}' image"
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
        rows.append(f'<tr id="{gids[(i, j)]}" class="st-{esc(st)}"><td>{_badge(st)}</td><td>{esc(g.get("name"))}</td>'
                    f'<td>{esc(_rlabel(g.get("reference")))}</td><td>{esc(g.get("metric"))}</td>'
                    f'<td class="num">{esc(fmt(g.get("value")))}</td>'
                    f'<td class="num">{esc(fmt(g.get("threshold")))}</td>'
                    f'<td>{esc(g.get("why"))}</td><td class="det">{esc(_details_text(g.get("details")))}</td></tr>')
    return ('<table class="gates"><thead><tr><th>status</th><th>gate</th><th>reference</th><th>metric</th>'
            '<th>value</th><th>threshold</th><th>why</th><th>details</th></tr></thead>'
            f'<tbody>{"".join(rows)}</tbody></table>')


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
    st = _status(sc.get("status"))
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
    g = {**computed["gates"], **_as_dict(summary.get("gates"))}
    ex = summary.get("exit_status")
    exs = f'exit status {esc(ex)}' + (f' — {esc(EXIT_MEANING[ex])}' if ex in EXIT_MEANING else "") \
        if ex is not None else "no exit status recorded"
    counts = (f'<span class="c">{esc(fmt(n))} scenes</span>'
              f'<span class="c pass">{esc(fmt(summary.get("passed", computed["passed"])))} passed</span>'
              f'<span class="c fail">{esc(fmt(summary.get("failed", computed["failed"])))} failed</span>'
              f'<span class="c skip">{esc(fmt(summary.get("skipped", computed["skipped"])))} skipped</span>'
              f'<span class="sep">gates:</span>'
              f'<span class="c pass">{esc(fmt(g.get("pass")))} pass</span>'
              f'<span class="c fail">{esc(fmt(g.get("fail")))} fail</span>'
              f'<span class="c skip">{esc(fmt(g.get("skip")))} skip</span>')
    extra = []
    if _is_num(summary.get("seconds")):
        extra.append(f'suite wall time {esc(fmt(float(summary["seconds"])))} s')
    missing = [str(x) for x in _as_list(summary.get("missing_references"))]
    if missing:
        extra.append(f'<b>missing references:</b> {esc(", ".join(missing))}')
    if extra:
        exs += " · " + " · ".join(extra)
    warn = ""
    mism = [k for k in ("scenes", "passed", "failed", "skipped") if k in summary and summary[k] != computed[k]]
    mism += [f"gates.{k}" for k in ("pass", "fail", "skip")
             if k in _as_dict(summary.get("gates")) and summary["gates"][k] != computed["gates"][k]]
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
    items = []
    for i in order:
        sc = scenes[i]
        gl = [(j, g) for j, g in enumerate(_as_list(sc.get("gates")))
              if isinstance(g, dict) and _status(g.get("status")) in ("fail", "error")]
        for j, g in gl:
            items.append(f'<li data-scene="{i}"><a href="#{gids[(i, j)]}">{esc(sc.get("name", "?"))}'
                         f'::{esc(_gate_label(g))}</a> {esc(fmt(g.get("value")))} '
                         f'<span class="dim">/ {esc(fmt(g.get("threshold")))}</span>'
                         f'{" — " + esc(g.get("metric")) if g.get("metric") else ""}'
                         f'{" · outlier: " + esc(sc.get("outlier")) if sc.get("outlier") else ""}</li>')
        if not gl and _status(sc.get("status")) in ("fail", "error"):
            items.append(f'<li data-scene="{i}"><a href="#{ids[i]}">{esc(sc.get("name", "?"))}</a> '
                         'failed without a failing gate (see its section)</li>')
    if not items:
        return ""
    return f'<nav class="failing"><h2>Failing</h2><ul>{"".join(items)}</ul></nav>'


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
    else:
        timing = ('<section id="timing"><h2>Error against run time</h2><p class="dim">No scene recorded '
                  'error-against-time data in this run.</p></section>')

    zoom_opts = "".join(f'<option value="{z}"{" selected" if z == zoom else ""}>{z}×</option>'
                        for z in (1, 2, 3, 4, 6, 8))
    toolbar = (
        '<div class="toolbar" id="toolbar" role="search">'
        '<label>Filter <input id="q" type="search" placeholder="scene name or description" autocomplete="off"></label>'
        '<label>Show <select id="status"><option value="all">all</option><option value="fail">failures</option>'
        '<option value="skip" title="a scene, gate or reference was skipped">skipped</option>'
        '<option value="pass">passed</option>'
        '</select></label>'
        f'<span id="shown" aria-live="polite">showing {len(scenes)} of {len(scenes)} scenes</span>'
        f'<label>Zoom <select id="zoom">{zoom_opts}</select></label>'
        '<label><input id="pixelated" type="checkbox" checked> pixelated</label>'
        '<nav class="jump"><a href="#summary">summary</a> <a href="#timing">timing</a> '
        '<a href="#scenes">scenes</a> <a href="#provenance">provenance</a></nav></div>')
    body = "".join([
        header,
        _failing_links(scenes, ids, order, gids),
        toolbar,
        '<noscript><p class="note">Sorting, filtering and hover-swap need JavaScript; everything is shown.'
        '</p></noscript>',
        '<p id="imgwarn" class="note" hidden></p>',
        '<section id="summary-sec"><h2>Summary</h2><p class="dim">Each cell: status, value / threshold; '
        'hover for the metric and why. Failures first; click a header to sort.</p>',
        _summary_table(scenes, ids, order, gids) if scenes else '<p class="note">The record lists no scenes.</p>',
        '</section>', timing,
        '<div id="scenes">', "".join(_scene_html(scenes[i], i, ids[i], images, gids) for i in order), '</div>',
        _provenance(results),
        f'<footer>{images.inlined} image(s) inlined. Written by raycheck\'s reports.html.</footer>',
    ])
    title = f"raycheck report: {vtext}"
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">'
            f'<title>{esc(title)}</title><style>{_CSS}</style></head>'
            f'<body class="pixelated" style="--zoom:{zoom}" data-verdict="{vcls}">{body}'
            f'<script>{_JS}</script></body></html>\n')


def write_html(results: dict, out_dir, *, keep_images: bool = True) -> Path:
    """Write ``out_dir/index.html`` (self-contained) and return its path.

    With ``keep_images=False`` the ``img/`` folder the images were read from
    is removed afterwards: the page carries them all.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "index.html"
    tmp = out_dir / ".index.html.tmp"
    tmp.write_text(render_html(results, out_dir), encoding="utf-8")
    tmp.replace(path)
    if not keep_images and (out_dir / "img").is_dir():
        import shutil

        shutil.rmtree(out_dir / "img")
    return path


_CSS = r"""
:root{--bg:#fff;--fg:#1d1f23;--dim:#6b7280;--line:#d9dde3;--card:#f6f7f9;--pass:#1e8e3e;--fail:#c5221f;
--skip:#b26a00;--passbg:#e6f4ea;--failbg:#fce8e6;--skipbg:#fef3e0;--link:#1a56c4;color-scheme:light dark}
@media (prefers-color-scheme:dark){:root{--bg:#15171a;--fg:#e4e6ea;--dim:#9aa1ab;--line:#30343a;--card:#1d2024;
--pass:#57c47a;--fail:#ff6b61;--skip:#f0a93b;--passbg:#17301f;--failbg:#3a1b19;--skipbg:#3a2c12;--link:#7fb0ff}}
*{box-sizing:border-box}
body{margin:0;padding:0 1.2rem 2rem;background:var(--bg);color:var(--fg);
font:14px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,"DejaVu Sans",sans-serif}
a{color:var(--link)}code{font:12px ui-monospace,"DejaVu Sans Mono",monospace}
h1{font-size:1.6rem;margin:.2rem 0}h2{font-size:1.25rem;margin:1.6rem 0 .4rem}h3{font-size:1.05rem;margin:1.1rem 0 .3rem}
h4{font-size:.95rem;margin:.6rem 0 .3rem}
.dim{color:var(--dim)}.num{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}
header.verdict{margin:0 -1.2rem;padding:1rem 1.2rem;border-bottom:4px solid var(--line)}
.v-pass{background:var(--passbg);border-color:var(--pass)!important}.v-fail{background:var(--failbg);border-color:var(--fail)!important}
.v-skip{background:var(--skipbg);border-color:var(--skip)!important}
.v-pass .vt{color:var(--pass)}.v-fail .vt{color:var(--fail)}.v-skip .vt{color:var(--skip)}
.counts .c{margin-right:.8rem;font-weight:600}.counts .sep{margin-right:.5rem;color:var(--dim)}
.c.pass{color:var(--pass)}.c.fail{color:var(--fail)}.c.skip{color:var(--skip)}
.exit,.meta{margin:.2rem 0}.meta{color:var(--dim)}
.note{background:var(--skipbg);border-left:4px solid var(--skip);padding:.35rem .6rem;margin:.4rem 0}
.badge{display:inline-block;padding:0 .4em;border-radius:3px;font-size:.8em;font-weight:700;letter-spacing:.03em;
color:#fff;background:var(--dim);vertical-align:.1em}
.badge.pass{background:var(--pass)}.badge.fail{background:var(--fail)}.badge.skip{background:var(--skip)}
.failing ul{margin:.2rem 0;padding-left:1.2rem}.failing li{margin:.1rem 0}
.toolbar{position:sticky;top:0;z-index:5;display:flex;flex-wrap:wrap;gap:.4rem 1rem;align-items:center;
background:var(--bg);border-bottom:1px solid var(--line);padding:.5rem 0;margin-top:.6rem}
.toolbar input[type=search]{width:16rem;padding:.2rem .4rem}.toolbar select{padding:.15rem}
#shown{font-weight:600}.jump{margin-left:auto}.jump a{margin-left:.6rem}
.tablewrap{overflow-x:auto}
table{border-collapse:collapse}th,td{border:1px solid var(--line);padding:.25rem .45rem;vertical-align:top}
thead th{background:var(--card);position:sticky;top:0}
table.summary th button{all:unset;cursor:pointer;display:block;font-weight:700;white-space:nowrap}
table.summary th button small{display:block;font-weight:400;color:var(--dim)}
table.summary th[aria-sort=ascending] button::after{content:" ▲";font-size:.75em}
table.summary th[aria-sort=descending] button::after{content:" ▼";font-size:.75em}
table.summary th button:focus-visible{outline:2px solid var(--link)}
table.summary td:first-child,table.summary th:first-child{position:sticky;left:0;z-index:1;background:var(--bg)}
table.summary thead th:first-child{background:var(--card);z-index:2}
td.g{white-space:nowrap;font-size:.85em}td.g a.gc{display:block;text-decoration:none;color:inherit}
td.g b{margin-right:.35em}td.g .t{color:var(--dim);margin-left:.25em}
td.g.pass{background:var(--passbg)}td.g.pass b{color:var(--pass)}
td.g.fail{background:var(--failbg)}td.g.fail b{color:var(--fail)}
td.g.skip{background:var(--skipbg)}td.g.skip b{color:var(--skip)}
tr[hidden],section[hidden],li[hidden],div[hidden]{display:none}
section.scene{border-top:2px solid var(--line);margin-top:1.6rem}
section.scene.st-fail{border-top-color:var(--fail)}
.scene h2 .anchor{font-size:.8em;text-decoration:none;color:var(--dim)}
.file{color:var(--dim);font:12px ui-monospace,"DejaVu Sans Mono",monospace;margin:0}
.outlier{padding:.3rem .6rem;border-left:4px solid var(--line);background:var(--card)}
.o-fail{border-color:var(--fail)}.o-skip{border-color:var(--skip)}.o-pass{border-color:var(--pass)}
.groups{display:flex;flex-wrap:wrap;gap:0 2rem;align-items:flex-start}.group.wide{flex-basis:100%}
.figs{display:flex;flex-wrap:wrap;gap:.8rem;align-items:flex-start}
.fig{margin:0;display:inline-flex;flex-direction:column;max-width:100%}
.fig img,.fig canvas{display:block;width:calc(var(--w,256) * var(--zoom,1) * 1px);height:auto;max-width:100%;
background:repeating-conic-gradient(#ccc 0 25%,#eee 0 50%) 0 0/16px 16px;border:1px solid var(--line)}
body.pixelated img.px{image-rendering:pixelated}
.fig figcaption{font-size:.85em;color:var(--dim);margin-top:.15rem;width:0;min-width:100%}
.fig.live{min-width:14rem}.fig.live input{width:6rem;vertical-align:middle}.fig.live output{display:block}
.fig.swap{cursor:pointer;outline:none}.fig.swap:focus-visible img{outline:3px solid var(--link)}
.fig.swap.swapped img{outline:3px solid var(--fail)}.fig.swap.swapped .cur{color:var(--fail);font-weight:700}
.fig.swap.pinned .hint::after{content:" (pinned; click to release)"}
.ph{display:flex;align-items:center;justify-content:center;text-align:center;min-width:10rem;min-height:6rem;
width:14rem;max-width:100%;padding:.6rem;border:1px dashed var(--dim);background:var(--card);color:var(--dim);font-size:.85em}
.legend{font-size:.85em;margin:.1rem 0 .35rem}.sw{display:inline-block;width:.9em;height:.9em;
border:1px solid var(--line);vertical-align:-.1em;margin:0 .25em 0 .6em}
.ramp{display:inline-block;width:8rem;height:.8em;vertical-align:-.05em;border:1px solid var(--line)}
td.det{font-size:.8em;color:var(--dim);max-width:28rem}
tr.st-fail td{background:var(--failbg)}
.cols{display:flex;flex-wrap:wrap;gap:0 2.5rem}.cols>div{flex:1 1 22rem}
ul.plan{margin:.2rem 0;padding-left:1.2rem}ul.plan .src{color:var(--dim);font-size:.85em}
table.refs ul{margin:0;padding-left:1rem}
.timings .tm{margin-right:1rem}
table.kv th{text-align:left;font-weight:600;background:var(--card)}table.kv table.kv{margin:-.1rem 0}
details.metrics{margin-top:.6rem}details.metrics summary{cursor:pointer;font-weight:600}
table.mt td:first-child{font:12px ui-monospace,"DejaVu Sans Mono",monospace}
.plotfig{margin:.4rem 0;display:inline-block;max-width:100%}.plotfig figcaption{font-size:.8em;color:var(--dim);max-width:640px}
svg.plot{max-width:100%;height:auto;font:11px system-ui,"DejaVu Sans",sans-serif}
svg.plot .pbg{fill:var(--card);stroke:var(--line)}svg.plot .gmaj{stroke:var(--line)}
svg.plot .gmin{stroke:var(--line);stroke-opacity:.45}svg.plot text{fill:var(--fg)}
svg.plot .tick,svg.plot .dim{fill:var(--dim)}svg.plot .ptitle{font-weight:700;font-size:12px}
svg.plot .sline{fill:none;stroke-width:1.8}svg.plot .sline.thin{stroke-width:.8;stroke-opacity:.35}
svg.plot .pt.thin{opacity:.45}svg.plot .plab{font-size:10px;font-weight:600}svg.plot a:hover .pt{opacity:1}
.mults{display:flex;flex-wrap:wrap;gap:.6rem}.mult{display:flex;flex-direction:column}
.ph.sized{width:calc(var(--w) * var(--zoom,1) * 1px)}.plotph{min-height:4rem;width:auto;max-width:32rem}
footer{margin-top:2rem;color:var(--dim);font-size:.85em}
"""

_JS = r"""
(function(){
'use strict';
var $=function(s,r){return (r||document).querySelector(s)};
var $$=function(s,r){return Array.prototype.slice.call((r||document).querySelectorAll(s))};
var table=$('#summary'), tbody=table&&table.tBodies[0];
var q=$('#q'), st=$('#status'), shown=$('#shown');
var sortCol=-1, sortDir=1;
function cellKey(row,col,type){
  var c=row.cells[col]; if(!c) return '';
  if(type==='text') return (c.getAttribute('data-sort')||c.textContent).toLowerCase();
  var v=parseFloat(c.getAttribute('data-val')); if(isNaN(v)) v=Infinity;
  if(type==='num') return [v];
  var r=parseFloat(c.getAttribute('data-rank')); if(isNaN(r)) r=9;
  return [r,v];
}
function cmp(a,b){
  if(typeof a==='string') return a<b?-1:a>b?1:0;
  for(var i=0;i<a.length;i++){ if(a[i]<b[i]) return -1; if(a[i]>b[i]) return 1; }
  return 0;
}
function sortBy(col,dir){
  if(!tbody) return;
  var ths=table.tHead.rows[0].cells, th=ths[col]; if(!th) return;
  var type=th.getAttribute('data-type')||'text';
  var rows=Array.prototype.slice.call(tbody.rows);
  rows.sort(function(a,b){
    var ka=cellKey(a,col,type), kb=cellKey(b,col,type);
    // unknown values stay last in both directions
    if(type!=='text'){var ia=ka[ka.length-1]===Infinity&&(type==='num'||ka[0]>=3),
      ib=kb[kb.length-1]===Infinity&&(type==='num'||kb[0]>=3); if(ia!==ib) return ia?1:-1;}
    return cmp(ka,kb)*dir || (+a.getAttribute('data-order'))-(+b.getAttribute('data-order'));
  });
  rows.forEach(function(r){tbody.appendChild(r)});
  for(var i=0;i<ths.length;i++) ths[i].setAttribute('aria-sort', i===col?(dir>0?'ascending':'descending'):'none');
  sortCol=col; sortDir=dir; save();
}
if(table){
  $$('thead th',table).forEach(function(th,i){
    var b=$('button',th); if(!b) return;
    b.addEventListener('click',function(){ sortBy(i, sortCol===i ? -sortDir : 1); });
  });
}
function matches(el,want){
  if(want==='all') return true;
  var flags=(el.getAttribute('data-flags')||'').split(' ');
  return flags.indexOf(want)>=0;
}
function applyFilter(){
  var text=(q&&q.value||'').trim().toLowerCase(), want=st?st.value:'all';
  var vis={}, n=0, m=0;
  $$('#summary tbody tr, section.scene').forEach(function(el){
    var i=el.getAttribute('data-scene');
    if(!(i in vis)){
      var ok=(!text||(el.getAttribute('data-search')||'').indexOf(text)>=0)&&matches(el,want);
      vis[i]=ok; m++; if(ok) n++;
    }
  });
  $$('[data-scene]').forEach(function(el){ el.hidden=!vis[el.getAttribute('data-scene')]; });
  if(shown) shown.textContent='showing '+n+' of '+m+' scenes';
  document.body.setAttribute('data-shown', n);
  save();
}
var restoring=false;
function save(){
  if(restoring||!history.replaceState) return;
  var p=[];
  if(q&&q.value) p.push('q='+encodeURIComponent(q.value));
  if(st&&st.value!=='all') p.push('status='+encodeURIComponent(st.value));
  if(sortCol>=0) p.push('sort='+sortCol+'&dir='+(sortDir>0?'asc':'desc'));
  var h=p.length?'#'+p.join('&'):'';
  if(h||location.hash.indexOf('=')>=0) history.replaceState(null,'',location.pathname+location.search+h);
}
function restore(){
  var h=location.hash.slice(1); if(h.indexOf('=')<0) return;
  restoring=true;
  h.split('&').forEach(function(kv){
    var i=kv.indexOf('='), k=kv.slice(0,i), v=decodeURIComponent(kv.slice(i+1));
    if(k==='q'&&q) q.value=v;
    if(k==='status'&&st&&$('option[value="'+v.replace(/[^a-z]/g,'')+'"]',st)) st.value=v;
  });
  var m=/(?:^|&)sort=(\d+)/.exec(h), d=/(?:^|&)dir=desc/.test(h)?-1:1;
  if(m) sortBy(+m[1],d);
  restoring=false;
}
if(q) q.addEventListener('input',applyFilter);
if(st) st.addEventListener('change',applyFilter);
var zoom=$('#zoom'); if(zoom) zoom.addEventListener('change',function(){document.body.style.setProperty('--zoom',zoom.value)});
var px=$('#pixelated'); if(px) px.addEventListener('change',function(){document.body.classList.toggle('pixelated',px.checked)});
// hover, focus or click a reference image: show ours in its place
$$('figure.swap').forEach(function(fig){
  var img=$('img',fig), ours=document.getElementById(img.getAttribute('data-swap'));
  if(!ours) return;
  var orig=img.src, label=img.getAttribute('data-label'), cur=$('.cur',fig), pinned=false;
  function show(o){
    img.src=o?ours.src:orig; fig.classList.toggle('swapped',o);
    if(cur) cur.textContent=o?('ours (in place of '+label+')'):label;
  }
  fig.addEventListener('mouseenter',function(){show(true)});
  fig.addEventListener('mouseleave',function(){if(!pinned) show(false)});
  fig.addEventListener('focus',function(){show(true)});
  fig.addEventListener('blur',function(){pinned=false;fig.classList.remove('pinned');show(false)});
  fig.addEventListener('click',function(){pinned=!pinned;fig.classList.toggle('pinned',pinned);show(pinned)});
  fig.addEventListener('keydown',function(e){if(e.key===' '||e.key==='Enter'){e.preventDefault();
    pinned=!pinned;fig.classList.toggle('pinned',pinned);show(pinned);}});
});
// live difference: pixels of ours and a reference that differ by more than a threshold
function liveDiff(fig){
  var a=document.getElementById(fig.getAttribute('data-a')), b=document.getElementById(fig.getAttribute('data-b'));
  var cv=$('canvas',fig), range=$('input',fig), thr=$('.thr',fig), res=$('.res',fig);
  if(!a||!b||!cv||!range||!res) return;
  var ia=new Image(), ib=new Image(), n=0, da=null, db=null, w=0, h=0;
  function fail(msg){res.textContent=msg; fig.setAttribute('data-over','error');}
  function ready(){
    if(++n<2) return;
    w=ia.naturalWidth; h=ia.naturalHeight;
    if(!w||w!==ib.naturalWidth||h!==ib.naturalHeight){
      fail('cannot compare: the sizes differ ('+w+'×'+h+' and '+ib.naturalWidth+'×'+ib.naturalHeight+')'); return;}
    try{
      var c=document.createElement('canvas'); c.width=w; c.height=h; var x=c.getContext('2d');
      x.drawImage(ia,0,0); da=x.getImageData(0,0,w,h).data;
      x.clearRect(0,0,w,h); x.drawImage(ib,0,0); db=x.getImageData(0,0,w,h).data;
    }catch(e){fail('this browser does not let the page read the pixels'); return;}
    cv.width=w; cv.height=h; draw();
  }
  function draw(){
    var t=+range.value, ctx=cv.getContext('2d'), out=ctx.createImageData(w,h), o=out.data, over=0, mx=0;
    if(thr) thr.textContent=t;
    for(var i=0;i<da.length;i+=4){
      var d=Math.max(Math.abs(da[i]-db[i]),Math.abs(da[i+1]-db[i+1]),Math.abs(da[i+2]-db[i+2]),Math.abs(da[i+3]-db[i+3]));
      if(d>mx) mx=d;
      if(d>t){over++; o[i]=255; o[i+1]=0; o[i+2]=255;}
      else{var g=(da[i]*0.3+da[i+1]*0.59+da[i+2]*0.11)*0.45; o[i]=o[i+1]=o[i+2]=g;}
      o[i+3]=255;
    }
    ctx.putImageData(out,0,0);
    var pct=100*over/(w*h);
    res.textContent=over+' of '+(w*h)+' pixels over ('+(over&&pct<0.1?pct.toPrecision(2):pct.toFixed(1))+
      '%), max difference '+mx+'/255';
    fig.setAttribute('data-over',over); fig.setAttribute('data-max',mx);
  }
  ia.onload=ib.onload=ready;
  ia.onerror=ib.onerror=function(){fail('an image could not be decoded')};
  ia.src=a.getAttribute('src'); ib.src=b.getAttribute('src');  // read before any hover-swap
  range.addEventListener('input',function(){if(da) draw();});
}
$$('figure.live').forEach(liveDiff);
restore(); applyFilter();
document.documentElement.setAttribute('data-js','ready');
// self-check: every image decoded?
window.addEventListener('load',function(){
  var imgs=document.images, ok=0;
  for(var i=0;i<imgs.length;i++){
    var good=imgs[i].complete&&imgs[i].naturalWidth>0;
    imgs[i].setAttribute('data-loaded',good?'1':'0'); if(good) ok++;
  }
  document.body.setAttribute('data-images-loaded',ok);
  document.body.setAttribute('data-images-total',imgs.length);
  if(ok<imgs.length){var w=$('#imgwarn'); if(w){w.hidden=false;
    w.textContent=(imgs.length-ok)+' of '+imgs.length+' images could not be decoded by this browser.';}}
});
})();
"""
