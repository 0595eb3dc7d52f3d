#!/usr/bin/env python3
"""Mutation testing of the tracer's numpy reference path against the default suite, with cosmic-ray on Dask.

    python benchmarks/mutation/run.py                        # every selected mutant, Dask local:2
    python benchmarks/mutation/run.py --sample 60 --seed 1   # a stratified sample (per module)
    python benchmarks/mutation/run.py --sample-file benchmarks/mutation/ci-sample.json   # the CI sample
    python benchmarks/mutation/run.py --write-sample F.json --from latest/results.json   # pick a CI sample
    python benchmarks/mutation/run.py --dask tcp://HOST:PORT # a farm's scheduler

What each part does, and who does it:

1. **Mutants** come from cosmic-ray (``cosmic-ray init`` on ``cosmic-ray.toml`` beside this file, read
   back with ``cosmic-ray dump``); each is applied with ``cosmic-ray apply`` to a private copy of the
   installed package. No mutation is written here. The operators are a *selective* subset of
   cosmic-ray's core set (:data:`SELECTIVE`, one replacement per operator rather than every pairing,
   the sufficient-operator idea of Offutt et al.); ``--operators all`` runs them all (12k mutants).
2. **The test of a mutant** is the default suite, run by the honest installed raycheck (so the
   references and the gates are never mutated), with the mutated copy as the tracer under test:
   ``raycheck suite --tracer "python -m raycheck render {scene} -o {out} --backend numpy"`` with the
   copy first on ``PYTHONPATH``, and ``--maxfail 2`` so that a mutant caught by its first two scenes
   does not run the other 37. The showcase is left out: it does not count.
3. **Killed** means at least two scenes (not the showcase) are caught: FAIL, or ERROR (the tracer
   crashed, or ran past its time), on scenes that the honest tracer passes through the same harness
   (it is run on every scene that caught something, and a catch where it fails does not count).
   Anything less is a *survivor*, and every survivor's fate is decided by the run itself: its frames
   (every channel of every scene, the showcase included, as float64 ``.npyd``) are compared byte for
   byte with the honest tracer's. Identical everywhere: **equivalent**. Otherwise a **gap**, with the
   scenes whose frames differ.
4. **Each mutant is one Dask task** (``distributed``: a LocalCluster of single-thread workers, or a
   scheduler's address), with the per-mutant time in the output; the honest checks and the survivors'
   frames are tasks too.

Outputs in ``--out`` (default ``benchmarks/mutation/latest``): ``results.json`` (every mutant, its
outcome, caught scenes and seconds) and ``RESULTS.md`` (the score per module, the operators, every
survivor with its fate, the machine and the time).
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import os
import platform
import random
import shutil
import subprocess
import sys
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent
CONFIG = HERE / "cosmic-ray.toml"
SHOWCASE = "26_showcase"
KILL_SCENES = 2

#: One replacement per operator (arithmetic, comparison boundaries and negations, unary deletions,
#: boolean connectives and constants, loop skipping, number changes): cosmic-ray's names.
SELECTIVE = (
    "core/ReplaceBinaryOperator_Add_Sub", "core/ReplaceBinaryOperator_Sub_Add",
    "core/ReplaceBinaryOperator_Mul_Div", "core/ReplaceBinaryOperator_Div_Mul",
    "core/ReplaceBinaryOperator_Pow_Mul",
    "core/ReplaceComparisonOperator_Lt_LtE", "core/ReplaceComparisonOperator_LtE_Lt",
    "core/ReplaceComparisonOperator_Gt_GtE", "core/ReplaceComparisonOperator_GtE_Gt",
    "core/ReplaceComparisonOperator_Eq_NotEq", "core/ReplaceComparisonOperator_NotEq_Eq",
    "core/ReplaceUnaryOperator_Delete_USub", "core/ReplaceUnaryOperator_Delete_Not",
    "core/ReplaceAndWithOr", "core/ReplaceOrWithAnd",
    "core/ReplaceTrueWithFalse", "core/ReplaceFalseWithTrue",
    "core/ZeroIterationForLoop", "core/NumberReplacer",
)

CAPABILITIES = {"contract": 1, "name": "raycheck numpy path (mutated)", "precision": "float64",
                "image_output": "npy", "scene_input": "yaml"}


# ---- the mutants (cosmic-ray) ------------------------------------------------------------------


def _cosmic_ray() -> str:
    exe = shutil.which("cosmic-ray", path=str(Path(sys.executable).parent)) or shutil.which("cosmic-ray")
    if not exe:
        sys.exit("mutation: cosmic-ray is not installed (it is in the test extra: make setup)")
    return exe


def _targets() -> list[str]:
    import tomllib

    return list(tomllib.loads(CONFIG.read_text())["cosmic-ray"]["module-path"])


def enumerate_mutants(work: Path) -> list[dict]:
    """Every mutant cosmic-ray makes of the target modules: module_path, operator, occurrence, line.

    ``cosmic-ray init`` takes about a minute, so its dump is kept in ``work`` under a hash of the
    targets' sources and of the config.
    """
    h = hashlib.sha256(CONFIG.read_bytes())
    for t in _targets():
        h.update(t.encode() + (REPO / t).read_bytes())
    dump = work / f"mutants-{h.hexdigest()[:16]}.jsonl"
    if not dump.exists():
        session = work / "session.sqlite"
        session.unlink(missing_ok=True)
        subprocess.run([_cosmic_ray(), "init", str(CONFIG), str(session)], cwd=REPO, check=True,
                       stdout=subprocess.DEVNULL)
        text = subprocess.run([_cosmic_ray(), "dump", str(session)], cwd=REPO, check=True,
                              capture_output=True, text=True).stdout
        dump.write_text(text)
    out = []
    for line in dump.read_text().splitlines():
        job, _ = json.loads(line)
        for m in job["mutations"]:
            out.append({"module": m["module_path"], "operator": m["operator_name"],
                        "occurrence": int(m["occurrence"]), "line": int(m["start_pos"][0]),
                        "column": int(m["start_pos"][1]),
                        "function": m.get("definition_name") or ""})
    out.sort(key=lambda m: (m["module"], m["operator"], m["occurrence"]))
    lines = {t: (REPO / t).read_text().splitlines() for t in {m["module"] for m in out}}
    for m in out:
        m["id"] = f"{m['module']}:{m['operator'].removeprefix('core/')}:{m['occurrence']}"
        m["text"] = lines[m["module"]][m["line"] - 1].strip()
    return out


def _content_key(m: dict) -> tuple:
    """What finds a mutant again after edits elsewhere in its module: the module, the operator, the
    function, the source line's text and the column where the mutation starts (two NumberReplacer
    mutants of one line differ only there)."""
    return m["module"], m["operator"], m["function"], m["text"], m.get("column")


def resolve_sample(mutants: list[dict], sample: list[dict]) -> list[dict]:
    """The mutants a sample file names, found by content (:func:`_content_key`, and the rank among
    equal ones), so that edits elsewhere in a module do not move them. An entry without a column (an
    older sample) matches any column."""
    groups: dict[tuple, list] = defaultdict(list)
    for m in mutants:
        groups[_content_key(m)].append(m)
        groups[_content_key({**m, "column": None})].append(m)
    out, lost = [], []
    for want in sample:
        g = groups.get(_content_key(want), [])
        if want.get("rank", 0) < len(g):
            out.append(g[want.get("rank", 0)])
        else:
            lost.append(f"{want['module']}:{want['function']}: {want['text']}")
    if lost:
        sys.exit(f"mutation: {len(lost)} mutant(s) of the sample are no longer in the source, e.g. {lost[0]}; "
                 "pick a new sample from a run: run.py --write-sample FILE --from results.json")
    return out


def write_sample(mutants: list[dict], results: Path, dest: Path, *, n: int) -> int:
    """A CI sample: ``n`` killed mutants of a run's results, spread over the modules (round robin).

    Each is kept by its content (:func:`_content_key`) and its rank among equal ones: a mutant whose
    source line is where the run found it (same id, same text) is named exactly; one whose line has
    moved only when its content is unique in the current source.
    """
    groups: dict[tuple, list] = defaultdict(list)
    loose: dict[tuple, list] = defaultdict(list)
    by_id = {m["id"]: m for m in mutants}
    for m in mutants:
        groups[_content_key(m)].append(m)
        loose[_content_key({**m, "column": None})].append(m)
    killed = []
    for r in json.loads(results.read_text())["mutants"]:
        if r["outcome"] != "killed":
            continue
        now = by_id.get(r["id"])
        if now is not None and now["text"] == r["text"]:
            # The source line is where the run found it: its column, and its rank among the mutants of
            # equal content (NumberReplacer makes two at one column: +1 and -1), name it.
            group = groups[_content_key(now)]
            killed.append({**r, "column": now["column"], "rank": group.index(now)})
        elif len(loose.get(_content_key({**r, "column": None}), [])) == 1:
            killed.append({**r, "column": None, "rank": 0})  # matched on the line's text alone
    killed.sort(key=lambda r: (r["seconds"], r["id"]))  # the quickest first: CI time
    per: dict[str, list] = defaultdict(list)
    for r in killed:
        per[r["module"]].append(r)
    picked: list[dict] = []
    while len(picked) < n and any(per.values()):
        for k in sorted(per):
            if per[k] and len(picked) < n:
                picked.append(per[k].pop(0))
    entries = [dict(zip(("module", "operator", "function", "text", "column"), _content_key(r), strict=True),
                    rank=r["rank"])
               for r in sorted(picked, key=lambda r: r["id"])]
    dest.write_text(json.dumps(entries, indent=1) + "\n")
    print(f"mutation: wrote a sample of {len(entries)} killed mutants over {len({e['module'] for e in entries})} "
          f"modules to {dest}")
    return 0


def select(mutants: list[dict], *, operators: str, sample: int | None, seed: int,
           modules: list[str] | None) -> list[dict]:
    """The mutants to run: by operator set and module, then a sample spread over the modules."""
    chosen = [m for m in mutants if operators == "all" or m["operator"] in SELECTIVE]
    if modules:
        chosen = [m for m in chosen if any(m["module"].endswith(x) for x in modules)]
    if sample is not None and sample < len(chosen):
        rng = random.Random(seed)
        per: dict[str, list] = defaultdict(list)
        for m in chosen:
            per[m["module"]].append(m)
        for v in per.values():
            rng.shuffle(v)
        picked: list[dict] = []
        while len(picked) < sample:  # round robin over modules: every module gets its share
            for k in sorted(per):
                if per[k] and len(picked) < sample:
                    picked.append(per[k].pop())
        chosen = sorted(picked, key=lambda m: m["id"])
    return chosen


# ---- one mutant: a Dask task --------------------------------------------------------------------


def _tracer_cmd(copy: Path) -> str:
    return (f"env PYTHONPATH={copy} RAYCHECK_BACKEND=numpy {sys.executable} -m raycheck render {{scene}} "
            f"-o {{out}} --backend numpy -q")


def _scenes(suite: Path) -> list[Path]:
    return sorted(p for p in suite.iterdir() if p.suffix == ".yaml")


def _suite(copy: Path, scenes: list[Path], out: Path, *, maxfail: int | None, timeout: float) -> dict:
    caps = out.parent / "caps.json"
    caps.write_text(json.dumps(CAPABILITIES))
    cmd = [sys.executable, "-m", "raycheck", "suite", *map(str, scenes), "-q", "-j", "1", "--json", str(out),
           "--tracer", _tracer_cmd(copy), "--capabilities", str(caps),
           # Our own tracer, mutated: trusted code, and the sandbox would hide the mutated copy from it
           # (the honest tracer goes through the same harness, so a harness fault cannot pass as a kill).
           "--tracer-sandbox", "off"]
    if maxfail:
        cmd += ["--maxfail", str(maxfail)]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}  # the suite itself is the honest one
    try:
        p = subprocess.run(cmd, cwd=out.parent, capture_output=True, text=True, timeout=timeout, env=env,
                           start_new_session=True)
    except subprocess.TimeoutExpired:
        return {"timeout": True}
    if not out.exists():
        return {"crashed": (p.stderr or p.stdout).strip().splitlines()[-1:] or ["no output"]}
    rec = json.loads(out.read_text())
    return {"exit": p.returncode,
            "caught": sorted(s["name"] for s in rec["scenes"] if s["verdict"] in ("FAIL", "ERROR")),
            "failed": sorted(s["name"] for s in rec["scenes"] if s["verdict"] == "FAIL"),
            "ran": len(rec["scenes"]), "not_run": len(rec["summary"].get("not_run", []))}


def _frames(copy: Path, scenes: list[Path], folder: Path, *, timeout: float) -> dict[str, bytes | None]:
    """Every scene rendered by the tracer at ``copy`` as .npyd; per scene a digest of every channel's bytes."""
    out: dict[str, bytes | None] = {}
    env = dict(os.environ, PYTHONPATH=str(copy), RAYCHECK_BACKEND="numpy")
    for s in scenes:
        target = folder / f"{s.stem}.npyd"
        try:
            subprocess.run([sys.executable, "-m", "raycheck", "render", str(s), "-o", str(target), "--backend",
                            "numpy", "-q"], cwd=folder, env=env, capture_output=True, timeout=timeout, check=True)
        except (subprocess.TimeoutExpired, subprocess.CalledProcessError):
            out[s.stem] = None
            continue
        h = hashlib.sha256()
        for f in sorted(target.iterdir()):
            a = np.load(f, allow_pickle=False)
            h.update(f.name.encode() + str(a.dtype).encode() + str(a.shape).encode() + a.tobytes())
        out[s.stem] = h.digest()
        shutil.rmtree(target)
    return out


