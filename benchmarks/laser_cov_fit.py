"""Fit of the laser covariance's block-tolerance scale (``LaserConfig.wear_cov_scale``) on
seeds disjoint from the qualification campaign's (2026) and from the unit tests'.

The first-order Censi covariance (eq. 3.14) budgets the block wear term by term; the
measured pose error has more variance than that (the *per-parameter* contributions agree,
the excess is in cross terms, i.e. which points are seen and how they are weighted
depends on the wear itself). This script collects identifications of worn pallets with
their covariance split into the sensor + footprint part and the wear part, and finds the
scale k of the wear part that makes the mean NEES of C_s + k C_w equal to 3.

Run:  OMP_NUM_THREADS=1 .venv/bin/python benchmarks/laser_cov_fit.py [--seeds 101 102]
      [--n 600] [--json docs/qualification/laser_cov_fit.json]
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
from scipy.optimize import brentq

from forksight.geometry import Pose2, wrap_angle
from forksight.profiles import pallet_profile
from forksight.uncertainty import nees_band
from services.laser.config import LaserConfig
from services.laser.identifier import identify_prepared
from services.laser.preprocess import prepare
from services.laser.qualify import (
    MOVEMENTS,
    ORIENTATIONS_DEG,
    CampaignConfig,
    Simulator,
    is_correct,
    laser_positions,
    pallet_scene,
)


def poses(seed: int, n: int) -> list[tuple[Pose2, int]]:
    """Random poses as in the campaign's NEES test, then the campaign's grid once."""
    rng = np.random.default_rng([seed, 1])
    out = [(Pose2(-rng.uniform(1.5, 4.5), rng.uniform(-0.6, 0.6),
                  math.radians(rng.uniform(-30, 30))), (1, 3, 5)[i % 3]) for i in range(n)]
    for mv in MOVEMENTS:
        for x, y in laser_positions(mv, 6, 0.30):
            for o in ORIENTATIONS_DEG:
                out.append((Pose2(x, y, math.radians(o)), int(rng.choice([1, 3, 5]))))
    return out


def collect(seed: int, n: int, cfg: LaserConfig) -> dict[str, np.ndarray]:
    sim = Simulator(CampaignConfig())
    prof = pallet_profile("epal")
    rng = np.random.default_rng(seed)
    E, Cs, Cw, S = [], [], [], []
    for lp, k in poses(seed, n):
        scans, truth = sim.scans(pallet_scene(rng, 1.0), lp, k, rng)
        acc = [d for d in identify_prepared(prepare(scans, cfg), prof, cfg) if d.accepted]
        if acc and is_correct(acc[0].pose, truth[0], sim.cc):
            e = acc[0].pose - truth[0]
            e[2] = wrap_angle(e[2])
            E.append(e)
            Cs.append(acc[0].cov_parts[0])
            Cw.append(acc[0].cov_parts[1])
            S.append(k)
    return {"E": np.array(E), "Cs": np.array(Cs), "Cw": np.array(Cw), "S": np.array(S)}


def nees(d: dict[str, np.ndarray], k: float) -> np.ndarray:
    C = d["Cs"] + k * d["Cw"]
    return np.einsum("ni,ni->n", d["E"], np.linalg.solve(C, d["E"][..., None])[..., 0])


def summary(d: dict[str, np.ndarray], k: float) -> dict:
    v = nees(d, k)
    C = d["Cs"] + k * d["Cw"]
    lo, hi = nees_band(len(v), 3)
    return {"n": len(v), "nees_mean": float(v.mean()), "band95": [lo, hi],
            "per_axis_z2": (d["E"] ** 2 / np.einsum("nii->ni", C)).mean(axis=0).round(3).tolist()}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[101, 102])
    ap.add_argument("--n", type=int, default=600)
    ap.add_argument("--json", default=None)
    ap.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE",
                    help="LaserConfig overrides, e.g. wear_visibility=0")
    a = ap.parse_args()
    kw = {k: type(getattr(LaserConfig(), k))(float(v)) for k, v in (x.split("=") for x in a.set)}
    cfg = LaserConfig().with_(**kw)
    parts = [collect(s, a.n, cfg) for s in a.seeds]
    pool = {key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
    k = float(brentq(lambda s: nees(pool, s).mean() - 3.0, 0.2, 5.0))
    out = {"seeds": a.seeds, "n_random_per_seed": a.n, "fitted_wear_cov_scale": k,
           "current_wear_cov_scale": cfg.wear_cov_scale,
           "at_scale_1": summary(pool, 1.0), "at_fitted": summary(pool, k),
           "at_current": summary(pool, cfg.wear_cov_scale),
           "per_seed_at_fitted": {str(s): summary(p, k) for s, p in zip(a.seeds, parts,
                                                                          strict=True)},
           "by_scans_at_fitted": {str(n): float(nees(pool, k)[pool["S"] == n].mean())
                                  for n in (1, 3, 5)}}
    print(json.dumps(out, indent=1))
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
