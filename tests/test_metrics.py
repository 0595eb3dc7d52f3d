"""Tests for reference.metrics against closed-form values."""

import json
import math
import sys

import numpy as np
import pytest

from raycheck.reference import metrics as M

# ---------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------

def disc(h, w, cy, cx, r):
    y, x = np.mgrid[0:h, 0:w]
    return (y - cy) ** 2 + (x - cx) ** 2 <= r * r


def lens_iou(r, d):
    """IoU of two discs of radius r whose centres are d apart (d < 2r)."""
    inter = 2 * r * r * math.acos(d / (2 * r)) - d / 2 * math.sqrt(4 * r * r - d * d)
    return inter / (2 * math.pi * r * r - inter)


def aov(ids, P=None, N=None, Z=None):
    """AOV dict; P/N/Z default to shared, finite fields, NaN/inf on misses."""
    h, w = ids.shape
    y, x = np.mgrid[0:h, 0:w].astype(float)
    if P is None:
        P = np.stack([0.1 * x, 0.1 * y, np.zeros_like(x)], -1)
    if N is None:
        N = np.zeros((h, w, 3))
        N[..., 2] = 1.0
    if Z is None:
        Z = np.full((h, w), 5.0)
    miss = ids < 0
    P = P.copy()
    N = N.copy()
    Z = Z.copy()
    P[miss] = np.nan
    N[miss] = np.nan
    Z[miss] = np.inf
    return {"id": ids, "Z": Z, "P": P, "N": N}


def jsonable(d):
    json.dumps(d, allow_nan=False)
    return True


# ---------------------------------------------------------------------------
# 1. boundary_band
# ---------------------------------------------------------------------------

def test_band_vertical_edge_width_1_and_2():
    ids = np.zeros((10, 10), int)
    ids[:, 5:] = 1
    b1 = M.boundary_band(ids, width=1)
    assert b1.dtype == bool and b1.shape == (10, 10)
    assert np.array_equal(np.where(b1.any(0))[0], [4, 5])
    assert b1[:, 4:6].all()
    b2 = M.boundary_band(ids, width=2)
    assert np.array_equal(np.where(b2.any(0))[0], [3, 4, 5, 6])
    assert not M.boundary_band(ids, width=0).any()


def test_band_uses_8_neighbourhood_and_hit_miss():
    ids = np.full((9, 9), -1)
    ids[4, 4] = 7  # single hit pixel in a miss background
    b = M.boundary_band(ids, width=1)
    expected = np.zeros((9, 9), bool)
    expected[3:6, 3:6] = True  # diagonals included
    assert np.array_equal(b, expected)
    # uniform image (and image border) is no change; all negative ids = miss
    assert not M.boundary_band(np.full((5, 5), 3)).any()
    neg = np.full((5, 5), -1)
    neg[2, 2] = -5
    assert not M.boundary_band(neg).any()


def test_band_bad_input():
    with pytest.raises(ValueError, match="integer"):
        M.boundary_band(np.zeros((4, 4)))
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        M.boundary_band(np.zeros((4, 4, 1), int))
    with pytest.raises(ValueError, match="width"):
        M.boundary_band(np.zeros((4, 4), int), width=-1)


# ---------------------------------------------------------------------------
# 2. hit_metrics
# ---------------------------------------------------------------------------

def scene_ids(shift=0):
    """Plane (id 0) on rows >= 40, miss above, disc id 1 in front."""
    ids = np.full((64, 64), -1)
    ids[40:, :] = 0
    ids[disc(64, 64, 34, 30 + shift, 12)] = 1
    return ids


