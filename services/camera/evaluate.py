"""Held-out evaluation of the camera identifier (`forksight eval camera`).

Fresh simulated images (scenario seeds ≥ EVAL_SEED_MIN, never used in training):
pallets inside the thesis envelope (1.5–4 m, ±15°) for acceptance / peak error / NEES,
clutter scenes without pallets for false positives, and a speed table measured in the same
run against OpenCV 4's HOGDescriptor people detector on the same frames.
"""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from forksight.errors import InputError
from forksight.messages import CameraIdentification
from forksight.uncertainty import nees, nees_band
from services.camera.burst import identify_window
from services.camera.identifier import CameraIdentifier, DetectorConfig, draw_identifications
from services.camera.train import EVAL_SEED_MIN, fully_visible, sample_conditions

NEG_OFFSET = 200_000  # negative scenes use seed + NEG_OFFSET + i


@dataclass
class EvalConfig:
    seed: int = 900_000
    positives: int = 300  # images with 1–2 pallets in the envelope
    negatives: int = 1000  # clutter images without pallets
    distance: tuple[float, float] = (1.5, 4.0)
    yaw_deg: tuple[float, float] = (-15.0, 15.0)
    max_error_px: float = 10.0
    timing_frames: int = 30
    roi: tuple[int, int] = (240, 490)  # 1024×250 floor band for the ROI timing


def _render(seed: int, no_pallets: bool, distance: tuple[float, float],
            yaw: tuple[float, float], shares: tuple[float, float] = (0.15, 0.15)
            ) -> tuple[np.ndarray, list[Any], dict[str, Any]]:
    """One evaluation scene; ``shares`` (low light, backlight) = the evaluation's draw, or
    e.g. (0, 1) for the same scenes all backlit (the backlight filter's calibration)."""
    window, truths, cond = render_window(seed, no_pallets, distance, yaw, shares)
    return window[-1], truths, cond


def render_window(seed: int, no_pallets: bool, distance: tuple[float, float],
                  yaw: tuple[float, float], shares: tuple[float, float] = (0.15, 0.15),
                  burst: int = 1) -> tuple[list[np.ndarray], list[Any], dict[str, Any]]:
    """The camera service's frame window for one scene (oldest → newest): ``burst`` frames
    of the standing camera when the scene was drawn without motion blur (the vehicle stands
    still), else the single frame. The newest frame is the burst's first draw, which is the
    single-frame render, so frames that burst.py does not average are ``_render``'s."""
    from forksight.sim.camera import ImageConditions, render_image
    from forksight.sim.scenarios import random_scenario

    cond = sample_conditions(np.random.default_rng([seed, 11]), *shares)
    scn = random_scenario(seed, n_pallets=(1, 2), distance=distance, yaw_deg=yaw,
                          distractors=True, no_pallets=no_pallets,
                          n_distractors=(3, 6) if no_pallets else (2, 5))
    still = burst > 1 and not cond.get("motion_blur_px")
    c = ImageConditions.from_dict({**cond, "frames": burst} if still else cond)
    res = render_image(scn.scene, scn.world_T_camera(), scn.rig.intrinsics,
                       np.random.default_rng([seed, 12]), c)
    window = [res.image] if res.burst is None else [*res.burst[1:], res.burst[0]]
    return window, res.pallets, cond


def _shown(gray: np.ndarray) -> np.ndarray:
    """An averaged burst (float grey) as the uint8 picture the drawings show."""
    return np.clip(np.rint(gray), 0, 255).astype(np.uint8)


def _match(idents: list[CameraIdentification], truth: Any) -> CameraIdentification | None:
    """Accepted identification belonging to a pallet: its box overlaps the face box by
    ≥ 30 % (IoU); the one with the peak closest to the true face centre."""
    best = None
    for d in idents:
        if not d.accepted:
            continue
        if _iou(d.bbox, truth.bbox) < 0.3:
            continue
        c = truth.face_center_px
        e = float(np.hypot(d.peak[0] - c[0], d.peak[1] - c[1]))
        if best is None or e < best[0]:
            best = (e, d)
    return None if best is None else best[1]


