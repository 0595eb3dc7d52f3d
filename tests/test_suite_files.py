"""The suite's own files as hostile input (issue 22): baselines, history, reports and CI outputs.

Each file option is checked before the work (exit 2, one line naming the file
and what was expected; the scenes never run), inputs are validated against
their declarations (reports/pipeline/filespec.py), a damaged history is moved
aside, and every write is atomic: tested with real processes for concurrency,
``kill -9`` and a full disk. Before the fix the table's cases ended in
``internal error`` (exit 1), most of them after the whole run.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import resource
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from raycheck.cli import main
from raycheck.reports import suite as S
from raycheck.reports.services import baseline as B
from raycheck.reports.services import history as H
from raycheck.tracer.errors import RenderError

PY = sys.executable
RAYCHECK = str(Path(sys.executable).with_name("raycheck"))
ENV = {**os.environ, "RAYCHECK_DEBUG": ""}


def results(n_scenes: int = 2, *, gates: int = 3, value: float = 0.0, prefix: str = "s") -> dict:
    """A small results record (the shape ``raycheck suite --json`` writes)."""
    return {"raycheck_version": "0.1.0", "created": "2026-01-01T00:00:00Z", "command": "raycheck suite",
            "summary": {"exit_status": 0},
            "scenes": [{"name": f"{prefix}{i:05d}", "status": "pass", "verdict": "PASS", "timings": {"render": 0.1},
                        "gates": [{"name": H.KEY_GATES[j % 6], "reference": f"povray{j // 6}", "status": "pass",
                                   "value": value + j, "threshold": 1e-3} for j in range(gates)]}
                       for i in range(n_scenes)]}


def _write(path: Path, obj) -> Path:
    path.write_text(json.dumps(obj))
    return path


@pytest.fixture
def no_run(monkeypatch):
    """The suite's run, replaced by a failure: a check that passes this fixture ran before any scene."""
    from raycheck.reports import commands  # imported before the patch: it binds run_suite at import

    def ran(*a, **k):
        raise AssertionError("a scene ran before the file options were checked")
    monkeypatch.setattr(S, "run_suite", ran)
    monkeypatch.setattr(commands, "run_suite", ran)


def _one_line_2(capsys, argv, *names) -> str:
    status = main(argv)
    err = capsys.readouterr().err
    assert status == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "internal error" not in err and "Traceback" not in err, err
    for n in names:
        assert n in lines[0], lines[0]
    return lines[0]


# ---- 1. every file option, before the work ------------------------------------------------


def _suite_cases(tmp: Path) -> list[tuple[list[str], tuple[str, ...]]]:
    (tmp / "rfile").write_text("x")
    (tmp / "D").write_text("x")
    (tmp / "hfile").write_text("x")
    _write(tmp / "b_str.json", {"raycheck_baseline": 1, "scenes": {"02_sphere": {"gates": "oops"}}})
    _write(tmp / "b_typo.json", {"raycheck_baseline": 1, "scenes": {"02_sphere": {"gatez": {}}}})
    _write(tmp / "b_value.json", {"raycheck_baseline": 1, "scenes": {"02_sphere": {"gates": {
        "hits[povray]": {"value": "small"}}}}})
    _write(tmp / "caps.json", {"contract": 1, "shapez": ["sphere"]})
    return [
        (["--report", str(tmp / "rfile")], ("rfile", "--report", "expected a folder")),
        (["--save-baseline", str(tmp / "D" / "x.json")], ("D/x.json", "--save-baseline", "is not a folder")),
        (["--junit", "/proc/x.xml"], ("/proc/x.xml", "--junit", "cannot write")),
        (["--markdown", "/proc/x.md"], ("/proc/x.md", "--markdown", "cannot write")),
        (["--json", "/proc/x.json"], ("/proc/x.json", "--json", "cannot write")),
        (["--json", str(tmp)], ("--json", "it is a folder")),
        (["--baseline", str(tmp / "b_str.json")], ("b_str.json", "scenes.02_sphere.gates", "expected a mapping")),
        (["--baseline", str(tmp / "b_typo.json")], ("scenes.02_sphere.gatez", "did you mean 'gates'?")),
        (["--baseline", str(tmp / "b_value.json")], ("scenes.02_sphere.gates.hits[povray].value", "expected a number")),
        (["--baseline", "/dev/zero"], ("/dev/zero", "character device")),
        (["--baseline", str(tmp / "none.json")], ("none.json", "no such baseline")),
        (["--history", str(tmp / "hfile")], ("hfile", "expected a history folder")),
        (["--history", str(tmp / "hfile" / "sub")], ("hfile", "is not a folder")),
        (["--history", str(tmp / "h"), "--history-runs", "0"], ("--history-runs", "at least 1")),
        (["--capabilities", str(tmp / "caps.json"), "--tracer", "true {scene} {out}"],
         ("caps.json", "shapez", "did you mean 'shapes'?")),
    ]


