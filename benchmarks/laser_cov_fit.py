"""Fit of the laser covariance's model-imperfection terms (``LaserConfig.theta_floor_deg``,
``wear_cov_scale``) on seeds disjoint from the qualification campaigns' (2026–2029) and from
the unit tests'.

The first-order Censi covariance (eq. 3.14) budgets the block wear term by term, but a
worn pallet's θ error is larger than it predicts: with a noise-free sensor, wear alone gives
≈ 0.21° more θ error at 1.5 m than its wear part (laser_method.md, session 6: which points
are seen and how they are associated depends on the wear itself, and a first-order
propagation cannot see that). This script collects identifications of worn pallets with
their covariance split into the sensor + footprint part C_s and the block-tolerance part
C_w, and fits, with C = C_s + k C_w + σ_θ0² e_θ e_θᵀ,

- ``theta_floor`` (adopted in session 7): k = 1 (Censi as derived) and σ_θ0 such that the
  mean NEES is 3;
- ``common`` (sessions 4–6): σ_θ0 = 0 and k such that the mean NEES is 3;
- ``ml``: k and σ_θ0 by maximum likelihood of the errors under N(0, C), for comparison.

Poses: ``--n`` random ones per seed as in the campaign's NEES test (1.5–4.5 m, ±0.6 m,
±30°) and ``--grid-reps`` requests per campaign configuration (3 movements × 6 positions ×
5 orientations × 1/3/5 scans, each a fresh worn pallet with the campaign's clutter, one
random stream per configuration) — the population the campaign's NEES is measured on.
Why the fit set grew (session 7): with ~1,000 identifications its mean NEES has a standard
error of ≈ 0.08, while a campaign tests it on ~27,000 to ± 0.029.

Run:  OMP_NUM_THREADS=1 .venv/bin/python benchmarks/laser_cov_fit.py [--seeds 101 102]
      [--n 500] [--grid-reps 0] [--jobs 2] [--json docs/qualification/laser_cov_fit.json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402
from scipy.optimize import brentq, minimize  # noqa: E402

from forksight.geometry import Pose2, wrap_angle  # noqa: E402
from forksight.profiles import pallet_profile  # noqa: E402
from forksight.uncertainty import nees_band  # noqa: E402
from services.laser.config import LaserConfig  # noqa: E402
from services.laser.identifier import identify_prepared  # noqa: E402
from services.laser.preprocess import prepare  # noqa: E402
from services.laser.qualify import (  # noqa: E402
    MOVEMENTS,
    ORIENTATIONS_DEG,
    SCAN_COUNTS,
    CampaignConfig,
    Simulator,
    is_correct,
    laser_positions,
    pallet_scene,
)

KEYS = ("E", "Cs", "Cw", "S", "D", "grid")


def random_poses(seed: int, n: int) -> list[tuple[Pose2, int]]:
    """Random poses as in the campaign's NEES test."""
    rng = np.random.default_rng([seed, 1])
    return [(Pose2(-rng.uniform(1.5, 4.5), rng.uniform(-0.6, 0.6),
                   math.radians(rng.uniform(-30, 30))), (1, 3, 5)[i % 3]) for i in range(n)]


def grid_configs() -> list[tuple[Pose2, int]]:
    cc = CampaignConfig()
    return [(Pose2(x, y, math.radians(o)), n) for mv in MOVEMENTS
            for x, y in laser_positions(mv, cc.positions, cc.step)
            for o in ORIENTATIONS_DEG for n in SCAN_COUNTS]


