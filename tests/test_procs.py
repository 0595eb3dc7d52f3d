"""Children never outlive raycheck (issue 12, item 1): process groups, parent-death
signals, rlimits, run folders, SIGTERM/SIGINT and kill -9.

The kill tests start real commands (POV-Ray, the Mitsuba worker, a render's
pool), record every descendant by walking /proc before the kill, and require
that none of them is alive 2 s after it and that no run folder is left.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml
from conftest import require_reference

from raycheck.tracer import procs

SUITE = Path(__file__).resolve().parents[1] / "reports" / "suites" / "default"
RAYCHECK = str(Path(sys.executable).with_name("raycheck"))


# ---- helpers: the process tree from /proc ---------------------------------------------


def _stat(pid: int):
    try:
        data = Path(f"/proc/{pid}/stat").read_bytes()
    except OSError:
        return None
    rest = data[data.rfind(b")") + 2:].split()
    return {"state": rest[0].decode(), "ppid": int(rest[1]), "pgid": int(rest[2]), "start": rest[19].decode()}


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def descendants(root: int) -> dict[int, tuple[str, str]]:
    """{pid: (start time, command line)} of every process below ``root``, and of their groups."""
    table = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            st = _stat(int(name))
            if st:
                table[int(name)] = st
    out, frontier = {}, [root]
    while frontier:
        p = frontier.pop()
        for pid, st in table.items():
            if st["ppid"] == p and pid not in out:
                out[pid] = (st["start"], _cmdline(pid))
                frontier.append(pid)
    groups = {table[p]["pgid"] for p in out if p in table} - {os.getpgid(0)}
    for pid, st in table.items():
        if st["pgid"] in groups and pid not in out and pid != root:
            out[pid] = (st["start"], _cmdline(pid))
    return out


def alive(procs_seen: dict[int, tuple[str, str]]) -> dict[int, str]:
    """Those of ``procs_seen`` that still run (same pid and start time, not a zombie)."""
    left = {}
    for pid, (start, cmd) in procs_seen.items():
        st = _stat(pid)
        if st and st["start"] == start and st["state"] != "Z":
            left[pid] = cmd
    return left


def catches(pid: int, sig: int) -> bool:
    """Whether the process has a handler for ``sig`` (SigCgt in /proc/PID/status)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("SigCgt:"):
                return bool(int(line.split()[1], 16) & (1 << (sig - 1)))
    except OSError:
        pass
    return False


def run_folders(tmp: Path) -> list[str]:
    return sorted(p.name for p in tmp.iterdir() if p.name.startswith("raycheck-"))


def wait_for(pred, timeout: float, step: float = 0.05):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        v = pred()
        if v:
            return v
        time.sleep(step)
    return pred()


def kill_and_check(proc: subprocess.Popen, sig: int, *, want_child: str, tmp: Path, start_timeout: float = 60):
    """Wait until a descendant whose program (or, for Python, script) contains ``want_child`` runs,
    send ``sig``, and check that nothing of it survives."""
    def prog(cmd):
        argv = cmd.split()
        return " ".join(argv[:4]) if argv and "python" in argv[0] else (argv[0] if argv else "")
    seen = wait_for(lambda: (lambda d: d if any(want_child in prog(c) for _, c in d.values()) else None)(
        descendants(proc.pid)), start_timeout)
    if proc.poll() is not None:
        out, err = proc.communicate()
        pytest.fail(f"the command ended before the kill (rc {proc.returncode}): {err[-500:]}")
    assert seen, f"no {want_child!r} process appeared below {proc.pid} within {start_timeout} s"
    time.sleep(0.3)
    seen = {**seen, **descendants(proc.pid)}
    assert run_folders(tmp), "the command should have a run folder while it runs"
    os.kill(proc.pid, sig)
    rc = proc.wait(timeout=30)
    t_kill = time.monotonic()
    left = wait_for(lambda: not alive(seen) and not run_folders(tmp), 2.0)
    assert not alive(seen), f"still running {time.monotonic() - t_kill:.1f} s after the kill: {alive(seen)}"
    assert not run_folders(tmp), f"run folders left: {run_folders(tmp)}"
    assert left
    return rc


