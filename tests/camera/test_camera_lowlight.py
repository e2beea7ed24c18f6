"""Low-light denoising of the camera identifier: applied only to frames darker than the
configured mean grey level, exactly as a Gaussian pre-blur, and enabled by camera.yaml."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from services.camera.cli import load_camera_config
from services.camera.evaluate import _iou
from services.camera.identifier import CameraIdentifier, DetectorConfig

CAMERA_YAML = Path(__file__).resolve().parents[2] / "services" / "camera" / "camera.yaml"


@pytest.fixture(scope="module")
def scene_image() -> tuple[np.ndarray, object]:
    from forksight.geometry import Pose2
    from forksight.sim.camera import ImageConditions, render_image
    from forksight.sim.rig import Rig
    from forksight.sim.scene import PalletInstance, Scene

    scene = Scene(seed=3)
    rig = Rig()
    laser = rig.world_T_laser(Pose2())
    scene.add_pallet(PalletInstance("p1", Pose2(laser.t[0] + 2.4, -0.05, np.radians(-4.0))))
    res = render_image(scene, rig.world_T_camera(Pose2()), rig.intrinsics,
                       np.random.default_rng(7), ImageConditions(low_light=True, noise_sigma=3.0))
    return res.image, res.pallets[0]


def _summary(idents: list) -> list[tuple]:
    return [(round(d.score, 5), d.accepted, tuple(round(v, 3) for v in d.peak)) for d in idents]


def test_dark_frame_is_blurred_bright_frame_is_not(scene_image):
    img, _ = scene_image
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
    assert gray.mean() < 36.0
    off = CameraIdentifier.load(None, DetectorConfig(low_light_mean=None))
    on = CameraIdentifier.load(None, DetectorConfig(low_light_mean=36.0, low_light_blur=2.0))
    pre = cv2.GaussianBlur(gray, (0, 0), 2.0)
    assert _summary(on.identify(gray)) == _summary(off.identify(pre))
    bright = np.clip(gray * 4.0, 0, 255)
    assert bright.mean() >= 36.0
    assert _summary(on.identify(bright)) == _summary(off.identify(bright))


def test_camera_yaml_enables_it_and_finds_the_pallet_in_low_light(scene_image):
    img, truth = scene_image
    _, cfg = load_camera_config(CAMERA_YAML)
    assert cfg.low_light_mean is not None and cfg.low_light_blur > 0
    acc = [d for d in CameraIdentifier.load(None, cfg).identify(img) if d.accepted]
    assert len(acc) == 1
    assert _iou(acc[0].bbox, truth.bbox) > 0.5
    c = truth.face_center_px
    assert np.hypot(acc[0].peak[0] - c[0], acc[0].peak[1] - c[1]) < 12
