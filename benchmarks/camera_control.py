"""Compare camera models / detector settings on the CONTROL set (never on evaluation seeds).

    .venv/bin/python benchmarks/camera_control.py [--model M.npz] [--camera C.yaml]
        [--over '{"threshold": 0.4}'] [--pos 160] [--neg 400] [--rows OUT.json]

Control images are drawn exactly like ``forksight eval camera``'s (``evaluate._render``) on
control seeds: pallet scenes 300000 + i, clutter scenes 400000 + i (range 200000–499999,
disjoint from the calibration seeds 200000–205999 used by ``forksight train camera``), cached
in ``var/camera_ctl_env``. Scoring is the evaluation's: a face counts when an accepted
identification overlaps it (IoU ≥ 0.3) with the corrected peak within 10 px of the true face
centre, inside 1.5–4 m / ±15°. ``--rows`` dumps one row per face (for error analysis).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from forksight.uncertainty import nees, nees_band  # noqa: E402
from services.camera.burst import identify_window, is_dark  # noqa: E402
from services.camera.cli import DEFAULT_CAMERA_YAML, load_camera_config  # noqa: E402
from services.camera.evaluate import (  # noqa: E402
    EvalConfig,
    _iou,
    _render,
    condition_key,
    render_window,
    score_image,
)
from services.camera.hog import to_gray  # noqa: E402
from services.camera.identifier import CameraIdentifier, DetectorConfig  # noqa: E402

CACHE = Path("var/camera_ctl_env")
POS_BASE, NEG_BASE = 300_000, 400_000


class _Truth:
    def __init__(self, d: dict) -> None:
        self.bbox = tuple(d["bbox"])
        self.face_center_px = tuple(d["c"])
        self.visible, self.inside_fraction = d["vis"], d["inside"]
        self.occluded_fraction, self.distance, self.yaw = d["occl"], d["d"], d["yaw"]


def control_image(seed: int, no_pallets: bool) -> tuple[np.ndarray, list[_Truth], dict]:
    """One control image (rendered like the evaluation's), cached on disk."""
    f = CACHE / f"{seed}_{'neg' if no_pallets else 'pos'}.npz"
    if not f.is_file():
        cfg = EvalConfig()
        img, truths, cond = _render(seed, no_pallets, cfg.distance, cfg.yaw_deg)
        import cv2

        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
        meta = {"truths": [{"bbox": list(map(float, t.bbox)),
                            "c": list(map(float, t.face_center_px)), "vis": bool(t.visible),
                            "inside": float(getattr(t, "inside_fraction", 1.0)),
                            "occl": float(getattr(t, "occluded_fraction", 0.0)),
                            "d": float(t.distance), "yaw": float(t.yaw)} for t in truths],
                "cond": cond}
        CACHE.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(f, gray=gray, meta=np.array(json.dumps(meta)))
    with np.load(f, allow_pickle=False) as z:
        meta = json.loads(str(z["meta"]))
        return z["gray"], [_Truth(t) for t in meta["truths"]], meta["cond"]


def control_window(idf: CameraIdentifier, seed: int, no_pallets: bool
                   ) -> tuple[list[np.ndarray], list[_Truth], dict]:
    """The camera service's frame window for one control scene (burst.py): the cached
    single frame, or — for a dark scene drawn without motion blur when the detector averages
    ``burst_frames`` — its stationary window (cached separately, as grey frames)."""
    gray, truths, cond = control_image(seed, no_pallets)
    k = int(idf.config.burst_frames)
    if k <= 1 or cond.get("motion_blur_px") or not is_dark(idf, gray):
        return [gray], truths, cond
    f = CACHE / f"burst{k}" / f"{seed}_{'neg' if no_pallets else 'pos'}.npy"
    if not f.is_file():
        ecfg = EvalConfig()
        window, _, _ = render_window(seed, no_pallets, ecfg.distance, ecfg.yaw_deg, burst=k)
        f.parent.mkdir(parents=True, exist_ok=True)
        np.save(f, np.stack([to_gray(w).astype(np.uint8) for w in window]))
    return list(np.load(f)), truths, cond


def run(idf: CameraIdentifier, n_pos: int, n_neg: int, pos_base: int = POS_BASE,
        neg_base: int = NEG_BASE) -> tuple[dict, list[dict]]:
    ecfg = EvalConfig()
    rows: list[dict] = []
    errors, covs = [], []
    fp_pos = averaged = averaged_neg = 0
    for i in range(n_pos):
        window, truths, cond = control_window(idf, pos_base + i, False)
        out, _, n_avg = identify_window(idf, window)
        averaged += n_avg > 1
        idents = [d for d, _ in out]
        dbg = {d.id: g for d, g in out}
        key = condition_key(cond)
        faces, fp = score_image(idents, truths, ecfg)  # the evaluation's counting
        fp_pos += fp
        for f in faces:
            t, m = f.truth, f.match
            near = [d for d in idents if _iou(d.bbox, t.bbox) > 0.1]
            row = {"seed": pos_base + i, "cond": key, "frames": n_avg, "d": round(t.distance, 3),
                   "yaw_deg": round(float(np.degrees(t.yaw)), 2), "bbox": list(t.bbox),
                   "center": list(t.face_center_px), "matched": m is not None,
                   "near": [(round(d.score, 3), d.accepted, d.reason) for d in near],
                   "verifier": [dbg[d.id]["verifier"] for d in near],
                   "frame_class": out[0][1]["frame_class"] if out else None,
                   "good": f.good}
            if m is not None:
                row.update({"err": f.error.tolist(), "peak": list(m.peak),
                            "det_bbox": list(m.bbox), "raw_peak": list(dbg[m.id]["raw_peak"]),
                            "std": list(dbg[m.id]["std"]), "cov": m.covariance,
                            "score": m.score})
                errors.append(f.error)
                covs.append(np.array(m.covariance))
            rows.append(row)
    neg_scores = []
    clutter: list[dict] = []  # every clutter candidate (root score, verifier score, class)
    fa = 0
    for i in range(n_neg):
        window, _, _ = control_window(idf, neg_base + i, True)
        out, _, n_avg = identify_window(idf, window)
        idents = [d for d, _ in out]
        averaged_neg += n_avg > 1
        fa += sum(d.accepted for d in idents)
        acc = [d.score for d in idents if d.accepted]
        clutter += [{"seed": neg_base + i, "score": d.score, "verifier": g["verifier"],
                     "frame_class": g["frame_class"], "accepted": d.accepted,
                     "reason": d.reason} for d, g in out]
        neg_scores.append(max(acc, default=float("nan")))
    E = np.array(errors).reshape(-1, 2)
    C = np.array(covs).reshape(-1, 2, 2)
    by: dict[str, list[int]] = {}
    for r in rows:
        b = by.setdefault(r["cond"], [0, 0])
        b[0] += 1
        b[1] += r["good"]
    v = nees(E, C) if len(E) else np.zeros(0)
    mcls = np.array([r["frame_class"] for r in rows if r["matched"]])
    summ = {
        "faces": len(rows), "good": int(sum(r["good"] for r in rows)),
        "good_ratio": float(np.mean([r["good"] for r in rows])) if rows else 0.0,
        "matched": int(len(E)), "by_condition": by,
        "off_gt_10px": int(sum(r["matched"] and not r["good"] for r in rows)),
        "not_matched": int(sum(not r["matched"] for r in rows)),
        "err_median": float(np.median(np.hypot(*E.T))) if len(E) else None,
        "nees_mean": float(v.mean()) if len(v) else None,
        "nees_band": list(nees_band(len(E), 2)) if len(E) else None,
        "nees_by_frame_class": {c: round(float(v[k].mean()), 3) for c in sorted(set(mcls))
                                for k in [mcls == c]},
        "false_accepted_clutter": int(fa), "clutter_images": n_neg,
        "false_accepted_pallet_images": int(fp_pos),
        "clutter_max_accepted_score": float(np.nanmax(neg_scores)) if fa else None,
        "burst_frames": int(idf.config.burst_frames), "pallet_images_averaged": averaged,
        "clutter_images_averaged": averaged_neg,
    }
    return summ, rows, clutter


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=None)
    ap.add_argument("--camera", default=str(DEFAULT_CAMERA_YAML))
    ap.add_argument("--over", default="{}", help="JSON dict of DetectorConfig overrides")
    ap.add_argument("--pos", type=int, default=160)
    ap.add_argument("--neg", type=int, default=400)
    ap.add_argument("--pos-base", type=int, default=POS_BASE)
    ap.add_argument("--neg-base", type=int, default=NEG_BASE)
    ap.add_argument("--rows", default=None)
    ap.add_argument("--clutter-rows", default=None, help="write every clutter candidate here")
    a = ap.parse_args()
    if not (200_000 <= a.pos_base and a.pos_base + a.pos <= 500_000
            and 200_000 <= a.neg_base and a.neg_base + a.neg <= 500_000):
        raise SystemExit("control seeds must stay inside 200000–499999")
    _, det = load_camera_config(a.camera)
    det = DetectorConfig(**{**det.to_dict(), **json.loads(a.over)})
    if a.model:
        det.model = a.model
    idf = CameraIdentifier.load(None, det)
    t0 = time.perf_counter()
    summ, rows, clutter = run(idf, a.pos, a.neg, a.pos_base, a.neg_base)
    summ.update({"model": det.model, "over": json.loads(a.over),
                 "seconds": round(time.perf_counter() - t0, 1)})
    print(json.dumps(summ))
    if a.rows:
        Path(a.rows).write_text(json.dumps(rows))
    if a.clutter_rows:
        Path(a.clutter_rows).write_text(json.dumps(clutter))


if __name__ == "__main__":
    main()
