"""Validation helpers shared by the metric modules (:mod:`raycheck.reference.metrics`, ``metrics_image``).

Each raises ``ValueError`` naming the argument and what was expected.
"""

from __future__ import annotations

import math

import numpy as np


def _array(x, name):
    try:
        return np.asarray(x)
    except Exception as exc:  # pragma: no cover - exotic inputs
        raise ValueError(f"{name}: pass a numpy array ({exc})") from exc


def _float_image(x, name, *, channels=None, finite=True):
    """Return ``x`` as a float64 array of shape (H, W) or (H, W, channels).

    ``channels=None`` means (H, W); an int means (H, W, channels).
    """
    a = _array(x, name)
    if a.dtype.kind not in "fiub":
        raise ValueError(
            f"{name}: pass a real-valued float array, got dtype {a.dtype}")
    if channels is None:
        if a.ndim != 2:
            raise ValueError(
                f"{name}: pass an (H, W) array, got shape {a.shape}")
    else:
        if a.ndim != 3 or a.shape[2] != channels:
            raise ValueError(
                f"{name}: pass an (H, W, {channels}) array, got shape "
                f"{a.shape}")
    a = a.astype(np.float64, copy=False)
    if finite and not np.all(np.isfinite(a)):
        raise ValueError(
            f"{name}: pass finite values only (found NaN or inf)")
    return a


def _int_image(x, name):
    a = _array(x, name)
    if a.ndim != 2:
        raise ValueError(
            f"{name}: pass an (H, W) integer id array, got shape {a.shape}")
    if a.dtype.kind == "b":
        return a.astype(np.int64)
    if a.dtype.kind not in "iu":
        raise ValueError(
            f"{name}: pass an integer id array (e.g. int32, miss = -1), got "
            f"dtype {a.dtype}")
    return a.astype(np.int64, copy=False)


def _bool_image(x, name):
    a = _array(x, name)
    if a.ndim != 2:
        raise ValueError(
            f"{name}: pass an (H, W) boolean mask, got shape {a.shape}")
    if a.dtype.kind == "b":
        return a
    if a.dtype.kind in "iuf" and np.all((a == 0) | (a == 1)):
        return a.astype(bool)
    raise ValueError(
        f"{name}: pass a boolean (H, W) mask (or 0/1 values), got dtype "
        f"{a.dtype}")


def _same_shape(a, b, names):
    if a.shape != b.shape:
        raise ValueError(
            f"{names[0]} and {names[1]}: pass arrays of the same shape, got "
            f"{a.shape} and {b.shape}")


def _positive(value, name):
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: pass a positive finite number") from exc
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{name}: pass a positive finite number, got {value!r}")
    return v


def _max(x):
    return float(np.max(x)) if x.size else 0.0


def _p99(x):
    return float(np.percentile(x, 99)) if x.size else 0.0


def _iou(a, b):
    union = int(np.count_nonzero(a | b))
    if union == 0:
        return 1.0
    return float(np.count_nonzero(a & b)) / union
