"""Qualification of the safety check (issue 6 targets), callable by the fusion campaign.

* :func:`p_excess_grid` — analytic P against the Monte-Carlo safe probability over a grid of
  distances, pallet angles and calibration qualities (target: excess ≤ 0.005).
* :func:`simulated_pick_impact_rate` — simulated ground truth: true calibration and true
  pallet pose drawn, the identification and the reported calibration carry honest Gaussian
  errors; among the PICK decisions, how many fork entries hit a block (target ≤ 0.1 %).

Identification covariance: unless given, a distance-dependent model of a laser block-pallet
fit (σxy = 4 mm + 2 mm/m, σθ = 0.25° + 0.1°/m). It is an assumption of this campaign, not a
measurement; pass ``id_cov`` to use the laser identifier's own statistics.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from forksight.profiles import fork_profile, pallet_profile
from services.safety.chain import (
    chain_pose,
    compose_batch,
    inverse_batch,
    measurement_chain,
)
from services.safety.montecarlo import entry_collides, mc_safe_probability_chain
from services.safety.policy import SafetyConfig, admissible_region
from services.safety.probability import safety_probability

Array = NDArray[np.float64]

CAL_QUALITIES: tuple[tuple[float, float], ...] = (
    (0.001, 0.05),
    (0.003, 0.1),
    (0.005, 0.3),
    (0.007, 0.6),
    (0.010, 1.0),
)


def default_id_cov(distance: float) -> Array:
    sxy = 0.004 + 0.002 * distance
    sth = np.deg2rad(0.25 + 0.1 * distance)
    return np.diag([sxy**2, sxy**2, sth**2])


def _laser_pose(distance: float, bearing: float, yaw: float) -> Array:
    return np.array([distance * np.cos(bearing), distance * np.sin(bearing), yaw])


def p_excess_grid(
    distances: Sequence[float] = (1.5, 2.5, 3.5, 4.5, 5.0),
    angles_deg: Sequence[float] = (-15.0, 0.0, 15.0),
    cal_qualities: Sequence[tuple[float, float]] = CAL_QUALITIES,
    n_mc: int = 40000,
    seed: int = 0,
    id_cov: Callable[[float], Array] = default_id_cov,
    config: SafetyConfig | None = None,
    pallet: str = "epal",
    fork: str = "default",
    vehicle_T_laser: Sequence[float] = (0.05, 0.0, 0.0),
) -> dict[str, Any]:
    """Analytic P − Monte-Carlo P over the grid. The pallet stands at ``distance`` straight
    ahead of the laser, rotated by the angle; MC pushes inputs through the exact chain."""
    cfg = config or SafetyConfig()
    pal, fk = pallet_profile(pallet), fork_profile(fork)
    standoff = fk.tine_length + cfg.standoff_margin
    region = admissible_region(pal, fk, standoff, cfg.clearance, cfg.body_width / 2)
    rows = []
    i = 0
    for sxy, sth_deg in cal_qualities:
        c_v2l = np.diag([sxy**2, sxy**2, np.deg2rad(sth_deg) ** 2])
        for d in distances:
            for ang in angles_deg:
                l2p = _laser_pose(d, 0.0, np.deg2rad(ang))
                ch = measurement_chain(vehicle_T_laser, c_v2l, l2p, id_cov(d), standoff)
                cov = ch.cov_reference_local + np.diag(np.square(cfg.motion_sigma))
                s = safety_probability(region, cov, cfg.x_sigma, cfg.with_3d)
                params = np.concatenate([np.asarray(vehicle_T_laser, float), l2p])
                mc = mc_safe_probability_chain(
                    params,
                    ch.input_cov,
                    pal,
                    fk,
                    standoff,
                    n=n_mc,
                    seed=seed + i,
                    clearance=cfg.clearance,
                    body_half_width=cfg.body_width / 2,
                    motion_cov=np.diag(np.square(cfg.motion_sigma)),
                )
                i += 1
                rows.append(
                    {
                        "cal_sigma_xy": sxy,
                        "cal_sigma_theta_deg": sth_deg,
                        "distance": d,
                        "angle_deg": ang,
                        "k": s.k,
                        "p_analytic": s.p_safe,
                        "p_mc": mc.p_safe,
                        "mc_std": mc.std,
                        "excess": s.p_safe - mc.p_safe,
                        "p3": s.p3,
                    }
                )
    ex = np.array([r["excess"] for r in rows])
    sd = np.array([r["mc_std"] for r in rows])
    return {
        "cases": rows,
        "n_cases": len(rows),
        "n_mc": n_mc,
        "p_excess_max": float(ex.max()),
        "p_excess_max_minus_2sigma": float((ex - 2 * sd).max()),
        "target": 0.005,
        "passed": bool(ex.max() <= 0.005),
    }


def simulated_pick_impact_rate(
    n: int = 20000,
    seed: int = 0,
    distance_range: tuple[float, float] = (1.5, 5.0),
    bearing_deg: float = 15.0,
    angle_deg: float = 15.0,
    cal_sigma: tuple[float, float] = (0.003, 0.1),
    id_cov: Callable[[float], Array] = default_id_cov,
    config: SafetyConfig | None = None,
    pallet: str = "epal",
    fork: str = "default",
    vehicle_T_laser: Sequence[float] = (0.05, 0.0, 0.0),
) -> dict[str, Any]:
    """Fork-impact rate among simulated PICK decisions.

    Each trial: the true vehicle→laser mounting differs from the reported one by a draw from
    the reported covariance; the pallet's true pose is random in the envelope; the
    identification equals the truth plus a draw from its covariance. The decision uses only
    the reported values; the entry is then checked against the *true* pallet.
    """
    cfg = config or SafetyConfig()
    rng = np.random.default_rng(seed)
    pal, fk = pallet_profile(pallet), fork_profile(fork)
    standoff = fk.tine_length + cfg.standoff_margin
    region = admissible_region(pal, fk, standoff, cfg.clearance, cfg.body_width / 2)
    c_v2l = np.diag([cal_sigma[0] ** 2, cal_sigma[0] ** 2, np.deg2rad(cal_sigma[1]) ** 2])
    v2l_rep = np.asarray(vehicle_T_laser, dtype=float)
    d = rng.uniform(*distance_range, n)
    b = np.deg2rad(rng.uniform(-bearing_deg, bearing_deg, n))
    yaw = np.deg2rad(rng.uniform(-angle_deg, angle_deg, n))
    l2p_true = np.column_stack([d * np.cos(b), d * np.sin(b), yaw])
    v2l_true = v2l_rep + rng.multivariate_normal(np.zeros(3), c_v2l, size=n)
    decisions = np.zeros(n, dtype="U8")
    p_safe = np.zeros(n)
    starts = np.zeros((n, 3))
    for i in range(n):
        C_id = id_cov(float(d[i]))
        l2p_meas = l2p_true[i] + rng.multivariate_normal(np.zeros(3), C_id)
        ch = measurement_chain(v2l_rep, c_v2l, l2p_meas, C_id, standoff)
        cov = ch.cov_reference_local + np.diag(np.square(cfg.motion_sigma))
        p = safety_probability(region, cov, cfg.x_sigma).p_safe
        p_safe[i] = p
        decisions[i] = "PICK" if p >= cfg.p_pick else ("APPROACH" if p >= cfg.p_min else "REJECT")
        starts[i] = chain_pose(np.concatenate([v2l_rep, l2p_meas]), standoff)
    if np.any(np.asarray(cfg.motion_sigma) > 0):
        m = rng.multivariate_normal(np.zeros(3), np.diag(np.square(cfg.motion_sigma)), size=n)
    else:
        m = np.zeros((n, 3))
    pallet_true = compose_batch(v2l_true, l2p_true)
    start_in_pallet = compose_batch(compose_batch(inverse_batch(pallet_true), starts), m)
    hit = entry_collides(start_in_pallet, pal, fk, standoff, cfg.clearance, cfg.body_width / 2)
    pick = decisions == "PICK"
    n_pick, n_imp = int(pick.sum()), int((hit & pick).sum())
    upper = float(stats.beta.ppf(0.95, n_imp + 1, max(n_pick - n_imp, 1))) if n_pick else 1.0
    return {
        "trials": n,
        "pick": n_pick,
        "approach": int((decisions == "APPROACH").sum()),
        "reject": int((decisions == "REJECT").sum()),
        "impacts_among_pick": n_imp,
        "pick_impact_rate": n_imp / n_pick if n_pick else 0.0,
        "pick_impact_rate_upper95": upper,
        "impacts_all_if_forked_blindly": int(hit.sum()),
        "impact_rate_all_if_forked_blindly": float(hit.mean()),
        "mean_p_safe_pick": float(p_safe[pick].mean()) if n_pick else None,
        "target": 0.001,
        "passed": bool(n_pick > 0 and n_imp / n_pick <= 0.001),
    }
