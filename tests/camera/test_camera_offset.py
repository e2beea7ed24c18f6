"""Appearance offset regressor (services/camera/offset.py) and the detection window."""

from __future__ import annotations

import numpy as np
import pytest

from services.camera.hog import mirror_features
from services.camera.offset import (
    OffsetRegressor,
    descriptor,
    fit_offset_regressor,
    mirror_descriptor,
)


def test_mirror_descriptor_is_descriptor_of_mirrored_window():
    rng = np.random.default_rng(1)
    w = rng.uniform(0, 0.4, (6, 24, 31))
    np.testing.assert_allclose(mirror_descriptor(descriptor(w), 24),
                               descriptor(mirror_features(w)), atol=1e-12)
    assert not np.allclose(descriptor(w), descriptor(mirror_features(w)))


def _windows(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Windows whose left/right energy imbalance encodes a known offset fraction."""
    t = rng.uniform(-0.05, 0.05, n)
    w = rng.uniform(0, 0.1, (n, 6, 24, 31))
    ramp = np.linspace(-1, 1, 24)
    w[:, :, :, 27:31] += (0.2 + 2.0 * t[:, None, None, None] * ramp[None, None, :, None])
    return w, t


def test_fit_recovers_offset_and_is_antisymmetric():
    rng = np.random.default_rng(2)
    w, t = _windows(300, rng)
    reg = fit_offset_regressor(w, t, seed=0)
    wt, tt = _windows(100, np.random.default_rng(3))
    pred = np.array([reg.predict(x) for x in wt])
    assert np.corrcoef(pred, tt)[0, 1] > 0.95
    assert np.sqrt(np.mean((pred - tt) ** 2)) < 0.3 * np.std(tt)
    # mirror symmetry: a mirrored window gets the negated offset, a frontal one ≈ 0
    pm = np.array([reg.predict(mirror_features(x)) for x in wt])
    np.testing.assert_allclose(pm, -pred, atol=2e-3)
    assert abs(reg.intercept) < 1e-9
    back = OffsetRegressor.from_dict(reg.to_dict())
    assert back.predict(wt[0]) == pytest.approx(reg.predict(wt[0]))


def test_fit_needs_samples():
    with pytest.raises(ValueError):
        fit_offset_regressor(np.zeros((3, 6, 24, 31)), np.zeros(3))


def test_detection_window_equals_pyramid_window():
    """The window the identifier hands to the regressor is the level's feature window of the
    detection (training extracts the same), zero outside the level."""
    from services.camera.hog import feature_pyramid
    from services.camera.identifier import CameraIdentifier, DetectorConfig
    from services.camera.model import RootFilter
    from services.camera.scoremap import Detection

    rng = np.random.default_rng(5)
    gray = rng.uniform(0, 255, (120, 260)).astype(np.float32)
    filt = RootFilter(np.zeros((6, 24, 31), np.float32), 0.0, (1.0, 1.0, 5.0, 23.0))
    idf = CameraIdentifier(filt, DetectorConfig(low_light_mean=None, min_scale=0.5))
    scales, planes, _ = idf.score_pyramid_planes(gray)
    levels = feature_pyramid(gray, scales, 8, idf.config.per_octave)
    f = levels[0].features
    inside = idf.window(planes[0], Detection((0, 0, 1, 1), 0.0, 0, scales[0], (2, 3)))
    np.testing.assert_array_equal(inside, f[2:8, 3:27])
    edge = idf.window(planes[0], Detection((0, 0, 1, 1), 0.0, 0, scales[0], (-2, -1)))
    assert np.all(edge[:2] == 0) and np.all(edge[:, :1] == 0)
    np.testing.assert_array_equal(edge[2:, 1:], f[0:4, 0:23])


def test_output_at_a_threshold_is_the_probe_output_above_it():
    """calibrate() runs the detector once at the probe threshold and derives the output at
    the fitted threshold by filtering scores (greedy NMS depends only on higher scores, the
    level inclusion score is fixed): that shortcut must equal a real run."""
    from services.camera.evaluate import _render
    from services.camera.identifier import CameraIdentifier, DetectorConfig

    img, _, _ = _render(300_001, False, (1.5, 4.0), (-15.0, 15.0))  # a control seed
    base = dict(level_threshold=-1.6, offset_regressor=False)
    low = CameraIdentifier.load(None, DetectorConfig(threshold=-0.6, **base)).identify(img)
    for t in (0.0, 0.5):
        high = CameraIdentifier.load(None, DetectorConfig(threshold=t, **base)).identify(img)
        kept = [d for d in low if d.score > t]
        assert len(kept) >= 1
        assert [(d.bbox, d.peak, d.accepted) for d in high] == \
               [(d.bbox, d.peak, d.accepted) for d in kept]
    assert len(low) > len([d for d in low if d.score > 0.5])  # the filter removed some


def test_committed_regressor_undoes_the_yaw_offset():
    """Pallets yawed ±8°/±14° at 2 and 3 m: the true face centre sits off the box centre on
    the side given by the yaw sign; the committed model's regressed offset follows the yaw
    sign at ±14° and brings the peaks closer to the true centres than eq. 5.10 alone."""
    from forksight.geometry import Pose2
    from forksight.sim.camera import render_image
    from forksight.sim.rig import Rig
    from forksight.sim.scene import PalletInstance, Scene
    from services.camera.identifier import CameraIdentifier, DetectorConfig

    on = CameraIdentifier.load()
    assert on.offset_regressor is not None, "the committed model carries a fitted regressor"
    off = CameraIdentifier(on.filt, DetectorConfig(offset_regressor=False))
    e_on, e_off = [], []
    for dist in (2.0, 3.0):
        for yaw in (-14.0, -8.0, 8.0, 14.0):
            scene = Scene(seed=3)
            rig = Rig()
            laser = rig.world_T_laser(Pose2())
            scene.add_pallet(PalletInstance("p", Pose2(laser.t[0] + dist, 0.0, np.radians(yaw))))
            res = render_image(scene, rig.world_T_camera(Pose2()), rig.intrinsics,
                               np.random.default_rng(8))
            c = np.array(res.pallets[0].face_center_px)
            a = [(d, g) for d, g in on.identify_debug(res.image) if d.accepted]
            b = [d for d in off.identify(res.image) if d.accepted]
            assert len(a) == 1 and len(b) == 1
            if abs(yaw) > 10:
                assert np.sign(a[0][1]["offset_px"]) == np.sign(yaw)
            e_on.append(abs(a[0][0].peak[0] - c[0]))
            e_off.append(abs(b[0].peak[0] - c[0]))
    assert np.mean(e_on) < 0.6 * np.mean(e_off), (e_on, e_off)
