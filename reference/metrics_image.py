"""Image metrics: shading (RMSE/PSNR), OpenImageIO's idiff, CIELAB and Delta E 2000, FLIP, mismatch and heat maps.

Split out of :mod:`raycheck.reference.metrics`, which re-exports every
public name here and states the conventions (array shapes, misses, no NaN
in any result). ``colour``, ``flip_evaluator`` and ``OpenImageIO`` are
imported lazily by the functions that need them.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np

from raycheck.reference.metrics_input import _array, _bool_image, _float_image, _max, _p99, _positive, _same_shape

#: PSNR reported for identical images (and upper bound of every PSNR here).


PSNR_CAP_DB = 200.0


# ---------------------------------------------------------------------------
# 6. shading
# ---------------------------------------------------------------------------

def _psnr(rmse, data_range):
    if rmse <= 0:
        return PSNR_CAP_DB
    return float(min(PSNR_CAP_DB, 20.0 * math.log10(data_range / rmse)))


def shading_metrics(ref: np.ndarray, test: np.ndarray, *, threshold: float = 2 / 65535,
                    data_range: float = 1.0) -> dict[str, Any]:
    """Pixel differences between two linear RGB images.

    Parameters
    ----------
    ref, test : (H, W, 3) float arrays
        Linear RGB, finite.
    threshold : float, keyword-only
        A pixel counts in ``count_over`` when any channel's absolute
        difference is strictly greater than this.
    data_range : float, keyword-only
        Peak value used for PSNR.

    Returns
    -------
    dict
        ``max_abs`` (max absolute channel difference), ``max_x``, ``max_y``
        (its pixel), ``mean_abs``, ``rmse`` (over all pixels and channels),
        ``psnr`` (``20*log10(data_range/rmse)`` in dB, capped at
        ``PSNR_CAP_DB`` = 200 dB, which is also reported for identical
        images), ``count_over``, ``fraction_over`` (of all pixels),
        ``max_lsb16`` (``max_abs * 65535``, i.e. in 16-bit steps).
    """
    a = _float_image(ref, "ref", channels=3)
    b = _float_image(test, "test", channels=3)
    _same_shape(a, b, ("ref", "test"))
    data_range = _positive(data_range, "data_range")
    threshold = float(threshold)
    d = np.abs(a - b)
    if d.size == 0:
        raise ValueError("ref, test: pass non-empty images")
    per_px = d.max(axis=2)
    y, x = np.unravel_index(int(np.argmax(per_px)), per_px.shape)
    max_abs = float(per_px[y, x])
    rmse = float(np.sqrt(np.mean(d * d)))
    over = int(np.count_nonzero(per_px > threshold))
    return {
        "max_abs": max_abs,
        "max_x": int(x),
        "max_y": int(y),
        "mean_abs": float(np.mean(d)),
        "rmse": rmse,
        "psnr": _psnr(rmse, data_range),
        "count_over": over,
        "fraction_over": over / per_px.size,
        "max_lsb16": max_abs * 65535.0,
    }


def oiio_compare(ref, test, *, failthresh, warnthresh):
    """Compare two images with OpenImageIO's ``ImageBufAlgo.compare``.

    Parameters
    ----------
    ref, test : (H, W) or (H, W, C) float arrays
        Same shape, finite; converted to float32 ``ImageBuf`` s.
    failthresh, warnthresh : float, keyword-only
        Per-channel absolute difference above which a pixel counts as a
        failure / warning (``oiiotool --fail/--warn``).

    Returns
    -------
    dict
        ``meanerror``, ``rms_error``, ``PSNR``, ``maxerror``, ``maxx``,
        ``maxy``, ``nfail``, ``nwarn`` as OpenImageIO computes them, except
        that an infinite PSNR (identical images) is reported as
        ``PSNR_CAP_DB`` = 200 dB so the result stays JSON-safe.

    Raises
    ------
    ImportError
        If the ``OpenImageIO`` module is missing (``pip install
        openimageio``).
    """
    a = _array(ref, "ref")
    b = _array(test, "test")
    if a.ndim not in (2, 3):
        raise ValueError(
            f"ref: pass an (H, W) or (H, W, C) array, got shape {a.shape}")
    a = _float_image(a, "ref", channels=None if a.ndim == 2 else a.shape[2])
    b = _float_image(b, "test", channels=None if b.ndim == 2 else b.shape[2])
    _same_shape(a, b, ("ref", "test"))
    try:
        import OpenImageIO as oiio
    except ImportError as exc:
        raise ImportError(
            "oiio_compare needs the OpenImageIO Python module: install the "
            "pip package 'openimageio' (pip install openimageio)") from exc
    buf_a = oiio.ImageBuf(np.ascontiguousarray(a, dtype=np.float32))
    buf_b = oiio.ImageBuf(np.ascontiguousarray(b, dtype=np.float32))
    r = oiio.ImageBufAlgo.compare(buf_a, buf_b, float(failthresh),
                                  float(warnthresh))
    psnr = float(r.PSNR)
    if not math.isfinite(psnr) or psnr > PSNR_CAP_DB:
        psnr = PSNR_CAP_DB
    return {
        "meanerror": float(r.meanerror),
        "rms_error": float(r.rms_error),
        "PSNR": psnr,
        "maxerror": float(r.maxerror),
        "maxx": int(r.maxx),
        "maxy": int(r.maxy),
        "nfail": int(r.nfail),
        "nwarn": int(r.nwarn),
    }


# ---------------------------------------------------------------------------
# 7. CIEDE2000
# ---------------------------------------------------------------------------

def _colour():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import colour
    return colour


def linear_srgb_to_lab(rgb):
    """CIE L*a*b* of linear sRGB colours.

    Linear sRGB -> XYZ with ``colour.RGB_to_XYZ`` (sRGB colourspace, no
    decoding, its D65 white) -> Lab with ``colour.XYZ_to_Lab`` and the
    CIE 1931 2-degree D65 white. RGB 1 maps to L* = 100.

    Parameters
    ----------
    rgb : (H, W, 3) float array
        Linear sRGB, finite (negative, out-of-gamut values are allowed).

    Returns
    -------
    (H, W, 3) float array
        L*, a*, b*.
    """
    a = _float_image(rgb, "rgb", channels=3)
    colour = _colour()
    cs = colour.RGB_COLOURSPACES["sRGB"]
    d65 = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        xyz = colour.RGB_to_XYZ(a, cs, illuminant=d65,
                                apply_cctf_decoding=False)
        return np.asarray(colour.XYZ_to_Lab(xyz, illuminant=d65),
                          dtype=np.float64)


def delta_e2000_map(ref, test):
    """Per-pixel CIEDE2000 colour difference of two linear sRGB images.

    Parameters
    ----------
    ref, test : (H, W, 3) float arrays
        Linear sRGB, finite, same shape (see ``linear_srgb_to_lab``).

    Returns
    -------
    (H, W) float array
        ``colour.delta_E(Lab_ref, Lab_test, method='CIE 2000')``.
    """
    a = _float_image(ref, "ref", channels=3)
    b = _float_image(test, "test", channels=3)
    _same_shape(a, b, ("ref", "test"))
    colour = _colour()
    la, lb = linear_srgb_to_lab(a), linear_srgb_to_lab(b)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        de = np.asarray(colour.delta_E(la, lb, method="CIE 2000"),
                        dtype=np.float64)
    return de.reshape(a.shape[:2])


def delta_e2000(ref, test):
    """Summary of the CIEDE2000 difference of two linear sRGB images.

    Parameters
    ----------
    ref, test : (H, W, 3) float arrays
        See ``delta_e2000_map``.

    Returns
    -------
    dict
        ``mean``, ``p99`` (``numpy.percentile(..., 99)``) and ``max`` of
        ``delta_e2000_map(ref, test)``.
    """
    de = delta_e2000_map(ref, test)
    if de.size == 0:
        return {"mean": 0.0, "p99": 0.0, "max": 0.0}
    return {"mean": float(de.mean()), "p99": _p99(de), "max": _max(de)}


# ---------------------------------------------------------------------------
# 8. FLIP
# ---------------------------------------------------------------------------

def srgb_encode(linear):
    """sRGB transfer function (IEC 61966-2-1) of values in [0, 1]."""
    x = np.asarray(linear, dtype=np.float64)
    return np.where(x <= 0.0031308, 12.92 * x,
                    1.055 * np.power(np.maximum(x, 0.0031308), 1 / 2.4)
                    - 0.055)


def flip(ref, test, *, mode="LDR"):
    """NVIDIA FLIP error of two linear RGB images (``flip_evaluator``).

    Parameters
    ----------
    ref, test : (H, W, 3) float arrays
        Linear RGB, finite, non-negative, same shape.
    mode : {'LDR', 'HDR'}, keyword-only
        ``'LDR'``: the inputs are clipped to [0, 1], sRGB-encoded
        (``srgb_encode``) and passed to LDR-FLIP as sRGB images.
        ``'HDR'``: the linear inputs are passed unchanged to HDR-FLIP (with
        its default exposure range and ACES tone mapper).

    Returns
    -------
    mean : float
        Mean FLIP error (0 for identical images).
    error_map : (H, W) float32 array
        Per-pixel FLIP error in [0, 1].

    Raises
    ------
    ValueError
        On bad shapes or values, checked before ``flip_evaluator`` is
        called; if ``flip_evaluator`` still calls ``sys.exit`` the
        ``SystemExit`` is turned into ``ValueError``.
    ImportError
        If ``flip_evaluator`` is missing (``pip install flip-evaluator``).
    """
    if not isinstance(mode, str) or mode.upper() not in ("LDR", "HDR"):
        raise ValueError(f"mode: pass 'LDR' or 'HDR', got {mode!r}")
    mode = mode.upper()
    a = _float_image(ref, "ref", channels=3)
    b = _float_image(test, "test", channels=3)
    _same_shape(a, b, ("ref", "test"))
    if a.size == 0:
        raise ValueError("ref, test: pass non-empty images")
    for name, x in (("ref", a), ("test", b)):
        if np.any(x < 0):
            raise ValueError(f"{name}: pass non-negative linear RGB values")
    try:
        import flip_evaluator
    except ImportError as exc:
        raise ImportError(
            "flip needs the flip_evaluator module: install the pip package "
            "'flip-evaluator'") from exc
    if mode == "LDR":
        a = srgb_encode(np.clip(a, 0.0, 1.0))
        b = srgb_encode(np.clip(b, 0.0, 1.0))
    a = np.ascontiguousarray(a, dtype=np.float32)
    b = np.ascontiguousarray(b, dtype=np.float32)
    try:
        if mode == "LDR":
            err, mean, _ = flip_evaluator.evaluate(
                a, b, "LDR", inputsRGB=True, applyMagma=False,
                computeMeanError=True)
        else:
            err, mean, _ = flip_evaluator.evaluate(
                a, b, "HDR", applyMagma=False, computeMeanError=True)
    except SystemExit as exc:
        raise ValueError(
            f"flip_evaluator rejected the input (exit status {exc.code}); "
            f"pass (H, W, 3) finite non-negative images") from exc
    err = np.asarray(err, dtype=np.float32)
    err = err.reshape(err.shape[0], err.shape[1], -1)[..., 0]
    return float(mean), err


# ---------------------------------------------------------------------------
# 9. report images
# ---------------------------------------------------------------------------

def mismatch_image(mask_a, mask_b):
    """Colour-coded comparison of two masks.

    Parameters
    ----------
    mask_a, mask_b : (H, W) bool arrays

    Returns
    -------
    (H, W, 3) uint8 array
        Green (0, 255, 0) where both are set, red (255, 0, 0) only in
        ``mask_a``, blue (0, 0, 255) only in ``mask_b``, black where
        neither.
    """
    a = _bool_image(mask_a, "mask_a")
    b = _bool_image(mask_b, "mask_b")
    _same_shape(a, b, ("mask_a", "mask_b"))
    out = np.zeros(a.shape + (3,), dtype=np.uint8)
    out[a & b] = (0, 255, 0)
    out[a & ~b] = (255, 0, 0)
    out[~a & b] = (0, 0, 255)
    return out


# Samples of matplotlib's "viridis" (perceptually uniform, monotone
# lightness) at 0, 1/8, ..., 1; linearly interpolated in between.
_RAMP = np.array([
    (68, 1, 84), (71, 44, 122), (59, 81, 139), (44, 113, 142),
    (33, 144, 141), (39, 173, 129), (92, 200, 99), (170, 220, 50),
    (253, 231, 37)], dtype=np.float64)

#: Colour used by ``heatmap`` for NaN errors.
HEATMAP_NAN_COLOUR = (255, 0, 255)


def heatmap(err, *, vmax):
    """Colour-map an error image for reports.

    Parameters
    ----------
    err : (H, W) float array
        Error values; ``err / vmax`` is clipped to [0, 1] (``+inf`` maps to
        the top colour, ``-inf`` to the bottom one) and NaN becomes magenta
        ``HEATMAP_NAN_COLOUR``.
    vmax : float, keyword-only
        Positive value mapped to the top of the ramp.

    Returns
    -------
    (H, W, 3) uint8 array
        A viridis-like ramp from dark purple (0) through teal to yellow
        (``>= vmax``).
    """
    e = _float_image(err, "err", finite=False)
    vmax = _positive(vmax, "vmax")
    nan = np.isnan(e)
    t = np.clip(np.where(nan, 0.0, e) / vmax, 0.0, 1.0)
    xp = np.linspace(0.0, 1.0, len(_RAMP))
    out = np.stack([np.interp(t, xp, _RAMP[:, c]) for c in range(3)], -1)
    out = np.rint(out).astype(np.uint8)
    out[nan] = HEATMAP_NAN_COLOUR
    return out
