"""The fusion campaign's vehicles: true camera mounts and their calibrations."""

from __future__ import annotations

import numpy as np

from calibration.file import default_calibration, load_calibration
from forksight.sim.rig import Rig
from forksight.uncertainty import nees_consistent
from services.fusion.qualify import (
    DEPLOYED_CALIBRATION,
    MOUNT_SIGMA,
    CampaignConfig,
    believed_calibration,
    campaign_calibration,
    true_camera_mount,
)


def test_campaign_uses_the_pipelines_full_covariance_by_default() -> None:
    dep = load_calibration(DEPLOYED_CALIBRATION)
    cal = campaign_calibration()
    assert np.array_equal(cal.laser_T_camera_cov, dep.laser_T_camera_cov)
    off = cal.laser_T_camera_cov - np.diag(np.diag(cal.laser_T_camera_cov))
    assert np.abs(off).max() > 0  # correlated, unlike the stand-in
    assert np.array_equal(cal.intrinsics.K_std, dep.intrinsics.K_std)
    # the mounting itself stays the simulated rig's drawing
    assert np.array_equal(cal.laser_T_camera, default_calibration().laser_T_camera)
    stand_in = campaign_calibration(None)
    assert np.array_equal(stand_in.laser_T_camera_cov, default_calibration().laser_T_camera_cov)


def test_a_vehicles_calibration_error_follows_the_stated_covariance() -> None:
    cal = campaign_calibration()
    truth = Rig().camera_xyzrpy + np.array([0.003, -0.002, 0.001, 0.002, -0.001, 0.003])
    true_lc = Rig(camera_xyzrpy=truth).laser_T_camera.as_xyzrpy()
    err = np.array([believed_calibration(cal, truth, np.random.default_rng(s)).laser_T_camera
                    - true_lc for s in range(400)])
    ok, mean, band = nees_consistent(err, np.broadcast_to(cal.laser_T_camera_cov, (400, 6, 6)))
    assert ok, (mean, band)
    # ... with its correlations, not only its variances: the strongest stated correlation
    C = cal.laser_T_camera_cov
    r = C / np.sqrt(np.outer(np.diag(C), np.diag(C)))
    i, j = np.unravel_index(np.argmax(np.abs(r - np.eye(6))), r.shape)
    assert abs(np.corrcoef(err[:, i], err[:, j])[0, 1] - r[i, j]) < 0.15, (i, j, r[i, j])


def test_true_mounts_do_not_depend_on_the_believed_covariance() -> None:
    # cached renders are keyed by (seed, scene, scans) only: the truth must not move when the
    # campaign's calibration covariance does
    cc = CampaignConfig(seed=5)
    a = np.array([true_camera_mount(i, cc) for i in range(50)])
    z = (a - Rig().camera_xyzrpy) / MOUNT_SIGMA
    assert abs(z.std() - 1.0) < 0.15 and abs(z.mean()) < 0.15
    assert np.array_equal(a[7], true_camera_mount(7, cc))
