"""Fusion qualification campaign (issue 6): confirmation rate in the thesis envelope
(1.5–4 m, ±15°, §5.3.2) and confirmed false positives with distractors that fool one sensor,
with laser–camera asynchrony up to 100 ms while moving at up to 1 m/s.

Two tiers, reported separately and never mixed up:

* **rendered** — full simulation: ray-cast scan → the real laser identifier, rendered image →
  the real camera identifier, odometry with noise, the camera mounting perturbed from the
  nominal calibration by its stated covariance. Expensive (~2–5 s a scene). Its measured
  error / detection / false-positive statistics are saved as *pools*.
* **statistical** — many scenes where the identifiers' outputs are *drawn* from those pools
  (laser pose errors with their reported covariances, camera peak errors, detection rates by
  distance, false-positive covariances), placed on physically separated objects: each scene
  has pallets plus laser-fooling and camera-fooling objects on the floor (every one of them
  fools its sensor — the worst case), a per-vehicle calibration error drawn from the
  calibration covariance, and the same motion/asynchrony. Without pools, documented
  *assumed* statistics are used and the report says so.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from calibration.file import Calibration, default_calibration, load_calibration
from forksight.formats import CameraIntrinsics
from forksight.geometry import Pose2, wrap_angle
from forksight.messages import (
    CameraIdentification,
    FusedIdentification,
    LaserIdentification,
    is_moving,
)
from forksight.uncertainty import nees_consistent
from services.fusion.fuse import (
    FusionConfig,
    expected_face_width_px,
    face_in_view,
    fuse,
    reference_height,
)
from services.fusion.sync import Motion, arc_motion, beam_time_offset
from services.fusion.synthetic import camera_id, floor_point, laser_id, true_pixel

DIST_BINS = (1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.01)
T0 = 1_767_225_600 * 1_000_000_000
DEPLOY_YAML = Path(__file__).resolve().parents[2] / "deploy" / "agv.yaml"
# what the deployed fusion service uses: the calibration pipeline's output for the simulated rig
DEPLOYED_CALIBRATION = DEPLOY_YAML.parent / "calibration" / "agv0.yaml"
# How far a vehicle's true camera mount differs from the drawing (x y z, roll pitch yaw of
# Rig.camera_xyzrpy): the renderer's truth. Fixed, so cached renders stay valid whatever
# calibration covariance the campaign believes.
MOUNT_SIGMA = np.array([0.004, 0.004, 0.004, *np.deg2rad([0.2, 0.2, 0.2])])
# services/laser/service.py: the vehicle counts as moving when |v| or |ω| of the odometry
# exceeds messages.MOVING_EPS (messages.is_moving); then it identifies from the newest scan
# alone (merging scans swept while moving would smear the shape), otherwise from the last
# `laser.scans` scans (thesis §3.3)
MOTION_STATES = ("stationary", "moving")


def deployed_stationary_scans(path: Path = DEPLOY_YAML) -> int:
    """``laser.scans`` of the deployment file — what the laser service averages while the
    vehicle stands still (thesis §5.4: it stops to acquire). 3 when the file is absent."""
    from forksight.bus.config import load_config

    if not path.is_file():
        return 3  # = deploy/agv.yaml of Dec 13 2026
    return max(1, int(load_config(path)["laser"]["scans"]))


def deployed_n_scans(v: float, omega: float, stationary_scans: int) -> int:
    """How many consecutive scans the deployed laser service identifies from."""
    return 1 if is_moving(v, omega) else max(1, int(stationary_scans))


@dataclass(frozen=True)
class CampaignConfig:
    seed: int = 0
    scenes: int = 10_000  # statistical tier
    rendered: int = 0  # rendered tier (real identifiers on rendered scenes)
    envelope_dist: tuple[float, float] = (1.5, 4.0)
    envelope_yaw_deg: float = 15.0
    distance: tuple[float, float] = (1.0, 6.0)  # where pallets are placed
    yaw_deg: tuple[float, float] = (-30.0, 30.0)
    bearing_deg: tuple[float, float] = (-15.0, 15.0)
    v_max: float = 1.0  # m/s
    omega_max: float = 0.3  # rad/s
    async_max_s: float = 0.1
    moving_fraction: float = 0.7
    match_pos_m: float = 0.15  # a laser pose this close to a true pallet is that pallet
    match_yaw_deg: float = 10.0
    scenes_per_vehicle: int = 100  # statistical tier: one calibration error per vehicle
    clearance_m: float = 0.8  # distractor objects' centres at least this far from others
    separation_trials: int = 400  # per separation in the separation study
    # scans identified per request while stationary (deployed laser service; moving: 1)
    stationary_scans: int = field(default_factory=deployed_stationary_scans)
    # a pallet whose fork face is hidden from the laser beyond this share (by a pallet or
    # object in front of it in the scan plane) is outside the envelope, reported apart:
    # the camera's own visibility rule (forksight.sim.camera: occluded ≤ 0.3)
    laser_occlusion_max: float = 0.3


# --------------------------------------------------------------------------- evaluation


@dataclass
class Tally:
    scenes: int = 0
    pallets: int = 0
    in_envelope: int = 0
    in_envelope_out_of_view: int = 0
    in_envelope_laser_hidden: int = 0  # camera sees the face, the laser's view is blocked
    env_laser_hidden_confirmed: int = 0
    env_confirmed: int = 0
    env_laser_found: int = 0
    env_confirmed_given_laser: int = 0
    env_both_found: int = 0
    env_confirmed_given_both: int = 0
    confirmed: int = 0
    confirmed_false: int = 0
    refused_async: int = 0
    laser_fp: int = 0
    camera_fp: int = 0
    by_dist: dict[str, list[int]] = field(default_factory=dict)  # bin → [n, laser, confirmed]
    true_pair_mhd: list[float] = field(default_factory=list)  # eq. 5.9 of the TRUE pair
    true_pair_yaw_deg: list[float] = field(default_factory=list)  # … its pallet's |θ|
    true_pair_env: list[bool] = field(default_factory=list)  # … inside the envelope
    true_min_mhd: list[float] = field(default_factory=list)  # true laser → nearest camera
    false_pair_min_mhd: list[float] = field(default_factory=list)
    false_examples: list[dict[str, Any]] = field(default_factory=list)
    # why envelope pallets found by both identifiers were not confirmed (reason → count)
    missed_given_both: dict[str, int] = field(default_factory=dict)
    # envelope pallets by motion state ("stationary" / "moving") →
    # [in envelope, laser found, confirmed, both found, confirmed given both, camera found]
    by_motion: dict[str, list[int]] = field(default_factory=dict)
    # face-in-view pallets by "state|distance bin" → [n, laser found, confirmed]
    by_motion_dist: dict[str, list[int]] = field(default_factory=dict)

    def add(self, other: Tally) -> None:
        for k, v in asdict(other).items():
            if isinstance(v, int):
                setattr(self, k, getattr(self, k) + v)
        for k, v in other.by_dist.items():
            acc = self.by_dist.setdefault(k, [0, 0, 0])
            for i in range(3):
                acc[i] += v[i]
        self.true_pair_mhd += other.true_pair_mhd
        self.true_pair_yaw_deg += other.true_pair_yaw_deg
        self.true_pair_env += other.true_pair_env
        self.true_min_mhd += other.true_min_mhd
        self.false_pair_min_mhd += other.false_pair_min_mhd
        self.false_examples += other.false_examples
        for k, v in other.missed_given_both.items():
            self.missed_given_both[k] = self.missed_given_both.get(k, 0) + v
        for mine, theirs, width in ((self.by_motion, other.by_motion, 6),
                                    (self.by_motion_dist, other.by_motion_dist, 3)):
            for k, v in theirs.items():
                acc = mine.setdefault(k, [0] * width)
                for i in range(width):
                    acc[i] += v[i]

    def summary(self) -> dict[str, Any]:
        q = np.asarray(self.true_min_mhd)
        tp = np.asarray(self.true_pair_mhd)
        yaw = np.asarray(self.true_pair_yaw_deg)
        env = np.asarray(self.true_pair_env, bool)
        bins = {k: {"pallets": v[0], "laser_found": v[1], "confirmed": v[2],
                    "confirmed_ratio": v[2] / v[0] if v[0] else None}
                for k, v in sorted(self.by_dist.items())}
        motion = {}
        for state in MOTION_STATES:
            n, lf, c, nb, cb, cf = self.by_motion.get(state, [0] * 6)
            motion[state] = {
                "pallets_in_envelope": n, "confirmed": c,
                "confirmed_ratio": c / n if n else None, "confirmed_ratio_ci95": wilson(c, n),
                "laser_found_ratio": lf / n if n else None,
                "camera_found_ratio": cf / n if n else None,
                # where the envelope misses are: neither / laser only / camera only missed
                "missed": {"laser_and_camera": n - lf - cf + nb, "laser_only": cf - nb,
                           "camera_only": lf - nb, "fusion_given_both": nb - cb},
                "confirmed_ratio_given_laser": c / lf if lf else None,
                "both_found": nb, "confirmed_ratio_given_both": cb / nb if nb else None,
                "by_distance": {
                    k.split("|")[1]: {"pallets": v[0], "laser_found": v[1], "confirmed": v[2],
                                      "confirmed_ratio": v[2] / v[0] if v[0] else None}
                    for k, v in sorted(self.by_motion_dist.items())
                    if k.split("|")[0] == state}}
        return {
            "scenes": self.scenes,
            "pallets": self.pallets,
            "pallets_in_envelope": self.in_envelope,
            "envelope_out_of_view_excluded": self.in_envelope_out_of_view,
            "envelope_laser_hidden_excluded": self.in_envelope_laser_hidden,
            "envelope_laser_hidden_confirmed": self.env_laser_hidden_confirmed,
            "confirmed_ratio": self.env_confirmed / self.in_envelope if self.in_envelope else None,
            "confirmed_ratio_ci95": wilson(self.env_confirmed, self.in_envelope),
            "confirmed_ratio_stationary": motion["stationary"]["confirmed_ratio"],
            "confirmed_ratio_stationary_ci95": motion["stationary"]["confirmed_ratio_ci95"],
            "pallets_in_envelope_stationary": motion["stationary"]["pallets_in_envelope"],
            "confirmed_ratio_moving": motion["moving"]["confirmed_ratio"],
            "confirmed_ratio_moving_ci95": motion["moving"]["confirmed_ratio_ci95"],
            "pallets_in_envelope_moving": motion["moving"]["pallets_in_envelope"],
            "by_motion": motion,
            "laser_found_ratio": (self.env_laser_found / self.in_envelope
                                  if self.in_envelope else None),
            "confirmed_ratio_given_laser": (self.env_confirmed_given_laser / self.env_laser_found
                                            if self.env_laser_found else None),
            "both_found": self.env_both_found,
            "confirmed_ratio_given_both": (self.env_confirmed_given_both / self.env_both_found
                                           if self.env_both_found else None),
            "confirmed_ratio_given_both_ci95": wilson(self.env_confirmed_given_both,
                                                      self.env_both_found),
            "confirmed": self.confirmed,
            "confirmed_false": self.confirmed_false,
            "laser_false_positives": self.laser_fp,
            "camera_false_positives": self.camera_fp,
            "refused_asynchrony": self.refused_async,
            # eq. 5.9 distance from each true laser pallet to its nearest camera id
            "true_laser_min_mahalanobis": ({"n": int(q.size), "median": float(np.median(q)),
                                       "p95": float(np.quantile(q, 0.95)),
                                       "share_below_3": float(np.mean(q < 3.0))}
                                      if q.size else None),
            # eq. 5.9 between a true laser pallet and the camera identification OF THAT
            # pallet: χ² with 2 dof when every injected error is inside the covariances
            # (median 1.177, 98.89 % below 3)
            "true_pair_mahalanobis": _d_stats(tp),
            # … split by the pallet's |θ| and by the envelope: where the sum is too small
            "true_pair_mahalanobis_by_yaw": {
                f"{a}-{b}": _d_stats(tp[(yaw >= a) & (yaw < b)])
                for a, b in ((0, 15), (15, 22), (22, 30), (30, 90))},
            "true_pair_mahalanobis_in_envelope": _d_stats(tp[env]),
            "by_distance": bins,
            "false_examples": self.false_examples[:10],
            "missed_given_both": dict(sorted(self.missed_given_both.items())),
        }


def wilson(k: int, n: int, level: float = 0.95) -> list[float] | None:
    """Wilson score interval of a binomial proportion k/n (None when n = 0)."""
    if n <= 0:
        return None
    from scipy.stats import binomtest

    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=level, method="wilson")
    return [float(ci.low), float(ci.high)]


def _bin(d: float) -> str:
    i = int(np.clip(np.searchsorted(DIST_BINS, d, side="right") - 1, 0, len(DIST_BINS) - 2))
    return f"{DIST_BINS[i]:.1f}-{min(DIST_BINS[i + 1], 6.0):.1f}"


def _match_truth(pose: np.ndarray, truth: np.ndarray, cc: CampaignConfig) -> int:
    if len(truth) == 0:
        return -1
    d = np.hypot(truth[:, 0] - pose[0], truth[:, 1] - pose[1])
    dth = np.abs(wrap_angle(truth[:, 2] - pose[2]))
    ok = (d < cc.match_pos_m) & (dth < np.deg2rad(cc.match_yaw_deg))
    return int(np.argmin(np.where(ok, d, np.inf))) if ok.any() else -1


def _d_stats(tp: np.ndarray) -> dict[str, Any] | None:
    """Eq. 5.9 distances of true pairs: χ² with 2 dof when every injected error is inside
    the covariances (median 1.177, 98.89 % below 3, mean d² 2)."""
    if not tp.size:
        return None
    return {"n": int(tp.size), "median": float(np.median(tp)),
            "p95": float(np.quantile(tp, 0.95)), "share_below_3": float(np.mean(tp < 3.0)),
            "mean_d2": float(np.mean(tp**2))}


def _pair_mhd(f: FusedIdentification, cam: CameraIdentification) -> float | None:
    """Eq. 5.9 between a fused laser projection and a given camera identification."""
    if f.projected is None or f.projected_covariance is None:
        return None
    e = np.asarray(cam.peak, dtype=float) - np.asarray(f.projected, dtype=float)
    S = np.asarray(f.projected_covariance, dtype=float) + np.asarray(cam.covariance, dtype=float)
    return float(np.sqrt(max(float(e @ np.linalg.solve(S, e)), 0.0)))


def evaluate(fused: list[FusedIdentification], truth: np.ndarray, in_view: np.ndarray,
             cc: CampaignConfig, tag: str = "", cam_found: np.ndarray | None = None,
             true_cams: list[CameraIdentification | None] | None = None,
             moving: bool | None = None, laser_hidden: np.ndarray | None = None) -> Tally:
    """Score one scene: truth poses (n, 3) in the laser frame at the laser stamp;
    ``cam_found`` marks truths the camera identifier found (to isolate the fusion) and
    ``true_cams`` gives that camera identification, for the true-pair eq. 5.9 statistic;
    ``moving`` files the envelope pallets under the vehicle's motion state;
    ``laser_hidden`` marks pallets whose face the laser cannot see (counted apart)."""
    t = Tally(scenes=1, pallets=len(truth))
    state = None if moving is None else MOTION_STATES[int(bool(moving))]
    owner = [_match_truth(f.laser.pose, truth, cc) for f in fused]
    lo, hi = cc.envelope_dist
    tp = np.asarray(truth, dtype=float).reshape(-1, 3)
    dist = np.hypot(tp[:, 0], tp[:, 1])
    in_env = (dist >= lo) & (dist <= hi) & (np.abs(tp[:, 2]) <= np.deg2rad(cc.envelope_yaw_deg))
    for f, k in zip(fused, owner, strict=True):
        if k < 0:
            t.laser_fp += 1
            if f.mahalanobis is not None:
                t.false_pair_min_mhd.append(float(f.mahalanobis))
        if f.reason and f.reason.startswith("asynchrony"):
            t.refused_async += 1
        elif k >= 0 and f.visible:
            if f.mahalanobis is not None:  # a real pallet: its nearest camera distribution
                t.true_min_mhd.append(float(f.mahalanobis))
            cam = true_cams[k] if true_cams is not None else None
            d = _pair_mhd(f, cam) if cam is not None else None
            if d is not None:
                t.true_pair_mhd.append(d)
                t.true_pair_yaw_deg.append(float(abs(np.degrees(truth[k][2]))))
                t.true_pair_env.append(bool(in_env[k]))
        if f.confirmed:
            t.confirmed += 1
            if k < 0:
                t.confirmed_false += 1
                t.false_examples.append({"scene": tag, "laser": [f.laser.x, f.laser.y,
                                         f.laser.theta], "mahalanobis": f.mahalanobis})
    for i in range(len(tp)):
        d = float(dist[i])
        env = bool(in_env[i])
        mine = [j for j, k in enumerate(owner) if k == i]
        found = bool(mine)
        conf = any(fused[j].confirmed for j in mine)
        if in_view[i] and laser_hidden is not None and laser_hidden[i]:
            t.in_envelope_laser_hidden += int(env)
            t.env_laser_hidden_confirmed += int(env and conf)
            continue
        if in_view[i]:
            b = t.by_dist.setdefault(_bin(d), [0, 0, 0])
            b[0] += 1
            b[1] += found
            b[2] += conf
            if state is not None:
                b = t.by_motion_dist.setdefault(f"{state}|{_bin(d)}", [0, 0, 0])
                b[0] += 1
                b[1] += found
                b[2] += conf
        if env and not in_view[i]:
            t.in_envelope_out_of_view += 1
        if env and in_view[i]:
            t.in_envelope += 1
            t.env_laser_found += found
            t.env_confirmed += conf
            t.env_confirmed_given_laser += conf and found
            both = cam_found is not None and found and bool(cam_found[i])
            if state is not None:
                m = t.by_motion.setdefault(state, [0] * 6)
                m[0] += 1
                m[1] += found
                m[2] += conf
                m[3] += both
                m[4] += both and conf
                m[5] += cam_found is not None and bool(cam_found[i])
            if cam_found is not None and found and cam_found[i]:
                t.env_both_found += 1
                t.env_confirmed_given_both += conf
                if not conf:
                    why = (fused[mine[0]].reason or "?").split(":")[0].split(" (")[0]
                    t.missed_given_both[why] = t.missed_given_both.get(why, 0) + 1
    return t


def _draw_motion(rng: np.random.Generator, cc: CampaignConfig) -> tuple[float, float, float]:
    moving = rng.random() < cc.moving_fraction
    v = float(rng.uniform(0.0, cc.v_max)) if moving else 0.0
    w = float(rng.uniform(-cc.omega_max, cc.omega_max)) if moving else 0.0
    return v, w, float(rng.uniform(-cc.async_max_s, cc.async_max_s))


def _odometry(v: float, w: float, rng: np.random.Generator, fc: FusionConfig) -> Motion:
    """What the odometry reports: the true twist plus noise of the stated size."""
    m = Motion.from_odometry(_Odo(v, w), fc.sigma_v, fc.sigma_omega, fc.sigma_dt)
    sv, sw = np.sqrt(np.diag(m.cov)[:2])
    return Motion(v + float(rng.normal(0, sv)), w + float(rng.normal(0, sw)), m.cov)


@dataclass
class _Odo:
    v: float
    omega: float


def at_camera(poses: np.ndarray, vl: Pose2, v: float, w: float, dt: float) -> np.ndarray:
    """True pallet poses in the laser frame at the camera instant."""
    M = arc_motion(v, w, dt)[0]
    L = vl.inverse().compose(M.inverse().compose(vl))
    return np.array([L.compose(Pose2.from_array(p)).as_array() for p in poses]).reshape(-1, 3)


def at_beam_time(poses: np.ndarray, vl: Pose2, v: float, w: float,
                 laser: str = "sick_s3000") -> np.ndarray:
    """True poses (laser frame at the scan stamp) in the laser frame at the instant each
    pallet's own beams fired — what a single-scan identification measures (§5.4)."""
    from forksight.sim.laser import laser_model

    m = laser_model(laser)
    P = np.asarray(poses, dtype=float).reshape(-1, 3)
    tb = beam_time_offset(P[:, :2], float(m.start_angle), float(m.period_s))
    return np.array([at_camera(p[None, :], vl, v, w, float(t))[0]
                     for p, t in zip(P, tb, strict=True)]).reshape(-1, 3)


