"""Censi's covariance of the polygon closure is honest (Monte-Carlo with known joint noise)."""

import numpy as np

from calibration.vehicle_laser import solve_closure
from forksight.geometry import Pose2
from forksight.uncertainty import nees_consistent


def _truth():
    V = [Pose2(0, 0, 0)]
    steps = [
        (0.8, 0.2, 0.9),
        (0.5, -0.4, -1.4),
        (0.9, 0.1, 1.7),
        (0.3, 0.5, -2.2),
        (0.7, -0.2, 1.0),
    ]
    for s in steps:
        V.append(V[-1].compose(Pose2(*s)))
    return V


def test_closure_covariance_is_honest_with_correlated_vehicle_noise():
    rng = np.random.default_rng(5)
    X = Pose2(0.12, -0.04, 0.05)
    V = _truth()
    L = [X.inverse().compose(v).compose(X) for v in V]
    n = len(V)
    # drift-like vehicle noise: random walk (correlated stops); laser noise independent
    steps = np.kron(np.tril(np.ones((n, n))), np.eye(3))
    step_cov = np.kron(np.eye(n), np.diag([0.004, 0.004, 0.004]) ** 2)
    step_cov[:3, :3] = 0.0
    CV = steps @ step_cov @ steps.T
    CL = np.kron(np.eye(n), np.diag([0.001, 0.001, 0.0005]) ** 2)
    CL[:3, :3] = 0.0
    errs, covs = [], []
    Va = np.array([v.as_array() for v in V])
    La = np.array([l.as_array() for l in L])
    for _ in range(80):
        Vn = Va + rng.multivariate_normal(np.zeros(3 * n), CV).reshape(n, 3)
        Ln = La + rng.multivariate_normal(np.zeros(3 * n), CL).reshape(n, 3)
        x, cov, _, _ = solve_closure(Vn, CV, Ln, CL)
        e = x - X.as_array()
        errs.append(e)
        covs.append(cov)
    ok, m, band = nees_consistent(np.array(errs), np.array(covs))
    assert ok, (m, band)
    assert np.mean(np.abs(np.array(errs)), axis=0)[0] < 0.02
