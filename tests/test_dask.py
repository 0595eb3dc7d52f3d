"""The suite on a real Dask cluster: a scheduler and two workers on 127.0.0.1, started here.

Checks that ``--dask tcp://...`` gives the same verdicts and gate values as a
local run, that a worker killed under a scene costs one retry and nothing
else, and that a scene whose worker dies twice is ERROR while the run goes on.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml

distributed = pytest.importorskip("distributed")

from raycheck.cli import main  # noqa: E402
from raycheck.reports.suite import BUILTIN_SUITE  # noqa: E402

SCENES = ("02_sphere", "04_cube", "05_cylinder")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _scenes(tmp_path) -> list[Path]:
    out = []
    for name in SCENES:
        doc = yaml.safe_load((BUILTIN_SUITE / f"{name}.yaml").read_text())
        doc.get("suite", {}).pop("error_vs_time", None)  # keep the test short
        p = tmp_path / "scenes" / f"{name}.yaml"
        p.parent.mkdir(exist_ok=True)
        p.write_text(yaml.safe_dump(doc))
        out.append(p)
    return out


class Cluster:
    """``dask scheduler`` and ``dask worker`` processes, each in its own session (killed by group)."""

    def __init__(self, log_dir: Path):
        self.port = _free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        self.log_dir = log_dir
        self.procs: list[subprocess.Popen] = []
        self.workers: list[subprocess.Popen] = []

    def _start(self, args, name, env=None):
        log = open(self.log_dir / f"{name}.log", "w")
        p = subprocess.Popen([sys.executable, "-m", "dask", *args], stdout=log, stderr=subprocess.STDOUT,
                             start_new_session=True, env={**os.environ, **(env or {})})
        self.procs.append(p)
        return p

    def start(self, n_workers=2, timeout=60.0):
        # One retry after a worker death is raycheck's rule; the scheduler enforces it.
        self._start(["scheduler", "--host", "127.0.0.1", "--port", str(self.port), "--no-dashboard"], "scheduler",
                    env={"DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "1"})
        for i in range(n_workers):
            self.workers.append(self._start(["worker", self.address, "--nthreads", "1", "--host", "127.0.0.1",
                                             "--no-dashboard"], f"worker{i}"))
        with distributed.Client(self.address, timeout=timeout) as c:
            c.wait_for_workers(n_workers, timeout=timeout)

    def kill_worker_holding(self, pid: int) -> bool:
        """Kill (by process group) the worker whose group holds process ``pid``."""
        try:
            group = os.getpgid(pid)
        except ProcessLookupError:
            return False
        for w in self.workers:
            if w.pid == group and w.poll() is None:
                os.killpg(group, signal.SIGKILL)
                w.wait(timeout=10)
                return True
        return False

    def stop(self):
        for p in reversed(self.procs):
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        for p in self.procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass

    def logs(self) -> str:
        return "\n".join(f"--- {f.name}\n{f.read_text()[-2000:]}" for f in sorted(self.log_dir.glob("*.log")))


@pytest.fixture
def cluster(tmp_path):
    (tmp_path / "logs").mkdir()
    c = Cluster(tmp_path / "logs")
    try:
        c.start()
        yield c
    finally:
        c.stop()


def _run(args, out: Path) -> dict:
    status = main(["suite", *args, "-q", "--json", str(out)])
    rec = json.loads(out.read_text())
    assert rec["summary"]["exit_status"] == status
    return rec


def _values(rec) -> dict:
    """{scene: (status, {gate[ref]: (status, value)})}: everything that must match bit for bit."""
    return {s["name"]: (s["status"], {f"{g['name']}[{g['reference']}]": (g["status"], g.get("value"))
                                      for g in s["gates"]}) for s in rec["scenes"]}


# A tracer for the kill tests: raycheck's own renderer, but for the scene named by
# RAYCHECK_TEST_TARGET it either waits to be killed once (mode "once": a marker file
# holds the pid of the worker running it) or kills its worker every time (mode "always").
_TRACER = textwrap.dedent("""
    import os, signal, subprocess, sys, time
    scene, out, marker, target, mode = sys.argv[1:6]
    if os.path.basename(scene).startswith(target):
        if mode == "always":
            ppid = os.getppid()  # only a Dask worker process, never whatever adopted us
            with open(f"/proc/{ppid}/cmdline", "rb") as f:
                if b"multiprocessing" in f.read():
                    os.kill(ppid, signal.SIGKILL)
            time.sleep(30)
        elif not os.path.exists(marker):
            with open(marker + ".tmp", "w") as f:
                f.write(str(os.getppid()))
            os.replace(marker + ".tmp", marker)
            time.sleep(30)  # killed with its worker long before this ends
    sys.exit(subprocess.call([sys.executable, "-m", "raycheck", "render", scene, "-o", out, "-q"]))
""")


def _tracer(tmp_path, mode):
    script = tmp_path / "tracer.py"
    script.write_text(_TRACER)
    marker = tmp_path / f"marker-{mode}"
    return f"{sys.executable} {script} {{scene}} {{out}} {marker} 04_cube {mode}", marker


def test_dask_equals_local_and_survives_a_killed_worker(tmp_path, cluster):
    scenes = [str(p) for p in _scenes(tmp_path)]
    local = _run(scenes, tmp_path / "local.json")
    remote = _run([*scenes, "--dask", cluster.address], tmp_path / "dask.json")
    assert [s["name"] for s in remote["scenes"]] == [s["name"] for s in local["scenes"]]
    assert _values(remote) == _values(local), cluster.logs()

    # Kill the worker running 04_cube mid-scene: the scene runs again on the other worker.
    import threading

    cmd, marker = _tracer(tmp_path, "once")
    killed = []

    def killer():
        t_end = time.monotonic() + 60
        while time.monotonic() < t_end and not marker.exists():
            time.sleep(0.05)
        if marker.exists():
            killed.append(cluster.kill_worker_holding(int(marker.read_text())))

    th = threading.Thread(target=killer, daemon=True)
    th.start()
    # The tracer writes a marker outside its folder for the killer: no sandbox (it would stop that).
    ext = _run([*scenes, "--dask", cluster.address, "--tracer", cmd, "--tracer-sandbox", "off"], tmp_path / "kill.json")
    th.join(timeout=70)
    assert killed == [True], "the test did not manage to kill a worker mid-scene\n" + cluster.logs()
    # Same verdicts as the same tracer on the local pool (no worker died there).
    marker.unlink()
    marker.write_text("0")  # the local run must not wait to be killed
    ref = _run([*scenes, "--tracer", cmd, "--tracer-sandbox", "off"], tmp_path / "kill-local.json")
    assert _values(ext) == _values(ref)
    assert {s["name"]: s["status"] for s in ext["scenes"]}["04_cube"] != "error"


def test_a_scene_whose_worker_dies_twice_is_error_and_the_run_goes_on(tmp_path, cluster):
    scenes = [str(p) for p in _scenes(tmp_path)]
    cmd, _ = _tracer(tmp_path, "always")
    status = main(["suite", *scenes, "-q", "--dask", cluster.address, "--tracer", cmd, "--tracer-sandbox", "off",
                   "--json", str(tmp_path / "r.json")])
    rec = json.loads((tmp_path / "r.json").read_text())
    by = {s["name"]: s for s in rec["scenes"]}
    assert by["04_cube"]["status"] == "error", cluster.logs()
    assert "died" in by["04_cube"]["error"]
    assert all(by[n]["status"] != "error" for n in ("02_sphere", "05_cylinder"))
    assert status == (1 if any(s["status"] == "fail" for s in rec["scenes"]) else 3)
