"""The stability catalogue (S01-S20) as repeatable checks against the exact oracle.

Each case of the stability catalogue is a :class:`Case`:

* ``generate(rng, *, n, precision) -> CaseInput``: scenes, rays, margins and the
  exact answers from :mod:`reference.exact` (fixed seeds; ``n`` rays per
  configuration);
* ``trace(case_input, api) -> dict``: runs our tracer through a
  :class:`TracerAPI` (the only place that knows the tracer's function names);
* ``check(case_input, tracer_result) -> CaseResult``: the catalogue's pass
  criterion -- worst error against the oracle, wrong hit/miss decisions outside
  the allowed band (``k * eps * condition number``), NaN/inf counts, timing.

:func:`run_case` and :func:`run_cases` tie the three together; ``fast=True``
uses a few hundred rays per configuration (CI), the default 10^4-10^5.

Conventions: ``eps`` is the unit round-off of the precision (2^-53, 2^-24).
A *band* is the margin below which the tracer may disagree with the oracle.
Tracer outputs follow tracer.engine: ``t`` inf on a miss, ``N`` unit normals.
Inputs for float32 runs are rounded to float32 (relative to the scene's
camera, as the tracer works camera-relative) before the oracle sees them, so
that the oracle measures the algorithm and not the rounding of the input.

The package has one module per family, each beside its oracle helpers:
``intersection`` (S05-S07, S12, S13), ``offsets`` (S02-S04, S17), ``csg`` (S18, S19),
``transforms`` (S14, S20), ``camera`` (S15), ``scale`` (S01, S10, S11) and ``meshes``
(S08, S09); ``api`` holds the tracer adapter and ``runner`` the catalogue and its runner.
"""

from __future__ import annotations

from ._common import EPS, Case, CaseInput, CaseResult, Config, NotAvailable
from .api import TracerAPI
from .runner import CASES, run_case, run_cases

__all__ = [
    "EPS",
    "Case",
    "CaseInput",
    "CaseResult",
    "Config",
    "TracerAPI",
    "NotAvailable",
    "CASES",
    "run_case",
    "run_cases",
]
