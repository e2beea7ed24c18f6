"""Every analytic Jacobian of the calibration against forksight.uncertainty.numerical_jacobian."""

import numpy as np

from calibration.laser_camera import plane_residuals, plane_residuals_jacobian
from calibration.scanmatch import p2l_jacobian, p2l_residuals, relative
from calibration.vehicle_laser import closure_jacobians, closure_residual
from forksight.uncertainty import numerical_jacobian

RNG = np.random.default_rng(7)


def test_plane_residual_jacobian():
    x = np.array([-0.15, 0.02, 0.44, -1.7, 0.05, -1.55])
    pts = np.column_stack([RNG.uniform(1, 3, 20), RNG.uniform(-1, 1, 20), np.zeros(20)])
    n = RNG.normal(size=(20, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d = RNG.uniform(1, 3, 20)
    num = numerical_jacobian(lambda p: plane_residuals(p, pts, n, d), x, 1e-7)
    np.testing.assert_allclose(plane_residuals_jacobian(x, pts, n), num, atol=1e-7)


def test_point_to_line_jacobian():
    x = np.array([0.3, -0.2, 0.4])
    pts = RNG.normal(size=(30, 2)) * 3
    c = RNG.normal(size=(30, 2))
    n = RNG.normal(size=(30, 2))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    num = numerical_jacobian(lambda p: p2l_residuals(p, pts, c, n), x, 1e-7)
    np.testing.assert_allclose(p2l_jacobian(x, pts, n), num, atol=1e-7)


def test_relative_pose_jacobians():
    a, b = np.array([1.0, -0.5, 2.8]), np.array([-0.3, 2.0, -2.9])
    _, ja, jb = relative(a, b)
    np.testing.assert_allclose(
        ja, numerical_jacobian(lambda p: relative(p, b)[0], a, 1e-7, angle_outputs=[2]), atol=1e-7
    )
    np.testing.assert_allclose(
        jb, numerical_jacobian(lambda p: relative(a, p)[0], b, 1e-7, angle_outputs=[2]), atol=1e-7
    )


def test_closure_jacobians():
    x, v, l = np.array([0.07, 0.01, 0.03]), np.array([1.2, 0.4, 1.1]), np.array([1.1, 0.5, 1.1])
    jx, jv, jl = closure_jacobians(x, v, l)
    kw = {"eps": 1e-7, "angle_outputs": [2]}
    np.testing.assert_allclose(
        jx, numerical_jacobian(lambda p: closure_residual(p, v, l), x, **kw), atol=1e-7
    )
    np.testing.assert_allclose(
        jv, numerical_jacobian(lambda p: closure_residual(x, p, l), v, **kw), atol=1e-7
    )
    np.testing.assert_allclose(
        jl, numerical_jacobian(lambda p: closure_residual(x, v, p), l, **kw), atol=1e-7
    )
