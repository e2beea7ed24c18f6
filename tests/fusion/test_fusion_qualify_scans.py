"""The campaign identifies like the deployed laser service: `stationary_scans` consecutive
scans while the vehicle stands still, one while it moves; caches and pools keep the two apart."""

import math
import pickle

import numpy as np
import pytest

from calibration.file import default_calibration
from forksight.bus.config import load_config
from services.fusion.qualify import (
    DEPLOY_YAML,
    CampaignConfig,
    Pools,
    RenderedRecord,
    Tally,
    _draw_motion,
    _rendered_inputs,
    cache_name,
    deployed_n_scans,
    deployed_stationary_scans,
    evaluate,
    is_moving,
    run_campaign,
    run_statistical,
    wilson,
)
from services.fusion.synthetic import laser_id

C_L = np.diag([0.01, 0.012, np.deg2rad(1.0)]) ** 2


def _scene_of(seed: int, moving: bool, cc: CampaignConfig) -> int:
    for i in range(100):
        v, w, _ = _draw_motion(np.random.default_rng([seed, 21, i]), cc)
        if is_moving(v, w) == moving:
            return i
    raise AssertionError("no such scene")


def test_stationary_scans_default_is_the_deployment_file(tmp_path):
    assert CampaignConfig().stationary_scans == int(load_config(DEPLOY_YAML)["laser"]["scans"])
    f = tmp_path / "agv.yaml"
    f.write_text("laser:\n  scans: 5\n")
    assert deployed_stationary_scans(f) == 5
    assert deployed_n_scans(0.0, 0.0, 5) == 5
    assert deployed_n_scans(0.3, 0.0, 5) == 1 and deployed_n_scans(0.0, -0.05, 5) == 1


def test_cache_is_keyed_by_scan_count_and_never_reuses_another_count(tmp_path):
    cc = CampaignConfig(seed=0, stationary_scans=3)
    i = _scene_of(0, moving=False, cc=cc)
    assert cache_name(0, i, 1) != cache_name(0, i, 3)
    # plant a 1-scan capture under the 3-scan key (e.g. a stale or mislabelled file)
    one = CampaignConfig(seed=0, stationary_scans=1)
    _, _, cap1, gt1 = _rendered_inputs(i, one, None)
    assert len(cap1.scans) == 1
    (tmp_path / cache_name(0, i, 3)).write_bytes(pickle.dumps((b"", cap1.scans, gt1)))
    _, (v, w, dt), cap3, gt3 = _rendered_inputs(i, cc, tmp_path)
    assert len(cap3.scans) == 3
    period = np.diff([s.t_ns for s in cap3.scans])
    assert np.all(period == period[0]) and period[0] > 0
    # the camera is dt after the batch stamp, which is the NEWEST scan
    assert gt3["image"]["t_ns"] - cap3.scans[-1].t_ns == pytest.approx(dt * 1e9, abs=2)
    # standing still, every scan sees the same scene (only noise differs)
    r = np.array([s.ranges for s in cap3.scans])
    both = np.isfinite(r).all(axis=0)
    assert np.median(np.abs(r[1, both] - r[0, both])) < 0.05
    # now cached, and read back as 3 scans
    _, _, again, _ = _rendered_inputs(i, cc, tmp_path)
    assert len(again.scans) == 3
    assert np.array_equal(again.scans[2].ranges, cap3.scans[2].ranges, equal_nan=True)


def test_rendered_tier_identifies_stationary_from_n_scans_and_moving_from_one(
        tmp_path, monkeypatch):
    import services.laser.identifier as li

    seen: list[int] = []
    real = li.identify

    def spy(scans, *a, **k):
        seen.append(len(scans))
        return real(scans, *a, **k)

    monkeypatch.setattr(li, "identify", spy)
    cc = CampaignConfig(seed=0, stationary_scans=3)
    n = max(_scene_of(0, True, cc), _scene_of(0, False, cc)) + 1
    records: list[RenderedRecord] = []
    from services.fusion.fuse import FusionConfig
    from services.fusion.qualify import run_rendered

    pools = Pools()
    run_rendered(CampaignConfig(seed=0, stationary_scans=3, rendered=n), default_calibration(),
                 FusionConfig(), pools, records=records, cache=tmp_path)
    assert len(seen) == n == len(records)
    for k, r in enumerate(records):
        v, w, _ = _draw_motion(np.random.default_rng([0, 21, k]), cc)
        assert r.moving == is_moving(v, w)
        assert seen[k] == r.n_scans == (1 if r.moving else 3)
        assert all(x.quality.n_scans == r.n_scans for x in r.lasers)
    assert {int(it[-1]) for it in pools.laser_recall} <= {1, 3}
    assert all(int(it[-1]) in (1, 3) for it in pools.laser_tp + pools.laser_fp)


