"""End-to-end safety on simulated scans with the real laser identifier (ground truth known).

Per scene: one EPAL at 1.5–5 m, bearing ±15°, yaw ±15°, in a racked aisle; the vehicle's
*reported* vehicle→laser calibration differs from the true mounting by a draw from its
covariance; 5 scans from the true laser pose → ``services.laser.identifier.identify`` →
(camera confirmation assumed: this campaign tests laser + safety) → ``decide`` with the
reported calibration and the scan → for PICK decisions the straight entry from the planned
reference pose is checked against the *true* pallet with the exact brute-force geometry.
Also reports the NEES of the identifier's covariance (its honesty is what P relies on).

    .venv/bin/python benchmarks/safety_sim_identifier.py [--n 200] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from calibration.file import default_calibration
from forksight.geometry import Pose2
from forksight.messages import FusedIdentification, PickRequest
from forksight.profiles import fork_profile, pallet_profile
from forksight.sim.builders import add_warehouse
from forksight.sim.laser import laser_model, simulate_scan
from forksight.sim.rig import Rig
from forksight.sim.scene import PalletInstance, Scene
from forksight.uncertainty import nees_band
from services.safety.chain import chain_pose
from services.safety.montecarlo import entry_collides
from services.safety.policy import SafetyConfig, decide

OUT = Path(__file__).resolve().parents[1] / "docs" / "qualification" / "safety_sim_identifier.json"


def _reason_kind(reason: str) -> str:
    for key in (
        "curvature",
        "footprint",
        "fork-entry",
        "in front of the body",
        "p_min",
        "cannot improve",
        "closer than",
        "not confirmed",
        "blocked",
    ):
        if key in reason:
            return key
    return reason[:40]


def main() -> None:
    from services.laser.identifier import identify

    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scans", type=int, default=5)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    rig = Rig()
    cal0 = default_calibration()
    cfg = SafetyConfig()
    pal, fk = pallet_profile("epal"), fork_profile("default")
    standoff = fk.tine_length + cfg.standoff_margin
    true_v2l = rig.vehicle_T_laser.to_pose2()
    model = laser_model(cal0.laser_model)
    counts = {"PICK": 0, "APPROACH": 0, "REJECT": 0, "NO_PALLET": 0}
    nees, impacts, blind_hits, found = [], 0, 0, 0
    reject_reasons: dict[str, int] = {}
    for i in range(a.n):
        d = rng.uniform(1.5, 5.0)
        b = np.deg2rad(rng.uniform(-15, 15))
        yaw = np.deg2rad(rng.uniform(-15, 15))
        l2p_true = Pose2(d * np.cos(b), d * np.sin(b), yaw)
        world_T_pallet = true_v2l.compose(l2p_true)  # vehicle at the world origin
        scene = Scene()
        add_warehouse(scene, rng)
        scene.add_pallet(PalletInstance(f"p{i}", world_T_pallet), rng)
        w_T_l = rig.world_T_laser(Pose2())
        scans = [
            simulate_scan(scene, w_T_l, model, rng, t_ns=10**9 * i + k * 40_000_000)
            for k in range(a.scans)
        ]
        reported = replace(
            cal0,
            vehicle_T_laser=cal0.vehicle_T_laser
            + rng.multivariate_normal(np.zeros(3), cal0.vehicle_T_laser_cov),
        )
        ids = identify(scans, "epal")
        ids = [x for x in ids if np.hypot(x.x - l2p_true.x, x.y - l2p_true.y) < 0.3]
        if not ids:
            counts["NO_PALLET"] += 1
            continue
        found += 1
        lid = ids[0]
        e = lid.pose - l2p_true.as_array()
        e[2] = np.angle(np.exp(1j * e[2]))
        nees.append(float(e @ np.linalg.solve(lid.cov, e)))
        fused = [
            FusedIdentification(
                laser=lid,
                distance=float(np.hypot(lid.x, lid.y)),
                visible=True,
                confirmed=True,
                reason="assumed",
            )
        ]
        dec = decide(PickRequest(), fused, reported, scans[-1].points(), cfg)
        counts[dec.decision.value] += 1
        if dec.decision.value == "REJECT":
            why = _reason_kind(dec.reasons[-1])
            reject_reasons[why] = reject_reasons.get(why, 0) + 1
        ref_est = chain_pose(np.r_[reported.vehicle_T_laser, lid.pose], standoff)
        start = world_T_pallet.inverse().compose(Pose2.from_array(ref_est)).as_array()
        hit = bool(entry_collides(start, pal, fk, standoff, cfg.clearance, cfg.body_width / 2)[0])
        blind_hits += hit
        impacts += hit and dec.decision.value == "PICK"
    nees_a = np.asarray(nees)
    band = nees_band(len(nees_a), 3) if len(nees_a) else (None, None)
    res = {
        "scenes": a.n,
        "identified": found,
        "decisions": counts,
        "reject_reasons": reject_reasons,
        "impacts_among_pick": int(impacts),
        "pick_impact_rate": impacts / counts["PICK"] if counts["PICK"] else None,
        "impacts_if_forked_blindly": int(blind_hits),
        "identifier_nees_mean": float(nees_a.mean()) if len(nees_a) else None,
        "identifier_nees_band95": band,
        "identifier_nees_median": float(np.median(nees_a)) if len(nees_a) else None,
        "seed": a.seed,
    }
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(res, indent=1))
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