def frame_class(idf: CameraIdentifier, img: np.ndarray) -> str:
    """The gate's class of a frame (gate.py), or "normal" without frame-class models."""
    from services.camera.hog import to_gray

    return idf.gate(to_gray(img)) if idf.gate is not None else "normal"


def condition_key(cond: dict[str, Any]) -> str:
    return ("low_light" if cond.get("low_light")
            else "backlight" if cond.get("backlight") else "normal")


@dataclass
class FaceResult:
    """One counted pallet face (inside the envelope): its best accepted identification."""

    truth: Any
    match: CameraIdentification | None
    error: np.ndarray | None  # peak − true face centre (px)
    good: bool  # accepted with the peak within max_error_px


def score_image(idents: list[CameraIdentification], truths: list[Any], cfg: EvalConfig
                ) -> tuple[list[FaceResult], int]:
    """The evaluation's counting for one pallet image, shared by ``evaluate``, the
    calibration's control statistics (train.calibrate) and benchmarks/camera_control.py,
    so that control numbers predict the held-out ones: fully visible faces inside the
    envelope are counted; an accepted identification matches a face when it overlaps it by
    IoU ≥ 0.3 (the one with the peak closest to the face centre); a face is good when its
    match lies within ``max_error_px``. Faces outside the envelope only claim their match.
    Returns the counted faces and the accepted identifications on nothing (IoU ≤ 0.1 with
    every face, partly visible ones included)."""
    used = set()
    faces: list[FaceResult] = []
    for t in truths:
        if not fully_visible(t):
            continue
        m = _match(idents, t)
        if m is not None:
            used.add(m.id)
        if not (cfg.distance[0] <= t.distance <= cfg.distance[1]) or \
                abs(np.degrees(t.yaw)) > cfg.yaw_deg[1] + 1e-6:
            continue
        e = None if m is None else np.array(m.peak) - np.array(t.face_center_px)
        good = e is not None and float(np.hypot(*e)) <= cfg.max_error_px
        faces.append(FaceResult(t, m, e, good))
    fp = sum(1 for d in idents if d.accepted and d.id not in used
             and not any(_iou(d.bbox, t.bbox) > 0.1 for t in truths))
    return faces, fp


def _iou(a: tuple, b: tuple) -> float:
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    ua = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / ua if ua > 0 else 0.0


def opencv_people_hog() -> Callable[[np.ndarray], Any]:
    """The baseline: OpenCV 4 HOGDescriptor + default people SVM, detectMultiScale."""
    if not hasattr(cv2, "HOGDescriptor"):
        raise RuntimeError("this OpenCV build has no HOGDescriptor (OpenCV 5?); pin opencv<5")
    hog = cv2.HOGDescriptor()
    hog.setSVMDetector(cv2.HOGDescriptor_getDefaultPeopleDetector())
    return lambda img: hog.detectMultiScale(img)


def time_pipelines(idf: CameraIdentifier, frames: list[Any], roi: tuple[int, int]
                   ) -> dict[str, float]:
    """Median ms per frame, single thread, same frames: full 1024×768, 1024×250 ROI, and
    OpenCV's people detector on the full frame (all including their own grey conversion).
    An item of ``frames`` may be a frame window (render_window): ours then include the
    burst's averaging (burst.py) of a dark window, OpenCV gets the newest frame."""
    cv2.setNumThreads(1)
    base = opencv_people_hog()
    roi_idf = CameraIdentifier(idf.filt, DetectorConfig(**{**idf.config.to_dict(), "roi": roi}))
    t_full, t_roi, t_cv = [], [], []
    windows = [w if isinstance(w, list) else [w] for w in frames]
    idf.identify(windows[0][-1])  # warm caches once
    for w in windows:
        t = time.perf_counter()
        identify_window(idf, w)
        t_full.append(1e3 * (time.perf_counter() - t))
        t = time.perf_counter()
        identify_window(roi_idf, w)
        t_roi.append(1e3 * (time.perf_counter() - t))
        img = w[-1]
        t = time.perf_counter()
        base(img)
        t_cv.append(1e3 * (time.perf_counter() - t))
    return {
        "ms_full_median": statistics.median(t_full),
        "ms_roi_median": statistics.median(t_roi),
        "ms_opencv_hog_full_median": statistics.median(t_cv),
        "ms_full_p90": float(np.percentile(t_full, 90)),
        "ms_roi_p90": float(np.percentile(t_roi, 90)),
        "ms_opencv_hog_full_p90": float(np.percentile(t_cv, 90)),
        "timing_frames": len(frames),
    }


