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
    results = M.run_multi(paths, options, specs, executor=executor, report_dir=report)
    records = {name: r.as_dict() for name, r in results.items()}
    for name, rec in records.items():
        print(f"{name}: {summary_line(rec['summary'])}")
    from .writers.matrix import matrix, write_matrix

    mat = matrix(records)
    doc = {"tracers": records, "matrix": mat,
           "exit_status": M.exit_status(results, matrix_only=bool(getattr(a, "matrix_only", False)))}
    if getattr(a, "json", None):
        write_json(a.json, doc)
    if report is not None:
        from .writers.html import write_html

        for name, rec in records.items():
            write_html(rec, report / "tracers" / name, keep_images=getattr(a, "keep_images", False))
            write_json(report / "tracers" / name / "results.json", rec)
        page = write_matrix(mat, report)
        print(f"report: {page}", file=sys.stderr)
    return doc["exit_status"]
