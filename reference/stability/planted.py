"""Remedies switched off: planted defects that the stability cases must catch.

Used by tests/test_stability.py (a case must fail with the defect) and by
benchmarks/remedies.py (each case with and without its remedy). Each is a
drop-in replacement for one tracer function, applied with :func:`patched`.
"""

from __future__ import annotations

import contextlib

import numpy as np

__all__ = ["float32_inverse", "naive_sphere_roots", "no_offset", "patched", "strict_edges"]


@contextlib.contextmanager
def patched(obj, name, value):
    """Replace ``obj.name`` by ``value`` for the duration of the block."""
    old = getattr(obj, name)
    setattr(obj, name, value)
    try:
        yield
    finally:
        setattr(obj, name, old)


def naive_sphere_roots(self, o, d):
    """``tracer.shapes.Sphere._roots`` with the textbook discriminant b^2 - ac instead of R1.

    o, d : (n, 3) object-space origins and directions; returns what ``_roots_from_disc`` returns.
    """
    from raycheck.tracer import roots

    a = np.einsum("ij,ij->i", d, d)
    b = np.einsum("ij,ij->i", o, d)
    c = np.einsum("ij,ij->i", o, o) - 1.0
    return roots._roots_from_disc(a, b, c, b * b - a * c)


def no_offset(p, t, d, err=None):
    """``tracer.offsets.offset_distance`` returning 0: spawned rays start on the surface. p (n, 3)."""
    return np.zeros(len(p), p.dtype)


def strict_edges(e, ex, ey):
    """``tracer.shapes._edge_ok`` without the top-left rule: a point exactly on an edge is outside."""
    return e > 0


def float32_inverse(m):
    """``tracer.transforms.inverse`` rounded to float32: about 1e-7 of error in every object-space ray."""
    from raycheck.tracer import transforms

    return transforms.inverse(m).astype(np.float32).astype(float)
