"""Round-5 feature options: the HOG noise floor (ε ∝ gradient floor², soft threshold) and the
gamma compression — off by default (HEAD's features), consistent in training and detection."""

from __future__ import annotations

import numpy as np
import pytest

from services.camera.hog import (
    _histograms,
    _normalisers,
    cell_histograms,
    feature_pyramid,
    felzenszwalb_features,
    gamma_compress,
    gradient_floor,
    noise_energy,
    plane_pyramid,
    pyramid_scales,
)
from services.camera.identifier import CameraIdentifier, DetectorConfig, preprocess
from services.camera.model import RootFilter
from services.camera.train import TrainConfig


def _noise(sigma: float, seed: int = 0, shape: tuple[int, int] = (240, 320)) -> np.ndarray:
    return (100.0 + np.random.default_rng(seed).normal(0, sigma, shape)).astype(np.float32)


def _edges(noise: float = 1.0, seed: int = 1) -> np.ndarray:
    """Vertical step edges of 60 grey levels every 32 px, plus a little noise."""
    img = np.full((240, 320), 80.0, np.float32)
    for x in range(16, 320, 64):
        img[:, x:x + 32] += 60.0
    return img + np.random.default_rng(seed).normal(0, noise, img.shape).astype(np.float32)


@pytest.mark.parametrize("sigma", [1.0, 4.0, 12.0])
def test_gradient_floor_is_the_rayleigh_median_of_white_noise(sigma):
    # [-1 0 1] derivative of white noise σ: each component has std √2·σ, |∇| is Rayleigh,
    # median = √2·σ·√(2 ln 2) = 1.665 σ
    _, g = _histograms(_noise(sigma), 8, None, True)
    assert abs(g - 1.665 * sigma) < 0.05 * 1.665 * sigma, g


def test_noise_energy_matches_the_block_energy_of_pure_noise():
    # β = 1: ε is the block energy of a pure-noise 2×2 block (within the spread of the bins)
    hist, g = _histograms(_noise(5.0, 2), 8, None, True)
    u = hist[:, :, :9] + hist[:, :, 9:]
    e = np.einsum("ijk,ijk->ij", u, u)
    blk = e[:-1, :-1] + e[1:, :-1] + e[:-1, 1:] + e[1:, 1:]
    ratio = float(np.median(blk)) / noise_energy(1.0, g)
    assert 0.8 < ratio < 1.6, ratio
    assert noise_energy(None, g) == noise_energy(0.0, g) == 1e-4


def test_noise_eps_damps_pure_noise_cells_but_not_strong_edges():
    nz = _noise(5.0, 3)
    hist, g = _histograms(nz, 8, None, True)
    plain = felzenszwalb_features(hist)
    damped = felzenszwalb_features(hist, noise_energy(1.0, g))
    r_noise = float(np.abs(damped).mean() / np.abs(plain).mean())
    assert 0.55 < r_noise < 0.85, r_noise  # ≈ 1/√(1 + β²·E_noise/E)
    # a strong-edge frame with the noise floor of that noisy frame: edge cells barely move
    eh = cell_histograms(_edges(), 8)
    pe = felzenszwalb_features(eh)
    de = felzenszwalb_features(eh, noise_energy(1.0, g))
    mass = eh.sum(axis=2)[1:-1, 1:-1]
    strong = mass > 3 * np.percentile(mass, 25)  # the cells holding an edge
    assert strong.sum() > 50
    r_edge = float(de[strong].sum() / pe[strong].sum())
    assert r_edge > 0.95, r_edge
    flat = mass < 1.5 * np.percentile(mass, 25)  # the flat, noise-only cells beside them are damped
    assert float(de[flat].sum() / pe[flat].sum()) < 0.5


def test_soft_threshold_removes_noise_gradients_and_keeps_edges():
    nz = _noise(5.0, 4)
    h0, _ = _histograms(nz, 8, None, False)
    h2, _ = _histograms(nz, 8, 2.0, False)
    assert h2.sum() < 0.1 * h0.sum()
    e = _edges(1.0)
    e0, _ = _histograms(e, 8, None, False)
    e2, _ = _histograms(e, 8, 2.0, False)
    m0, m2 = e0.sum(axis=2), e2.sum(axis=2)
    strong = m0 > 3 * np.percentile(m0, 25)
    # edge cells keep their 8 edge gradients (60 each) minus k·g; only their noise goes
    assert strong.sum() > 50 and m2[strong].sum() > 0.75 * m0[strong].sum()
    assert m2[~strong].sum() < 0.1 * m0[~strong].sum()


