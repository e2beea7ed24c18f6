"""Fleet pallet map: confirmed pallets in world coordinates, merged across AGVs.

world_T_pallet = world_T_vehicle (odometry/localisation) ∘ vehicle_T_laser (calibration)
∘ laser_T_pallet (identification), covariance by first-order propagation through the two
compositions. Observations of the same pallet are gated by Mahalanobis distance on the sum of
covariances (χ², 3 dof) and merged by covariance intersection: successive observations share
the calibration and localisation errors, so their correlation is unknown and an information
filter would be over-confident; CI stays consistent for any correlation.
"""

from __future__ import annotations

import threading
import time
import uuid
from dataclasses import dataclass, field

import numpy as np

from forksight.geometry import Pose2, compose2_jacobians, wrap_angle
from forksight.uncertainty import chi2_k2, mahalanobis2


def chain(
    world_T_vehicle: np.ndarray,
    c_vehicle: np.ndarray,
    vehicle_T_laser: np.ndarray,
    c_laser: np.ndarray,
    laser_T_pallet: np.ndarray,
    c_pallet: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """World pallet pose and 3×3 covariance (independent inputs, first order)."""
    a, b, c = (
        Pose2.from_array(world_T_vehicle),
        Pose2.from_array(vehicle_T_laser),
        Pose2.from_array(laser_T_pallet),
    )
    ab = a.compose(b)
    ja, jb = compose2_jacobians(a, b)
    c_ab = ja @ c_vehicle @ ja.T + jb @ c_laser @ jb.T
    jab, jc = compose2_jacobians(ab, c)
    pose = ab.compose(c).as_array()
    cov = jab @ c_ab @ jab.T + jc @ c_pallet @ jc.T
    return pose, 0.5 * (cov + cov.T)


def _diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = np.asarray(a, float) - np.asarray(b, float)
    d[2] = wrap_angle(d[2])
    return d


def covariance_intersection(
    xa: np.ndarray, pa: np.ndarray, xb: np.ndarray, pb: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """CI fusion with ω minimising the trace of the result (grid search, vectorised)."""
    ia, ib = np.linalg.inv(pa), np.linalg.inv(pb)
    w = np.linspace(0.0, 1.0, 101)[:, None, None]
    info = w * ia + (1 - w) * ib
    covs = np.linalg.inv(info)
    k = int(np.argmin(np.trace(covs, axis1=1, axis2=2)))
    wk = float(w[k, 0, 0])
    p = covs[k]
    # angle-safe: fuse in the tangent space around xa
    xb_local = xa + _diff(xb, xa)
    x = p @ (wk * ia @ xa + (1 - wk) * ib @ xb_local)
    x[2] = wrap_angle(x[2])
    return x, 0.5 * (p + p.T)


@dataclass
class Track:
    id: str
    pose: np.ndarray
    cov: np.ndarray
    first_seen: float
    last_seen: float
    last_agv: str
    seen_by: set[str] = field(default_factory=set)
    observations: int = 1
    profile: str = "epal"


class PalletMap:
    def __init__(
        self,
        gate_p: float = 0.99,
        max_age_s: float = 600.0,
        zones: dict[str, list[float]] | None = None,
    ) -> None:
        self.gate = chi2_k2(gate_p, 3)
        self.max_age_s = max_age_s
        self.zones = zones or {}
        self._tracks: list[Track] = []
        self._lock = threading.Lock()

    def zone_of(self, pose: np.ndarray) -> str | None:
        for name, (x0, y0, x1, y1) in self.zones.items():
            if x0 <= pose[0] <= x1 and y0 <= pose[1] <= y1:
                return name
        return None

    def update(
        self,
        agv: str,
        pose: np.ndarray,
        cov: np.ndarray,
        profile: str = "epal",
        now: float | None = None,
    ) -> Track:
        now = time.time() if now is None else now
        with self._lock:
            best, best_d2 = None, np.inf
            for t in self._tracks:
                d2 = mahalanobis2(_diff(pose, t.pose), t.cov + cov)
                if d2 < best_d2:
                    best, best_d2 = t, d2
            if best is not None and best_d2 <= self.gate:
                best.pose, best.cov = covariance_intersection(best.pose, best.cov, pose, cov)
                best.last_seen, best.last_agv = now, agv
                best.seen_by.add(agv)
                best.observations += 1
                self._absorb(best)
                return best
            t = Track(
                uuid.uuid4().hex[:12],
                np.asarray(pose, float),
                np.asarray(cov, float),
                now,
                now,
                agv,
                {agv},
                1,
                profile,
            )
            self._tracks.append(t)
            return t

    def _absorb(self, track: Track) -> None:
        """After an update a track may now gate with another one (two tracks opened for the
        same pallet by an early outlier): merge them into one."""
        for other in [t for t in self._tracks if t is not track]:
            d2 = mahalanobis2(_diff(other.pose, track.pose), other.cov + track.cov)
            if d2 <= self.gate:
                track.pose, track.cov = covariance_intersection(
                    track.pose, track.cov, other.pose, other.cov
                )
                track.first_seen = min(track.first_seen, other.first_seen)
                track.seen_by |= other.seen_by
                track.observations += other.observations
                self._tracks.remove(other)

    def prune(self, now: float | None = None) -> None:
        now = time.time() if now is None else now
        with self._lock:
            self._tracks = [t for t in self._tracks if now - t.last_seen <= self.max_age_s]

    def snapshot(self, zone: str | None = None, now: float | None = None) -> list[dict]:
        now = time.time() if now is None else now
        self.prune(now)
        with self._lock:
            rows = []
            for t in self._tracks:
                z = self.zone_of(t.pose)
                if zone is not None and z != zone:
                    continue
                rows.append(
                    {
                        "id": t.id,
                        "x": float(t.pose[0]),
                        "y": float(t.pose[1]),
                        "theta": float(t.pose[2]),
                        "covariance": t.cov.tolist(),
                        "age_s": now - t.last_seen,
                        "first_seen": t.first_seen,
                        "last_seen": t.last_seen,
                        "last_agv": t.last_agv,
                        "seen_by": sorted(t.seen_by),
                        "observations": t.observations,
                        "zone": z,
                        "profile": t.profile,
                    }
                )
            return rows

    def __len__(self) -> int:
        return len(self._tracks)
