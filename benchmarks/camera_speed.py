"""Camera identifier speed vs OpenCV 4's HOG people detector, same frames, one core.

    .venv/bin/python benchmarks/camera_speed.py [--frames 30] [--seed 910000] [--json OUT]

Times the full pipeline (pyramid, scores, NMS, score-map fusion, covariance, rejection,
correction) on 1024×768 simulated frames and on their 1024×250 floor-band ROI, and
``cv2.HOGDescriptor.detectMultiScale`` with the default people SVM on the same frames.
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import cv2  # noqa: E402

from services.camera.cli import DEFAULT_CAMERA_YAML, load_camera_config  # noqa: E402
from services.camera.evaluate import EvalConfig, _render, time_pipelines  # noqa: E402
from services.camera.identifier import CameraIdentifier  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--seed", type=int, default=910_000)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    cv2.setNumThreads(1)
    cfg = EvalConfig()
    frames = [_render(a.seed + i, False, cfg.distance, cfg.yaw_deg)[0] for i in range(a.frames)]
    _, det = load_camera_config(DEFAULT_CAMERA_YAML)  # the deployed detector settings
    det.roi = None
    res = time_pipelines(CameraIdentifier.load(None, det), frames, cfg.roi)
    res["ratio_full_vs_opencv_hog"] = res["ms_full_median"] / res["ms_opencv_hog_full_median"]
    res["load_average_1min"] = os.getloadavg()[0]
    print("| pipeline | median ms | p90 ms |\n|---|---|---|")
    print(f"| ours, 1024×768 | {res['ms_full_median']:.1f} | {res['ms_full_p90']:.1f} |")
    print(f"| ours, 1024×250 ROI | {res['ms_roi_median']:.1f} | {res['ms_roi_p90']:.1f} |")
    print(f"| OpenCV HOG people, 1024×768 | {res['ms_opencv_hog_full_median']:.1f} | "
          f"{res['ms_opencv_hog_full_p90']:.1f} |")
    print(f"ratio ours/OpenCV: {res['ratio_full_vs_opencv_hog']:.2f} "
          f"(1-min load average {res['load_average_1min']:.1f})")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=2)


if __name__ == "__main__":
    main()
