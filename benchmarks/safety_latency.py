"""Decision latency: pick request → PickDecision with identifications already computed
(issue 6 target p99 ≤ 20 ms). Real work per call: measurement chain, admissible polygon
(cached per x band), inscribed ellipse, clothoid path, swept-footprint check on a 761-beam
scan's worth of points.

    .venv/bin/python benchmarks/safety_latency.py [--n 500]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from calibration.file import default_calibration
from forksight.messages import PickRequest
from services.safety.policy import decide
from services.safety.synthetic import make_fused


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=500)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    cal = default_calibration()
    # a warehouse-like scan: walls and clutter around, 761 points
    ang = np.linspace(-2.36, 2.36, 761)
    rho = rng.uniform(6.0, 12.0, 761)
    pts = np.column_stack([rho * np.cos(ang), rho * np.sin(ang)])
    cases = []
    for _ in range(a.n):
        d = rng.uniform(1.5, 5.0)
        s = rng.uniform(0.003, 0.012)
        cases.append(
            [
                make_fused(
                    d,
                    rng.uniform(-0.5, 0.5),
                    rng.uniform(-0.25, 0.25),
                    (s, s, np.deg2rad(rng.uniform(0.2, 1.0))),
                ),
                make_fused(d + 1.5, rng.uniform(1.0, 2.0), 0.0),
            ]
        )
    decide(PickRequest(), cases[0], cal, pts)  # warm-up (imports, first polygon)
    lat, cpu, kinds = [], [], {}
    for f in cases:
        t, c = time.perf_counter(), time.process_time()
        dec = decide(PickRequest(), f, cal, pts)
        lat.append((time.perf_counter() - t) * 1e3)
        cpu.append((time.process_time() - c) * 1e3)
        kinds[dec.decision.value] = kinds.get(dec.decision.value, 0) + 1
    lat, cpu = np.asarray(lat), np.asarray(cpu)
    print(
        json.dumps(
            {
                "n": a.n,
                "p50_ms": float(np.percentile(lat, 50)),
                "p99_ms": float(np.percentile(lat, 99)),
                "max_ms": float(lat.max()),
                "cpu_p50_ms": float(np.percentile(cpu, 50)),
                "cpu_p99_ms": float(np.percentile(cpu, 99)),
                "load_average_1min": os.getloadavg()[0],
                "decisions": kinds,
                "target_p99_ms": 20.0,
                "passed": bool(np.percentile(lat, 99) <= 20.0),
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
