"""History: every run's gate values, appended to a local SQLite store, and sparklines of them.

``raycheck suite --history DIR`` (or ``raycheck history DIR --add results.json``)
appends one run to ``DIR/history.sqlite``. SQLite comes with Python, is one
file that a CI job can cache or upload between runs, takes concurrent readers
and serialises writers with a lock, and answers "the last N runs of scene X"
with one query; a JSON-lines file would do for appending but not for that.

Tables::

    runs(id, created, command, raycheck, povray, mitsuba, tracer, exit_status)
    scenes(run_id, scene, status, seconds)
    gates(run_id, scene, gate, reference, status, value, threshold)

The report's history section draws each scene's key metrics over the last
runs as small inline SVG sparklines (no script, no external file).
"""

from __future__ import annotations

import html
import math
import sqlite3
from contextlib import closing
from pathlib import Path

from raycheck.tracer.errors import UsageError

from .baseline import provenance_of

__all__ = ["DB_NAME", "KEY_GATES", "append", "series", "sparkline_svg", "history_section", "text_table",
           "add_to_report"]

DB_NAME = "history.sqlite"
KEY_GATES = ("hits", "positions", "normals", "shadows", "csg", "shading")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (id INTEGER PRIMARY KEY AUTOINCREMENT, created TEXT, command TEXT,
    raycheck TEXT, povray TEXT, mitsuba TEXT, tracer TEXT, exit_status INTEGER);
CREATE TABLE IF NOT EXISTS scenes (run_id INTEGER REFERENCES runs(id), scene TEXT, status TEXT, seconds REAL);
CREATE TABLE IF NOT EXISTS gates (run_id INTEGER REFERENCES runs(id), scene TEXT, gate TEXT, reference TEXT,
    status TEXT, value REAL, threshold REAL);