def collect(seed: int, n: int, grid_reps: int, cfg: LaserConfig) -> dict[str, np.ndarray]:
    """Correct identifications with their covariance parts (the campaign's definition of
    correct: an error beyond ±5 cm / ±3° is a false identification, not a NEES sample)."""
    sim = Simulator(CampaignConfig())
    prof = pallet_profile("epal")
    rows: dict[str, list] = {k: [] for k in KEYS}
    jobs: list[tuple[Pose2, int, np.random.Generator, int, bool]] = []
    rng = np.random.default_rng(seed)
    jobs += [(lp, k, rng, 1, False) for lp, k in random_poses(seed, n)]
    if grid_reps:
        jobs += [(lp, k, np.random.default_rng([seed, 2, j]), grid_reps, True)
                 for j, (lp, k) in enumerate(grid_configs())]
    t0 = time.perf_counter()
    for i, (lp, k, r, reps, grid) in enumerate(jobs):
        for _ in range(reps):
            scans, truth = sim.scans(pallet_scene(r, 1.0), lp, k, r)
            acc = [d for d in identify_prepared(prepare(scans, cfg), prof, cfg) if d.accepted]
            if acc and is_correct(acc[0].pose, truth[0], sim.cc):
                e = acc[0].pose - truth[0]
                e[2] = wrap_angle(e[2])
                for key, v in zip(KEYS, (e, *acc[0].cov_parts, k, math.hypot(lp.x, lp.y),
                                         grid), strict=True):
                    rows[key].append(v)
        if (i + 1) % 50 == 0 or i + 1 == len(jobs):
            print(f"seed {seed}: {i + 1}/{len(jobs)} poses, {len(rows['E'])} identifications, "
                  f"{time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    return {k: np.array(v) for k, v in rows.items()}


Params = tuple[float, float]  # (k, σ_θ0 in rad)


def cov(d: dict[str, np.ndarray], p: Params) -> np.ndarray:
    C = d["Cs"] + p[0] * d["Cw"]
    C[:, 2, 2] += p[1] ** 2
    return C


def nees(d: dict[str, np.ndarray], p: Params) -> np.ndarray:
    C = cov(d, p)
    return np.einsum("ni,ni->n", d["E"], np.linalg.solve(C, d["E"][..., None])[..., 0])


def neg_log_likelihood(d: dict[str, np.ndarray], p: Params) -> float:
    sign, logdet = np.linalg.slogdet(cov(d, p))
    if (sign <= 0).any():
        return math.inf
    return float(0.5 * (logdet + nees(d, p)).sum())


def fit_theta_floor(d: dict[str, np.ndarray]) -> Params:
    return 1.0, float(brentq(lambda s: nees(d, (1.0, s)).mean() - 3.0, 0.0, 0.05))


def fit_common(d: dict[str, np.ndarray]) -> Params:
    return float(brentq(lambda k: nees(d, (k, 0.0)).mean() - 3.0, 0.2, 5.0)), 0.0


def fit_ml(d: dict[str, np.ndarray]) -> Params:
    r = minimize(lambda p: neg_log_likelihood(d, (math.exp(p[0]), math.exp(p[1]))),
                 x0=[0.0, math.log(2e-3)], method="Nelder-Mead",
                 options={"xatol": 1e-4, "fatol": 1e-4})
    return float(math.exp(r.x[0])), float(math.exp(r.x[1]))


def show(p: Params) -> dict[str, float]:
    return {"wear_cov_scale": round(p[0], 4), "theta_floor_deg": round(math.degrees(p[1]), 4)}


def subset(d: dict[str, np.ndarray], m: np.ndarray) -> dict[str, np.ndarray]:
    return {k: v[m] for k, v in d.items()}


def summary(d: dict[str, np.ndarray], k: Params) -> dict:
    if len(d["E"]) == 0:
        return {"n": 0}
    v = nees(d, k)
    C = cov(d, k)
    lo, hi = nees_band(len(v), 3)
    return {"n": len(v), "nees_mean": round(float(v.mean()), 4),
            "band95": [round(lo, 4), round(hi, 4)], "in_band": bool(lo <= v.mean() <= hi),
            "per_axis_z2": (d["E"] ** 2 / np.einsum("nii->ni", C)).mean(axis=0).round(3).tolist()}


def breakdown(d: dict[str, np.ndarray], k: Params) -> dict:
    out = {"all": summary(d, k), "grid": summary(subset(d, d["grid"]), k),
           "random": summary(subset(d, ~d["grid"]), k)}
    out["by_scans"] = {str(n): summary(subset(d, d["S"] == n), k) for n in SCAN_COUNTS}
    edges = (0.0, 2.0, 2.5, 3.0, 3.5, 10.0)
    out["by_distance"] = {f"{a:.1f}-{b:.1f}": summary(subset(d, (d["D"] >= a) & (d["D"] < b)), k)
                          for a, b in zip(edges[:-1], edges[1:], strict=True)}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[101, 102])
    ap.add_argument("--n", type=int, default=500, help="random poses per seed")
    ap.add_argument("--grid-reps", type=int, default=0,
                    help="requests per campaign configuration per seed (270 configurations)")
    ap.add_argument("--jobs", type=int, default=1, help="seeds collected in parallel")
    ap.add_argument("--json", default=None)
    ap.add_argument("--cache", default=None, metavar="DIR",
                    help="keep / reuse each seed's collected identifications (.npz)")
    ap.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE",
                    help="LaserConfig overrides, e.g. wear_visibility=0")
    a = ap.parse_args()
    kw = {k: type(getattr(LaserConfig(), k))(float(v)) for k, v in (x.split("=") for x in a.set)}
    cfg = LaserConfig().with_(**kw)
    todo, parts = [], {}
    for s in a.seeds:
        f = Path(a.cache or ".", f"cov_fit_{s}_{a.n}_{a.grid_reps}.npz")
        if a.cache and f.exists():
            parts[s] = dict(np.load(f))
        else:
            todo.append(s)
    with ProcessPoolExecutor(max(1, a.jobs)) as ex:
        for s, p in zip(todo, ex.map(collect, todo, [a.n] * len(todo),
                                     [a.grid_reps] * len(todo), [cfg] * len(todo)),
                        strict=True):
            parts[s] = p
            if a.cache:
                Path(a.cache).mkdir(parents=True, exist_ok=True)
                np.savez(Path(a.cache, f"cov_fit_{s}_{a.n}_{a.grid_reps}.npz"), **p)
    pool = {key: np.concatenate([parts[s][key] for s in a.seeds]) for key in KEYS}
    fits = {"theta_floor": fit_theta_floor(pool), "common": fit_common(pool), "ml": fit_ml(pool)}
    current = (cfg.wear_cov_scale, math.radians(cfg.theta_floor_deg))
    out = {"seeds": a.seeds, "n_random_per_seed": a.n, "grid_reps_per_seed": a.grid_reps,
           "fits": {k: show(p) for k, p in fits.items()}, "current": show(current),
           "uncorrected": breakdown(pool, (1.0, 0.0)),
           **{f"at_{k}": breakdown(pool, p) for k, p in fits.items()},
           "at_current": breakdown(pool, current),
           "per_seed_at_current": {str(s): summary(parts[s], current) for s in a.seeds},
           "per_seed_fits": {str(s): {k: show(f(parts[s])) for k, f in
                                      (("theta_floor", fit_theta_floor), ("common", fit_common))}
                             for s in a.seeds}}
    print(json.dumps({x: out[x] for x in ("fits", "current", "per_seed_fits",
                                          "per_seed_at_current")}, indent=1))
    for name in ("uncorrected", "at_common", "at_theta_floor", "at_ml", "at_current"):
        b = out[name]
        print(name, "all", b["all"], "\n   grid", b["grid"], "\n   random", b["random"])
        for dk, dv in b["by_distance"].items():
            print(f"   {dk} m", dv)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
