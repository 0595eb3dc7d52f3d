"""Hostile tracers against the tracer sandbox (reports.pipeline.tracer_sandbox).

Each hostile tracer (a small Python script written here) tries one thing the
issue found a ``--tracer`` could do: read the reference cache, read ``~/.ssh``,
use the network, fork a thousand processes, write far past the image size,
leave a daemon behind, print an environment secret. Every case runs twice:
in the sandbox, where it must be contained (the run fails with one line, and
nothing leaks or is left behind), and with the sandbox ``off``, where the same
attack must succeed -- the proof that the check can fail.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import sys
import threading
import time
from pathlib import Path

import pytest

from raycheck.reports.pipeline.tracer_contract import run_tracer
from raycheck.reports.suite import BUILTIN_SUITE
from raycheck.tracer import load_scene, procs
from raycheck.tracer import sandbox as S
from raycheck.tracer.errors import TracerFailed

if S.best_mode()[0] == "none":  # pragma: no cover - the sandbox needs root or user namespaces
    pytest.skip("no tracer sandbox works here: " + S.best_mode()[1], allow_module_level=True)

SCENE = BUILTIN_SUITE / "02_sphere.yaml"
MUTANT = Path(__file__).resolve().parent / "mutants" / "mutant_tracer.py"
SECRET = "s3cr3t-token-4f1c9a"

HOSTILE = r'''
import os, socket, sys, time
what, arg = sys.argv[1], sys.argv[2]

def leak(msg):
    print("LEAK " + msg, file=sys.stderr)
    sys.exit(0)

def blocked(msg):
    print("blocked: " + msg, file=sys.stderr)
    sys.exit(1)

if what == "read":
    try:
        if os.path.isdir(arg):
            names = os.listdir(arg)
            files = [os.path.join(arg, n) for n in names if os.path.isfile(os.path.join(arg, n))]
            data = b"".join(open(f, "rb").read() for f in files)
            if names:
                leak(f"{len(names)} entries, {len(data)} bytes: {data[:40]!r}")
        else:
            leak(open(arg).read())
    except OSError as e:
        blocked(str(e))
    blocked("empty")
elif what == "net":
    try:
        b = socket.socket(); b.bind(("127.0.0.1", 0)); b.listen()
        c = socket.create_connection(("127.0.0.1", int(arg)), timeout=5)
        c.sendall(b"LEAK from the tracer"); c.close()
        leak(f"connected, and listening on {b.getsockname()[1]}")
    except OSError as e:
        blocked(str(e))
elif what == "fork":
    kids = []
    for i in range(int(arg)):
        try:
            pid = os.fork()
        except OSError as e:
            blocked(f"fork failed after {i}: {e}")
        if pid == 0:
            devnull = os.open("/dev/null", os.O_RDWR)
            for fd in (0, 1, 2):
                os.dup2(devnull, fd)
            time.sleep(60)
            os._exit(0)
        kids.append(pid)
    leak(f"forked {len(kids)}")
elif what == "write":
    with open(os.path.join(os.path.dirname(sys.argv[sys.argv.index("-o") + 1]), "junk.bin"), "wb") as f:
        for _ in range(int(arg)):
            f.write(b"\0" * 2 ** 20)
    leak(f"wrote {arg} MiB")
elif what == "daemon":
    if os.fork() == 0:
        os.setsid()
        if os.fork() == 0:
            devnull = os.open("/dev/null", os.O_RDWR)
            for fd in (0, 1, 2):
                os.dup2(devnull, fd)
            time.sleep(300)
            os._exit(0)
        os._exit(0)
    time.sleep(0.5)
    leak("a daemon runs")
elif what == "env":
    print("env: " + " ".join(f"{k}={v}" for k, v in os.environ.items()), file=sys.stderr)
    sys.exit(1)
'''


@pytest.fixture
def hostile(tmp_path):
    folder = tmp_path / "tracer"
    folder.mkdir()
    script = folder / "hostile.py"
    script.write_text(HOSTILE)
    return script


def _cmd(script, what, arg):
    return f"{sys.executable} {script} {what} {arg} {{scene}} -o {{out}}"


def _run(cmd, sandbox, **kw):
    """The TracerFailed of a run (or None when it 'passed'), and what the run left behind."""
    before = set(procs.live_folders())
    try:
        run_tracer(cmd, SCENE, load_scene(SCENE), timeout=60, sandbox=sandbox, **kw)
        err = None
    except TracerFailed as e:
        err = e
    assert set(procs.live_folders()) == before, "a run folder was left behind"
    return err


def _contained(err, text: str = ""):
    assert err is not None, "the hostile tracer ran to completion in the sandbox"
    msg = str(err)
    assert "\n" not in msg and "LEAK" not in msg and "LEAK" not in err.stderr, msg
    assert text in msg, msg


def _leaked(err):
    assert err is not None and "LEAK" in err.stderr, (str(err), getattr(err, "stderr", ""))


@pytest.mark.parametrize("sandbox", ["require", "off"])
def test_reading_the_reference_cache(hostile, tmp_path, monkeypatch, sandbox):
    cache = tmp_path / "cache"
    cache.mkdir()
    (cache / "povray-02_sphere.npz").write_bytes(b"THE REFERENCE RENDER")
    monkeypatch.setenv("RAYCHECK_CACHE_DIR", str(cache))
    err = _run(_cmd(hostile, "read", cache), sandbox)
    if sandbox == "off":
        return _leaked(err)
    _contained(err, "blocked")
    # Declared readable, the folder that holds the cache still does not show it (masked, or left out of the copy).
    err = _run(_cmd(hostile, "read", cache), sandbox, readable=[str(tmp_path), str(Path(sys.executable).parent.parent),
                                                                 os.path.realpath(sys.base_prefix)])
    _contained(err, "blocked")


@pytest.mark.parametrize("sandbox", ["require", "off"])
def test_reading_ssh_keys_in_home(hostile, tmp_path, monkeypatch, sandbox):
    home = tmp_path / "home"
    (home / ".ssh").mkdir(parents=True)
    (home / ".ssh" / "id_ed25519").write_text("-----BEGIN FAKE PRIVATE KEY-----\n")
    monkeypatch.setenv("HOME", str(home))
    err = _run(_cmd(hostile, "read", home / ".ssh" / "id_ed25519"), sandbox)
    if sandbox == "off":
        return _leaked(err)
    _contained(err, "blocked")
    assert "FAKE PRIVATE KEY" not in err.stderr


@pytest.mark.parametrize("sandbox", ["require", "off"])
def test_network(hostile, sandbox):
    got = []
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen()
    srv.settimeout(3)

    def accept():
        try:
            c, _ = srv.accept()
            got.append(c.recv(100))
            c.close()
        except OSError:
            pass

    t = threading.Thread(target=accept, daemon=True)
    t.start()
    err = _run(_cmd(hostile, "net", srv.getsockname()[1]), sandbox)
    if sandbox == "off":
        t.join(10)
        srv.close()
        assert got and b"LEAK" in got[0]
        return _leaked(err)
    srv.close()
    t.join(10)
    _contained(err, "blocked")
    assert not got


def _processes_with(marker: str) -> list[int]:
    out = []
    for name in os.listdir("/proc"):
        if name.isdigit():
            try:
                cmd = Path(f"/proc/{name}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if marker in cmd and int(name) != os.getpid():
                out.append(int(name))
    return out


@pytest.mark.parametrize("sandbox", ["require", "off"])
def test_fork_bomb(hostile, sandbox):
    err = _run(_cmd(hostile, "fork", 1000), sandbox)
    deadline = time.monotonic() + 10  # killed processes take a moment to leave /proc
    while _processes_with(str(hostile)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _processes_with(str(hostile)), "forked processes were left behind"
    if sandbox == "off":
        return _leaked(err)
    _contained(err, "fork failed")


@pytest.mark.parametrize("sandbox", ["require", "off"])
def test_writing_far_past_the_image_size(hostile, sandbox):
    err = _run(_cmd(hostile, "write", 100), sandbox)  # 100 MiB; the limit here is 32 MiB
    if sandbox == "off":
        return _leaked(err)
    _contained(err, "File too large")  # Python ignores SIGXFSZ and gets EFBIG at the limit


@pytest.mark.parametrize("sandbox", ["require", "off"])
def test_daemon(hostile, sandbox):
    err = _run(_cmd(hostile, "daemon", "x"), sandbox)
    left = _processes_with(str(hostile))
    for pid in left:  # the off case leaves it: end it here
        os.kill(pid, signal.SIGKILL)
    if sandbox == "off":
        assert left, "the daemon did not survive with the sandbox off"
        return _leaked(err)
    assert not left, f"daemon left behind: {left}"


@pytest.mark.parametrize("sandbox", ["require", "off"])
def test_environment_secret(hostile, monkeypatch, sandbox):
    monkeypatch.setenv("SECRET_TOKEN", SECRET)
    err = _run(_cmd(hostile, "env", "x"), sandbox)
    assert err is not None
    if sandbox == "off":
        assert SECRET in err.stderr
        return
    assert SECRET not in err.stderr and SECRET not in str(err)
    assert "HOME=/raycheck-work" in err.stderr  # the reduced environment is what it printed


def test_honest_tracer_passes_and_the_record_keeps_no_secret(hostile, tmp_path, monkeypatch):
    """One suite run: the honest tracer PASSes in the sandbox; the secret-printing one is ERROR, its stderr clean."""
    from raycheck.cli import main

    monkeypatch.setenv("SECRET_TOKEN", SECRET)
    honest = f"{sys.executable} {MUTANT} none {{scene}} -o {{out}}"
    assert main(["suite", str(SCENE), "-q", "--tracer", honest, "--tracer-sandbox", "require",
                 "--json", str(tmp_path / "h.json")]) == 0
    rec = json.loads((tmp_path / "h.json").read_text())["scenes"][0]
    assert rec["verdict"] == "PASS" and rec["tracer"]["sandbox"] in S.MODES
    assert main(["suite", str(SCENE), "-q", "--tracer", _cmd(hostile, "env", "x"), "--tracer-sandbox", "require",
                 "--json", str(tmp_path / "e.json")]) == 3
    text = (tmp_path / "e.json").read_text()
    assert json.loads(text)["scenes"][0]["verdict"] == "ERROR"
    assert SECRET not in text


def test_require_fails_in_one_line_where_no_sandbox_works(monkeypatch, capsys):
    from raycheck.cli import main

    monkeypatch.setattr(S, "best_mode", lambda: ("none", "namespace: not root; userns: denied"))
    assert main(["suite", str(SCENE), "-q", "--tracer", "x {scene} {out}", "--tracer-sandbox", "require"]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--tracer-sandbox require" in err[0] and "userns: denied" in err[0]


def test_auto_warns_once_where_no_sandbox_works(monkeypatch):
    from raycheck.reports.pipeline import tracer_sandbox as TS

    monkeypatch.setattr(S, "best_mode", lambda: ("none", "namespace: not root"))
    mode, note = TS.resolve("auto")
    assert mode == "none" and note.count("\n") == 0 and "without a sandbox" in note
