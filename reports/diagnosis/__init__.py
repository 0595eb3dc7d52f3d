"""Likely causes of a failure: rules that read the pattern of the failing pixels and name the classic bug.

:mod:`.rules` holds the rule table (camera mapping, Z, normals, feelers, offsets, ambient, precision, the
depth limit); :func:`likely_causes` runs it.
"""

from __future__ import annotations

from .rules import RULES, likely_causes

__all__ = ["RULES", "likely_causes"]
