"""Check pictures: laser points reprojected on the image with their uncertainty ellipses
(thesis Fig. 4.5(d), 4.7) and the scan map assembled with the vehicle–laser calibration
(Fig. 4.19). A wrong calibration is visible at a glance in both."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from calibration.datasets import LaserCameraDataset, VehicleLaserDataset
from calibration.laser_camera import LaserCameraCalibration, project_laser_points
from calibration.vehicle_laser import VehicleLaserCalibration
from forksight.formats import CameraIntrinsics
from forksight.geometry import Pose2, Pose3
from forksight.uncertainty import ellipse_axes, polar_to_cartesian_cov


def laser_camera_check(
    ds: LaserCameraDataset,
    cal: LaserCameraCalibration,
    intr: CameraIntrinsics,
    index: int = 0,
    p: float = 0.95,
    magnify: float = 1.0,
) -> np.ndarray:
    """The pair's image with every laser point in front of the camera (cyan) and the board
    points (red) with their p-ellipses (yellow, ×``magnify``), first-order from the point
    noise and the 6×6 extrinsic covariance."""
    img = ds.images[index].copy()
    scan = ds.scans[index]
    ok = scan.valid
    r, a = scan.ranges[ok], scan.angles[ok]
    pts = np.stack([r * np.cos(a), r * np.sin(a), np.zeros_like(r)], axis=1)
    cam = Pose3.from_xyzrpy(cal.laser_T_camera).inverse().transform_points(pts)
    front = cam[:, 2] > 0.2
    C2 = polar_to_cartesian_cov(r, a, ds.laser.range_sigma, np.deg2rad(ds.laser.bearing_sigma_deg))
    uv, C = project_laser_points(cal.laser_T_camera, cal.cov, pts[front], C2[front], intr)
    name = ds.names[index]
    board_beams = next((v.beams for v in cal.views if v.name == name), np.array([], dtype=int))
    idx_valid = np.flatnonzero(ok)[front]
    on_board = np.isin(idx_valid, board_beams)
    h, w = img.shape[:2]
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    for (u, v), b in zip(uv[inside], on_board[inside], strict=True):
        cv2.circle(img, (int(round(u)), int(round(v))), 2, (0, 0, 255) if b else (255, 255, 0), -1)
    for (u, v), c in zip(uv[inside & on_board][::3], C[inside & on_board][::3], strict=True):
        major, minor, ang = ellipse_axes(c, p)
        cv2.ellipse(
            img,
            (int(round(u)), int(round(v))),
            (max(1, int(round(major * magnify))), max(1, int(round(minor * magnify)))),
            np.degrees(ang),
            0,
            360,
            (0, 255, 255),
            1,
            cv2.LINE_AA,
        )
    sig = np.sqrt(np.diag(cal.cov))
    txt = (
        f"{name}: laser points (cyan), board points (red), {int(p * 100)}% ellipses x{magnify:g}; "
        f"sigma xyz {sig[0] * 1e3:.1f}/{sig[1] * 1e3:.1f}/{sig[2] * 1e3:.1f} mm"
    )
    cv2.putText(img, txt, (10, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def scan_map(ds: VehicleLaserDataset, vehicle_T_laser: np.ndarray) -> np.ndarray:
    """All scans in the odometry frame: world_T_laser_k = V_k ⊕ vehicle_T_laser."""
    X = Pose2.from_array(vehicle_T_laser)
    out = []
    for pose, scan in zip(ds.stops, ds.scans, strict=True):
        T = Pose2.from_array(pose).compose(X)
        out.append(T.transform_points(scan.points()))
    return np.concatenate(out)


def vehicle_laser_map_figure(
    ds: VehicleLaserDataset, cal: VehicleLaserCalibration, path: str | Path
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(13, 6), sharex=True, sharey=True)
    for ax, x, title in (
        (axes[0], np.zeros(3), "laser at the vehicle origin [0, 0, 0]"),
        (axes[1], cal.vehicle_T_laser, "with the calibration"),
    ):
        pts = scan_map(ds, x)
        ax.scatter(pts[:, 0], pts[:, 1], s=0.3, c="k", alpha=0.5, linewidths=0)
        ax.plot(
            ds.stops[:, 0], ds.stops[:, 1], "-o", ms=3, c="tab:orange", lw=1, label="vehicle stops"
        )
        ax.set_aspect("equal")
        ax.set_title(title)
        ax.set_xlabel("x [m]")
    axes[0].set_ylabel("y [m]")
    s = np.sqrt(np.diag(cal.cov))
    x = cal.vehicle_T_laser
    fig.suptitle(
        f"Scans assembled from the vehicle poses (thesis Fig. 4.19): vehicle_T_laser = "
        f"[{x[0]:.4f} m, {x[1]:.4f} m, {np.degrees(x[2]):.3f}°] ± "
        f"[{s[0] * 1e3:.2f} mm, {s[1] * 1e3:.2f} mm, {np.degrees(s[2]):.3f}°]"
    )
    axes[1].legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
