"""Frame gate (services/camera/gate.py): the frame statistics, the routing to a frame
class's own filter with its own fitted values, the per-class σ scale, and a specialist's
training positives."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from services.camera.gate import BacklightGate, FrameGate
from services.camera.identifier import DEFAULT_MODEL, CameraIdentifier, DetectorConfig
from services.camera.model import RootFilter
from services.camera.train import TrainConfig, train_filter


def test_gate_counts_saturated_pixels_only():
    g = BacklightGate(level=250.0, min_fraction=1e-3)
    frame = np.full((100, 100), 249.0, np.float32)  # bright, but nothing saturated
    assert g.saturated_fraction(frame) == 0.0 and not g(frame)
    frame[:1, :9] = 255.0  # 9 of 10,000 pixels: below 0.1 %
    assert not g(frame)
    frame[:1, 9] = 250.0  # 10 of 10,000: exactly the fraction
    assert g.saturated_fraction(frame) == pytest.approx(1e-3) and g(frame)
    assert not g(np.zeros((0, 0), np.float32))


def test_frame_class_backlight_first_then_low_light():
    gate = FrameGate(BacklightGate(250.0, 1e-3), low_light_mean=36.0)
    dark = np.full((100, 100), 20.0, np.float32)
    assert gate(dark) == "low_light"
    assert gate(dark + 100.0) == "normal"
    dark[:10, :10] = 255.0  # 1 % saturated: backlit even though the mean is low
    assert gate(dark) == "backlight"
    assert FrameGate(low_light_mean=None)(np.zeros((10, 10), np.float32)) == "normal"


@pytest.fixture(scope="module")
def twin_model(tmp_path_factory) -> str:
    """The committed model with a different fitted threshold, saved as a second file: the
    routed frames must use ITS value, not the main model's or the config's."""
    f = RootFilter.load(DEFAULT_MODEL)
    g = replace(f, meta={**f.meta, "threshold": 123.0})
    p = tmp_path_factory.mktemp("gate") / "backlight.npz"
    g.save(p)
    return str(p)


def test_identifier_routes_backlit_frames_to_the_second_filter(twin_model):
    cfg = DetectorConfig(backlight_model=twin_model, threshold=-5.0)
    idf = CameraIdentifier.load(None, cfg)
    back = idf.specialists["backlight"]
    assert set(idf.specialists) == {"backlight"} and not back.specialists
    assert idf.threshold == -5.0  # the config's override applies to the main filter …
    assert back.threshold == 123.0  # … the second keeps its own fitted value
    rng = np.random.default_rng(0)
    frame = rng.integers(40, 200, (240, 320)).astype(np.uint8)
    normal = idf.identify_debug(frame)
    assert normal and all(dbg["filter"] == "main" for _, dbg in normal)
    frame[:20, :40] = 255  # a saturated patch (1 % of the frame): backlit
    out = idf.identify_debug(frame)
    assert out == []  # threshold 123: nothing is detected by the backlight filter
    # the main filter alone still detects on the same frame (so the routing did the work)
    assert CameraIdentifier(idf.filt, replace(cfg, backlight_model=None)).identify(frame)


def test_identifier_built_from_a_config_keeps_the_gate(twin_model):
    """Code that rebuilds an identifier from (filter, config), e.g. the ROI copy in the
    benchmarks, gets the same routing."""
    idf = CameraIdentifier.load(None, DetectorConfig(backlight_model=twin_model))
    roi = CameraIdentifier(idf.filt, DetectorConfig(**{**idf.config.to_dict(), "roi": (10, 200)}))
    assert roi.specialists["backlight"].config.roi == (10, 200)


def test_low_light_frames_route_to_their_model(twin_model):
    idf = CameraIdentifier.load(None, DetectorConfig(low_light_model=twin_model,
                                                     threshold=-5.0))
    rng = np.random.default_rng(2)
    dark = rng.integers(0, 30, (240, 320)).astype(np.uint8)
    assert idf.identify_debug(dark) == []  # the low-light model's threshold 123
    bright = (dark * 4 + 60).astype(np.uint8)
    out = idf.identify_debug(bright)
    assert out and {d["filter"] for _, d in out} == {"main"}


def test_specialist_takes_positives_only_from_its_condition(synth):
    """Positive windows come only from images of the specialist's condition; every image
    still supplies negatives."""
    tiny = dict(n_pos_images=8, n_neg_images=2, random_per_image=20, mining_rounds=0,
                near_per_image=5, min_scale=0.3, per_octave=5)

    def labelled(seed, no_pallets, rng):
        s = synth(seed, no_pallets, rng)
        s.conditions["backlight"] = seed % 2 == 0  # half of the images "backlit"
        return s

    _, all_info = train_filter(labelled, TrainConfig(seed=0, **tiny))
    _, sp_info = train_filter(labelled, TrainConfig(seed=0, specialist="backlight", **tiny))
    assert 0 < sp_info["positive_windows"] < all_info["positive_windows"]
    assert sp_info["random_negative_windows"] == all_info["random_negative_windows"]
    with pytest.raises(RuntimeError):  # no image of the condition: no positives at all
        train_filter(synth, TrainConfig(seed=0, specialist="backlight", **tiny))


def test_low_light_frames_take_their_own_sigma_scale():
    """A model with a fitted low-light σ scale applies it to frames that take the low-light
    denoising, and only to those; a config override of cov_scale applies to every frame."""
    m = RootFilter.load(DEFAULT_MODEL)
    f = replace(m, meta={k: v for k, v in m.meta.items() if k != "cov_scale_low_light"})
    a = f.meta["cov_scale"]
    g = replace(f, meta={**f.meta, "cov_scale_low_light": [3 * a[0], 3 * a[1]]})
    cfg = DetectorConfig(threshold=-5.0, max_ellipse=10.0, max_shift=1.0)
    rng = np.random.default_rng(1)
    dark = rng.integers(0, 30, (240, 320)).astype(np.uint8)
    bright = (dark * 4 + 60).astype(np.uint8)
    for frame, low in ((dark, True), (bright, False)):
        plain = CameraIdentifier(f, cfg).identify_debug(frame)
        scaled = CameraIdentifier(g, cfg).identify_debug(frame)
        assert plain and len(plain) == len(scaled)
        assert all(d["low_light"] is low for _, d in scaled)
        floor = f.meta["cov_floor_px"] ** 2
        for (p, dp), (s, _) in zip(plain, scaled, strict=True):
            ratio = (s.covariance[0][0] - floor) / (p.covariance[0][0] - floor)
            assert ratio == pytest.approx(9.0 if low else 1.0, rel=1e-9), dp
    fixed = CameraIdentifier(g, replace(cfg, cov_scale=(1.0, 1.0)))
    assert fixed.cov_scale_for(True) == (1.0, 1.0)


def test_low_light_frames_take_their_own_threshold():
    """A fitted low-light threshold applies to denoised dark frames only; a config threshold
    overrides both (the calibration's probe relies on that)."""
    m = RootFilter.load(DEFAULT_MODEL)
    base = {k: v for k, v in m.meta.items() if k != "threshold_low_light"}
    f = replace(m, meta={**base, "threshold": -5.0})
    g = replace(m, meta={**base, "threshold": -5.0, "threshold_low_light": 123.0})
    cfg = DetectorConfig(max_ellipse=10.0, max_shift=1.0)
    rng = np.random.default_rng(1)
    dark = rng.integers(0, 30, (240, 320)).astype(np.uint8)
    bright = (dark * 4 + 60).astype(np.uint8)
    assert CameraIdentifier(f, cfg).identify(dark), "the plain model detects on noise"
    assert CameraIdentifier(g, cfg).identify(dark) == []
    def key(idents):
        return [(d.bbox, d.peak, d.covariance, d.score, d.accepted) for d in idents]

    assert key(CameraIdentifier(g, cfg).identify(bright)) == key(
        CameraIdentifier(f, cfg).identify(bright))
    assert CameraIdentifier(g, replace(cfg, threshold=-5.0)).threshold_for(True) == -5.0


def test_committed_main_model_has_a_dark_frame_threshold():
    """Dark clutter scores higher than normal clutter (train.calibrate): the committed main
    model carries a low-light threshold at least as strict as its main one."""
    m = RootFilter.load(DEFAULT_MODEL).meta
    assert m["threshold_low_light"] >= m["threshold"]
