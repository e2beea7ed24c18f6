"""Where the sensors sit on the simulated AGV, and the default camera.

The vehicle frame has its origin at the fork root on the floor, forks along +x. The laser
scans at block height (between the bottom boards and the cross boards of an EPAL) and the
camera looks ahead, pitched down so pallets on the floor at 1–6 m are in view.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from forksight.formats import CameraIntrinsics
from forksight.geometry import BODY_R_OPTICAL, Pose2, Pose3, rpy_to_matrix


def default_intrinsics() -> CameraIntrinsics:
    """1024×768 camera with the thesis's focal length (~1365 px, Table 4.3) and distortion."""
    K = np.array([[1364.86, 0.0, 511.5], [0.0, 1359.88, 383.5], [0.0, 0.0, 1.0]])
    D = np.array([-0.10569, 0.079738, -0.00223, 6.26e-05, 0.0])
    return CameraIntrinsics(
        width=1024,
        height=768,
        K=K,
        D=D,
        K_std=np.array([[1.5, 0.0, 1.2], [0.0, 1.5, 1.2], [0.0, 0.0, 0.0]]),
        D_std=np.array([0.004, 0.01, 0.0004, 0.0004, 0.0]),
    )


@dataclass
class Rig:
    """Sensor mounting: vehicle_T_laser (scan plane at z = laser height) and
    vehicle_T_camera (camera body frame; the optical frame follows BODY_R_OPTICAL)."""

    vehicle_T_laser: Pose3 = field(
        default_factory=lambda: Pose3.from_xyzrpy([0.05, 0.0, 0.060, 0.0, 0.0, 0.0])
    )
    camera_xyzrpy: np.ndarray = field(
        default_factory=lambda: np.array([-0.10, 0.0, 0.50, 0.0, np.deg2rad(10.0), 0.0])
    )
    intrinsics: CameraIntrinsics = field(default_factory=default_intrinsics)

    @property
    def vehicle_T_camera_body(self) -> Pose3:
        return Pose3.from_xyzrpy(self.camera_xyzrpy)

    @property
    def vehicle_T_camera(self) -> Pose3:
        """Optical frame (z forward, x right, y down) in the vehicle frame."""
        body = self.vehicle_T_camera_body
        return Pose3(body.R @ BODY_R_OPTICAL, body.t.copy())

    @property
    def laser_T_camera(self) -> Pose3:
        return self.vehicle_T_laser.inverse().compose(self.vehicle_T_camera)

    def world_T_laser(self, vehicle: Pose2) -> Pose3:
        return Pose3.from_pose2(vehicle).compose(self.vehicle_T_laser)

    def world_T_camera(self, vehicle: Pose2) -> Pose3:
        return Pose3.from_pose2(vehicle).compose(self.vehicle_T_camera)


def pitch_down(deg: float) -> np.ndarray:
    return rpy_to_matrix(0.0, np.deg2rad(deg), 0.0)
