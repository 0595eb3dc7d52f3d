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

import datetime
import errno
import fcntl
import html
import math
import os
import sqlite3
import stat
import sys
from contextlib import closing, contextmanager
from pathlib import Path

from raycheck.tracer.errors import RenderError, UsageError
from raycheck.tracer.spec import F, Num, Str

from ..pipeline.filespec import Nullable, Real, Record, schema_of, validate
from ..pipeline.outputs import write_output
from .baseline import provenance_of

__all__ = ["DB_NAME", "KEY_GATES", "BUSY_TIMEOUT_S", "ROW_SPECS", "append", "series", "check", "db_path",
           "history_schema", "sparkline_svg", "history_section", "text_table", "add_to_report"]

DB_NAME = "history.sqlite"
KEY_GATES = ("hits", "positions", "normals", "shadows", "csg", "shading")
# How long a writer waits for another one's transaction (SQLite's busy timeout): two
# suites appending to one history at once both land, the second a moment later.
BUSY_TIMEOUT_S = 60.0

_SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (id INTEGER PRIMARY KEY AUTOINCREMENT, created TEXT, command TEXT,
    raycheck TEXT, povray TEXT, mitsuba TEXT, tracer TEXT, exit_status INTEGER);
CREATE TABLE IF NOT EXISTS scenes (run_id INTEGER REFERENCES runs(id), scene TEXT, status TEXT, seconds REAL);
CREATE TABLE IF NOT EXISTS gates (run_id INTEGER REFERENCES runs(id), scene TEXT, gate TEXT, reference TEXT,
    status TEXT, value REAL, threshold REAL);
CREATE INDEX IF NOT EXISTS gates_scene ON gates(scene, run_id);
"""

# The rows of each table, declared like a scene (reports.pipeline.filespec). The same
# declarations check the database's columns, the types of its rows (SQLite stores any
# type in any column) and give the schema the fuzz tests generate databases from.
_TEXT = Str(max_len=1 << 20)
_NAME = Str(max_len=4096)
_OPT = Nullable(_NAME)
_NUM = Nullable(Real(strings=False))
ROW_SPECS: dict[str, Record] = {
    "runs": Record({"id": F(Num(minimum=1, integer=True), "Run id.", required=True),
                    "created": F(_OPT, "When the run was made (UTC, ISO 8601)."),
                    "command": F(Nullable(_TEXT), "The command line."),
                    "raycheck": F(_OPT, "raycheck's version."), "povray": F(_OPT, "POV-Ray's version."),
                    "mitsuba": F(_OPT, "Mitsuba's version and variant."), "tracer": F(_OPT, "The --tracer."),
                    "exit_status": F(Nullable(Num(integer=True)), "The run's exit status.")},
                   doc="One run."),
    "scenes": Record({"run_id": F(Num(minimum=1, integer=True), "Run id.", required=True),
                      "scene": F(_NAME, "Scene name.", required=True), "status": F(_OPT, "Scene status."),
                      "seconds": F(_NUM, "Seconds the scene took.")}, doc="One scene of one run."),
    "gates": Record({"run_id": F(Num(minimum=1, integer=True), "Run id.", required=True),
                     "scene": F(_NAME, "Scene name.", required=True), "gate": F(_OPT, "Gate name."),
                     "reference": F(_OPT, "Reference renderer (empty: none)."), "status": F(_OPT, "Gate status."),
                     "value": F(_NUM, "The gate's value."), "threshold": F(_NUM, "Its threshold.")},
                    doc="One gate of one scene of one run."),
}


def history_schema() -> dict:
    """The JSON Schema of the history's rows: ``{"runs": row schema, "scenes": ..., "gates": ...}`` (for tests)."""
    return {t: schema_of(spec, title=f"raycheck history row: {t}") for t, spec in ROW_SPECS.items()}


def db_path(path) -> Path:
    """The database of a history ``path``: ``DIR/history.sqlite``, or ``path`` itself if it ends in .sqlite/.db."""
    p = Path(path)
    if p.suffix in (".sqlite", ".db"):
        return p
    return p / DB_NAME


def _sql_types(ftype) -> tuple[list[str], int | None]:
    """SQLite ``typeof()`` names a column of this spec type may hold, and its longest text."""
    nullable = isinstance(ftype, Nullable)
    t = ftype.item if nullable else ftype
    if isinstance(t, Str):
        kinds, longest = ["text"], t.max_len
    elif isinstance(t, Num) and t.integer:
        kinds, longest = ["integer"], None
    else:
        kinds, longest = ["integer", "real"], None
    return kinds + (["null"] if nullable else []), longest


