"""Safety qualification (issue 6): analytic P vs Monte Carlo over a grid, and the fork-impact
rate among simulated PICK decisions. Writes docs/qualification/safety_grid.json and prints a
summary.

    .venv/bin/python benchmarks/safety_grid.py [--n-mc 40000] [--trials 20000] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from services.safety.qualify import p_excess_grid, simulated_pick_impact_rate

OUT = Path(__file__).resolve().parents[1] / "docs" / "qualification"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n-mc", type=int, default=40000)
    ap.add_argument("--trials", type=int, default=20000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=OUT / "safety_grid.json")
    a = ap.parse_args()
    t0 = time.perf_counter()
    grid = p_excess_grid(n_mc=a.n_mc, seed=a.seed)
    t1 = time.perf_counter()
    imp = simulated_pick_impact_rate(n=a.trials, seed=a.seed + 1)
    t2 = time.perf_counter()
    res = {
        "grid": grid,
        "impact": imp,
        "seconds": {"grid": t1 - t0, "impact": t2 - t1},
        "seed": a.seed,
    }
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(res, indent=1))
    print(
        json.dumps(
            {
                "p_excess_max": grid["p_excess_max"],
                "p_excess_max_minus_2sigma": grid["p_excess_max_minus_2sigma"],
                "n_cases": grid["n_cases"],
                **{k: v for k, v in imp.items()},
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
