"""Shared pieces of the HTML report: escaping and number formatting, status badges, the image reader.

Images are read only from inside the report folder and only when they are PNG (or JPEG/GIF) files.
"""

from __future__ import annotations

import base64
import html as _html
import math
import re
from pathlib import Path

RENDERERS = ("ours", "povray", "mitsuba")
RENDERER_LABELS = {"ours": "ours", "povray": "POV-Ray", "mitsuba": "Mitsuba"}
REFERENCES = ("povray", "mitsuba")
STATUS_RANK = {"fail": 0, "error": 0, "incomplete": 1, "skip": 2, "not_supported": 2, "pass": 3}
VERDICT_CLASS = {"PASS": "pass", "FAIL": "fail", "INCOMPLETE": "incomplete", "ERROR": "error",
                 "NOT SUPPORTED": "not_supported"}
EXIT_MEANING = {
    0: "everything passed (or is not supported by the tracer)",
    1: "a gate failed",
    2: "bad input",
    3: "incomplete or error: a needed comparison could not run, or a renderer crashed",
}
SERIES_STYLE = {  # colour, marker
    "ours": ("#d62f3a", "circle"),
    "povray": ("#2f6db5", "square"),
    "mitsuba": ("#e08a00", "triangle"),
}
EXTRA_COLOURS = ("#7a4fa8", "#2a9d8f", "#8c6d31", "#c2549b", "#555555")
GROUP_ORDER = ("renders", "crop", "diff", "flip", "hits", "shadows", "csg")
GROUP_TITLES = {
    "renders": "Renders",
    "crop": "Crops at the worst pixels of failing gates",
    "diff": "Difference heat maps",
    "flip": "FLIP error maps",
    "hits": "Hit masks",
    "shadows": "Shadow masks",
    "csg": "CSG silhouettes",
    "reshade": "Re-shaded under the likely shading convention: the tracer, the reference, the alternative",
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
    return f'<span class="badge {cls}">{esc(s.upper().replace("_", " "))}</span>'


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


