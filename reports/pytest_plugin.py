"""A pytest plugin: gate your own scenes with raycheck.

Installed raycheck registers this plugin (entry point ``pytest11``), so any
pytest suite can use the ``raycheck_gate`` fixture::

    def test_my_scene(raycheck_gate):
        raycheck_gate("scenes/my_scene.yaml")                     # our tracer
        raycheck_gate("scenes/my_scene.yaml", tracer="./mytracer {scene} {out}")
        raycheck_gate(example="quickstart")                       # a scene shipped with raycheck

A relative scene path is relative to the test file's folder (as pytest-mpl's
baselines and pytest-regressions' data files are), so the test passes from any
working folder. The fixture runs the scene through the tracer, the references
it needs and every gate, and fails the test with the failing gates' values and
thresholds (and, with ``--raycheck-report DIR``, the paths of the images).
A reference that is missing skips the test with the reason -- unless
``--raycheck-strict`` is given, ``RAYCHECK_STRICT=1`` is set or
``[tool.raycheck] strict = true`` is in the project's pyproject.toml, when it fails.

``--raycheck-report DIR`` writes each gated test's images under
``DIR/<test id>/`` and an index page ``DIR/index.html`` linking them all.
"""

from __future__ import annotations

import html
import re
from pathlib import Path

import pytest

__all__ = ["check_scene", "format_failures", "raycheck_gate"]

_RESULTS = pytest.StashKey[list]()


def pytest_addoption(parser):
    group = parser.getgroup("raycheck")
    group.addoption("--raycheck-strict", action="store_true", default=False,
                    help="a reference a gate needs but that is missing fails the test (default: skip; "
                         "also RAYCHECK_STRICT=1 or [tool.raycheck] strict = true)")
    group.addoption("--raycheck-report", default=None, metavar="DIR",
                    help="write the images of every gated test under DIR/<test id>/, with an index page "
                         "DIR/index.html")


def pytest_configure(config):
    config.stash[_RESULTS] = []


def _strict(config) -> bool:
    from raycheck import config as rc_config
    from raycheck.tracer.errors import UsageError

    try:
        cfg = rc_config.load_config(config.rootpath)
        return bool(rc_config.resolve("strict", True if config.getoption("--raycheck-strict") else None,
                                      config=cfg))
    except UsageError as e:
        raise pytest.UsageError(f"raycheck: {e}") from None


def format_failures(rec: dict, images: list[str] | None = None) -> str:
    """The failure message: the scene, each failed gate's value against its threshold, and the report images."""
    lines = [f"{rec['name']}: {rec['status']}" + (f" (outlier: {rec['outlier']})" if rec.get("outlier") else "")]
    for g in rec["gates"]:
        if g["status"] == "fail":
            val = "" if g.get("value") is None else f" value {g['value']:.4g} > threshold {g['threshold']:.4g}"
            lines.append(f"  {g['name']}[{g['reference']}]:{val} {g.get('metric', '')} {g.get('why', '')}".rstrip())
    if images:
        lines.append("  images:")
        lines += [f"    {p}" for p in images]
    elif images is not None:
        lines.append("  (run pytest with --raycheck-report DIR to keep the images)")
    return "\n".join(lines)


def check_scene(path, *, strict: bool = False, tracer=None, tracer_cmd: str | None = None,
                report_dir: str | Path | None = None) -> dict:
    """Run one scene through every gate; raise AssertionError or skip, return the record.

    ``report_dir``: where the images go (``report_dir/img/<scene>/*.png``); the
    failure message lists them.
    """
    __tracebackhide__ = True
    from raycheck.reports.suite import SuiteOptions, run_scene

    options = SuiteOptions(strict=strict, tracer_cmd=tracer_cmd, error_vs_time=False,
                           report_dir=Path(report_dir) if report_dir else None)
    rec = run_scene(Path(path), options, tracer=tracer)
    images = [str((Path(report_dir) / p).resolve()) for p in rec.get("images", {}).values()] if report_dir else []
    failed = [g for g in rec["gates"] if g["status"] == "fail"]
    if failed:
        raise AssertionError(format_failures(rec, images))
    missing = sorted({g["reference"] for g in rec["gates"] if g["status"] in ("skip", "incomplete")
                      and "is missing" in g["why"]})
    if missing:
        why = "; ".join(rec["references"][r]["reason"] for r in missing)
        if strict:
            raise AssertionError(f"{rec['name']}: references missing in strict mode: {why}")
        pytest.skip(f"{rec['name']}: {why}")
    return rec


