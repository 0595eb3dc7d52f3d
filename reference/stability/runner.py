"""The runner: the catalogue in order, and :func:`run_case` / :func:`run_cases`."""

from __future__ import annotations

import traceback

import numpy as np

from . import camera, csg, intersection, meshes, offsets, scale, transforms
from ._common import EPS, CaseResult, NotAvailable
from .api import TracerAPI

# One module per family; the catalogue is their union, in case order.
CASES: dict = dict(sorted({**intersection.CASES, **offsets.CASES, **csg.CASES, **transforms.CASES,
                           **camera.CASES, **scale.CASES, **meshes.CASES}.items()))


def run_case(case_id: str, *, precision: str = "float64", fast: bool = False, api: TracerAPI | None = None,
             seed: int | None = None, n: int | None = None) -> CaseResult:
    """Generate, trace and check one case.

    Parameters
    ----------
    case_id : str
        ``"S01"`` .. ``"S20"``.
    precision : {'float64', 'float32'}, keyword-only
    fast : bool, keyword-only
        A few hundred rays per configuration (CI).
    api : TracerAPI, optional
        The tracer adapter (default: our tracer).
    seed : int, optional
        Overrides the case's fixed seed.
    n : int, optional
        Overrides the ray count per configuration.

    Returns
    -------
    CaseResult
        ``passed`` None (with ``skipped``) when the precision is not one the
        catalogue gates for this case, or the tracer lacks a feature; False
        with ``message`` when the tracer raised.
    """
    case = CASES[case_id]
    if precision not in EPS:
        raise ValueError(f"precision must be float64 or float32, not {precision!r}")
    if precision not in case.precisions:
        return CaseResult(case.id, case.title, precision, case.criterion, None,
                          skipped=f"the catalogue has no {precision} criterion for {case.id}")
    api = api or TracerAPI()
    rng = np.random.default_rng(case.seed if seed is None else seed)
    count = n or (case.n_fast if fast else case.n_full)
    ci = case.generate(rng, n=count, precision=precision)
    try:
        tr = case.trace(ci, api)
    except NotAvailable as e:
        return CaseResult(case.id, case.title, precision, case.criterion, None, oracle_s=ci.oracle_s,
                          skipped=str(e))
    except Exception as e:
        return CaseResult(case.id, case.title, precision, case.criterion, False, oracle_s=ci.oracle_s,
                          message=f"tracer raised {type(e).__name__}: {e}",
                          configs=[{"traceback": traceback.format_exc(limit=4)}])
    return case.check(ci, tr)


def run_cases(ids=None, *, precisions=("float64",), fast: bool = False, api: TracerAPI | None = None) -> list:
    """Run several cases at several precisions: list of :class:`CaseResult`."""
    ids = list(CASES) if ids is None else list(ids)
    out = []
    for cid in ids:
        if cid not in CASES:
            raise ValueError(f"unknown case {cid!r}; known: {', '.join(CASES)}")
        for p in precisions:
            out.append(run_case(cid, precision=p, fast=fast, api=api))
    return out
