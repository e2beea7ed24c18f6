"""Per-axis honesty of the laser covariance at fixed poses: mean e²/σ² of x, y, θ and the
NEES, by distance × yaw × scan count (docs/qualification/laser_method.md, session 6).

The campaign's single mean NEES can sit at 3 while θ is optimistic and x, y pessimistic;
this looks at each axis where it happens. ``--set`` changes the identifier
(``LaserConfig``), ``--sim`` the simulated scanner (``LaserModel``), e.g. a noise-free
sensor to isolate the block wear: ``--sim range_sigma=1e-6 bearing_sigma_deg=1e-6
mixed_pixel=0``.

Run:  OMP_NUM_THREADS=1 .venv/bin/python benchmarks/laser_axis_consistency.py [--n 200]
      [--seed 5] [--set FIELD=VALUE ...] [--sim FIELD=VALUE ...] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

from forksight.geometry import Pose2, wrap_angle
from forksight.profiles import pallet_profile
from services.laser.config import LaserConfig
from services.laser.identifier import identify_prepared
from services.laser.preprocess import prepare
from services.laser.qualify import CampaignConfig, Simulator, pallet_scene

DISTANCES = (1.5, 2.1, 3.0, 4.0)
YAWS_DEG = (0.0, 15.0)
SCANS = (1, 5)
PROFILE = pallet_profile("epal")


def overrides(items: list[str], base: object) -> dict:
    """FIELD=VALUE strings → typed keyword arguments for ``base.with_``."""
    out = {}
    for it in items:
        k, v = it.split("=", 1)
        cur = getattr(base, k)
        out[k] = type(cur)(float(v)) if not isinstance(cur, bool) else v.lower() in ("1", "true")
    return out


def emit(out: dict, path: str | None) -> None:
    """The result as indented JSON on stdout and, if ``path``, in that file."""
    print(json.dumps(out, indent=1))
    if path:
        with open(path, "w") as fh:
            json.dump(out, fh, indent=1)


def cell(sim: Simulator, cfg: LaserConfig, d: float, yaw: float, n_scans: int, n: int,
         rng: np.random.Generator) -> dict:
    """Up to ``n`` identifications (3n requests at most) of a fresh worn pallet at one pose."""
    rows, requests = [], 0
    while len(rows) < n and requests < 3 * n:
        requests += 1
        scans, truth = sim.scans(pallet_scene(rng, 1.0), Pose2(-d, 0.0, math.radians(yaw)),
                                 n_scans, rng)
        acc = [x for x in identify_prepared(prepare(scans, cfg), PROFILE, cfg) if x.accepted]
        if not acc:
            continue
        e = acc[0].pose - truth[0]
        e[2] = wrap_angle(e[2])
        C = acc[0].covariance
        rows.append(np.r_[e**2 / np.diag(C), e @ np.linalg.solve(C, e), e**2, np.diag(C)])
    r = np.array(rows).reshape(-1, 10)
    to = np.array([1e3, 1e3, 180e3 / math.pi])  # mm, mm, millidegrees
    return {"distance": d, "yaw_deg": yaw, "scans": n_scans, "requests": requests,
            "identified": len(r), "z2": r[:, :3].mean(axis=0).round(3).tolist(),
            "nees": round(float(r[:, 3].mean()), 3),
            "rms_error": (np.sqrt(r[:, 4:7].mean(axis=0)) * to).round(2).tolist(),
            "rms_sigma": (np.sqrt(r[:, 7:10].mean(axis=0)) * to).round(2).tolist()}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE")
    ap.add_argument("--sim", nargs="*", default=[], metavar="FIELD=VALUE")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    sim = Simulator(CampaignConfig())
    sim.model = sim.model.with_(**overrides(a.sim, sim.model))
    cfg = LaserConfig().with_(**overrides(a.set, LaserConfig()))
    rng = np.random.default_rng(a.seed)
    cells = []
    for d in DISTANCES:
        for yaw in YAWS_DEG:
            for k in SCANS:
                c = cell(sim, cfg, d, yaw, k, a.n, rng)
                cells.append(c)
                print(f"d {d:.1f} m yaw {yaw:4.1f}° {k} scan(s): {c['identified']}/"
                      f"{c['requests']}  e²/σ² x, y, θ = {c['z2']}  NEES {c['nees']:.2f}  "
                      f"rms error {c['rms_error']} vs σ {c['rms_sigma']} (mm, mm, mdeg)",
                      file=sys.stderr, flush=True)
    z2 = np.array([c["z2"] for c in cells])
    out = {"seed": a.seed, "n": a.n, "set": a.set, "sim": a.sim, "cells": cells,
           "z2_mean_over_cells": z2.mean(axis=0).round(3).tolist(),
           "nees_mean_over_cells": round(float(np.mean([c["nees"] for c in cells])), 3)}
    emit(out, a.json)


if __name__ == "__main__":
    main()
