"""Projection eq. 5.1–5.8: OpenCV agreement, analytic 2×19 Jacobian, covariance honesty."""

import cv2
import numpy as np
import pytest

from calibration.file import default_calibration
from forksight.uncertainty import nees_consistent, numerical_jacobian
from services.fusion.projection import (
    N_PARAMS,
    PARAM_NAMES,
    beam_height_sigma,
    input_covariance,
    intrinsic_cov,
    intrinsic_vector,
    laser_to_camera,
    project_identifications,
    project_params,
    projection_jacobian,
)


def _points(rng, n):
    x = rng.uniform(1.0, 6.0, n)
    y = rng.uniform(-0.5, 0.5, n) * x
    return np.column_stack([x, y, rng.uniform(-0.05, 0.05, n)])


def test_param_list_follows_thesis():
    assert N_PARAMS == len(PARAM_NAMES) == 19
    assert PARAM_NAMES[6:16] == ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4", "k5", "alpha")


def test_projection_matches_cv2_projectPoints():
    cal = default_calibration()
    rng = np.random.default_rng(1)
    pts = _points(rng, 200)
    D = np.array([-0.2, 0.15, 0.003, -0.002, -0.05])  # all five distortion terms active
    cal.intrinsics.D = D
    uv, depth, _ = projection_jacobian(cal.laser_T_camera, intrinsic_vector(cal.intrinsics), pts)
    e = np.asarray(cal.laser_T_camera)
    from forksight.geometry import rpy_to_matrix

    R = rpy_to_matrix(*e[3:])  # laser_T_camera → camera_T_laser for OpenCV
    rvec, _ = cv2.Rodrigues(R.T)
    tvec = -R.T @ e[:3]
    ref, _ = cv2.projectPoints(pts, rvec, tvec, cal.intrinsics.K, D)
    assert np.all(depth > 0)
    assert np.max(np.abs(ref.reshape(-1, 2) - uv)) < 1e-6
    assert np.allclose(laser_to_camera(e, pts), pts @ R - e[:3] @ R)


@pytest.mark.parametrize("alpha", [0.0, 0.003])
def test_jacobian_2x19_matches_numerical(alpha):
    cal = default_calibration()
    cal.intrinsics.D = np.array([-0.2, 0.15, 0.003, -0.002, -0.05])
    q = intrinsic_vector(cal.intrinsics)
    q[9] = alpha
    rng = np.random.default_rng(2)
    pts = _points(rng, 6)
    e = cal.laser_T_camera + rng.normal(0, 0.02, 6)
    _, _, J = projection_jacobian(e, q, pts)
    assert J.shape == (6, 2, 19)
    for i in range(len(pts)):
        th = np.concatenate([e, q, pts[i]])
        Jn = numerical_jacobian(project_params, th, eps=1e-6 * np.maximum(1.0, np.abs(th)))
        scale = np.maximum(1.0, np.abs(Jn))
        assert np.max(np.abs(J[i] - Jn) / scale) < 1e-5, PARAM_NAMES


def test_beam_cone_height_sigma():
    assert beam_height_sigma(4.0, 0.2) == pytest.approx(4.0 * np.tan(np.deg2rad(0.1)))


@pytest.mark.parametrize("dist", [1.5, 3.0, 5.0])
def test_projected_covariance_is_honest(dist):
    """NEES of the projected point under Monte-Carlo perturbation of all 19 inputs."""
    cal = default_calibration()
    rng = np.random.default_rng(int(dist * 10))
    xy = np.array([[dist, 0.2 * dist]])
    C_xy = np.array([[0.01**2, 0.3e-4], [0.3e-4, 0.015**2]])
    proj = project_identifications(xy, C_xy, cal.laser_T_camera, cal.laser_T_camera_cov,
                                   cal.intrinsics, divergence_deg=0.2)
    th0 = np.concatenate([cal.laser_T_camera, intrinsic_vector(cal.intrinsics), xy[0], [0.0]])
    C = input_covariance(cal.laser_T_camera_cov, intrinsic_cov(cal.intrinsics), C_xy,
                         beam_height_sigma(np.hypot(*xy[0]), 0.2))[0]
    assert np.allclose(C, proj.input_cov[0])
    n = 400
    samples = rng.multivariate_normal(th0, C, size=n)
    err = np.array([project_params(s) for s in samples]) - proj.uv[0]
    ok, m, band = nees_consistent(err, np.broadcast_to(proj.cov[0], (n, 2, 2)))
    assert ok, (m, band)


def test_wrong_covariance_fails_nees():
    """The honesty test can fail: halving C* must push the NEES out of its band."""
    cal = default_calibration()
    rng = np.random.default_rng(5)
    xy = np.array([[3.0, 0.5]])
    C_xy = np.diag([0.01**2, 0.015**2])
    proj = project_identifications(xy, C_xy, cal.laser_T_camera, cal.laser_T_camera_cov,
                                   cal.intrinsics, divergence_deg=0.2)
    th0 = np.concatenate([cal.laser_T_camera, intrinsic_vector(cal.intrinsics), xy[0], [0.0]])
    s = rng.multivariate_normal(th0, proj.input_cov[0], size=400)
    err = np.array([project_params(v) for v in s]) - proj.uv[0]
    ok, _, _ = nees_consistent(err, np.broadcast_to(0.5 * proj.cov[0], (400, 2, 2)))
    assert not ok


def test_face_centre_reference_matches_the_renderer_truth():
    """The camera module corrects its peak to the face centre (half the profile height above
    the floor); fuse() projects the laser point at that height, which must land on the
    renderer's face_center_px — and the scan-plane point must not (it is ~1.2 cm lower)."""
    from calibration.file import default_calibration
    from forksight.geometry import Pose2
    from forksight.sim.camera import pallet_truth
    from forksight.sim.rig import Rig
    from forksight.sim.scene import PalletInstance
    from services.fusion.fuse import FusionConfig, reference_height
    from services.fusion.synthetic import true_pixel

    cal = default_calibration()
    rig = Rig()
    vehicle = Pose2(0.0, 0.0, 0.0)
    wtl = rig.world_T_laser(vehicle).to_pose2()
    for x, y, th in ((2.0, 0.2, 0.1), (3.5, -0.4, -0.2), (5.0, 0.1, 0.0)):
        p = PalletInstance("p", wtl.compose(Pose2(x, y, th)))
        t = pallet_truth(p, rig.world_T_camera(vehicle), rig.intrinsics,
                         scan_height=float(rig.world_T_laser(vehicle).t[2]))
        z = reference_height(cal, FusionConfig())
        got = true_pixel(cal, [[x, y]], z)[0][0]
        assert np.hypot(*(got - np.array(t.face_center_px))) < 0.05
        scan = true_pixel(cal, [[x, y]], 0.0)[0][0]
        assert np.hypot(*(scan - np.array(t.scanplane_center_px))) < 0.05
        assert abs(scan[1] - got[1]) > 1360 * 0.010 / x  # > 1 cm apart at the pallet
