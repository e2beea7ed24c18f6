"""Covariance of the matched pose by Censi's closed form (thesis eq. 3.14–3.16).

x̂ = argmin J(z, x) with J = Σ rᵢ²/σᵢ²; the implicit-function theorem gives
∂x̂/∂z = −(∂²J/∂x²)⁻¹ ∂²J/∂z∂x (eq. 3.16) and cov(x̂) = (∂x̂/∂z) cov(z) (∂x̂/∂z)ᵀ
(eq. 3.14–3.15). With Gauss–Newton second derivatives, ∂²J/∂x² = 2 Jxᵀ W Jx and
∂²J/∂z∂x = 2 Jxᵀ W Jz. ``z`` holds every coupled point's range and bearing *and* the
tolerance parameters of every block, so the model error shared by all the points on one
block is counted once, not averaged away as if it were independent per point.
"""

from __future__ import annotations

import numpy as np

from .matching import RayHits
from .model import PalletModel
from .silhouette import Silhouettes, corner_bearing


def _cond_ok(H: np.ndarray) -> bool:
    """``np.linalg.cond(H) <= 1e12`` for a finite H (its 2-norm branch: σ_max/σ_min of
    the same SVD, nan — a zero matrix — counting as infinite), without its wrappers."""
    s = np.linalg.svd(H, compute_uv=False)
    with np.errstate(all="ignore"):
        r = s[0] / s[-1]
    return bool(r <= 1e12)


def stacked_residuals(hits: RayHits, variance: np.ndarray, model: PalletModel,
                      sil: Silhouettes | None = None, pose: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The matched residuals as eq. 3.13 weighs them: ∂r/∂x (n, 3), weights 1/σ² (n,), the
    model prediction's ∂/∂q of each residual's own block (n, 4) and that block (n,) — the
    coupled ranges, then the silhouette bearings if given with the final ``pose``."""
    Jx = -hits.d_pose  # ∂r/∂x
    w = 1.0 / variance  # W: the weights actually used in the minimisation
    d_q = hits.d_q
    blk = model.block[hits.edge]
    if sil is not None and len(sil) and pose is not None:
        _, dp, dq = corner_bearing(pose, model, sil.block, sil.sign)
        Jx = np.vstack([Jx, -dp])
        w = np.concatenate([w, 1.0 / sil.var])
        d_q = np.vstack([d_q, dq])
        blk = np.concatenate([blk, sil.block])
    return Jx, w, d_q, blk


def censi_covariance(hits: RayHits, variance: np.ndarray, sigma_rho: np.ndarray,
                     sigma_phi: np.ndarray, model: PalletModel,
                     footprint_var: np.ndarray | None = None, wear_scale: float = 1.0,
                     parts: bool = False, sil: Silhouettes | None = None,
                     pose: np.ndarray | None = None
                     ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """3×3 covariance of [x, y, θ] from the coupled points' hits (r = ρ − ρ_model).

    ``wear_scale`` multiplies the block-tolerance part (see ``LaserConfig.wear_cov_scale``);
    with ``parts`` the (sensor + footprint, block tolerance) parts are returned instead.
    ``sil`` (with the final ``pose``) adds the silhouette-bearing residuals r = φ_obs − φ_c:
    z then also holds the observed bearings, and their corners' block parameters are the
    same tolerance parameters as the ranges'."""
    Jx, w, d_q, blk = stacked_residuals(hits, variance, model, sil, pose)
    s_laser = sigma_rho**2 + (hits.d_phi * sigma_phi) ** 2  # ∂r/∂ρ = 1, ∂r/∂φ = −∂ρ_m/∂φ
    if footprint_var is not None:  # beam footprint: independent per beam, like the noise
        s_laser = s_laser + footprint_var
    if len(w) > len(s_laser):  # the silhouettes' own quantisation variance
        s_laser = np.concatenate([s_laser, sil.var])
    H = Jx.T @ (w[:, None] * Jx)  # ½ ∂²J/∂x²
    G = w[:, None] * Jx  # W Jx
    M_s = G.T @ (s_laser[:, None] * G)
    # block tolerance terms: Jqᵀ G summed per block (∂r/∂q = −∂ρ_m/∂q)
    JqG = np.zeros((model.n_blocks, 4, 3))
    np.add.at(JqG, blk, -d_q[:, :, None] * G[:, None, :])
    qv = model.q_var.reshape(-1, 4)
    M_w = np.einsum("bki,bk,bkj->ij", JqG, qv, JqG)
    if not np.isfinite(H).all() or not _cond_ok(H):
        nan = np.full((3, 3), np.nan)  # a pose direction no coupled point observes
        return (nan, nan) if parts else nan
    Hi = np.linalg.inv(H)
    C_s, C_w = Hi @ M_s @ Hi, Hi @ M_w @ Hi  # eq. 3.14
    C_s, C_w = 0.5 * (C_s + C_s.T), 0.5 * (C_w + C_w.T)
    if parts:
        return C_s, C_w
    return C_s + wear_scale * C_w