def test_options_off_by_default_and_pyramid_paths_agree():
    img = np.tile(_edges(6.0, 5), (2, 2))
    sc = pyramid_scales(img.shape, 0.3, 1.0, 5, (6, 24))
    assert len(sc) > 5  # exact and resampled levels
    base = plane_pyramid(img, sc, 8, 5)
    for a, b in zip(base, plane_pyramid(img, sc, 8, 5, noise_eps=0.0), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(cell_histograms(img), _histograms(img, 8, None, True)[0])
    on = plane_pyramid(img, sc, 8, 5, noise_eps=1.0, noise_floor=1.0)
    lv = feature_pyramid(img, sc, 8, 5, noise_eps=1.0, noise_floor=1.0)
    assert any(not np.array_equal(a, b) for a, b in zip(base, on, strict=True))
    for p, level in zip(on, lv, strict=True):  # training and detection compute the same
        np.testing.assert_array_equal(p, level.features.transpose(2, 0, 1))


def test_resampled_levels_keep_the_noise_scaled_eps():
    # A resampled level's histograms carry the gain 1/r²; its ε must carry 1/r⁴, so that the
    # damping of a pure-noise level is the same as at the octave's exact level.
    nz = _noise(5.0, 6, (480, 640))
    sc = pyramid_scales(nz.shape, 0.5, 1.0, 4, (6, 24))
    plain = plane_pyramid(nz, sc, 8, 4)
    damped = plane_pyramid(nz, sc, 8, 4, noise_eps=1.0)
    ratios = [float(np.abs(d).mean() / np.abs(p).mean()) for d, p in zip(damped, plain,
                                                                          strict=True)]
    assert max(ratios) - min(ratios) < 0.1, ratios


def test_gamma_compression_and_preprocess_consistency():
    img = np.linspace(0, 255, 256, dtype=np.float32).reshape(16, 16)
    assert gamma_compress(img, None) is img and gamma_compress(img, 1.0) is img
    out = gamma_compress(img, 0.5)
    assert out[0, 0] == 0.0 and abs(out[-1, -1] - 255.0) < 1e-3
    assert np.all(np.diff(out.ravel()) > 0)
    np.testing.assert_allclose(out.ravel()[64], 255 * (64 / 255) ** 0.5, rtol=1e-5)
    # dark contrast gains relative to bright contrast (backlit face vs. glare)
    assert (out.ravel()[40] - out.ravel()[20]) / (out.ravel()[240] - out.ravel()[220]) > 2.5
    kw = dict(low_light_mean=36.0, low_light_blur=3.0, hog_gamma=0.5)
    dark = _noise(3.0, 7) * 0.2
    np.testing.assert_array_equal(preprocess(dark, DetectorConfig(**kw)),
                                  preprocess(dark, TrainConfig(**kw)))
    assert not np.array_equal(preprocess(dark, DetectorConfig(**kw)),
                              preprocess(dark, DetectorConfig(low_light_mean=36.0,
                                                              low_light_blur=3.0)))


def test_identifier_uses_the_feature_settings_the_model_was_trained_with():
    w = np.zeros((6, 24, 31), np.float32)
    filt = RootFilter(w, 0.0, (1, 2, 5, 22), 8, {"hog_noise_eps": 1.5, "hog_gamma": 0.5})
    idf = CameraIdentifier(filt, DetectorConfig())
    assert idf.hog_setting("hog_noise_eps") == 1.5 and idf.hog_setting("hog_gamma") == 0.5
    assert idf.hog_setting("hog_noise_floor") is None
    over = CameraIdentifier(filt, DetectorConfig(hog_noise_eps=0.0))
    assert over.hog_setting("hog_noise_eps") == 0.0
    assert CameraIdentifier(RootFilter(w, 0.0, (1, 2, 5, 22)), DetectorConfig()
                            ).hog_setting("hog_noise_eps") is None


def test_normalisers_default_eps_is_felzenszwalbs():
    hist = cell_histograms(_edges(), 8)
    a = _normalisers(hist)[1][0]
    b = _normalisers(hist, 1e-4)[1][0]
    np.testing.assert_array_equal(a, b)
    assert gradient_floor(np.zeros((0, 0), np.float32)) == 0.0