def _pools(recall1: bool, recall3: bool, e1: float, e3: float) -> Pools:
    rng = np.random.default_rng(0)
    p = Pools(source="rendered", scenes=1)
    for n, found, e in ((1, recall1, e1), (3, recall3, e3)):
        for d in rng.uniform(1.0, 6.0, 60):
            p.laser_recall.append((float(d), 0.0, found, n))
            p.laser_tp.append((float(d), [e, 0.0, 0.0], C_L.tolist(), n))
    return p


def test_statistical_tier_draws_each_motion_state_from_its_own_pool():
    pools = _pools(recall1=False, recall3=True, e1=0.05, e3=0.0)
    cc = CampaignConfig(seed=4, scenes=300, separation_trials=0, stationary_scans=3)
    from services.fusion.fuse import FusionConfig

    s = run_statistical(cc, pools, default_calibration(), FusionConfig()).summary()
    st, mv = s["by_motion"]["stationary"], s["by_motion"]["moving"]
    assert st["pallets_in_envelope"] > 10 and mv["pallets_in_envelope"] > 10
    assert st["laser_found_ratio"] == 1.0 and mv["laser_found_ratio"] == 0.0
    assert s["pallets_in_envelope"] == st["pallets_in_envelope"] + mv["pallets_in_envelope"]
    # and the errors: n_scans = 3 entries are exact, n_scans = 1 are 5 cm off
    rng = np.random.default_rng(1)
    assert pools.laser_error(3.0, rng, 3)[0][0] == 0.0
    assert pools.laser_error(3.0, rng, 1)[0][0] == pytest.approx(0.05)
    assert pools.laser_p_detect(3.0, 0.0, 3) == 1.0 and pools.laser_p_detect(3.0, 0.0, 1) == 0.0
    assert pools.laser_pool_use(3)["errors_from"] == "n_scans=3"


def test_legacy_pools_are_one_scan(tmp_path):
    import json

    f = tmp_path / "old.json"
    f.write_text(json.dumps({"laser_tp": [[2.0, [0.0, 0.0, 0.0], C_L.tolist()]],
                             "laser_recall": [[2.0, 0.1, True]],
                             "laser_fp": [[[1.0, 2.0, 0.0], C_L.tolist()]], "scenes": 1}))
    p = Pools.load(f)
    assert p.laser_tp[0][-1] == 1 and p.laser_recall[0][-1] == 1 and p.laser_fp[0][-1] == 1
    assert p.laser_pool_use(3)["true"] == 0 and p.laser_pool_use(1)["true"] == 1


def test_wilson_interval():
    k, n, z = 41, 52, 1.959963984540054
    ph = k / n
    c = (ph + z * z / (2 * n)) / (1 + z * z / n)
    h = z / (1 + z * z / n) * math.sqrt(ph * (1 - ph) / n + z * z / (4 * n * n))
    lo, hi = wilson(k, n)
    assert lo == pytest.approx(c - h, abs=1e-9) and hi == pytest.approx(c + h, abs=1e-9)
    assert wilson(0, 0) is None and wilson(0, 10)[0] == 0.0 and wilson(10, 10)[1] == 1.0


def test_tally_splits_the_envelope_by_motion_state():
    cal = default_calibration()
    cc = CampaignConfig()
    truth = np.array([[2.5, 0.2, 0.0]])
    from services.fusion.fuse import fuse

    fused = fuse([laser_id(truth[0], C_L, None)], [], cal, 0, 0)  # laser only: not confirmed
    t = Tally()
    yes, no = np.array([True]), np.array([False])
    t.add(evaluate(fused, truth, yes, cc, moving=True, cam_found=yes))  # fusion refused
    t.add(evaluate(fused, truth, yes, cc, moving=False, cam_found=no))  # camera missed
    t.add(evaluate([], truth, yes, cc, moving=False, cam_found=yes))  # laser missed
    t.add(evaluate([], truth, yes, cc, moving=False, cam_found=no))  # both missed
    s = t.summary()
    assert s["pallets_in_envelope"] == 4
    assert s["pallets_in_envelope_moving"] == 1 and s["pallets_in_envelope_stationary"] == 3
    st = s["by_motion"]["stationary"]
    assert st["laser_found_ratio"] == pytest.approx(1 / 3)
    assert st["camera_found_ratio"] == pytest.approx(1 / 3)
    assert st["missed"] == {"laser_and_camera": 1, "laser_only": 1, "camera_only": 1,
                            "fusion_given_both": 0}
    assert s["by_motion"]["moving"]["missed"]["fusion_given_both"] == 1
    assert s["confirmed_ratio_moving"] == 0.0 and s["confirmed_ratio_ci95"][0] == 0.0


