"""Fuzzing the suite's own files (issue 22): baselines, capabilities files and history databases.

As the scene fuzz does (tests/fuzz/test_fuzz.py), documents are generated from
the JSON Schemas the declarations give (``baseline_schema()``,
``capabilities_schema()``, ``history_schema()``: the fuzzer follows the formats
as they are declared), then mutated: wrong types, unknown and misspelt keys,
deleted keys, huge, non-finite and deep values; history databases also get
their tables dropped, their columns renamed, their bytes truncated or
scribbled on. Each example goes through the command line (``main()``) and the
library paths the suite takes (load, compare, bless, append, series): exit 0,
or exit 2 with one line; never a traceback or an internal error.

Examples: 200 per test by default (CI); more with ``RAYCHECK_FUZZ_EXAMPLES=2000``.
"""

from __future__ import annotations

import contextlib
import copy
import json
import os
import sqlite3
import string
import warnings

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_fuzz import _paths  # the same walk over a document's key paths as the scene fuzzer

from raycheck.cli import main
from raycheck.reports.pipeline.tracer_contract import capabilities_schema, load_capabilities
from raycheck.reports.services import baseline as B
from raycheck.reports.services import history as H
from raycheck.tracer.errors import UsageError

EXAMPLES = int(os.environ.get("RAYCHECK_FUZZ_EXAMPLES", "200"))
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=EXAMPLES <= 200,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.function_scoped_fixture, HealthCheck.filter_too_much])
KEYS = st.sampled_from(["02_sphere", "09_shadow", "a", "hits[povray]", "shading[mitsuba]", "csg", "x y", "ü"])


def from_schema(s: dict, key: str = "") -> st.SearchStrategy:
    """Values valid under the JSON Schema ``s`` (the subset the declarations produce)."""
    if "const" in s:
        return st.just(s["const"])
    if "enum" in s:
        return st.sampled_from(s["enum"])
    if "anyOf" in s:
        return st.one_of([from_schema(x, key) for x in s["anyOf"]])
    t = s.get("type")
    if t == "null":
        return st.none()
    if t == "object":
        props = s.get("properties", {})
        if props:
            req = set(s.get("required", []))
            return st.fixed_dictionaries({k: from_schema(v, k) for k, v in props.items() if k in req},
                                         optional={k: from_schema(v, k) for k, v in props.items() if k not in req})
        extra = s.get("additionalProperties")
        if isinstance(extra, dict):
            return st.dictionaries(KEYS, from_schema(extra, key), max_size=3)
        return st.builds(dict)
    if t == "array":
        return st.lists(from_schema(s["items"], key), max_size=4, unique=True)
    if t in ("number", "integer"):
        lo = s.get("minimum", s.get("exclusiveMinimum", -1e6))
        hi = s.get("maximum", s.get("exclusiveMaximum", 1e6))
        if t == "integer":
            return st.integers(int(lo) + ("exclusiveMinimum" in s), int(min(hi, lo + 1000)))
        return st.floats(lo, hi, exclude_min="exclusiveMinimum" in s, exclude_max="exclusiveMaximum" in s,
                         allow_nan=False)
    if t == "string":
        return st.text(string.printable, max_size=min(s.get("maxLength", 16), 16))
    if t == "boolean":
        return st.booleans()
    return st.none()


HOSTILE = st.sampled_from([
    1e300, -1e300, 10**400, 5e-324, float("nan"), float("inf"), float("-inf"), 0, -1, 2**63, "", "x" * 300,
    "\0", None, True, [], {}, [1, 2], {"value": 1}, "inf", "1e5", [[[[[[[[[[1]]]]]]]]]],
])


