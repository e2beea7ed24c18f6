"""Qualification bookkeeping: scoring must count false confirmations and envelope misses."""

import json

import numpy as np
import pytest

from calibration.file import default_calibration
from forksight.cli.main import main
from services.fusion.fuse import fuse
from services.fusion.qualify import CampaignConfig, Pools, evaluate, run_campaign
from services.fusion.synthetic import camera_id, laser_id, true_pixel

C_L = np.diag([0.01, 0.012, np.deg2rad(1.0)]) ** 2
C_C = np.eye(2) * 9.0


def test_evaluate_counts_false_confirmation_and_misses():
    cal = default_calibration()
    cc = CampaignConfig()
    truth = np.array([[2.5, 0.2, 0.0], [3.0, -0.6, 0.1]])
    ghost = np.array([4.0, 1.0, 0.0])  # nothing there, but both sensors "see" it
    ids = [laser_id(truth[0], C_L, None), laser_id(ghost, C_L, None)]
    uv, z = true_pixel(cal, [truth[0, :2], ghost[:2]])
    cams = [camera_id(uv[0], z[0], cal, C_C, None), camera_id(uv[1], z[1], cal, C_C, None)]
    t = evaluate(fuse(ids, cams, cal, 0, 0), truth, np.array([True, True]), cc)
    assert t.confirmed == 2 and t.confirmed_false == 1 and t.laser_fp == 1
    assert t.in_envelope == 2 and t.env_confirmed == 1 and t.env_laser_found == 1
    s = t.summary()
    assert s["confirmed_ratio"] == pytest.approx(0.5)


def test_evaluate_keeps_laser_hidden_pallets_out_of_the_envelope():
    """A pallet whose face the laser cannot see is counted apart, not as a laser miss."""
    cal = default_calibration()
    cc = CampaignConfig()
    truth = np.array([[2.5, 0.2, 0.0], [3.5, 0.3, 0.0]])  # the second stands behind the first
    ids = [laser_id(truth[0], C_L, None)]
    uv, z = true_pixel(cal, [truth[0, :2], truth[1, :2]])
    cams = [camera_id(uv[k], z[k], cal, C_C, None) for k in range(2)]
    fused = fuse(ids, cams, cal, 0, 0)
    seen = np.array([True, True])
    t = evaluate(fused, truth, seen, cc, laser_hidden=np.array([False, True]))
    assert t.in_envelope == 1 and t.env_confirmed == 1 and t.in_envelope_laser_hidden == 1
    assert t.env_laser_hidden_confirmed == 0 and t.summary()["confirmed_ratio"] == 1.0
    t2 = evaluate(fused, truth, seen, cc)  # without the truth flag: a laser miss
    assert t2.in_envelope == 2 and t2.summary()["confirmed_ratio"] == pytest.approx(0.5)


def test_statistical_campaign_small(tmp_path):
    res = run_campaign(CampaignConfig(scenes=30, seed=3, separation_trials=10),
                       pools_path=tmp_path / "none.json", with_safety=False)
    st = res["tiers"]["statistical"]
    assert res["scenes"] == 30 and res["tiers"]["rendered"] is None
    assert st["laser_false_positives"] >= 30  # every scene carries a laser-fooling object
    assert "ASSUMED" in st["what"] and res["pools"]["source"] == "assumed"
    assert 0.0 <= res["confirmed_ratio"] <= 1.0
    assert res["variants"]["size_gate_only"]["statistical"]["scenes"] == 30
    assert res["variants"]["size_gate_only"]["config"]["max_depth_ambiguity_m"] is None
    assert res["variants"]["depth_gate_only"]["config"]["max_depth_ambiguity_m"] == 1.0
    thesis = res["variants"]["thesis"]["config"]
    assert thesis["size_gate"] is None and thesis["max_depth_ambiguity_m"] is None
    assert set(res["separation_study"]["confirmed_share"]) >= {"0.1", "1.2"}


def test_pools_roundtrip(tmp_path):
    p = Pools(laser_tp=[(2.0, [0.01, 0.0, 0.0], C_L.tolist())], scenes=1, source="rendered",
              camera_tp=[(2.0, [1.0, -1.0], C_C.tolist(), 1.1 + 0.01 * k) for k in range(30)])
    p.save(tmp_path / "p.json")
    q = Pools.load(tmp_path / "p.json")
    assert q.scenes == 1 and np.allclose(q.laser_tp[0][2], C_L)
    ratio, tol = q.size_gate()
    assert 1.2 < ratio < 1.3 and tol >= 0.15


def test_cli_json_and_bad_input(tmp_path, capsys):
    out = tmp_path / "f.json"
    with pytest.raises(SystemExit) as e:
        main(["qualify", "fusion", "--scenes", "0", "--rendered", "0"])
    assert e.value.code == 2
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main(["qualify", "fusion", "--scenes", "10", "--json", str(out), "--no-safety",
              "--pools", str(tmp_path / "none.json"), "--separation-trials", "10"])
    assert e.value.code == 0
    d = json.loads(out.read_text())
    for k in ("scenes", "pallets_in_envelope", "confirmed_ratio", "confirmed_false"):
        assert k in d
    assert json.loads(capsys.readouterr().out)["scenes"] == 10


def test_safety_figures_from_safety_campaign_file(tmp_path):
    from services.fusion.qualify import safety_metrics

    none = safety_metrics(doc_dir=tmp_path)
    assert none["p_excess_max"] is None and "safety_reason" in none
    (tmp_path / "safety_grid.json").write_text(json.dumps(
        {"grid": {"p_excess_max": -0.001, "n_cases": 3, "n_mc": 10},
         "impact": {"pick_impact_rate": 0.0002, "trials": 5, "pick": 4}}))
    got = safety_metrics(doc_dir=tmp_path)
    assert got["p_excess_max"] == -0.001 and got["pick_impact_rate"] == 0.0002
    assert "safety_reason" not in got


def test_true_pair_distances_split_by_yaw_and_envelope():
    """The eq. 5.9 statistic of true pairs per |θ| bin and inside the envelope: each pair
    lands in its own bin, merged tallies keep the three lists aligned."""
    from services.fusion.qualify import Tally

    a = Tally(true_pair_mhd=[1.0, 2.0], true_pair_yaw_deg=[5.0, 18.0],
              true_pair_env=[True, False])
    b = Tally(true_pair_mhd=[3.0, 0.5], true_pair_yaw_deg=[25.0, 40.0],
              true_pair_env=[False, True])
    a.add(b)
    s = a.summary()
    by = s["true_pair_mahalanobis_by_yaw"]
    assert [by[k]["n"] for k in ("0-15", "15-22", "22-30", "30-90")] == [1, 1, 1, 1]
    assert by["22-30"]["mean_d2"] == pytest.approx(9.0)
    env = s["true_pair_mahalanobis_in_envelope"]
    assert env["n"] == 2 and env["mean_d2"] == pytest.approx((1.0 + 0.25) / 2)
    assert s["true_pair_mahalanobis"]["share_below_3"] == pytest.approx(0.75)
    assert Tally().summary()["true_pair_mahalanobis_in_envelope"] is None
