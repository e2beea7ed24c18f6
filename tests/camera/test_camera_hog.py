"""HOG features, pyramid and dense filter scoring."""

from __future__ import annotations

import numpy as np
import pytest

from services.camera.correction import PeakCorrection, fit_correction
from services.camera.hog import (
    N_FEAT,
    cell_histograms,
    feature_pyramid,
    hog_features,
    pyramid_scales,
)
from services.camera.model import RootFilter, score_map


def test_vertical_edge_votes_into_horizontal_gradient_bins():
    img = np.zeros((64, 64), np.float32)
    img[:, 32:] = 100.0  # gradient points along +u → angle 0
    h = cell_histograms(img, 8)
    assert h.shape == (8, 8, 18)
    col = h[:, 3:5].sum(axis=(0, 1))
    assert np.argmax(col) in (0, 17)
    assert col[0] + col[17] > 0.95 * col.sum()
    assert h[:, 0].sum() == 0.0  # flat area: no votes


def test_hog_features_shape_range_and_contrast_invariance():
    rng = np.random.default_rng(1)
    img = rng.uniform(0, 255, (96, 160)).astype(np.float32)
    f = hog_features(img)
    assert f.shape == (10, 18, N_FEAT)
    assert np.all(f >= 0) and np.all(f[:, :, :18] <= 0.4 + 1e-6)  # 4 × 0.2 × 0.5
    f2 = hog_features(img * 3.0)  # block normalisation: (nearly) invariant to contrast
    np.testing.assert_allclose(f, f2, atol=2e-3)


def test_fast_pyramid_close_to_exact():
    """Resampled (Dollár) levels must stay close to exactly computed ones on a scene with
    edges at many scales."""
    import cv2
    rng = np.random.default_rng(2)
    img = np.full((480, 640), 100, np.float32)
    for _ in range(60):
        x, y = rng.integers(0, 600), rng.integers(0, 440)
        x1, y1 = int(x + rng.integers(10, 200)), int(y + rng.integers(10, 120))
        cv2.rectangle(img, (int(x), int(y)), (x1, y1),
                      float(rng.uniform(0, 255)), -1)
    img = cv2.GaussianBlur(img, (0, 0), 1.0)
    scales = pyramid_scales(img.shape, 0.3, 1.0, 5, (6, 24))
    fast = feature_pyramid(img, scales, per_octave=5, fast=True)
    exact = feature_pyramid(img, scales, per_octave=5, fast=False)
    for a, b in zip(fast, exact, strict=True):
        h = min(a.features.shape[0], b.features.shape[0])
        w = min(a.features.shape[1], b.features.shape[1])
        fa, fb = a.features[:h, :w].ravel(), b.features[:h, :w].ravel()
        assert np.corrcoef(fa, fb)[0, 1] > (0.999 if a.exact else 0.7)


def test_score_map_equals_brute_force_dot_products():
    rng = np.random.default_rng(3)
    F = rng.standard_normal((15, 40, N_FEAT)).astype(np.float32)
    W = rng.standard_normal((6, 24, N_FEAT)).astype(np.float32)
    s = score_map(F, W, -0.25)
    assert s.shape == (10, 17)
    for y, x in [(0, 0), (9, 16), (4, 7)]:
        assert s[y, x] == pytest.approx(float((F[y:y + 6, x:x + 24] * W).sum()) - 0.25, rel=1e-4)
    assert score_map(F[:5], W).size == 0


def test_root_filter_roundtrip(tmp_path):
    W = np.arange(6 * 24 * N_FEAT, dtype=np.float32).reshape(6, 24, N_FEAT)
    f = RootFilter(W, 0.5, (1, 1, 5, 23), 8, {"threshold": 0.1, "correction": {"k_w": 0.05}})
    f.save(tmp_path / "m.npz")
    g = RootFilter.load(tmp_path / "m.npz")
    np.testing.assert_array_equal(g.weights, W)
    assert g.bias == 0.5 and g.meta["correction"]["k_w"] == 0.05


def test_fit_correction_recovers_fractions():
    rng = np.random.default_rng(4)
    n = 200
    w = rng.uniform(150, 700, n)
    h = w / 5.5
    boxes = np.c_[rng.uniform(0, 300, n), rng.uniform(200, 400, n), np.zeros(n), np.zeros(n)]
    boxes[:, 2] = boxes[:, 0] + w
    boxes[:, 3] = boxes[:, 1] + h
    peaks = np.c_[boxes[:, 0] + w / 2, boxes[:, 1] + h / 2] + rng.normal(0, 1.0, (n, 2))
    targets = peaks + np.c_[0.05 * w, 0.12 * h] + rng.normal(0, 0.5, (n, 2))
    c = fit_correction(peaks, boxes, targets)
    assert c.k_w == pytest.approx(0.05, abs=0.003)
    assert c.k_h == pytest.approx(0.12, abs=0.01)
    # eq. 5.10 applied
    assert PeakCorrection(0.05, 0.12).apply((10.0, 20.0), (0, 0, 200, 50)) == (20.0, 26.0)
