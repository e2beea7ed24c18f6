"""Figure: dark control scenes identified on one frame and on the standing camera's 3-frame
burst (services/camera/burst.py), side by side, with each image's measured noise σ̂.

    .venv/bin/python benchmarks/camera_burst_figure.py [--scenes 3] \
        [--out docs/qualification/figures/camera_burst.jpg]

The scenes are the first control pallet scenes (seeds 300000 + i, never evaluation seeds)
that are drawn dark and without motion blur, in seed order — not picked by their result.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from services.camera.burst import identify_window
from services.camera.cli import DEFAULT_CAMERA_YAML, load_camera_config
from services.camera.evaluate import EvalConfig, _shown, render_window
from services.camera.hog import estimate_noise, to_gray
from services.camera.identifier import CameraIdentifier, DetectorConfig, draw_identifications
from services.camera.train import sample_conditions

POS_BASE = 300_000


def dark_still_seeds(n: int, limit: int = 400) -> list[int]:
    """The first ``n`` control pallet seeds drawn low-light and without motion blur."""
    out = []
    for i in range(limit):
        c = sample_conditions(np.random.default_rng([POS_BASE + i, 11]), 0.15, 0.15)
        if c["low_light"] and not c.get("motion_blur_px"):
            out.append(POS_BASE + i)
            if len(out) == n:
                break
    return out


def panel(img: np.ndarray, idents: list, title: str) -> np.ndarray:
    """The drawing, brightened ×4 for the eye (the detector saw the original), titled."""
    shown = np.clip(img.astype(np.float32) * 4.0, 0, 255).astype(np.uint8)
    d = draw_identifications(shown, idents)
    d = cv2.resize(d, (512, 384), interpolation=cv2.INTER_AREA)
    cv2.rectangle(d, (0, 0), (511, 22), (0, 0, 0), -1)
    cv2.putText(d, title, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1,
                cv2.LINE_AA)
    return d


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=3)
    ap.add_argument("--out", default="docs/qualification/figures/camera_burst.jpg")
    a = ap.parse_args()
    _, det = load_camera_config(DEFAULT_CAMERA_YAML)
    det.roi = None
    burst = CameraIdentifier.load(None, det)
    single = CameraIdentifier.load(None, DetectorConfig(**{**det.to_dict(), "burst_frames": 1}))
    ecfg = EvalConfig()
    rows = []
    for seed in dark_still_seeds(a.scenes):
        window, truths, _ = render_window(seed, False, ecfg.distance, ecfg.yaw_deg,
                                          burst=det.burst_frames)
        one, _, _ = identify_window(single, window[-1:])
        avg, x, n = identify_window(burst, window)
        g1, gx = to_gray(window[-1]), x
        acc1 = sum(d.accepted for d, _ in one)
        accn = sum(d.accepted for d, _ in avg)
        rows.append(cv2.hconcat([
            panel(window[-1], [d for d, _ in one],
                  f"seed {seed}: 1 frame, noise {estimate_noise(g1):.1f}, {acc1} accepted"),
            panel(cv2.cvtColor(_shown(gx), cv2.COLOR_GRAY2BGR), [d for d, _ in avg],
                  f"{n}-frame burst (grey), noise {estimate_noise(gx):.1f}, {accn} accepted;"
                  f" {len(truths)} in view"),
        ]))
        print(seed, "single", acc1, "burst", accn)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), cv2.vconcat(rows), [cv2.IMWRITE_JPEG_QUALITY, 88])
    print(out)


if __name__ == "__main__":
    main()
