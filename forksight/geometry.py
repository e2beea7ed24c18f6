"""Rigid-body geometry shared by every module: SE(2)/SE(3) poses with analytic Jacobians.

Conventions (docs/ARCHITECTURE): right-handed, x forward, y left, z up, angles in radians
wrapped to (-pi, pi]. A pose ``a_T_b`` maps coordinates in frame ``b`` into frame ``a``.
3D orientation is roll-pitch-yaw with R = Rz(yaw) @ Ry(pitch) @ Rx(roll).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def wrap_angle(a: ArrayLike) -> Array | float:
    """Wrap angles to (-pi, pi]; -pi maps to +pi so the interval is half-open on the left."""
    w = np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2.0 * np.pi)
    return float(w) if np.ndim(w) == 0 else w


def rot2(theta: float) -> Array:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


# --------------------------------------------------------------------------- SE(2)


@dataclass(frozen=True)
class Pose2:
    """Planar pose [x, y, theta]; ``parent_T_child`` when used as a transform."""

    x: float = 0.0
    y: float = 0.0
    theta: float = 0.0

    @staticmethod
    def from_array(v: ArrayLike) -> Pose2:
        a = np.asarray(v, dtype=float).reshape(3)
        return Pose2(float(a[0]), float(a[1]), float(wrap_angle(a[2])))

    @staticmethod
    def from_matrix(m: ArrayLike) -> Pose2:
        m = np.asarray(m, dtype=float)
        return Pose2(float(m[0, 2]), float(m[1, 2]), float(np.arctan2(m[1, 0], m[0, 0])))

    def as_array(self) -> Array:
        return np.array([self.x, self.y, self.theta])

    def as_matrix(self) -> Array:
        m = np.eye(3)
        m[:2, :2] = rot2(self.theta)
        m[:2, 2] = (self.x, self.y)
        return m

    def compose(self, other: Pose2) -> Pose2:
        """self ⊕ other: a_T_b ⊕ b_T_c = a_T_c."""
        c, s = np.cos(self.theta), np.sin(self.theta)
        return Pose2(
            self.x + c * other.x - s * other.y,
            self.y + s * other.x + c * other.y,
            float(wrap_angle(self.theta + other.theta)),
        )

    def inverse(self) -> Pose2:
        c, s = np.cos(self.theta), np.sin(self.theta)
        return Pose2(
            -c * self.x - s * self.y, s * self.x - c * self.y, float(wrap_angle(-self.theta))
        )

    def transform_points(self, pts: ArrayLike) -> Array:
        """Map (N, 2) points from the child frame to the parent frame."""
        p = np.asarray(pts, dtype=float).reshape(-1, 2)
        return p @ rot2(self.theta).T + np.array([self.x, self.y])

    def between(self, other: Pose2) -> Pose2:
        """Relative pose self⁻¹ ⊕ other."""
        return self.inverse().compose(other)


def compose2_jacobians(a: Pose2, b: Pose2) -> tuple[Array, Array]:
    """Jacobians of c = a ⊕ b with respect to a and to b (3×3 each)."""
    c, s = np.cos(a.theta), np.sin(a.theta)
    ja = np.array(
        [
            [1.0, 0.0, -s * b.x - c * b.y],
            [0.0, 1.0, c * b.x - s * b.y],
            [0.0, 0.0, 1.0],
        ]
    )
    jb = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return ja, jb


def inverse2_jacobian(a: Pose2) -> Array:
    """Jacobian of a⁻¹ with respect to a."""
    c, s = np.cos(a.theta), np.sin(a.theta)
    return np.array(
        [
            [-c, -s, s * a.x - c * a.y],
            [s, -c, c * a.x + s * a.y],
            [0.0, 0.0, -1.0],
        ]
    )


def transform_point2_jacobians(a: Pose2, p: ArrayLike) -> tuple[Array, Array]:
    """Jacobians of q = a·p with respect to the pose a (2×3) and the point p (2×2)."""
    px, py = np.asarray(p, dtype=float).reshape(2)
    c, s = np.cos(a.theta), np.sin(a.theta)
    jp = np.array([[c, -s], [s, c]])
    ja = np.array([[1.0, 0.0, -s * px - c * py], [0.0, 1.0, c * px - s * py]])
    return ja, jp


# --------------------------------------------------------------------------- SE(3)


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> Array:
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def matrix_to_rpy(r: ArrayLike) -> Array:
    r = np.asarray(r, dtype=float)
    pitch = np.arctan2(-r[2, 0], np.hypot(r[0, 0], r[1, 0]))
    roll = np.arctan2(r[2, 1], r[2, 2])
    yaw = np.arctan2(r[1, 0], r[0, 0])
    return np.array([roll, pitch, yaw])


def rpy_to_matrix_jacobian(roll: float, pitch: float, yaw: float) -> Array:
    """dR/d[roll, pitch, yaw] as a (3, 3, 3) array, last axis = parameter."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    d_roll = np.array(
        [
            [0.0, cy * sp * cr + sy * sr, -cy * sp * sr + sy * cr],
            [0.0, sy * sp * cr - cy * sr, -sy * sp * sr - cy * cr],
            [0.0, cp * cr, -cp * sr],
        ]
    )
    d_pitch = np.array(
        [
            [-cy * sp, cy * cp * sr, cy * cp * cr],
            [-sy * sp, sy * cp * sr, sy * cp * cr],
            [-cp, -sp * sr, -sp * cr],
        ]
    )
    d_yaw = np.array(
        [
            [-sy * cp, -sy * sp * sr - cy * cr, -sy * sp * cr + cy * sr],
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [0.0, 0.0, 0.0],
        ]
    )
    return np.stack([d_roll, d_pitch, d_yaw], axis=-1)


