"""Silhouette bearings of the face blocks: where the scan steps off a block.

The range residuals of eq. 3.13 say nothing about a shift *along* a face (moving a line
along itself does not change any range). In a frontal view the fork face is three parallel
segments and the lateral position of the pallet is carried only by where each block's
returns begin and end — the beams that step off a block onto the background. Each such
step is an observation of the bearing of the block's silhouette corner: the corner lies
between the last beam that still returns the block and the first that does not, widened
by the beam cone on both sides (a cone that only grazes the block may still return it),
taken uniform: σ² = (increment + 2·half-cone)²/12, plus the bearing noise. The corner's
bearing depends on the pose and on the block's wear parameters (eq. 3.9), so these
residuals enter the LM (eq. 3.13) and Censi's covariance (eq. 3.14) like the ranges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .model import PalletModel


@dataclass
class Silhouettes:
    """Observed silhouette bearings and the model corners they belong to."""

    phi_obs: np.ndarray  # (m,) bearing of the observed step
    var: np.ndarray  # (m,) its variance (beam spacing, cone, bearing noise)
    block: np.ndarray  # (m,) block index
    sign: np.ndarray  # (m, 2) corner of that block (±1 along x, ±1 along y)

    def __len__(self) -> int:
        return int(self.phi_obs.size)

    def take(self, idx: np.ndarray) -> Silhouettes:
        return Silhouettes(self.phi_obs[idx], self.var[idx], self.block[idx], self.sign[idx])


EMPTY = Silhouettes(np.zeros(0), np.zeros(0), np.zeros(0, dtype=int), np.zeros((0, 2)))


def corner_bearing(pose: np.ndarray, model: PalletModel, block: np.ndarray,
                   sign: np.ndarray, q: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bearing φ = atan2(c_y, c_x) of block corners c = R(θ) p + t, p = centre + sign·size/2,
    with ∂φ/∂[x, y, θ] and ∂φ/∂[cx, cy, depth, width] of the block."""
    b = (model.blocks if q is None else q.reshape(-1, 4))[block]
    p = b[:, :2] + 0.5 * sign * b[:, 2:4]
    c, s = np.cos(pose[2]), np.sin(pose[2])
    rx, ry = c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1]
    cx, cy = rx + pose[0], ry + pose[1]
    r2 = cx**2 + cy**2
    gx, gy = -cy / r2, cx / r2  # ∂φ/∂c
    d_pose = np.column_stack([gx, gy, gx * -ry + gy * rx])
    px, py = c * gx + s * gy, -s * gx + c * gy  # ∂φ/∂p = Rᵀ ∂φ/∂c
    d_q = np.column_stack([px, py, 0.5 * sign[:, 0] * px, 0.5 * sign[:, 1] * py])
    return np.arctan2(cy, cx), d_pose, d_q


def corner_points(model: PalletModel, block: np.ndarray, sign: np.ndarray) -> np.ndarray:
    """(m, 2) nominal block corners in the pallet frame."""
    b = model.blocks[block]
    return b[:, :2] + 0.5 * sign * b[:, 2:4]