def _mutated_copy(tmp: Path, mutant: dict, ctx: dict) -> Path | str:
    """A private copy of the installed package with ``mutant`` applied, or why it could not be applied."""
    copy = tmp / "site"
    shutil.copytree(Path(ctx["pristine"]) / "raycheck", copy / "raycheck")
    target = copy / "raycheck" / mutant["module"]
    before = target.read_bytes()
    p = subprocess.run([ctx["cosmic_ray"], "apply", str(target), mutant["operator"], str(mutant["occurrence"])],
                       capture_output=True, text=True)
    if p.returncode != 0 or target.read_bytes() == before:
        return (p.stderr.strip().splitlines() or ["the source did not change"])[-1]
    return copy


def evaluate(mutant: dict, ctx: dict) -> dict:
    """Wave 1, one Dask task: apply one mutant to a private copy and run the suite (--maxfail 2) on it."""
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="raycheck-mutant-") as tmp:
        copy = _mutated_copy(Path(tmp), mutant, ctx)
        if isinstance(copy, str):
            return dict(mutant, outcome="not applied", why=copy, seconds=time.perf_counter() - t0)
        work = Path(tmp) / "run"
        work.mkdir()
        scenes = [Path(s) for s in ctx["scenes"] if Path(s).stem != SHOWCASE]
        res = _suite(copy, scenes, work / "results.json", maxfail=KILL_SCENES, timeout=ctx["timeout"])
    outcome = "suite crashed" if res.get("crashed") else "caught" if (
        res.get("timeout") or len(res.get("caught", [])) >= KILL_SCENES) else "survived"
    return dict(mutant, outcome=outcome, **res, seconds=time.perf_counter() - t0)