def _slug(nodeid: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", nodeid).strip("_") or "test"


def _resolve_scene(request, path, example):
    __tracebackhide__ = True
    from raycheck.tracer.errors import UsageError

    if (path is None) == (example is None):
        raise UsageError("raycheck_gate: give a scene path or example=NAME (one of them)")
    if example is not None:
        from raycheck.examples import example_path

        return example_path(example)
    p = Path(path)
    if p.is_absolute():
        return p
    # Relative to the test file, so the test does not depend on pytest's working folder.
    here = Path(request.path).parent / p
    if not here.exists():
        raise UsageError(f"raycheck_gate({str(path)!r}): no such scene file {here} (relative paths are "
                         "relative to the test file's folder)")
    return here


@pytest.fixture
def raycheck_gate(request):
    """``raycheck_gate(scene_path=None, *, example=None, tracer=None)``: run every gate on a scene; fail on any failure.

    ``scene_path`` is relative to the test file's folder; ``example`` names a scene
    shipped with raycheck (``raycheck examples``); ``tracer`` is a command with
    ``{scene}`` and ``{out}`` (docs/tracer-contract.md), default raycheck's own; it runs
    in pytest's working folder, so give its program as an absolute path where that varies.
    Returns the scene's record (gates, references, timings) when every gate passed.
    """
    strict = _strict(request.config)
    report = request.config.getoption("--raycheck-report")
    calls = []

    def gate(path=None, *, example: str | None = None, tracer: str | None = None):
        __tracebackhide__ = True
        scene = _resolve_scene(request, path, example)
        calls.append(scene)
        report_dir = None
        if report:
            key = _slug(request.node.nodeid) + (f"-{len(calls)}" if len(calls) > 1 else "")
            report_dir = Path(report) / key
        entry = {"test": request.node.nodeid, "scene": str(scene), "dir": report_dir, "status": "error",
                 "record": None, "message": ""}
        request.config.stash[_RESULTS].append(entry)
        try:
            rec = check_scene(scene, strict=strict, tracer_cmd=tracer, report_dir=report_dir)
        except AssertionError as e:
            entry["status"], entry["message"] = "fail", str(e)
            raise
        except pytest.skip.Exception as e:
            entry["status"], entry["message"] = "skip", str(e)
            raise
        entry["status"], entry["record"] = "pass", rec
        return rec

    return gate


def pytest_sessionfinish(session):
    report = session.config.getoption("--raycheck-report")
    entries = session.config.stash.get(_RESULTS, [])
    if report and entries:
        write_index(Path(report), entries)


def write_index(folder: Path, entries: list[dict]) -> Path:
    """``folder/index.html``: one row per gate call (test id, scene, verdict, message), its images beside it."""
    folder.mkdir(parents=True, exist_ok=True)
    rows = []
    order = {"fail": 0, "error": 1, "skip": 2, "pass": 3}
    for e in sorted(entries, key=lambda e: (order.get(e["status"], 9), e["test"])):
        imgs = []
        d = e["dir"]
        if d is not None and d.exists():
            first = {"ours": 0, "povray": 1, "mitsuba": 2}  # the renders, then masks and heat maps
            for png in sorted(d.rglob("*.png"), key=lambda q: (first.get(q.stem, 3), q.stem)):
                rel = png.relative_to(folder).as_posix()
                src, stem = html.escape(rel), html.escape(png.stem)
                imgs.append(f'<figure><a href="{src}"><img src="{src}" alt="{stem}"></a>'
                            f'<figcaption>{stem}</figcaption></figure>')
        # The page shows the images themselves; the message's list of their paths is for the terminal.
        msg = html.escape(e["message"].split("\n  images:")[0].split("\n  (run pytest")[0])
        rows.append(f'<tr class="{e["status"]}"><td>{html.escape(e["test"])}</td>'
                    f'<td>{html.escape(Path(e["scene"]).name)}</td><td>{e["status"].upper()}</td>'
                    f'<td><pre>{msg}</pre><div class="imgs">{"".join(imgs)}</div></td></tr>')
    counts = {s: sum(1 for e in entries if e["status"] == s) for s in order}
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>raycheck gates</title>
<style>
body {{ font: 14px system-ui, sans-serif; margin: 1.5em; }}
table {{ border-collapse: collapse; width: 100%; table-layout: fixed; }}
th:nth-child(1) {{ width: 22%; }} th:nth-child(2) {{ width: 12%; }} th:nth-child(3) {{ width: 6%; }}
.imgs {{ display: flex; flex-wrap: wrap; gap: 6px; margin-top: 6px; }}
figure {{ margin: 0; font-size: 11px; text-align: center; }}
td, th {{ border: 1px solid #ccc; padding: 4px 8px; vertical-align: top; text-align: left; }}
tr.fail td:nth-child(3), tr.error td:nth-child(3) {{ color: #b00; font-weight: bold; }}
tr.pass td:nth-child(3) {{ color: #070; }}
tr.skip td:nth-child(3) {{ color: #a60; }}
img {{ height: 96px; image-rendering: pixelated; border: 1px solid #ddd; }}
pre {{ margin: 0; white-space: pre-wrap; overflow-wrap: anywhere; }}
td {{ overflow-wrap: anywhere; }}
</style></head><body>
<h1>raycheck gates</h1>
<p>{len(entries)} gated scenes: {counts['pass']} passed, {counts['fail']} failed, {counts['skip']} skipped,
{counts['error']} errors. Images are keyed by test id.</p>
<table><thead><tr><th>test</th><th>scene</th><th>verdict</th><th>message and images</th></tr></thead>
<tbody>
{chr(10).join(rows)}
</tbody></table></body></html>
"""
    out = folder / "index.html"
    tmp = out.with_name(".index.html.tmp")
    tmp.write_text(page, encoding="utf-8")
    tmp.replace(out)
    return out
