"""Odometry model: Jacobians of eq. 4.1 and the covariance of eq. 4.4 against Monte-Carlo."""

import numpy as np

from forksight.geometry import Pose2, wrap_angle
from forksight.sim.odometry import OdometryModel, simulate_drive
from forksight.uncertainty import nees_consistent, numerical_jacobian

MODEL = OdometryModel(rate_hz=10.0, sigma_R=0.0001, sigma_b=0.001)
PATH = [Pose2(0, 0, 0), Pose2(1.0, 0.0, 0.0), Pose2(1.0, 0.8, 1.8), Pose2(0.2, 0.6, -2.5)]


def test_increment_jacobians_match_numerical():
    nr, nl, delta = 900.0, 650.0, 0.7
    w0 = MODEL.params
    jx, jw = MODEL.increment_jacobians(nr, nl, delta)
    num_w = numerical_jacobian(lambda w: MODEL.increment(nr, nl, delta, w), w0, 1e-7)
    num_d = numerical_jacobian(lambda d: MODEL.increment(nr, nl, d[0]), [delta], 1e-7)
    np.testing.assert_allclose(jw, num_w, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(jx[:, 2], num_d[:, 0], rtol=1e-6, atol=1e-12)


def test_drive_reaches_the_planned_stops_and_odometry_replays_ticks():
    d = simulate_drive(PATH, np.random.default_rng(1), MODEL)
    stops = d.true_poses[d.stop_index]
    for p, s in zip(PATH, stops, strict=True):
        assert np.hypot(p.x - s[0], p.y - s[1]) < 0.05
    poses, covs = MODEL.integrate(d.ticks[:, 0], d.ticks[:, 1], start=PATH[0])
    np.testing.assert_allclose(poses, d.odom_poses)
    assert np.all(np.linalg.eigvalsh(covs[-1]) > 0)


def test_eq_4_4_covariance_matches_monte_carlo():
    """Odometry error at each stop (nominal parameters vs the drawn real vehicle) is consistent
    with the propagated covariance, and the joint covariance carries the drift correlation."""
    errs = []
    d = None
    for s in range(100):
        d = simulate_drive(PATH, np.random.default_rng(100 + s), MODEL)
        e = d.odom_poses[d.stop_index[1:]] - d.true_poses[d.stop_index[1:]]
        e[:, 2] = wrap_angle(e[:, 2])
        errs.append(e.ravel())
    E = np.array(errs)
    _, _, joint = MODEL.integrate(
        d.ticks[:, 0], d.ticks[:, 1], start=PATH[0], keep=d.stop_index[1:]
    )
    for k in range(3):  # each stop on its own (3 dof)
        ok, m, band = nees_consistent(
            E[:, 3 * k : 3 * k + 3], joint[3 * k : 3 * k + 3, 3 * k : 3 * k + 3]
        )
        assert ok, (k, m, band)
    # drift correlates the stops: the error *difference* between stops 1 and 3 has the
    # covariance C11 + C33 − C13 − C31, and ignoring the cross terms is measurably wrong
    D = E[:, 6:9] - E[:, 0:3]
    A = np.hstack([-np.eye(3), np.zeros((3, 3)), np.eye(3)])
    ok, m, band = nees_consistent(D, A @ joint @ A.T)
    assert ok, (m, band)
    no_cross = joint[0:3, 0:3] + joint[6:9, 6:9]
    assert not nees_consistent(D, no_cross)[0]