def frames_of(mutant: dict | None, ctx: dict) -> dict:
    """Wave 2, one Dask task: every scene's frame digests for a survivor (or, with None, the honest tracer)."""
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="raycheck-frames-") as tmp:
        copy = Path(ctx["pristine"]) if mutant is None else _mutated_copy(Path(tmp), mutant, ctx)
        if isinstance(copy, str):
            return {"error": copy}
        work = Path(tmp) / "frames"
        work.mkdir()
        digests = _frames(copy, [Path(s) for s in ctx["scenes"]], work, timeout=ctx["timeout"] / 4)
    return {"digests": {k: (v.hex() if v is not None else None) for k, v in digests.items()},
            "seconds": time.perf_counter() - t0}


def honest_suite(scenes: list[str], ctx: dict) -> dict:
    """The honest tracer through the same harness, on the scenes that caught some mutant: a catch counts
    only where the honest tracer passes."""
    with tempfile.TemporaryDirectory(prefix="raycheck-honest-") as tmp:
        return _suite(Path(ctx["pristine"]), [Path(s) for s in scenes], Path(tmp) / "results.json", maxfail=None,
                      timeout=ctx["timeout"])


# ---- the run --------------------------------------------------------------------------------------


def _pristine(work: Path) -> Path:
    """The package as installed (not the editable mapping): the copy every mutant starts from."""
    dest = work / "pristine"
    shutil.rmtree(dest, ignore_errors=True)
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                    "--target", str(dest), str(REPO)], check=True, capture_output=True)
    return dest


