"""Score-map post-processing (eq. 3.1–3.3) on synthetic maps with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from services.camera.scoremap import (
    Detection,
    check_detection,
    fuse_maps,
    level_submap,
    map_gaussian,
    nms,
    normalise_map,
    profile_gaussian,
)


def gauss2d(w: int, h: int, mu: tuple[float, float], sd: tuple[float, float]) -> np.ndarray:
    u = np.arange(w)[None, :]
    v = np.arange(h)[:, None]
    return np.exp(-0.5 * (((u - mu[0]) / sd[0]) ** 2 + ((v - mu[1]) / sd[1]) ** 2))


def test_normalise_map_shifts_and_sums_to_one():
    m = np.array([[3.0, 5.0], [4.0, 7.0]])
    n = normalise_map(m)  # eq. 3.1: (m − 3) / Σ(m − 3) = [0, 2, 1, 4] / 7
    assert n.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(n, np.array([[0, 2], [1, 4]]) / 7.0)
    flat = normalise_map(np.full((3, 4), 2.5))
    np.testing.assert_allclose(flat, 1.0 / 12)


def test_profile_gaussian_recovers_mean_and_std():
    idx = np.arange(200)
    v = 2.0 + np.exp(-0.5 * ((idx - 87.3) / 9.0) ** 2)  # constant offset removed by eq. 3.3
    peak, std = profile_gaussian(v)
    assert peak - 1.0 == pytest.approx(87.3, abs=0.05)  # eq. 3.3 is 1-based
    assert std == pytest.approx(9.0, rel=0.02)


def test_map_gaussian_on_known_2d_gaussian():
    m = 0.3 + gauss2d(300, 120, (171.5, 48.2), (20.0, 7.0))
    peak, std = map_gaussian(m, origin=(100.0, 400.0))
    assert peak[0] == pytest.approx(271.5, abs=0.1)
    assert peak[1] == pytest.approx(448.2, abs=0.1)
    assert std[0] == pytest.approx(20.0, rel=0.02)
    assert std[1] == pytest.approx(7.0, rel=0.03)


def test_fuse_maps_product_of_gaussians():
    """Eq. 3.2 multiplies pseudo-probabilities: two Gaussians give the product Gaussian."""
    a = 1.0 + gauss2d(400, 200, (180.0, 90.0), (30.0, 12.0))
    b = 5.0 + 3.0 * gauss2d(400, 200, (220.0, 110.0), (40.0, 16.0))
    fused = fuse_maps([a, b])
    assert fused is not None and fused.sum() == pytest.approx(1.0)
    peak, std = map_gaussian(fused)
    mu_u = (180.0 * 40.0**2 + 220.0 * 30.0**2) / (30.0**2 + 40.0**2)
    mu_v = (90.0 * 16.0**2 + 110.0 * 12.0**2) / (12.0**2 + 16.0**2)
    sd_u = np.sqrt(30.0**2 * 40.0**2 / (30.0**2 + 40.0**2))
    sd_v = np.sqrt(12.0**2 * 16.0**2 / (12.0**2 + 16.0**2))
    assert peak[0] == pytest.approx(mu_u, abs=0.5)
    assert peak[1] == pytest.approx(mu_v, abs=0.5)
    assert std[0] == pytest.approx(sd_u, rel=0.05)
    assert std[1] == pytest.approx(sd_v, rel=0.05)


def test_fuse_maps_starts_from_confusion_map_and_detects_no_support():
    a = gauss2d(50, 20, (25, 10), (5, 3))
    np.testing.assert_allclose(fuse_maps([a]), normalise_map(a))  # uniform prior
    left = np.zeros((10, 10))
    left[:, :5] = 1.0
    right = np.zeros((10, 10))
    right[:, 5:] = 1.0
    assert fuse_maps([left, right]) is None  # disjoint support: product vanishes
    assert fuse_maps([]) is None


def test_subwindow_fusion_keeps_two_pallets_apart():
    """Fig. 3.27–3.28: whole-map fusion loses a pallet, per-box fusion keeps both."""
    w, h = 600, 100
    p1, p2 = (150.0, 50.0), (450.0, 50.0)
    lv1 = gauss2d(w, h, p1, (15, 8)) + 0.05 * gauss2d(w, h, p2, (15, 8))
    lv2 = 0.05 * gauss2d(w, h, p1, (15, 8)) + gauss2d(w, h, p2, (15, 8))
    lv3 = gauss2d(w, h, p1, (18, 9)) + gauss2d(w, h, p2, (18, 9))
    whole = fuse_maps([lv1, lv2, lv3])
    # whole-map product: both spots are weakened to the same small share, none dominates
    pk, sd = map_gaussian(whole)
    assert abs(pk[0] - p1[0]) > 50 and abs(pk[0] - p2[0]) > 50
    for (u0, u1), truth in (((50, 250), p1), ((350, 550), p2)):
        sub = fuse_maps([m[:, u0:u1] for m in (lv1, lv2, lv3)])
        pk, _ = map_gaussian(sub, origin=(u0, 0))
        assert pk[0] == pytest.approx(truth[0], abs=1.0)
        assert pk[1] == pytest.approx(truth[1], abs=1.0)


def test_level_submap_aligns_cells_to_image_pixels():
    """A single hot cell lands at the object centre of its window, in image pixels."""
    score = np.zeros((20, 30), np.float32)
    y, x = 7, 11
    score[y, x] = 1.0
    scale, cell, occ = 0.5, 8, (3.0, 12.0)
    u_expect = cell * (x + 1 + occ[1]) / scale - 0.5
    v_expect = cell * (y + 1 + occ[0]) / scale - 0.5
    us = np.arange(0, 800, dtype=float)
    vs = np.arange(0, 500, dtype=float)
    sub = level_submap(score, scale, cell, occ, us, vs)
    vv, uu = np.unravel_index(np.argmax(sub), sub.shape)
    assert abs(us[uu] - u_expect) <= 0.5 + 1e-6
    assert abs(vs[vv] - v_expect) <= 0.5 + 1e-6


def test_nms_removes_covered_boxes_by_score():
    d = [Detection((0, 0, 100, 20), 1.0, 0, 1.0), Detection((10, 2, 110, 22), 2.0, 1, 1.0),
         Detection((300, 0, 400, 20), 0.5, 0, 1.0), Detection((20, 5, 60, 15), 0.9, 0, 1.0)]
    kept = nms(d, 0.5)
    assert [k.score for k in kept] == [2.0, 0.5]


def test_check_detection_thresholds():
    box = (100.0, 200.0, 300.0, 240.0)  # 200 × 40, centre (200, 220)
    assert check_detection(box, (210.0, 222.0), (5.0, 2.0)) is None
    assert "displaced" in check_detection(box, (245.0, 222.0), (5.0, 2.0))  # 22.5 % > 20 %
    assert "displaced" in check_detection(box, (200.0, 229.0), (5.0, 2.0))
    # 95 % ellipse full width = 2·2.448·σ: σu = 25 → 122 px > 50 % of 200
    assert "ellipse" in check_detection(box, (200.0, 220.0), (25.0, 2.0))
    assert check_detection(box, (200.0, 220.0), (25.0, 2.0), max_ellipse=0.7) is None
