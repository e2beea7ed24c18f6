"""Triplet search and the frontal check."""

from __future__ import annotations

import math

import numpy as np

from forksight.geometry import Pose2
from forksight.profiles import pallet_profile
from forksight.sim.scene import PalletInstance, Scene
from services.laser.candidates import Candidate, find_triplets, frontal_check
from services.laser.config import LaserConfig

PROF = pallet_profile("epal")


def _segs(centres_y, widths, x=2.0, tilt=0.0):
    c, s = math.cos(tilt), math.sin(tilt)
    C = np.array([[x - s * y, c * y] for y in centres_y])
    U = np.tile([[-s, c]], (len(centres_y), 1))
    L = np.asarray(widths, dtype=float)
    return {"C": C, "U": U, "L": L, "N": np.full(len(L), 8), "spacing": np.full(len(L), 0.01),
            "cos_inc": np.ones(len(L))}


def test_face_triplet_found_in_column_order() -> None:
    sa = _segs([-0.35, 0.0, 0.35, 1.2], [0.095, 0.14, 0.095, 0.14])
    t = find_triplets(sa, PROF, LaserConfig())
    assert t.tolist() == [[0, 1, 2]]


def test_wrong_spacing_misalignment_or_lengths_give_no_triplet() -> None:
    cfg = LaserConfig()
    assert len(find_triplets(_segs([-0.30, 0.0, 0.30], [0.095, 0.14, 0.095]), PROF, cfg)) == 0
    assert len(find_triplets(_segs([-0.35, 0.0, 0.35], [0.095, 0.06, 0.095]), PROF, cfg)) == 0
    sa = _segs([-0.35, 0.0, 0.35], [0.095, 0.14, 0.095])
    sa["C"][2, 0] += 0.08  # third block 8 cm off the line: ~13° kink
    assert len(find_triplets(sa, PROF, cfg)) == 0
    sa = _segs([-0.35, 0.0, 0.35], [0.095, 0.14, 0.095])
    sa["U"][1] = [1.0, 0.0]  # a side face, perpendicular to the face line
    assert len(find_triplets(sa, PROF, cfg)) == 0


def test_tilted_face_still_found() -> None:
    sa = _segs([-0.35, 0.0, 0.35], [0.1, 0.145, 0.1], tilt=math.radians(25))
    assert len(find_triplets(sa, PROF, LaserConfig())) == 1


def test_frontal_check_rejects_second_row_candidate() -> None:
    front = Candidate(np.array([2.0, 0.1, 0.05]), (0, 1, 2), np.arange(3))
    row1 = Pose2(2.0, 0.1, 0.05).compose(Pose2(0.5275, 0.0, 0.0))
    behind = Candidate(row1.as_array(), (3, 4, 5), np.arange(3))
    other = Candidate(np.array([2.0, 1.5, 0.0]), (6, 7, 8), np.arange(3))
    kept = frontal_check([behind, front, other], PROF, LaserConfig())
    assert [k.segments for k in kept] == [(0, 1, 2), (6, 7, 8)]


def test_pallet_with_pallet_behind_is_identified_at_its_front(rng=None) -> None:
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from helpers import laser_pose_scans

    from services.laser.identifier import identify_prepared
    from services.laser.preprocess import prepare

    rng = np.random.default_rng(5)
    cfg = LaserConfig()
    for yaw in (-20.0, 0.0, 20.0):
        sc = Scene()
        th = math.radians(yaw)
        p = Pose2(2.5, 0.0, th)
        sc.add_pallet(PalletInstance("front", p, worn=1.0), rng)
        sc.add_pallet(PalletInstance("back", p.compose(Pose2(1.3, 0.0, 0.0)), worn=1.0), rng)
        scans, truth = laser_pose_scans(sc, Pose2(), 3, rng)
        acc = [d for d in identify_prepared(prepare(scans, cfg), PROF, cfg) if d.accepted]
        assert acc, yaw
        for d in acc:  # the front pallet, or the back one — never a row in between
            err = np.min(np.hypot(*(d.pose[:2] - truth[:, :2]).T))
            assert err < 0.05, (yaw, d.pose, truth)


def test_direction_tolerance_widens_with_segment_noise_but_never_admits_a_side() -> None:
    cfg = LaserConfig()
    sa = _segs([-0.35, 0.0, 0.35], [0.095, 0.14, 0.095])
    a = math.radians(45)  # an outer block's segment 45° off the face line
    sa["U"][0] = [math.sin(a), math.cos(a)]
    sa["dir_sigma"] = np.zeros(3)
    assert len(find_triplets(sa, PROF, cfg)) == 0  # precise segment: 45° is real
    # 6 points over 7 cm at 1.2 cm: σ = 0.012 √(12/6) / 0.07 ≈ 14°, tolerance 3.5 σ ≈ 49°
    sa["dir_sigma"] = np.array([0.012 * math.sqrt(12 / 6) / 0.07, 0.0, 0.0])
    assert len(find_triplets(sa, PROF, cfg)) == 1
    sa["U"][0] = [1.0, 0.0]  # a side face (90°) with any noise
    sa["dir_sigma"] = np.array([10.0, 0.0, 0.0])
    assert len(find_triplets(sa, PROF, cfg)) == 0
