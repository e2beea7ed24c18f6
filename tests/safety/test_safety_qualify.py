"""The qualification helpers the fusion campaign calls (small runs)."""

from __future__ import annotations

from services.safety.policy import SafetyConfig
from services.safety.qualify import p_excess_grid, simulated_pick_impact_rate


def test_p_excess_grid_small():
    r = p_excess_grid(
        distances=(2.0, 5.0), angles_deg=(10.0,), cal_qualities=((0.003, 0.1),), n_mc=5000, seed=3
    )
    assert r["n_cases"] == 2 and len(r["cases"]) == 2
    assert r["p_excess_max"] <= 0.005 + 3 * max(c["mc_std"] for c in r["cases"])
    far, near = r["cases"][1], r["cases"][0]
    assert far["p_analytic"] < near["p_analytic"]  # lever arm of the calibration


def test_pick_filter_removes_impacts():
    """Forking every pallet blindly with a poor (but honestly reported) calibration hits
    blocks; among the PICK decisions of the same seeded trials impacts are rarer; with
    p_pick = 0 every trial is a PICK and the two rates coincide (the counting is right)."""
    kw = dict(n=80, seed=5, cal_sigma=(0.004, 0.3), distance_range=(1.5, 3.5))
    r = simulated_pick_impact_rate(**kw)
    assert r["pick"] + r["approach"] + r["reject"] == 80 and r["pick"] > 0
    assert r["impacts_all_if_forked_blindly"] > 0
    assert r["pick_impact_rate"] < r["impact_rate_all_if_forked_blindly"]
    everything = simulated_pick_impact_rate(**kw, config=SafetyConfig(p_pick=0.0, p_min=0.0))
    assert everything["pick"] == 80
    assert everything["pick_impact_rate"] == everything["impact_rate_all_if_forked_blindly"]
