"""Progress of a suite run: which scenes are running, and the stage each is in.

Two halves:

- In a task (this process, a pool worker or a Dask worker), the suite calls
  :func:`stage` at the start of each stage ("rendering", "references",
  "gates", ...). Outside :func:`reporting` that is a no-op, so the per-scene
  function stays usable on its own.
- In the process that runs the suite, a display receives the executor's
  events (``start``, ``stage``, ``retry``, ``done``): :class:`RichDisplay`
  on a terminal (a live table of running scenes and a bar), and
  :class:`PlainDisplay` elsewhere (CI logs): one timestamped line per event
  that matters, never a carriage return. :func:`make_display` picks one.
"""

from __future__ import annotations

import contextlib
import datetime
import sys
import threading
import time
from collections.abc import Callable
from typing import TextIO

__all__ = ["stage", "reporting", "PlainDisplay", "RichDisplay", "make_display", "STAGES"]

# The stages a scene goes through, in order (the pipeline may name more).
STAGES = ("rendering", "references", "gates")

_local = threading.local()


@contextlib.contextmanager
def reporting(key: str, sink: Callable[[dict], None]):
    """Within this block, :func:`stage` sends ``{"key", "stage", "t", ...}`` to ``sink``."""
    prev = getattr(_local, "ctx", None)
    _local.ctx = (key, sink)
    try:
        yield
    finally:
        _local.ctx = prev


def stage(name: str, **info) -> None:
    """Say that the current scene has entered stage ``name`` (a no-op outside :func:`reporting`)."""
    ctx = getattr(_local, "ctx", None)
    if ctx is None:
        return
    key, sink = ctx
    try:
        sink({"key": key, "stage": name, "t": time.time(), **info})
    except Exception:  # a progress message is never worth a scene
        pass


def _status_of(rec) -> str:
    """A scene result's verdict (a pipeline SceneResult, or a record dict)."""
    v = rec.get("verdict") or rec.get("status") if isinstance(rec, dict) else getattr(rec, "verdict", None)
    return str(getattr(v, "value", v) or "?")


def _failed_gates(rec) -> list[str]:
    gates = rec.get("gates", []) if isinstance(rec, dict) else getattr(rec, "gates", [])
    out = []
    for g in gates:
        g = g if isinstance(g, dict) else getattr(g, "as_dict", lambda: {})()
        if g.get("status") == "fail":
            out.append(f"{g.get('name')}[{g.get('reference')}]" if g.get("reference") else str(g.get("name")))
    return out


class _Base:
    def __init__(self, total: int, *, where: str = ""):
        self.total = total
        self.where = where
        self.done = 0
        self.running: dict[str, dict] = {}  # key -> {"stage", "since", "worker"}
        self.t0 = time.time()
        self.lock = threading.Lock()  # a live display redraws from its own thread

    def __call__(self, kind: str, key: str, info: dict) -> None:
        with self.lock:
            info = self._note(kind, key, info)
        self.show(kind, key, info)

    def _note(self, kind: str, key: str, info: dict) -> dict:
        now = time.time()
        if kind == "start":
            self.running[key] = {"stage": "started", "since": now, "worker": info.get("worker", "")}
        elif kind == "stage":
            entry = self.running.setdefault(key, {"stage": "", "since": now, "worker": ""})
            entry["stage"] = info.get("stage", "")
            entry["stage_since"] = now
        elif kind == "done":
            finished = self.running.pop(key, None)
            self.done += 1
            info = dict(info, seconds=now - finished["since"] if finished else 0.0)
        return info

    def show(self, kind, key, info):
        raise NotImplementedError

    def close(self):
        return None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class PlainDisplay(_Base):
    """Timestamped lines for logs: a scene starting, changing stage, retried, and done."""

    def __init__(self, total: int, *, stream: TextIO | None = None, where: str = "", stages: bool = True):
        super().__init__(total, where=where)
        self.stream = stream or sys.stderr
        self.stages = stages
        if where:
            self._line(f"running {total} scene(s) on {where}")

    def _line(self, text: str):
        stamp = datetime.datetime.now().strftime("%H:%M:%S")
        print(f"{stamp} {text}", file=self.stream, flush=True)

    def show(self, kind, key, info):
        n = f"[{self.done:>{len(str(self.total))}}/{self.total}]"
        if kind == "start":
            w = info.get("worker")
            self._line(f"{n} start {key}" + (f" on {w}" if w and w != "main" else ""))
        elif kind == "stage" and self.stages:
            self._line(f"{n} {key}: {info.get('stage', '')}")
        elif kind == "retry":
            self._line(f"{n} retry {key}: {info.get('why', '')}")
        elif kind == "done":
            rec = info.get("result")
            failed = _failed_gates(rec)
            extra = ("  fails: " + ", ".join(failed)) if failed else ""
            self._line(f"{n} {_status_of(rec):<10} {key} {info.get('seconds', 0.0):6.1f} s{extra}")


class RichDisplay(_Base):
    """A live table of the running scenes (stage, time in it, worker) above a progress bar."""

    def __init__(self, total: int, *, console=None, where: str = ""):
        super().__init__(total, where=where)
        from rich.console import Console
        from rich.live import Live
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        self.console = console or Console(stderr=True)
        self.bar = Progress(TextColumn("[bold]suite"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                            TextColumn("{task.description}"), console=self.console)
        self.task = self.bar.add_task(where, total=total)
        # get_renderable: every refresh redraws, so the time in each stage keeps counting.
        self.live = Live(console=self.console, refresh_per_second=4, transient=True, get_renderable=self._render)
        self.live.start()

    def _render(self):
        from rich.console import Group
        from rich.table import Table

        t = Table(box=None, pad_edge=False, show_header=bool(self.running))
        t.add_column("scene")
        t.add_column("stage")
        t.add_column("for", justify="right")
        t.add_column("worker", style="dim")
        now = time.time()
        with self.lock:
            running = sorted(((k, dict(e)) for k, e in self.running.items()), key=lambda kv: kv[1]["since"])
        for key, e in running:
            t.add_row(key, e.get("stage", ""), f"{now - e.get('stage_since', e['since']):.1f} s", e.get("worker", ""))
        return Group(t, self.bar)

    def show(self, kind, key, info):
        if kind == "done":
            self.bar.update(self.task, completed=self.done)
            rec = info.get("result")
            status = _status_of(rec)
            colour = {"pass": "green", "fail": "red", "error": "magenta",
                      "not supported": "cyan"}.get(status.lower(), "yellow")
            failed = _failed_gates(rec)
            extra = ("  fails: " + ", ".join(failed)) if failed else ""
            self.console.print(f"[{colour}]{status:<10}[/] {key} {info.get('seconds', 0.0):6.1f} s{extra}")
        elif kind == "retry":
            self.console.print(f"[yellow]retry[/] {key}: {info.get('why', '')}")
        self.live.refresh()

    def close(self):
        self.live.stop()


def make_display(total: int, *, stream: TextIO | None = None, where: str = "", quiet: bool = False,
                 force_plain: bool = False):
    """A display for ``total`` scenes: rich on a terminal, plain lines otherwise, None when quiet."""
    if quiet:
        return None
    stream = stream or sys.stderr
    if not force_plain and getattr(stream, "isatty", lambda: False)():
        try:
            return RichDisplay(total, where=where)
        except ImportError:
            pass
    return PlainDisplay(total, stream=stream, where=where)