@dataclass(frozen=True)
class Pose3:
    """Spatial pose: rotation matrix ``R`` and translation ``t`` (parent_T_child)."""

    R: Array
    t: Array

    @staticmethod
    def identity() -> Pose3:
        return Pose3(np.eye(3), np.zeros(3))

    @staticmethod
    def from_xyzrpy(v: ArrayLike) -> Pose3:
        a = np.asarray(v, dtype=float).reshape(6)
        return Pose3(rpy_to_matrix(*a[3:]), a[:3].copy())

    @staticmethod
    def from_matrix(m: ArrayLike) -> Pose3:
        m = np.asarray(m, dtype=float)
        return Pose3(m[:3, :3].copy(), m[:3, 3].copy())

    @staticmethod
    def from_pose2(p: Pose2, z: float = 0.0) -> Pose3:
        return Pose3(rpy_to_matrix(0.0, 0.0, p.theta), np.array([p.x, p.y, z]))

    def as_xyzrpy(self) -> Array:
        return np.concatenate([self.t, matrix_to_rpy(self.R)])

    def as_matrix(self) -> Array:
        m = np.eye(4)
        m[:3, :3] = self.R
        m[:3, 3] = self.t
        return m

    def compose(self, other: Pose3) -> Pose3:
        return Pose3(self.R @ other.R, self.R @ other.t + self.t)

    def inverse(self) -> Pose3:
        return Pose3(self.R.T, -self.R.T @ self.t)

    def transform_points(self, pts: ArrayLike) -> Array:
        """Map (N, 3) points from the child frame to the parent frame."""
        p = np.asarray(pts, dtype=float).reshape(-1, 3)
        return p @ self.R.T + self.t

    def to_pose2(self) -> Pose2:
        """Project onto the floor plane (x, y, yaw)."""
        return Pose2(
            float(self.t[0]), float(self.t[1]), float(np.arctan2(self.R[1, 0], self.R[0, 0]))
        )


@dataclass(frozen=True)
class FramedPose2:
    """A planar transform that knows its frames, so compositions can be checked."""

    parent: str
    child: str
    pose: Pose2

    def compose(self, other: FramedPose2) -> FramedPose2:
        if other.parent != self.child:
            raise ValueError(
                f"cannot compose {self.parent}_T_{self.child} with {other.parent}_T_{other.child}"
            )
        return FramedPose2(self.parent, other.child, self.pose.compose(other.pose))

    def inverse(self) -> FramedPose2:
        return FramedPose2(self.child, self.parent, self.pose.inverse())


@dataclass(frozen=True)
class FramedPose3:
    parent: str
    child: str
    pose: Pose3

    def compose(self, other: FramedPose3) -> FramedPose3:
        if other.parent != self.child:
            raise ValueError(
                f"cannot compose {self.parent}_T_{self.child} with {other.parent}_T_{other.child}"
            )
        return FramedPose3(self.parent, other.child, self.pose.compose(other.pose))

    def inverse(self) -> FramedPose3:
        return FramedPose3(self.child, self.parent, self.pose.inverse())


# OpenCV optical frame (z forward, x right, y down) relative to a body frame (x fwd, y left,
# z up): camera_R_body rows are the optical axes expressed in body coordinates.
BODY_R_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