def _rows_problem(con, db: Path) -> str | None:
    """The first row whose types the row declarations refuse, as ``table[rowid N].column: expected ...``."""
    for table, spec in ROW_SPECS.items():
        conds = []
        for col, f in spec.fields.items():
            kinds, longest = _sql_types(f.type)
            conds.append(f"typeof({col}) NOT IN ({', '.join(repr(k) for k in kinds)})")
            if longest is not None:
                conds.append(f"length({col}) > {longest}")
        cols = ", ".join(spec.fields)
        row = con.execute(f"SELECT rowid, {cols} FROM {table} WHERE {' OR '.join(conds)} LIMIT 1").fetchone()
        if row is None:
            continue
        doc = dict(zip(spec.fields, row[1:], strict=True))
        try:
            validate(spec, doc, file="@", at=f"{table}[rowid {row[0]}]")
        except UsageError as e:
            return str(e).removeprefix("@: ")
        return f"{table}[rowid {row[0]}]: expected the column types of raycheck's history"
    return None


def _problem(db: Path) -> str | None:
    """Why ``db`` is not a usable history (damaged, foreign, rows of the wrong type), or None."""
    try:
        with closing(sqlite3.connect(db, timeout=BUSY_TIMEOUT_S)) as con:
            res = [r[0] for r in con.execute("PRAGMA quick_check").fetchall()]
            if res != ["ok"]:
                return f"damaged (SQLite's quick_check: {' '.join(str(res[0]).split())[:160]})"
            tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
            ours = [t for t in ROW_SPECS if t in tables]
            if not ours:
                others = sorted(t for t in tables if not t.startswith("sqlite_"))
                return f"not a raycheck history (it holds the tables {', '.join(others)[:160]})" if others else None
            for table, spec in ROW_SPECS.items():
                cols = [r[1] for r in con.execute(f"PRAGMA table_info({table})")]
                if cols != list(spec.fields):
                    got = ", ".join(cols) if cols else "no such table"
                    return (f"not a raycheck history (table {table}: expected the columns "
                            f"{', '.join(spec.fields)}, got {got[:160]})")
            return _rows_problem(con, db)
    except sqlite3.OperationalError as e:
        if "locked" in str(e):  # another writer held it past the busy timeout: not damage
            raise RenderError(f"{db}: the history stayed locked by another run for {BUSY_TIMEOUT_S:g} s; "
                              "try again") from None
        return f"not a usable SQLite database ({' '.join(str(e).split())[:160]})"
    except sqlite3.DatabaseError as e:
        return f"not a SQLite database, or a damaged one ({' '.join(str(e).split())[:160]})"


