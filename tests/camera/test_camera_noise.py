"""Noise-driven denoising: the Immerkær noise estimate and the step built on it."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from services.camera.hog import denoise_by_noise, estimate_noise
from services.camera.identifier import DetectorConfig, preprocess
from services.camera.train import TrainConfig


def _scene(sigma: float, seed: int = 0) -> np.ndarray:
    """Smooth ramps and a few soft-edged rectangles (structure the estimator must ignore)
    plus white Gaussian noise of ``sigma`` grey levels."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:480, 0:640].astype(np.float32)
    img = 40 + 0.1 * xx + 0.05 * yy
    for _ in range(6):
        x, y = int(rng.integers(0, 560)), int(rng.integers(0, 420))
        img[y:y + 50, x:x + 70] += float(rng.uniform(-30, 30))
    img = cv2.GaussianBlur(img, (0, 0), 2.0)
    return img + rng.normal(0, sigma, img.shape).astype(np.float32)


@pytest.mark.parametrize("sigma", [2.0, 5.0, 10.0])
def test_noise_estimate_recovers_the_added_noise(sigma):
    est = estimate_noise(_scene(sigma))
    assert abs(est - sigma) < 0.12 * sigma, est


def test_noise_estimate_ignores_smooth_structure():
    assert estimate_noise(_scene(0.0)) < 0.3


def test_denoise_by_noise_blurs_only_noisy_frames_by_the_measured_noise():
    quiet, noisy = _scene(2.0, 1), _scene(10.0, 2)
    assert denoise_by_noise(quiet, 0.5, 5.0, 6.0) is quiet  # below the noise floor: as is
    assert denoise_by_noise(noisy, None, 5.0, 6.0) is noisy  # off
    out = denoise_by_noise(noisy, 0.5, 5.0, 6.0)
    sig = min(0.5 * estimate_noise(noisy), 6.0)  # ≈ 5 px
    np.testing.assert_allclose(out, cv2.GaussianBlur(noisy, (0, 0), sig), atol=1e-4)
    capped = denoise_by_noise(noisy, 0.5, 5.0, 3.0)
    np.testing.assert_allclose(capped, cv2.GaussianBlur(noisy, (0, 0), 3.0), atol=1e-4)
    assert estimate_noise(out) < 0.2 * estimate_noise(noisy)


def test_training_and_detection_preprocess_identically():
    noisy = _scene(9.0, 3)
    kw = dict(noise_blur_k=0.5, noise_blur_min=5.7, noise_blur_max=6.0, low_light_mean=36.0,
              low_light_blur=3.0)
    a = preprocess(noisy, DetectorConfig(**kw))
    b = preprocess(noisy, TrainConfig(**kw))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, noisy)
    # without noise_blur_k the mean-grey rule applies (this frame's mean is > 36: unchanged)
    assert preprocess(noisy, DetectorConfig(low_light_mean=36.0)) is noisy
