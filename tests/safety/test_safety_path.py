"""Clothoid approach path and swept-footprint check."""

from __future__ import annotations

import numpy as np
from pyclothoids import SolveG2

from forksight.geometry import Pose2
from forksight.profiles import fork_profile
from services.safety.path import check_forkable, footprint_hits, plan_path

FORK = fork_profile()


def test_path_is_g2_and_ends_with_the_straight_entry():
    goal = Pose2(3.0, 0.6, 0.25)
    p = plan_path(Pose2(), goal, entry_length=1.2, step=0.05)
    assert p.ok
    np.testing.assert_allclose(p.poses[0], [0, 0, 0], atol=1e-9)
    np.testing.assert_allclose(p.poses[p.n_approach - 1], goal.as_array(), atol=1e-3)
    ent = p.poses[p.n_approach - 1 :]
    np.testing.assert_allclose(ent[:, 2], goal.theta, atol=1e-3)
    d = ent[-1, :2] - ent[0, :2]
    assert abs(np.hypot(*d) - 1.2) < 1e-9
    assert abs(np.arctan2(d[1], d[0]) - goal.theta) < 1e-9
    # our sampled poses lie on pyclothoids' own curves (positions at equal arc length)
    c = SolveG2(0, 0, 0, 0, goal.x, goal.y, goal.theta, 0)
    s = np.linspace(0, c[0].length, 7)
    ref = np.array([[c[0].X(v), c[0].Y(v)] for v in s])
    first = p.poses[: len(p.poses)]
    dist = np.min(
        np.hypot(ref[:, None, 0] - first[None, :, 0], ref[:, None, 1] - first[None, :, 1]), 1
    )
    assert dist.max() < 0.05 / 2 + 1e-3
    # curvature continuous: zero at both ends, segments join
    ks = [(k0, k0 + kd * L) for _, _, _, k0, kd, L in p.segments]
    assert abs(ks[0][0]) < 1e-9 and abs(ks[-1][1]) < 1e-6
    for a, b in zip(ks, ks[1:], strict=False):
        assert abs(a[1] - b[0]) < 1e-6


def test_footprint_hits_points_inside_rectangles_only():
    rects = np.array([[0.0, -0.5, 1.0, 0.5]])
    poses = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, np.pi / 2]])
    pts = np.array([[0.5, 0.0], [1.5, 0.0], [2.0, 0.8], [2.6, 0.5]])
    np.testing.assert_array_equal(
        footprint_hits(poses, pts, rects, 0.0), [True, False, True, False]
    )


def test_forkable_and_blocked():
    goal = Pose2(2.5, 0.0, 0.0)
    p = plan_path(Pose2(), goal, entry_length=1.2)
    assert check_forkable(p, np.zeros((0, 2)), FORK).forkable
    # a point beside the path but within the body width
    r = check_forkable(p, np.array([[1.5, 0.3]]), FORK)
    assert not r.forkable and len(r.hit_points) == 1
    # pallet face points at the face beside the tines are fine, one in a tine's strip is not
    face_x = goal.x + 1.25
    face = np.array([[face_x, y] for y in (-0.35, -0.30, -0.0725, 0.0, 0.0725, 0.30, 0.35)])
    assert check_forkable(p, face, FORK).forkable
    r = check_forkable(p, np.vstack([face, [face_x + 0.3, 0.18], [face_x + 0.3, 0.2]]), FORK)
    assert not r.forkable and any("fork-entry" in s for s in r.reasons)
    # a sharp turn exceeds the curvature limit
    p2 = plan_path(Pose2(), Pose2(0.6, 1.2, np.pi / 2), 0.0)
    r = check_forkable(p2, np.zeros((0, 2)), FORK, max_curvature=1.0)
    assert not r.forkable and any("curvature" in s for s in r.reasons)