def test_campaign_json_reports_the_split(tmp_path):
    res = run_campaign(CampaignConfig(scenes=40, seed=3, separation_trials=0),
                       pools_path=tmp_path / "none.json", with_safety=False,
                       with_variants=False)
    for k in ("confirmed_ratio", "confirmed_ratio_ci95", "confirmed_ratio_stationary",
              "confirmed_ratio_moving", "pallets_in_envelope_stationary",
              "pallets_in_envelope_moving", "stationary_scans"):
        assert k in res
    assert res["pallets_in_envelope"] == (res["pallets_in_envelope_stationary"]
                                          + res["pallets_in_envelope_moving"])
    assert set(res["pools"]["laser_draws"]) == {"stationary", "moving"}


def test_pool_selections_follow_the_pools_as_they_grow():
    p = _pools(recall1=False, recall3=True, e1=0.05, e3=0.0)
    assert p.laser_p_detect(3.0, 0.0, 1) == 0.0
    for d in np.linspace(2.0, 4.0, 200):  # the rendered tier keeps appending
        p.laser_recall.append((float(d), 0.0, True, 1))
    assert p.laser_p_detect(3.0, 0.0, 1) > 0.5


def test_camera_fooling_objects_keep_clear_of_the_recorded_laser_false_positive(monkeypatch):
    """A recorded laser FP is a laser-fooling object: a camera-fooling object next to it
    would be one object fooling both sensors (outside the target)."""
    import services.fusion.qualify as q
    from services.fusion.fuse import FusionConfig, reference_height
    from services.fusion.synthetic import floor_point

    cal = default_calibration()
    ghost = [3.0, 0.3, 0.0]
    pools = Pools(laser_fp=[(ghost, C_L.tolist(), 1), (ghost, C_L.tolist(), 3)])
    seen: list[float] = []
    real = q.fuse

    def spy(lasers, cams, *a, **k):
        if any(np.allclose(x.pose, ghost) for x in lasers):
            for c in cams:
                f = floor_point(cal, c.peak, reference_height(cal, FusionConfig()))
                if f is not None:
                    seen.append(float(np.hypot(*(f - ghost[:2]))))
        return real(lasers, cams, *a, **k)

    monkeypatch.setattr(q, "fuse", spy)
    # standing still: the floor point of a camera id is then off its object only by the
    # pixel noise (ASSUMED 4 px) and the vehicle's calibration error
    cc = CampaignConfig(seed=5, scenes=200, separation_trials=0, moving_fraction=0.0)
    run_statistical(cc, pools, cal, FusionConfig())
    assert len(seen) > 100
    assert min(seen) > cc.clearance_m - 0.25


def test_recall_is_drawn_from_the_pallets_own_yaw_class():
    """Envelope pallets (|yaw| ≤ 15°) must not inherit the misses of 15–30° yaw."""
    from services.fusion.qualify import Pools

    p = Pools(source="rendered")
    for d in np.linspace(2.0, 4.0, 40):
        p.laser_recall.append((float(d), 0.05, True, 1))  # small yaw: found
        p.laser_recall.append((float(d), 0.45, False, 1))  # 26°: missed
        p.camera_recall.append((float(d), True, 0.05))
        p.camera_recall.append((float(d), False, -0.45))
    assert p.laser_p_detect(3.0, 0.1, 1) == 1.0 and p.laser_p_detect(3.0, 0.4, 1) == 0.0
    assert p.camera_p_detect(3.0, -0.1) == 1.0 and p.camera_p_detect(3.0, 0.3) == 0.0
    legacy = Pools(source="rendered", camera_recall=[[float(d), True] + [float("nan")]
                                                      for d in np.linspace(2, 4, 30)])
    assert legacy.camera_p_detect(3.0, 0.4) == 1.0  # unknown yaw: every class
    for d in np.linspace(2.0, 4.0, 40):  # peak errors: 0 px at small yaw, 20 px at 26°
        p.camera_tp.append((float(d), [0.0, 0.0], np.eye(2).tolist(), 1.0, 0.05))
        p.camera_tp.append((float(d), [20.0, 0.0], np.eye(2).tolist(), 1.0, 0.45))
    rng = np.random.default_rng(0)
    assert all(p.camera_error(3.0, rng, 0.1)[0][0] == 0.0 for _ in range(20))
    assert all(p.camera_error(3.0, rng, -0.4)[0][0] == 20.0 for _ in range(20))
