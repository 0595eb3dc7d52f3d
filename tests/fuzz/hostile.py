"""The hostile cases of issue 12, as files in a folder, and a runner over the CLI.

``build(folder)`` writes every case (the seed corpus of tests/fuzz/corpus plus those
that cannot live in git: a FIFO, a /dev/zero symlink, a symlink loop) and returns
``{name: argv}``. ``python tests/fuzz/hostile.py`` runs each in a subprocess with a
timeout and prints a table: exit status, seconds, one line or not, internal error.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

CORPUS = Path(__file__).resolve().parent / "corpus"

# Cases whose scene is a plain file in the corpus: name -> extra argv after the scene.
def build(folder: Path) -> dict[str, list[str]]:
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for f in CORPUS.iterdir():
        shutil.copy(f, folder / f.name)
    cases: dict[str, list[str]] = {}
    out = str(folder / "out.exr")
    for f in sorted(folder.glob("*.yaml")) + sorted(folder.glob("*.json")):
        cases[f.stem] = ["render", str(f), "-o", out, "-q"]
    # Special files that git cannot hold.
    (folder / "devzero.yaml").unlink(missing_ok=True)
    os.symlink("/dev/zero", folder / "devzero.yaml")
    cases["scene symlink to /dev/zero"] = ["render", str(folder / "devzero.yaml"), "-o", out, "-q"]
    fifo = folder / "fifo.yaml"
    fifo.unlink(missing_ok=True)
    os.mkfifo(fifo)
    cases["scene is a FIFO"] = ["render", str(fifo), "-o", out, "-q"]
    cases["scene is a folder"] = ["render", str(folder), "-o", out, "-q"]
    loop = folder / "loop.ply"
    loop.unlink(missing_ok=True)
    os.symlink("loop.ply", loop)
    (folder / "mesh_symlink_loop.yaml").write_text((CORPUS / "mesh_ply_1e9.yaml").read_text()
                                                   .replace("huge.ply", "loop.ply"))
    cases["mesh path is a symlink loop"] = ["render", str(folder / "mesh_symlink_loop.yaml"), "-o", out, "-q"]
    (folder / "meshdevzero.ply").unlink(missing_ok=True)
    os.symlink("/dev/zero", folder / "meshdevzero.ply")
    (folder / "mesh_devzero.yaml").write_text((CORPUS / "mesh_ply_1e9.yaml").read_text()
                                              .replace("huge.ply", "meshdevzero.ply"))
    cases["mesh path symlink to /dev/zero"] = ["render", str(folder / "mesh_devzero.yaml"), "-o", out, "-q"]
    good = str(folder / "good.yaml")
    cases["-o /proc/x.exr"] = ["render", good, "-o", "/proc/x.exr", "-q"]
    ro = folder / "readonly"
    ro.mkdir(exist_ok=True)
    ro.chmod(0o555)
    cases["-o in a read-only folder"] = ["render", good, "-o", str(ro / "x.exr"), "-q"]
    cases["-o under a regular file"] = ["render", good, "-o", str(folder / "good.yaml" / "x.exr"), "-q"]
    cases["--stats /proc/x.json"] = ["render", good, "-o", str(folder / "s.exr"), "--stats", "/proc/x.json", "-q"]
    cases["export -o /proc/x.pov"] = ["export", good, "--to", "povray", "-o", "/proc/x.pov"]
    cases["probe --ray with 1e400"] = ["probe", good, "--ray", "0", "0", "5", "0", "0", "1e400", "--json"]
    cases["probe --ray 0 0 5 0 0 -1e-3"] = ["probe", good, "--ray", "0", "0", "5", "0", "0", "-1e-3", "--json"]
    return cases


def run(argv: list[str], *, timeout: float = 30.0, raycheck: str | None = None) -> dict:
    exe = raycheck or str(Path(sys.executable).with_name("raycheck"))
    t0 = time.perf_counter()
    try:
        p = subprocess.run([exe, *argv], capture_output=True, text=True, timeout=timeout,
                           env={**os.environ, "RAYCHECK_DEBUG": ""})
        rc, err = p.returncode, p.stderr
    except subprocess.TimeoutExpired:
        rc, err = "timeout", ""
    return {"rc": rc, "seconds": time.perf_counter() - t0, "stderr": err.strip()}


if __name__ == "__main__":
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        cases = build(Path(d))
        only = os.environ.get("HOSTILE_ONLY")
        for name, argv in cases.items():
            if only and not any(o in name for o in only.split(",")):
                continue
            r = run(argv, timeout=float(os.environ.get("HOSTILE_TIMEOUT", "20")))
            lines = r["stderr"].splitlines()
            tag = "internal" if "internal error" in r["stderr"] or "Traceback" in r["stderr"] else ""
            first = lines[-1][:110] if lines else ""
            print(f"{name:<34} | {r['rc']!s:>7} | {r['seconds']:6.2f} s | {len(lines)} | {tag:<8} | {first}")
        (Path(d) / "readonly").chmod(0o755)
