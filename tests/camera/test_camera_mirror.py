"""Mirrored HOG features equal the HOG of the mirrored image (exact channel permutation)."""

from __future__ import annotations

import numpy as np

from services.camera.hog import MIRROR_CHANNELS, hog_features, mirror_features


def test_mirror_permutation_is_an_involution():
    assert sorted(MIRROR_CHANNELS.tolist()) == list(range(31))
    np.testing.assert_array_equal(MIRROR_CHANNELS[MIRROR_CHANNELS], np.arange(31))


def test_features_of_mirrored_image_equal_mirrored_features():
    rng = np.random.default_rng(3)
    img = rng.uniform(0, 255, (64, 96)).astype(np.float32)
    img[20:40, 10:50] += 80.0  # an off-centre, asymmetric structure
    a = hog_features(img[:, ::-1].copy())
    b = mirror_features(hog_features(img))
    assert a.shape == b.shape
    np.testing.assert_allclose(a, b, atol=1e-4)
    assert not np.allclose(a, hog_features(img), atol=1e-2)  # the image is not symmetric


def test_mixture_score_is_max_of_filter_and_mirrored_twin():
    from services.camera.model import score_map, score_map_max

    rng = np.random.default_rng(4)
    f = rng.normal(size=(12, 30, 31)).astype(np.float32)
    w = rng.normal(size=(3, 7, 31)).astype(np.float32)
    w2 = mirror_features(w)
    got = score_map_max(f, [w, w2], 0.25)
    want = np.maximum(score_map(f, w, 0.25), score_map(f, w2, 0.25))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-4)
    # the twin scores the mirrored features exactly as the filter scores the originals
    np.testing.assert_allclose(score_map(mirror_features(f), w2)[:, ::-1], score_map(f, w),
                               rtol=1e-5, atol=1e-4)