def test_every_suite_file_option_is_checked_before_any_scene_runs(tmp_path, capsys, no_run):
    for extra, names in _suite_cases(tmp_path):
        _one_line_2(capsys, ["suite", "-k", "02_", "-q", *extra], *names)
    assert not list(tmp_path.rglob(".tmp-*")) and not (tmp_path / "D.json").exists()


def test_compare_checks_its_outputs_first(tmp_path, capsys, no_run):
    scene = S.BUILTIN_SUITE / "02_sphere.yaml"
    (tmp_path / "rfile").write_text("x")
    _one_line_2(capsys, ["compare", str(scene), "--report", str(tmp_path / "rfile")], "expected a folder")
    _one_line_2(capsys, ["compare", str(scene), "--json", "/proc/c.json"], "/proc/c.json")


def test_stability_checks_its_outputs_first(tmp_path, capsys, monkeypatch):
    from raycheck.reports import stability

    monkeypatch.setattr(stability, "run_stability", lambda **k: pytest.fail("the cases ran"))
    (tmp_path / "rfile").write_text("x")
    _one_line_2(capsys, ["stability", "--fast", "--json", "/proc/s.json"], "/proc/s.json", "--json")
    _one_line_2(capsys, ["stability", "--fast", "--report", str(tmp_path / "rfile")], "expected a folder")


def test_bless_and_history_check_their_files_first(tmp_path, capsys, no_run):
    r = _write(tmp_path / "r.json", results(1))
    _one_line_2(capsys, ["bless", "-k", "02_", "--baseline", "/proc/b.json"], "/proc/b.json", "--baseline")
    _write(tmp_path / "bad.json", {"raycheck_baseline": 1, "scenes": {"s00000": {"gates": []}}})
    _one_line_2(capsys, ["bless", "--results", str(r), "--baseline", str(tmp_path / "bad.json")],
                "scenes.s00000.gates")
    _one_line_2(capsys, ["bless", "--results", str(tmp_path / "nothere.json"), "--baseline", str(tmp_path / "b.json")],
                "nothere.json", "no such results file")
    assert not (tmp_path / "b.json").exists()
    _one_line_2(capsys, ["history", str(tmp_path / "h"), "--add", str(r), "--html", "/proc/h.html"], "/proc/h.html")
    # A bad second record: nothing appended (all are read before any is).
    _write(tmp_path / "bad_r.json", {"scenes": [{"name": 3}]})
    _one_line_2(capsys, ["history", str(tmp_path / "h"), "--add", str(r), str(tmp_path / "bad_r.json")],
                "bad_r.json", "scenes[0].name")
    assert not (tmp_path / "h" / H.DB_NAME).exists()
    _one_line_2(capsys, ["history", str(tmp_path / "h"), "--last", "0"], "--last")
    os.mkdir(tmp_path / "hd")
    os.mkdir(tmp_path / "hd" / H.DB_NAME)
    _one_line_2(capsys, ["history", str(tmp_path / "hd")], "expected a SQLite file, got a folder")


def test_capabilities_file_is_bounded_and_validated(tmp_path, capsys, no_run):
    cases = {"zero": ("/dev/zero", "character device"),
             "yaml": ("shapes: [sphre]\n", "shapes[0]", "did you mean 'sphere'?"),
             "contract": ('{"contract": 2}', "contract", "expected 1"),
             "list": ("[1, 2]", "expected a JSON object")}
    for name, (text, *names) in cases.items():
        if text.startswith("/"):
            path = text
        else:
            path = str(tmp_path / f"{name}.caps")
            Path(path).write_text(text)
        _one_line_2(capsys, ["suite", "-k", "02_", "--tracer", "t {scene} {out}", "--capabilities", path], *names)