@contextmanager
def _repair_lock(db: Path):
    # Only the repair takes this lock: two runs finding one damaged file must not both
    # move a file aside (the second would move the first one's fresh history).
    fd = os.open(f"{db}.lock", os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def _stamp() -> str:
    return datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%S.%fZ")


def check(path, *, create: bool) -> Path:
    """The history database of ``path`` (``DIR`` or a ``.sqlite`` file), checked before any work.

    A database that is damaged, foreign (other tables or columns) or holds rows
    of the wrong type is reported in one line on stderr, moved aside as
    ``history.sqlite.damaged-TIMESTAMP`` (with its journal) and a fresh one is
    started; nothing else is lost. Returns the database's path.

    Raises
    ------
    UsageError
        ``path`` is a file that is not a ``.sqlite``/``.db``, or the database
        path is a folder or a special file, or (``create`` False) there is no
        history yet.
    """
    p = Path(path)
    db = db_path(p)
    if p.exists() and not p.is_dir() and p.suffix not in (".sqlite", ".db"):
        raise UsageError(f"{p}: expected a history folder (or a .sqlite file), got a file")
    try:
        st = os.stat(db)
    except FileNotFoundError:
        if not create:
            raise UsageError(f"{db}: no history yet; add a run with 'raycheck suite --history {path}' or "
                             f"'raycheck history {path} --add results.json'") from None
        return db
    except OSError as e:
        raise UsageError(f"{db}: cannot read the history ({e.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        got = "a folder" if stat.S_ISDIR(st.st_mode) else "a special file"
        raise UsageError(f"{db}: expected a SQLite file, got {got}")
    why = _problem(db)
    if why is None:
        return db
    try:
        with _repair_lock(db):
            why = _problem(db)  # again, under the lock: another run may have repaired it meanwhile
            if why is None:
                return db
            aside = db.with_name(f"{db.name}.damaged-{_stamp()}")
            os.replace(db, aside)
            for extra in ("-journal", "-wal", "-shm"):  # a stale journal must not meet the fresh database
                if os.path.exists(f"{db}{extra}"):
                    os.replace(f"{db}{extra}", f"{aside}{extra}")
            with closing(sqlite3.connect(db, timeout=BUSY_TIMEOUT_S)) as con:
                con.executescript(_SCHEMA)  # the fresh history, so that a reader finds one too
    except (OSError, sqlite3.Error) as e:  # e.g. a read-only folder (a CI artefact)
        raise UsageError(f"{db}: {why}; cannot move it aside ({getattr(e, 'strerror', None) or e}); "
                         "move or delete it by hand") from None
    print(f"raycheck: history: {db}: {why}; moved it aside to {aside.name} and started a fresh history",
          file=sys.stderr)
    return db


def _connect(path, *, create: bool) -> sqlite3.Connection:
    db = check(path, create=create)
    db.parent.mkdir(parents=True, exist_ok=True)
    # isolation_level None: transactions are begun explicitly (BEGIN IMMEDIATE in append),
    # so a writer takes the write lock at once and waits in the busy timeout, instead of
    # failing with "database is locked" when it upgrades a read lock.
    con = sqlite3.connect(db, timeout=BUSY_TIMEOUT_S, isolation_level=None)
    try:
        con.executescript(_SCHEMA)
    except sqlite3.Error:
        con.close()
        raise
    return con


def _num(v):
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def _text(v, limit: int = 4096):
    return v[:limit] if isinstance(v, str) else (None if v is None else str(v)[:limit])


def _int(v):
    return v if isinstance(v, int) and not isinstance(v, bool) and abs(v) < 2 ** 63 else None


def append(path, results: dict) -> int:
    """Append one run (a results record) to the store at ``path``; returns its run id.

    One transaction: a writer killed (``kill -9``) or stopped by a full disk
    leaves the database as it was before (SQLite's rollback journal).

    Raises
    ------
    RenderError
        The database could not be written (a full disk, a lock held past
        :data:`BUSY_TIMEOUT_S`); the history is unchanged.
    """
    prov = provenance_of(results)
    db = db_path(path)
    try:
        with closing(_connect(path, create=True)) as con:
            con.execute("BEGIN IMMEDIATE")
            try:
                cur = con.execute(
                    "INSERT INTO runs (created, command, raycheck, povray, mitsuba, tracer, exit_status) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?)",
                    (_text(results.get("created")), _text(results.get("command"), 1 << 20), _text(prov["raycheck"]),
                     _text(prov["povray"]), _text(prov["mitsuba"]), _text(prov["tracer"]),
                     _int((results.get("summary") or {}).get("exit_status"))))
                run = cur.lastrowid
                for s in results.get("scenes", []):
                    secs = sum(v for v in (s.get("timings") or {}).values() if _num(v) is not None)
                    con.execute("INSERT INTO scenes VALUES (?, ?, ?, ?)",
                                (run, _text(s["name"]), _text(s.get("status")), _num(secs)))
                    con.executemany("INSERT INTO gates VALUES (?, ?, ?, ?, ?, ?, ?)",
                                    [(run, _text(s["name"]), _text(g.get("name")), _text(g.get("reference")) or "",
                                      _text(g.get("status")), _num(g.get("value")), _num(g.get("threshold")))
                                     for g in s.get("gates", []) if isinstance(g, dict)])
                con.execute("COMMIT")
            except BaseException:
                if con.in_transaction:
                    con.execute("ROLLBACK")
                raise
    except sqlite3.Error as e:
        raise RenderError(f"{db}: cannot append this run ({' '.join(str(e).split())}); the history is "
                          "unchanged") from None
    except OSError as e:
        if e.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
            raise RenderError(f"{db}: cannot append this run ({e.strerror}); the history is unchanged") from None
        raise
    return int(run)  # type: ignore[arg-type]  # lastrowid is set after an INSERT


def series(path, *, last: int = 20, scenes: list[str] | None = None) -> dict:
    """``{scene: {"gate[ref]": [(run_id, created, value or None, status), ...]}}`` over the last runs, oldest first."""
    if not isinstance(last, int) or isinstance(last, bool) or last < 1:
        raise UsageError(f"--last {last!r}: expected a number of runs of at least 1")
    try:
        with closing(_connect(path, create=False)) as con:
            ids = [r[0] for r in con.execute("SELECT id FROM runs ORDER BY id DESC LIMIT ?", (int(last),))]
            if not ids:
                return {}
            marks = ",".join("?" * len(ids))
            rows = con.execute(f"SELECT g.scene, g.gate, g.reference, g.run_id, r.created, g.value, g.status "
                               f"FROM gates g JOIN runs r ON r.id = g.run_id WHERE g.run_id IN ({marks}) "
                               f"ORDER BY g.run_id", ids).fetchall()
    except sqlite3.Error as e:  # checked a moment ago: a lock held too long, a read-only file, a disk error
        raise RenderError(f"{db_path(path)}: cannot read the history ({' '.join(str(e).split())})") from None
    out: dict[str, dict[str, list]] = {}
    for scene, gate, ref, run, created, value, status in rows:
        if gate is None or (scenes is not None and scene not in scenes):
            continue  # a row without a gate name has nothing to plot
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
    write_output(p, text)
    return True


def text_table(hist: dict) -> str:
    """The same as plain text: scene, metric, values oldest first."""
    lines = []
    for scene in sorted(hist):
        for key in _key_metrics(hist[scene]):
            vals = " ".join("-" if p[2] is None else f"{p[2]:.3g}" for p in hist[scene][key])
            lines.append(f"{scene:<28} {key:<22} {vals}")
    return "\n".join(lines)
