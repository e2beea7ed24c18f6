"""SE(2)/SE(3) properties (hypothesis) and every analytic Jacobian of geometry.py."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from forksight.geometry import (
    BODY_R_OPTICAL,
    FramedPose2,
    FramedPose3,
    Pose2,
    Pose3,
    compose2_jacobians,
    inverse2_jacobian,
    matrix_to_rpy,
    rpy_to_matrix,
    rpy_to_matrix_jacobian,
    transform_point2_jacobians,
    wrap_angle,
)
from forksight.uncertainty import numerical_jacobian

coord = st.floats(-50.0, 50.0, allow_nan=False)
angle = st.floats(-10.0, 10.0, allow_nan=False)
pose2 = st.builds(lambda x, y, t: Pose2.from_array([x, y, t]), coord, coord, angle)
pose3 = st.builds(
    lambda x, y, z, r, p, w: Pose3.from_xyzrpy([x, y, z, r, p, w]),
    coord,
    coord,
    coord,
    angle,
    st.floats(-1.5, 1.5),
    angle,
)
FAST = settings(max_examples=60, deadline=None)


def close2(a: Pose2, b: Pose2, tol: float = 1e-8) -> bool:
    return (
        abs(a.x - b.x) < tol and abs(a.y - b.y) < tol and abs(wrap_angle(a.theta - b.theta)) < tol
    )


@FAST
@given(st.floats(-1e4, 1e4, allow_nan=False))
def test_wrap_angle_range_and_equivalence(a):
    w = wrap_angle(a)
    assert -np.pi < w <= np.pi
    assert abs(np.sin(w) - np.sin(a)) < 1e-6 and abs(np.cos(w) - np.cos(a)) < 1e-6


def test_wrap_angle_edges_and_vectors():
    assert wrap_angle(-np.pi) == pytest.approx(np.pi)
    assert wrap_angle(np.pi) == pytest.approx(np.pi)
    assert wrap_angle(3 * np.pi) == pytest.approx(np.pi)
    v = wrap_angle(np.array([0.0, 2 * np.pi + 0.1, -np.pi - 0.1]))
    np.testing.assert_allclose(v, [0.0, 0.1, np.pi - 0.1], atol=1e-12)


@FAST
@given(pose2, pose2)
def test_pose2_inverse_round_trip(a, b):
    ident = Pose2()
    assert close2(a.compose(a.inverse()), ident)
    assert close2(a.inverse().compose(a), ident)
    assert close2(a.compose(a.between(b)), b, 1e-7)
    assert -np.pi < a.compose(b).theta <= np.pi


@FAST
@given(pose2, pose2, pose2)
def test_pose2_associative_and_matches_matrices(a, b, c):
    assert close2(a.compose(b).compose(c), a.compose(b.compose(c)), 1e-7)
    m = a.as_matrix() @ b.as_matrix()
    np.testing.assert_allclose(a.compose(b).as_matrix(), m, atol=1e-8)
    assert close2(Pose2.from_matrix(m), a.compose(b), 1e-8)


@FAST
@given(pose2, st.lists(st.tuples(coord, coord), min_size=1, max_size=5))
def test_pose2_transform_points_matches_matrix(a, pts):
    p = np.asarray(pts)
    h = np.c_[p, np.ones(len(p))] @ a.as_matrix().T
    np.testing.assert_allclose(a.transform_points(p), h[:, :2], atol=1e-9)
    np.testing.assert_allclose(a.inverse().transform_points(a.transform_points(p)), p, atol=1e-8)


@FAST
@given(pose3, pose3, pose3)
def test_pose3_round_trips_and_associativity(a, b, c):
    np.testing.assert_allclose(a.compose(a.inverse()).as_matrix(), np.eye(4), atol=1e-9)
    lhs = a.compose(b).compose(c).as_matrix()
    rhs = a.compose(b.compose(c)).as_matrix()
    np.testing.assert_allclose(lhs, rhs, atol=1e-7)
    np.testing.assert_allclose(a.compose(b).as_matrix(), a.as_matrix() @ b.as_matrix(), atol=1e-8)
    back = Pose3.from_xyzrpy(a.as_xyzrpy())
    np.testing.assert_allclose(back.as_matrix(), a.as_matrix(), atol=1e-9)


@FAST
@given(pose3, st.lists(st.tuples(coord, coord, coord), min_size=1, max_size=4))
def test_pose3_transform_points(a, pts):
    p = np.asarray(pts)
    h = np.c_[p, np.ones(len(p))] @ a.as_matrix().T
    np.testing.assert_allclose(a.transform_points(p), h[:, :3], atol=1e-8)
    np.testing.assert_allclose(a.inverse().transform_points(a.transform_points(p)), p, atol=1e-7)


@FAST
@given(st.floats(-3.0, 3.0), st.floats(-1.5, 1.5), st.floats(-3.0, 3.0))
def test_rpy_matrix_is_rotation_and_round_trips(r, p, y):
    R = rpy_to_matrix(r, p, y)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(rpy_to_matrix(*matrix_to_rpy(R)), R, atol=1e-9)
    # R = Rz(yaw) Ry(pitch) Rx(roll)
    Rz = rpy_to_matrix(0, 0, y)
    Ry = rpy_to_matrix(0, p, 0)
    Rx = rpy_to_matrix(r, 0, 0)
    np.testing.assert_allclose(R, Rz @ Ry @ Rx, atol=1e-12)


@FAST
@given(pose2)
def test_pose2_to_pose3_and_back(a):
    assert close2(Pose3.from_pose2(a).to_pose2(), a, 1e-9)


def test_body_r_optical_axes():
    # optical z (forward) = body x, optical x (right) = body −y, optical y (down) = body −z
    np.testing.assert_allclose(BODY_R_OPTICAL @ [0, 0, 1], [1, 0, 0])
    np.testing.assert_allclose(BODY_R_OPTICAL @ [1, 0, 0], [0, -1, 0])
    np.testing.assert_allclose(BODY_R_OPTICAL @ [0, 1, 0], [0, 0, -1])
    assert np.linalg.det(BODY_R_OPTICAL) == pytest.approx(1.0)


def test_framed_poses_check_frames():
    a = FramedPose2("world", "vehicle", Pose2(1, 2, 0.3))
    b = FramedPose2("vehicle", "laser", Pose2(0.5, 0, 0))
    c = a.compose(b)
    assert (c.parent, c.child) == ("world", "laser")
    assert a.inverse().parent == "vehicle"
    with pytest.raises(ValueError):
        b.compose(a)
    p = FramedPose3("world", "camera", Pose3.identity())
    with pytest.raises(ValueError):
        p.compose(p)


# ------------------------------------------------------------------ Jacobians


def _p(v) -> Pose2:
    return Pose2(float(v[0]), float(v[1]), float(v[2]))


@FAST
@given(pose2, pose2)
def test_compose2_jacobians(a, b):
    ja, jb = compose2_jacobians(a, b)
    na = numerical_jacobian(lambda v: _p(v).compose(b).as_array(), a.as_array(), 1e-6, [2])
    nb = numerical_jacobian(lambda v: a.compose(_p(v)).as_array(), b.as_array(), 1e-6, [2])
    np.testing.assert_allclose(ja, na, atol=1e-5 * (1 + np.abs(na).max()))
    np.testing.assert_allclose(jb, nb, atol=1e-6)


@FAST
@given(pose2)
def test_inverse2_jacobian(a):
    j = inverse2_jacobian(a)
    n = numerical_jacobian(lambda v: _p(v).inverse().as_array(), a.as_array(), 1e-6, [2])
    np.testing.assert_allclose(j, n, atol=1e-5 * (1 + np.abs(n).max()))


@FAST
@given(pose2, st.tuples(coord, coord))
def test_transform_point2_jacobians(a, p):
    ja, jp = transform_point2_jacobians(a, p)
    na = numerical_jacobian(lambda v: _p(v).transform_points(p)[0], a.as_array(), 1e-6)
    npnt = numerical_jacobian(lambda q: a.transform_points(q)[0], np.asarray(p), 1e-6)
    np.testing.assert_allclose(ja, na, atol=1e-5 * (1 + np.abs(na).max()))
    np.testing.assert_allclose(jp, npnt, atol=1e-6)


@FAST
@given(st.floats(-3.0, 3.0), st.floats(-1.5, 1.5), st.floats(-3.0, 3.0))
def test_rpy_to_matrix_jacobian(r, p, y):
    j = rpy_to_matrix_jacobian(r, p, y)
    n = numerical_jacobian(lambda v: rpy_to_matrix(*v).ravel(), [r, p, y], 1e-6)
    np.testing.assert_allclose(j.reshape(9, 3), n, atol=1e-7)