def _client(spec: str):
    from distributed import Client, LocalCluster

    if spec.startswith("local"):
        n = int(spec.split(":", 1)[1]) if ":" in spec else (os.cpu_count() or 1)
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0")
        return Client(cluster), cluster
    return Client(spec), None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--operators", choices=("selective", "all"), default="selective")
    ap.add_argument("--sample", type=int, help="a sample of this many mutants, spread over the modules")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--modules", nargs="*", help="only these target modules (e.g. shading.py)")
    ap.add_argument("--sample-file", type=Path, help="run exactly the mutants of this sample file (JSON)")
    ap.add_argument("--write-sample", type=Path, help="write a CI sample of killed mutants (--from, -n) and stop")
    ap.add_argument("--from", dest="from_results", type=Path, help="a run's results.json, for --write-sample")
    ap.add_argument("-n", type=int, default=20, help="mutants in the --write-sample sample (default 20)")
    ap.add_argument("--dask", default="local:2", help="local:N or tcp://HOST:PORT (default local:2)")
    ap.add_argument("--out", type=Path, default=HERE / "latest")
    ap.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "raycheck-mutation")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds one mutant's suite may take")
    ap.add_argument("--docs", action="store_true",
                    help="also write the summary into docs/mutation-matrix.md (its mutation-testing section)")
    a = ap.parse_args(argv)

    a.work.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    mutants = enumerate_mutants(a.work)
    if a.write_sample:
        if not a.from_results:
            sys.exit("mutation: --write-sample needs --from RESULTS.json (a run's results)")
        return write_sample(mutants, a.from_results, a.write_sample, n=a.n)
    if a.sample_file:
        chosen = resolve_sample(mutants, json.loads(a.sample_file.read_text()))
    else:
        chosen = select(mutants, operators=a.operators, sample=a.sample, seed=a.seed, modules=a.modules)
    print(f"mutation: {len(chosen)} of {len(mutants)} cosmic-ray mutants ({a.operators} operators)", flush=True)

    from raycheck.reports.suite import BUILTIN_SUITE

    pristine = _pristine(a.work)
    scenes = _scenes(BUILTIN_SUITE)
    ctx = {"pristine": str(pristine), "cosmic_ray": _cosmic_ray(), "scenes": [str(s) for s in scenes],
           "timeout": a.timeout}
    client, cluster = _client(a.dask)
    from distributed import as_completed

    results = []
    honest_s = 0.0
    try:
        # Wave 1: every mutant against the suite, --maxfail 2.
        for i, f in enumerate(as_completed(client.map(evaluate, chosen, ctx=ctx, pure=False)), 1):
            r = f.result()
            results.append(r)
            print(f"[{i:>4}/{len(chosen)}] {r['outcome']:<13} {r['seconds']:6.1f} s  {r['id']}  "
                  f"{','.join(r.get('caught', [])[:3])}", flush=True)
        # The honest tracer on every scene that caught something: a catch counts only where it passes.
        t0 = time.perf_counter()
        caught_on = sorted({c for r in results for c in r.get("caught", [])})
        by_stem = {s.stem: str(s) for s in scenes}
        honest = client.submit(honest_suite, [by_stem[c] for c in caught_on], ctx, pure=False).result() \
            if caught_on else {"caught": []}
        if honest.get("timeout") or honest.get("crashed"):
            print(f"mutation: the honest tracer's suite did not complete: {honest}", file=sys.stderr)
            return 1
        bad = set(honest.get("caught", []))
        if bad:
            print(f"mutation: the honest tracer fails {sorted(bad)} too: catches there do not count", flush=True)
        for r in results:
            if r["outcome"] in ("caught", "survived"):
                r["caught"] = [c for c in r.get("caught", []) if c not in bad]
                r["outcome"] = "killed" if r.get("timeout") or len(r["caught"]) >= KILL_SCENES else "survived"
        # Wave 2: each survivor's frames against the honest ones, bit for bit (the honest ones once).
        survivors = [r for r in results if r["outcome"] == "survived"]
        if survivors:
            ref = client.submit(frames_of, None, ctx, pure=False)
            futs = {client.submit(frames_of, {k: r[k] for k in ("module", "operator", "occurrence")}, ctx,
                                  pure=False): r for r in survivors}
            want = ref.result()["digests"]
            for f in as_completed(list(futs)):
                r, got = futs[f], f.result()
                if "error" in got:
                    r["outcome"], r["why"] = "not applied", got["error"]
                    continue
                r["frames_differ"] = sorted(k for k in want if got["digests"].get(k) != want[k] or want[k] is None)
                r["outcome"] = "equivalent" if not r["frames_differ"] else "gap"
                r["seconds"] += got["seconds"]
                print(f"survivor {r['id']}: {r['outcome']} {','.join(r['frames_differ'][:4])}", flush=True)
        honest_s = time.perf_counter() - t0
        workers = len(client.scheduler_info().get("workers", {}))
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    total = time.perf_counter() - t_start
    results.sort(key=lambda r: r["id"])
    a.out.mkdir(parents=True, exist_ok=True)
    meta = {"created": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.platform()}",
            "dask": a.dask, "workers": workers, "operators": a.operators,
            "selected": len(chosen), "enumerated": len(mutants), "sample": a.sample, "seed": a.seed,
            "seconds": total, "honest_seconds": honest_s, "command": " ".join(sys.argv)}
    (a.out / "results.json").write_text(json.dumps({"meta": meta, "mutants": results}, indent=1))
    (a.out / "RESULTS.md").write_text(markdown(meta, results))
    if a.docs:
        update_docs(meta, results)
    print(markdown_score(results))
    print(f"mutation: {len(results)} mutants in {total:.0f} s on {workers} worker(s); wrote {a.out}")
    return 0


