"""Calibration recovers thresholds; post-processing, vegetation indices, scores and blur metric."""

from __future__ import annotations

import numpy as np
import pytest

from tarspot.color import ThresholdSet, frame_scores, paper_sets, postprocess, vegetation_mask
from tarspot.color.blur import blur_ratio, variance_of_laplacian
from tarspot.color.calibrate import LabelError, LabelledPixels, calibrate, evaluate, fit_space
from tarspot.color.segment import canopy_mask, vegetation_index


def synthetic(seed: int = 0, n: int = 400) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (n, n, 3), dtype=np.uint8)


@pytest.mark.parametrize("truth", paper_sets(), ids=lambda s: s.space)
def test_calibrate_recovers_paper_thresholds(truth: ThresholdSet) -> None:
    img = synthetic()
    labels = truth.mask(img)
    data = LabelledPixels.from_images([(img, labels)])
    fit = fit_space(data, truth.space, name="fit")
    m = evaluate(fit, data)
    assert m.f1 == 1.0 and m.fp == 0 and m.fn == 0
    # Where the labels pin a bound down, it is recovered closely; a face the data never
    # reaches (e.g. Y max = 225 lies beyond the sRGB gamut inside this Cb/Cr box) opens to the
    # channel's end. Either way the fitted box selects the same colours as the truth:
    tol = {"rgb": 0, "ycbcr": 1, "hsv": 0.005, "lab": 0.5}[truth.space]
    rng = (
        truth.space
        and __import__("tarspot.color.spaces", fromlist=["x"]).CHANNEL_RANGES[truth.space]
    )
    for k in range(3):
        assert abs(fit.lo[k] - truth.lo[k]) <= tol or fit.lo[k] == rng[k][0], (k, fit.lo, truth.lo)
        assert abs(fit.hi[k] - truth.hi[k]) <= tol or fit.hi[k] == rng[k][1], (k, fit.hi, truth.hi)
    fresh = np.random.default_rng(99).integers(0, 256, (1000, 1000, 3), dtype=np.uint8)
    a, b = truth.mask(fresh), fit.mask(fresh)
    assert np.count_nonzero(a != b) <= 0.01 * np.count_nonzero(a)
    img2 = synthetic(seed=9, n=300)
    m2 = evaluate(fit, LabelledPixels.from_images([(img2, truth.mask(img2))]))
    assert m2.f1 > 0.98


def test_calibrate_hue_wrap_through_red() -> None:
    truth = ThresholdSet("red", "hsv", (0.95, 0.4, 0.3), (0.05, 1.0, 1.0), hue_wrap=True)
    img = synthetic(seed=4)
    data = LabelledPixels.from_images([(img, truth.mask(img))])
    fit = fit_space(data, "hsv")
    assert fit.hue_wrap and evaluate(fit, data).f1 == 1.0
    assert abs(fit.lo[0] - 0.95) < 0.01 and abs(fit.hi[0] - 0.05) < 0.01


def test_calibrate_noisy_labels_and_side_by_side_report() -> None:
    truth = paper_sets()[3]
    img = synthetic(seed=2)
    lab = truth.mask(img)
    rng = np.random.default_rng(5)
    noisy = lab ^ (rng.random(lab.shape) < 0.002)  # 0.2 % label noise
    train = LabelledPixels.from_images([(img, noisy)])
    img_v = synthetic(seed=3, n=250)
    val = LabelledPixels.from_images([(img_v, truth.mask(img_v))])
    fits = calibrate(train, validate=val, name="x")
    by = {f.set.space: f for f in fits}
    assert [f.set.name for f in fits] == ["x_rgb", "x_hsv", "x_ycbcr", "x_lab"]
    assert by["lab"].validate is not None and by["lab"].validate.f1 > 0.97
    # Lab labels are best explained by a Lab box (the paper's choice)
    assert by["lab"].train.f1 == max(f.train.f1 for f in fits)
    assert by["lab"].validate.f1 > by["rgb"].validate.f1


def test_calibrate_metric_changes_tradeoff() -> None:
    truth = paper_sets()[2]
    img = synthetic(seed=6)
    rng = np.random.default_rng(1)
    noisy = truth.mask(img) ^ (rng.random(img.shape[:2]) < 0.05)
    data = LabelledPixels.from_images([(img, noisy)])
    f2 = evaluate(fit_space(data, "ycbcr", metric="f2"), data)
    f05 = evaluate(fit_space(data, "ycbcr", metric="f0.5"), data)
    assert f2.recall >= f05.recall and f05.precision >= f2.precision


def test_label_errors() -> None:
    img = synthetic(n=50)
    with pytest.raises(LabelError, match="no positive"):
        fit_space(LabelledPixels.from_images([(img, np.zeros((50, 50), bool))]), "lab")
    with pytest.raises(LabelError, match="label mask is 40x50 but the image is 50x50"):
        LabelledPixels.from_images([(img, np.zeros((50, 40), bool))])
    with pytest.raises(LabelError, match="no negative"):
        calibrate(LabelledPixels.from_images([(img, np.ones((50, 50), bool))]))


