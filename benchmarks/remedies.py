"""Each stability remedy, switched off: the case it protects, with and without.

    python benchmarks/remedies.py

For every remedy the matching catalogue case runs (fast subset) on the tracer
as it is and on a copy of the code path with the remedy removed, and the two
result lines are printed. This is the demonstration the stability issue asks
for; tests/test_stability.py gates only the "with" side.
"""

from __future__ import annotations

import numpy as np

import raycheck.tracer.offsets as offsets
import raycheck.tracer.shapes as shapes
from raycheck.reference.stability import run_case
from raycheck.reference.stability.planted import naive_sphere_roots, no_offset, patched


def no_zero_area_check(self, vertices, faces):
    orig_init(self, vertices, faces)
    self.live = np.arange(len(self.faces))


orig_init = shapes.Mesh.__init__

REMEDIES = [
    ("R1 stable discriminant (closest-approach form)", "S01", "float32",
     lambda: patched(shapes.Sphere, "_roots", naive_sphere_roots)),
    ("R3 error-bound offsets for spawned rays", "S02", "float64",
     lambda: patched(offsets, "offset_distance", no_offset)),
    ("R3 error-bound offsets (shadow acne on a plane)", "S03", "float64",
     lambda: patched(offsets, "offset_distance", no_offset)),
    ("S09 zero-area faces never hit", "S09", "float64",
     lambda: patched(shapes.Mesh, "__init__", no_zero_area_check)),
]


def main():
    for label, cid, prec, off in REMEDIES:
        with_ = run_case(cid, precision=prec, fast=True)
        with off():
            without = run_case(cid, precision=prec, fast=True)
        print(f"{label}\n  with:    {with_.line()}\n  without: {without.line()}")


if __name__ == "__main__":
    main()