DOCS = REPO / "docs" / "mutation-matrix.md"
BEGIN, END = "<!-- mutation-testing:begin -->", "<!-- mutation-testing:end -->"


def update_docs(meta: dict, results: list[dict]) -> None:
    """Rewrite the mutation-testing section at the end of docs/mutation-matrix.md from this run."""
    c = Counter(r["outcome"] for r in results)
    section = "\n".join([
        BEGIN, "", "## Mutation testing: mistakes nobody listed", "",
        "The matrix above is bugs someone thought of. To measure the suite against the ones nobody listed, "
        "`benchmarks/mutation/run.py` has cosmic-ray make every mutant of the tracer's numpy reference path "
        "(the camera, shapes, transforms, CSG, offsets, shading with the light tree and the feelers, the "
        "engine, the extents, meshes, the quartic) and runs the default suite on each, with the mutated "
        "tracer as the tracer under test (`--tracer`, `--maxfail 2`), one Dask task per mutant. A mutant is "
        "killed when two scenes other than the showcase catch it; a survivor is equivalent only when every "
        "channel of every scene is bit-identical to the honest tracer's, and is otherwise a gap.", "",
        f"Latest run ({meta['created']}, {meta['machine']}, {meta['workers']} Dask workers, "
        f"{meta['seconds'] / 60:.0f} min): {meta['selected']} mutants"
        + (f", a sample spread over the modules (seed {meta['seed']}) of the {meta['operators']} operator set"
           if meta["sample"] else f" ({meta['operators']} operators)")
        + f": {c['killed']} killed, {c['gap']} gaps, {c['equivalent']} equivalent, "
        f"{c['not applied'] + c['suite crashed']} not judged. Every survivor, with its fate, is in "
        "[benchmarks/mutation/latest/RESULTS.md](../benchmarks/mutation/latest/RESULTS.md).", "",
        markdown_score(results), "", END])
    text = DOCS.read_text()
    if BEGIN in text and END in text:
        text = text[:text.index(BEGIN)] + section + text[text.index(END) + len(END):]
    else:
        text = text.rstrip() + "\n\n" + section + "\n"
    DOCS.write_text(text)