def test_shifted_sphere_mismatches_only_in_band():
    ref_ids, test_ids = scene_ids(0), scene_ids(1)
    r = M.hit_metrics(aov(ref_ids), aov(test_ids), scene_size=2.0)
    assert jsonable(r)
    inner, band = r["interior"], r["band"]
    assert inner["hit_mismatch"] == 0 and inner["id_mismatch"] == 0
    assert inner["pos_err_max"] == 0 and inner["normal_err_max"] == 0
    assert inner["depth_err_max"] == 0
    dref, dtest = ref_ids == 1, test_ids == 1
    xor = dref ^ dtest
    # every disagreeing pixel is in the band and counted there
    assert band["hit_mismatch"] + band["id_mismatch"] == np.count_nonzero(xor)
    assert band["hit_mismatch"] == np.count_nonzero(xor & (np.arange(64)[:, None] < 40))
    assert band["id_mismatch"] == np.count_nonzero(xor & (np.arange(64)[:, None] >= 40))
    assert band["hit_mismatch"] > 0 and band["id_mismatch"] > 0
    assert inner["n_pixels"] + band["n_pixels"] == 64 * 64
    assert band["hit_mismatch_fraction"] == pytest.approx(
        band["hit_mismatch"] / band["n_pixels"])
    # global per-object IoU of the disc: |A & B| / |A | B|
    assert r["iou"][1] == pytest.approx(
        np.count_nonzero(dref & dtest) / np.count_nonzero(dref | dtest))
    assert r["iou"][1] < 1.0
    assert r["interior"]["iou"][1] == 1.0


def test_interior_position_depth_normal_errors():
    ids = scene_ids(0)
    ref = aov(ids)
    P = ref["P"].copy()
    Z = ref["Z"].copy()
    N = ref["N"].copy()
    P[34, 30, 0] += 0.25          # disc centre: interior
    Z[50, 10] += 0.5              # plane interior
    theta = 0.3
    N[50, 50] = (0.0, math.sin(theta), math.cos(theta))
    test = {"id": ids, "P": P, "Z": Z, "N": N}
    r = M.hit_metrics(ref, test, scene_size=2.0)
    assert jsonable(r)
    inner, band = r["interior"], r["band"]
    assert inner["pos_err_max"] == pytest.approx(0.25)
    assert inner["pos_err_max_rel"] == pytest.approx(0.125)
    assert inner["depth_err_max"] == pytest.approx(0.5)
    assert inner["depth_err_max_rel"] == pytest.approx(0.25)
    assert inner["depth_err_max_relz"] == pytest.approx(0.1)
    assert inner["normal_err_max"] == pytest.approx(theta, abs=1e-12)
    assert band["pos_err_max"] == 0 and band["depth_err_max"] == 0
    assert band["normal_err_max"] == 0
    assert inner["hit_mismatch"] == band["hit_mismatch"] == 0
    # the same perturbation on a band pixel is reported in the band only
    P2 = ref["P"].copy()
    P2[34, 30 - 12, 1] -= 0.75  # left edge of the disc
    r2 = M.hit_metrics(ref, {"id": ids, "P": P2, "Z": ref["Z"], "N": ref["N"]})
    assert r2["band"]["pos_err_max"] == pytest.approx(0.75)
    assert r2["interior"]["pos_err_max"] == 0


def test_band_is_union_of_both_images_bands():
    ref_ids = np.zeros((12, 12), int)
    test_ids = ref_ids.copy()
    test_ids[5, 5] = 1            # an id change present only in test
    ref = aov(ref_ids)
    P = ref["P"].copy()
    P[5, 5] += 100.0              # different object: must not be compared
    test = {"id": test_ids, "P": P, "Z": ref["Z"], "N": ref["N"]}
    r = M.hit_metrics(ref, test)
    assert r["band"]["n_pixels"] == 9
    assert r["band"]["id_mismatch"] == 1 and r["interior"]["id_mismatch"] == 0
    assert r["band"]["n_compared"] == 8
    assert r["band"]["pos_err_max"] == 0 and r["interior"]["pos_err_max"] == 0
    assert r["iou"] == {0: pytest.approx(143 / 144), 1: 0.0}


def test_p99_closed_form():
    ids = np.zeros((10, 10), int)   # one object, no boundary: all interior
    ref = aov(ids)
    P = ref["P"].copy()
    P[..., 0] += np.arange(100.0).reshape(10, 10)
    r = M.hit_metrics(ref, {"id": ids, "P": P, "Z": ref["Z"], "N": ref["N"]},
                      scene_size=4.0)
    assert r["band"]["n_pixels"] == 0
    assert r["interior"]["pos_err_max"] == pytest.approx(99.0)
    # linear-interpolated 99th percentile of 0..99 = 0.99 * 99
    assert r["interior"]["pos_err_p99"] == pytest.approx(98.01)
    assert r["interior"]["pos_err_p99_rel"] == pytest.approx(98.01 / 4)