def evaluate(idf: CameraIdentifier, cfg: EvalConfig,
             log: Callable[[str], None] = lambda s: None,
             draw_dir: Path | None = None,
             checkpoint: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    if cfg.seed < EVAL_SEED_MIN:
        raise InputError(f"--seed {cfg.seed}: evaluation seeds must be ≥ {EVAL_SEED_MIN} "
                         "(lower seeds are used for training and control images)")
    t0 = time.perf_counter()
    pallets = accepted = 0
    errors, covs = [], []
    ncls: list[str] = []  # frame class of each matched face (verifier.frame_class)
    by_cond: dict[str, list[int]] = {"low_light": [0, 0], "backlight": [0, 0], "normal": [0, 0]}
    fp_pos_images = 0
    frames: list[list[np.ndarray]] = []
    examples: dict[str, Any] = {}
    misses: list[dict[str, Any]] = []  # counted faces without an accepted identification
    off_target: list[dict[str, Any]] = []  # accepted, but the peak > max_error_px off
    burst = int(idf.config.burst_frames)
    bursts = {"pallet_images_averaged": 0, "negative_images_averaged": 0}
    for i in range(cfg.positives):
        seed = cfg.seed + i
        window, truths, cond = render_window(seed, False, cfg.distance, cfg.yaw_deg,
                                             burst=burst)
        if len(frames) < cfg.timing_frames:
            frames.append(window)
        out, x, n_avg = identify_window(idf, window, image_id=f"eval-{seed}")
        idents = [d for d, _ in out]
        fcls = {d.id: g["frame_class"] for d, g in out}
        img = window[-1] if n_avg == 1 else _shown(x)
        bursts["pallet_images_averaged"] += n_avg > 1
        key = condition_key(cond)
        faces, fp = score_image(idents, truths, cfg)
        n_here = len(faces)
        good = sum(f.good for f in faces)
        fp_pos_images += fp
        for f in faces:
            pallets += 1
            by_cond[key][0] += 1
            if f.match is not None:
                errors.append(f.error)
                covs.append(np.array(f.match.covariance))
                ncls.append(fcls[f.match.id])
            if f.good:
                accepted += 1
                by_cond[key][1] += 1
            if f.match is not None and not f.good and len(off_target) < 20:
                off_target.append({"seed": seed, "distance": round(f.truth.distance, 2),
                                   "yaw_deg": round(float(np.degrees(f.truth.yaw)), 1),
                                   "conditions": cond, "error_px": [round(float(v), 1)
                                                                    for v in f.error]})
            if f.match is None and len(misses) < 20:
                t = f.truth
                misses.append({"seed": seed, "distance": round(t.distance, 2),
                               "yaw_deg": round(float(np.degrees(t.yaw)), 1), "conditions": cond,
                               "detections": [(round(d.score, 2), d.accepted, d.reason)
                                              for d in idents if _iou(d.bbox, t.bbox) > 0.1]})
        if draw_dir is not None:
            if "_rejected_fp_pallet_image" not in examples and any(
                    not d.accepted and not any(_iou(d.bbox, t.bbox) > 0.1 for t in truths)
                    for d in idents):  # fallback example when clutter images give none
                examples["_rejected_fp_pallet_image"] = (img, idents)
            if key != "normal" and good and key not in examples:
                examples[key] = (img, idents)
            if n_here >= 2 and good >= 2 and "two_pallets" not in examples:
                examples["two_pallets"] = (img, idents)
        if (i + 1) % 50 == 0:
            log(f"pallet images {i + 1}/{cfg.positives}: {accepted}/{pallets} accepted")
    log("timing …")
    timing = time_pipelines(idf, frames, cfg.roi) if frames else {}
    neg = {"done": 0, "false_accepted": 0, "rejected_images": 0, "scores": []}
    E = np.array(errors).reshape(-1, 2)
    C = np.array(covs).reshape(-1, 2, 2)
    err = np.hypot(E[:, 0], E[:, 1])

    def summary() -> dict[str, Any]:
        out: dict[str, Any] = {
            "seed": cfg.seed, "distance_m": list(cfg.distance), "yaw_deg": list(cfg.yaw_deg),
            "max_error_px": cfg.max_error_px,
            "pallet_images": cfg.positives, "pallets": pallets, "accepted": accepted,
            "accepted_ratio": accepted / pallets if pallets else 0.0,
            "matched": int(len(E)),
            "peak_error_px_median": float(np.median(err)) if len(E) else None,
            "peak_error_px_p95": float(np.percentile(err, 95)) if len(E) else None,
            "peak_bias_px": E.mean(axis=0).tolist() if len(E) else None,
            "by_condition": {k: {"pallets": v[0], "accepted": v[1]} for k, v in by_cond.items()},
            "false_accepted_in_pallet_images": fp_pos_images,
            "negative_images": neg["done"], "negative_images_planned": cfg.negatives,
            "false_accepted": int(neg["false_accepted"]),
            "false_accepts": neg.get("false_accepts", []),
            "negative_images_with_rejected_detections": neg["rejected_images"],
            "negative_max_score_median": (float(np.median(neg["scores"]))
                                          if neg["scores"] else None),
            "misses": misses, "accepted_off_target": off_target,
            "burst_frames": burst, **bursts,
        }
        if len(E):
            vals = nees(E, C)
            band = nees_band(len(E), 2)
            out.update({"nees_mean": float(np.mean(vals)), "nees_band_95": list(band),
                        "nees_consistent": bool(band[0] <= float(np.mean(vals)) <= band[1]),
                        "nees_share_within_chi2_95": float(np.mean(vals <= 5.991)),
                        "nees_by_frame_class": {
                            c: {"faces": int(np.sum(k)), "nees_mean": float(vals[k].mean())}
                            for c in sorted(set(ncls))
                            for k in [np.array(ncls) == c]}})
        else:
            out.update({"nees_mean": None, "nees_band_95": None, "nees_consistent": False})
        out.update(timing)
        if "ms_full_median" in out:
            out["ratio_full_vs_opencv_hog"] = (out["ms_full_median"]
                                               / out["ms_opencv_hog_full_median"])
        out["load_average_1min"] = float(os.getloadavg()[0])
        out["seconds_total"] = time.perf_counter() - t0
        out["model_meta"] = {k: v for k, v in idf.filt.meta.items() if k != "training"}
        if idf.verifier is not None:  # verifier.py: the second stage and its thresholds
            out["verifier"] = {"model": Path(str(idf.config.verifier_model)).name,
                               "proposal": idf.verifier.proposal,
                               "thresholds": idf.verifier.thresholds}
        out["frame_class_models"] = {  # gate.py: frame classes scored by their own model
            cls: {"model": Path(sp.config.model).name,
                  **{k: v for k, v in sp.filt.meta.items() if k != "training"}}
            for cls, sp in idf.specialists.items()}
        return out

    for i in range(cfg.negatives):
        seed = cfg.seed + NEG_OFFSET + i
        window, _, cond = render_window(seed, True, cfg.distance, cfg.yaw_deg, burst=burst)
        out, x, n_avg = identify_window(idf, window, image_id=f"eval-neg-{seed}")
        idents = [d for d, _ in out]
        img = window[-1] if n_avg == 1 else _shown(x)
        bursts["negative_images_averaged"] += n_avg > 1
        neg["false_accepted"] += sum(d.accepted for d in idents)
        if any(d.accepted for d in idents):  # which frames, for the analysis
            neg.setdefault("false_accepts", []).append({
                "seed": seed, "conditions": cond, "frame_class": frame_class(idf, img),
                "scores": [round(d.score, 3) for d in idents if d.accepted],
                "verifier_scores": [None if g["verifier"] is None else round(g["verifier"], 3)
                                    for d, g in out if d.accepted]})
        neg["done"] += 1
        if idents:
            neg["scores"].append(max(d.score for d in idents))
        if any(not d.accepted for d in idents):
            neg["rejected_images"] += 1
            if draw_dir is not None and "rejected_false_positive" not in examples \
                    and not any(d.accepted for d in idents):
                examples["rejected_false_positive"] = (img, idents)
        if draw_dir is not None and any(d.accepted for d in idents) and \
                "false_accept" not in examples:
            examples["false_accept"] = (img, idents)
        if (i + 1) % 50 == 0:
            log(f"clutter images {i + 1}/{cfg.negatives}: {neg['false_accepted']} false accepts")
            if checkpoint is not None:
                checkpoint(summary())
    out = summary()
    fallback = examples.pop("_rejected_fp_pallet_image", None)
    if fallback is not None and "rejected_false_positive" not in examples:
        examples["rejected_false_positive"] = fallback  # rejected box on no pallet
    if draw_dir is not None:
        draw_dir.mkdir(parents=True, exist_ok=True)
        for name, (img, idents) in examples.items():
            cv2.imwrite(str(draw_dir / f"camera_{name}.jpg"), draw_identifications(img, idents),
                        [cv2.IMWRITE_JPEG_QUALITY, 88])
        out["examples"] = sorted(f"camera_{n}.jpg" for n in examples)
    return out


def markdown_table(r: dict[str, Any]) -> str:
    """The qualification table (docs/qualification/camera.md)."""
    def f(v: Any, fmt: str = "{:.1f}") -> str:
        return "—" if v is None else fmt.format(v)

    lines = [
        "| metric | target | measured |", "|---|---|---|",
        f"| pallets accepted, peak ≤ {r['max_error_px']:.0f} px "
        f"({r['distance_m'][0]}–{r['distance_m'][1]} m, ±{r['yaw_deg'][1]:.0f}°) | ≥ 97 % | "
        f"{r['accepted']}/{r['pallets']} = {100 * r['accepted_ratio']:.1f} % |",
        "| by condition: normal / low light / backlight | — | " + ", ".join(
            f"{c['accepted']}/{c['pallets']}" for c in
            (r["by_condition"][k] for k in ("normal", "low_light", "backlight"))) + " |",
        f"| dark still scenes identified on a {r.get('burst_frames', 1)}-frame burst "
        "(burst.py) | — | "
        f"{r.get('pallet_images_averaged', 0)} pallet + "
        f"{r.get('negative_images_averaged', 0)} clutter images |",
        f"| peak error median / p95 (px) | — | {f(r['peak_error_px_median'])} / "
        f"{f(r['peak_error_px_p95'])} |",
        f"| accepted detections on clutter images without pallets | 0 on ≥ 1000 | "
        f"{r['false_accepted']} on {r['negative_images']} |",
        f"| NEES mean of the peak (2 dof) | in χ² 95 % band | {f(r['nees_mean'], '{:.2f}')} "
        f"(band {f((r.get('nees_band_95') or [None])[0], '{:.2f}')}–"
        f"{f((r.get('nees_band_95') or [None, None])[1], '{:.2f}')}) |",
    ]
    if r.get("nees_by_frame_class"):
        lines.append("| NEES by frame class (faces) | — | " + ", ".join(
            f"{c} {v['nees_mean']:.2f} ({v['faces']})"
            for c, v in r["nees_by_frame_class"].items()) + " |")
    if "ms_full_median" in r:
        lines += [
            f"| full pipeline 1024×768, median ms (1 core) | ≤ 100 | {r['ms_full_median']:.1f} |",
            f"| full pipeline 1024×250 ROI, median ms | ≤ 33 | {r['ms_roi_median']:.1f} |",
            f"| OpenCV HOGDescriptor people detectMultiScale 1024×768, median ms | — | "
            f"{r['ms_opencv_hog_full_median']:.1f} |",
            f"| ours / OpenCV people HOG | ≤ 1.5 | {r['ratio_full_vs_opencv_hog']:.2f} |",
        ]
    return "\n".join(lines) + "\n"