def _score(rs: list[dict]) -> tuple[int, int, int, int]:
    c = Counter(r["outcome"] for r in rs)
    judged = c["killed"] + c["gap"]  # the non-equivalent mutants that ran
    return c["killed"], judged, c["equivalent"], c["not applied"] + c["suite crashed"]


def markdown_score(results: list[dict]) -> str:
    rows = ["| module | mutants | killed | gaps | equivalent | score (killed / non-equivalent) |",
            "|---|---|---|---|---|---|"]
    by_mod: dict[str, list] = defaultdict(list)
    for r in results:
        by_mod[r["module"]].append(r)
    for mod in sorted(by_mod) + ["all"]:
        rs = results if mod == "all" else by_mod[mod]
        k, j, e, _ = _score(rs)
        score = f"{100 * k / j:.1f} %" if j else "-"
        rows.append(f"| {mod} | {len(rs)} | {k} | {j - k} | {e} | {score} |")
    return "\n".join(rows)


def markdown(meta: dict, results: list[dict]) -> str:
    ops = Counter(r["operator"] for r in results)
    secs = sorted(r["seconds"] for r in results)
    med = secs[len(secs) // 2] if secs else 0.0
    lines = [
        "# Mutation testing: the latest run", "",
        f"Made by `{meta['command']}` on {meta['created']}; machine: {meta['machine']}; Dask {meta['dask']} "
        f"({meta['workers']} workers). {meta['selected']} mutants of {meta['enumerated']} that cosmic-ray "
        f"enumerates ({meta['operators']} operators"
        + (f", a sample of {meta['sample']} spread over the modules, seed {meta['seed']}" if meta["sample"] else "")
        + f"). Total {meta['seconds']:.0f} s (of which the honest checks and the survivors' frames "
        f"{meta['honest_seconds']:.0f} s); "
        f"per mutant median {med:.1f} s, longest {secs[-1] if secs else 0:.1f} s.", "",
        "Killed: at least two scenes other than the showcase FAIL or ERROR. Equivalent: every channel of every "
        "scene bit-identical to the honest tracer's. Gap: neither.", "",
        "*Equivalent* is what the suite can tell: it includes mutants of code that no default scene runs (the OBJ "
        "reader, progress and extent reports, the numba-only dispatch), which are untested paths rather than "
        "harmless changes. A *gap* changed some frame's bits without any scene failing: it needs a new scene or a "
        "sharper gate, or an argument that the change is within every tolerance a user could care about.", "",
        "## Score per module", "", markdown_score(results), "",
        "## Operators", "", "| operator | mutants |", "|---|---|",
        *(f"| {k.removeprefix('core/')} | {v} |" for k, v in sorted(ops.items())), "",
        "## Survivors and their fate", "",
        "| mutant | line | function | fate | scenes caught | frames differ on |", "|---|---|---|---|---|---|",
    ]
    for r in results:
        if r["outcome"] in ("gap", "equivalent", "not applied", "suite crashed"):
            lines.append(f"| `{r['id']}` | {r['line']} | {r['function']} | {r['outcome']} | "
                         f"{', '.join(r.get('caught', [])) or '-'} | {', '.join(r.get('frames_differ', [])) or '-'} |")
    return "\n".join(lines) + "\n"




def rewrite(results: Path) -> None:
    """Regenerate RESULTS.md beside ``results`` and the docs section from a run's results.json."""
    doc = json.loads(results.read_text())
    (results.parent / "RESULTS.md").write_text(markdown(doc["meta"], doc["mutants"]))
    update_docs(doc["meta"], doc["mutants"])


if __name__ == "__main__":
    sys.exit(main())
