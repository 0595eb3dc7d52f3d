"""The reference cache: damaged entries are repaired (issue 12, item 6), the
``raycheck cache`` command and the size cap (issue 13, item 8), keys by the
installed renderer versions (issue 13, item 10)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import require_reference

from raycheck.cli import main
from raycheck.reference import cache
from raycheck.tracer.errors import UsageError

SUITE = Path(__file__).resolve().parents[1] / "reports" / "suites" / "default"
RAYCHECK = str(Path(sys.executable).with_name("raycheck"))


@pytest.fixture
def cdir(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv("RAYCHECK_CACHE_DIR", str(d))
    monkeypatch.delenv("RAYCHECK_CACHE_MAX_SIZE", raising=False)
    cache._warned.clear()
    return d


class Counter:
    """A compute function that counts its calls."""

    def __init__(self, n=1000, seed=0):
        self.calls = 0
        self.value = np.random.default_rng(seed).normal(size=n)

    def __call__(self):
        self.calls += 1
        return {"x": self.value, "t": 1.5, "s": np.array("text")}


def _entry(cdir: Path, key: str) -> Path:
    return cdir / f"{key}.npz"


def test_round_trip_and_metadata(cdir):
    f = Counter()
    key = cache.cache_key(kind="test", a=1)
    r1, hit1 = cache.cached(key, f, meta={"kind": "test", "version": "v1"})
    r2, hit2 = cache.cached(key, f)
    assert (hit1, hit2, f.calls) == (False, True, 1)
    np.testing.assert_array_equal(r2["x"], f.value)
    assert float(r2["t"]) == 1.5 and str(r2["s"]) == "text"
    assert set(r2) == {"x", "t", "s"}  # the metadata is not part of the result
    ci = cache.info()
    assert ci.entries == 1 and ci.bytes == _entry(cdir, key).stat().st_size
    assert ci.by_kind == {"test (v1)": [1, ci.bytes]}


def _damage_truncate(p: Path):
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])


def _damage_flip(p: Path):
    data = bytearray(p.read_bytes())
    # A byte inside the array data of "x" (after the zip and npy headers).
    i = data.index(np.float64(Counter().value[10]).tobytes())
    data[i + 3] ^= 0x10
    p.write_bytes(bytes(data))


def _damage_rewrite(p: Path):
    # A structurally valid entry whose arrays do not match its checksum (zip CRCs are fine).
    with np.load(p) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["x"] = arrays["x"] + 1.0
    with open(p, "wb") as f:
        np.savez(f, **arrays)


def _damage_fifo(p: Path):
    p.unlink()
    os.mkfifo(p)


@pytest.mark.parametrize("damage", [_damage_truncate, _damage_flip, _damage_rewrite, _damage_fifo],
                         ids=["truncated", "flipped-byte", "wrong-checksum", "fifo"])
def test_damaged_entry_is_recomputed_replaced_and_reported_once(cdir, capsys, damage):
    f = Counter()
    key = cache.cache_key(kind="test", damage=damage.__name__)
    cache.cached(key, f)
    damage(_entry(cdir, key))
    result: dict = {}
    t = threading.Thread(target=lambda: result.update(r=cache.cached(key, f)), daemon=True)
    t.start()
    t.join(20)
    assert not t.is_alive(), "reading the damaged entry hung"
    r, hit = result["r"]
    assert not hit and f.calls == 2
    np.testing.assert_array_equal(r["x"], f.value)
    err = capsys.readouterr().err
    assert err.count("is damaged") == 1 and str(_entry(cdir, key)) in err
    # Replaced: the next read is a clean hit, without a second message.
    r, hit = cache.cached(key, f)
    assert hit and f.calls == 2
    np.testing.assert_array_equal(r["x"], f.value)
    assert "is damaged" not in capsys.readouterr().err
    assert not [p for p in cdir.iterdir() if p.name.startswith(".tmp-")]


def test_truncated_povray_entry_is_repaired_through_the_cli(tmp_path):
    require_reference("povray")
    env = dict(os.environ, RAYCHECK_CACHE_DIR=str(tmp_path / "c"))
    args = [RAYCHECK, "reference", str(SUITE / "02_sphere.yaml"), "--renderer", "povray", "-o", str(tmp_path / "a.exr")]
    first = subprocess.run(args, env=env, capture_output=True, text=True, timeout=120)
    assert first.returncode == 0, first.stderr
    entries = list((tmp_path / "c").glob("*.npz"))
    assert len(entries) == 1
    _damage_truncate(entries[0])
    second = subprocess.run(args, env=env, capture_output=True, text=True, timeout=120)
    assert second.returncode == 0, second.stderr  # it used to be "internal error: BadZipFile" on every run
    assert second.stderr.count("is damaged") == 1
    third = subprocess.run(args, env=env, capture_output=True, text=True, timeout=120)
    assert third.returncode == 0 and "is damaged" not in third.stderr


def test_keys_follow_the_installed_renderer_versions(cdir, monkeypatch):
    povray = require_reference("povray")
    from raycheck.tracer import load_scene

    scene = load_scene(SUITE / "02_sphere.yaml")
    a = povray.render(scene)
    assert povray.render(scene).cached
    monkeypatch.setattr(povray, "version", lambda: "3.7.0.99")
    b = povray.render(scene)
    assert not b.cached  # another POV-Ray version: not the same entry
    assert cache.info().entries == 2
    assert {k.split(" (")[1] for k in cache.info().by_kind} == {f"POV-Ray {a.version})", "POV-Ray 3.7.0.99)"}


def test_mitsuba_keys_hold_the_versions_variant_and_libllvm(cdir, monkeypatch):
    from raycheck.reference import mitsuba
    from raycheck.tracer import load_scene

    seen = {}

    class Stop(Exception):
        pass

    def spy(**parts):
        seen.update(parts)
        raise Stop

    monkeypatch.setattr(cache, "cache_key", spy)
    monkeypatch.setattr(mitsuba, "_resolve", lambda scene, variant, **kw: (mitsuba.export(scene), "llvm_ad_rgb"))
    with pytest.raises(Stop):
        mitsuba.render_aov(load_scene(SUITE / "02_sphere.yaml"))
    assert seen["version"] == mitsuba.version() and seen["variant"] == "llvm_ad_rgb"
    assert "llvm" in seen


def _fill(n: int, size: int = 50_000) -> list[str]:
    keys = []
    for i in range(n):
        key = cache.cache_key(kind="fill", i=i)
        cache.cached(key, lambda: {"x": np.zeros(size // 8)})
        p = cache.cache_dir() / f"{key}.npz"
        os.utime(p, (time.time() - 1000 + i, time.time() - 1000 + i))  # entry i was used at time i
        keys.append(key)
    return keys


def test_prune_removes_least_recently_used_first(cdir):
    keys = _fill(10)
    # Entry sizes differ by a few bytes (their metadata), so sum the real ones.
    sizes = {k: (cdir / f"{k}.npz").stat().st_size for k in keys}
    cache.cached(keys[0], lambda: pytest.fail("should be a hit"))  # a hit makes entry 0 the most recent
    n, freed = cache.prune(sizes[keys[0]] + sum(sizes[k] for k in keys[7:]))
    assert n == 6 and freed == sum(sizes[k] for k in keys[1:7])
    left = {p.stem for p in cdir.glob("*.npz")}
    assert left == {keys[0], keys[7], keys[8], keys[9]}


def test_size_cap_from_the_environment(cdir, monkeypatch):
    monkeypatch.setenv("RAYCHECK_CACHE_MAX_SIZE", "300K")
    _fill(20)
    total = sum(p.stat().st_size for p in cdir.glob("*.npz"))
    assert 0 < total <= 300 * 1024
    monkeypatch.setenv("RAYCHECK_CACHE_MAX_SIZE", "lots")
    with pytest.raises(Exception, match="RAYCHECK_CACHE_MAX_SIZE"):
        cache.max_size()


def test_parse_size():
    assert cache.parse_size("500M") == 500 * 2 ** 20
    assert cache.parse_size("2G") == 2 * 2 ** 30 == cache.parse_size("2GiB") == cache.parse_size("2gb")
    assert cache.parse_size("1.5K") == 1536
    assert cache.parse_size("123") == 123
    assert cache.parse_size("none") is None and cache.parse_size("0") is None
    for bad in ("", "-1M", "5X", "M"):
        with pytest.raises(UsageError):
            cache.parse_size(bad)


def test_cache_command(cdir, capsys):
    keys = _fill(6)
    (cdir / f"{keys[0]}.npz").write_bytes(b"junk")  # damaged: prune removes it first
    assert main(["cache", "info", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["location"] == str(cdir) and info["entries"] == 6 and info["damaged"] == 1
    keep = sum((cdir / f"{k}.npz").stat().st_size for k in keys[3:])  # sizes differ by a few bytes
    assert main(["cache", "prune", "--max-size", str(keep)]) == 0
    assert "removed 3 files" in capsys.readouterr().out
    assert {p.stem for p in cdir.glob("*.npz")} == set(keys[3:])
    assert main(["cache", "info"]) == 0
    out = capsys.readouterr().out
    assert f"location: {cdir}" in out and "entries:  3" in out
    assert main(["cache", "clear"]) == 0
    assert list(cdir.glob("*.npz")) == []
    assert main(["cache", "prune", "--max-size", "lots"]) == 2
    assert main(["cache"]) == 2