def start_cli(args: list[str], tmp: Path, **env) -> subprocess.Popen:
    e = dict(os.environ, TMPDIR=str(tmp), RAYCHECK_CACHE_DIR=str(tmp / "cache"), **env)
    return subprocess.Popen([RAYCHECK] + args, env=e, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def heavy_scene(tmp: Path, *, resolution=(640, 480), name="heavy.yaml") -> Path:
    doc = yaml.safe_load((SUITE / "26_showcase.yaml").read_text())
    doc["camera"]["resolution"] = list(resolution)
    doc["render"]["max_depth"] = 12
    p = tmp / name
    p.write_text(yaml.safe_dump(doc))
    return p


# ---- the module's own contract -----------------------------------------------------------


def test_run_applies_limits_from_the_table_and_keeps_a_lower_hard_limit():
    r = procs.run(["sh", "-c", "ulimit -v; ulimit -t; ulimit -c"], timeout=10, text=True)
    v, t, c = r.stdout.split()
    assert int(v) * 1024 == procs.default_limits().address_space
    assert int(t) == procs.default_limits().cpu_seconds
    assert c == "0"
    # Under a lower hard limit the child gets that limit instead of an error in the child.
    code = ("import resource; resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30)); "
            "from raycheck.tracer import procs; "
            "print(procs.run(['sh', '-c', 'ulimit -v'], timeout=10, text=True).stdout.strip())")
    for extra in ({}, {"RAYCHECK_PROCS_PREEXEC": "1"}):
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                             env=dict(os.environ, **extra))
        assert out.returncode == 0, out.stderr
        assert int(out.stdout) * 1024 == 3 << 30


def test_timeout_kills_the_whole_group():
    before = set(procs.live_groups())  # e.g. a persistent Mitsuba worker of an earlier test in this process
    with procs.run_folder("t") as d:
        pidfile = d / "pid"
        with pytest.raises(subprocess.TimeoutExpired):
            procs.run(["sh", "-c", f"sleep 60 & echo $! > {pidfile}; wait"], timeout=1.0)
        grandchild = int(pidfile.read_text())
        assert wait_for(lambda: _stat(grandchild) is None or _stat(grandchild)["state"] == "Z", 2.0)
    assert set(procs.live_groups()) <= before


def test_run_folder_marker_removal_and_stale_sweep(tmp_path):
    with procs.run_folder("t", root=tmp_path) as d:
        pid, start, ns = (d / procs.MARKER).read_text().split()
        assert int(pid) == os.getpid()
        assert str(d) in procs.live_folders()
        assert procs.sweep_stale_run_folders(tmp_path) == []  # our own: kept
    assert not d.exists() and str(d) not in procs.live_folders()
    # A folder whose owner is dead is swept; one without a marker, and one of a live owner, are kept.
    dead = subprocess.run([sys.executable, "-c", textwrap.dedent(f"""
        import os
        from raycheck.tracer import procs
        d = procs.make_run_folder("dead", root={str(tmp_path)!r})
        print(d, os.getpid(), flush=True)
        os._exit(0)   # no cleanup: a crashed owner
    """)], capture_output=True, text=True, timeout=60)
    stale, dead_pid = dead.stdout.split()
    stale = Path(stale)
    wait_for(lambda: not stale.exists(), 2.0)  # the reaper may already have removed it
    stale.mkdir(exist_ok=True)
    (stale / procs.MARKER).write_text(f"{dead_pid} 1 {os.readlink('/proc/self/ns/pid')}\n")  # dead owner
    foreign = tmp_path / "raycheck-nomarker-x"
    foreign.mkdir()
    with procs.run_folder("live", root=tmp_path) as live:
        removed = procs.sweep_stale_run_folders(tmp_path)
        assert removed == [str(stale)]
        assert live.exists() and foreign.exists()