def test_hit_metrics_empty_sets_are_zero_not_nan():
    ids = np.full((8, 8), -1)
    r = M.hit_metrics(aov(ids), aov(ids))
    assert jsonable(r)
    for part in ("interior", "band"):
        for k, v in r[part].items():
            if k not in ("iou", "n_pixels"):
                assert v == 0, k
    assert r["iou"] == {}


def test_hit_metrics_bad_input():
    ids = np.zeros((4, 4), int)
    good = aov(ids)
    with pytest.raises(ValueError, match="keys"):
        M.hit_metrics({"id": ids}, good)
    bad = dict(good, P=np.zeros((4, 4, 2)))
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        M.hit_metrics(good, bad)
    with pytest.raises(ValueError, match="same shape"):
        M.hit_metrics(good, aov(np.zeros((4, 5), int)))
    nanP = dict(good, P=good["P"].copy())
    nanP["P"][1, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        M.hit_metrics(good, nanP)
    with pytest.raises(ValueError, match="scene_size"):
        M.hit_metrics(good, good, scene_size=0)


# ---------------------------------------------------------------------------
# 3. shadows
# ---------------------------------------------------------------------------

def test_shadow_metrics_closed_form():
    h, w = 10, 20
    lit_ref = np.ones((h, w))
    lit_ref[:, :8] = 0.0          # shadow: columns 0..7
    lit_test = np.ones((h, w))
    lit_test[:, 2:10] = 0.2       # shadow: columns 2..9 (soft value < 0.5)
    hit = np.ones((h, w), bool)
    r = M.shadow_metrics(lit_ref, lit_test, hit_mask=hit)
    assert r["mismatch"] == 4 * h
    assert r["mismatch_fraction"] == pytest.approx(4 / 20)
    assert r["iou_shadow"] == pytest.approx(6 / 10)
    # restricting to hit pixels: exclude the disagreeing columns
    hit2 = hit.copy()
    hit2[:, :2] = False
    hit2[:, 8:10] = False
    lit_test_nan = lit_test.copy()
    lit_test_nan[:, 0] = np.nan   # ignored outside hit mask
    r2 = M.shadow_metrics(lit_ref, lit_test_nan, hit_mask=hit2)
    assert r2["mismatch"] == 0 and r2["iou_shadow"] == 1.0
    assert r2["n_pixels"] == h * 16
    # threshold decides soft values
    r3 = M.shadow_metrics(lit_ref, lit_test, hit_mask=hit, threshold=0.1)
    assert r3["shadow_test"] == 0 and r3["iou_shadow"] == 0.0


def test_shadow_both_empty_iou_one():
    lit = np.ones((5, 5))
    r = M.shadow_metrics(lit, lit, hit_mask=np.ones((5, 5), bool))
    assert r["iou_shadow"] == 1.0 and r["mismatch"] == 0
    r = M.shadow_metrics(lit, lit, hit_mask=np.zeros((5, 5), bool))
    assert r["mismatch_fraction"] == 0.0 and jsonable(r)
    with pytest.raises(ValueError, match="hit_mask"):
        M.shadow_metrics(lit, lit, hit_mask=np.ones((4, 5), bool))


# ---------------------------------------------------------------------------
# 4. silhouettes
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("d", [3, 8])
def test_disc_iou_matches_lens_formula(d):
    r = 30.0
    a = disc(128, 128, 64, 50, r)
    b = disc(128, 128, 64, 50 + d, r)
    s = M.silhouette_metrics(a, b)
    assert s["iou"] == pytest.approx(lens_iou(r, d), abs=0.01)
    assert s["mismatch"] == np.count_nonzero(a ^ b)
    # hit_metrics' per-object IoU agrees
    ia = np.where(a, 2, -1)
    ib = np.where(b, 2, -1)
    h = M.hit_metrics(aov(ia), aov(ib))
    assert h["iou"][2] == pytest.approx(s["iou"])
    # a shift of d pixels moves the boundary by d
    assert s["hausdorff"] == pytest.approx(d)


def test_square_shift_hausdorff():
    a = np.zeros((40, 40), bool)
    a[10:20, 10:20] = True
    b = np.roll(a, 1, axis=1)
    s = M.silhouette_metrics(a, b)
    assert s["hausdorff"] == 1.0
    assert s["iou"] == pytest.approx(90 / 110)
    assert s["mismatch"] == 20
    c = np.roll(np.roll(a, 3, axis=0), 4, axis=1)
    assert M.silhouette_metrics(a, c)["hausdorff"] == pytest.approx(5.0)
    assert M.silhouette_metrics(a, a)["hausdorff"] == 0.0


def test_hausdorff_is_between_boundaries_not_areas():
    a = np.zeros((40, 40), bool)
    a[10:30, 10:30] = True
    b = a.copy()
    b[15:25, 15:25] = False       # hole: its rim (rows/cols 14, 25) is boundary
    s = M.silhouette_metrics(a, b)
    # farthest rim pixel (e.g. (14, 19)) is 4 px from the outer boundary;
    # a filled-area Hausdorff would give 5 (hole centre to nearest b pixel)
    assert s["hausdorff"] == pytest.approx(4.0)
    assert s["hausdorff_ref_to_test"] == 0.0
    assert s["hausdorff_test_to_ref"] == pytest.approx(4.0)


def test_silhouette_empty_cases():
    z = np.zeros((30, 40), bool)
    a = z.copy()
    a[5:8, 5:8] = True
    s = M.silhouette_metrics(z, z)
    assert s["hausdorff"] == 0.0 and s["iou"] == 1.0
    s = M.silhouette_metrics(a, z)
    assert s["hausdorff"] == pytest.approx(50.0)  # diagonal of 30x40
    assert s["iou"] == 0.0 and jsonable(s)


# ---------------------------------------------------------------------------
# 5. t-lists
# ---------------------------------------------------------------------------

def test_tlist_agreement():
    ref = [np.array([[1.0, 2.0], [3.0, 4.0]]), np.zeros((0, 2)),
           np.array([[0.5, np.inf]]), np.array([[1.0, 2.0]])]
    r = M.tlist_agreement(ref, [x.copy() for x in ref])
    assert r["agree"] and r["count_mismatch"] == 0 and r["max_abs"] == 0
    assert r["n_endpoints"] == 8
    test = [np.array([[3.0, 4.0], [1.0, 2.0 + 1e-3]]),  # reordered, shifted
            np.array([[0.1, 0.2]]),                      # extra interval
            np.array([[0.5, 7.0]]),                      # inf vs finite
            np.array([[1.0, 2.0]])]
    r = M.tlist_agreement(ref, test, rtol=1e-6)
    assert jsonable(r)
    assert r["count_mismatch"] == 1 and r["count_mismatch_rays"] == [1]
    assert r["max_abs"] == pytest.approx(1e-3)
    assert r["max_rel"] == pytest.approx(1e-3 / (2.0 + 1e-3))
    assert r["n_inf_mismatch"] == 1
    assert r["n_endpoint_fail"] == 2
    assert r["n_rays_fail"] == 3 and not r["agree"]
    # loose tolerance accepts the shift
    r = M.tlist_agreement(ref[:1], test[:1], atol=1e-2)
    assert r["agree"]
    with pytest.raises(ValueError, match="same number of rays"):
        M.tlist_agreement(ref, test[:2])
    with pytest.raises(ValueError, match=r"\(k, 2\)"):
        M.tlist_agreement([np.zeros((2, 3))], [np.zeros((2, 3))])


# ---------------------------------------------------------------------------
# 6. shading
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("e", [1e-3, 0.05])
def test_psnr_constant_error(e):
    rng = np.random.default_rng(0)
    ref = rng.uniform(0, 0.5, (16, 24, 3))
    test = ref + e
    r = M.shading_metrics(ref, test)
    assert r["rmse"] == pytest.approx(e)
    assert r["psnr"] == pytest.approx(20 * math.log10(1 / e))
    assert r["max_abs"] == pytest.approx(e)
    assert r["max_lsb16"] == pytest.approx(e * 65535)
    assert r["count_over"] == 16 * 24 and r["fraction_over"] == 1.0


def test_shading_identical_and_threshold():
    ref = np.full((4, 5, 3), 0.3)
    r = M.shading_metrics(ref, ref)
    assert r["psnr"] == 200.0 and r["rmse"] == 0 and jsonable(r)
    test = ref.copy()
    test[1, 2, 1] += 3 / 65535    # over the default 2 LSB threshold
    test[3, 4, 0] += 1 / 65535    # under
    r = M.shading_metrics(ref, test)
    assert r["count_over"] == 1 and r["fraction_over"] == pytest.approx(1 / 20)
    assert r["max_lsb16"] == pytest.approx(3.0)
    assert (r["max_y"], r["max_x"]) == (1, 2)
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        M.shading_metrics(ref[..., :2], ref[..., :2])
    bad = ref.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        M.shading_metrics(ref, bad)


def test_oiio_compare_matches_closed_form():
    pytest.importorskip("OpenImageIO")
    ref = np.zeros((4, 5, 3))
    test = ref.copy()
    test[1, 2, 0] = 0.5
    test[3, 0, 2] = 0.05
    r = M.oiio_compare(ref, test, failthresh=0.1, warnthresh=0.01)
    assert jsonable(r)
    n = ref.size
    assert r["meanerror"] == pytest.approx(0.55 / n, rel=1e-6)
    rms = math.sqrt((0.25 + 0.0025) / n)
    assert r["rms_error"] == pytest.approx(rms, rel=1e-6)
    assert r["PSNR"] == pytest.approx(20 * math.log10(1 / rms), rel=1e-6)
    assert r["maxerror"] == pytest.approx(0.5)
    assert (r["maxx"], r["maxy"]) == (2, 1)
    assert r["nfail"] == 1 and r["nwarn"] == 2
    assert M.oiio_compare(ref, ref, failthresh=0.1, warnthresh=0.01)["PSNR"] == 200.0


def test_oiio_missing_raises_import_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "OpenImageIO", None)
    with pytest.raises(ImportError, match="openimageio"):
        M.oiio_compare(np.zeros((2, 2, 3)), np.zeros((2, 2, 3)),
                       failthresh=0.1, warnthresh=0.01)