# ---- 2. atomic writes, on a full disk too ---------------------------------------------------


@contextlib.contextmanager
def full_disk(tmp_path: Path, size: str = "64k"):
    """A small tmpfs (as root), else None: the caller then uses an RLIMIT_FSIZE child."""
    d = tmp_path / "small"
    d.mkdir()
    ok = os.geteuid() == 0 and subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(d)],
                                              capture_output=True).returncode == 0
    try:
        yield d if ok else None
    finally:
        if ok:
            subprocess.run(["umount", "-l", str(d)], capture_output=True)


def _fill(d: Path, leave: int) -> None:
    """Fill the file system of ``d`` until about ``leave`` bytes are free."""
    st = os.statvfs(d)
    free = st.f_bavail * st.f_frsize
    if free > leave:
        with open(d / "filler", "wb") as f:
            f.write(b"\0" * (free - leave))


def test_outputs_on_a_full_disk_leave_no_partial_file(tmp_path):
    from raycheck.reports.pipeline.outputs import write_json
    from raycheck.reports.writers.formats import write_junit, write_markdown

    rec = results(200, gates=8)
    with full_disk(tmp_path) as d:
        if d is None:
            pytest.skip("needs root to mount a small tmpfs (the RLIMIT_FSIZE variant is the history test)")
        (d / "b.json").write_text("old baseline\n")
        _fill(d, 2 * 1024)
        for write, name in ((lambda p: write_json(p, rec), "r.json"), (lambda p: write_junit(rec, p), "j.xml"),
                            (lambda p: write_markdown(rec, p), "s.md"), (lambda p: B.save(p, {"x": "y" * 50000}),
                                                                         "b.json")):
            with pytest.raises(RenderError) as e:
                write(d / name)
            assert "\n" not in str(e.value) and name in str(e.value) and "No space" in str(e.value)
        assert sorted(p.name for p in d.iterdir()) == ["b.json", "filler"]
        assert (d / "b.json").read_text() == "old baseline\n"


# ---- 3. history: damage, concurrency, kill -9, full disk -------------------------------------