def corner_bearing_pose(pose: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """φ of pallet-frame points ``p`` and ∂φ/∂[x, y, θ]: the lean path inside LM (same
    algebra as ``corner_bearing``)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    rx, ry = c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1]
    cx, cy = rx + pose[0], ry + pose[1]
    r2 = cx * cx + cy * cy
    gx, gy = -cy / r2, cx / r2
    J = np.empty((p.shape[0], 3))
    J[:, 0], J[:, 1], J[:, 2] = gx, gy, gy * rx - gx * ry
    return np.arctan2(cy, cx), J


def block_ranges(phi: np.ndarray, pose: np.ndarray, model: PalletModel,
                 blocks: np.ndarray, margin: float) -> np.ndarray:
    """(n, len(blocks)) range of each beam to each listed block alone (its edges facing
    the scanner, extended by ``margin``), inf = miss: neighbours do not mask it."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    e = np.nonzero(np.isin(model.block, blocks))[0]
    a_p, b_p = model.ends
    R = np.array([[c, -s], [s, c]])
    A, B = a_p[e] @ R.T + pose[:2], b_p[e] @ R.T + pose[:2]
    facing = ((model.normal[e] @ R.T) * (A + B)).sum(axis=1) < 0
    d = B - A
    cu, su = np.cos(phi)[:, None], np.sin(phi)[:, None]
    D = cu * d[None, :, 1] - su * d[None, :, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = (A[:, 0] * B[:, 1] - A[:, 1] * B[:, 0])[None, :] / D
        lam = (A[None, :, 0] * su - A[None, :, 1] * cu) / D
    m = margin / np.hypot(d[:, 0], d[:, 1])[None, :]
    ok = facing[None, :] & (np.abs(D) > 1e-9) & (lam >= -m) & (lam <= 1.0 + m) & (rho > 0)
    rho = np.where(ok, rho, np.inf)
    col = np.searchsorted(blocks, model.block[e])  # blocks sorted
    out = np.full((phi.size, blocks.size), np.inf)
    for j in range(blocks.size):
        sel = col == j
        if sel.any():
            out[:, j] = rho[:, sel].min(axis=1)
    return out


def observe(all_phi: np.ndarray, all_rho: np.ndarray, pose: np.ndarray, model: PalletModel,
            tol: np.ndarray | float, half_cone: float, sigma_phi: float, increment: float,
            window: int = 4, jump: float = 0.10) -> Silhouettes:
    """Silhouette steps of the face blocks near their predicted bearings at ``pose``.

    For each front-row block, its two extreme-bearing corners are the silhouette; within
    ``window`` beams of each, the outermost beam that returns the block (|Δρ| ≤ tol to the
    block alone) must be followed by one whose return is ≥ ``jump`` farther or absent (a
    background step, not an occlusion nor a mixed pixel between the two)."""
    ncol = model.n_columns
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=float)
    nb = all_phi.size
    blocks = np.arange(ncol)
    phis = corner_bearing(pose, model, np.repeat(blocks, 4), np.tile(corners, (ncol, 1)))[0]
    phis = phis.reshape(ncol, 4)
    # the two extreme-bearing corners of each block and a window of beams around each
    kk = np.stack([phis.argmin(axis=1), phis.argmax(axis=1)], axis=1)  # (ncol, 2)
    steps = np.array([-1, 1])
    cen = np.searchsorted(all_phi, phis[blocks[:, None], kk])  # (ncol, 2)
    offs = np.arange(-window - 1, window + 1)
    idx = np.clip(cen[..., None] + offs, 0, nb - 1)  # (ncol, 2, W)
    r_all = block_ranges(all_phi[idx.ravel()], pose, model, blocks, 0.03)
    r_b = r_all[np.arange(idx.size), np.repeat(blocks, 2 * offs.size)].reshape(idx.shape)
    meas = all_rho[idx]
    with np.errstate(invalid="ignore"):
        on = np.isfinite(r_b) & (np.abs(meas - r_b) <= tol)
    out_phi, out_blk, out_sign = [], [], []
    for b in blocks:
        for t in range(2):
            o = on[b, t]
            if not o.any():
                continue
            step = steps[t]
            # outermost on-beam on the side the silhouette faces (step = +1: larger φ)
            j = int(np.nonzero(o)[0].max() if step > 0 else np.nonzero(o)[0].min())
            jo = j + step
            if jo < 0 or jo >= o.size or o[jo] or idx[b, t, jo] == idx[b, t, j]:
                continue  # the run reaches the window's end: no step seen
            mo = meas[b, t, jo]
            if np.isfinite(mo) and mo < r_b[b, t, j] + jump:
                continue  # an occlusion or a mixed pixel between block and background
            out_phi.append(0.5 * (all_phi[idx[b, t, j]] + all_phi[idx[b, t, jo]]))
            out_blk.append(int(b))
            out_sign.append(corners[kk[b, t]])
    if not out_phi:
        return EMPTY
    var = np.full(len(out_phi), (increment + 2.0 * half_cone) ** 2 / 12.0 + sigma_phi**2)
    return Silhouettes(np.array(out_phi), var, np.array(out_blk, dtype=int),
                       np.array(out_sign).reshape(-1, 2))
