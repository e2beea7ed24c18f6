"""fuse() latency per image: time sync with odometry (§5.4, scan timing), eq. 5.1–5.8
projection with the 2×19 Jacobian, eq. 5.9 over all pairs, ambiguity rule, ray-twin and
size gates — on real-sized inputs (2 laser pallets + 2 laser ghosts, 3 camera ids), all of
them computed for real on every call (nothing cached between calls).

    .venv/bin/python benchmarks/fusion_fuse.py [--n 2000] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from calibration.file import default_calibration
from services.fusion.fuse import FusionConfig, fuse
from services.fusion.sync import Motion
from services.fusion.synthetic import camera_id, laser_id, true_pixel

T0 = 1_767_225_600 * 1_000_000_000


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    cal = default_calibration()
    C_l = np.diag([0.004, 0.004, np.deg2rad(0.4)]) ** 2
    C_c = np.diag([6.0, 1.5]) ** 2
    cases = []
    for _ in range(a.n):
        poses = [np.array([rng.uniform(1.5, 6.0), rng.uniform(-1.0, 1.0),
                           rng.uniform(-0.4, 0.4)]) for _ in range(4)]
        lasers = [laser_id(p, C_l, rng, T0) for p in poses]
        dt = float(rng.uniform(-0.1, 0.1))
        cams = []
        for p in poses[:3]:
            uv, z = true_pixel(cal, [p[:2]])
            cams.append(camera_id(uv[0], z[0], cal, C_c, rng, T0 + int(dt * 1e9)))
        motion = Motion(float(rng.uniform(0, 1)), float(rng.uniform(-0.3, 0.3)),
                        np.diag([0.02, 0.01, 0.002]) ** 2)
        cases.append((lasers, cams, T0 + int(dt * 1e9), motion))
    fc = FusionConfig()
    for lasers, cams, tc, m in cases[:50]:  # warm-up (imports, first-call allocations)
        fuse(lasers, cams, cal, None, tc, odometry=m, config=fc)
    ms = []
    for lasers, cams, tc, m in cases:
        t = time.perf_counter()
        fuse(lasers, cams, cal, None, tc, odometry=m, config=fc)
        ms.append((time.perf_counter() - t) * 1e3)
    v = np.asarray(ms)
    out = {"calls": int(v.size), "laser_ids": 4, "camera_ids": 3,
           "ms_median": float(np.median(v)), "ms_p90": float(np.quantile(v, 0.9)),
           "ms_p99": float(np.quantile(v, 0.99)), "ms_max": float(v.max()),
           "load_average_1min": os.getloadavg()[0]}
    text = json.dumps(out, indent=2)
    if a.json is not None:
        a.json.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
