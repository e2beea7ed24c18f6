"""Camera intrinsics from checkerboard images (Bouguet/Zhang via OpenCV, thesis Table 4.3).

We keep the σ of every intrinsic (``stdDeviationsIntrinsics``) because fusion propagates
them into the projection covariance (thesis §4.2, §5.3). Skew is fixed to zero by OpenCV's
model, so its σ is reported as 0; k3 is fixed (the thesis's lens uses four coefficients).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from calibration._blas import single_blas_thread
from calibration.datasets import BoardSpec, CameraDataset
from forksight.errors import InputError
from forksight.formats import CameraIntrinsics
from forksight.geometry import Pose3

# order of the σ vector returned by calibrateCameraExtended
INTRINSIC_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
FLAGS = cv2.CALIB_FIX_K3


@dataclass
class CameraCalibration:
    intrinsics: CameraIntrinsics
    params: np.ndarray  # [fx, fy, cx, cy, k1, k2, p1, p2, k3]
    sigmas: np.ndarray  # 1σ of params (0 = fixed)
    rms: float  # reprojection RMS, px
    per_view_rms: np.ndarray
    used: list[str]  # images where the board was found
    board_poses: dict[str, Pose3]  # camera_T_board per used image
    pixel_sigma: float  # corner noise σ estimated from the residuals
    cov: np.ndarray  # 8×8 covariance of [fx fy cx cy k1 k2 p1 p2]

    def summary(self) -> dict:
        return {
            "rms_px": round(self.rms, 4),
            "images_used": len(self.used),
            "params": dict(zip(INTRINSIC_NAMES, self.params.round(6).tolist(), strict=True)),
            "sigmas": dict(zip(INTRINSIC_NAMES, self.sigmas.round(6).tolist(), strict=True)),
        }


def find_corners(img: np.ndarray, board: BoardSpec) -> np.ndarray | None:
    """Sub-pixel inner corners (N, 2) in OpenCV order, or None when the board is not found."""
    gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
    ok, c = cv2.findChessboardCorners(
        gray, (board.cols, board.rows), cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    )
    if not ok:
        return None
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 60, 1e-4)
    c = cv2.cornerSubPix(gray, c, (7, 7), (-1, -1), crit)
    return c.reshape(-1, 2).astype(np.float64)


@single_blas_thread
def calibrate_camera(ds: CameraDataset) -> CameraCalibration:
    obj = ds.board.object_points().astype(np.float32)
    objs, imgs, used = [], [], []
    for img, name in zip(ds.images, ds.names, strict=True):
        c = find_corners(img, ds.board)
        if c is not None:
            objs.append(obj)
            imgs.append(c.astype(np.float32))
            used.append(name)
    if len(used) < 4:
        raise InputError(
            f"camera dataset: the board was found in only {len(used)} images (need ≥ 4)"
        )
    w, h = ds.image_size
    rms, K, D, rvecs, tvecs, std_i, _std_e, per_view = cv2.calibrateCameraExtended(
        objs,
        imgs,
        (w, h),
        None,
        None,
        flags=FLAGS,
        criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12),
    )
    D = D.ravel()[:5]
    std = std_i.ravel()
    sig = np.zeros(9)
    sig[: min(9, std.size)] = std[:9]
    params = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], *D[:5]])
    n_pts = sum(len(o) for o in objs)
    n_par = 8 + 6 * len(objs)
    # rms is per corner (both coordinates): σ per coordinate = rms·√(N / (2N − p))
    pixel_sigma = float(rms * np.sqrt(n_pts / max(2 * n_pts - n_par, 1)))
    intr = CameraIntrinsics(
        width=w,
        height=h,
        K=K.astype(float),
        D=D.astype(float),
        K_std=np.array([[sig[0], 0.0, sig[2]], [0.0, sig[1], sig[3]], [0.0, 0.0, 0.0]]),
        D_std=sig[4:9].copy(),
    )
    poses = {
        n: Pose3(cv2.Rodrigues(r)[0], t.ravel().astype(float))
        for n, r, t in zip(used, rvecs, tvecs, strict=True)
    }
    cov = _intrinsics_covariance(objs, rvecs, tvecs, K, D, pixel_sigma)
    return CameraCalibration(
        intr, params, sig, float(rms), np.asarray(per_view).ravel(), used, poses, pixel_sigma, cov
    )


def _intrinsics_covariance(objs, rvecs, tvecs, K, D, pixel_sigma: float) -> np.ndarray:
    """Full 8×8 covariance of [fx fy cx cy k1 k2 p1 p2]: the σ that OpenCV reports are the
    square roots of its diagonal, but fx/fy and k1/k2 are strongly correlated, and fusion
    and the NEES test need the correlations. Schur complement of σ²(JᵀJ)⁻¹ over all views."""
    m = len(objs)
    blocks_i, blocks_e = [], []
    for k in range(m):
        _, jac = cv2.projectPoints(objs[k], rvecs[k], tvecs[k], K, D)
        blocks_i.append(jac[:, 6:14])  # f(2) c(2) k1 k2 p1 p2 (k3 fixed)
        blocks_e.append(jac[:, :6])
    A = sum(b.T @ b for b in blocks_i)
    S = A.copy()
    for bi, be in zip(blocks_i, blocks_e, strict=True):
        Bk = bi.T @ be
        S -= Bk @ np.linalg.solve(be.T @ be, Bk.T)
    cov = pixel_sigma**2 * np.linalg.inv(S)
    return 0.5 * (cov + cov.T)


def intrinsics_vector(intr: CameraIntrinsics) -> np.ndarray:
    D = np.zeros(5)
    D[: min(5, intr.D.size)] = intr.D[:5]
    return np.array([intr.fx, intr.fy, intr.cx, intr.cy, *D])
