"""Censi's closed-form covariance against a Monte-Carlo estimate, and NEES on the
simulator's scans (worn pallets: the tolerance is part of the truth error)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from forksight.geometry import Pose2, wrap_angle
from forksight.uncertainty import is_covariance, nees_consistent
from services.laser.config import LaserConfig
from services.laser.covariance import censi_covariance
from services.laser.identifier import identify_prepared
from services.laser.matching import match
from services.laser.model import pallet_model
from services.laser.preprocess import prepare

sys.path.insert(0, str(Path(__file__).parent))
from helpers import PROFILE, laser_pose_scans, model_scan, pallet_in_front  # noqa: E402


def _mc(tolerance_scale: float, n: int, seed: int):
    mdl = pallet_model(PROFILE, tolerance_scale)
    rng = np.random.default_rng(seed)
    pose = np.array([2.5, 0.3, 0.3])
    E, C = [], []
    for _ in range(n):
        phi, rho, _ = model_scan(pose, rng, tolerance_scale=tolerance_scale)
        ok = np.abs(rho - 2.8) < 1.2
        sr = np.full(ok.sum(), 0.01)
        sp = np.full(ok.sum(), np.deg2rad(0.05))
        m = match(rho[ok], phi[ok], sr, sp, pose, mdl, 0.2, 3.5, 8, corner=0.01)
        C.append(censi_covariance(m.hits, m.variance, sr[m.coupled], sp[m.coupled], mdl))
        E.append(m.pose - pose)
    return np.array(E), np.array(C)


def test_censi_matches_monte_carlo_sensor_noise_only() -> None:
    E, C = _mc(0.0, 150, 1)
    assert all(is_covariance(c) for c in C)
    mc = np.sqrt(np.diag(np.cov(E.T)))
    censi = np.sqrt(np.diag(C.mean(axis=0)))
    assert np.all(np.abs(censi / mc - 1.0) < 0.25), (censi, mc)


def test_censi_matches_monte_carlo_with_model_tolerance() -> None:
    E, C = _mc(1.0, 150, 2)
    mc = np.sqrt(np.diag(np.cov(E.T)))
    censi = np.sqrt(np.diag(C.mean(axis=0)))
    assert np.all(np.abs(censi / mc - 1.0) < 0.25), (censi, mc)
    # ignoring the shared tolerance would be far too optimistic
    E0, C0 = _mc(0.0, 30, 3)
    assert np.sqrt(C0.mean(axis=0)[2, 2]) < 0.7 * mc[2]


def test_nees_on_simulated_worn_pallets() -> None:
    """NEES of the reported covariance (Censi, eq. 3.14, with the beam-footprint term and
    the θ floor ``theta_floor_deg`` for the wear the first-order form misses, fitted on
    seeds 111–114 by benchmarks/laser_cov_fit.py — not on this set) against the ground truth:
    the mean over a seeded random set of poses must lie inside the χ² 95 % band. The
    simulator's beam divergence, mixed pixels at edges, bearing noise and block wear are
    all on; without the footprint term the same set is optimistic (laser_method.md)."""
    rng = np.random.default_rng(11)
    cfg = LaserConfig()
    errs, covs = [], []
    for i in range(120):
        d, lat, yaw = rng.uniform(1.5, 4.0), rng.uniform(-0.4, 0.4), rng.uniform(-25, 25)
        sc = pallet_in_front(rng, d, lat, yaw, worn=1.0)
        scans, truth = laser_pose_scans(sc, Pose2(), (1, 3, 5)[i % 3], rng)
        acc = [x for x in identify_prepared(prepare(scans, cfg), PROFILE, cfg) if x.accepted]
        if acc:
            e = acc[0].pose - truth[0]
            e[2] = wrap_angle(e[2])
            errs.append(e)
            covs.append(acc[0].covariance)
    E, C = np.array(errs), np.array(covs)
    assert len(E) >= 100
    ok, mean, band = nees_consistent(E, C)
    assert ok, (mean, band)
    # the footprint term is the fix: leaving it out makes the same set optimistic
    cfg_nofp = cfg.with_(beam_divergence_deg=0.0)
    rng = np.random.default_rng(11)
    errs, covs = [], []
    for i in range(120):
        d, lat, yaw = rng.uniform(1.5, 4.0), rng.uniform(-0.4, 0.4), rng.uniform(-25, 25)
        sc = pallet_in_front(rng, d, lat, yaw, worn=1.0)
        scans, truth = laser_pose_scans(sc, Pose2(), (1, 3, 5)[i % 3], rng)
        acc = [x for x in identify_prepared(prepare(scans, cfg_nofp), PROFILE, cfg_nofp)
               if x.accepted]
        if acc:
            e = acc[0].pose - truth[0]
            e[2] = wrap_angle(e[2])
            errs.append(e)
            covs.append(acc[0].covariance)
    _, mean0, band0 = nees_consistent(np.array(errs), np.array(covs))
    assert mean0 > band0[1] and mean0 > mean, (mean0, mean, band0)
    # leaving the wear tolerance out of cov(z) would claim far too small a covariance (and
    # the residual gate then rejects the pallet: the tolerance is part of the error)
    cfg0 = cfg.with_(tolerance_scale=0.0)
    sc = pallet_in_front(np.random.default_rng(1), 2.5, 0.2, 10.0)
    scans, truth = laser_pose_scans(sc, Pose2(), 5, np.random.default_rng(2))
    prep = prepare(scans, cfg)
    d0 = [x for x in identify_prepared(prep, PROFILE, cfg0) if np.all(np.isfinite(x.covariance))]
    d1 = [x for x in identify_prepared(prep, PROFILE, cfg) if x.accepted]
    assert d0 and d1
    assert np.trace(d0[0].covariance) < 0.5 * np.trace(d1[0].covariance)


def test_wear_scale_multiplies_only_the_block_tolerance_part() -> None:
    mdl = pallet_model(PROFILE)
    pose = np.array([2.5, 0.3, 0.3])
    phi, rho, _ = model_scan(pose, np.random.default_rng(5))
    ok = np.abs(rho - 2.8) < 1.2
    sr, sp = np.full(ok.sum(), 0.01), np.full(ok.sum(), np.deg2rad(0.05))
    m = match(rho[ok], phi[ok], sr, sp, pose, mdl, 0.2, 3.5, 8, corner=0.01)
    args = (m.hits, m.variance, sr[m.coupled], sp[m.coupled], mdl)
    c_s, c_w = censi_covariance(*args, parts=True)
    assert is_covariance(c_s) and is_covariance(c_w)
    assert np.allclose(censi_covariance(*args), c_s + c_w)
    assert np.allclose(censi_covariance(*args, wear_scale=1.3), c_s + 1.3 * c_w)
    # the block tolerance dominates θ for a worn pallet: most of σθ² is the wear part
    assert c_w[2, 2] > c_s[2, 2]


def test_reported_covariance_is_censi_plus_the_theta_floor() -> None:
    """What leaves the identifier is C_s + k C_w plus (σ_θ0 · tolerance_scale)² on θ alone —
    a rotation about the face centre, the pose's origin — and nothing else."""
    sc = pallet_in_front(np.random.default_rng(3), 2.0, -0.2, 12.0, worn=1.0)
    scans, _ = laser_pose_scans(sc, Pose2(), 3, np.random.default_rng(4))
    prep = prepare(scans, LaserConfig())
    for cfg in (LaserConfig(), LaserConfig().with_(theta_floor_deg=0.5, wear_cov_scale=1.3),
                LaserConfig().with_(tolerance_scale=0.5)):
        d = [x for x in identify_prepared(prep, PROFILE, cfg) if x.accepted]
        assert d, cfg
        c_s, c_w = d[0].cov_parts
        extra = d[0].covariance - (c_s + cfg.wear_cov_scale * c_w)
        want = np.zeros((3, 3))  # a wear effect: it scales with the modelled wear
        want[2, 2] = (np.deg2rad(cfg.theta_floor_deg) * cfg.tolerance_scale) ** 2
        assert np.allclose(extra, want, rtol=1e-9, atol=1e-15), extra
