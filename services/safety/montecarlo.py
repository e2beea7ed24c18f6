"""Brute-force verifier of the safety probability (thesis Fig. 6.10).

Draw where the vehicle really starts its fork entry, move the fork model straight along its
heading and test every swept tine (and the carriage front) against every block of the pallet
with exact 2D rectangle geometry (separating-axis test, vectorised). The empirical share of
collision-free entries is what the analytic P must never exceed (it is a lower bound).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from forksight.profiles import ForkProfile, PalletProfile
from services.safety.chain import chain_pose, chain_pose_batch, compose_batch, inverse_batch

Array = NDArray[np.float64]


def swept_rectangles(
    start: ArrayLike, fork: ForkProfile, travel: float, body_half_width: float
) -> Array:
    """Corners (N, 3, 4, 2) in the pallet frame of the regions swept during the straight
    entry from ``start`` poses (N, 3): tine 0, tine 1, carriage front line (thin strip)."""
    S = np.atleast_2d(np.asarray(start, dtype=float))
    w = fork.tine_width
    local = []
    for c in fork.tine_centers_y():
        local.append(
            [
                [0.0, c - w / 2],
                [fork.tine_length + travel, c - w / 2],
                [fork.tine_length + travel, c + w / 2],
                [0.0, c + w / 2],
            ]
        )
    h = body_half_width
    local.append([[0.0, -h], [travel, -h], [travel, h], [0.0, h]])
    L = np.asarray(local)  # (3, 4, 2) fork frame at the start pose
    c, s = np.cos(S[:, 2]), np.sin(S[:, 2])
    X = (
        S[:, None, None, 0]
        + c[:, None, None] * L[None, ..., 0]
        - s[:, None, None] * L[None, ..., 1]
    )
    Y = (
        S[:, None, None, 1]
        + s[:, None, None] * L[None, ..., 0]
        + c[:, None, None] * L[None, ..., 1]
    )
    return np.stack([X, Y], axis=-1)


def rects_hit_boxes(corners: Array, boxes: ArrayLike) -> Array:
    """Separating-axis test of oriented rectangles (..., 4, 2) against axis-aligned boxes
    (M, 4) [x0, y0, x1, y1]. Returns (..., M) True where they overlap (touching counts)."""
    B = np.asarray(boxes, dtype=float)
    cx, cy = corners[..., 0], corners[..., 1]
    sep = (cx.max(-1)[..., None] < B[:, 0]) | (cx.min(-1)[..., None] > B[:, 2])
    sep |= (cy.max(-1)[..., None] < B[:, 1]) | (cy.min(-1)[..., None] > B[:, 3])
    bc = np.stack([B[:, [0, 2, 2, 0]], B[:, [1, 1, 3, 3]]], axis=-1)  # (M, 4, 2)
    for e in (1, 3):  # the rectangle's two edge normals
        axis = corners[..., e, :] - corners[..., 0, :]
        axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
        rp = np.einsum("...kd,...d->...k", corners, axis)  # (..., 4)
        bp = np.einsum("mkd,...d->...mk", bc, axis)  # (..., M, 4)
        sep |= (rp.max(-1)[..., None] < bp.min(-1)) | (rp.min(-1)[..., None] > bp.max(-1))
    return ~sep


def entry_collides(
    start: ArrayLike,
    pallet: PalletProfile,
    fork: ForkProfile,
    standoff: float,
    clearance: float = 0.05,
    body_half_width: float = 0.45,
    chunk: int = 20000,
) -> Array:
    """(N,) True where the straight fork entry from ``start`` (pallet frame) hits a block."""
    S = np.atleast_2d(np.asarray(start, dtype=float))
    blocks = pallet.block_footprints()
    travel = standoff - clearance
    out = np.empty(len(S), dtype=bool)
    for i in range(0, len(S), chunk):
        corners = swept_rectangles(S[i : i + chunk], fork, travel, body_half_width)
        out[i : i + chunk] = rects_hit_boxes(corners, blocks).any(axis=(-1, -2))
    return out


def start_from_errors(errors: ArrayLike, standoff: float) -> Array:
    """Start poses in the pallet frame from reference-pose errors e (reference axes)."""
    return compose_batch(np.array([-standoff, 0.0, 0.0]), errors)


def sample_chain_starts(
    params: ArrayLike,
    input_cov: ArrayLike,
    standoff: float,
    n: int,
    rng: np.random.Generator,
    motion_cov: ArrayLike | None = None,
) -> Array:
    """Nonlinear chain sampling: the estimates ``params`` are fixed, the truth differs by
    ε ~ N(0, C6); the vehicle drives to the *estimated* reference pose, so its start in the
    *true* pallet frame is (V2L_true ⊕ L2P_true)⁻¹ ⊕ f(params) (⊕ motion error)."""
    p = np.asarray(params, dtype=float).reshape(6)
    eps = rng.multivariate_normal(
        np.zeros(6), np.asarray(input_cov, dtype=float), size=n, method="cholesky"
    )
    truth = p - eps
    pallet_true = compose_batch(truth[:, :3], truth[:, 3:])
    ref_est = chain_pose(p, standoff)
    start = compose_batch(inverse_batch(pallet_true), ref_est)
    if motion_cov is not None and np.any(np.asarray(motion_cov) != 0):
        m = rng.multivariate_normal(
            np.zeros(3), np.asarray(motion_cov, dtype=float), size=n, method="cholesky"
        )
        start = compose_batch(start, m)
    return start


@dataclass
class MCResult:
    p_safe: float
    n: int
    n_safe: int

    @property
    def std(self) -> float:
        return float(np.sqrt(max(self.p_safe * (1 - self.p_safe), 1.0 / self.n) / self.n))


def mc_safe_probability_local(
    cov_local: ArrayLike,
    pallet: PalletProfile,
    fork: ForkProfile,
    standoff: float,
    n: int = 20000,
    seed: int = 0,
    clearance: float = 0.05,
    body_half_width: float = 0.45,
) -> MCResult:
    """Errors drawn directly from the reference covariance (the linearised model)."""
    rng = np.random.default_rng(seed)
    e = rng.multivariate_normal(
        np.zeros(3), np.asarray(cov_local, dtype=float), size=n, method="cholesky"
    )
    hit = entry_collides(
        start_from_errors(e, standoff), pallet, fork, standoff, clearance, body_half_width
    )
    return MCResult(float(1.0 - hit.mean()), n, int((~hit).sum()))


def mc_safe_probability_chain(
    params: ArrayLike,
    input_cov: ArrayLike,
    pallet: PalletProfile,
    fork: ForkProfile,
    standoff: float,
    n: int = 20000,
    seed: int = 0,
    clearance: float = 0.05,
    body_half_width: float = 0.45,
    motion_cov: ArrayLike | None = None,
) -> MCResult:
    """Inputs drawn from the 6×6 covariance and pushed through the exact nonlinear chain."""
    rng = np.random.default_rng(seed)
    start = sample_chain_starts(params, input_cov, standoff, n, rng, motion_cov)
    hit = entry_collides(start, pallet, fork, standoff, clearance, body_half_width)
    return MCResult(float(1.0 - hit.mean()), n, int((~hit).sum()))


__all__ = [
    "MCResult",
    "chain_pose_batch",
    "entry_collides",
    "mc_safe_probability_chain",
    "mc_safe_probability_local",
    "rects_hit_boxes",
    "sample_chain_starts",
    "start_from_errors",
    "swept_rectangles",
]