# ---------------------------------------------------------------------------
# 7. CIEDE2000
# ---------------------------------------------------------------------------

def lab_to_linear_srgb(lab):
    """Exact inverse of metrics.linear_srgb_to_lab (inverse of its matrix)."""
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import colour
    cs = colour.RGB_COLOURSPACES["sRGB"]
    d65 = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]
    xyz = colour.Lab_to_XYZ(np.asarray(lab, float), d65)
    return xyz @ np.linalg.inv(cs.matrix_RGB_to_XYZ).T


def test_lab_conversion_known_values():
    lab = M.linear_srgb_to_lab(np.array([[[1.0, 1.0, 1.0], [1.0, 0.0, 0.0]]]))
    assert lab[0, 0] == pytest.approx([100.0, 0.0, 0.0], abs=0.02)
    # sRGB red: L*a*b* ~ (53.24, 80.09, 67.20) (published value)
    assert lab[0, 1] == pytest.approx([53.24, 80.09, 67.20], abs=0.05)


# Pairs 1, 7 and 17 of Sharma, Wu & Dalal (2005), Table 1.
SHARMA = [
    ((50.0, 2.6772, -79.7751), (50.0, 0.0, -82.7485), 2.0425),
    ((50.0, 0.0, 0.0), (50.0, -1.0, 2.0), 2.3669),
    ((50.0, 2.5, 0.0), (73.0, 25.0, -18.0), 27.1492),
]


