"""Stage 7, outputs: images of one scene on disk, plain-JSON records, and the run's summary line.

JSON, JUnit, Markdown and HTML are written from the SuiteResult by
reports.writers.formats and reports.writers.html; this module holds what they share.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from raycheck.tracer.errors import RenderError
from raycheck.tracer.imageio import write_image
from raycheck.tracer.safeio import write_text

__all__ = ["jsonable", "save_images", "write_json", "write_output", "summary_line", "failure_lines"]


def jsonable(x: Any) -> Any:
    """Plain JSON data: numpy scalars and arrays converted, non-finite floats clamped (strict JSON)."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, np.bool_):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, (float, np.floating)):
        v = float(x)
        return v if np.isfinite(v) else (1e300 if v > 0 else (-1e300 if v < 0 else 0.0))
    if hasattr(x, "value") and hasattr(x, "name") and isinstance(x.value, str):  # enums
        return x.value
    return x


def _srgb_to_linear(x):
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def save_images(report_dir, name: str, *, rgb: dict, u8: dict) -> dict:
    """Write PNGs under ``report_dir/img/name``; returns key -> path relative to ``report_dir``."""
    if report_dir is None:
        return {}
    root = Path(report_dir)
    folder = root / "img" / name
    out = {}
    for key, arr in {**rgb, **{k: _srgb_to_linear(v.astype(float) / 255.0) for k, v in u8.items()}}.items():
        path = folder / f"{key}.png"
        write_image(path, {"R": arr[..., 0], "G": arr[..., 1], "B": arr[..., 2]})
        out[key] = str(path.relative_to(root))
    return out


def write_output(path, text: str) -> Path:
    """Write one output file of a run: through a temporary file in the same folder, renamed at the end
    (``tracer.safeio.write_text``), so no partial file is left, on a full disk either.

    Raises
    ------
    RenderError
        One line naming the file (the folders were checked before the run, so
        this is a disk that filled up or a folder that went away meanwhile).
    """
    try:
        return write_text(path, text)
    except OSError as e:
        raise RenderError(f"{path}: cannot write ({e.strerror or e}); nothing was written") from None


def write_json(path, obj) -> Path:
    return write_output(path, json.dumps(obj, indent=1))


def summary_line(summary: dict) -> str:
    """``VERDICT: N scenes: a passed, b failed, c incomplete, d errors, e not supported; gates ...``."""
    v = summary.get("verdicts", {})
    g = summary.get("gates", {})
    words = {"PASS": "passed", "FAIL": "failed", "INCOMPLETE": "incomplete", "ERROR": "errors",
             "NOT SUPPORTED": "not supported"}
    verdicts = ", ".join(f"{v.get(k, 0)} {w}" for k, w in words.items())
    gates = ", ".join(f"{g.get(k, 0)} {k.replace('_', ' ')}" for k in ("pass", "fail", "incomplete",
                                                                        "not_supported", "skip") if g.get(k))
    not_run = summary.get("not_run") or []
    stopped = f"; {len(not_run)} not run (--maxfail reached)" if not_run else ""
    return (f"{summary.get('verdict', '?')}: {summary.get('scenes', 0)} scenes: {verdicts}{stopped}; "
            f"gates {gates or 'none'} in {summary.get('seconds', 0.0):.1f} s")


def failure_lines(rec: dict) -> list:
    """The terminal lines of one non-passing scene record: a line per reason, repro commands, causes, stderr."""
    st = rec.get("verdict") or str(rec.get("status", "")).upper()
    if st == "PASS":
        return []
    lines = [f"{st} {rec['name']}: {r}" for r in rec.get("reasons") or [] ] or [f"{st} {rec['name']}"]
    for g in rec.get("gates", []):
        if g.get("repro"):
            lines.append(f"  repro {g['name']}[{g['reference']}]: {g['repro']}")
    if rec.get("precision_note"):
        lines.append(f"  note: {rec['precision_note']}")
    for c in rec.get("likely_causes") or []:
        lines.append(f"  likely cause: {c}")
    err = (rec.get("tracer") or {}).get("stderr") or ""
    if err.strip():
        tail = err.strip().splitlines()[-3:]
        lines += [f"  tracer stderr: {t}" for t in tail]
    return lines
