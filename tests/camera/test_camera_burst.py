"""Stationary low-light bursts (services/camera/burst.py) and the simulator's still-camera
frames (ImageConditions.frames): the first frame of a burst is the single-frame render, the
noise averages down as 1/√K, and only dark windows are averaged."""

from __future__ import annotations

import numpy as np
import pytest

from forksight.errors import InputError
from forksight.geometry import Pose2
from forksight.sim.camera import ImageConditions, _sensor, render_image
from forksight.sim.rig import Rig
from forksight.sim.scene import PalletInstance, Scene
from services.camera.burst import FrameWindow, average_frames, burst_input, is_dark
from services.camera.hog import estimate_noise, to_gray
from services.camera.identifier import CameraIdentifier, DetectorConfig


def _flat_frames(k: int, low_light: bool, seed: int = 0) -> np.ndarray:
    cond = ImageConditions(low_light=low_light, vignetting=0.0, optics_blur_sigma=0.0,
                           exposure_jitter=0.0, frames=k)
    img = np.full((96, 128, 3), 200.0, np.float32)
    return _sensor(img, np.zeros((96, 128), np.float32), cond, np.random.default_rng(seed), None)


def test_sensor_burst_first_frame_is_the_single_frame_and_noise_falls_as_sqrt_k():
    one = _flat_frames(1, True)
    four = _flat_frames(4, True)
    assert one.shape == (1, 96, 128, 3) and four.shape == (4, 96, 128, 3)
    assert np.array_equal(four[0], one[0])  # same draws as a single frame
    assert not np.array_equal(four[0], four[1])  # independent noise per frame
    s1 = float(to_gray(four[0]).std())
    s4 = float(average_frames(list(four)).std())
    assert s1 > 5.0  # low light: read noise ≥ 8 grey levels in colour, ~6 in grey
    assert 0.40 < s4 / s1 < 0.60  # 1/√4 = 0.5


def test_frames_condition_is_validated():
    assert ImageConditions.from_dict({"frames": 3}).frames == 3
    for bad in (0, 2.5, True, -1):
        with pytest.raises(InputError, match="frames"):
            ImageConditions.from_dict({"frames": bad})


@pytest.fixture(scope="module")
def dark_burst() -> tuple[np.ndarray, np.ndarray]:
    scene = Scene(seed=3)
    rig = Rig()
    laser = rig.world_T_laser(Pose2())
    scene.add_pallet(PalletInstance("p1", Pose2(laser.t[0] + 3.0, 0.05, np.radians(5.0))))
    cond = ImageConditions(low_light=True, frames=4)
    res = render_image(scene, rig.world_T_camera(Pose2()), rig.intrinsics,
                       np.random.default_rng(11), cond)
    single = render_image(scene, rig.world_T_camera(Pose2()), rig.intrinsics,
                          np.random.default_rng(11), ImageConditions(low_light=True))
    return res.burst, single.image


def test_rendered_burst_starts_with_the_single_render(dark_burst):
    burst, single = dark_burst
    assert burst.shape[0] == 4 and np.array_equal(burst[0], single)


def test_a_dark_window_is_averaged_and_its_noise_halves(dark_burst):
    burst, _ = dark_burst
    idf = CameraIdentifier.load(None, DetectorConfig(low_light_mean=36.0, low_light_blur=3.0,
                                                     burst_frames=4))
    assert is_dark(idf, to_gray(burst[0]))
    x, n = burst_input(idf, list(burst))
    assert n == 4 and x.dtype == np.float32 and x.ndim == 2
    np.testing.assert_allclose(x, np.mean([to_gray(f) for f in burst], axis=0), atol=1e-4)
    ratio = estimate_noise(x) / estimate_noise(to_gray(burst[0]))
    assert 0.4 < ratio < 0.65
    # the window is capped at burst_frames: only the last two frames
    two = CameraIdentifier.load(None, DetectorConfig(low_light_mean=36.0, low_light_blur=3.0,
                                                     burst_frames=2))
    x2, n2 = burst_input(two, list(burst))
    assert n2 == 2
    np.testing.assert_allclose(x2, average_frames(list(burst[-2:])), atol=1e-4)


def test_bright_frames_single_windows_and_off_pass_the_newest_frame(dark_burst):
    burst, _ = dark_burst
    burst = list(burst)
    on = CameraIdentifier.load(None, DetectorConfig(low_light_mean=36.0, low_light_blur=3.0,
                                                    burst_frames=4))
    bright = [np.clip(f.astype(np.int32) * 5, 0, 255).astype(np.uint8) for f in burst]
    assert not is_dark(on, to_gray(bright[-1]))
    x, n = burst_input(on, bright)
    assert n == 1 and x is bright[-1]
    x, n = burst_input(on, [burst[0]])
    assert n == 1 and x is burst[0]
    off = CameraIdentifier.load(None, DetectorConfig(low_light_mean=36.0, low_light_blur=3.0))
    x, n = burst_input(off, burst)
    assert n == 1 and x is burst[-1]
    # a bright frame in the window (the light came on) stops the averaging
    x, n = burst_input(on, [bright[0], burst[1], burst[2]])
    assert n == 1 and x is burst[2]
    # a frame of another size in the window is left out, not averaged
    small = burst[0][:100, :100]
    x, n = burst_input(on, [small, burst[1], burst[2]])
    assert n == 2
    with pytest.raises(InputError):
        burst_input(on, [])