def mutate(doc, data):
    """Up to three mutations: replace a value with a hostile one, delete a key, misspell it, add one.

    On a copy: a drawn value may be shared between examples (``st.just({})``)."""
    doc = copy.deepcopy(doc)
    for _ in range(data.draw(st.integers(0, 3), label="mutations")):
        paths = list(_paths(doc))[1:]
        if not paths:
            break
        path = data.draw(st.sampled_from(paths), label="path")
        parent = doc
        try:
            for k in path[:-1]:
                parent = parent[k]
            last = path[-1]
            what = data.draw(st.sampled_from(["replace", "replace", "delete", "typo", "add"]), label="op")
            if what == "replace":
                parent[last] = copy.deepcopy(data.draw(HOSTILE, label="value"))  # the list is shared
            elif what == "delete":
                del parent[last]
            elif what == "typo" and isinstance(parent, dict):
                parent[str(last)[:-1] + "x"] = parent.pop(last)
            elif what == "add" and isinstance(parent, dict):
                parent[data.draw(st.sampled_from(["extra", "gatez", "valeu", "scene"]), label="key")] = 1
        except (KeyError, IndexError, TypeError):
            pass
    return doc


def _record() -> dict:
    return {"raycheck_version": "0.1.0", "created": "2026-01-01T00:00:00Z", "summary": {"exit_status": 0},
            "scenes": [{"name": n, "status": "pass", "verdict": "PASS", "timings": {"render": 0.1},
                        "gates": [{"name": g, "reference": "povray", "status": "pass", "value": 1e-5,
                                   "threshold": 1e-3} for g in ("hits", "shading")]}
                       for n in ("02_sphere", "a")]}


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz_files")
    (d / "r.json").write_text(json.dumps(_record()))
    return d


def _cli(argv, capsys):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        status = main(argv)
    err = capsys.readouterr().err
    return status, err, [str(w.message) for w in caught if not issubclass(w.category, DeprecationWarning)]


def _one_line_or_ok(status, err, label, *, allowed=(0, 2), notes=0):
    assert status in allowed, f"{label}: exit {status}: {err}"
    assert "internal error" not in err and "Traceback" not in err, f"{label}: {err}"
    lines = err.strip().splitlines()
    if status == 2:
        assert len(lines) == 1, f"{label}: {err}"
    else:
        assert len(lines) <= notes, f"{label}: {err}"


def _dump(doc) -> str | None:
    try:
        return json.dumps(doc)
    except (ValueError, RecursionError):
        return None


# ---- baselines ----------------------------------------------------------------------------


@SETTINGS
@given(doc=from_schema(B.baseline_schema()), data=st.data())
def test_fuzzed_baselines_load_or_exit_2(doc, data, folder, capsys):
    if data.draw(st.integers(0, 3), label="mutate?"):  # one in four stays valid
        doc = mutate(doc, data)
    text = _dump(doc)
    if text is None:
        return
    path = folder / "b.json"
    path.write_text(text)
    label = text[:1500]
    try:
        base = B.load(path)
    except UsageError as e:
        assert "\n" not in str(e) and str(path) in str(e), label
        base = None
    if base is not None:  # what the suite does with a baseline that loads: never an exception
        rec = _record()
        B.compare(rec, base, {"02_sphere": "0" * 64})
        B.bless(base, rec, {}, force=True)
    # And through the command line: bless merges the record into it.
    (folder / "b.json.lock").unlink(missing_ok=True)
    status, err, warned = _cli(["bless", "--results", str(folder / "r.json"), "--baseline", str(path), "-q"], capsys)
    _one_line_or_ok(status, err, label, notes=1)  # exit 0: the note that the scene files are not found
    assert not warned, f"{label}: {warned}"
    if status == 0:
        assert B.load(path)  # what bless wrote loads again
    else:
        assert path.read_text() == text  # refused: the file is untouched


# ---- capabilities -------------------------------------------------------------------------


@SETTINGS
@given(doc=from_schema(capabilities_schema()), data=st.data(), as_yaml=st.booleans())
def test_fuzzed_capabilities_load_or_exit_2(doc, data, as_yaml, folder):
    if data.draw(st.integers(0, 3), label="mutate?"):
        doc = mutate(doc, data)
    try:
        text = yaml.safe_dump(doc) if as_yaml else json.dumps(doc)
    except (ValueError, RecursionError, yaml.YAMLError):
        return
    path = folder / ("caps.yaml" if as_yaml else "caps.json")
    path.write_text(text)
    try:
        caps = load_capabilities(path)
    except UsageError as e:
        assert "\n" not in str(e) and str(path) in str(e), text[:1500]
        return
    assert caps.declared and caps.precision in ("float64", "float32")