def test_ignored_pixels_do_not_count() -> None:
    img = synthetic(n=60)
    lab = paper_sets()[0].mask(img)
    valid = np.ones_like(lab)
    valid[:30] = False
    d = LabelledPixels.from_images([(img, lab, valid)])
    assert d.n_pos + d.n_neg == 30 * 60


# --- post-processing and scores ----------------------------------------------------------------


def test_postprocess_opening_and_min_area() -> None:
    m = np.zeros((60, 60), bool)
    m[5, 5] = True  # speck
    m[10:30, 10:30] = True  # 400 px blob
    m[40:44, 40:44] = True  # 16 px blob
    m[50, 0:60] = True  # 1-px line
    out = postprocess(m, open_px=1)
    assert not out[5, 5] and not out[50].any() and out[11:29, 11:29].all() and out[41, 41]
    out2 = postprocess(m, open_px=0, min_area_px=50)
    assert out2[10:30, 10:30].all() and not out2[40:44, 40:44].any() and out2[50].all()
    # m^2 with a ground sample distance: 16 px * (0.01 m)^2 = 0.0016 m^2 < 0.002 m^2
    out3 = postprocess(m, open_px=0, min_area_m2=0.002, gsd_m=0.01)
    assert not out3[40:44, 40:44].any() and out3[10:30, 10:30].all()
    assert m[5, 5]  # input untouched
    with pytest.raises(ValueError):
        postprocess(m, min_area_m2=1.0)


def test_vegetation_indices_and_scores() -> None:
    img = np.zeros((10, 10, 3), np.uint8)
    img[:, :5] = (60, 140, 40)  # green canopy
    img[:, 5:8] = (190, 160, 90)  # dry leaf (tan)
    img[:, 8:] = (110, 90, 75)  # soil
    for idx in ("exg", "exgr", "cive", "ngrdi", "vari", "gli"):
        v = vegetation_index(img, index=idx)
        assert v[0, 0] > v[0, 6] and v[0, 0] > v[0, 9], idx
    veg = vegetation_mask(img)
    assert veg[:, :5].all() and not veg[:, 5:].any()
    dry = {"lab": paper_sets()[3].mask(img)}
    assert dry["lab"][:, 5:8].all() and not dry["lab"][:, :5].any()
    sc = frame_scores(dry, img)
    assert sc["n_px"] == 100 and sc["veg_frac"] == 0.5
    assert sc["lab_px"] == int(dry["lab"].sum())
    assert sc["lab_frac"] == dry["lab"].mean()
    assert sc["lab_veg_frac"] == pytest.approx(dry["lab"].sum() / (50 + dry["lab"].sum()))
    none = np.zeros((10, 10), bool)
    assert frame_scores(dry, vegetation=none)["lab_veg_frac"] == 1.0  # every plant pixel is dry
    assert np.isnan(frame_scores({"lab": none}, vegetation=none)["lab_veg_frac"])  # no plants
    # large frames go through a per-colour table: identical to the direct computation
    big = np.random.default_rng(0).integers(0, 256, (1024, 1024, 3), dtype=np.uint8)
    big[:512] = (60, 140, 40)
    assert np.array_equal(vegetation_mask(big), vegetation_index(big) > 0.1)
    can = canopy_mask(veg, radius_px=2)
    assert can[:, :7].all() and not can[:, 9].any()


# --- blur ----------------------------------------------------------------------------------------


def test_variance_of_laplacian_matches_float_reference_and_orders_blur() -> None:
    import cv2

    rng = np.random.default_rng(0)
    img = cv2.resize(
        rng.integers(0, 256, (120, 160, 3), dtype=np.uint8),
        (640, 480),
        interpolation=cv2.INTER_NEAREST,
    )
    gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    ref = float(cv2.Laplacian(gray, cv2.CV_64F).var())
    assert variance_of_laplacian(img) == pytest.approx(ref, rel=1e-9)
    b1 = cv2.GaussianBlur(img, (0, 0), 1.0)
    b2 = cv2.GaussianBlur(img, (0, 0), 2.0)
    v0, v1, v2 = (variance_of_laplacian(x) for x in (img, b1, b2))
    assert v0 > v1 > v2 > 0
    assert variance_of_laplacian(gray) == pytest.approx(v0)
    assert variance_of_laplacian(img, crop=0.5) > 0


def test_blur_ratio_flags_the_blurry_frame() -> None:
    vals = np.array([100, 110, 95, 105, 20, 100, 98, np.nan, 102, 101], float)
    r = blur_ratio(vals, 5)
    assert r[4] < 0.3 and np.all(r[[0, 1, 2, 3, 5, 6, 8, 9]] > 0.85) and np.isnan(r[7])
    t = blur_ratio(vals, 3, center=False)
    assert t[0] == 1.0 and t[4] < 0.3
    assert blur_ratio([], 5).size == 0
