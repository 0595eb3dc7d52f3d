"""raycheck: a Whitted/CSG ray tracer, and a harness that checks it (or any tracer) against POV-Ray and Mitsuba.

The command line lives in :mod:`raycheck.cli`; the library is ``raycheck.tracer``
(scenes, rendering), ``raycheck.exporters`` (POV-Ray SDL, Mitsuba XML),
``raycheck.reference`` (running the references) and ``raycheck.reports``
(suites, gates, reports, the pytest plugin).

``__version__`` is read from the installed package's metadata, whose one
source is ``version`` in ``pyproject.toml``.
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _version

try:
    __version__: str = _version("raycheck")
except PackageNotFoundError:  # imported from a source tree that was never installed
    __version__ = "0+unknown"

__all__ = ["__version__"]
