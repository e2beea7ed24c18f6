"""Rear block rows seen absent (two block rows without a front row) and the second-row
lock-on: the scan of a real pallet at the reported pose would show its last row."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from forksight.geometry import Pose2
from forksight.sim.scene import PalletInstance, Scene
from services.laser.config import LaserConfig
from services.laser.identifier import identify, identify_prepared
from services.laser.preprocess import prepare

sys.path.insert(0, str(Path(__file__).parent))
from helpers import PROFILE, laser_pose_scans  # noqa: E402

# a pose where, before the "rear row absent" gate, the two-row distractor was accepted
# (campaign seed 2026's pallet-free scenes: 3.42 m, 5° bearing, 7° yaw)
FACE = Pose2(3.42, 0.31, 0.12)


def _two_rows(face: Pose2) -> Scene:
    """Rows 1 and 2 of an EPAL whose row 1 stands where ``face`` puts a front row."""
    sc = Scene()
    dx = PROFILE.row_centers_x[1] - PROFILE.row_centers_x[0]
    base = face.compose(Pose2(-dx, 0.0, 0.0))
    for r in (1, 2):
        for yc, w in zip(PROFILE.column_centers_y, PROFILE.column_widths, strict=True):
            c = base.transform_points([PROFILE.row_centers_x[r], yc])[0]
            sc.add_box((c[0], c[1], 0.061), (0.145, w, 0.078), face.theta, "loose_block", "d")
    sc.add_box((face.x + 3.0, 0.0, 1.0), (0.2, 8.0, 2.0), 0.0, "wall", "wall")
    return sc


def test_two_block_rows_seen_obliquely_are_never_identified() -> None:
    cfg = LaserConfig()
    for face in (Pose2(3.0, 0.5, 0.35), Pose2(2.5, -0.4, -0.3), Pose2(3.5, 0.2, -0.2)):
        for k, n in enumerate((1, 3, 5, 1, 3, 5)):
            scans, _ = laser_pose_scans(_two_rows(face), Pose2(), n,
                                        np.random.default_rng(30 + k))
            assert identify(scans, PROFILE, cfg) == [], (face, n)


def test_two_block_rows_seen_nearly_frontally_are_mostly_rejected_as_rear_row_absent() -> None:
    """At 2° from frontal the only evidence is a few beams on the last row's sliver seen
    through the openings, within the wear tolerance of its edges: the gate rejects most
    requests (without it all six are accepted); the rest are laser-indistinguishable
    from a worn pallet whose last row hides (laser_method.md) and left to the camera."""
    cfg = LaserConfig()
    n_ident, n_absent = 0, 0
    for k, n in enumerate((1, 3, 5, 1, 3, 5)):
        scans, _ = laser_pose_scans(_two_rows(FACE), Pose2(), n, np.random.default_rng(30 + k))
        dets = identify_prepared(prepare(scans, cfg), PROFILE, cfg)
        n_ident += sum(d.accepted for d in dets)
        n_absent += sum("rear row absent" in d.reasons for d in dets)
    assert n_absent >= 4 and n_ident <= 2, (n_absent, n_ident)


def test_real_pallet_at_the_same_pose_shows_its_rear_rows() -> None:
    cfg = LaserConfig()
    found, near = 0, 0
    for k, n in enumerate((1, 3, 5, 1, 3, 5)):
        rng = np.random.default_rng(40 + k)
        sc = Scene()
        sc.add_pallet(PalletInstance("p", FACE, worn=1.0), rng)
        sc.add_box((FACE.x + 3.0, 0.0, 1.0), (0.2, 8.0, 2.0), 0.0, "wall", "wall")
        scans, truth = laser_pose_scans(sc, Pose2(), n, rng)
        for d in identify_prepared(prepare(scans, cfg), PROFILE, cfg):
            if math.hypot(*(d.pose[:2] - truth[0][:2])) < 0.05 and "rear_rows_absent" in d.quality:
                near += 1
                assert d.quality["rear_rows_absent"] == 0, d.quality
                found += d.accepted
    assert near >= 4 and found >= 3


def test_pallet_is_never_reported_at_its_second_row() -> None:
    """Pallets seen through their openings from many angles: every accepted pose is the
    face, none 0.53 m deeper (the second row)."""
    cfg = LaserConfig()
    rng = np.random.default_rng(50)
    for i in range(24):
        d, lat, yaw = rng.uniform(1.6, 4.5), rng.uniform(-0.6, 0.6), rng.uniform(-30, 30)
        sc = Scene()
        sc.add_pallet(PalletInstance("p", Pose2(d, lat, math.radians(yaw)), worn=1.0), rng)
        scans, truth = laser_pose_scans(sc, Pose2(), (1, 3, 5)[i % 3], rng)
        for ident in identify(scans, PROFILE, cfg):
            assert math.hypot(ident.x - truth[0][0], ident.y - truth[0][1]) < 0.05


def _rear_absent(prep, pose: np.ndarray) -> int:
    from services.laser.identifier import rear_rows_absent
    from services.laser.matching import cast_with_footprint
    from services.laser.model import pallet_model

    cfg = LaserConfig()
    model = pallet_model(PROFILE, cfg.tolerance_scale)
    h, fpv = cast_with_footprint(prep.all_phi, pose, model,
                                 np.deg2rad(cfg.beam_divergence_deg) / 2, pose_jac=False)
    return rear_rows_absent(prep, pose, model, cfg, 0, prep.all_phi.size, h, fpv)[0]


def _mean(R: np.ndarray) -> np.ndarray:
    n = np.isfinite(R).sum(axis=0)
    return np.where(n > 0, np.where(np.isfinite(R), R, 0.0).sum(axis=0) / np.maximum(n, 1),
                    np.nan)


def test_rear_row_judged_per_scan_not_on_the_mean_of_a_flickering_beam() -> None:
    """At a rear block's edge the bearing noise puts a beam on the block in some scans and
    past it in others; their mean lies far behind the block and looked like a see-through
    (the 5-scan misses of the campaign). Each scan is judged on its own: a row that
    returned in any scan is there, and only beams that passed it in every scan count."""
    from dataclasses import replace

    from services.laser.matching import ray_cast_model
    from services.laser.model import pallet_model

    face = Pose2(2.6, 0.4, 0.35)  # oblique: the rear rows show through the openings
    sc = Scene()
    sc.add_pallet(PalletInstance("p", face, worn=0.0), np.random.default_rng(1))
    scans, truth = laser_pose_scans(sc, Pose2(), 5, np.random.default_rng(2))
    cfg = LaserConfig()
    prep = prepare(scans, cfg)
    pose = truth[0]
    assert prep.scan_rho is not None and prep.scan_rho.shape == (5, prep.all_phi.size)
    assert _rear_absent(prep, pose) == 0
    model = pallet_model(PROFILE, cfg.tolerance_scale)
    h = ray_cast_model(prep.all_phi, pose, model, pose_jac=False)
    rear = np.isfinite(h.rho) & (model.block[np.maximum(h.edge, 0)] >= model.n_columns)
    assert rear.sum() >= 4
    flicker = prep.scan_rho.copy()
    flicker[:2, rear] += 3.0  # two of five scans step past every rear-row beam
    p2 = replace(prep, scan_rho=flicker, all_rho=_mean(flicker))
    assert _rear_absent(p2, pose) == 0  # per scan: the rows returned, they are there
    assert _rear_absent(replace(p2, scan_rho=None), pose) >= 1  # the mean alone: "absent"
    gone = prep.scan_rho.copy()
    gone[:, rear] += 3.0  # every scan passes: the rows really are absent
    p3 = replace(prep, scan_rho=gone, all_rho=_mean(gone))
    assert _rear_absent(p3, pose) >= 1
