"""Synthetic identifications from ground truth + noise, for tests and the statistical tier of
the fusion qualification (where identifier outputs are drawn from measured statistics
instead of running the identifiers on rendered scenes)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from calibration.file import Calibration
from forksight.messages import CameraIdentification, LaserIdentification, Timestamp
from services.fusion.projection import intrinsic_vector, laser_to_camera, project_camera_points

FACE_HEIGHT_M = 0.144  # EPAL face height: sets the synthetic box height


def true_pixel(cal: Calibration, xy: ArrayLike, z: float | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """Exact projection of laser-frame points (N, 2) at height z → pixels (N, 2), depth (N,).

    z None: the face point a camera peak denotes under the default FusionConfig (the face
    centre); z = 0: the scan-plane point.
    """
    if z is None:
        from services.fusion.fuse import FusionConfig, reference_height

        z = reference_height(cal, FusionConfig())
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    pc = laser_to_camera(cal.laser_T_camera, np.column_stack([xy, np.full(len(xy), z)]))
    return project_camera_points(intrinsic_vector(cal.intrinsics), pc), pc[:, 2]


def laser_id(pose: ArrayLike, cov: ArrayLike, rng: np.random.Generator | None, t_ns: int = 0,
             agv: str = "agv0") -> LaserIdentification:
    """A laser identification whose error is drawn from its own covariance (rng None: exact)."""
    p = np.asarray(pose, dtype=float).copy()
    C = np.asarray(cov, dtype=float)
    if rng is not None:
        p = p + rng.multivariate_normal(np.zeros(3), C)
    return LaserIdentification(x=p[0], y=p[1], theta=p[2], covariance=C.tolist(), agv=agv,
                               timestamp=Timestamp.from_ns(t_ns))


def camera_id(uv_true: ArrayLike, depth: float, cal: Calibration, cov: ArrayLike,
              rng: np.random.Generator | None, t_ns: int = 0, score: float = 1.0,
              face_width: float = 0.8, corrected: bool = True, width_ratio: float = 1.0
              ) -> CameraIdentification:
    """A camera identification whose *corrected* peak (eq. 5.10) lands on uv_true + noise.

    ``corrected`` True: the peak is reported already corrected (as services.camera does);
    False: the raw peak is placed by undoing Calibration.camera_correction, for testing the
    fusion-side correction.
    """
    K = cal.intrinsics.K
    w, h = K[0, 0] * face_width / depth * width_ratio, K[1, 1] * FACE_HEIGHT_M / depth
    uv = np.asarray(uv_true, dtype=float).ravel().copy()
    C = np.asarray(cov, dtype=float)
    if rng is not None:
        uv = uv + rng.multivariate_normal(np.zeros(2), C)
    du, dv = cal.camera_correction
    raw = uv - np.array([du * w, dv * h])
    peak = uv if corrected else raw
    bbox = (float(raw[0] - 0.5 * w), float(raw[1] - 0.5 * h),
            float(raw[0] + 0.5 * w), float(raw[1] + 0.5 * h))
    return CameraIdentification(bbox=bbox, peak=(float(peak[0]), float(peak[1])),
                                covariance=C.tolist(), score=score, accepted=True,
                                timestamp=Timestamp.from_ns(t_ns))


def floor_point(cal: Calibration, uv: ArrayLike, z: float) -> np.ndarray | None:
    """Laser-frame (x, y) where the camera ray through pixel uv meets the plane at height z
    (laser frame), or None when the ray does not reach it ahead of the camera: where a
    floor-standing object seen at uv must be (used to keep distractors physically apart)."""
    import cv2

    from forksight.geometry import rpy_to_matrix

    intr = cal.intrinsics
    pt = np.asarray(uv, dtype=float).reshape(1, 1, 2)
    n = cv2.undistortPoints(pt, np.asarray(intr.K, dtype=float),
                            np.asarray(intr.D, dtype=float)).reshape(2)
    e = np.asarray(cal.laser_T_camera, dtype=float)
    d = rpy_to_matrix(*e[3:6]) @ np.array([n[0], n[1], 1.0])  # ray in the laser frame
    if abs(d[2]) < 1e-12:
        return None
    s = (z - e[2]) / d[2]
    return None if s <= 0 else (e[:3] + s * d)[:2]
