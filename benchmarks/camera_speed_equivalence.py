"""Output-equivalence check for camera speed work (issue #4): the optimised pipeline must give
the same identifications (bbox, peak, covariance, score, accepted, reason) as before.

    # 1. record reference outputs with the OLD code (a copy of services/camera on PYTHONPATH)
    PYTHONPATH=/tmp/camera_base .venv/bin/python benchmarks/camera_speed_equivalence.py \
        record --out var/camera_speed_golden.json
    # 2. compare the current code against them
    .venv/bin/python benchmarks/camera_speed_equivalence.py check \
        --golden var/camera_speed_golden.json

Images: fresh simulator renders with control seeds ≥ 300000 (pallet and pallet-free clutter
images, every lighting condition the sampler draws, low light included), each run through
the deployed detector on the full frame, on the 1024×250 floor-band ROI, and on the full
frame with the threshold lowered to −1.2 (many more, mostly rejected, detections).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

FIELDS = ("bbox", "peak", "covariance", "score", "accepted", "reason")


def render(seed: int) -> tuple[np.ndarray, dict[str, Any]]:
    """Seed parity chooses pallet-free clutter (every third seed) vs pallet images."""
    from services.camera.evaluate import EvalConfig, _render

    cfg = EvalConfig()
    img, _, cond = _render(seed, seed % 3 == 0, cfg.distance, cfg.yaw_deg)
    return img, cond


def identifiers(model: str | None = None, overrides: dict[str, Any] | None = None
                ) -> dict[str, Any]:
    """The deployed detector (camera.yaml), or a pinned ``model`` with detector
    ``overrides`` (the golden recording's model and settings: the check is about the
    pipeline code, a retrained model legitimately changes the outputs)."""
    from services.camera.cli import DEFAULT_CAMERA_YAML, load_camera_config
    from services.camera.evaluate import EvalConfig
    from services.camera.identifier import CameraIdentifier, DetectorConfig

    _, det = load_camera_config(DEFAULT_CAMERA_YAML)
    det = DetectorConfig(**{**det.to_dict(), **(overrides or {})})
    full = CameraIdentifier.load(model, det)
    roi = CameraIdentifier(full.filt, DetectorConfig(**{**det.to_dict(),
                                                        "roi": EvalConfig().roi}))
    # A low threshold (−1.2 on the SVM scale) makes the pallet-free clutter images produce many
    # (mostly rejected) detections too, so they exercise NMS, eq. 3.1–3.3 and the rejection
    # test instead of trivially agreeing on "nothing found".
    low = CameraIdentifier(full.filt, DetectorConfig(**{**det.to_dict(), "threshold": -1.2}))
    return {"full": full, "roi": roi, "low_threshold": low}


def outputs(img: np.ndarray, idfs: dict[str, Any]) -> dict[str, list[dict[str, Any]]]:
    return {k: [{f: getattr(d, f) for f in FIELDS} for d in idf.identify(img)]
            for k, idf in idfs.items()}


def _flat(v: Any) -> list[float]:
    return [float(x) for x in np.asarray(v, dtype=float).ravel()]


def compare(ref: dict[str, list[dict]], new: dict[str, list[dict]], tol: float = 1e-6
            ) -> tuple[float, list[str]]:
    """Max relative deviation over all numeric fields, and the list of mismatches."""
    worst, bad = 0.0, []
    for key in ref:
        a, b = ref[key], new.get(key, [])
        if len(a) != len(b):
            bad.append(f"{key}: {len(a)} vs {len(b)} detections")
            continue
        for i, (da, db) in enumerate(zip(a, b, strict=True)):
            for f in ("accepted", "reason"):
                if da[f] != db[f]:
                    bad.append(f"{key}[{i}].{f}: {da[f]!r} vs {db[f]!r}")
            for f in ("bbox", "peak", "covariance", "score"):
                x, y = np.array(_flat(da[f])), np.array(_flat(db[f]))
                rel = np.abs(x - y) / np.maximum(np.abs(x), 1.0)
                r = float(rel.max()) if rel.size else 0.0
                worst = max(worst, r)
                if r > tol:
                    bad.append(f"{key}[{i}].{f}: rel. deviation {r:.2e}")
    return worst, bad


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("mode", choices=["record", "check"])
    ap.add_argument("--seed", type=int, default=300_000)
    ap.add_argument("--n", type=int, default=48)
    ap.add_argument("--out", default="var/camera_speed_golden.json")
    ap.add_argument("--golden", default="var/camera_speed_golden.json")
    ap.add_argument("--model", default=None, help="pinned model (default: deployed)")
    ap.add_argument("--overrides", default="{}", help="JSON detector settings for --model")
    a = ap.parse_args()
    import cv2

    cv2.setNumThreads(1)
    idfs = identifiers(a.model, json.loads(a.overrides))
    if a.mode == "record":
        rec = []
        for s in range(a.seed, a.seed + a.n):
            img, cond = render(s)
            rec.append({"seed": s, "conditions": cond, "outputs": outputs(img, idfs)})
            print(s, {k: len(v) for k, v in rec[-1]["outputs"].items()}, file=sys.stderr)
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps(rec, indent=1))
        return
    golden = json.loads(Path(a.golden).read_text())
    worst, n_det, all_bad = 0.0, 0, []
    for g in golden:
        img, _ = render(g["seed"])
        w, bad = compare(g["outputs"], outputs(img, idfs))
        worst = max(worst, w)
        n_det += sum(len(v) for v in g["outputs"].values())
        all_bad += [f"seed {g['seed']} {b}" for b in bad]
    low = sum(bool(g["conditions"].get("low_light")) for g in golden)
    clutter = sum(g["seed"] % 3 == 0 for g in golden)
    print(json.dumps({"images": len(golden), "low_light_images": low,
                      "clutter_images": clutter, "detections_compared": n_det,
                      "max_rel_deviation": worst, "mismatches": all_bad[:20],
                      "equivalent": not all_bad}, indent=1))
    if all_bad:
        sys.exit(1)


if __name__ == "__main__":
    main()
