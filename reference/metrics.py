"""Image and AOV comparison metrics for raycheck.

Pure functions on numpy arrays, used to compare the images and arbitrary
output variables (AOVs) of our tracer with those of POV-Ray and Mitsuba.
This module imports nothing from the rest of the project.

Conventions for AOV images
--------------------------
* Images are ``(H, W)`` or ``(H, W, C)`` arrays, row ``y`` first, column
  ``x`` second.
* A miss has depth ``Z = +inf`` and ``id = -1`` (any negative id is treated
  as a miss). Positions ``P`` and normals ``N`` on misses may hold NaN or
  anything else; they are never read there.
* ``lit`` masks are floats in ``[0, 1]`` (1 lit, 0 in shadow).

Every returned number is a plain Python ``int``/``float``/``bool`` and never
NaN or infinite, so the results can be written with
``json.dumps(result, allow_nan=False)``.

The optional dependencies ``colour`` (colour-science), ``flip_evaluator``
and ``OpenImageIO`` are imported lazily, only by the functions that need
them.

The image metrics (shading, idiff, Delta E 2000, FLIP, report images) live in
:mod:`raycheck.reference.metrics_image` and the argument checks in
``metrics_input``; this module re-exports every public name.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy import ndimage

from raycheck.reference.metrics_image import (  # re-exported: the image metrics' public home is this module
    PSNR_CAP_DB,
    delta_e2000,
    delta_e2000_map,
    flip,
    heatmap,
    linear_srgb_to_lab,
    mismatch_image,
    oiio_compare,
    shading_metrics,
    srgb_encode,
)
from raycheck.reference.metrics_input import (
    _array,
    _bool_image,
    _float_image,
    _int_image,
    _iou,
    _max,
    _p99,
    _positive,
    _same_shape,
)

__all__ = [
    "boundary_band",
    "hit_metrics",
    "shadow_metrics",
    "silhouette_metrics",
    "tlist_agreement",
    "shading_metrics",
    "oiio_compare",
    "linear_srgb_to_lab",
    "delta_e2000_map",
    "delta_e2000",
    "srgb_encode",
    "flip",
    "mismatch_image",
    "heatmap",
    "outlier",
    "PSNR_CAP_DB",
]


# ---------------------------------------------------------------------------
# 1. boundary band
# ---------------------------------------------------------------------------

def boundary_band(ids: np.ndarray, *, width: int = 1) -> np.ndarray:
    """Pixels within ``width`` pixels of an id change.

    A pixel ``p`` is in the band when some pixel ``q`` with a different id
    lies in the ``(2*width+1) x (2*width+1)`` square centred on ``p``
    (Chebyshev distance <= ``width``, i.e. ``width`` steps in the
    8-neighbourhood). Both sides of an id change are marked. Negative ids are
    all treated as the same "miss" id, so hit/miss changes are id changes.
    The image border is not an id change.

    To compare two id images, OR their bands:
    ``boundary_band(a) | boundary_band(b)``.

    Parameters
    ----------
    ids : (H, W) integer array
        Object id per pixel, negative (``-1``) for a miss.
    width : int, keyword-only
        Band half-width in pixels, ``>= 0``. ``0`` gives an empty band.

    Returns
    -------
    (H, W) bool array
    """
    ids = _int_image(ids, "ids")
    if isinstance(width, bool) or not isinstance(width, (int, np.integer)) \
            or width < 0:
        raise ValueError(f"width: pass a non-negative int, got {width!r}")
    if width == 0 or ids.size == 0:
        return np.zeros(ids.shape, dtype=bool)
    ids = np.where(ids < 0, -1, ids)
    size = 2 * int(width) + 1
    hi = ndimage.maximum_filter(ids, size=size, mode="nearest")
    lo = ndimage.minimum_filter(ids, size=size, mode="nearest")
    return hi != lo


# ---------------------------------------------------------------------------
# 2. hit metrics
# ---------------------------------------------------------------------------

_HIT_KEYS = ("id", "Z", "P", "N")


def _aov(d, name):
    if not isinstance(d, dict) or any(k not in d for k in _HIT_KEYS):
        raise ValueError(
            f"{name}: pass a dict with keys 'id' (H,W) int, 'Z' (H,W) float, "
            f"'P' (H,W,3) float and 'N' (H,W,3) float")
    ids = _int_image(d["id"], f"{name}['id']")
    z = _float_image(d["Z"], f"{name}['Z']", finite=False)
    p = _float_image(d["P"], f"{name}['P']", channels=3, finite=False)
    n = _float_image(d["N"], f"{name}['N']", channels=3, finite=False)
    for key, arr in (("Z", z), ("P", p), ("N", n)):
        if arr.shape[:2] != ids.shape:
            raise ValueError(
                f"{name}['{key}']: pass an array whose first two dimensions "
                f"match {name}['id'] {ids.shape}, got {arr.shape}")
    ids = np.where(ids < 0, -1, ids)
    return ids, z, p, n


def _angle(a, b):
    """Angle in radians between the rows of two (M, 3) arrays."""
    na = np.linalg.norm(a, axis=-1, keepdims=True)
    nb = np.linalg.norm(b, axis=-1, keepdims=True)
    a = np.divide(a, na, out=np.zeros_like(a), where=na > 0)
    b = np.divide(b, nb, out=np.zeros_like(b), where=nb > 0)
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    dot = np.sum(a * b, axis=-1)
    return np.arctan2(cross, dot)


def hit_metrics(ref: dict[str, Any], test: dict[str, Any], *, scene_size: float = 1.0,
                band_width: int = 1) -> dict[str, Any]:
    """Compare the geometry AOVs of two renders.

    The pixels are split into the boundary ``band`` (``boundary_band`` of the
    reference ids OR that of the test ids, with ``width=band_width``) and the
    ``interior`` (all other pixels); every count and error is reported for
    each part separately.

    Parameters
    ----------
    ref, test : dict
        ``'id'``: (H, W) integer ids, negative (-1) for a miss;
        ``'Z'``: (H, W) ray distance, ``+inf`` on a miss;
        ``'P'``: (H, W, 3) world-space hit position;
        ``'N'``: (H, W, 3) normal (need not be unit length).
        A pixel is a hit when its id is ``>= 0``. ``Z``, ``P`` and ``N``
        must be finite where both images hit the same id; elsewhere they are
        ignored.
    scene_size : float, keyword-only
        Positive length (e.g. the scene's bounding-box diagonal) used for the
        relative errors.
    band_width : int, keyword-only
        Half-width of the boundary band in pixels (see ``boundary_band``).

    Returns
    -------
    dict
        ``'n_pixels'``, ``'scene_size'``, ``'band_width'``;
        ``'iou'``: ``{id: IoU}`` over all pixels for every id >= 0 present
        in either image;
        ``'interior'`` and ``'band'``: dicts with

        * ``n_pixels``: pixels in the part;
        * ``hit_mismatch``, ``hit_mismatch_fraction``: pixels where exactly
          one image hits (fraction of the part's pixels);
        * ``id_mismatch``, ``id_mismatch_fraction``: pixels where both hit
          but the ids differ;
        * ``n_compared``: pixels where both hit the same id; the errors
          below are taken over these pixels only;
        * ``pos_err_max``, ``pos_err_p99``: Euclidean ``|P_ref - P_test|``
          in world units; ``pos_err_max_rel``, ``pos_err_p99_rel``: the
          same divided by ``scene_size``;
        * ``depth_err_max``: max ``|Z_ref - Z_test|``;
          ``depth_err_max_rel``: the same divided by ``scene_size``;
          ``depth_err_max_relz``: max ``|Z_ref - Z_test| / |Z_ref|``
          (pixels with ``Z_ref == 0`` are left out of this one);
        * ``normal_err_max``, ``normal_err_p99``: angle in radians between
          the normals (orientation matters: opposite normals give pi);
        * ``iou``: ``{id: IoU}`` restricted to the part's pixels (ids
          absent from the part in both images are left out).

        Empty sets give 0 for counts and errors. p99 is
        ``numpy.percentile(..., 99)`` with linear interpolation. All values
        are plain ints/floats, never NaN or inf.
    """
    scene_size = _positive(scene_size, "scene_size")
    id_r, z_r, p_r, n_r = _aov(ref, "ref")
    id_t, z_t, p_t, n_t = _aov(test, "test")
    _same_shape(id_r, id_t, ("ref['id']", "test['id']"))
    band = boundary_band(id_r, width=band_width) | \
        boundary_band(id_t, width=band_width)

    hit_r = id_r >= 0
    hit_t = id_t >= 0
    same = hit_r & hit_t & (id_r == id_t)
    for key, a, b in (("Z", z_r, z_t), ("P", p_r, p_t), ("N", n_r, n_t)):
        ok_a = np.isfinite(a) if a.ndim == 2 else np.all(np.isfinite(a), -1)
        ok_b = np.isfinite(b) if b.ndim == 2 else np.all(np.isfinite(b), -1)
        bad = same & ~(ok_a & ok_b)
        if np.any(bad):
            y, x = np.argwhere(bad)[0]
            raise ValueError(
                f"ref['{key}'], test['{key}']: pass finite values wherever "
                f"both images hit the same id (first bad pixel y={y}, x={x})")

    all_ids = np.union1d(np.unique(id_r[hit_r]), np.unique(id_t[hit_t]))

    def part(mask):
        n = int(np.count_nonzero(mask))
        hm = int(np.count_nonzero(mask & (hit_r != hit_t)))
        im = int(np.count_nonzero(mask & hit_r & hit_t & (id_r != id_t)))
        cmp_ = mask & same
        pe = np.linalg.norm(p_r[cmp_] - p_t[cmp_], axis=-1)
        zr = z_r[cmp_]
        ze = np.abs(zr - z_t[cmp_])
        nz = zr != 0
        zrel = ze[nz] / np.abs(zr[nz])
        ne = _angle(n_r[cmp_], n_t[cmp_])
        ious = {}
        for i in all_ids:
            a = mask & (id_r == i)
            b = mask & (id_t == i)
            if np.any(a | b):
                ious[int(i)] = _iou(a, b)
        return {
            "n_pixels": n,
            "hit_mismatch": hm,
            "hit_mismatch_fraction": hm / n if n else 0.0,
            "id_mismatch": im,
            "id_mismatch_fraction": im / n if n else 0.0,
            "n_compared": int(np.count_nonzero(cmp_)),
            "pos_err_max": _max(pe),
            "pos_err_p99": _p99(pe),
            "pos_err_max_rel": _max(pe) / scene_size,
            "pos_err_p99_rel": _p99(pe) / scene_size,
            "depth_err_max": _max(ze),
            "depth_err_max_rel": _max(ze) / scene_size,
            "depth_err_max_relz": _max(zrel),
            "normal_err_max": _max(ne),
            "normal_err_p99": _p99(ne),
            "iou": ious,
        }

    return {
        "n_pixels": int(id_r.size),
        "scene_size": scene_size,
        "band_width": int(band_width),
        "iou": {int(i): _iou(id_r == i, id_t == i) for i in all_ids},
        "interior": part(~band),
        "band": part(band),
    }


# ---------------------------------------------------------------------------
# 3. shadows
# ---------------------------------------------------------------------------

def shadow_metrics(lit_ref: np.ndarray, lit_test: np.ndarray, *, hit_mask: np.ndarray,
                   threshold: float = 0.5) -> dict[str, Any]:
    """Compare one light's shadow masks.

    Each mask is binarised as ``lit = value >= threshold``; only pixels in
    ``hit_mask`` are considered (values elsewhere, NaN included, are
    ignored).

    Parameters
    ----------
    lit_ref, lit_test : (H, W) float arrays
        Visibility of the light, 1 lit, 0 shadowed (soft values allowed).
    hit_mask : (H, W) bool array, keyword-only
        Pixels to compare, typically ``(id_ref >= 0) & (id_test >= 0)``.
    threshold : float, keyword-only
        Binarisation threshold.

    Returns
    -------
    dict
        ``n_pixels`` (pixels in ``hit_mask``), ``shadow_ref``,
        ``shadow_test`` (shadowed pixel counts), ``mismatch`` (pixels lit in
        one and shadowed in the other), ``mismatch_fraction`` (of
        ``n_pixels``, 0 when empty), ``iou_shadow`` (IoU of the shadowed
        regions, 1.0 when both are empty).
    """
    a = _float_image(lit_ref, "lit_ref", finite=False)
    b = _float_image(lit_test, "lit_test", finite=False)
    m = _bool_image(hit_mask, "hit_mask")
    _same_shape(a, b, ("lit_ref", "lit_test"))
    _same_shape(a, m, ("lit_ref", "hit_mask"))
    try:
        threshold = float(threshold)
    except (TypeError, ValueError) as exc:
        raise ValueError("threshold: pass a float") from exc
    for name, x in (("lit_ref", a), ("lit_test", b)):
        if not np.all(np.isfinite(x[m])):
            raise ValueError(
                f"{name}: pass finite values inside hit_mask (found NaN/inf)")
    sa = m & ~(a >= threshold)
    sb = m & ~(b >= threshold)
    n = int(np.count_nonzero(m))
    mis = int(np.count_nonzero(sa ^ sb))
    return {
        "n_pixels": n,
        "shadow_ref": int(np.count_nonzero(sa)),
        "shadow_test": int(np.count_nonzero(sb)),
        "mismatch": mis,
        "mismatch_fraction": mis / n if n else 0.0,
        "iou_shadow": _iou(sa, sb),
    }


# ---------------------------------------------------------------------------
# 4. silhouettes
# ---------------------------------------------------------------------------

def _boundary(mask):
    """Inner boundary: mask pixels with a 4-neighbour outside the mask.

    Pixels on the image border count as boundary.
    """
    return mask & ~ndimage.binary_erosion(mask, border_value=0)


def silhouette_metrics(mask_ref: np.ndarray, mask_test: np.ndarray) -> dict[str, Any]:
    """Compare two silhouettes (object coverage masks).

    Parameters
    ----------
    mask_ref, mask_test : (H, W) bool arrays

    Returns
    -------
    dict
        ``iou`` (1.0 when both are empty), ``mismatch`` (pixels in exactly
        one mask), ``area_ref``, ``area_test``, ``hausdorff`` (symmetric
        Hausdorff distance in pixels between the masks' boundaries, by
        ``scipy.ndimage.distance_transform_edt``), ``hausdorff_ref_to_test``
        and ``hausdorff_test_to_ref`` (the directed distances).

        A boundary is the set of mask pixels with a 4-neighbour outside the
        mask; pixels on the image border count as boundary. The distances
        are 0 when both masks are empty and equal the image diagonal
        ``sqrt(H**2 + W**2)`` (a finite stand-in for infinity) when exactly
        one is empty.
    """
    a = _bool_image(mask_ref, "mask_ref")
    b = _bool_image(mask_test, "mask_test")
    _same_shape(a, b, ("mask_ref", "mask_test"))
    ba, bb = _boundary(a), _boundary(b)
    ea, eb = not np.any(ba), not np.any(bb)
    if ea and eb:
        d_ab = d_ba = 0.0
    elif ea or eb:
        d_ab = d_ba = float(math.hypot(*a.shape))
    else:
        d_ab = float(np.max(ndimage.distance_transform_edt(~bb)[ba]))
        d_ba = float(np.max(ndimage.distance_transform_edt(~ba)[bb]))
    return {
        "iou": _iou(a, b),
        "mismatch": int(np.count_nonzero(a ^ b)),
        "area_ref": int(np.count_nonzero(a)),
        "area_test": int(np.count_nonzero(b)),
        "hausdorff": max(d_ab, d_ba),
        "hausdorff_ref_to_test": d_ab,
        "hausdorff_test_to_ref": d_ba,
    }


# ---------------------------------------------------------------------------
# 5. t-lists
# ---------------------------------------------------------------------------

def _intervals(x, name):
    a = _array(x, name)
    if a.size == 0:
        return np.zeros((0, 2))
    if a.ndim != 2 or a.shape[1] != 2 or a.dtype.kind not in "fiu":
        raise ValueError(
            f"{name}: pass a (k, 2) float array of (t_entry, t_exit) pairs, "
            f"got shape {a.shape}, dtype {a.dtype}")
    a = a.astype(np.float64)
    if np.any(np.isnan(a)):
        raise ValueError(f"{name}: pass intervals without NaN")
    order = np.lexsort((a[:, 1], a[:, 0]))
    return a[order]


def tlist_agreement(intervals_ref: Any, intervals_test: Any, *, rtol: float = 1e-9,
                    atol: float = 0.0) -> dict[str, Any]:
    """Compare per-ray lists of (entry, exit) intervals.

    Each ray's intervals are sorted by entry (then exit) t before they are
    compared, so the order in which a renderer lists them does not matter.
    Endpoints ``a`` (ref) and ``b`` (test) agree when
    ``|a - b| <= atol + rtol * |a|`` (as ``numpy.isclose``); two equal
    infinities agree, an infinity against anything else does not.

    Parameters
    ----------
    intervals_ref, intervals_test : list of (k, 2) float arrays
        One entry per ray (same number of rays in both); ``k`` may differ
        between rays and ``(0, 2)`` or empty arrays mean no intersection.
        ``t = +/-inf`` endpoints are allowed, NaN is not.
    rtol, atol : float, keyword-only
        Tolerances for ``n_endpoint_fail``.

    Returns
    -------
    dict
        ``n_rays``; ``count_mismatch`` (rays whose interval counts differ)
        and ``count_mismatch_rays`` (their indices, at most the first 100);
        over rays whose counts agree: ``n_endpoints`` compared,
        ``max_abs`` (max ``|a - b|``) and ``max_rel`` (max
        ``|a - b| / max(|a|, |b|)``, 0 where both are 0) over finite
        endpoint pairs, ``n_inf_mismatch`` (endpoint pairs where one side is
        infinite and they differ), ``n_endpoint_fail`` (endpoint pairs
        outside tolerance, infinite mismatches included); ``n_rays_fail``
        (rays with a count mismatch or a failing endpoint) and ``agree``
        (``n_rays_fail == 0``).
    """
    if not isinstance(intervals_ref, (list, tuple)) or \
            not isinstance(intervals_test, (list, tuple)):
        raise ValueError(
            "intervals_ref, intervals_test: pass lists (one entry per ray) of "
            "(k, 2) arrays")
    if len(intervals_ref) != len(intervals_test):
        raise ValueError(
            f"intervals_ref, intervals_test: pass the same number of rays, "
            f"got {len(intervals_ref)} and {len(intervals_test)}")
    rtol = float(rtol)
    atol = float(atol)
    if not (rtol >= 0 and atol >= 0):
        raise ValueError("rtol, atol: pass non-negative tolerances")
    count_bad = []
    n_end = 0
    max_abs = 0.0
    max_rel = 0.0
    n_inf = 0
    n_fail = 0
    rays_fail = 0
    for i, (ra, rb) in enumerate(zip(intervals_ref, intervals_test, strict=True)):
        a = _intervals(ra, f"intervals_ref[{i}]").ravel()
        b = _intervals(rb, f"intervals_test[{i}]").ravel()
        if a.size != b.size:
            count_bad.append(i)
            rays_fail += 1
            continue
        n_end += a.size
        if a.size == 0:
            continue
        fin = np.isfinite(a) & np.isfinite(b)
        inf_bad = ~fin & (a != b)
        d = np.abs(a[fin] - b[fin])
        den = np.maximum(np.abs(a[fin]), np.abs(b[fin]))
        rel = np.divide(d, den, out=np.zeros_like(d), where=den > 0)
        if d.size:
            max_abs = max(max_abs, float(d.max()))
            max_rel = max(max_rel, float(rel.max()))
        fail = int(np.count_nonzero(d > atol + rtol * np.abs(a[fin])))
        fail += int(np.count_nonzero(inf_bad))
        n_inf += int(np.count_nonzero(inf_bad))
        n_fail += fail
        rays_fail += fail > 0
    return {
        "n_rays": len(intervals_ref),
        "count_mismatch": len(count_bad),
        "count_mismatch_rays": count_bad[:100],
        "n_endpoints": n_end,
        "max_abs": max_abs,
        "max_rel": max_rel,
        "n_inf_mismatch": n_inf,
        "n_endpoint_fail": n_fail,
        "n_rays_fail": int(rays_fail),
        "agree": rays_fail == 0,
    }


# ---------------------------------------------------------------------------
# 10. which renderer is wrong
# ---------------------------------------------------------------------------

def outlier(errors, *, references=("povray", "mitsuba")):
    """Name the renderer that is the odd one out among three.

    Parameters
    ----------
    errors : dict
        ``{(name1, name2): failed}`` for the three pairs of three renderers,
        e.g. ``{('ours', 'povray'): False, ('ours', 'mitsuba'): True,
        ('povray', 'mitsuba'): True}``; ``failed`` is true when the pair
        disagrees. The order inside a key does not matter.
    references : pair of str, keyword-only
        The two reference renderers; the third name is the one under test.

    Returns
    -------
    str or None
        The rule, in this order:

        1. no pair fails -> ``None``;
        2. exactly one renderer fails against both others while the other
           two agree -> that renderer's name (so a reference can be the
           odd one out when ours agrees with the other reference);
        3. the two references disagree (all three pairs fail, or only the
           reference pair fails) -> ``'references disagree'``;
        4. otherwise the references agree and ours fails against exactly
           one of them -> the name under test (every failure involves it).

        With ours/povray/mitsuba and failures (o-p, o-m, p-m):
        FFF None, TTF 'ours', TFT 'povray', FTT 'mitsuba',
        FFT and TTT 'references disagree', TFF and FTF 'ours'.
    """
    if not isinstance(errors, dict):
        raise ValueError(
            "errors: pass a dict {(name1, name2): bool} for the three pairs")
    refs = tuple(references)
    if len(refs) != 2 or refs[0] == refs[1]:
        raise ValueError("references: pass two different renderer names")
    fails = {}
    for key, value in errors.items():
        if not (isinstance(key, tuple) and len(key) == 2
                and key[0] != key[1]):
            raise ValueError(
                f"errors: pass keys that are pairs of two renderer names, got "
                f"{key!r}")
        k = frozenset(key)
        if k in fails:
            raise ValueError(f"errors: pair {key!r} is given twice")
        fails[k] = bool(value)
    names = set().union(*fails) if fails else set()
    if len(fails) != 3 or len(names) != 3 or not set(refs) <= names:
        raise ValueError(
            "errors: pass exactly the three pairs of three renderers, "
            f"including the references {refs}, e.g. {{('ours', 'povray'): "
            "False, ('ours', 'mitsuba'): False, ('povray', 'mitsuba'): "
            "False}")
    if not any(fails.values()):
        return None
    for name in sorted(names):
        others = sorted(names - {name})
        if fails[frozenset((name, others[0]))] and \
                fails[frozenset((name, others[1]))] and \
                not fails[frozenset(others)]:
            return name
    if fails[frozenset(refs)]:
        return "references disagree"
    (tested,) = names - set(refs)
    return tested
