"""End-to-end identifier on simulated scans: poses, several pallets, empty scans and
pallet-like distractors."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from forksight.geometry import Pose2, wrap_angle
from forksight.messages import LaserIdentification
from forksight.sim import builders
from forksight.sim.scene import PalletInstance, Scene
from services.laser.config import LaserConfig
from services.laser.identifier import identify

sys.path.insert(0, str(Path(__file__).parent))
from helpers import PROFILE, laser_pose_scans, pallet_in_front  # noqa: E402


def _close(ident: LaserIdentification, truth: np.ndarray) -> bool:
    return (math.hypot(ident.x - truth[0], ident.y - truth[1]) < 0.05
            and abs(wrap_angle(ident.theta - truth[2])) < math.radians(3))


@pytest.mark.parametrize("d,lat,yaw,n", [(1.6, 0.0, 0.0, 1), (2.5, 0.4, 20.0, 3),
                                         (3.5, -0.5, -30.0, 5), (4.5, 0.3, 10.0, 5)])
def test_pallet_identified_with_covariance(d, lat, yaw, n) -> None:
    rng = np.random.default_rng(int(10 * d))
    sc = pallet_in_front(rng, d, lat, yaw)
    scans, truth = laser_pose_scans(sc, Pose2(), n, rng)
    ids = identify(scans, PROFILE)
    assert len(ids) == 1
    assert _close(ids[0], truth[0]), (ids[0].pose, truth)
    C = ids[0].cov
    assert np.all(np.linalg.eigvalsh(C) > 0) and np.allclose(C, C.T)
    assert ids[0].quality.coupled_ratio >= LaserConfig().min_coupled_ratio
    assert ids[0].scan_ids == [s.id for s in scans]
    assert ids[0].frame_id == "laser" and ids[0].profile == "epal"


def test_two_pallets_in_one_scan_are_both_reported() -> None:
    rng = np.random.default_rng(4)
    sc = Scene()
    sc.add_pallet(PalletInstance("a", Pose2(2.5, -0.7, 0.1), worn=1.0), rng)
    sc.add_pallet(PalletInstance("b", Pose2(3.0, 0.9, -0.1), worn=1.0), rng)
    scans, truth = laser_pose_scans(sc, Pose2(), 3, rng)
    ids = identify(scans, PROFILE)
    assert len(ids) == 2
    for t in truth:
        assert any(_close(i, t) for i in ids)


def test_empty_and_cluttered_scans_without_pallets_give_nothing() -> None:
    rng = np.random.default_rng(7)
    sc = Scene()
    assert identify(laser_pose_scans(sc, Pose2(), 1, rng)[0], PROFILE) == []
    sc.add_box((4.0, 0.0, 1.0), (0.2, 8.0, 2.0), 0.0, "wall", "wall")
    builders.add_shelf(sc, rng, Pose2(2.0, -0.6, 0.0), legs=3, spacing=0.35, leg_width=0.1)
    builders.add_box_row(sc, rng, Pose2(2.2, 0.9, 0.2), count=3, spacing=0.35)
    builders.add_fence(sc, rng, Pose2(3.0, 0.0, 0.0), posts=4, spacing=0.35, post_width=0.12)
    for n in (1, 3, 5):
        assert identify(laser_pose_scans(sc, Pose2(), n, rng)[0], PROFILE) == []


@pytest.mark.parametrize("yaw", [-20.0, 15.0])
def test_aligned_loose_blocks_seen_at_an_angle_are_rejected(yaw) -> None:
    """Three EPAL blocks 35 cm apart: the face is a pallet's, the rows behind are missing;
    seen at an angle the model predicts rear blocks through the openings and finds none."""
    rng = np.random.default_rng(8)
    sc = Scene()
    builders.add_loose_blocks(sc, rng, Pose2(2.5, 0.2, math.radians(yaw)), count=3,
                              spacing=0.35, aligned=True)
    sc.add_box((5.0, 0.0, 1.0), (0.2, 8.0, 2.0), 0.0, "wall", "wall")
    for n in (1, 5):
        assert identify(laser_pose_scans(sc, Pose2(), n, rng)[0], PROFILE) == []


def test_raised_pallet_above_the_scan_plane_is_missed_not_mistaken() -> None:
    rng = np.random.default_rng(9)
    sc = Scene()
    p = PalletInstance("p", Pose2(2.5, 0.0, 0.0), worn=1.0, base_z=0.08)
    sc.add_pallet(p, rng)
    builders.add_plate(sc, p)
    for n in (1, 3):
        assert identify(laser_pose_scans(sc, Pose2(), n, rng)[0], PROFILE) == []


def test_profile_dimensions_come_from_the_profile() -> None:
    from forksight.profiles import pallet_profile

    rng = np.random.default_rng(12)
    sc = Scene()
    sc.add_pallet(PalletInstance("p", Pose2(2.5, 0.1, 0.1), profile="epal2", worn=0.5), rng)
    scans, truth = laser_pose_scans(sc, Pose2(), 3, rng)
    ids2 = identify(scans, pallet_profile("epal2"))
    assert len(ids2) == 1 and _close(ids2[0], truth[0])
    assert identify(scans, PROFILE) == []  # an EPAL model does not fit a 1000 mm face
