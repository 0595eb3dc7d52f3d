"""The default conformance suite, one pytest test per scene (readable ids).

Runs every shipped scene through our tracer, POV-Ray, Mitsuba and every gate
via the ``raycheck_gate`` fixture that users get for their own scenes. In CI
(RAYCHECK_STRICT=1) a missing reference fails instead of skipping.
"""

from __future__ import annotations

import pytest

from raycheck.reports.suite import BUILTIN_SUITE, discover

SCENES = discover([str(BUILTIN_SUITE)])


@pytest.mark.parametrize("scene", SCENES, ids=[p.stem for p in SCENES])
def test_scene_passes_every_gate(scene, raycheck_gate):
    rec = raycheck_gate(scene)
    assert rec["status"] == "pass"
    assert rec["gates"], "a scene must be gated by something"
