"""Silhouette bearings of the face blocks: analytic Jacobians, observation of the steps
in a scan, and the lateral position they give in frontal views."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from forksight.geometry import Pose2
from forksight.uncertainty import numerical_jacobian
from services.laser.config import LaserConfig
from services.laser.identifier import identify_prepared, silhouette_fn
from services.laser.model import pallet_model
from services.laser.preprocess import prepare
from services.laser.silhouette import corner_bearing

sys.path.insert(0, str(Path(__file__).parent))
from helpers import PROFILE, laser_pose_scans, pallet_in_front  # noqa: E402

MDL = pallet_model(PROFILE)
POSE = np.array([2.8, 0.2, 0.25])
BLK = np.array([0, 0, 1, 2, 4, 8])
SGN = np.array([[-1, -1], [-1, 1], [1, 1], [-1, 1], [1, -1], [1, 1]], dtype=float)


def test_corner_bearing_pose_jacobian_matches_numerical() -> None:
    _, dp, _ = corner_bearing(POSE, MDL, BLK, SGN)
    J = numerical_jacobian(lambda x: corner_bearing(x, MDL, BLK, SGN)[0], POSE,
                           angle_outputs=range(len(BLK)))
    assert np.allclose(J, dp, atol=1e-7)


def test_corner_bearing_tolerance_jacobian_matches_numerical() -> None:
    _, _, dq = corner_bearing(POSE, MDL, BLK, SGN)
    J = numerical_jacobian(lambda q: corner_bearing(POSE, MDL, BLK, SGN, q)[0],
                           MDL.blocks.ravel(), angle_outputs=range(len(BLK)))
    Ja = np.zeros_like(J)
    for i, b in enumerate(BLK):
        Ja[i, 4 * b:4 * b + 4] = dq[i]
    assert np.allclose(J, Ja, atol=1e-7)


def test_steps_of_a_frontal_pallet_are_observed_near_the_true_corners() -> None:
    cfg = LaserConfig()
    rng = np.random.default_rng(3)
    sc = pallet_in_front(rng, 3.0, 0.0, 0.0, worn=0.0)
    scans, truth = laser_pose_scans(sc, Pose2(), 5, rng)
    prep = prepare(scans, cfg)
    sil = silhouette_fn(prep, MDL, cfg)(truth[0])
    assert len(sil) >= 4  # of the 6 (both sides of three blocks); a mixed pixel may hide one
    phi_true = corner_bearing(truth[0], MDL, sil.block, sil.sign)[0]
    z = (sil.phi_obs - phi_true) / np.sqrt(sil.var)
    assert np.all(np.abs(z) < 3.0), z


def test_silhouettes_make_far_frontal_pallets_observable_laterally() -> None:
    """Straight ahead at 3 m the face is three collinear segments: the ranges alone leave
    the lateral position to the few grazing side-face returns; with the silhouettes the
    reported σy is smaller (the block wear, ±0.5 cm in position, stays) and honest;
    without them it is larger (or the pallet lost)."""
    cfg = LaserConfig()
    off = cfg.with_(silhouettes=False)
    sy_on, sy_off, err = [], [], []
    for k in range(6):
        rng = np.random.default_rng(60 + k)
        sc = pallet_in_front(rng, 3.0, 0.0, 0.0, worn=1.0)
        scans, truth = laser_pose_scans(sc, Pose2(), 5, rng)
        prep = prepare(scans, cfg)
        d_on = [d for d in identify_prepared(prep, PROFILE, cfg) if d.accepted]
        if not d_on:
            continue
        sy_on.append(math.sqrt(d_on[0].covariance[1, 1]))
        err.append(d_on[0].pose[1] - truth[0][1])
        d_off = [d for d in identify_prepared(prep, PROFILE, off)
                 if np.all(np.isfinite(d.covariance))]
        sy_off.append(math.sqrt(d_off[0].covariance[1, 1]) if d_off else np.inf)
    assert len(sy_on) >= 5
    assert np.median(sy_on) < 0.85 * np.median(sy_off), (sy_on, sy_off)
    assert np.mean(np.square(err)) < 9.0 * np.mean(np.square(sy_on))


def test_lean_corner_bearing_equals_the_full_one() -> None:
    from services.laser.silhouette import corner_bearing_pose, corner_points

    phi, dp, _ = corner_bearing(POSE, MDL, BLK, SGN)
    phi2, dp2 = corner_bearing_pose(POSE, corner_points(MDL, BLK, SGN))
    assert np.allclose(phi, phi2) and np.allclose(dp, dp2)
