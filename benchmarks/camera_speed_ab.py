"""Paired A/B of camera pipeline CPU time: a frozen copy of the old services/camera vs the
working tree, in ONE process, frame by frame (old, new, old ROI, new ROI on the same frame),
one thread — so the load of a shared machine hits both sides alike.

    cp -r services/camera /tmp/camera_base/services/     # once, before changing the code
    .venv/bin/python benchmarks/camera_speed_ab.py --baseline /tmp/camera_base/services/camera \
        [--frames 20] [--repeats 2] [--seed 910000] [--json OUT] [--model M.npz] [--old-model M]

The baseline copy is imported as package ``oldcam`` (its ``services.camera`` imports are
rewritten in a temporary copy). Reports CPU-time (time.process_time) medians per pipeline
and the median of the per-frame new/old ratios. ``--model`` / ``--old-model``: the model file
of each side (default: the committed one), e.g. a K = 2 mixture on the new code against the
committed single filter on the old code (the budget question of a mixture); ``--also M``
adds the new code with model M as a third, interleaved pipeline.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def load_baseline(src: Path, tmp: Path):
    """Import the frozen copy of services/camera as package ``oldcam``."""
    dst = tmp / "oldcam"
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__"))
    for f in dst.glob("*.py"):
        f.write_text(f.read_text().replace("services.camera", "oldcam"))
    sys.path.insert(0, str(tmp))
    import oldcam.cli
    import oldcam.identifier

    return oldcam.identifier, oldcam.cli


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--baseline", default="/tmp/camera_base/services/camera")
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--seed", type=int, default=910_000)
    ap.add_argument("--json", default=None)
    ap.add_argument("--model", default=None, help="new side's model (default: committed)")
    ap.add_argument("--old-model", default=None, help="old side's model (default: committed)")
    ap.add_argument("--also", default=None,
                    help="a third pipeline, interleaved too: the new code with this model")
    a = ap.parse_args()
    import cv2

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from camera_speed import bench_frames, deployed_detector

    from services.camera.evaluate import EvalConfig
    from services.camera.identifier import CameraIdentifier, DetectorConfig

    cv2.setNumThreads(1)
    load0 = os.getloadavg()[0]
    cfg = EvalConfig()
    frames = bench_frames(a.seed, a.frames)
    with tempfile.TemporaryDirectory() as d:
        old_id, old_cli = load_baseline(Path(a.baseline), Path(d))
        det = deployed_detector()
        _, odet = old_cli.load_camera_config(old_cli.DEFAULT_CAMERA_YAML)
        det.roi = odet.roi = None
        new = CameraIdentifier.load(a.model, det)
        old = old_id.CameraIdentifier.load(a.old_model, odet)
        runs = {
            "old_full": old, "new_full": new,
            "old_roi": old_id.CameraIdentifier(old.filt, old_id.DetectorConfig(
                **{**odet.to_dict(), "roi": cfg.roi})),
            "new_roi": CameraIdentifier(new.filt, DetectorConfig(
                **{**det.to_dict(), "roi": cfg.roi})),
        }
        if a.also:
            also = CameraIdentifier.load(a.also, det)
            runs["also_full"] = also
            runs["also_roi"] = CameraIdentifier(also.filt, DetectorConfig(
                **{**det.to_dict(), "roi": cfg.roi}))
        for idf in runs.values():
            idf.identify(frames[0])  # warm caches
        ts: dict[str, list[float]] = {k: [] for k in runs}
        for _ in range(a.repeats):
            for img in frames:
                for k, idf in runs.items():
                    t = time.process_time()
                    idf.identify(img)
                    ts[k].append(1e3 * (time.process_time() - t))
    res: dict = {"frames": a.frames, "repeats": a.repeats, "load_1min_start": load0,
                 "load_1min": os.getloadavg()[0],
                 "model": a.model, "old_model": a.old_model, "also": a.also}
    for p in ("full", "roi"):
        o, n = ts[f"old_{p}"], ts[f"new_{p}"]
        ratio = statistics.median(x / y for x, y in zip(n, o, strict=True))
        res[p] = {"old_cpu_ms": statistics.median(o), "new_cpu_ms": statistics.median(n),
                  "paired_ratio_new_over_old": ratio, "cpu_reduction": 1.0 - ratio}
        if a.also:
            m = ts[f"also_{p}"]
            res[p].update({"also_cpu_ms": statistics.median(m),
                           "also_paired_ratio_over_old": statistics.median(
                               x / y for x, y in zip(m, o, strict=True))})
    print(json.dumps(res, indent=1))
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
