"""``raycheck suite`` with several tracers: the command-line side of :mod:`reports.services.multi`.

One summary line per tracer, ``--json`` holding every tracer's record and the
matrix, ``--report`` with the matrix page (``index.html``), ``matrix.csv``,
``matrix.json`` and one sub-folder per tracer (``tracers/NAME/``, a report like
a single-tracer run's).
"""

from __future__ import annotations

import sys
from pathlib import Path

from .services import multi as M

__all__ = ["run_cli"]


def run_cli(a, paths, options, executor) -> int:
    """``raycheck suite`` with several tracers: run, print one summary line per tracer, write the outputs."""
    from .pipeline.outputs import summary_line, write_json
    from .pipeline.tracer_sandbox import resolve, warn_once

    specs = M.specs_from_args(a)
    warn_once(resolve(options.tracer_sandbox)[1])
    report = Path(a.report) if getattr(a, "report", None) else None
    tmp = None
    frames = None
    if getattr(a, "ab", None):  # the judged frames are kept for the pixel comparison
        import tempfile

        if report is not None:
            frames = report / "frames"
        else:
            tmp = tempfile.TemporaryDirectory(prefix="raycheck-ab-")
            frames = Path(tmp.name)
    try:
        results = M.run_multi(paths, options, specs, executor=executor, report_dir=report, frames_dir=frames)
        records = {name: r.as_dict() for name, r in results.items()}
        view = None
        if frames is not None:
            from .services.ab import ab_view, lines

            view = ab_view((specs[-2].name, specs[-1].name), records, frames)
    finally:
        if tmp is not None:
            tmp.cleanup()
    for name, rec in records.items():
        print(f"{name}: {summary_line(rec['summary'])}")
    for line in (lines(view) if view else []):
        print(line)
    from .writers.matrix import matrix, write_matrix

    mat = matrix(records)
    status = int(M.exit_status(results, matrix_only=bool(getattr(a, "matrix_only", False))))
    doc: dict = {"tracers": records, "matrix": mat, "exit_status": status}
    if view is not None:
        doc["ab"] = view
    if getattr(a, "json", None):
        write_json(a.json, doc)
    if report is not None:
        from .writers.html import write_html

        for name, rec in records.items():
            write_html(rec, report / "tracers" / name, keep_images=getattr(a, "keep_images", False))
            write_json(report / "tracers" / name / "results.json", rec)
        if view is not None:
            write_json(report / "ab.json", view)
        page = write_matrix(mat, report, ab_lines=lines(view) if view else None)
        print(f"report: {page}", file=sys.stderr)
    return status
