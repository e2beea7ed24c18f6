"""Simulated camera render time at 1024×768, one core, per condition.

    .venv/bin/python benchmarks/simcam_speed.py [--frames 10] [--json OUT]

Renders the docs aisle scene (``demo_scene``, ~380 cuboids) from the default rig under
normal, low-light, backlight and blur+motion conditions; reports median / p90 wall time
and CPU time per frame plus the machine's load average (the CPU is shared, so the
wall-clock figure is only meaningful next to it).
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from forksight.sim.camera import DEMO_VEHICLE, ImageConditions, demo_scene, render_image  # noqa: E402
from forksight.sim.rig import Rig  # noqa: E402

CONDITIONS = {
    "normal": ImageConditions(),
    "low_light": ImageConditions(low_light=True),
    "backlight": ImageConditions(backlight=True),
    "blur_motion": ImageConditions(blur_sigma=1.5, motion_blur_px=6.0),
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    cv2.setNumThreads(1)
    rig = Rig()
    scene = demo_scene(1)
    wtc = rig.world_T_camera(DEMO_VEHICLE)
    render_image(scene, wtc, rig.intrinsics, np.random.default_rng(0))  # warm the caches
    out: dict[str, object] = {"cuboids": len(scene), "width": 1024, "height": 768}
    print(f"{len(scene)} cuboids, 1024×768, one core\n")
    print("| conditions | median ms | p90 ms | median CPU ms |\n|---|---|---|---|")
    for name, cond in CONDITIONS.items():
        wall, cpu = [], []
        for i in range(a.frames):
            t0, c0 = time.perf_counter(), time.process_time()
            render_image(scene, wtc, rig.intrinsics, np.random.default_rng(i), cond)
            wall.append(1e3 * (time.perf_counter() - t0))
            cpu.append(1e3 * (time.process_time() - c0))
        row = {
            "ms_median": float(np.median(wall)),
            "ms_p90": float(np.percentile(wall, 90)),
            "cpu_ms_median": float(np.median(cpu)),
        }
        out[name] = row
        print(f"| {name} | {row['ms_median']:.0f} | {row['ms_p90']:.0f} | "
              f"{row['cpu_ms_median']:.0f} |")
    out["load_average_1min"] = os.getloadavg()[0]
    print(f"\nload average (1 min): {out['load_average_1min']:.1f}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
