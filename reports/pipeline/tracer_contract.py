"""The external-tracer contract as the pipeline uses it.

The interface (Capabilities, load_capabilities, query_capabilities,
unsupported, run_tracer) belongs to :mod:`raycheck.reports.contract`; this
module re-exports it under the names the pipeline stages import. (It held a
stand-in copy with EXR-only output until the contract module was merged;
``FROM_CONTRACT`` stays for callers that asked which one they got.)
"""

from __future__ import annotations

from raycheck.reports.contract import (Capabilities, TracerRun, load_capabilities, query_capabilities,
                                       run_tracer, unsupported)
from raycheck.tracer.errors import TracerFailed

__all__ = ["Capabilities", "TracerRun", "load_capabilities", "query_capabilities", "unsupported", "run_tracer",
           "TracerFailed", "FROM_CONTRACT"]

FROM_CONTRACT = True
