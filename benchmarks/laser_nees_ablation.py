"""Controlled experiments on the laser covariance: mean NEES of the reported covariance
on random poses with one simulator effect switched off at a time (docs/qualification/
laser_method.md, "Controlled experiments").

Run:  .venv/bin/python benchmarks/laser_nees_ablation.py [--n 150] [CASE ...]
Cases: default no_bearing no_mixed all_blend no_divergence no_quant unworn (all when none given).
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from forksight.geometry import Pose2, wrap_angle
from forksight.profiles import pallet_profile
from forksight.uncertainty import nees_band
from services.laser.config import LaserConfig
from services.laser.identifier import identify_prepared
from services.laser.preprocess import prepare
from services.laser.qualify import CampaignConfig, Simulator, pallet_scene

CASES: dict[str, tuple[dict, float]] = {
    "default": ({}, 1.0),
    "no_bearing": ({"bearing_sigma_deg": 0.0}, 1.0),
    "no_mixed": ({"mixed_pixel": 0.0}, 1.0),  # every edge beam returns the first echo
    "all_blend": ({"mixed_pixel": 1.0}, 1.0),  # every edge beam returns the blend (no bias)
    "no_divergence": ({"divergence_deg": 0.0}, 1.0),  # no footprint, no mixed pixels
    "no_quant": ({"range_quantum": 0.0}, 1.0),
    "unworn": ({}, 0.0),
}


def run(name: str, n: int, seed: int, cfg: LaserConfig) -> dict:
    kw, worn = CASES[name]
    sim = Simulator(CampaignConfig())
    sim.model = sim.model.with_(**kw)
    prof = pallet_profile("epal")
    rng = np.random.default_rng(seed)
    E, C = [], []
    for i in range(n):
        k = (1, 3, 5)[i % 3]
        d, lat = rng.uniform(1.5, 4.5), rng.uniform(-0.6, 0.6)
        yaw = math.radians(rng.uniform(-30, 30))
        scans, truth = sim.scans(pallet_scene(rng, worn), Pose2(-d, lat, yaw), k, rng)
        acc = [x for x in identify_prepared(prepare(scans, cfg), prof, cfg) if x.accepted]
        if acc:
            e = acc[0].pose - truth[0]
            e[2] = wrap_angle(e[2])
            E.append(e)
            C.append(acc[0].covariance)
    E, C = np.array(E), np.array(C)
    nees = np.einsum("ni,nij,nj->n", E, np.linalg.inv(C), E)
    z2 = (E**2 / np.einsum("nii->ni", C)).mean(axis=0)
    return {"case": name, "n": len(E), "missed": n - len(E), "nees_mean": float(nees.mean()),
            "band95": nees_band(len(E), 3), "z2_xyt": [round(float(v), 3) for v in z2]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("cases", nargs="*", default=list(CASES))
    ap.add_argument("--n", type=int, default=150)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--divergence", type=float, default=None,
                    help="identifier's beam_divergence_deg (0 = footprint term off)")
    a = ap.parse_args()
    cfg = LaserConfig()
    if a.divergence is not None:
        cfg = cfg.with_(beam_divergence_deg=a.divergence)
    for c in a.cases:
        print(run(c, a.n, a.seed, cfg), flush=True)


if __name__ == "__main__":
    main()
