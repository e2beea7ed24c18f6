"""The committed model on simulator images: it loads, finds the pallet, and its
covariance is honest (NEES of the peak within the χ² band) on a small held-out set."""

from __future__ import annotations

import numpy as np
import pytest

from forksight.uncertainty import nees_consistent
from services.camera.evaluate import _iou, _match, _render
from services.camera.identifier import DEFAULT_MODEL, CameraIdentifier
from services.camera.train import EVAL_SEED_MIN, fully_visible


@pytest.fixture(scope="module")
def idf() -> CameraIdentifier:
    """The deployed pipeline: camera.yaml's settings, the main and the backlight model."""
    from services.camera.cli import DEFAULT_CAMERA_YAML, load_camera_config

    assert DEFAULT_MODEL.is_file(), "the trained model must be committed"
    _, cfg = load_camera_config(DEFAULT_CAMERA_YAML)
    assert cfg.backlight_model is not None, "camera.yaml names the backlight model"
    return CameraIdentifier.load(None, cfg)


def test_model_meta_has_fitted_calibration(idf):
    for f in (idf.filt, idf.specialists["backlight"].filt):
        m = f.meta
        assert {"threshold", "correction", "cov_scale", "training", "control"} <= set(m)
        assert m["training"]["train_scenario_seeds"][1] < EVAL_SEED_MIN


def test_committed_pipeline_finds_a_backlit_pallet_with_the_backlight_filter(idf):
    from forksight.geometry import Pose2
    from forksight.sim.camera import ImageConditions, render_image
    from forksight.sim.rig import Rig
    from forksight.sim.scene import PalletInstance, Scene

    scene = Scene(seed=3)
    rig = Rig()
    laser = rig.world_T_laser(Pose2())
    scene.add_pallet(PalletInstance("p1", Pose2(laser.t[0] + 2.4, -0.1, np.radians(-4.0))))
    res = render_image(scene, rig.world_T_camera(Pose2()), rig.intrinsics,
                       np.random.default_rng(7), ImageConditions(backlight=True))
    truth = res.pallets[0]
    assert truth.visible
    out = idf.identify_debug(res.image)
    acc = [(d, dbg) for d, dbg in out if d.accepted]
    assert len(acc) == 1, [(d.score, d.reason) for d, _ in out]
    d, dbg = acc[0]
    assert dbg["filter"] == "backlight"
    assert _iou(d.bbox, truth.bbox) > 0.5
    assert np.hypot(d.peak[0] - truth.face_center_px[0], d.peak[1] - truth.face_center_px[1]) < 12


def test_committed_model_finds_the_pallet_in_a_rendered_scene(idf):
    from forksight.geometry import Pose2
    from forksight.sim.camera import render_image
    from forksight.sim.rig import Rig
    from forksight.sim.scene import PalletInstance, Scene

    scene = Scene(seed=1)
    rig = Rig()
    laser = rig.world_T_laser(Pose2())
    scene.add_pallet(PalletInstance("p1", Pose2(laser.t[0] + 2.6, 0.1, np.radians(5.0))))
    res = render_image(scene, rig.world_T_camera(Pose2()), rig.intrinsics,
                       np.random.default_rng(5))
    truth = res.pallets[0]
    assert truth.visible
    idents = idf.identify(res.image)
    acc = [d for d in idents if d.accepted]
    assert len(acc) == 1, [(d.score, d.reason) for d in idents]
    d = acc[0]
    assert _iou(d.bbox, truth.bbox) > 0.5
    assert np.hypot(d.peak[0] - truth.face_center_px[0], d.peak[1] - truth.face_center_px[1]) < 12


def test_peak_covariance_is_honest_on_held_out_images(idf):
    errors, covs = [], []
    for i in range(40):
        img, truths, _ = _render(EVAL_SEED_MIN + 90_000 + i, False, (1.5, 4.0), (-15.0, 15.0))
        idents = idf.identify(img)
        for t in truths:
            if fully_visible(t) and 1.5 <= t.distance <= 4.0:
                m = _match(idents, t)
                if m is not None:
                    errors.append(np.array(m.peak) - np.array(t.face_center_px))
                    covs.append(np.array(m.covariance))
    assert len(errors) >= 30
    ok, mean, band = nees_consistent(np.array(errors), np.array(covs))
    assert ok, (mean, band)


def test_level_inclusion_is_decoupled_from_the_detection_threshold(idf):
    """Raising the detection threshold (below the pallet's score) must not change the eq. 3.2
    product of an accepted detection: level inclusion uses its own fitted score."""
    import dataclasses

    from services.camera.identifier import DetectorConfig

    img, truths, _ = _render(EVAL_SEED_MIN + 90_000, False, (1.5, 4.0), (-15.0, 15.0))
    base = idf.identify(img)
    assert base and idf.level_threshold < idf.threshold
    best = max(base, key=lambda d: d.score)
    cfg = dataclasses.replace(idf.config, threshold=best.score - 1e-3)
    assert isinstance(cfg, DetectorConfig)
    hi = CameraIdentifier(idf.filt, cfg).identify(img)
    same = [d for d in hi if d.bbox == best.bbox]
    assert len(same) == 1
    assert same[0].peak == best.peak and same[0].covariance == best.covariance


def test_relative_level_inclusion_only_removes_levels(idf):
    """``level_relative`` (an experiment knob, off by default): a huge margin changes
    nothing, a small one multiplies fewer level maps into the eq. 3.2 product."""
    import dataclasses

    img, _, _ = _render(EVAL_SEED_MIN + 90_000, False, (1.5, 4.0), (-15.0, 15.0))
    # root thresholds only: with the verifier, the map shape also moves its decisions
    idf = CameraIdentifier(idf.filt, dataclasses.replace(idf.config, verifier_model=None))
    base = idf.identify_debug(img)
    assert base
    wide = CameraIdentifier(idf.filt, dataclasses.replace(idf.config, level_relative=100.0))
    narrow = CameraIdentifier(idf.filt, dataclasses.replace(idf.config, level_relative=0.5))
    w, n = wide.identify_debug(img), narrow.identify_debug(img)
    assert [d.peak for d, _ in w] == [d.peak for d, _ in base]
    lv_base = [g["levels"] for _, g in base]
    lv_n = [g["levels"] for _, g in n]
    assert all(a <= b for a, b in zip(lv_n, lv_base, strict=True))
    assert sum(lv_n) < sum(lv_base)