CREATE INDEX IF NOT EXISTS gates_scene ON gates(scene, run_id);
"""


def _db(path) -> Path:
    p = Path(path)
    if p.suffix in (".sqlite", ".db"):
        return p
    return p / DB_NAME


def _connect(path, *, create: bool) -> sqlite3.Connection:
    db = _db(path)
    if not create and not db.exists():
        raise UsageError(f"{db}: no history yet; add a run with 'raycheck suite --history {path}' or "
                         f"'raycheck history {path} --add results.json'")
    db.parent.mkdir(parents=True, exist_ok=True)
    con = sqlite3.connect(db, timeout=30)
    con.executescript(_SCHEMA)
    return con


def _num(v):
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def append(path, results: dict) -> int:
    """Append one run (a results record) to the store at ``path``; returns its run id."""
    prov = provenance_of(results)
    with closing(_connect(path, create=True)) as con, con:
        cur = con.execute("INSERT INTO runs (created, command, raycheck, povray, mitsuba, tracer, exit_status) "
                          "VALUES (?, ?, ?, ?, ?, ?, ?)",
                          (results.get("created"), results.get("command"), prov["raycheck"], prov["povray"],
                           prov["mitsuba"], prov["tracer"], (results.get("summary") or {}).get("exit_status")))
        run = cur.lastrowid
        for s in results.get("scenes", []):
            secs = sum(v for v in (s.get("timings") or {}).values() if isinstance(v, (int, float)))
            con.execute("INSERT INTO scenes VALUES (?, ?, ?, ?)", (run, s["name"], s.get("status"), secs))
            con.executemany("INSERT INTO gates VALUES (?, ?, ?, ?, ?, ?, ?)",
                            [(run, s["name"], g.get("name"), g.get("reference") or "", g.get("status"),
                              _num(g.get("value")), _num(g.get("threshold")))
                             for g in s.get("gates", []) if isinstance(g, dict)])
    return int(run)  # type: ignore[arg-type]  # lastrowid is set after an INSERT


def series(path, *, last: int = 20, scenes: list[str] | None = None) -> dict:
    """``{scene: {"gate[ref]": [(run_id, created, value or None, status), ...]}}`` over the last runs, oldest first."""
    with closing(_connect(path, create=False)) as con:
        ids = [r[0] for r in con.execute("SELECT id FROM runs ORDER BY id DESC LIMIT ?", (int(last),))]
        if not ids:
            return {}
        marks = ",".join("?" * len(ids))
        rows = con.execute(f"SELECT g.scene, g.gate, g.reference, g.run_id, r.created, g.value, g.status "
                           f"FROM gates g JOIN runs r ON r.id = g.run_id WHERE g.run_id IN ({marks}) "
                           f"ORDER BY g.run_id", ids).fetchall()
    out: dict[str, dict[str, list]] = {}
    for scene, gate, ref, run, created, value, status in rows:
        if scenes is not None and scene not in scenes:
            continue
        key = f"{gate}[{ref}]" if ref else gate
        out.setdefault(scene, {}).setdefault(key, []).append((run, created, value, status))
    return out


def sparkline_svg(values: list, *, width: int = 96, height: int = 22, statuses: list | None = None,
                  title: str = "") -> str:
    """A tiny line of ``values`` (None: a gap); failed points in red, the last point marked."""
    pts = [(i, v) for i, v in enumerate(values) if v is not None]
    esc = html.escape
    if not pts:
        return f'<svg class="spark" width="{width}" height="{height}" role="img"><title>{esc(title)}: no values' \
               f'</title></svg>'
    lo = min(v for _, v in pts)
    hi = max(v for _, v in pts)
    n = max(len(values) - 1, 1)

    def xy(i, v):
        x = 2 + (width - 4) * i / n
        y = height / 2 if hi == lo else (height - 3) - (height - 6) * (v - lo) / (hi - lo)
        return x, y

    line = " ".join(f"{x:.1f},{y:.1f}" for x, y in (xy(i, v) for i, v in pts))
    marks = []
    for i, v in pts:
        st = statuses[i] if statuses and i < len(statuses) else None
        if st == "fail" or i == pts[-1][0]:
            x, y = xy(i, v)
            marks.append(f'<circle cx="{x:.1f}" cy="{y:.1f}" r="2" fill="{"#c0392b" if st == "fail" else "#333"}"/>')
    tip = f"{title}: " + ", ".join("-" if v is None else f"{v:.3g}" for v in values)
    return (f'<svg class="spark" width="{width}" height="{height}" viewBox="0 0 {width} {height}" role="img">'
            f'<title>{esc(tip)}</title><polyline fill="none" stroke="#2c6fbb" stroke-width="1.2" points="{line}"/>'
            + "".join(marks) + "</svg>")


def _key_metrics(per_gate: dict) -> list[str]:
    keys = [k for k in per_gate if k.split("[")[0] in KEY_GATES and any(p[2] is not None for p in per_gate[k])]
    return sorted(keys, key=lambda k: (KEY_GATES.index(k.split("[")[0]), k))


def history_section(hist: dict, *, runs: int | None = None) -> str:
    """The report's history section: one row per scene, a sparkline per key metric."""
    if not hist:
        return ""
    esc = html.escape
    rows = []
    for scene in sorted(hist):
        cells = []
        for key in _key_metrics(hist[scene]):
            pts = hist[scene][key]
            vals = [p[2] for p in pts]
            last = "-" if vals[-1] is None else f"{vals[-1]:.3g}"
            cells.append(f'<span class="spark-cell"><span class="spark-key">{esc(key)}</span>'
                         f'{sparkline_svg(vals, statuses=[p[3] for p in pts], title=f"{scene} {key}")}'
                         f'<span class="spark-last">{esc(last)}</span></span>')
        rows.append(f"<tr><th>{esc(scene)}</th><td>{''.join(cells)}</td></tr>")
    n = f" over the last {runs} runs" if runs else ""
    return ("<section id=\"history\"><h2>History</h2>"
            f"<p>Each scene's key gate values{n}, oldest left; red points failed, the last value at the right.</p>"
            "<style>#history .spark-cell{display:inline-flex;align-items:center;gap:4px;margin:2px 10px 2px 0;"
            "font-size:12px}#history .spark-key{color:#555}#history th{text-align:left;padding-right:12px;"
            "font-weight:normal;white-space:nowrap}</style>"
            f"<table>{''.join(rows)}</table></section>")


def add_to_report(index_html: Path, section: str) -> bool:
    """Insert ``section`` into a written report page, before ``</body>`` (replacing an older one)."""
    p = Path(index_html)
    if not section or not p.exists():
        return False
    text = p.read_text()
    start = text.find('<section id="history">')
    if start >= 0:
        end = text.find("</section>", start)
        text = text[:start] + text[end + len("</section>"):]
    at = text.rfind("</body>")
    text = text[:at] + section + text[at:] if at >= 0 else text + section
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(p)
    return True


def text_table(hist: dict) -> str:
    """The same as plain text: scene, metric, values oldest first."""
    lines = []
    for scene in sorted(hist):
        for key in _key_metrics(hist[scene]):
            vals = " ".join("-" if p[2] is None else f"{p[2]:.3g}" for p in hist[scene][key])
            lines.append(f"{scene:<28} {key:<22} {vals}")
    return "\n".join(lines)