# ---- history databases ----------------------------------------------------------------------


DB_MUTATIONS = ["none", "none", "drop_table", "rename_column", "wrong_type", "extra_table", "truncate",
                "scribble", "empty_file", "text_file", "journal"]


def _rows(data, table: str, n: int, run_ids: list[int]) -> list[dict]:
    schema = H.history_schema()[table]
    rows = []
    for i in range(n):
        row = data.draw(from_schema(schema), label=f"{table} row")
        if "run_id" in row or table != "runs":
            row["run_id"] = data.draw(st.sampled_from(run_ids), label="run") if run_ids else 1
        if table == "runs":
            row["id"] = i + 1
        rows.append(row)
    return rows


def _make_db(db, data) -> None:
    runs = _rows(data, "runs", data.draw(st.integers(0, 4), label="runs"), [])
    ids = [r["id"] for r in runs]
    with contextlib.closing(sqlite3.connect(db)) as con:
        con.executescript(H._SCHEMA)
        for table, rows in (("runs", runs), ("scenes", _rows(data, "scenes", 3, ids)),
                            ("gates", _rows(data, "gates", 6, ids))):
            for row in rows:
                cols = [c for c in H.ROW_SPECS[table].fields if c in row]
                con.execute(f"INSERT INTO {table} ({', '.join(cols)}) VALUES ({', '.join('?' * len(cols))})",
                            [row[c] for c in cols])
        con.commit()


def _mutate_db(db, what: str, data) -> None:
    if what in ("drop_table", "rename_column", "wrong_type", "extra_table"):
        table = data.draw(st.sampled_from(list(H.ROW_SPECS)), label="table")
        col = data.draw(st.sampled_from(list(H.ROW_SPECS[table].fields)), label="column")
        sql = {"drop_table": f"DROP TABLE {table}",
               "rename_column": f"ALTER TABLE {table} RENAME COLUMN {col} TO {col}x",
               "wrong_type": f"UPDATE {table} SET {col} = "
                             + data.draw(st.sampled_from(["'text'", "x'00ff'", "1.5", "NULL", "-1"]), label="v"),
               "extra_table": "CREATE TABLE photos (id INTEGER)"}[what]
        with contextlib.closing(sqlite3.connect(db)) as con, contextlib.suppress(sqlite3.Error):
            con.execute(sql)  # may be refused (e.g. text into the INTEGER PRIMARY KEY)
            con.commit()
    elif what in ("truncate", "scribble"):
        raw = bytearray(db.read_bytes())
        at = data.draw(st.integers(0, max(len(raw) - 1, 0)), label="at")
        if what == "truncate":
            raw = raw[:at]
        else:
            raw[at:at + 64] = data.draw(st.binary(min_size=1, max_size=64), label="bytes")
        db.write_bytes(bytes(raw))
    elif what == "empty_file":
        db.write_bytes(b"")
    elif what == "text_file":
        db.write_text(data.draw(st.text(max_size=200), label="text"))
    elif what == "journal":  # a stray journal beside it
        (db.parent / (db.name + "-journal")).write_bytes(data.draw(st.binary(max_size=600), label="journal"))


@SETTINGS
@given(data=st.data())
def test_fuzzed_history_databases_are_read_repaired_or_exit_2(data, folder, tmp_path_factory, capsys):
    d = tmp_path_factory.mktemp("h")
    db = d / H.DB_NAME
    _make_db(db, data)
    what = data.draw(st.sampled_from(DB_MUTATIONS), label="mutation")
    _mutate_db(db, what, data)
    label = what
    status, err, warned = _cli(["history", str(d)], capsys)
    _one_line_or_ok(status, err, label, notes=1)  # the one line saying it was moved aside
    assert not warned, f"{label}: {warned}"
    status, err, warned = _cli(["history", str(d), "--add", str(folder / "r.json")], capsys)
    _one_line_or_ok(status, err, label, allowed=(0,), notes=2)  # "appended as run N" (and a repair)
    H.append(d, _record())  # the library path the suite takes
    assert "02_sphere" in H.series(d)
    with contextlib.closing(sqlite3.connect(db)) as con:
        assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
