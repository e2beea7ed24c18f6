"""Approach path and swept-footprint check: is the pallet *forkable* (thesis §6.1, Fig. 3.50)?

The path is continuous in curvature (three clothoids, G2 Hermite via pyclothoids — the
thesis's planner uses clothoids too, Kelly & Nagy 2003) from the vehicle pose to the
reference pose, then the straight fork-entry segment every pick must end with (Fig. 6.1).
The vehicle footprint (body + tines) swept along it must contain no scan point.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pyclothoids import SolveG2

from forksight.geometry import Pose2, wrap_angle
from forksight.profiles import ForkProfile

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Footprint:
    """Vehicle outline in the vehicle frame (origin at the fork root, forks along +x)."""

    body_length: float = 1.0  # behind the fork root
    body_width: float = 0.9

    def rectangles(self, fork: ForkProfile, tines: bool = True) -> Array:
        """(R, 4) [x0, y0, x1, y1] rectangles: body, then the two tines."""
        r = [[-self.body_length, -self.body_width / 2, 0.0, self.body_width / 2]]
        if tines:
            for c in fork.tine_centers_y():
                r.append([0.0, c - fork.tine_width / 2, fork.tine_length, c + fork.tine_width / 2])
        return np.asarray(r)


@dataclass
class ApproachPath:
    poses: Array  # (S, 3) vehicle frame, approach then fork entry
    n_approach: int  # the first n poses are the clothoid part
    length: float
    max_curvature: float
    segments: list[tuple[float, ...]] = field(default_factory=list)  # clothoid parameters
    ok: bool = True
    reason: str | None = None


def plan_path(
    start: Pose2, goal: Pose2, entry_length: float = 0.0, step: float = 0.05
) -> ApproachPath:
    """G2 clothoid path start → goal (zero curvature at both ends), then a straight segment of
    ``entry_length`` along the goal heading."""
    poses: list[Array] = []
    segs: list[tuple[float, ...]] = []
    kmax = 0.0
    length = 0.0
    dist = float(np.hypot(goal.x - start.x, goal.y - start.y))
    if dist > 1e-3 or abs(wrap_angle(goal.theta - start.theta)) > 1e-4:
        try:
            clothoids = SolveG2(start.x, start.y, start.theta, 0.0, goal.x, goal.y, goal.theta, 0.0)
        except Exception as exc:  # noqa: BLE001 — the solver reports failures as exceptions
            return ApproachPath(
                np.array([start.as_array()]),
                1,
                0.0,
                np.inf,
                ok=False,
                reason=f"clothoid solver failed: {exc}",
            )
        for c in clothoids:
            x0, y0, t0, k0, kd, s_len = c.Parameters
            segs.append((x0, y0, t0, k0, kd, s_len))
            poses.append(_sample_clothoid(x0, y0, t0, k0, kd, s_len, step)[:-1])
            kmax = max(kmax, abs(k0), abs(k0 + kd * s_len))
            length += s_len
        last = clothoids[-1]
        end = np.array([last.XEnd, last.YEnd, last.ThetaEnd])
        poses.append(end[None])
        if np.hypot(end[0] - goal.x, end[1] - goal.y) > 1e-3:
            return ApproachPath(
                np.vstack(poses),
                len(np.vstack(poses)),
                length,
                kmax,
                segs,
                ok=False,
                reason="clothoid path misses the reference pose",
            )
    else:
        poses.append(start.as_array()[None])
    approach = np.vstack(poses)
    approach[:, 2] = wrap_angle(approach[:, 2])
    n_app = len(approach)
    if entry_length > 0:
        n = max(2, int(np.ceil(entry_length / step)) + 1)
        s = np.linspace(0.0, entry_length, n)[1:]
        c, sn = np.cos(goal.theta), np.sin(goal.theta)
        entry = np.column_stack([goal.x + s * c, goal.y + s * sn, np.full_like(s, goal.theta)])
        approach = np.vstack([approach, entry])
        length += entry_length
    return ApproachPath(approach, n_app, length, kmax, segs)


def _sample_clothoid(
    x0: float,
    y0: float,
    t0: float,
    k0: float,
    kd: float,
    s_len: float,
    step: float,
    fine: float = 0.005,
) -> Array:
    """Poses every ``step`` along a clothoid: θ(s) = t0 + k0·s + kd·s²/2 exactly, x, y by
    cumulative trapezoidal integration of (cos θ, sin θ) on a 5 mm grid (error ≪ 1 µm)."""
    n_f = max(2, int(np.ceil(s_len / fine)) + 1)
    s = np.linspace(0.0, s_len, n_f)
    th = t0 + k0 * s + 0.5 * kd * s * s
    ds = np.diff(s)
    x = x0 + np.r_[0.0, np.cumsum(0.5 * (np.cos(th[1:]) + np.cos(th[:-1])) * ds)]
    y = y0 + np.r_[0.0, np.cumsum(0.5 * (np.sin(th[1:]) + np.sin(th[:-1])) * ds)]
    n = max(2, int(np.ceil(s_len / step)) + 1)
    idx = np.round(np.linspace(0, n_f - 1, n)).astype(int)
    return np.column_stack([x[idx], y[idx], th[idx]])


def footprint_hits(poses: ArrayLike, points: ArrayLike, rects: ArrayLike, margin: float) -> Array:
    """(N,) True for points inside any inflated rectangle at any pose (vehicle frame)."""
    P = np.atleast_2d(np.asarray(poses, dtype=float))
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(pts) == 0 or len(P) == 0:
        return np.zeros(len(pts), dtype=bool)
    R = np.asarray(rects, dtype=float)
    c, s = np.cos(P[:, 2]), np.sin(P[:, 2])
    dx = pts[None, :, 0] - P[:, None, 0]
    dy = pts[None, :, 1] - P[:, None, 1]
    lx = c[:, None] * dx + s[:, None] * dy  # (S, N) in each pose's frame
    ly = -s[:, None] * dx + c[:, None] * dy
    hit = np.zeros(len(pts), dtype=bool)
    for x0, y0, x1, y1 in R:
        inside = (
            (lx >= x0 - margin) & (lx <= x1 + margin) & (ly >= y0 - margin) & (ly <= y1 + margin)
        )
        hit |= inside.any(axis=0)
    return hit


@dataclass
class ForkableResult:
    forkable: bool
    reasons: list[str]
    path: ApproachPath
    hit_points: Array  # (K, 2) vehicle frame


def check_forkable(
    path: ApproachPath,
    points_vehicle: ArrayLike,
    fork: ForkProfile,
    footprint: Footprint = Footprint(),
    approach_margin: float = 0.05,
    tine_margin: float = 0.02,
    entry_margin: float = 0.005,
    max_curvature: float = 2.0,
    min_entry_points: int = 2,
) -> ForkableResult:
    """Swept-footprint check. Approach: body inflated by ``approach_margin``, tines by
    ``tine_margin``. Entry:
    tines barely inflated (their uncertainty is the safety probability's job) — any return
    inside them means the opening is obstructed; the body must stay clear too."""
    reasons: list[str] = []
    pts = np.asarray(points_vehicle, dtype=float).reshape(-1, 2)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if not path.ok:
        reasons.append(path.reason or "no path")
    if path.max_curvature > max_curvature:
        reasons.append(
            f"path curvature {path.max_curvature:.2f} 1/m exceeds {max_curvature:.2f} 1/m:"
            " too close or too far off the pallet axis to align, back off and re-identify"
        )
    app = path.poses[: path.n_approach]
    pts = _near(pts, path.poses, footprint, fork, approach_margin + 0.5)
    half_step = _max_step(app) / 2
    rects = footprint.rectangles(fork)
    # body with the full margin; the thin, low tines with a small one (they come within
    # standoff − tine length of the face at the end of the approach)
    h_app = footprint_hits(app, pts, rects[:1], approach_margin + half_step)
    h_app |= footprint_hits(app, pts, rects[1:], tine_margin + half_step)
    # the entry is a straight motion along the vehicle axis: its swept area is the footprint
    # stretched by the entry length, checked exactly at the reference pose
    goal = path.poses[path.n_approach - 1]
    travel = float(np.hypot(*(path.poses[-1, :2] - goal[:2])))
    tines = footprint.rectangles(fork)[1:].copy()
    tines[:, 2] += travel
    # body: sides keep the approach margin, its front may come within entry_margin of the
    # face (the carriage stops ``clearance`` before it by design)
    bx0, by0, _, by1 = footprint.rectangles(fork, tines=False)[0]
    m = approach_margin
    body = np.array([[bx0 - m, by0 - m, travel + entry_margin, by1 + m]])
    h_ent = footprint_hits(goal, pts, tines, entry_margin)
    h_body = footprint_hits(goal, pts, body, 0.0)
    if h_app.any():
        reasons.append(f"{int(h_app.sum())} scan points inside the footprint swept on the approach")
    if int(h_ent.sum()) >= min_entry_points:
        reasons.append(f"{int(h_ent.sum())} scan points inside the tines' fork-entry sweep")
    else:  # a lone return at a block edge is a mixed pixel, not an obstruction
        h_ent[:] = False
    if h_body.any():
        reasons.append(f"{int(h_body.sum())} scan points in front of the body at full insertion")
    return ForkableResult(not reasons, reasons, path, pts[h_app | h_ent | h_body])


def _near(pts: Array, poses: Array, footprint: Footprint, fork: ForkProfile, pad: float) -> Array:
    """Drop points that no footprint along the path can reach (keeps the check fast)."""
    reach = np.hypot(max(footprint.body_length, fork.tine_length), footprint.body_width / 2) + pad
    lo = poses[:, :2].min(axis=0) - reach
    hi = poses[:, :2].max(axis=0) + reach
    return pts[np.all((pts >= lo) & (pts <= hi), axis=1)]


def _max_step(poses: Array) -> float:
    if len(poses) < 2:
        return 0.0
    return float(np.hypot(*np.diff(poses[:, :2], axis=0).T).max())