def _child_script(tmp: Path, body: str) -> Path:
    p = tmp / "child.py"
    p.write_text(textwrap.dedent("""
        import sys, time
        from raycheck.tracer import procs
        procs.install_signal_handlers()
        with procs.run_folder("script") as d:
            p = procs.popen(["sh", "-c", "sleep 60 & sleep 60; wait"])
            print(d, flush=True)
    """) + textwrap.indent(textwrap.dedent(body), "    "))
    return p


# A script's uncaught KeyboardInterrupt ends it by SIGINT (-2); the CLI catches it and exits 130.
@pytest.mark.parametrize("sig,expected", [(signal.SIGKILL, -9), (signal.SIGTERM, 143), (signal.SIGINT, -2)])
@pytest.mark.parametrize("pool", [False, True], ids=["child", "fork-pool"])
def test_no_descendant_or_folder_survives_a_signal(tmp_path, sig, expected, pool):
    body = """
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor
        with ProcessPoolExecutor(2, mp_context=mp.get_context("fork")) as pool:
            list(pool.map(time.sleep, [60, 60]))
    """ if pool else "p.wait()\n"
    script = _child_script(tmp_path, body)
    proc = subprocess.Popen([sys.executable, str(script)], env=dict(os.environ, TMPDIR=str(tmp_path)),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    want = "python" if pool else "sleep"
    wait_for(lambda: sum(want in c for _, c in descendants(proc.pid).values()) >= 2, 20)
    rc = kill_and_check(proc, sig, want_child=want, tmp=tmp_path)
    assert rc == expected


# ---- real commands: POV-Ray, Mitsuba, a render ----------------------------------------


@pytest.mark.parametrize("sig,expected", [(signal.SIGKILL, -9), (signal.SIGTERM, 143), (signal.SIGINT, 130)],
                         ids=["kill-9", "sigterm", "sigint"])
def test_killed_povray_reference_leaves_nothing(tmp_path, sig, expected):
    require_reference("povray")
    scene = heavy_scene(tmp_path, resolution=(800, 600))
    proc = start_cli(["reference", str(scene), "--renderer", "povray", "--samples", "3", "--no-cache",
                      "-o", str(tmp_path / "out.exr")], tmp_path)
    rc = kill_and_check(proc, sig, want_child="/usr/bin/povray", tmp=tmp_path)
    assert rc == expected
    assert not (tmp_path / "out.exr").exists()


@pytest.mark.parametrize("sig,expected", [(signal.SIGKILL, -9), (signal.SIGTERM, 143)], ids=["kill-9", "sigterm"])
def test_killed_mitsuba_reference_leaves_nothing(tmp_path, sig, expected):
    require_reference("mitsuba")
    scene = heavy_scene(tmp_path, resolution=(640, 480))
    proc = start_cli(["reference", str(scene), "--renderer", "mitsuba", "--samples", "8", "--no-cache",
                      "-o", str(tmp_path / "out.exr")], tmp_path)
    rc = kill_and_check(proc, sig, want_child="_mitsuba_worker", tmp=tmp_path)
    assert rc == expected


def test_a_render_starts_no_child_process(monkeypatch):
    # The kill test below watches for children for 2 s only; this one sees every Popen of a
    # whole render (once ctypes.util.find_library started /sbin/ldconfig from tracer/_malloc.py).
    from raycheck.reports.suite import BUILTIN_SUITE
    from raycheck.tracer import _malloc, load_scene, render

    monkeypatch.setattr(_malloc, "_libc", [])  # loaded again here, even after other tests
    started = []
    real = subprocess.Popen.__init__
    def spy(self, *a, **k):
        started.append(a or k)
        real(self, *a, **k)

    monkeypatch.setattr(subprocess.Popen, "__init__", spy)
    for backend in ("numba", "numpy"):
        render(load_scene(BUILTIN_SUITE / "09_shadow.yaml"), backend=backend, threads=2)
    assert started == []


@pytest.mark.parametrize("sig,expected", [(signal.SIGKILL, -9), (signal.SIGTERM, 143), (signal.SIGINT, 130)],
                         ids=["kill-9", "sigterm", "sigint"])
def test_killed_render_leaves_nothing(tmp_path, sig, expected):
    """The render traces its tiles in threads of its own process: there is no worker to leave behind."""
    # 1280x960: the compiled backend renders 640x480 in ~2.5 s on 2 threads, too close to the 2 s watched below.
    scene = heavy_scene(tmp_path, resolution=(1280, 960))
    out = tmp_path / "out" / "out.exr"
    out.parent.mkdir()
    proc = start_cli(["render", str(scene), "-q", "-o", str(out), "--threads", "2"], tmp_path)
    assert wait_for(lambda: catches(proc.pid, signal.SIGTERM), 60), "the CLI installed no SIGTERM handler"
    seen = {}
    t0 = time.monotonic()
    while time.monotonic() - t0 < 2.0:
        seen.update(descendants(proc.pid))
        time.sleep(0.1)
    assert proc.poll() is None, "the render finished before the kill; make the scene heavier"
    assert seen == {}, f"the render started child processes: {seen}"
    os.kill(proc.pid, sig)
    t_kill = time.monotonic()
    assert proc.wait(timeout=30) == expected
    assert time.monotonic() - t_kill < 2.0 + 2.0, "the render took too long to stop"
    wait_for(lambda: not alive(seen), 2.0)
    assert not alive(seen), f"still running after the kill: {alive(seen)}"
    assert list(out.parent.iterdir()) == [], "no image and no temporary file may be left"
    assert run_folders(tmp_path) == []


@pytest.mark.parametrize("sig,expected", [(signal.SIGKILL, -9), (signal.SIGTERM, 143)], ids=["kill-9", "sigterm"])
def test_killed_parallel_suite_leaves_nothing(tmp_path, sig, expected):
    """``suite -j 2``: pool workers, and the POV-Ray and Mitsuba processes under them."""
    require_reference("povray")
    scenes = [str(SUITE / n) for n in ("02_sphere.yaml", "09_shadow.yaml", "13_mirror.yaml")]
    proc = start_cli(["suite", *scenes, "-j", "2", "--no-cache", "-q"], tmp_path)

    def renderer_running():
        d = descendants(proc.pid)
        progs = [c.split()[0] if c.split() else "" for _, c in d.values()]
        return d if any(p.endswith("povray") for p in progs) or any("_mitsuba_worker" in c for _, c in d.values()) \
            else None
    assert wait_for(renderer_running, 120), "no renderer started below the suite's workers"
    seen = {}
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.5:
        seen.update(descendants(proc.pid))
        time.sleep(0.05)
    assert proc.poll() is None
    os.kill(proc.pid, sig)
    assert proc.wait(timeout=30) == expected
    wait_for(lambda: not alive(seen) and not run_folders(tmp_path), 2.0)
    assert not alive(seen), f"still running after the kill: {alive(seen)}"
    assert run_folders(tmp_path) == []


def test_povray_reference_under_a_lower_address_space_limit(tmp_path):
    """The 8 GiB limit is clamped to the hard limit raycheck runs under (it used to fail in preexec_fn)."""
    require_reference("povray")
    import resource

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (4 << 30, 4 << 30))
    e = dict(os.environ, TMPDIR=str(tmp_path), RAYCHECK_CACHE_DIR=str(tmp_path / "cache"))
    r = subprocess.run([RAYCHECK, "reference", str(SUITE / "02_sphere.yaml"), "--renderer", "povray", "--no-cache",
                        "-o", str(tmp_path / "out.exr")], env=e, capture_output=True, text=True, timeout=120,
                       preexec_fn=limit)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "out.exr").exists()
    assert run_folders(tmp_path) == []
