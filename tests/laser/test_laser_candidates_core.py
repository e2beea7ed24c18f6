"""The pre-match scan check (``no_pallet_fits``): block cores, pass-through returns, and
that a real pallet near its candidate pose is never rejected while a pallet's front row
alone (nothing behind it) is."""

from __future__ import annotations

import math

import numpy as np

from forksight.geometry import Pose2
from forksight.profiles import pallet_profile
from forksight.sim.scene import Scene
from services.laser.candidates import _beams, block_cores, core_through, no_pallet_fits
from services.laser.config import LaserConfig
from services.laser.preprocess import prepare

from .helpers import laser_pose_scans, pallet_in_front

PROF = pallet_profile("epal")
CFG = LaserConfig()


def test_cores_lie_inside_every_worn_block_of_every_pose_in_their_cell() -> None:
    rng = np.random.default_rng(5)
    shift, lat, turn = CFG.core_check_shift, 0.02, math.radians(1.0)
    big = math.radians(CFG.core_check_turn_deg)
    cores = block_cores(PROF, shift, lat, turn, big + turn / 2)
    tol = PROF.tolerance
    R = np.asarray(PROF.block_footprints())
    corners = np.stack([cores[:, [0, 2, 2, 0]], cores[:, [1, 1, 3, 3]]], axis=2)  # (B, 4, 2)
    for _ in range(400):
        # a worn pallet (sizes ± tol, placement ± position) anywhere in the cell
        size = -np.ones((len(R), 2)) * [tol.block_depth, tol.block_width]  # worn thinnest
        move = rng.choice([-1.0, 1.0], (len(R), 2)) * tol.position
        lo = R[:, :2] - size / 2 + move
        hi = R[:, 2:] + size / 2 + move
        # the pallet in the frame of a cell turned by up to the check's range: the
        # candidate-frame residual shift (x up to shift, y up to half a step) turns with
        # the cell, and the pallet turns by up to half a step against the cell
        # (the extremes of every range: where a core would first poke out)
        cell = rng.choice([-big, big]) * rng.uniform(0.9, 1.0)
        r = rng.choice([-1.0, 1.0], 2) * [shift, lat / 2]
        t = Pose2(0.0, 0.0, -cell).transform_points(r)[0]
        true = Pose2(t[0], t[1], rng.choice([-1.0, 1.0]) * turn / 2)
        p = true.inverse().transform_points(corners.reshape(-1, 2))
        p = p.reshape(corners.shape)
        inside = (p >= lo[:, None, :] - 1e-12) & (p <= hi[:, None, :] + 1e-12)
        assert inside.all()
    # and a margin too small for the cell would not hold
    loose = block_cores(PROF, 0.0, 0.0, 0.0)
    assert np.all(loose[:, 2] - loose[:, 0] > cores[:, 2] - cores[:, 0])


def test_a_return_beyond_a_core_counts_and_one_on_the_block_does_not() -> None:
    pose = np.array([2.0, 0.0, 0.0])  # face 2 m ahead, squarely
    cores = block_cores(PROF, 0.0, 0.0, 0.0)[4:5]  # row 1, middle block core
    face = 2.0 + PROF.row_centers_x[1] - PROF.row_depths[1] / 2  # the block's front face
    entry = 2.0 + cores[0, 0]
    pts = np.array([[face, -0.002], [entry + 0.02, 0.0], [entry + 2.0, 0.001]])
    bm = _beams(pts, pose, PROF, 0.0)
    n = core_through(bm, cores, np.zeros(1), np.zeros(1), 0.03, 0.0)
    assert n.tolist() == [1]  # only the return 2 m behind the block, not those within tol
    # the same beams against a core moved 30 cm aside: none enters it
    side = cores + np.array([0.0, 0.3, 0.0, 0.3])
    assert core_through(bm, side, np.zeros(1), np.zeros(1), 0.03, 0.0).tolist() == [0]


def _front_row_only(rng: np.random.Generator, d: float, yaw: float) -> Scene:
    """The three face blocks of an EPAL and nothing behind them but a wall."""
    sc = Scene()
    pose = Pose2(d, 0.0, yaw)
    for yc, w in zip(PROF.column_centers_y, PROF.column_widths, strict=True):
        c = pose.transform_points([PROF.row_centers_x[0], yc])[0]
        sc.add_box((c[0], c[1], 0.061), (0.145, w, 0.078), yaw, "loose_block", "blocks")
    sc.add_box((d + 3.0, 0.0, 1.0), (0.2, 8.0, 2.0), 0.0, "wall", "wall")
    return sc


def test_real_pallets_near_their_pose_are_kept_and_a_bare_front_row_is_not() -> None:
    rng = np.random.default_rng(11)
    kept = rejected = 0
    n = 24
    for _ in range(n):
        d = rng.uniform(1.6, 3.8)
        yaw = math.radians(rng.uniform(-30, 30))
        lat = rng.uniform(-0.4, 0.4)
        # a worn pallet; the candidate pose anywhere within the check's margins of truth
        scans, truth = laser_pose_scans(pallet_in_front(rng, d, lat, math.degrees(yaw)),
                                        Pose2(0, 0, 0), 1, rng)
        prep = prepare(scans, CFG)
        sig = float(np.median(prep.sigma_rho))
        off = rng.uniform(-1, 1, 3) * [0.9 * CFG.core_check_shift, 0.9 * CFG.core_check_shift,
                                       math.radians(0.9 * CFG.core_check_turn_deg)]
        cand = Pose2(*truth[0]).compose(Pose2(*off)).as_array()
        kept += not no_pallet_fits(prep.points, sig, cand, PROF, CFG)
        # the same view of the face blocks alone: beams pass where the rear rows stand
        scans, _ = laser_pose_scans(_front_row_only(rng, d, yaw), Pose2(0, -lat, 0), 1, rng)
        prep = prepare(scans, CFG)
        face = Pose2(0, -lat, 0).inverse().compose(Pose2(d, 0.0, yaw)).as_array()
        rejected += no_pallet_fits(prep.points, sig, face, PROF, CFG)
    assert kept == n
    assert rejected >= 3 * n // 4, rejected
    # switched off, nothing is rejected
    off_cfg = CFG.with_(core_check_min_through=0)
    assert not no_pallet_fits(prep.points, sig, face, PROF, off_cfg)
