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
    """NEES of the reported (pure Censi) covariance against the simulator's ground truth.

    The simulator has effects the closed form does not model (mixed pixels, beam footprint
    at grazing incidence, nonlinearity of the side-face hits): measured mean NEES is ≈ 4
    for 3 dof, i.e. the σ are ~15 % optimistic (docs/qualification/laser.md). This test
    pins that level — it fails if the covariance becomes more than 1.5× optimistic in
    variance, or pessimistic — and the χ² band is reported, not silently assumed."""
    rng = np.random.default_rng(11)
    cfg = LaserConfig()
    errs, covs = [], []
    for i in range(60):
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
    assert len(E) >= 50
    ok, mean, band = nees_consistent(E, C)
    assert 0.7 * band[0] <= mean <= 1.5 * 3.0, (mean, band)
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
