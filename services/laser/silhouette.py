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


_CORNERS = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=float)


def _front_corners(model: PalletModel) -> np.ndarray:
    """(4 ncol, 2) corners of the front-row blocks, block-major (cached per model)."""
    cached = model.__dict__.get("_front_corners")
    if cached is None:
        ncol = model.n_columns
        cached = corner_points(model, np.repeat(np.arange(ncol), 4), np.tile(_CORNERS, (ncol, 1)))
        object.__setattr__(model, "_front_corners", cached)
    return cached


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


def _facing_edges(pose: np.ndarray, model: PalletModel, e: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """End points (laser frame) of edges ``e`` at ``pose`` and whether each faces the
    scanner."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    a_p, b_p = model.ends
    R = np.array([[c, -s], [s, c]])
    A, B = a_p[e] @ R.T + pose[:2], b_p[e] @ R.T + pose[:2]
    facing = ((model.normal[e] @ R.T) * (A + B)).sum(axis=1) < 0
    return A, B, facing


def _edge_ranges(cu: np.ndarray, su: np.ndarray, A: np.ndarray, B: np.ndarray,
                 facing: np.ndarray, margin: float) -> np.ndarray:
    """Range of beams (unit vectors cu, su, broadcastable to A[..., 0]) to edges A→B,
    extended by ``margin`` at both ends; inf = miss or edge turned away."""
    d = B - A
    D = cu * d[..., 1] - su * d[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = (A[..., 0] * B[..., 1] - A[..., 1] * B[..., 0]) / D
        lam = (A[..., 0] * su - A[..., 1] * cu) / D
    m = margin / np.hypot(d[..., 0], d[..., 1])
    ok = facing & (np.abs(D) > 1e-9) & (lam >= -m) & (lam <= 1.0 + m) & (rho > 0)
    return np.where(ok, rho, np.inf)


def block_ranges(phi: np.ndarray, pose: np.ndarray, model: PalletModel,
                 blocks: np.ndarray, margin: float) -> np.ndarray:
    """(n, len(blocks)) range of each beam to each listed block alone (its edges facing
    the scanner, extended by ``margin``), inf = miss: neighbours do not mask it."""
    e = np.nonzero(np.isin(model.block, blocks))[0]
    A, B, facing = _facing_edges(pose, model, e)
    rho = _edge_ranges(np.cos(phi)[:, None], np.sin(phi)[:, None], A[None], B[None],
                       facing[None], margin)
    col = np.searchsorted(blocks, model.block[e])  # blocks sorted, edges grouped by block
    first = np.concatenate([[0], np.nonzero(np.diff(col))[0] + 1])
    out = np.full((phi.size, blocks.size), np.inf)
    out[:, col[first]] = np.minimum.reduceat(rho, first, axis=1)
    return out


def _front_stack(model: PalletModel) -> np.ndarray:
    """(3F, 2) [a; b; normal] of the front-row blocks' edges (pallet frame), cached."""
    cached = model.__dict__.get("_front_stack")
    if cached is None:
        e = model.front_edges.ravel()
        a_p, b_p = model.ends
        cached = np.concatenate([a_p[e], b_p[e], model.normal[e]])
        object.__setattr__(model, "_front_stack", cached)
    return cached


def front_block_ranges(phi: np.ndarray, pose: np.ndarray, model: PalletModel,
                       margin: float) -> np.ndarray:
    """(ncol, k) range of beams ``phi`` (ncol, k) to the front-row block of their row
    alone (as ``block_ranges``, one block per beam row: all the silhouette search needs)."""
    fe = model.front_edges  # (ncol, 4)
    ncol, ne = fe.shape
    F = ncol * ne
    c, s = np.cos(pose[2]), np.sin(pose[2])
    # _facing_edges' three products in one (same rows: a, b, normal of the front edges)
    P = _front_stack(model) @ np.array([[c, -s], [s, c]]).T
    AB = P[:2 * F] + pose[:2]
    A, B = AB[:F], AB[F:]
    facing = (P[2 * F:] * (A + B)).sum(axis=1) < 0
    A, B = A.reshape(ncol, 1, ne, 2), B.reshape(ncol, 1, ne, 2)
    rho = _edge_ranges(np.cos(phi)[..., None], np.sin(phi)[..., None], A, B,
                       facing.reshape(ncol, 1, ne), margin)
    return rho.min(axis=2)


_WINDOWS: dict[tuple[int, int], tuple[np.ndarray, ...]] = {}


def _window_consts(ncol: int, window: int) -> tuple[np.ndarray, ...]:
    """observe's index constants (blocks, steps, offsets, positions, window starts)."""
    hit = _WINDOWS.get((ncol, window))
    if hit is None:
        offs = np.arange(-window - 1, window + 1)
        W = offs.size
        hit = (np.arange(ncol), np.array([-1, 1]), offs, np.arange(W),
               np.arange(2 * ncol).reshape(ncol, 2) * W)  # flat index of each window's start
        for a in hit:
            a.setflags(write=False)
        _WINDOWS[(ncol, window)] = hit
    return hit


def observe(all_phi: np.ndarray, all_rho: np.ndarray, pose: np.ndarray, model: PalletModel,
            tol: np.ndarray | float, half_cone: float, sigma_phi: float, increment: float,
            window: int = 4, jump: float = 0.10) -> Silhouettes:
    """Silhouette steps of the face blocks near their predicted bearings at ``pose``.

    For each front-row block, its two extreme-bearing corners are the silhouette; within
    ``window`` beams of each, the outermost beam that returns the block (|Δρ| ≤ tol to the
    block alone) must be followed by one whose return is ≥ ``jump`` farther or absent (a
    background step, not an occlusion nor a mixed pixel between the two). All blocks and
    both sides at once."""
    ncol = model.n_columns
    nb = all_phi.size
    blocks, steps, offs, ar, base = _window_consts(ncol, window)
    W = offs.size
    c, s = np.cos(pose[2]), np.sin(pose[2])
    p = _front_corners(model)  # bearings as corner_bearing's
    phis = np.arctan2(s * p[:, 0] + c * p[:, 1] + pose[1],
                      c * p[:, 0] - s * p[:, 1] + pose[0]).reshape(ncol, 4)
    # the two extreme-bearing corners of each block and a window of beams around each
    kk = np.stack([phis.argmin(axis=1), phis.argmax(axis=1)], axis=1)  # (ncol, 2)
    cen = np.searchsorted(all_phi, phis[blocks[:, None], kk])  # (ncol, 2)
    idx = np.minimum(np.maximum(cen[..., None] + offs, 0), nb - 1)  # (ncol, 2, W), clipped
    r_b = front_block_ranges(all_phi[idx.reshape(ncol, 2 * W)], pose, model,
                             0.03).reshape(idx.shape)
    meas = all_rho[idx]
    with np.errstate(invalid="ignore"):
        on = np.isfinite(r_b) & (np.abs(meas - r_b) <= tol)
    # outermost on-beam on the side the silhouette faces (step = +1: larger φ)
    j = np.empty((ncol, 2), dtype=int)
    j[:, 0] = np.where(on[:, 0], ar, W).min(axis=1)  # step −1: the first on-beam
    j[:, 1] = np.where(on[:, 1], ar, -1).max(axis=1)  # step +1: the last
    jo = j + steps
    fj = base + np.minimum(np.maximum(j, 0), W - 1)  # clipped (np.clip's wrapper costs more)
    fjo = base + np.minimum(np.maximum(jo, 0), W - 1)
    i_j, i_jo = idx.ravel()[fj], idx.ravel()[fjo]
    # a step is seen only inside the window, onto a beam that is not on the block
    ok = on.any(axis=2) & (jo >= 0) & (jo < W) & ~on.ravel()[fjo] & (i_jo != i_j)
    mo = meas.ravel()[fjo]
    with np.errstate(invalid="ignore"):
        ok &= ~(np.isfinite(mo) & (mo < r_b.ravel()[fj] + jump))  # occlusion, mixed pixel
    bb, tt = np.nonzero(ok)
    if bb.size == 0:
        return EMPTY
    var = np.full(bb.size, (increment + 2.0 * half_cone) ** 2 / 12.0 + sigma_phi**2)
    return Silhouettes(0.5 * (all_phi[i_j[bb, tt]] + all_phi[i_jo[bb, tt]]), var,
                       bb.astype(int), _CORNERS[kk[bb, tt]].reshape(-1, 2))
