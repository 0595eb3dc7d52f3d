"""The local executors and the progress display (no Dask needed).

- The spawned pool's workers die with their parent (a parent-death signal).
- A pool worker killed under a scene costs one retry; a scene that kills its
  worker every time is ERROR, and the other scenes are unaffected.
- Plain progress (not a TTY): timestamped lines naming the scene and its stage.
"""

from __future__ import annotations

import io
import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time

import yaml

from raycheck.cli import main
from raycheck.reports.pipeline.progress import PlainDisplay, make_display, reporting, stage
from raycheck.reports.services.executors import PoolExecutor, parse_dask
from raycheck.reports.suite import BUILTIN_SUITE


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie has died already
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def test_pool_workers_die_with_their_parent(tmp_path):
    pidfile = tmp_path / "worker.pid"
    # The task must be importable by the spawned worker: put it in a module of its own.
    (tmp_path / "sleeper.py").write_text(textwrap.dedent(f"""
        import os, time
        def sleep(_):
            with open({str(pidfile)!r} + ".tmp", "w") as f:
                f.write(str(os.getpid()))
            os.replace({str(pidfile)!r} + ".tmp", {str(pidfile)!r})
            time.sleep(60)
    """))
    (tmp_path / "parent.py").write_text(textwrap.dedent("""
        import sleeper
        from raycheck.reports.services.executors import PoolExecutor
        if __name__ == "__main__":
            PoolExecutor(1).map(sleeper.sleep, [None], keys=["a"], lost=lambda t, w: w)
    """))
    parent = subprocess.Popen([sys.executable, str(tmp_path / "parent.py")], cwd=tmp_path,
                              env={**os.environ, "PYTHONPATH": str(tmp_path)}, start_new_session=True)
    try:
        t_end = time.monotonic() + 60
        while not pidfile.exists() and time.monotonic() < t_end:
            time.sleep(0.05)
        assert pidfile.exists(), "the pool worker never started"
        worker = int(pidfile.read_text())
        assert _alive(worker)
        parent.kill()  # SIGKILL: no clean-up code of the parent runs
        parent.wait(timeout=10)
        t_end = time.monotonic() + 10
        while _alive(worker) and time.monotonic() < t_end:
            time.sleep(0.05)
        assert not _alive(worker), "the pool worker outlived its parent"
    finally:
        try:
            os.killpg(parent.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


_KILLER = textwrap.dedent("""
    # raycheck's renderer, except that it kills the pool worker running it: 02_sphere once
    # (a marker file remembers), 04_cube every time, but never before 02_sphere has.
    import os, signal, subprocess, sys, time
    scene, out, marker = sys.argv[1:4]
    name = os.path.basename(scene)

    def kill_worker():
        ppid = os.getppid()  # only a pool worker, never whatever adopted us
        with open(f"/proc/{ppid}/cmdline", "rb") as f:
            if b"multiprocessing" in f.read():
                os.kill(ppid, signal.SIGKILL)
        time.sleep(30)
        os._exit(1)

    if name.startswith("02_sphere") and not os.path.exists(marker):
        open(marker, "a").close()
        kill_worker()
    if name.startswith("04_cube"):
        t_end = time.monotonic() + 20
        while not os.path.exists(marker) and time.monotonic() < t_end:
            time.sleep(0.05)
        time.sleep(0.5)
        kill_worker()
    sys.exit(subprocess.call([sys.executable, "-m", "raycheck", "render", scene, "-o", out, "-q"]))
""")


def _suite(tmp_path):
    out = []
    for name in ("02_sphere", "04_cube"):
        doc = yaml.safe_load((BUILTIN_SUITE / f"{name}.yaml").read_text())
        doc.setdefault("suite", {})["references"] = ["povray"]
        doc["suite"].pop("error_vs_time", None)
        p = tmp_path / f"{name}.yaml"
        p.write_text(yaml.safe_dump(doc))
        out.append(str(p))
    (tmp_path / "killer.py").write_text(_KILLER)
    return out


def _statuses(path):
    return {s["name"]: s["status"] for s in json.loads(path.read_text())["scenes"]}


def test_a_killed_pool_worker_costs_one_retry_then_the_scene_is_error(tmp_path, capfd):
    scenes = _suite(tmp_path)
    main(["suite", *scenes, "-q", "--json", str(tmp_path / "ref.json")])  # inline, raycheck's own tracer
    ref = _statuses(tmp_path / "ref.json")
    assert "error" not in ref.values()
    capfd.readouterr()

    killer = f"{sys.executable} {tmp_path / 'killer.py'} {{scene}} {{out}} {tmp_path / 'marker'}"
    # The tracer kills its pool worker and writes a marker outside its folder: no sandbox (it would stop both).
    status = main(["suite", *scenes, "-j", "2", "--tracer", killer, "--tracer-sandbox", "off",
                   "--json", str(tmp_path / "k.json")])
    got = _statuses(tmp_path / "k.json")
    err = capfd.readouterr().err
    # 02_sphere lost its worker once and ran again; 04_cube lost it twice and is ERROR.
    assert got == {"02_sphere": ref["02_sphere"], "04_cube": "error"}, err
    assert re.search(r"retry 02_sphere: its worker process died", err)
    assert "died twice" in json.loads((tmp_path / "k.json").read_text())["scenes"][1]["error"]
    assert status == (1 if "fail" in got.values() else 3)


def test_plain_progress_is_timestamped_lines_with_the_stage():
    buf = io.StringIO()
    assert isinstance(make_display(2, stream=buf), PlainDisplay)  # a StringIO is not a terminal
    d = PlainDisplay(2, stream=buf, where="a pool")
    events = []
    with reporting("02_sphere", lambda ev: events.append(ev)):
        stage("rendering")
        stage("references: povray")
    stage("outside")  # no-op outside a reporting block
    d("start", "02_sphere", {"worker": "pid 12"})
    for ev in events:
        d("stage", ev["key"], ev)
    d("retry", "02_sphere", {"why": "its worker died"})
    d("done", "02_sphere", {"result": {"status": "pass", "gates": []}})
    lines = buf.getvalue().splitlines()
    assert [e["stage"] for e in events] == ["rendering", "references: povray"]
    assert all(re.match(r"\d\d:\d\d:\d\d ", ln) for ln in lines) and "\r" not in buf.getvalue()
    text = "\n".join(lines)
    for want in ("running 2 scene(s) on a pool", "start 02_sphere on pid 12", "02_sphere: rendering",
                 "02_sphere: references: povray", "retry 02_sphere: its worker died", "[1/2] pass"):
        assert want in text
    assert make_display(2, quiet=True) is None


def test_dask_addresses_are_checked():
    assert parse_dask("local") == ("local", None)
    assert parse_dask("local:3") == ("local", 3)
    assert parse_dask("tcp://10.0.0.5:8786") == ("address", "tcp://10.0.0.5:8786")
    for bad in ("local:0", "10.0.0.5:8786", "loca"):
        try:
            parse_dask(bad)
        except Exception as e:
            assert "tcp://HOST:PORT" in str(e) or "N >= 1" in str(e)
        else:
            raise AssertionError(bad)
    assert PoolExecutor(2, threads=1).describe().startswith("local pool of 2")
