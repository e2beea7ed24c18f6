"""Fleet pallet map: world chain covariance is honest, gating merges, CI stays consistent."""

from __future__ import annotations

import numpy as np

from forksight.geometry import Pose2, wrap_angle
from forksight.uncertainty import nees_consistent
from services.gateway.pallets import PalletMap, chain, covariance_intersection

WV = np.array([3.0, -1.0, 0.4])
VL = np.array([0.05, 0.0, 0.01])
LP = np.array([2.5, 0.3, -0.1])
CV = np.diag([0.02, 0.02, 0.01]) ** 2
CL = np.diag([0.003, 0.003, 0.002]) ** 2
CP = np.diag([0.01, 0.015, 0.02]) ** 2


def _truth() -> np.ndarray:
    return (
        Pose2.from_array(WV).compose(Pose2.from_array(VL)).compose(Pose2.from_array(LP)).as_array()
    )


def test_chain_covariance_is_honest_by_monte_carlo():
    rng = np.random.default_rng(3)
    n = 1000
    errs, covs = [], []
    for _ in range(n):
        a = WV + rng.multivariate_normal(np.zeros(3), CV)
        b = VL + rng.multivariate_normal(np.zeros(3), CL)
        c = LP + rng.multivariate_normal(np.zeros(3), CP)
        pose, cov = chain(a, CV, b, CL, c, CP)
        e = pose - _truth()
        e[2] = wrap_angle(e[2])
        errs.append(e)
        covs.append(cov)
    ok, mean, band = nees_consistent(np.array(errs), np.array(covs))
    assert ok, (mean, band)


def test_gating_merges_same_pallet_from_two_agvs_and_separates_neighbours():
    m = PalletMap()
    pose, cov = chain(WV, CV, VL, CL, LP, CP)
    m.update("a1", pose, cov, now=0.0)
    m.update("a2", pose + [0.01, -0.01, 0.005], cov, now=1.0)
    assert len(m) == 1
    t = m.snapshot(now=2.0)[0]
    assert t["seen_by"] == ["a1", "a2"] and t["last_agv"] == "a2" and t["observations"] == 2
    assert abs(t["age_s"] - 1.0) < 1e-9
    m.update("a1", pose + [0.0, 1.2, 0.0], cov, now=2.0)  # the next pallet in the row
    assert len(m) == 2


def test_covariance_intersection_never_tighter_than_consistent():
    rng = np.random.default_rng(5)
    # two estimates with a shared (perfectly correlated) error part: CI must stay honest
    pa = np.diag([0.02, 0.03, 0.01]) ** 2
    pb = np.diag([0.03, 0.02, 0.012]) ** 2
    errs, covs = [], []
    for _ in range(800):
        shared = rng.multivariate_normal(np.zeros(3), 0.5 * np.minimum(pa, pb))
        ea = shared + rng.multivariate_normal(np.zeros(3), pa - 0.5 * np.minimum(pa, pb))
        eb = shared + rng.multivariate_normal(np.zeros(3), pb - 0.5 * np.minimum(pa, pb))
        x, p = covariance_intersection(ea, pa, eb, pb)
        errs.append(x)
        covs.append(p)
    ok, mean, band = nees_consistent(np.array(errs), np.array(covs), p=0.99)
    assert mean <= band[1], (mean, band)  # conservative: never over-confident
    assert np.trace(covs[0]) <= min(np.trace(pa), np.trace(pb)) + 1e-12


def test_zone_filter_and_expiry():
    m = PalletMap(max_age_s=10.0, zones={"A": [0, -5, 10, 5], "B": [10, -5, 20, 5]})
    pose, cov = chain(WV, CV, VL, CL, LP, CP)
    m.update("a1", pose, cov, now=0.0)
    zone = m.zone_of(pose)
    assert zone in ("A", "B")
    other = "B" if zone == "A" else "A"
    assert len(m.snapshot(zone, now=1.0)) == 1 and m.snapshot(other, now=1.0) == []
    assert m.snapshot(now=20.0) == []


def test_two_tracks_of_one_pallet_merge_once_they_gate():
    m = PalletMap()
    pose, cov = chain(WV, CV, VL, CL, LP, CP)
    sd = np.sqrt(np.diag(cov))
    m.update("a1", pose, cov, now=0.0)
    m.update("a2", pose + 8 * sd * np.array([0.0, 1.0, 0.0]), cov, now=1.0)  # outlier: new track
    assert len(m) == 2
    # observations nearer the second track pull it back until the two tracks gate
    for k, off in enumerate((6.0, 5.0, 4.5, 4.0, 3.5, 3.0)):
        m.update("a2", pose + off * sd * np.array([0.0, 1.0, 0.0]), cov, now=2.0 + k)
        if len(m) == 1:
            break
    assert len(m) == 1
    t = m.snapshot(now=10.0)[0]
    assert t["seen_by"] == ["a1", "a2"] and t["observations"] == 3 + k
