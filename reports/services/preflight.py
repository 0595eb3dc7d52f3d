"""Every file option of ``suite``, ``compare``, ``bless`` and ``history``, checked before the work.

The rules ``render`` follows, for the files the suite itself reads and writes:

- an output that cannot be written (``--json /proc/x.json``, ``--report`` on a
  regular file, ``--save-baseline D/x.json`` where D is a file) is exit 2 with
  one line naming the file and what was expected, before any scene runs, not
  after a four-minute suite;
- an input (``--baseline``, ``bless --baseline``, ``--results``, ``history
  --add``) is read and validated against its declaration
  (:mod:`raycheck.reports.pipeline.filespec`) before the run;
- a damaged or foreign ``--history`` database is reported in one line, moved
  aside and replaced by a fresh one (:func:`raycheck.reports.services.history.check`);
- the writes themselves go through a temporary file renamed at the end
  (``pipeline.outputs.write_output``, ``baseline.save``).

The ``--capabilities`` file is read and validated by the suite before the run
(``pipeline.tracer_contract.load_capabilities``).
"""

from __future__ import annotations

from pathlib import Path

from raycheck.tracer.errors import UsageError
from raycheck.tracer.safeio import FileProblem, check_writable

from . import baseline as B
from . import history as H

__all__ = ["check_suite", "check_bless", "check_history", "save_baseline_path", "read_results"]


def _opt(a, name, default=None):
    return getattr(a, name, default)


def _writable(path, option: str) -> Path:
    try:
        return check_writable(path)
    except FileProblem as e:
        raise UsageError(f"{path}: {option}: cannot write the output here: {e}") from None


def _report_folder(path) -> None:
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UsageError(f"{p}: --report: expected a folder (for index.html and its images), got a file")
    for name in ("index.html", "results.json", "summary.md"):
        _writable(p / name, "--report")


def save_baseline_path(a) -> Path | None:
    """Where ``--save-baseline`` writes: FILE, or DIR/baseline.json for an existing folder or a path ending in /."""
    v = _opt(a, "save_baseline")
    if not v:
        return None
    p = Path(v)
    return p / "baseline.json" if p.is_dir() or v.endswith(("/", "\\")) else p


def _baseline_output(p: Path, option: str) -> None:
    _writable(p, option)
    _writable(B.lock_path(p), option)  # the lock file beside it


def _history_runs(option: str, n) -> None:
    if n is not None and (not isinstance(n, int) or n < 1):
        raise UsageError(f"{option} {n}: expected a number of runs of at least 1")


def check_suite(a) -> None:
    """``raycheck suite`` / ``compare``: every output writable, every input valid; exit 2 before any scene runs."""
    for option in ("json", "junit", "markdown"):
        if _opt(a, option):
            _writable(_opt(a, option), f"--{option}")
    if _opt(a, "report"):
        _report_folder(a.report)
    sb = save_baseline_path(a)
    if sb is not None:
        _baseline_output(sb, "--save-baseline")
    if _opt(a, "baseline"):
        B.load(a.baseline)  # a missing or malformed baseline stops the run before it starts
    if _opt(a, "history"):
        _history_runs("--history-runs", _opt(a, "history_runs"))
        if not (Path(a.history).is_file() and Path(a.history).suffix not in (".sqlite", ".db")):
            _writable(H.db_path(a.history), "--history")
        H.check(a.history, create=True)  # damaged or foreign: reported once, moved aside


def check_bless(a) -> None:
    """``raycheck bless``: the baseline writable (and valid, where it exists), ``--results`` valid."""
    p = Path(a.baseline)
    _baseline_output(p, "--baseline")
    if p.exists():
        B.load(p)
    if _opt(a, "results"):
        read_results(a.results)


def check_history(a) -> list[dict]:
    """``raycheck history DIR``: the database (repaired if damaged), ``--html`` writable, every ``--add`` record
    read and validated before any is appended. Returns the records to append."""
    _history_runs("--last", _opt(a, "last"))
    if _opt(a, "html"):
        _writable(a.html, "--html")
    records = [read_results(f) for f in (_opt(a, "add") or [])]
    if records and not (Path(a.dir).is_file() and Path(a.dir).suffix not in (".sqlite", ".db")):
        _writable(H.db_path(a.dir), "history")
    H.check(a.dir, create=bool(records))
    return records


def _fail(path, where: str, expected: str) -> UsageError:
    return UsageError(f"{path}: {where}: {expected} (a results record written by 'raycheck suite --json FILE')")


def read_results(path) -> dict:
    """A results record (``raycheck suite --json``), checked where history and bless read it."""
    from ..pipeline.filespec import read_json

    doc = read_json(path, kind="results", hint="write one with 'raycheck suite --json FILE'")
    if not isinstance(doc, dict) or not isinstance(doc.get("scenes"), list):
        raise _fail(path, "scenes", "expected the list of a results record")
    for i, s in enumerate(doc["scenes"]):
        if not isinstance(s, dict):
            raise _fail(path, f"scenes[{i}]", "expected a mapping")
        if not isinstance(s.get("name"), str) or not s["name"]:
            raise _fail(path, f"scenes[{i}].name", "expected the scene's name (a string)")
        for key, kind, name in (("gates", list, "a list"), ("timings", dict, "a mapping"),
                                ("file", str, "a string")):
            if key in s and s[key] is not None and not isinstance(s[key], kind):
                raise _fail(path, f"scenes[{i}].{key}", f"expected {name}")
        for j, g in enumerate(s.get("gates") or []):
            if not isinstance(g, dict):
                raise _fail(path, f"scenes[{i}].gates[{j}]", "expected a mapping")
    for key in ("summary", "provenance"):
        if doc.get(key) is not None and not isinstance(doc[key], dict):
            raise _fail(path, key, "expected a mapping")
    return doc