# --------------------------------------------------------------------------- pools


ASSUMED = {
    "laser_sigma": [0.012, 0.015, math.radians(1.0)],
    "laser_recall": 0.95,
    "camera_sigma_px": 4.0,
    "camera_recall": 0.95,
    "camera_width_ratio_log_sigma": 0.08,
    "note": "assumed statistics: no rendered-tier pools were available",
}


@dataclass
class Pools:
    """Measured identifier statistics (rendered tier) or the assumed fallback.

    Laser entries carry the number of scans they were identified from (last element): the
    deployed service averages ``laser.scans`` scans while stationary and uses one while
    moving, and the two differ in recall and error, so the statistical tier draws each
    scene's laser outputs from the entries of its own scan count."""

    # (distance, pose error, covariance, n_scans)
    laser_tp: list[tuple[float, list[float], list[list[float]], int]] = field(
        default_factory=list)
    laser_recall: list[tuple[float, float, bool, int]] = field(default_factory=list)
    laser_fp: list[tuple[list[float], list[list[float]], int]] = field(default_factory=list)
    # (distance, peak error px, covariance, box width / predicted face width)
    # (distance, peak error px, covariance, box width / predicted face width, yaw)
    camera_tp: list[tuple[float, list[float], list[list[float]], float, float]] = field(
        default_factory=list)
    camera_recall: list[tuple[float, bool, float]] = field(default_factory=list)  # (d, found, yaw)
    camera_fp: list[tuple[list[float], list[list[float]], list[float]]] = field(
        default_factory=list)  # (peak, covariance, bbox)
    scenes: int = 0
    source: str = "assumed"
    # recall is drawn per distance bin AND yaw class (|yaw| up to this, or beyond): recall
    # falls with the yaw, and the envelope (|yaw| ≤ 15°) must not inherit the 15–30° misses
    yaw_split_deg: float = 15.0

    def __post_init__(self) -> None:
        self._memo: dict[tuple, Any] = {}

    def _memo_get(self, key: tuple, build: Callable[[], Any]) -> Any:
        """Selections by (state, distance bin) are rebuilt only when the pools grow: the
        statistical tier draws from thousands of entries ~20 times a scene."""
        sig = (key, len(self.laser_tp), len(self.laser_recall), len(self.laser_fp),
               len(self.camera_tp), len(self.camera_recall), len(self.camera_fp))
        if sig not in self._memo:
            self._memo[sig] = build()
        return self._memo[sig]

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(asdict(self)))

    @staticmethod
    def load(path: Path) -> Pools:
        d = json.loads(path.read_text())
        # pools written before the scan count was recorded: every rendered scene then was
        # captured and identified from ONE scan
        for key, width in (("laser_tp", 4), ("laser_recall", 4), ("laser_fp", 3)):
            d[key] = [list(it) + [1] * (width - len(it)) for it in d.get(key, [])]
        # camera entries written before the yaw was recorded: yaw unknown (every class)
        for key, width in (("camera_recall", 3), ("camera_tp", 5)):
            d[key] = [list(it) + [float("nan")] * (width - len(it)) for it in d.get(key, [])]
        return Pools(**d)

    def _inner(self, yaw: float) -> bool:
        """The yaw class: |yaw| ≤ yaw_split_deg (the envelope's) or beyond."""
        return abs(yaw) <= math.radians(self.yaw_split_deg)

    def _same_yaw(self, items: list, yaw: float, min_n: int = 8) -> list:
        """(yaw, …) entries of ``yaw``'s class (unknown yaws count in every class); all of
        them when that class has fewer than ``min_n``."""
        inner = self._inner(yaw)
        same = [it for it in items if not np.isfinite(it[0]) or self._inner(it[0]) == inner]
        return same if len(same) >= min_n else items

    def _by_bin(self, items: list, d: float, min_n: int = 8) -> list:
        b = _bin(d)
        same = [it for it in items if _bin(it[0]) == b]
        return same if len(same) >= min_n else items

    @staticmethod
    def _of_scans(items: list, n_scans: int | None, min_n: int = 20) -> list:
        """The entries identified from ``n_scans`` scans; all of them (mixed) when there are
        fewer than ``min_n`` of that count (``laser_pool_use`` reports when that happens)."""
        if n_scans is None:
            return items
        same = [it for it in items if int(it[-1]) == int(n_scans)]
        return same if len(same) >= min_n else items

    def laser_pool_use(self, n_scans: int) -> dict[str, Any]:
        """Which laser entries a scene identified from ``n_scans`` scans draws from."""
        tp = [it for it in self.laser_tp if int(it[-1]) == n_scans]
        rc = [it for it in self.laser_recall if int(it[-1]) == n_scans]
        return {"true": len(tp), "recall_samples": len(rc),
                "recall": float(np.mean([it[2] for it in rc])) if rc else None,
                "errors_from": f"n_scans={n_scans}" if len(tp) >= 20 else "all (mixed)",
                "recall_from": f"n_scans={n_scans}" if len(rc) >= 20 else "all (mixed)"}

    def laser_error(self, d: float, rng: np.random.Generator, n_scans: int | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
        if len(self.laser_tp) >= 20:
            items = self._memo_get(("laser_tp", n_scans, _bin(d)), lambda: self._by_bin(
                self._of_scans(self.laser_tp, n_scans), d))
            it = items[int(rng.integers(len(items)))]
            return np.asarray(it[1]), np.asarray(it[2])
        C = np.diag(np.asarray(ASSUMED["laser_sigma"]) ** 2) * (0.5 + 0.5 * d / 3.0)
        return rng.multivariate_normal(np.zeros(3), C), C

    def laser_p_detect(self, d: float, yaw: float, n_scans: int | None = None) -> float:
        if len(self.laser_recall) >= 20:
            def build() -> float:
                yawed = [(it[1], it[0], it[2]) for it in self._of_scans(
                    self.laser_recall, n_scans) if abs(it[1]) <= math.radians(30.0)]
                items = [(a, c) for _, a, c in self._same_yaw(yawed, yaw)]
                return float(np.mean([c for _, c in self._by_bin(items, d)]))

            return self._memo_get(("laser_recall", n_scans, _bin(d), self._inner(yaw)), build)
        return float(ASSUMED["laser_recall"])

    def recorded_laser_fp(self, rng: np.random.Generator, n_scans: int | None = None
                          ) -> tuple[list[float], list[list[float]]] | None:
        """One recorded false positive of the real laser identifier (same scan count when
        there are any)."""
        src = self._memo_get(("laser_fp", n_scans), lambda: [
            it for it in self.laser_fp if n_scans is None or int(it[-1]) == n_scans]
            or self.laser_fp)
        if not src:
            return None
        it = src[int(rng.integers(len(src)))]
        return it[0], it[1]

    def camera_error(self, d: float, rng: np.random.Generator, yaw: float = 0.0
                     ) -> tuple[np.ndarray, np.ndarray, float]:
        """Peak error, its covariance and the box-width ratio of one measured detection
        (same distance bin and yaw class: the peak error grows with the yaw)."""
        if len(self.camera_tp) >= 20:
            def build() -> list:
                yawed = [(it[4] if len(it) > 4 else float("nan"), it) for it in self.camera_tp]
                return self._by_bin([it for _, it in self._same_yaw(yawed, yaw)], d)

            items = self._memo_get(("camera_tp", _bin(d), self._inner(yaw)), build)
            it = items[int(rng.integers(len(items)))]
            return np.asarray(it[1]), np.asarray(it[2]), float(it[3])
        C = np.eye(2) * float(ASSUMED["camera_sigma_px"]) ** 2
        r = float(np.exp(rng.normal(0.0, float(ASSUMED["camera_width_ratio_log_sigma"]))))
        return rng.multivariate_normal(np.zeros(2), C), C, r

    def width_ratios(self) -> np.ndarray:
        return np.array([it[3] for it in self.camera_tp if np.isfinite(it[3])], dtype=float)

    def size_gate(self) -> tuple[float, float]:
        """(size_ratio, size_gate) fitted on the measured true detections: the median
        ratio and 1.25 × the 99.5 % quantile of |ln(r / median)| (floor 0.15)."""
        r = self.width_ratios()
        if r.size < 20:
            return 1.0, 0.3
        med = float(np.median(r))
        q = float(np.quantile(np.abs(np.log(r / med)), 0.995))
        return med, max(0.15, 1.25 * q)

    def camera_p_detect(self, d: float, yaw: float = 0.0) -> float:
        if len(self.camera_recall) >= 20:
            def build() -> float:
                yawed = [(it[2], it[0], it[1]) for it in self.camera_recall]
                items = [(a, c) for _, a, c in self._same_yaw(yawed, yaw)]
                return float(np.mean([c for _, c in self._by_bin(items, d)]))

            return self._memo_get(("camera_recall", _bin(d), self._inner(yaw)), build)
        return float(ASSUMED["camera_recall"])

    def fp_laser_cov(self, rng: np.random.Generator) -> np.ndarray:
        src = self._memo_get(("laser_fp_cov",), lambda: [it[1] for it in self.laser_fp]
                             or [it[2] for it in self.laser_tp])
        if src:
            return np.asarray(src[int(rng.integers(len(src)))])
        return np.diag(np.asarray(ASSUMED["laser_sigma"]) ** 2)

    def fp_camera_cov(self, rng: np.random.Generator) -> np.ndarray:
        src = self._memo_get(("camera_fp_cov",), lambda: [it[1] for it in self.camera_fp]
                             or [it[2] for it in self.camera_tp])
        if src:
            return np.asarray(src[int(rng.integers(len(src)))])
        return np.eye(2) * float(ASSUMED["camera_sigma_px"]) ** 2


# --------------------------------------------------------------------------- statistical


def campaign_calibration(path: Path | None = DEPLOYED_CALIBRATION) -> Calibration:
    """The rig's nominal mounting with the uncertainty the calibration pipeline reports for
    it: the full 6×6 laser→camera covariance and the intrinsics' σ of ``path`` (the deployed
    file: 16 board pairs, consistent over 50 seeds in docs/calibration/consistency.md).

    None → ``default_calibration()``'s stand-in, 0.2° and 4 mm per axis, uncorrelated. That
    stand-in projects to about twice the pipeline's pixel σ in front of the vehicle: the
    pipeline's rotation and translation errors are correlated the way a board held 1.2–2.8 m
    ahead constrains them, so points where pallets stand are projected well.
    """
    cal = default_calibration()
    if path is None:
        return cal
    dep = load_calibration(path)
    intr = replace(cal.intrinsics, K_std=dep.intrinsics.K_std, D_std=dep.intrinsics.D_std)
    return replace(cal, laser_T_camera_cov=dep.laser_T_camera_cov, intrinsics=intr,
                   source={**cal.source, "covariance": str(path)})


def believed_calibration(cal: Calibration, true_camera_xyzrpy: np.ndarray,
                         rng: np.random.Generator) -> Calibration:
    """What a vehicle whose true camera mount is ``true_camera_xyzrpy`` (Rig convention)
    believes after calibrating it: the truth plus an error drawn from ``cal``'s covariance."""
    from forksight.sim.rig import Rig

    true_lc = Rig(camera_xyzrpy=np.asarray(true_camera_xyzrpy, dtype=float)
                  ).laser_T_camera.as_xyzrpy()
    return _perturbed_calibration(replace(cal, laser_T_camera=true_lc), rng)


def _perturbed_calibration(cal: Calibration, rng: np.random.Generator) -> Calibration:
    """A vehicle whose true mounting/optics differ from the file by its stated covariance."""
    xyz = rng.multivariate_normal(cal.laser_T_camera, cal.laser_T_camera_cov)
    intr = cal.intrinsics
    K = intr.K.copy()
    D = np.asarray(intr.D, dtype=float).copy()
    if intr.K_std is not None:
        K[0, 0] += rng.normal(0, intr.K_std[0, 0])
        K[1, 1] += rng.normal(0, intr.K_std[1, 1])
        K[0, 2] += rng.normal(0, intr.K_std[0, 2])
        K[1, 2] += rng.normal(0, intr.K_std[1, 2])
    if intr.D_std is not None:
        D = D + rng.normal(0, 1, D.size) * np.asarray(intr.D_std, dtype=float)[: D.size]
    intr2 = CameraIntrinsics(width=intr.width, height=intr.height, K=K, D=D)
    return replace(cal, laser_T_camera=xyz, intrinsics=intr2)


def _place(rng: np.random.Generator, taken: list[np.ndarray], dist: tuple[float, float],
           bearing_deg: tuple[float, float], yaw_deg: tuple[float, float],
           clearance: float = 1.3) -> np.ndarray | None:
    """A floor object pose in the laser frame, at least ``clearance`` from all others."""
    for _ in range(50):
        d = rng.uniform(*dist)
        b = math.radians(rng.uniform(*bearing_deg))
        p = np.array([d * math.cos(b), d * math.sin(b), math.radians(rng.uniform(*yaw_deg))])
        if all(np.hypot(*(p[:2] - q[:2])) >= clearance for q in taken):
            taken.append(p)
            return p
    return None


def statistical_scene(i: int, cal: Calibration, true_cal: Calibration, pools: Pools,
                      cc: CampaignConfig, fc: FusionConfig) -> Tally:
    rng = np.random.default_rng([cc.seed, 11, i])
    taken: list[np.ndarray] = []
    n_p = int(rng.integers(0, 3))
    truth = [p for p in (_place(rng, taken, cc.distance, cc.bearing_deg, cc.yaw_deg)
                         for _ in range(n_p)) if p is not None]
    truth_a = np.array(truth).reshape(-1, 3)
    # distractors that fool one sensor each, like the scenario generator's (1–8 m, ±50°)
    fool_l = [p for p in (_place(rng, taken, (1.0, 8.0), (-50, 50), (-35, 35), cc.clearance_m)
                          for _ in range(int(rng.integers(1, 3)))) if p is not None]
    v, w, dt = _draw_motion(rng, cc)
    # the deployed laser service: n scans while stationary, one while moving; T0 = the
    # batch stamp (its newest scan), the camera dt after it
    n_scans = deployed_n_scans(v, w, cc.stationary_scans)
    # plus one recorded false positive of the real laser identifier, ≥ 1 m from the pallets;
    # it is a laser-fooling object like the others, so it joins `taken` and the
    # camera-fooling objects keep clearance_m from it (closer, they would be ONE object
    # fooling both sensors — outside the target, as for the recorded camera FP below)
    rec = pools.recorded_laser_fp(rng, n_scans)
    if rec is not None and all(np.hypot(rec[0][0] - q[0], rec[0][1] - q[1]) >= 1.0
                               for q in truth_a):
        taken.append(np.asarray(rec[0], dtype=float))
    else:
        rec = None
    fool_c = [p for p in (_place(rng, taken, (1.0, 8.0), (-50, 50), (-35, 35), cc.clearance_m)
                          for _ in range(int(rng.integers(1, 3)))) if p is not None]
    t_c = T0 + int(round(dt * 1e9))
    vl = true_cal.vehicle_T_laser_pose
    lasers: list[LaserIdentification] = []
    for p in truth_a:
        d = float(np.hypot(p[0], p[1]))
        if rng.random() < pools.laser_p_detect(d, p[2], n_scans):
            e, C = pools.laser_error(d, rng, n_scans)
            # stamped at the scan's first beam, measured when its own beams fired (§5.4)
            lasers.append(laser_id(at_beam_time(p[None, :], vl, v, w, true_cal.laser_model)[0] + e,
                                    C, None, T0))
    for p in fool_l:
        lasers.append(laser_id(at_beam_time(p[None, :], vl, v, w, true_cal.laser_model)[0],
                               pools.fp_laser_cov(rng),
                               None, T0))
    if rec is not None:
        lasers.append(laser_id(rec[0], rec[1], None, T0))
    cams: list[CameraIdentification] = []
    n_cfp = 0
    tc = at_camera(truth_a, vl, v, w, dt)
    in_view = face_in_view(tc, true_cal, fc) if len(tc) else np.zeros(0, dtype=bool)
    cam_found = np.zeros(len(tc), dtype=bool)
    true_cams: list[CameraIdentification | None] = [None] * len(tc)
    for k, (p, vis) in enumerate(zip(tc, in_view, strict=True)):
        d = float(np.hypot(p[0], p[1]))
        if vis and rng.random() < pools.camera_p_detect(d, float(p[2])):
            cam_found[k] = True
            uv, z = true_pixel(true_cal, [p[:2]], reference_height(true_cal, fc))
            e, C, r = pools.camera_error(d, rng, float(p[2]))
            w_exp = float(expected_face_width_px(p[None, :], true_cal, fc)[0])
            r *= w_exp / (true_cal.intrinsics.K[0, 0] * 0.8 / z[0])  # yawed face → narrower
            cams.append(camera_id(uv[0] + e, z[0], true_cal, C, None, t_c, width_ratio=r))
            true_cams[k] = cams[-1]
    fc_a = at_camera(np.array(fool_c).reshape(-1, 3), vl, v, w, dt)
    for p in fc_a:
        uv, z = true_pixel(true_cal, [p[:2]], reference_height(true_cal, fc))
        if z[0] > 0.3 and 0 <= uv[0, 0] < true_cal.intrinsics.width and \
                0 <= uv[0, 1] < true_cal.intrinsics.height:
            C = pools.fp_camera_cov(rng)
            e = rng.multivariate_normal(np.zeros(2), C)
            # a pallet-like object of roughly pallet size: measured ratio × ±20 % (assumed)
            r = pools.camera_error(3.0, rng)[2] * float(np.exp(rng.normal(0.0, 0.2)))
            cams.append(camera_id(uv[0] + e, z[0], true_cal, C, None, t_c, width_ratio=r))
            n_cfp += 1
    if pools.camera_fp:  # plus one recorded false positive of the real camera identifier
        # ... standing (like every distractor) ≥ clearance_m from the pallets and the
        # laser-fooling objects: where its ray meets the face-centre plane. Closer, it would
        # be ONE object fooling both sensors, which is outside the target and which no
        # laser/camera check can tell from a pallet.
        others = np.concatenate([tc[:, :2], at_camera(np.array(
            [li.pose for li in lasers if _match_truth(li.pose, truth_a, cc) < 0]).reshape(-1, 3),
            vl, v, w, dt)[:, :2]])
        z_ref = reference_height(true_cal, fc)
        for _ in range(5):
            peak, C, bb = pools.camera_fp[int(rng.integers(len(pools.camera_fp)))]
            q = floor_point(true_cal, peak, z_ref)
            if q is None or not len(others) or \
                    np.min(np.hypot(*(others - q).T)) >= cc.clearance_m:
                cams.append(CameraIdentification(bbox=tuple(bb), peak=(peak[0], peak[1]),
                                                 covariance=C, score=1.0, accepted=True))
                n_cfp += 1
                break
    fused = fuse(lasers, cams, cal, T0, t_c, odometry=_odometry(v, w, rng, fc), config=fc)
    t = evaluate(fused, truth_a, in_view, cc, tag=f"stat-{i}", cam_found=cam_found,
                 true_cams=true_cams, moving=is_moving(v, w))
    t.camera_fp += n_cfp
    return t


def run_statistical(cc: CampaignConfig, pools: Pools, cal: Calibration, fc: FusionConfig,
                    progress: Callable[[int], None] | None = None) -> Tally:
    total = Tally()
    true_cal = cal
    for i in range(cc.scenes):
        if i % cc.scenes_per_vehicle == 0:
            true_cal = _perturbed_calibration(cal, np.random.default_rng([cc.seed, 12, i]))
        total.add(statistical_scene(i, cal, true_cal, pools, cc, fc))
        if progress and (i + 1) % 500 == 0:
            progress(i + 1)
    return total


def separation_study(cc: CampaignConfig, pools: Pools, cal: Calibration, fc: FusionConfig,
                     seps: tuple[float, ...] = (0.1, 0.2, 0.3, 0.5, 0.8, 1.2)
                     ) -> dict[str, Any]:
    """How far apart must a laser-fooling and a camera-fooling object be for the pair not to
    be confirmed? The camera-fooling object's scan-plane point is placed ``s`` metres from
    the laser false positive in a random floor direction; static vehicle, nominal rig."""
    out = {}
    for s in seps:
        rng = np.random.default_rng([cc.seed, 31, int(s * 1000)])
        conf = 0
        for _ in range(cc.separation_trials):
            d = rng.uniform(1.5, 5.0)
            b = math.radians(rng.uniform(-12, 12))
            p = np.array([d * math.cos(b), d * math.sin(b), math.radians(rng.uniform(-30, 30))])
            a = rng.uniform(0, 2 * math.pi)
            q = p[:2] + s * np.array([math.cos(a), math.sin(a)])
            uv, z = true_pixel(cal, [q], reference_height(cal, fc))
            if z[0] <= 0.3:
                continue
            C = pools.fp_camera_cov(rng)
            r = pools.camera_error(3.0, rng)[2] * float(np.exp(rng.normal(0.0, 0.2)))
            cam = camera_id(uv[0] + rng.multivariate_normal(np.zeros(2), C), z[0], cal, C, None,
                            width_ratio=r)
            f = fuse([laser_id(p, pools.fp_laser_cov(rng), None)], [cam], cal, 0, 0,
                     config=fc)[0]
            conf += f.confirmed
        out[f"{s:.1f}"] = conf / cc.separation_trials
    return {"what": "share of laser-fooling / camera-fooling object pairs confirmed, by the "
                    "floor distance between them (m)", "confirmed_share": out}


# --------------------------------------------------------------------------- rendered


@dataclass
class RenderedRecord:
    """What the identifiers said in one rendered scene, to re-fuse with other configs."""

    lasers: list[LaserIdentification]
    cams: list[CameraIdentification]
    t_l: int
    t_c: int
    motion: Motion
    truth: np.ndarray
    in_view: np.ndarray
    tag: str
    cam_found: np.ndarray
    true_cams: list[CameraIdentification | None] = field(default_factory=list)
    moving: bool | None = None
    n_scans: int = 1
    laser_hidden: np.ndarray | None = None
    cal: Calibration | None = None  # the scene's vehicle calibration (None: the campaign's)

    def evaluate(self, cal: Calibration, cc: CampaignConfig, fc: FusionConfig) -> Tally:
        fused = fuse(self.lasers, self.cams, self.cal or cal, self.t_l, self.t_c,
                     odometry=self.motion, config=fc)
        t = evaluate(fused, self.truth, self.in_view, cc, tag=self.tag, cam_found=self.cam_found,
                     true_cams=self.true_cams or None, moving=self.moving,
                     laser_hidden=self.laser_hidden)
        t.camera_fp += int(sum(c.accepted for c in self.cams)) - int(self.cam_found.sum())
        return t


def _scene_draws(rng: np.random.Generator, cc: CampaignConfig
                 ) -> tuple[float, float, float, np.ndarray]:
    """Rendered scene's motion (v, ω, δt) and its vehicle's true camera mount."""
    from forksight.sim.rig import Rig

    v, w, dt = _draw_motion(rng, cc)
    return v, w, dt, Rig().camera_xyzrpy + rng.normal(0.0, 1.0, 6) * MOUNT_SIGMA


def true_camera_mount(i: int, cc: CampaignConfig) -> np.ndarray:
    """The true camera mount of rendered scene i (replays _rendered_inputs' draws)."""
    return _scene_draws(np.random.default_rng([cc.seed, 21, i]), cc)[3]


def _rendered_inputs(i: int, cc: CampaignConfig,
                     cache: Path | None = None) -> tuple[np.random.Generator, tuple, Any, dict]:
    """Scene i of the rendered tier: (rng, (v, ω, δt), capture, ground truth).

    The capture (scan + image) is seeded, so caching it (pickle under ``cache``) changes
    nothing but the time: rendering is the expensive part.
    """
    import pickle

    from forksight.sim.capture import capture, ground_truth

    rng = np.random.default_rng([cc.seed, 21, i])
    v, w, dt, cam_xyzrpy = _scene_draws(rng, cc)
    n = deployed_n_scans(v, w, cc.stationary_scans)
    f = cache / cache_name(cc.seed, i, n) if cache is not None else None
    if f is not None and f.exists():
        import cv2

        png, scans, gt = pickle.loads(f.read_bytes())
        if len(scans) == n:  # never a capture of another scan count
            if any("laser_occluded_fraction" not in p for p in gt["pallets"]):
                _add_laser_occlusion(gt, _scenario(i, cc, v, w, dt, n, cam_xyzrpy))
                f.write_bytes(pickle.dumps((png, scans, gt)))  # truth only: seeded scene
            image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
            return rng, (v, w, dt), _Cached(scans, _Render(image)), gt
    scn = _scenario(i, cc, v, w, dt, n, cam_xyzrpy)
    cap = capture(scn, n_scans=n, image=True)
    if cap.render is None:
        raise RuntimeError(f"rendering failed: {cap.image_error}")
    gt = ground_truth(scn, cap)
    if f is not None:
        import cv2

        f.parent.mkdir(parents=True, exist_ok=True)
        png = cv2.imencode(".png", cap.render.image)[1].tobytes()  # lossless
        f.write_bytes(pickle.dumps((png, cap.scans, gt)))
    return rng, (v, w, dt), cap, gt


def _scenario(i: int, cc: CampaignConfig, v: float, w: float, dt: float, n: int,
              cam_xyzrpy: np.ndarray) -> Any:
    """The seeded scenario of rendered scene i (cheap: no sensor is simulated)."""
    from forksight.sim.laser import laser_model
    from forksight.sim.rig import Rig
    from forksight.sim.scenarios import random_scenario

    # δt is camera − laser *batch* stamp, and a batch is stamped at its newest scan: the
    # image is taken dt after the last of the n scans (n − 1 periods after the first)
    lead = (n - 1) * laser_model("sick_s3000").period_s  # random_scenario's laser
    scn = random_scenario(cc.seed * 1_000_003 + i, n_pallets=(0, 2), distance=cc.distance,
                          yaw_deg=cc.yaw_deg, bearing_deg=cc.bearing_deg, distractors=True,
                          velocity=(v, w), asynchrony_s=dt + lead)
    scn.rig = Rig(camera_xyzrpy=cam_xyzrpy)
    return scn


def _add_laser_occlusion(gt: dict, scn: Any) -> None:
    """Fill ``laser_occluded_fraction`` into a cached truth written before it existed."""
    from forksight.sim.capture import laser_face_occlusion

    wtl = scn.world_T_laser(0.0)
    for p, q in zip(scn.scene.pallets, gt["pallets"], strict=True):
        q["laser_occluded_fraction"] = round(laser_face_occlusion(scn.scene, wtl, p), 4)


def cache_name(seed: int, i: int, n_scans: int) -> str:
    """Cache file of rendered scene i: keyed by the scan count too (a 1-scan capture of a
    scene is not its 3-scan capture)."""
    return f"fusion_s{seed}_{i}_n{n_scans}.pkl"


@dataclass
class _Render:
    image: np.ndarray


@dataclass
class _Cached:
    scans: list
    render: _Render


def prerender(cc: CampaignConfig, cache: Path, progress: Callable[[int], None] | None = None
              ) -> None:
    """Fill the capture cache of the rendered tier (no identifier needed)."""
    for i in range(cc.rendered):
        _rendered_inputs(i, cc, cache)
        if progress:
            progress(i + 1)


def rendered_scene(i: int, cal: Calibration, cc: CampaignConfig, fc: FusionConfig,
                   camera: Any, pools: Pools, examples: list | None = None,
                   records: list | None = None, cache: Path | None = None) -> Tally:
    """One full simulated scene through the real identifiers; feeds the pools."""
    from services.laser.identifier import identify

    rng, (v, w, dt), cap, gt = _rendered_inputs(i, cc, cache)
    # the vehicle's own calibration of its true mount: cal's covariance, an error of its own
    cal = believed_calibration(cal, true_camera_mount(i, cc),
                               np.random.default_rng([cc.seed, 23, i]))
    n_scans = len(cap.scans)  # what the deployed laser service would use (_rendered_inputs)
    moving = is_moving(v, w)
    # the laser batch is stamped at its newest scan (services/laser/service.py)
    t_l = cap.scans[-1].t_ns
    t_c = int(gt["image"]["t_ns"])
    lasers = identify(cap.scans, cal.pallet_profile)
    cams = camera.identify(cap.render.image)
    motion = _odometry(v, w, rng, fc)
    fused = fuse(lasers, cams, cal, t_l, t_c, odometry=motion, config=fc)
    truth = np.array([[p["laser"]["x"], p["laser"]["y"], p["laser"]["theta"]]
                      for p in gt["pallets"]]).reshape(-1, 3)
    cam_truth = [p.get("camera") or {} for p in gt["pallets"]]
    tcam = at_camera(truth, cal.vehicle_T_laser_pose, v, w, dt)
    fiv = face_in_view(tcam, cal, fc) if len(tcam) else np.zeros(0, dtype=bool)
    in_view = np.array([bool(c.get("visible")) for c in cam_truth], dtype=bool) & fiv
    hidden = np.array([p["laser_occluded_fraction"] > cc.laser_occlusion_max
                       for p in gt["pallets"]], dtype=bool)
    # camera ids ↔ truth (accepted ids; peaks already corrected by the camera module)
    used: set[int] = set()
    cam_found = np.zeros(len(truth), dtype=bool)
    true_cams: list[CameraIdentification | None] = [None] * len(truth)
    for k, ct in enumerate(cam_truth):
        # the renderer's pixel of the face point the camera peak denotes
        sp = ct.get("face_center_px" if fc.camera_reference == "face_centre"
                    else "scanplane_center_px")
        bb = ct.get("bbox")
        if not in_view[k] or sp is None or bb is None:
            continue
        tol = max(0.25 * (bb[2] - bb[0]), 8.0)
        best, bd = -1, tol
        for j, c in enumerate(cams):
            dd = math.hypot(c.peak[0] - sp[0], c.peak[1] - sp[1])
            if c.accepted and j not in used and dd < bd:
                best, bd = j, dd
        d = float(np.hypot(*truth[k, :2]))
        pools.camera_recall.append((d, best >= 0, float(truth[k, 2])))
        if best >= 0:
            used.add(best)
            cam_found[k] = True
            c = cams[best]
            true_cams[k] = c
            w_exp = float(expected_face_width_px(tcam[k:k + 1], cal, fc)[0])
            pools.camera_tp.append((d, [c.peak[0] - sp[0], c.peak[1] - sp[1]], c.covariance,
                                    (c.bbox[2] - c.bbox[0]) / w_exp, float(truth[k, 2])))
    t = evaluate(fused, truth, in_view, cc, tag=f"rendered-{i}", cam_found=cam_found,
                 true_cams=true_cams, moving=moving, laser_hidden=hidden)
    for j, c in enumerate(cams):
        if c.accepted and j not in used:
            pools.camera_fp.append(([c.peak[0], c.peak[1]], c.covariance, list(c.bbox)))
            t.camera_fp += 1
    if records is not None:
        records.append(RenderedRecord(lasers, cams, t_l, t_c, motion, truth, in_view,
                                      f"rendered-{i}", cam_found, true_cams, moving, n_scans,
                                      hidden, cal))
    if examples is not None and len(examples) < 4 and any(f.visible for f in fused) and (
            t.confirmed or t.laser_fp):
        examples.append((i, cap.render.image, fused))
    # pools: laser errors against the pallet where it was when its beams fired (§5.4)
    beam_truth = at_beam_time(truth, cal.vehicle_T_laser_pose, v, w, cal.laser_model)
    for li in lasers:
        k = _match_truth(li.pose, truth, cc)
        if k < 0:
            pools.laser_fp.append((li.pose.tolist(), li.covariance, n_scans))
        else:
            e = li.pose - beam_truth[k]
            e[2] = wrap_angle(e[2])
            pools.laser_tp.append((float(np.hypot(*truth[k, :2])), e.tolist(), li.covariance,
                                   n_scans))
    for k, p in enumerate(truth):  # recall of faces the laser can see (the statistical tier
        # has no occluders: its pallets are all in the laser's view)
        if hidden[k]:
            continue
        if in_view[k] or abs(math.atan2(p[1], p[0])) < math.radians(20):
            found = any(_match_truth(li.pose, truth[k:k + 1], cc) == 0 for li in lasers)
            pools.laser_recall.append((float(np.hypot(*p[:2])), float(p[2]), found, n_scans))
    pools.scenes += 1
    return t


def run_rendered(cc: CampaignConfig, cal: Calibration, fc: FusionConfig, pools: Pools,
                 progress: Callable[[int], None] | None = None,
                 examples: list | None = None, records: list | None = None,
                 camera_model: str | None = None, cache: Path | None = None) -> Tally:
    from services.camera.cli import DEFAULT_CAMERA_YAML, load_camera_config
    from services.camera.identifier import CameraIdentifier

    # the committed camera.yaml carries low_light_blur and the refitted cov_scale: the model
    # file alone does not
    _, det_cfg = load_camera_config(DEFAULT_CAMERA_YAML)
    camera = CameraIdentifier.load(camera_model, det_cfg)
    total = Tally()
    pools.source = "rendered"
    for i in range(cc.rendered):
        total.add(rendered_scene(i, cal, cc, fc, camera, pools, examples, records, cache))
        if progress:
            progress(i + 1)
    return total


# --------------------------------------------------------------------------- safety


def measured_id_cov(pools: Pools) -> Callable[[float], np.ndarray] | None:
    """Empirical covariance of the real laser identifier's pose errors by distance bin (the
    rendered tier), for the safety campaign; None without pools."""
    if len(pools.laser_tp) < 20:
        return None
    d = np.array([it[0] for it in pools.laser_tp])
    e = np.array([it[1] for it in pools.laser_tp])
    every = np.cov(e.T) + np.diag([1e-8, 1e-8, 1e-8])

    def f(dist: float) -> np.ndarray:
        sel = np.array([_bin(x) == _bin(dist) for x in d])
        if sel.sum() >= 15:
            return np.cov(e[sel].T) + np.diag([1e-8, 1e-8, 1e-8])
        return every

    return f


def _safety_from_file(doc_dir: Path) -> dict[str, Any]:
    """The safety engineer's own campaign result (docs/qualification/safety*.json)."""
    out: dict[str, Any] = {}
    for path in sorted(doc_dir.glob("safety*.json")):
        try:
            d = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        grid = d.get("grid", d) if isinstance(d, dict) else {}
        imp = d.get("impact", d) if isinstance(d, dict) else {}
        if out.get("p_excess_max") is None and isinstance(grid, dict) and "p_excess_max" in grid:
            out["p_excess_max"] = grid["p_excess_max"]
            out["p_excess_source"] = f"{path} (services.safety.qualify.p_excess_grid, "\
                                     f"{grid.get('n_cases')} cases × {grid.get('n_mc')} MC)"
        if out.get("pick_impact_rate") is None and isinstance(imp, dict) and \
                "pick_impact_rate" in imp:
            out["pick_impact_rate"] = imp["pick_impact_rate"]
            out["pick_impact_source"] = (f"{path} (services.safety.qualify."
                                         f"simulated_pick_impact_rate, {imp.get('trials')} "
                                         f"trials, {imp.get('pick')} PICK, "
                                         f"{imp.get('impacts_among_pick')} impacts)")
    return out


def safety_metrics(pools: Pools | None = None, seed: int = 0, recompute: int = 0,
                   doc_dir: Path = Path("docs/qualification")) -> dict[str, Any]:
    """p_excess_max and pick_impact_rate belong to services/safety. By default they are read
    from its own campaign result; with ``recompute`` > 0 its functions are re-run here with
    the laser identifier's *measured* error covariance (rendered-tier pools) and
    ``recompute`` Monte-Carlo samples per grid case / simulated picks."""
    out: dict[str, Any] = {"p_excess_max": None, "pick_impact_rate": None}
    if recompute <= 0:
        out.update(_safety_from_file(doc_dir))
        if out["p_excess_max"] is None or out["pick_impact_rate"] is None:
            out["safety_reason"] = (f"no services/safety campaign result in {doc_dir}/"
                                    "safety*.json (run with --safety-recompute N)")
        return out
    try:
        from services.safety import qualify as sq
    except ImportError as exc:
        out["safety_reason"] = f"services.safety.qualify not importable: {exc}"
        return out
    id_cov = measured_id_cov(pools) if pools is not None else None
    kw = {"id_cov": id_cov} if id_cov is not None else {}
    out["safety_id_cov"] = ("measured laser-identifier errors (rendered tier)" if id_cov
                            else "services.safety default (assumed) identification covariance")
    try:
        g = sq.p_excess_grid(n_mc=recompute, seed=seed, **kw)
        out["p_excess_max"] = g["p_excess_max"]
        out["p_excess"] = {k: g[k] for k in ("n_cases", "n_mc", "p_excess_max_minus_2sigma",
                                             "target", "passed") if k in g}
    except Exception as exc:  # noqa: BLE001 — reported, not hidden
        out["p_excess_reason"] = f"{type(exc).__name__}: {exc}"
    try:
        r = sq.simulated_pick_impact_rate(n=recompute, seed=seed, **kw)
        out["pick_impact_rate"] = r["pick_impact_rate"]
        out["pick_impact"] = {k: v for k, v in r.items() if k != "pick_impact_rate"}
    except Exception as exc:  # noqa: BLE001
        out["pick_impact_reason"] = f"{type(exc).__name__}: {exc}"
    return out


# --------------------------------------------------------------------------- campaign


def pool_honesty(pools: Pools) -> dict[str, Any]:
    """Mean NEES of the identifiers' reported covariances against their measured errors
    (rendered tier): 3 (laser) and 2 (camera) when honest."""
    out: dict[str, Any] = {}
    for name, items in (("laser", pools.laser_tp), ("camera", pools.camera_tp)):
        if len(items) >= 5:
            E = np.array([it[1] for it in items], dtype=float)
            C = np.array([it[2] for it in items], dtype=float)
            ok, m, band = nees_consistent(E, C)
            out[f"{name}_nees_mean"] = m
            out[f"{name}_nees_consistent"] = ok
            out[f"{name}_nees_band95"] = list(band)
            out[f"{name}_error_rms"] = np.sqrt(np.mean(E**2, axis=0)).tolist()
    for n in sorted({int(it[-1]) for it in pools.laser_tp}):
        items = [it for it in pools.laser_tp if int(it[-1]) == n]
        if len(items) >= 5:
            E = np.array([it[1] for it in items], dtype=float)
            ok, m, band = nees_consistent(E, np.array([it[2] for it in items], dtype=float))
            out.setdefault("laser_by_scans", {})[str(n)] = {
                "n": len(items), "nees_mean": m, "nees_consistent": ok,
                "nees_band95": list(band),
                "error_rms": np.sqrt(np.mean(E**2, axis=0)).tolist()}
    return out


def variant_configs(fc: FusionConfig) -> dict[str, Any]:
    """The thesis fusion alone and each extension gate alone, next to ``fc``:
    (config, description)."""
    out: dict[str, Any] = {"thesis": (replace(fc, size_gate=None, max_depth_ambiguity_m=None),
                                      "thesis fusion alone: eq. 5.9 + ambiguity rule, no gates")}
    if fc.max_depth_ambiguity_m is not None and fc.size_gate is not None:
        out["depth_gate_only"] = (replace(fc, size_gate=None),
                                  f"twin rule only (objects {fc.max_depth_ambiguity_m} m away)")
        out["size_gate_only"] = (replace(fc, max_depth_ambiguity_m=None),
                                 f"size gate only (ratio {fc.size_ratio:.3f}, |ln| ≤ "
                                 f"{fc.size_gate:.3f})")
    return out


def describe_config(fc: FusionConfig) -> str:
    gates = []
    if fc.max_depth_ambiguity_m is not None:
        d = fc.max_depth_ambiguity_m
        gates.append(f"twin rule ({fc.twin_band_start * d:.2f}–{d:.2f} m)"
                     if fc.twin_band_steps > 1 and fc.twin_band_start < 1.0
                     else f"twin rule ({d} m)")
    if fc.size_gate is not None:
        gates.append(f"size gate ratio {fc.size_ratio:.3f}, |ln| ≤ {fc.size_gate:.3f}")
    return f"eq. 5.9 < {fc.threshold:g} + ambiguity rule" + (
        " + " + " + ".join(gates) if gates else " (thesis)")


def run_campaign(cc: CampaignConfig, pools_path: Path | None = None,
                 fc: FusionConfig | None = None, with_safety: bool = True,
                 progress: Callable[[str], None] | None = None,
                 examples: list | None = None, with_variants: bool = True,
                 camera_model: str | None = None, cache: Path | None = None,
                 safety_recompute: int = 0, fit_pools_path: Path | None = None,
                 calibration: Path | None = DEPLOYED_CALIBRATION) -> dict[str, Any]:
    """The whole campaign as one JSON-able dict (plus ``_mhd`` raw distances for plots,
    which the CLI strips before printing). ``fit_pools_path``: pools of a DISJOINT seed on
    which the size gate is refitted (never the reported seed's own pools). ``calibration``:
    whose covariance the vehicles' calibrations have (campaign_calibration)."""
    cal = campaign_calibration(calibration)
    fc = fc or FusionConfig()
    say = progress or (lambda s: None)
    fit: dict[str, Any] = {"size_gate": "FusionConfig default"}
    if fit_pools_path is not None and fc.size_gate is not None:
        fp = Pools.load(fit_pools_path)
        ratio, tol = fp.size_gate()
        fit = {"source": str(fit_pools_path), "pool_scenes": fp.scenes,
               "camera_true": len(fp.camera_tp), "size_ratio": ratio, "size_gate": tol,
               "default_size_ratio": FusionConfig().size_ratio,
               "default_size_gate": FusionConfig().size_gate}
        fc = replace(fc, size_ratio=ratio, size_gate=tol)
    pools = Pools()
    rendered = None
    records: list[RenderedRecord] = []
    t0 = time.perf_counter()
    if cc.rendered > 0:
        rendered = run_rendered(cc, cal, fc, pools, lambda k: say(f"rendered {k}/{cc.rendered}"),
                                examples, records, camera_model, cache)
        if pools_path is not None:
            pools.save(pools_path)
    elif pools_path is not None and pools_path.exists():
        pools = Pools.load(pools_path)
    t1 = time.perf_counter()
    stat = run_statistical(cc, pools, cal, fc, lambda k: say(f"statistical {k}/{cc.scenes}"))
    t2 = time.perf_counter()
    sep = separation_study(cc, pools, cal, fc) if cc.separation_trials > 0 else None
    variants: dict[str, Any] = {}
    for name, (fv, what) in (variant_configs(fc).items() if with_variants else []):
        rv = Tally()
        for r in records:
            rv.add(r.evaluate(cal, cc, fv))
        sv = run_statistical(cc, pools, cal, fv, lambda k, n=name: say(f"variant {n} {k}"))
        variants[name] = {
            "what": what, "config": asdict(fv),
            "rendered": rv.summary() if records else None,
            "statistical": sv.summary() if cc.scenes else None,
            "separation_study": (separation_study(cc, pools, cal, fv)
                                 if cc.separation_trials > 0 else None)}
    both = Tally()
    if rendered is not None:
        both.add(rendered)
    both.add(stat)
    s = both.summary()
    lo, hi = cc.envelope_dist
    stat_what = ("identifier outputs drawn from the "
                 + (f"rendered-tier pools ({pools.scenes} scenes)" if pools.source == "rendered"
                    else "ASSUMED statistics (no pools)")
                 + "; every scene has laser-fooling and camera-fooling objects, asynchrony "
                   "and a per-vehicle calibration error")
    res: dict[str, Any] = {
        "scenes": s["scenes"],
        "pallets_in_envelope": s["pallets_in_envelope"],
        "confirmed_ratio": s["confirmed_ratio"],
        "confirmed_false": s["confirmed_false"],
        # Wilson 95 % interval and the split by motion state (moving scenes are 1-scan
        # identifications, stationary ones `stationary_scans`-scan): all tiers pooled
        "confirmed_ratio_ci95": s["confirmed_ratio_ci95"],
        **{k: s[k] for k in ("confirmed_ratio_stationary", "confirmed_ratio_stationary_ci95",
                             "pallets_in_envelope_stationary", "confirmed_ratio_moving",
                             "confirmed_ratio_moving_ci95", "pallets_in_envelope_moving")},
        "stationary_scans": cc.stationary_scans,
        "targets": {"confirmed_ratio_min": 0.95, "confirmed_false_max": 0,
                    "envelope": f"{lo}-{hi} m, |yaw| <= {cc.envelope_yaw_deg} deg, face in view of "
                                f"both sensors (occluded <= {cc.laser_occlusion_max:.0%})"},
        "tiers": {
            "rendered": ({"what": "ray-cast scans + rendered images through the real laser and "
                                  "camera identifiers", **rendered.summary(),
                          "seconds": round(t1 - t0, 1)} if rendered else None),
            "statistical": ({"what": stat_what, **stat.summary(), "seconds": round(t2 - t1, 1)}
                            if cc.scenes else None),
        },
        "separation_study": sep,
        "variants": variants,
        "pools": {"source": pools.source, "scenes": pools.scenes,
                  "laser_true": len(pools.laser_tp), "laser_false": len(pools.laser_fp),
                  "camera_true": len(pools.camera_tp), "camera_false": len(pools.camera_fp),
                  "camera_width_ratio_median": (float(np.median(pools.width_ratios()))
                                                if pools.width_ratios().size else None),
                  **pool_honesty(pools),
                  "yaw_split_deg": pools.yaw_split_deg,
                  "laser_draws": {state: {"n_scans": n, **pools.laser_pool_use(n)}
                                  for state, n in (("stationary", cc.stationary_scans),
                                                   ("moving", 1))},
                  **({"assumed": ASSUMED} if pools.source == "assumed" else {})},
        "calibration": {"covariance_from": str(calibration) if calibration else
                        "default_calibration() stand-in (0.2°, 4 mm per axis)",
                        "laser_T_camera_sigma": np.sqrt(np.diag(cal.laser_T_camera_cov)
                                                        ).round(6).tolist()},
        "config": {"campaign": asdict(cc), "fusion": asdict(fc),
                   "fusion_summary": describe_config(fc), "fit": fit},
        "_mhd": {"rendered": rendered.true_pair_mhd if rendered else [],
                 "statistical": stat.true_pair_mhd},
    }
    if with_safety:
        say("safety figures (services.safety)")
        res.update(safety_metrics(pools, cc.seed, safety_recompute))
    return res


def _pct(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:.2f} %"


def _ci(ci: list[float] | None) -> str:
    return "" if not ci else f"[{100 * ci[0]:.1f}–{100 * ci[1]:.1f} %]"


def motion_table(res: dict[str, Any], rows: list[tuple[str, dict[str, Any]]]) -> list[str]:
    """Envelope confirmations by motion state, with Wilson 95 % intervals: stationary
    requests are identified from ``stationary_scans`` scans, moving ones from one."""
    n = res.get("stationary_scans", res["config"]["campaign"].get("stationary_scans"))
    L = [f"## Confirmed ratio by motion state (stationary: {n}-scan identification, as the "
         "deployed laser service; moving: 1 scan) — Wilson 95 % intervals", "",
         "| tier | all: confirmed (n) | stationary: confirmed (n) | stationary: laser found "
         "| stationary: given both | moving: confirmed (n) | moving: laser found "
         "| moving: given both |", "|---|---|---|---|---|---|---|---|"]
    for name, t in rows:
        bm = t.get("by_motion")
        if not bm:
            continue
        cells = [f"{_pct(t['confirmed_ratio'])} {_ci(t.get('confirmed_ratio_ci95'))} "
                 f"(n={t['pallets_in_envelope']})"]
        for state in MOTION_STATES:
            m = bm[state]
            cells += [f"{_pct(m['confirmed_ratio'])} {_ci(m['confirmed_ratio_ci95'])} "
                      f"(n={m['pallets_in_envelope']})", _pct(m["laser_found_ratio"]),
                      f"{_pct(m['confirmed_ratio_given_both'])} (n={m['both_found']})"]
        L.append(f"| {name} | " + " | ".join(cells) + " |")
    L += ["", "Where the envelope pallets were lost (default configuration; camera found = "
          "an accepted peak within max(25 % of the box width, 8 px) of the true pixel):", "",
          "| tier | state | pallets | laser found | camera found | both missed | only the laser "
          "missed | only the camera missed | both found, fusion did not confirm |",
          "|---|---|---|---|---|---|---|---|---|"]
    for name, t in [r for r in rows if " + " not in r[0]]:
        for state in MOTION_STATES:
            m = (t.get("by_motion") or {}).get(state)
            if m and m["pallets_in_envelope"]:
                x = m["missed"]
                L.append(f"| {name} | {state} | {m['pallets_in_envelope']} | "
                         f"{_pct(m['laser_found_ratio'])} | {_pct(m['camera_found_ratio'])} | "
                         f"{x['laser_and_camera']} | {x['laser_only']} | {x['camera_only']} | "
                         f"{x['fusion_given_both']} |")
    bins = [_bin(0.5 * (a + b)) for a, b in zip(DIST_BINS[:-1], DIST_BINS[1:], strict=True)]
    L += ["", "Confirmed share by distance and motion state (face in view, |yaw| ≤ 30°):", "",
          "| tier | state | " + " | ".join(f"{b} m" for b in bins) + " |",
          "|---|---|" + "---|" * len(bins)]
    for name, t in [r for r in rows if " + " not in r[0]]:  # the default configuration
        for state in MOTION_STATES:
            bd = (t.get("by_motion") or {}).get(state, {}).get("by_distance")
            if bd:
                L.append(f"| {name} | {state} | " + " | ".join(
                    f"{_pct(bd[b]['confirmed_ratio'])} (n={bd[b]['pallets']})" if b in bd
                    else "—" for b in bins) + " |")
    return L + [""]


def markdown_report(res: dict[str, Any]) -> str:
    """The qualification table as Markdown (docs/qualification/fusion.md is generated)."""
    L = ["# Fusion qualification (issue 6, thesis §5.3–5.4)", "",
         "Generated by `forksight qualify fusion` — do not edit by hand; the JSON next to this "
         "file holds every number.", "",
         f"Targets: {res['targets']['envelope']}: ≥ 95 % confirmed; 0 confirmed false "
         "positives, with distractors that fool one sensor and laser–camera asynchrony up to "
         "100 ms at up to 1 m/s.", "",
         f"Qualified configuration (tiers `rendered`, `statistical`, headline): "
         f"{res['config']['fusion_summary']}. Size gate: " + (
             f"refitted on `{res['config']['fit']['source']}` (a seed disjoint from the "
             f"reported seed {res['config']['campaign']['seed']}; "
             f"{res['config']['fit']['camera_true']} true camera detections)"
             if res['config']['fit'].get('source') else "FusionConfig default") + ".", "",
         "| tier | what was measured | scenes | pallets in envelope | confirmed | laser found "
         "| confirmed given laser | confirmed given both found | confirmed false | laser FPs "
         "| camera FPs |",
         "|---|---|---|---|---|---|---|---|---|---|---|"]
    rows = [(k, v) for k, v in res["tiers"].items() if v]
    for vn, var in res.get("variants", {}).items():
        for tier in ("rendered", "statistical"):
            if var.get(tier):
                rows.append((f"{tier} + {vn}", {**var[tier], "what": var["what"]}))
    for name, t in rows:
        L.append(f"| {name} | {t['what']} | {t['scenes']} | {t['pallets_in_envelope']} | "
                 f"{_pct(t['confirmed_ratio'])} | {_pct(t['laser_found_ratio'])} | "
                 f"{_pct(t['confirmed_ratio_given_laser'])} | "
                 f"{_pct(t.get('confirmed_ratio_given_both'))} | **{t['confirmed_false']}** | "
                 f"{t['laser_false_positives']} | {t['camera_false_positives']} |")
    L += ["", f"Headline (all tiers, default configuration): {res['scenes']} scenes, "
          f"{res['pallets_in_envelope']} pallets in the envelope, confirmed "
          f"{_pct(res['confirmed_ratio'])} {_ci(res.get('confirmed_ratio_ci95'))} — "
          f"stationary {_pct(res.get('confirmed_ratio_stationary'))} "
          f"(n={res.get('pallets_in_envelope_stationary')}), moving "
          f"{_pct(res.get('confirmed_ratio_moving'))} "
          f"(n={res.get('pallets_in_envelope_moving')}); confirmed false positives "
          f"**{res['confirmed_false']}**.", ""]
    rt = res["tiers"].get("rendered")
    if rt and rt.get("envelope_laser_hidden_excluded"):
        L += [f"Not counted in the envelope (rendered tier): "
              f"{rt['envelope_laser_hidden_excluded']} pallets in 1.5–4 m / ±15° whose face the "
              f"camera sees but whose face blocks are more than "
              f"{100 * res['config']['campaign']['laser_occlusion_max']:.0f} % hidden from the "
              f"laser in the scan plane (ray-cast truth `laser_occluded_fraction`; mostly the "
              f"second pallet of a two-pallet scene behind the first) — the camera's own "
              f"visibility rule applied to the laser; "
              f"{rt['envelope_laser_hidden_confirmed']} of them were confirmed anyway.", ""]
    L += motion_table(res, rows)
    bins = [_bin(0.5 * (a + b)) for a, b in zip(DIST_BINS[:-1], DIST_BINS[1:], strict=True)]
    L += ["## Confirmed share by distance (pallets with the face in view, |yaw| ≤ 30°)", "",
          "| tier | " + " | ".join(f"{b} m" for b in bins) + " |", "|---|" + "---|" * len(bins)]
    for name, t in rows:
        bd = t["by_distance"]
        cells = [f"{_pct(bd[b]['confirmed_ratio'])} (n={bd[b]['pallets']})" if b in bd else "—"
                 for b in bins]
        L.append(f"| {name} | " + " | ".join(cells) + " |")
    L += ["", "## Eq. 5.9 distance of true pairs (honesty of the summed covariances)", "",
          "A true laser pallet and the camera identification of the same pallet: χ² with 2 "
          "dof when every error the campaign injects (identifier errors, per-vehicle "
          "calibration error, asynchrony residual, scan timing) is inside the covariances "
          "fusion uses — median 1.18, 98.9 % below 3, mean d² = 2.", "",
          "| tier | n | median | p95 | share < 3 | mean d² "
          "| nearest camera id: median / share < 3 |",
          "|---|---|---|---|---|---|---|"]
    for name, t in rows:
        m, q = t.get("true_pair_mahalanobis"), t.get("true_laser_min_mahalanobis")
        if m:
            near = f"{q['median']:.2f} / {_pct(q['share_below_3'])}" if q else "—"
            L.append(f"| {name} | {m['n']} | {m['median']:.2f} | {m['p95']:.2f} | "
                     f"{_pct(m['share_below_3'])} | {m['mean_d2']:.2f} | {near} |")
    seps = [("default", res.get("separation_study"))] + [
        (vn, var.get("separation_study")) for vn, var in res.get("variants", {}).items()]
    for label, sep in seps:
        if sep:
            L += ["", f"## Separation study ({label})", "", sep["what"] + ":", "",
                  "| separation (m) | " + " | ".join(sep["confirmed_share"]) + " |",
                  "|---|" + "---|" * len(sep["confirmed_share"]),
                  "| confirmed share | " + " | ".join(
                      _pct(v) for v in sep["confirmed_share"].values()) + " |"]
    L += ["", "## Safety figures (services/safety)", ""]
    for key in ("p_excess_max", "pick_impact_rate"):
        L.append(f"- `{key}`: {res.get(key)}")
    for key in ("p_excess_source", "pick_impact_source", "safety_id_cov", "safety_reason",
                "p_excess_reason", "pick_impact_reason"):
        if res.get(key):
            L.append(f"- {key}: {res[key]}")
    p = res["pools"]
    L += ["", "## Identifier statistics used by the statistical tier", "",
          f"source: **{p['source']}** ({p['scenes']} rendered scenes): {p['laser_true']} true "
          f"laser identifications, {p['laser_false']} laser false positives, "
          f"{p['camera_true']} true camera identifications, {p['camera_false']} camera false "
          "positives."]
    for n in ("laser", "camera"):
        if f"{n}_nees_mean" in p:
            lo_, hi_ = p[f"{n}_nees_band95"]
            L.append(f"\n{n} identifier: mean NEES of its reported covariance against the "
                     f"measured errors {p[f'{n}_nees_mean']:.2f} (95 % band {lo_:.2f}–{hi_:.2f},"
                     f" consistent: {p[f'{n}_nees_consistent']}), error RMS "
                     f"{[round(v, 4) for v in p[f'{n}_error_rms']]}.")
    for state, u in (p.get("laser_draws") or {}).items():
        h = (p.get("laser_by_scans") or {}).get(str(u["n_scans"]))
        L.append(f"\nlaser, {state} scenes ({u['n_scans']}-scan identifications): "
                 f"{u['true']} true identifications, recall {_pct(u['recall'])} over "
                 f"{u['recall_samples']} pooled pallets (1–6 m, in view or within 20° of "
                 "the heading, face visible to the laser; drawn by distance bin and yaw "
                 f"class, |yaw| ≤ {p.get('yaw_split_deg', 15.0):g}° or beyond); the "
                 "statistical tier draws errors from "
                 f"{u['errors_from']} and recall from {u['recall_from']}" + (
                     f"; NEES {h['nees_mean']:.2f} (band {h['nees_band95'][0]:.2f}–"
                     f"{h['nees_band95'][1]:.2f}), error RMS "
                     f"{[round(v, 4) for v in h['error_rms']]}" if h else "") + ".")
    if p.get("assumed"):
        L.append(f"ASSUMED values: {p['assumed']}")
    return "\n".join(L) + "\n"
