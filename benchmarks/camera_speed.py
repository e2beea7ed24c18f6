"""Camera identifier speed vs OpenCV 4's HOG people detector, same frames, one core.

    .venv/bin/python benchmarks/camera_speed.py [--frames 30] [--seed 910000] [--json OUT]
        [--model M.npz] [--over '{"image_scale": 0.85}']

Times the full pipeline (pyramid, scores, NMS, score-map fusion, covariance, rejection,
correction) on 1024×768 simulated frames and on their 1024×250 floor-band ROI, and
``cv2.HOGDescriptor.detectMultiScale`` with the default people SVM on the same frames.
Wall-clock medians (``time_pipelines``) and, in a second pass, CPU-time medians
(time.process_time, less sensitive to other jobs on a shared machine).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import cv2  # noqa: E402

from services.camera.cli import DEFAULT_CAMERA_YAML, load_camera_config  # noqa: E402
from services.camera.evaluate import (  # noqa: E402
    EvalConfig,
    _render,
    opencv_people_hog,
    time_pipelines,
)
from services.camera.identifier import CameraIdentifier, DetectorConfig  # noqa: E402


def cpu_times(idf: CameraIdentifier, frames: list, roi: tuple[int, int]) -> dict[str, float]:
    """CPU-time (process_time) medians, ms: full frame, ROI, OpenCV people HOG."""
    roi_idf = CameraIdentifier(idf.filt, DetectorConfig(**{**idf.config.to_dict(), "roi": roi}))
    runs = {"full": idf.identify, "roi": roi_idf.identify, "opencv_hog_full": opencv_people_hog()}
    ts: dict[str, list[float]] = {k: [] for k in runs}
    for img in frames:
        for k, fn in runs.items():
            t = time.process_time()
            fn(img)
            ts[k].append(1e3 * (time.process_time() - t))
    return {f"cpu_ms_{k}_median": statistics.median(v) for k, v in ts.items()}


def bench_frames(seed: int, n: int, shares: tuple[float, float] = (0.15, 0.15)) -> list:
    """The benchmark's frames: pallet scenes drawn like the evaluation's, seeds seed … seed+n−1
    (``shares`` of low light / backlight: (0, 1) = the same scenes all backlit, which the
    backlight filter scores)."""
    cfg = EvalConfig()
    return [_render(seed + i, False, cfg.distance, cfg.yaw_deg, shares)[0] for i in range(n)]


def deployed_detector() -> DetectorConfig:
    """The deployed detector settings (camera.yaml), full frame."""
    _, det = load_camera_config(DEFAULT_CAMERA_YAML)
    det.roi = None
    return det


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--seed", type=int, default=910_000)
    ap.add_argument("--json", default=None)
    ap.add_argument("--model", default=None, help="model file (default: the committed one)")
    ap.add_argument("--over", default="{}", help="JSON dict of DetectorConfig overrides")
    ap.add_argument("--backlit", action="store_true",
                    help="the same scenes, all backlit (times the backlight filter's path)")
    a = ap.parse_args()
    cv2.setNumThreads(1)
    roi = EvalConfig().roi
    frames = bench_frames(a.seed, a.frames, (0.0, 1.0) if a.backlit else (0.15, 0.15))
    det = DetectorConfig(**{**deployed_detector().to_dict(), **json.loads(a.over)})
    idf = CameraIdentifier.load(a.model, det)
    res = time_pipelines(idf, frames, roi)
    res.update(cpu_times(idf, frames, roi))
    res["cpu_ratio_full_vs_opencv_hog"] = (res["cpu_ms_full_median"]
                                           / res["cpu_ms_opencv_hog_full_median"])
    res["ratio_full_vs_opencv_hog"] = res["ms_full_median"] / res["ms_opencv_hog_full_median"]
    res["load_average_1min"] = os.getloadavg()[0]
    res["frames"] = {"n": a.frames, "seed": a.seed, "backlit": a.backlit}
    print("| pipeline | median ms | p90 ms |\n|---|---|---|")
    print(f"| ours, 1024×768 | {res['ms_full_median']:.1f} | {res['ms_full_p90']:.1f} |")
    print(f"| ours, 1024×250 ROI | {res['ms_roi_median']:.1f} | {res['ms_roi_p90']:.1f} |")
    print(f"| OpenCV HOG people, 1024×768 | {res['ms_opencv_hog_full_median']:.1f} | "
          f"{res['ms_opencv_hog_full_p90']:.1f} |")
    print(f"CPU ms: ours {res['cpu_ms_full_median']:.1f} full, {res['cpu_ms_roi_median']:.1f} ROI,"
          f" OpenCV {res['cpu_ms_opencv_hog_full_median']:.1f}")
    print(f"ratio ours/OpenCV: {res['ratio_full_vs_opencv_hog']:.2f} "
          f"(1-min load average {res['load_average_1min']:.1f})")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=2)


if __name__ == "__main__":
    main()
