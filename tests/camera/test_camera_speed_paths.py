"""The fast detection paths (issue #4) compute the same numbers as the reference paths:
channel-first features, implicitly padded row-wise scoring, the merged-bincount histogram."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from services.camera.hog import (
    N_SIGNED,
    cell_histograms,
    feature_pyramid,
    felzenszwalb_features,
    felzenszwalb_planes,
    mirror_features,
    plane_pyramid,
    pyramid_scales,
)
from services.camera.model import score_map_max, score_planes_max


def _image(seed: int, shape: tuple[int, int] = (200, 328)) -> np.ndarray:
    """Smooth random shapes + noise: real edges at every orientation, and flat areas."""
    rng = np.random.default_rng(seed)
    img = np.full(shape, 80.0, np.float32)
    for _ in range(12):
        x, y = int(rng.integers(0, shape[1])), int(rng.integers(0, shape[0]))
        cv2.rectangle(img, (x, y), (x + int(rng.integers(5, 80)), y + int(rng.integers(5, 50))),
                      float(rng.uniform(0, 255)), -1)
        cv2.circle(img, (int(rng.integers(0, shape[1])), int(rng.integers(0, shape[0]))),
                   int(rng.integers(3, 30)), float(rng.uniform(0, 255)), -1)
    return img + rng.normal(0, 3, shape).astype(np.float32)


def _reference_histograms(gray: np.ndarray, cell: int = 8) -> np.ndarray:
    """Plain per-vote accumulation (np.add.at), float64 sums: the definition."""
    h, w = (gray.shape[0] // cell) * cell, (gray.shape[1] // cell) * cell
    g = np.ascontiguousarray(gray[:h, :w], dtype=np.float32)
    mag, ang = cv2.cartToPolar(cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=1),
                               cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=1))
    b = ang * np.float32(N_SIGNED / (2 * np.pi))
    b0 = np.floor(b).astype(np.int64)
    w1 = (b - b0.astype(np.float32)) * mag
    w0 = mag - w1
    rows, cols = np.indices((h, w)) // cell
    hist = np.zeros((h // cell, w // cell, N_SIGNED + 2))
    np.add.at(hist, (rows, cols, b0), w0.astype(np.float64))
    np.add.at(hist, (rows, cols, b0 + 1), w1.astype(np.float64))
    hist[:, :, 0] += hist[:, :, N_SIGNED]
    return hist[:, :, :N_SIGNED]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_histograms_match_per_vote_definition(seed):
    img = _image(seed)
    got = cell_histograms(img, 8)
    want = _reference_histograms(img, 8)
    assert got.dtype == np.float32 and got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=2e-7, atol=1e-6)
    assert got.sum() > 1e3  # the image has edges (the comparison is not vacuous)


def test_planes_are_the_features_bit_for_bit():
    img = _image(3)
    scales = pyramid_scales(img.shape, 0.3, 1.0, 5, (4, 6))
    levels = feature_pyramid(img, scales, per_octave=5)
    planes = plane_pyramid(img, scales, per_octave=5)
    assert len(planes) == len(levels) >= 5
    for lv, p in zip(levels, planes, strict=True):
        assert p.shape == (31, *lv.features.shape[:2])
        assert np.array_equal(p.transpose(1, 2, 0), lv.features)
    assert np.array_equal(felzenszwalb_planes(np.zeros((2, 5, 18), np.float32)),
                          np.zeros((31, 0, 3), np.float32))
    assert felzenszwalb_features(cell_histograms(img)).shape[2] == 31


@pytest.mark.parametrize("pad", [(0, 0), (4, 13), (2, 1)])
@pytest.mark.parametrize("mirror", [False, True])
def test_implicitly_padded_scores_equal_padded_reference(pad, mirror):
    rng = np.random.default_rng(7)
    planes = np.ascontiguousarray(rng.uniform(0, 0.4, (31, 17, 40)).astype(np.float32))
    w = rng.normal(size=(6, 24, 31)).astype(np.float32)
    ws = [w, mirror_features(w)] if mirror else [w]
    py, px = pad
    feats = np.pad(planes.transpose(1, 2, 0), ((py, py), (px, px), (0, 0)))
    want = score_map_max(feats, ws, -0.3)
    got = score_planes_max(planes, ws, -0.3, pad)
    assert got.shape == want.shape
    # the same dot products; their float32 sums agree to rounding (the BLAS may block the
    # two layouts differently: test_camera_speed_equivalence.py)
    np.testing.assert_allclose(got, want, rtol=0, atol=5e-5)


def test_too_small_level_gives_empty_map():
    planes = np.ones((31, 2, 3), np.float32)
    w = np.ones((6, 24, 31), np.float32)
    assert score_planes_max(planes, [w], 0.0, (1, 1)).size == 0
    assert score_planes_max(planes, [w], 0.0, (4, 13)).shape == (2 + 8 - 5, 3 + 26 - 23)