def test_burst_frames_config_is_validated():
    assert DetectorConfig.from_dict({"burst_frames": 3}).burst_frames == 3
    for bad in (0, 31, 2.0, True):
        with pytest.raises(InputError, match="burst_frames"):
            DetectorConfig.from_dict({"burst_frames": bad})


def test_frame_window_keeps_still_frames_within_its_span():
    w = FrameWindow(size=3, window_s=1.0)
    a, b, c, d = (np.full((2, 2), v, np.uint8) for v in range(4))
    assert len(w.push(0, a, moving=False)) == 1
    assert len(w.push(300_000_000, b, moving=False)) == 2
    assert len(w.push(600_000_000, c, moving=False)) == 3
    frames = w.push(900_000_000, d, moving=False)
    assert [f[0, 0] for f in frames] == [1, 2, 3]  # capped at size
    assert [f[0, 0] for f in w.push(1_800_000_000, a, moving=False)] == [3, 0]  # 1 s span
    assert [f[0, 0] for f in w.push(1_900_000_000, b, moving=True)] == [1]  # moving clears


def test_deployed_pipeline_bursts_dark_frames_with_their_own_sigma_scale(dark_burst):
    """camera.yaml averages 3 still dark frames; the model carries a σ scale for dark bursts
    (fitted by `forksight train camera-burst`), used only when the image is a burst."""
    from dataclasses import replace

    from services.camera.burst import identify_window
    from services.camera.cli import DEFAULT_CAMERA_YAML, load_camera_config

    _, deployed = load_camera_config(DEFAULT_CAMERA_YAML)
    assert deployed.burst_frames == 3
    # the filter file's scales (the deployed covariance file refits them: covariance_fit.py,
    # test_camera_covariance.py)
    cfg = replace(deployed, covariance_model=None)
    idf = CameraIdentifier.load(None, cfg)
    meta = idf.filt.meta
    assert meta["burst_calibration"]["frames"] == cfg.burst_frames
    burst = tuple(meta["cov_scale_low_light_burst"])
    assert idf.cov_scale_for(True, 3) == burst
    assert idf.cov_scale_for(True, 1) == tuple(meta["cov_scale_low_light"])
    assert idf.cov_scale_for(False, 3) == idf.cov_scale
    # averaged dark clutter scores higher than single dark frames (train.calibrate)
    assert idf.threshold_for(True, 3) == meta["threshold_low_light_burst"]
    assert meta["threshold_low_light_burst"] > meta["threshold_low_light"] >= idf.threshold
    frames, _ = dark_burst
    out, x, n = identify_window(idf, list(frames[:3]))  # deployed, with its verifier
    assert n == 3
    assert any(d.accepted for d, _ in out), "the averaged dark pallet should be found"
    # the σ scale alone: root thresholds only (the verifier proposes lower on bursts, so
    # with it the burst and the single frame would not have the same candidates)
    root = CameraIdentifier.load(None, replace(cfg, verifier_model=None))
    out, x, n = identify_window(root, list(frames[:3]))
    one = root.identify_debug(x)  # the same image, told it is a single frame
    assert [d.peak for d, _ in out] == [d.peak for d, _ in one]
    for (d, g), (d1, _) in zip(out, one, strict=True):
        assert g["frames"] == 3
        floor = idf.cov_floor ** 2
        assert d.covariance[0][0] == pytest.approx((burst[0] * g["std"][0]) ** 2 + floor)
        assert d1.covariance[0][0] != pytest.approx(d.covariance[0][0])


def test_dark_bursts_take_their_own_threshold_when_the_model_has_one():
    from dataclasses import replace

    base = CameraIdentifier.load(None, DetectorConfig(low_light_mean=36.0, low_light_blur=3.0))
    meta = {k: v for k, v in base.filt.meta.items() if k != "threshold_low_light_burst"}
    plain = CameraIdentifier(replace(base.filt, meta={**meta, "threshold_low_light": 0.5}),
                             base.config)
    assert plain.threshold_for(True, 3) == plain.threshold_for(True, 1) == 0.5
    both = CameraIdentifier(replace(base.filt, meta={
        **meta, "threshold_low_light": 0.5, "threshold_low_light_burst": 0.9}), base.config)
    assert both.threshold_for(True, 1) == 0.5
    assert both.threshold_for(True, 3) == 0.9
    assert both.threshold_for(False, 3) == both.threshold
    fixed = CameraIdentifier(both.filt, DetectorConfig(threshold=0.3))
    assert fixed.threshold_for(True, 3) == 0.3  # an explicit threshold wins