def _damaged(kind: str, db: Path) -> None:
    if kind == "text":
        db.write_text("not a database at all\n")
    elif kind == "foreign":
        with contextlib.closing(sqlite3.connect(db)) as con:
            con.execute("CREATE TABLE photos (id INTEGER, path TEXT)")
            con.commit()
    elif kind == "columns":
        with contextlib.closing(sqlite3.connect(db)) as con:
            con.execute("CREATE TABLE runs (id INTEGER PRIMARY KEY, when_ TEXT)")
            con.commit()
    elif kind == "row_type":
        H.append(db.parent, results(1))
        with contextlib.closing(sqlite3.connect(db)) as con:
            con.execute("UPDATE gates SET value = 'tiny' WHERE rowid = 2")
            con.commit()
    elif kind == "truncated":
        H.append(db.parent, results(300, gates=10))
        data = db.read_bytes()
        db.write_bytes(data[: len(data) // 2])
    elif kind == "scribbled":
        H.append(db.parent, results(300, gates=10))
        data = bytearray(db.read_bytes())
        data[4096 * 3: 4096 * 3 + 600] = os.urandom(600)
        db.write_bytes(bytes(data))


@pytest.mark.parametrize("kind", ["text", "foreign", "columns", "row_type", "truncated", "scribbled"])
def test_a_damaged_history_is_moved_aside_once_and_restarted(kind, tmp_path, capsys):
    db = tmp_path / H.DB_NAME
    _damaged(kind, db)
    before = db.read_bytes()
    assert main(["history", str(tmp_path), "--add", _write(tmp_path / "r.json", results(1)).as_posix()]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    moved = [l for l in err if "moved it aside" in l]
    assert len(moved) == 1 and str(db) in moved[0], err
    if kind == "row_type":
        assert "gates[rowid 2].value: expected a number" in moved[0]
    aside = list(tmp_path.glob(f"{H.DB_NAME}.damaged-*"))
    assert len(aside) == 1 and aside[0].read_bytes() == before  # nothing else is lost
    assert [r for r in H.series(tmp_path)] == ["s00000"]
    assert main(["history", str(tmp_path)]) == 0
    out = capsys.readouterr()
    assert "moved" not in out.err and "s00000" in out.out  # reported once


def test_suite_with_a_damaged_history_goes_on(tmp_path):
    """End to end on 02_sphere: one line, the run goes on, and it lands in the fresh history."""
    h = tmp_path / "h"
    h.mkdir()
    (h / H.DB_NAME).write_text("not a database at all\n")
    p = subprocess.run([RAYCHECK, "suite", "-k", "02_", "-q", "--allow-incomplete", "--history", str(h),
                        "--json", str(tmp_path / "r.json")], capture_output=True, text=True, env=ENV, timeout=900)
    assert p.returncode in (0, 1, 3), p.stderr
    assert "internal error" not in p.stderr and p.stderr.count("moved it aside") == 1, p.stderr
    assert len(list(h.glob(f"{H.DB_NAME}.damaged-*"))) == 1
    assert "02_sphere" in H.series(h) and (tmp_path / "r.json").exists()


_APPENDER = """
import json, sys
from raycheck.reports.services import history as H
rec = json.load(open(sys.argv[2]))
for i in range(int(sys.argv[3])):
    H.append(sys.argv[1], rec)
    print(i, flush=True)
"""


def _count(db: Path) -> tuple[int, int, str]:
    with contextlib.closing(sqlite3.connect(db)) as con:
        runs = con.execute("SELECT COUNT(*) FROM runs").fetchone()[0]
        gates = con.execute("SELECT COUNT(*) FROM gates").fetchone()[0]
        ok = con.execute("PRAGMA integrity_check").fetchone()[0]
    return runs, gates, ok


def test_two_writers_at_once_both_land(tmp_path):
    rec = _write(tmp_path / "r.json", results(50, gates=10))
    procs = [subprocess.Popen([PY, "-c", _APPENDER, str(tmp_path), str(rec), "25"], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=ENV) for _ in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    assert _count(tmp_path / H.DB_NAME) == (50, 50 * 50 * 10, "ok")
    # And two CLI processes adding at once.
    clis = [subprocess.Popen([RAYCHECK, "history", str(tmp_path), "--add", str(rec), str(rec)], env=ENV,
                             stderr=subprocess.PIPE, text=True) for _ in range(2)]
    for p in clis:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0 and "moved" not in err, err
    assert _count(tmp_path / H.DB_NAME) == (54, 54 * 500, "ok")


def test_a_writer_killed_mid_write_leaves_a_consistent_history(tmp_path):
    rec = _write(tmp_path / "r.json", results(400, gates=25))  # 10 000 gate rows a run
    for k in range(6):
        p = subprocess.Popen([PY, "-c", _APPENDER, str(tmp_path), str(rec), "1000"], stdout=subprocess.PIPE,
                             stderr=subprocess.DEVNULL, text=True, env=ENV)
        p.stdout.readline()  # one run has landed; the next one is being written
        time.sleep(0.05 * k)
        p.send_signal(signal.SIGKILL)
        p.wait()
        p.stdout.close()
        runs, gates, ok = _count(tmp_path / H.DB_NAME)
        assert ok == "ok" and gates == runs * 10_000, (k, runs, gates)  # whole runs only
    assert H.check(tmp_path, create=False).exists()


_FSIZE_CHILD = """
import json, resource, signal, sys
from raycheck.cli import main
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG instead of killing us
resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[1]), int(sys.argv[1])))
sys.exit(main(sys.argv[2:]))
"""


def test_history_on_a_full_disk_is_one_line_and_unchanged(tmp_path):
    rec = _write(tmp_path / "r.json", results(60, gates=10))
    with full_disk(tmp_path, "256k") as d:
        where = d if d is not None else tmp_path / "h"

        def add():
            argv = ["history", str(where), "--add", str(rec)]
            if d is not None:
                return subprocess.run([RAYCHECK, *argv], capture_output=True, text=True, env=ENV, timeout=120)
            return subprocess.run([PY, "-c", _FSIZE_CHILD, str(200 * 1024), *argv], capture_output=True, text=True,
                                  env=ENV, timeout=120)

        for _ in range(100):
            p = add()
            if p.returncode != 0:
                break
        else:
            pytest.fail("the disk never filled")
        assert p.returncode == 1 and len(p.stderr.strip().splitlines()) == 1, p.stderr
        assert "cannot append this run" in p.stderr and "unchanged" in p.stderr, p.stderr
        runs, gates, ok = _count(where / H.DB_NAME)
        assert ok == "ok" and gates == runs * 600 and runs > 0


# ---- 4. baselines: never half-written, blesses serialise ----------------------------------------


def _bless(base: Path, rec: Path, *extra):
    return [RAYCHECK, "bless", "--results", str(rec), "--baseline", str(base), *extra]


def _kill_when(p: subprocess.Popen, folder: Path, delay: float) -> bool:
    """Kill ``p`` ``delay`` seconds after a temporary file appears in ``folder`` (the write has begun);
    returns whether the temporary file was there when the kill was sent."""
    while p.poll() is None and not any(n.startswith(".tmp-") for n in os.listdir(folder)):
        time.sleep(0.001)
    time.sleep(delay)
    mid = any(n.startswith(".tmp-") for n in os.listdir(folder))
    p.send_signal(signal.SIGKILL)
    p.wait()
    return mid


def test_bless_killed_at_any_point_leaves_the_old_or_the_new_baseline(tmp_path):
    rec = _write(tmp_path / "r.json", results(1500, gates=10, value=0.5))  # a 2 MB baseline
    folder = tmp_path / "base"
    folder.mkdir()
    base = folder / "b.json"
    old = B.make_baseline(results(1500, gates=10), {})
    olds, news = {0.0 + j for j in range(10)}, {0.5 + j for j in range(10)}
    seen, mid_write = [], 0
    for delay in (None, 0.0, 0.002, 0.02, 0.1, "end"):
        for f in folder.iterdir():
            f.unlink()
        B.save(base, old)
        p = subprocess.Popen(_bless(base, rec), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV)
        if delay is None:  # at once: while it starts and reads
            time.sleep(0.5)
            p.send_signal(signal.SIGKILL)
            p.wait()
        elif delay == "end":
            assert p.wait(timeout=300) == 0
        else:
            mid_write += _kill_when(p, folder, delay)
        doc = B.load(base)  # parses and validates: never a mixture
        values = {g["value"] for s in doc["scenes"].values() for g in s["gates"].values()}
        assert values in (olds, news), delay
        seen.append("new" if values == news else "old")
    assert seen[0] == "old" and seen[-1] == "new" and mid_write >= 1, (seen, mid_write)


def test_two_blesses_at_once_both_land(tmp_path):
    big = results(800, gates=10, prefix="a")
    big["scenes"] += results(800, gates=10, prefix="b")["scenes"]
    rec = _write(tmp_path / "r.json", big)
    base = tmp_path / "b.json"
    procs = [subprocess.Popen(_bless(base, rec, "-k", k), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                              env=ENV) for k in ("a", "b")]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    assert len(B.load(base)["scenes"]) == 1600


def test_a_second_bless_waits_for_the_lock_then_merges_or_refuses(tmp_path, capsys, monkeypatch):
    one = results(1, prefix="b")
    (tmp_path / "b00000.yaml").write_text("a scene file, for its hash\n")
    one["scenes"][0]["file"] = str(tmp_path / "b00000.yaml")
    rec = _write(tmp_path / "r.json", one)
    base = tmp_path / "b.json"
    fd = os.open(B.lock_path(base), os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)  # "the first bless" holds the lock
    try:
        p = subprocess.Popen(_bless(base, rec), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
        time.sleep(3.0)
        assert p.poll() is None  # waiting
        B.save(base, B.make_baseline(results(1, prefix="a"), {}))  # what the first one wrote
    finally:
        os.close(fd)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    assert sorted(B.load(base)["scenes"]) == ["a00000", "b00000"]  # merged into the first one's file
    # Past the lock's timeout, the second refuses in one line.
    monkeypatch.setattr(B, "LOCK_TIMEOUT_S", 0.3)
    fd = os.open(B.lock_path(base), os.O_RDWR)
    holder = subprocess.Popen([PY, "-c", "import fcntl, os, sys, time; fd = os.open(sys.argv[1], os.O_RDWR); "
                               "fcntl.flock(fd, fcntl.LOCK_EX); print(1, flush=True); time.sleep(60)",
                               str(B.lock_path(base))], stdout=subprocess.PIPE, text=True)
    os.close(fd)
    try:
        holder.stdout.readline()
        _one_line_2(capsys, ["bless", "--results", str(rec), "--baseline", str(base)], "b.json", "lock", "try again")
    finally:
        holder.kill()
        holder.wait()
        holder.stdout.close()


def test_save_baseline_rlimit_child_leaves_the_old_file(tmp_path):
    """A write that fails half-way (RLIMIT_FSIZE: EFBIG) leaves the old baseline and no temporary file."""
    rec = _write(tmp_path / "r.json", results(1500, gates=10))
    base = tmp_path / "b.json"
    B.save(base, B.make_baseline(results(1), {}))
    old = base.read_bytes()
    p = subprocess.run([PY, "-c", _FSIZE_CHILD, str(256 * 1024), "bless", "--results", str(rec), "--baseline",
                        str(base)], capture_output=True, text=True, env=ENV, timeout=300)
    assert p.returncode == 1, p.stderr
    assert "cannot write the baseline" in p.stderr and "old file is unchanged" in p.stderr, p.stderr
    assert base.read_bytes() == old and not list(tmp_path.glob(".tmp-*"))
    assert resource.getrlimit(resource.RLIMIT_FSIZE)  # the limit was the child's only


# ---- 5. the declared schemas agree with what raycheck writes ------------------------------------


def test_the_declared_schemas_are_json_schemas_that_the_written_files_meet(tmp_path):
    """An independent check of the declarations: jsonschema (not raycheck's validator) reads the schemas,
    accepts what raycheck itself writes and refuses the issue's malformed baseline."""
    jsonschema = pytest.importorskip("jsonschema")
    from raycheck.reports.pipeline.tracer_contract import Capabilities, capabilities_schema

    bs = B.baseline_schema()
    jsonschema.Draft202012Validator.check_schema(bs)
    rec = results(3)
    rec["scenes"][0]["gates"][0]["value"] = float("inf")
    B.save(tmp_path / "b.json", B.make_baseline(rec, {"s00000": "0" * 64}))
    written = json.loads((tmp_path / "b.json").read_text())
    jsonschema.validate(written, bs)
    assert written["scenes"]["s00000"]["gates"]["hits[povray0]"]["value"] == "inf"
    assert B.load(tmp_path / "b.json")["scenes"]["s00000"]["gates"]["hits[povray0]"]["value"] == float("inf")
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({"raycheck_baseline": 1, "scenes": {"02_sphere": {"gates": "oops"}}}, bs)
    cs = capabilities_schema()
    jsonschema.Draft202012Validator.check_schema(cs)
    caps = Capabilities(shapes=frozenset({"sphere"}), declared=True, name="t").as_dict()
    caps.pop("declared")
    jsonschema.validate(caps, cs)
    H.append(tmp_path, rec)
    with contextlib.closing(sqlite3.connect(tmp_path / H.DB_NAME)) as con:
        for table, schema in H.history_schema().items():
            jsonschema.Draft202012Validator.check_schema(schema)
            cols = list(H.ROW_SPECS[table].fields)
            for row in con.execute(f"SELECT {', '.join(cols)} FROM {table}"):
                jsonschema.validate({k: v for k, v in zip(cols, row, strict=True) if v is not None}, schema)


def test_a_damaged_history_on_a_read_only_mount_is_one_line(tmp_path, capsys):
    with full_disk(tmp_path, "256k") as d:
        if d is None:
            pytest.skip("needs root to mount a small tmpfs")
        (d / H.DB_NAME).write_text("not a database at all\n")
        assert subprocess.run(["mount", "-o", "remount,ro", str(d)]).returncode == 0
        _one_line_2(capsys, ["history", str(d)], H.DB_NAME, "not a SQLite database", "cannot move it aside")
        assert (d / H.DB_NAME).read_text() == "not a database at all\n"
