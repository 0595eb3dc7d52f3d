"""What every shaded reference render returns, whichever renderer made it.

:class:`raycheck.reference.povray.ReferenceRender` and
:class:`raycheck.reference.mitsuba.ReferenceRender` extend :class:`RenderResult`
with their renderer's own fields, so a caller that only needs the image, its
timings, the export's mismatches and whether it came from the cache reads the
same attributes from both.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["RenderResult"]


@dataclass(kw_only=True)
class RenderResult:
    """The fields shared by the POV-Ray and Mitsuba reference renders (keyword-only).

    Attributes
    ----------
    frame : dict
        ``R``, ``G``, ``B``: (rows, cols) float64 linear radiance, the layout of :mod:`tracer.imageio`.
    version : str
        The renderer's version.
    wall_time, trace_time : float
        Seconds: our wall clock around the call, and the renderer's own render time.
    mismatches : list of str
        What the export cannot express exactly, one sentence each.
    cached : bool
        Whether the result came from the reference cache.
    """

    frame: dict
    version: str
    wall_time: float
    trace_time: float
    mismatches: list = field(default_factory=list)
    cached: bool = False