def test_delta_e2000_sharma_pairs():
    a = lab_to_linear_srgb([[p[0] for p in SHARMA]])
    b = lab_to_linear_srgb([[p[1] for p in SHARMA]])
    de = M.delta_e2000_map(a, b)
    assert de.shape == (1, 3)
    assert de[0] == pytest.approx([p[2] for p in SHARMA], abs=1e-4)
    s = M.delta_e2000(a, b)
    assert s["max"] == pytest.approx(27.1492, abs=1e-4)
    assert s["mean"] == pytest.approx(sum(p[2] for p in SHARMA) / 3, abs=1e-4)
    assert jsonable(s)


def test_delta_e2000_identical_is_zero():
    rng = np.random.default_rng(1)
    img = rng.uniform(0, 1, (8, 8, 3))
    s = M.delta_e2000(img, img)
    assert s == {"mean": 0.0, "p99": 0.0, "max": 0.0}
    with pytest.raises(ValueError, match="same shape"):
        M.delta_e2000(img, img[:4])


# ---------------------------------------------------------------------------
# 8. FLIP
# ---------------------------------------------------------------------------

def test_flip_identical_zero_and_different_positive():
    pytest.importorskip("flip_evaluator")
    rng = np.random.default_rng(2)
    ref = rng.uniform(0, 1, (32, 32, 3))
    mean, emap = M.flip(ref, ref)
    assert mean == 0.0 and emap.shape == (32, 32) and not emap.any()
    test = ref.copy()
    test[8:16, 8:16] = 0.0
    mean, emap = M.flip(ref, test)
    assert mean > 0 and emap[8:16, 8:16].mean() > emap.mean()
    assert emap[24:, 24:].max() < emap[8:16, 8:16].max()
    # values above 1 are clipped in LDR: identical after clipping
    assert M.flip(ref * 0 + 2.0, ref * 0 + 3.0)[0] == 0.0
    mean_h, emap_h = M.flip(ref * 4, test * 4, mode="HDR")
    assert mean_h > 0 and emap_h.shape == (32, 32)


def test_flip_bad_input_raises_value_error():
    ref = np.full((16, 16, 3), 0.5)
    bad = ref.copy()
    bad[3, 3, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        M.flip(ref, bad)
    with pytest.raises(ValueError, match="non-negative"):
        M.flip(ref, ref - 1)
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        M.flip(ref[..., :1], ref[..., :1])
    with pytest.raises(ValueError, match="mode"):
        M.flip(ref, ref, mode="xdr")


def test_flip_system_exit_becomes_value_error(monkeypatch):
    fe = pytest.importorskip("flip_evaluator")

    def boom(*args, **kwargs):
        sys.exit(1)

    monkeypatch.setattr(fe, "evaluate", boom)
    ref = np.full((8, 8, 3), 0.5)
    with pytest.raises(ValueError, match="flip_evaluator"):
        M.flip(ref, ref)


# ---------------------------------------------------------------------------
# 9. report images
# ---------------------------------------------------------------------------

def test_mismatch_image_colours():
    a = np.array([[True, True], [False, False]])
    b = np.array([[True, False], [True, False]])
    img = M.mismatch_image(a, b)
    assert img.dtype == np.uint8 and img.shape == (2, 2, 3)
    assert img[0, 0].tolist() == [0, 255, 0]
    assert img[0, 1].tolist() == [255, 0, 0]
    assert img[1, 0].tolist() == [0, 0, 255]
    assert img[1, 1].tolist() == [0, 0, 0]


def test_heatmap_ramp():
    err = np.linspace(0, 2, 101).reshape(1, -1)
    img = M.heatmap(err, vmax=1.0)
    assert img.dtype == np.uint8 and img.shape == (1, 101, 3)
    assert img[0, 0].tolist() == [68, 1, 84]
    assert img[0, 50].tolist() == [253, 231, 37]
    assert (img[0, 50:] == img[0, 50]).all()  # clipped above vmax
    luma = img[0, :51].astype(float) @ [0.2126, 0.7152, 0.0722]
    assert np.all(np.diff(luma) > 0)          # monotone lightness
    nan_img = M.heatmap(np.array([[np.nan, np.inf]]), vmax=1.0)
    assert nan_img[0, 0].tolist() == [255, 0, 255]
    assert nan_img[0, 1].tolist() == [253, 231, 37]
    with pytest.raises(ValueError, match="vmax"):
        M.heatmap(err, vmax=0)


# ---------------------------------------------------------------------------
# 10. outlier
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("op,om,pm,expected", [
    (False, False, False, None),
    (True, True, False, "ours"),
    (True, False, True, "povray"),
    (False, True, True, "mitsuba"),
    (False, False, True, "references disagree"),
    (True, True, True, "references disagree"),
    (True, False, False, "ours"),
    (False, True, False, "ours"),
])
def test_outlier_rule(op, om, pm, expected):
    errors = {("ours", "povray"): op, ("mitsuba", "ours"): om,
              ("povray", "mitsuba"): np.bool_(pm)}
    assert M.outlier(errors) == expected


def test_outlier_bad_input():
    with pytest.raises(ValueError, match="three pairs"):
        M.outlier({("ours", "povray"): True})
    with pytest.raises(ValueError, match="twice"):
        M.outlier({("ours", "povray"): True, ("povray", "ours"): True,
                   ("povray", "mitsuba"): False})
