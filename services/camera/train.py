"""Training of the pallet root filter on simulated images (thesis Fig. 3.17–3.18).

Positives: the visible fork face of every pallet, cut from the HOG pyramid level where it
best fits the filter's object box. Negatives: random windows away from pallets (clutter
scenes without pallets and the background of pallet scenes), then hard-negative mining
rounds (Felzenszwalb et al.: data-mining of false positives). Linear SVM (liblinear).
Afterwards a calibration pass on separate control images fits the detection threshold,
the eq. 5.10 correction and the σ scale of the eq. 3.3 covariance.

Seeds (documented in docs/qualification/camera_training.md): training images use
``[seed, 1, i]`` / ``[seed, 2, i]`` streams with scenario seeds TRAIN_SEED_BASE + i,
control images CONTROL_SEED_BASE + i; evaluation must use seeds ≥ EVAL_SEED_MIN.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from services.camera.hog import (
    MIRROR_CHANNELS,
    Level,
    feature_pyramid,
    mirror_features,
    pyramid_scales,
    to_gray,
)
from services.camera.model import RootFilter, score_map, score_map_max

TRAIN_SEED_BASE = 100_000  # scenario seeds 100000–199999: training
CONTROL_SEED_BASE = 200_000  # 200000–299999: control / held-out validation for the report
EVAL_SEED_MIN = 500_000  # evaluation seeds must be ≥ this (never seen in training)

FILTER_CELLS = (6, 24)  # rows, cols (8-px cells): 4×22 object + 1-cell context ring
OBJECT_CELLS = (1.0, 1.0, 5.0, 23.0)  # top, left, bottom, right in filter cells


@dataclass
class Sample:
    """One rendered image: grayscale uint8 and the visible pallet face boxes."""

    gray: np.ndarray
    boxes: np.ndarray  # (N, 4) u0 v0 u1 v1
    centers: np.ndarray  # (N, 2) true face centre pixels
    scan_centers: np.ndarray  # (N, 2) projected scan-plane point
    distances: np.ndarray
    yaws: np.ndarray
    seed: int = 0
    conditions: dict = field(default_factory=dict)


Renderer = Callable[[int, bool, np.random.Generator], Sample]


@dataclass
class TrainConfig:
    seed: int = 0
    n_pos_images: int = 450
    n_neg_images: int = 250
    n_control_images: int = 200
    n_control_neg_images: int = 100
    # A little wider than the thesis envelope (1.5–4 m, ±15°) so its edge is covered.
    distance: tuple[float, float] = (1.2, 5.0)
    yaw_deg: tuple[float, float] = (-22.0, 22.0)
    random_per_image: int = 40
    mining_rounds: int = 2
    mining_per_image: int = 30
    C: float = 0.01
    pos_weight: float = 2.0
    flip: bool = True
    near_per_image: int = 20
    pos_levels: int = 2  # pyramid levels per positive face (scale jitter → scale tolerance,
    # which the eq. 3.2 product over neighbouring levels relies on)
    # Latent positive placement (Felzenszwalb et al. 2010 §4.2): after the first SVM, every
    # positive is re-picked as the best-scoring window within ±latent_shift cells and the
    # latent_levels nearest pyramid levels that still overlaps the face box by ≥ latent_iou.
    latent_rounds: int = 0
    latent_shift: int = 1
    latent_levels: int = 4
    latent_iou: float = 0.7
    latent_per_level: bool = False  # re-place at each of the pos_levels levels (see below)
    # Windows overlapping a face by less than this IoU are negatives (misaligned windows on
    # the pallet). 0.6 makes a 1-cell vertical shift of the 4-cell face a negative, which is
    # what the thesis's ellipse test (≤ 50 % of the box height) needs from the score map.
    neg_max_iou: float = 0.5
    # Localisation negatives (what the thesis's score-map test needs: a map that falls off
    # within a fraction of the box): a window on a face whose centre is off by ≥ loc_du of
    # the face width or ≥ loc_dv of its height, or whose width differs by more than the
    # factor loc_scale, is a negative even when its IoU is high. None = IoU rule only.
    loc_du: float | None = None
    loc_dv: float | None = None
    loc_scale: float = 1.25
    # Mirrored pair of root filters (Felzenszwalb's mixture with left/right twins sharing
    # weights): the score is max(W·x, W'·x) with W' the mirrored W; each positive is oriented
    # by the sign of its yaw, then (latent) by whichever twin scores it higher.
    mirror_pair: bool = False
    # Mixture of appearance components (Felzenszwalb et al. 2010, "Mixture models"): K
    # equal-size root filters with their own biases, trained jointly (``fit_mixture_svm``);
    # detection scores max_k(W_k ⋆ F + b_k). Each training positive starts in the component of
    # its rendered condition (``mixture_component``: K = 2 normal / hard, K = 3 normal / low
    # light / backlight — a training label only, never used at detection), then
    # ``mixture_relabel`` rounds move every positive to the component scoring it highest.
    mixture: int = 1
    mixture_relabel: int = 0
    mixture_hard: str = "both"  # K = 2: the conditions of component 1 ("both", "backlight",
    # "low_light"; the other hard condition then stays with the normal faces)
    mixture_min_positives: int = 50  # a relabelling that leaves a component fewer is skipped
    # "backlight" / "low_light": train that frame class's gated filter (gate.py) — positives
    # only from pallet images of the condition (every image still gives negatives).
    # None = the main filter.
    specialist: str | None = None
    # Calibration frames: the frame classes (gate.FRAME_CLASSES) this filter will see; None =
    # all. A filter is calibrated on the frames the gate gives it.
    frames: tuple[str, ...] | None = None
    thr_margin: float = 0.15  # calibration: threshold above the best accepted clutter score
    thr_quantile: float = 0.10  # … but at most this quantile of the control pallet scores
    low_light_mean: float | None = None  # the detector's low-light denoising, also in training
    low_light_blur: float = 2.0
    noise_blur_k: float | None = None  # the detector's noise-driven denoising (identifier.py)
    noise_blur_min: float = 5.0
    noise_blur_max: float = 5.0
    hog_noise_eps: float | None = None  # the detector's HOG noise floor (identifier.py)
    hog_noise_floor: float | None = None
    hog_gamma: float | None = None  # the detector's gamma compression (identifier.py)
    image_scale: float = 1.0
    min_scale: float = 0.15
    per_octave: int = 10
    offset_regressor: bool = True  # calibration: fit the appearance offset (offset.py)
    # shares of low-light / backlit training images (the evaluation draws 0.15 / 0.15)
    p_low_light: float = 0.15
    p_backlight: float = 0.15


def sample_conditions(rng: np.random.Generator, p_low_light: float = 0.15,
                      p_backlight: float = 0.15) -> dict[str, Any]:
    """Lighting/optics variation: brightness, low light, backlight, noise, blur, motion.
    The evaluation uses the default shares; training may over-sample the hard conditions
    (same draws, so the other conditions of a seed do not change)."""
    r = rng.random()
    c: dict[str, Any] = {
        "brightness": float(rng.uniform(0.6, 1.3)),
        "noise_sigma": float(rng.uniform(1.0, 6.0)),
        "blur_sigma": float(rng.uniform(0.0, 1.0)),
        "low_light": bool(r < p_low_light),
        "backlight": bool(p_low_light <= r < p_low_light + p_backlight),
    }
    if rng.random() < 0.2:
        c["motion_blur_px"] = float(rng.uniform(1.0, 4.0))
    return c


MIXTURE_NAMES = {1: ("all",), 2: ("normal", "hard"), 3: ("normal", "low_light", "backlight")}


def mixture_names(k: int, hard: str = "both") -> tuple[str, ...]:
    if k == 2 and hard != "both":
        return ("other", hard)
    return MIXTURE_NAMES[k]


def mixture_component(conditions: dict[str, Any], k: int, hard: str = "both") -> int:
    """Initial component of a training positive from its rendered condition (K = 1: 0;
    K = 2: normal 0, low light / backlight 1 — or only the ``hard`` one of them;
    K = 3: normal 0, low light 1, backlight 2)."""
    if k not in MIXTURE_NAMES:
        raise ValueError(f"mixture: K = {k} not in {sorted(MIXTURE_NAMES)}")
    if hard not in ("both", "low_light", "backlight"):
        raise ValueError(f"mixture_hard: {hard!r} not in both / low_light / backlight")
    if k == 1:
        return 0
    if k == 2 and hard != "both":
        return int(bool(conditions.get(hard)))
    if conditions.get("low_light"):
        return 1
    if conditions.get("backlight"):
        return 2 if k == 3 else 1
    return 0


def sim_renderer(distance: tuple[float, float] = (1.0, 6.0),
                 yaw_deg: tuple[float, float] = (-30.0, 30.0),
                 n_pallets: tuple[int, int] = (1, 2), p_low_light: float = 0.15,
                 p_backlight: float = 0.15) -> Renderer:
    """Images from the project simulator (forksight.sim.camera + random_scenario)."""
    from forksight.sim.camera import ImageConditions, render_image
    from forksight.sim.scenarios import random_scenario

    def render(seed: int, no_pallets: bool, rng: np.random.Generator) -> Sample:
        cond = sample_conditions(rng, p_low_light, p_backlight)
        scn = random_scenario(seed, n_pallets=n_pallets, distance=distance, yaw_deg=yaw_deg,
                              distractors=True, no_pallets=no_pallets)
        res = render_image(scn.scene, scn.world_T_camera(), scn.rig.intrinsics,
                           np.random.default_rng([seed, 7]), ImageConditions.from_dict(cond))
        return sample_from_render(res, seed, cond)

    return render


def envelope_renderer(distance: tuple[float, float] = (1.5, 4.0),
                      yaw_deg: tuple[float, float] = (-15.0, 15.0),
                      shares: tuple[float, float] = (0.15, 0.15)) -> Renderer:
    """Control images drawn exactly like the evaluation's (same scenario and condition
    streams as ``forksight eval camera``, on control seeds): the threshold, the eq. 5.10
    correction and the σ scale are then fitted on the distribution they are judged on.
    ``shares`` (low light, backlight): (0, 1) draws the same scenes all backlit, for the
    backlight filter, which only ever sees backlit frames."""
    from types import SimpleNamespace

    def render(seed: int, no_pallets: bool, rng: np.random.Generator) -> Sample:
        from services.camera.evaluate import _render

        img, truths, cond = _render(seed, no_pallets, distance, yaw_deg, shares)
        return sample_from_render(SimpleNamespace(image=img, pallets=truths), seed, cond)

    return render


WindowRenderer = Callable[[int], list[np.ndarray]]


def dark_window_renderer(burst: int, cache_dir: str | None = None,
                         distance: tuple[float, float] = (1.5, 4.0),
                         yaw_deg: tuple[float, float] = (-15.0, 15.0)) -> WindowRenderer:
    """The camera service's frame window (grey, oldest → newest; ``evaluate.render_window``)
    of a clutter scene drawn all low-light: ``burst`` still frames when drawn without motion
    blur, else the single frame. The newest frame is the single-frame render, so one window
    gives both what a moving and what a standing vehicle's camera would be shown. Cached as
    ``{seed}.npy`` under ``cache_dir``."""
    from pathlib import Path

    root = Path(cache_dir) if cache_dir else None

    def render(seed: int) -> list[np.ndarray]:
        from services.camera.evaluate import render_window

        f = root / f"{seed}.npy" if root is not None else None
        if f is not None and f.is_file():
            return list(np.load(f))
        window, _, _ = render_window(seed, True, distance, yaw_deg, (1.0, 0.0), burst)
        frames = np.stack([to_gray(w).astype(np.uint8) for w in window])
        if f is not None:
            f.parent.mkdir(parents=True, exist_ok=True)
            np.save(f, frames)
        return list(frames)

    return render


def cached(renderer: Renderer, cache_dir: str | None) -> Renderer:
    """Wrap a renderer with an on-disk cache keyed by (seed, no_pallets): re-training with
    other SVM settings then skips rendering. The rng is only drawn by the renderer, so a
    cached sample is exactly what a fresh render with the same seed would give."""
    if cache_dir is None:
        return renderer
    from pathlib import Path

    root = Path(cache_dir)
    root.mkdir(parents=True, exist_ok=True)

    def render(seed: int, no_pallets: bool, rng: np.random.Generator) -> Sample:
        f = root / f"{seed}_{int(no_pallets)}.npz"
        if f.is_file():
            import json

            with np.load(f, allow_pickle=False) as z:
                return Sample(z["gray"], z["boxes"], z["centers"], z["scan_centers"],
                              z["distances"], z["yaws"], int(z["seed"]),
                              json.loads(str(z["conditions"])))
        s = renderer(seed, no_pallets, rng)
        import json

        np.savez_compressed(f, gray=s.gray, boxes=s.boxes, centers=s.centers,
                            scan_centers=s.scan_centers, distances=s.distances, yaws=s.yaws,
                            seed=s.seed, conditions=np.array(json.dumps(s.conditions)))
        return s

    return render


def fully_visible(p: Any) -> bool:
    """A pallet face that is a fair positive: visible, inside the frame, not occluded."""
    inside = float(getattr(p, "inside_fraction", 1.0))
    occl = float(getattr(p, "occluded_fraction", 0.0))
    return bool(p.visible) and inside >= 0.99 and occl <= 0.05


def sample_from_render(res: Any, seed: int = 0, cond: dict | None = None) -> Sample:
    """Fully visible pallet faces are positives; partly visible ones are neither positives
    nor negatives (kept as ``_ignore_boxes`` so negative sampling stays away from them)."""
    vis = [p for p in res.pallets if fully_visible(p)]
    conditions = dict(cond or {})
    conditions["_ignore_boxes"] = [list(map(float, p.bbox)) for p in res.pallets
                                   if not fully_visible(p)]
    return Sample(
        gray=to_gray(res.image).astype(np.uint8),
        boxes=np.array([p.bbox for p in vis], dtype=float).reshape(-1, 4),
        centers=np.array([p.face_center_px for p in vis], dtype=float).reshape(-1, 2),
        scan_centers=np.array([p.scanplane_center_px for p in vis], dtype=float).reshape(-1, 2),
        distances=np.array([p.distance for p in vis], dtype=float),
        yaws=np.array([p.yaw for p in vis], dtype=float),
        seed=seed, conditions=conditions,
    )


def flip_sample(s: Sample) -> Sample:
    """Left–right mirror of an image and its boxes."""
    w = s.gray.shape[1]
    b = s.boxes.copy()
    if b.size:
        b[:, 0], b[:, 2] = w - 1 - s.boxes[:, 2], w - 1 - s.boxes[:, 0]
    c = dict(s.conditions)
    ign = np.array(c.get("_ignore_boxes", []), dtype=float).reshape(-1, 4)
    if ign.size:
        ign[:, [0, 2]] = w - 1 - ign[:, [2, 0]]
    c["_ignore_boxes"] = ign.tolist()
    cen = s.centers.copy()
    cen[:, 0] = w - 1 - cen[:, 0]
    return Sample(s.gray[:, ::-1].copy(), b, cen, s.scan_centers, s.distances, -s.yaws, s.seed, c)


def _iou_cover(boxes: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """(N,) max over gt of intersection / min(area) — any real overlap with a pallet."""
    if gt.size == 0 or boxes.size == 0:
        return np.zeros(len(boxes))
    iw = np.clip(np.minimum(boxes[:, None, 2], gt[None, :, 2])
                 - np.maximum(boxes[:, None, 0], gt[None, :, 0]), 0, None)
    ih = np.clip(np.minimum(boxes[:, None, 3], gt[None, :, 3])
                 - np.maximum(boxes[:, None, 1], gt[None, :, 1]), 0, None)
    inter = iw * ih
    a = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    b = (gt[:, 2] - gt[:, 0]) * (gt[:, 3] - gt[:, 1])
    return (inter / np.minimum(a[:, None], b[None, :])).max(axis=1)


def window_boxes(level_shape: tuple[int, int], scale: float, fshape: tuple[int, int],
                 cell: int = 8) -> np.ndarray:
    """Image-pixel object boxes of every window position of a level, (oh, ow, 4)."""
    fh, fw = fshape
    oh, ow = level_shape[0] - fh + 1, level_shape[1] - fw + 1
    top, left, bottom, right = OBJECT_CELLS
    ys, xs = np.mgrid[0:oh, 0:ow].astype(float)
    return np.stack([cell * (xs + 1 + left) / scale - 0.5, cell * (ys + 1 + top) / scale - 0.5,
                     cell * (xs + 1 + right) / scale - 0.5, cell * (ys + 1 + bottom) / scale - 0.5],
                    axis=-1)


def _excluded(sample: Sample) -> np.ndarray:
    ign = np.array(sample.conditions.get("_ignore_boxes", []), dtype=float).reshape(-1, 4)
    return np.vstack([sample.boxes, ign])


def positive_windows(levels: list[Level], sample: Sample, fshape: tuple[int, int],
                     cell: int = 8, n_levels: int = 2, weights: np.ndarray | None = None,
                     bias: float = 0.0, shift: int = 1, min_iou: float = 0.7,
                     faces: np.ndarray | None = None, scored: bool = False,
                     per_level: bool = False) -> list[Any]:
    """Positive feature windows of every visible face box.

    Without ``weights``: the window whose object box is centred on the face box, at the
    ``n_levels`` best-fitting pyramid levels (a little scale jitter). Centring (not aligning
    the top-left corner) matters: with corner alignment the object centre drifts with the
    level's size mismatch and the learned template peaks off the face centre.
    With ``weights`` (latent placement): the single best-scoring window among ±``shift``
    cells around the centred one at the ``n_levels`` nearest levels whose box keeps
    IoU ≥ ``min_iou`` with the face box. ``faces`` (bool per box) restricts the boxes;
    ``scored`` (latent only) returns one (score, window) or None per box instead.
    ``per_level`` (latent only): the best window at each of the levels (keeps the scale
    jitter, re-aligns only the position).
    """
    fh, fw = fshape
    top, left, bottom, right = OBJECT_CELLS
    ocx, ocy = 0.5 * (left + right), 0.5 * (top + bottom)
    out: list[Any] = []
    for k, box in enumerate(sample.boxes):
        u0, v0, u1, v1 = box
        w, h = u1 - u0, v1 - v0
        if w <= 1 or h <= 1 or (faces is not None and not faces[k]):
            if scored:
                out.append(None)
            continue
        cu, cv = 0.5 * (u0 + u1), 0.5 * (v0 + v1)
        errs = [abs(np.log(lv.scale * w / (cell * (right - left))))
                + abs(np.log(lv.scale * h / (cell * (bottom - top)))) for lv in levels]
        best: tuple[float, np.ndarray] | None = None
        for li in np.argsort(errs)[:n_levels]:
            if errs[li] > 0.5:
                continue
            lv = levels[int(li)]
            x0 = int(round(lv.scale * (cu + 0.5) / cell - 1 - ocx))
            y0 = int(round(lv.scale * (cv + 0.5) / cell - 1 - ocy))
            hh, ww = lv.features.shape[:2]
            if per_level and best is not None and not scored:
                out.append(best[1])
                best = None
            if weights is None:
                if 0 <= y0 <= hh - fh and 0 <= x0 <= ww - fw:
                    out.append(lv.features[y0:y0 + fh, x0:x0 + fw].reshape(-1))
                continue
            for y in range(y0 - shift, y0 + shift + 1):
                for x in range(x0 - shift, x0 + shift + 1):
                    if not (0 <= y <= hh - fh and 0 <= x <= ww - fw):
                        continue
                    wb = np.array([[cell * (x + 1 + left) / lv.scale - 0.5,
                                    cell * (y + 1 + top) / lv.scale - 0.5,
                                    cell * (x + 1 + right) / lv.scale - 0.5,
                                    cell * (y + 1 + bottom) / lv.scale - 0.5]])
                    if _iou(wb, box[None])[0, 0] < min_iou:
                        continue
                    f = lv.features[y:y + fh, x:x + fw].reshape(-1)
                    sc = float(f @ weights + bias)
                    if best is None or sc > best[0]:
                        best = (sc, f)
        if scored:
            out.append(best)
        elif best is not None:
            out.append(best[1])
    return out


def _loc_negative(boxes: np.ndarray, gt: np.ndarray, loc: tuple[float, float, float]
                  ) -> np.ndarray:
    """(M, G): window m is badly localised on face g (centre or size off, see TrainConfig)."""
    du, dv, r = loc
    wg, hg = gt[:, 2] - gt[:, 0], gt[:, 3] - gt[:, 1]
    ww = boxes[:, 2] - boxes[:, 0]
    cb = 0.5 * (boxes[:, None, 0:2] + boxes[:, None, 2:4])  # (M, 1, 2) window centres
    cg = 0.5 * (gt[None, :, 0:2] + gt[None, :, 2:4])  # (1, G, 2) face box centres
    cu, cv = np.abs(cb - cg)[..., 0], np.abs(cb - cg)[..., 1]
    ratio = ww[:, None] / wg[None, :]
    return (cu >= du * wg[None, :]) | (cv >= dv * hg[None, :]) | (ratio > r) | (ratio < 1.0 / r)


def _negative_ok(boxes: np.ndarray, sample: Sample, max_iou: float = 0.5,
                 loc: tuple[float, float, float] | None = None) -> np.ndarray:
    """Windows that may serve as negatives: IoU < 0.5 with every fully visible face (so
    badly aligned windows on a pallet are negatives — this is what makes the score peak
    sharp) and no real overlap (< 20 % cover) with partly visible pallets."""
    ok = np.ones(len(boxes), bool)
    if sample.boxes.size:
        io = _iou(boxes, sample.boxes)
        neg = io < max_iou
        if loc is not None:
            neg |= _loc_negative(boxes, sample.boxes, loc)
        ok &= neg.all(axis=1)
    ign = np.array(sample.conditions.get("_ignore_boxes", []), dtype=float).reshape(-1, 4)
    if ign.size:
        ok &= _iou_cover(boxes, ign) < 0.2
    return ok


def _iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    iw = np.clip(np.minimum(a[:, None, 2], b[None, :, 2])
                 - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    ih = np.clip(np.minimum(a[:, None, 3], b[None, :, 3])
                 - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    inter = iw * ih
    aa = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    bb = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / (aa[:, None] + bb[None, :] - inter)


def negative_windows(levels: list[Level], sample: Sample, fshape: tuple[int, int],
                     rng: np.random.Generator, n: int, weights: np.ndarray | None = None,
                     bias: float = 0.0, min_score: float = -1.0, cell: int = 8,
                     near: int = 0, max_iou: float = 0.5,
                     weights2: np.ndarray | None = None,
                     loc: tuple[float, float, float] | None = None,
                     components: tuple[list[np.ndarray], list[float]] | None = None
                     ) -> list[np.ndarray]:
    """Negative windows: random (weights None) or the highest-scoring ones above
    ``min_score`` under the current filter (hard negatives). ``near`` extra random
    windows are drawn among the misaligned windows on the pallets (IoU 0.1–0.5).
    ``components`` (weights, biases of a mixture): hard negatives are mined against the
    mixture score max_k(W_k ⋆ F + b_k) (``weights`` is then only the "mine" switch)."""
    fh, fw = fshape
    cands = []  # (score, level, y, x)
    near_c = []
    for li, lv in enumerate(levels):
        hh, ww = lv.features.shape[:2]
        if hh < fh or ww < fw:
            continue
        boxes = window_boxes((hh, ww), lv.scale, fshape, cell).reshape(-1, 4)
        ok = _negative_ok(boxes, sample, max_iou, loc)
        if near and sample.boxes.size:
            io = _iou(boxes, sample.boxes).max(axis=1)
            near_c += [(li, int(j)) for j in np.flatnonzero(ok & (io > 0.1))]
        if weights is None:
            idx = np.flatnonzero(ok)
            if idx.size:
                k = min(idx.size, max(1, n // max(len(levels), 1)))
                for j in rng.choice(idx, size=k, replace=False):
                    cands.append((0.0, li, int(j) // (ww - fw + 1), int(j) % (ww - fw + 1)))
        else:
            if components is not None:
                s = score_map_max(lv.features, components[0], biases=components[1]).reshape(-1)
            else:
                s = score_map(lv.features, weights, bias).reshape(-1)
            if weights2 is not None:  # mixture score: max over the two twins
                s = np.maximum(s, score_map(lv.features, weights2, bias).reshape(-1))
            idx = np.flatnonzero(ok & (s > min_score))
            if idx.size:
                top_idx = idx[np.argsort(-s[idx])[:n]]
                for j in top_idx:
                    cands.append((float(s[j]), li, int(j) // (ww - fw + 1), int(j) % (ww - fw + 1)))
    if weights is not None:
        cands.sort(key=lambda t: -t[0])
        cands = cands[:n]
    if near_c:
        for k in rng.choice(len(near_c), size=min(near, len(near_c)), replace=False):
            li, j = near_c[int(k)]
            ww = levels[li].features.shape[1]
            cands.append((0.0, li, j // (ww - fw + 1), j % (ww - fw + 1)))
    return [levels[li].features[y:y + fh, x:x + fw].reshape(-1) for _, li, y, x in cands]


def fit_svm(X: np.ndarray, y: np.ndarray, C: float, pos_weight: float, seed: int
            ) -> tuple[np.ndarray, float]:
    from sklearn.svm import LinearSVC

    clf = LinearSVC(C=C, class_weight={1: pos_weight, 0: 1.0}, random_state=seed,
                    max_iter=4000, dual=True, tol=1e-4)
    clf.fit(X, y)
    return clf.coef_.ravel().astype(np.float32), float(clf.intercept_[0])


def fit_mixture_svm(Xp: np.ndarray, zp: np.ndarray, Xn: np.ndarray, k: int, C: float,
                    pos_weight: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Joint linear SVM of a K-component mixture: (K, D) weights and (K,) biases.

    The joint problem's feature vector is one-hot(component) ⊗ [window features, 1] (a bias
    per component); a positive sits in its component's block, every negative in every block
    (it must score ≤ −1 under each component — the hinge sum that bounds the hinge of the
    max, as in Felzenszwalb's data-mined latent SVM with the negatives' latent component
    free). Blocks then share no coordinate and the L2 regulariser is a sum over blocks, so
    the joint optimum is exactly K liblinear problems with the same C, class weights and
    negatives — solved one after the other, without materialising K copies of the negative
    cache (tests/camera/test_camera_mixture.py checks this against the literal joint SVM).
    Same C, same negatives and one margin scale make the component scores comparable."""
    zp = np.asarray(zp)
    W = np.zeros((k, Xp.shape[1]), np.float32)
    b = np.zeros(k, np.float64)
    for c in range(k):
        Xc = Xp[zp == c]
        if not len(Xc):
            raise RuntimeError(f"mixture component {c} has no positives")
        X = np.vstack([Xc, Xn])
        y = np.r_[np.ones(len(Xc), np.int64), np.zeros(len(Xn), np.int64)]
        W[c], b[c] = fit_svm(X, y, C, pos_weight, seed)
    return W, b


def relabel_components(Xp: np.ndarray, W: np.ndarray, b: np.ndarray, z: np.ndarray,
                       min_positives: int) -> tuple[np.ndarray, dict[str, Any]]:
    """Latent component of every positive (Felzenszwalb et al. 2010 §4.2, the mixture's
    latent variable): the component scoring it highest. Kept unchanged when that would
    leave a component with fewer than ``min_positives`` (a collapsing mixture)."""
    z_new = np.argmax(Xp @ W.T + b, axis=1)
    counts = np.bincount(z_new, minlength=len(W))
    ok = bool(counts.min() >= min_positives)
    return (z_new if ok else z), {"moved": int(np.sum(z_new != z)), "counts": counts.tolist(),
                                  "applied": ok}


def train_filter(renderer: Renderer, cfg: TrainConfig,
                 log: Callable[[str], None] = lambda s: None) -> tuple[RootFilter, dict]:
    """Render, extract, train, mine; returns the filter (threshold etc. not yet fitted)."""
    t0 = time.perf_counter()
    fshape = FILTER_CELLS
    pos_imgs, neg_imgs = [], []
    for i in range(cfg.n_pos_images):
        pos_imgs.append(renderer(TRAIN_SEED_BASE + cfg.seed * 10_000 + i, False,
                                 np.random.default_rng([cfg.seed, 1, i])))
    for i in range(cfg.n_neg_images):
        neg_imgs.append(renderer(TRAIN_SEED_BASE + cfg.seed * 10_000 + 5_000 + i, True,
                                 np.random.default_rng([cfg.seed, 2, i])))
    t_render = time.perf_counter() - t0
    log(f"rendered {len(pos_imgs)} pallet + {len(neg_imgs)} clutter images in {t_render:.0f} s")
    rng = np.random.default_rng([cfg.seed, 3])
    loc = None if cfg.loc_du is None or cfg.loc_dv is None else (cfg.loc_du, cfg.loc_dv,
                                                                  cfg.loc_scale)

    def pyr(s: Sample) -> list[Level]:
        sc = pyramid_scales(s.gray.shape, cfg.min_scale, cfg.image_scale, cfg.per_octave, fshape)
        from services.camera.identifier import preprocess

        g = preprocess(s.gray.astype(np.float32), cfg)
        return feature_pyramid(g, sc, 8, cfg.per_octave, noise_eps=cfg.hog_noise_eps,
                               noise_floor=cfg.hog_noise_floor)

    def mirror_rows(X: np.ndarray) -> np.ndarray:
        """Flattened windows of the mirrored image (see hog.mirror_features)."""
        X4 = X.reshape(len(X), fshape[0], fshape[1], -1)
        return np.ascontiguousarray(X4[:, :, ::-1][..., MIRROR_CHANNELS]).reshape(len(X), -1)

    K = int(cfg.mixture)
    if K > 1 and (cfg.mirror_pair or cfg.latent_rounds):
        raise ValueError("mixture: not combined with mirror_pair or latent placement")
    P, N, Z = [], [], []  # Z: mixture component of every positive window
    from services.camera.evaluate import condition_key

    for s in pos_imgs:
        lv = pyr(s)
        sel = (s.yaws >= 0) if cfg.mirror_pair else None
        # a specialist's positives: its condition only (a training label); every image
        # still gives negatives
        use = cfg.specialist is None or condition_key(s.conditions) == cfg.specialist
        n0 = len(P)
        if use:
            P += positive_windows(lv, s, fshape, n_levels=cfg.pos_levels, faces=sel)
        N += negative_windows(lv, s, fshape, rng, cfg.random_per_image // 2,
                              near=cfg.near_per_image, max_iou=cfg.neg_max_iou, loc=loc)
        if use and (cfg.flip or cfg.mirror_pair):
            # pallet faces are left–right symmetric: mirrored images are positives (for a
            # mirrored pair, the mirror of a negative-yaw face is a positive-yaw face)
            fs = flip_sample(s)
            P += positive_windows(pyr(fs), fs, fshape, n_levels=cfg.pos_levels,
                                  faces=(fs.yaws > 0) if cfg.mirror_pair else None)
        Z += [mixture_component(s.conditions, K, cfg.mixture_hard)] * (len(P) - n0)
    for s in neg_imgs:
        N += negative_windows(pyr(s), s, fshape, rng, cfg.random_per_image,
                              max_iou=cfg.neg_max_iou, loc=loc)
    if not P or not N:
        raise RuntimeError(f"no training windows (positives {len(P)}, negatives {len(N)})")
    Xp = np.array(P, np.float32)
    Xn = np.array(N, np.float32)
    zp = np.array(Z, np.int64)
    if cfg.mirror_pair:  # the twin must reject the mirrored negatives too
        Xn = np.vstack([Xn, mirror_rows(Xn)])
    n_random = len(Xn)
    log(f"{len(Xp)} positive windows, {len(Xn)} random negatives")

    def fit() -> tuple[np.ndarray, float]:
        X = np.vstack([Xp, Xn])
        y = np.r_[np.ones(len(Xp), np.int64), np.zeros(len(Xn), np.int64)]
        return fit_svm(X, y, cfg.C, cfg.pos_weight, cfg.seed)

    Wm = bm = None  # mixture weights (K, D) / biases (K,); component 0 is also w, b

    def fit_mix() -> tuple[np.ndarray, float]:
        nonlocal Wm, bm
        Wm, bm = fit_mixture_svm(Xp, zp, Xn, K, cfg.C, cfg.pos_weight, cfg.seed)
        return Wm[0], float(bm[0])

    def max_score(X: np.ndarray) -> np.ndarray:
        return X @ w + b if K == 1 else (X @ Wm.T + bm).max(axis=1)

    def comps() -> tuple[list[np.ndarray], list[float]] | None:
        if K == 1:
            return None
        return [v.reshape(fshape[0], fshape[1], -1) for v in Wm], [float(v) for v in bm]

    if K > 1:
        fit = fit_mix  # noqa: F811 — the joint mixture SVM replaces the single filter
        names = mixture_names(K, cfg.mixture_hard)
        log("mixture: positives per component " + ", ".join(
            f"{n} {int(np.sum(zp == c))}" for c, n in enumerate(names)))
    w, b = fit()
    rounds = []
    relabels = []
    for r in range(cfg.mining_rounds):
        W = w.reshape(fshape[0], fshape[1], -1)
        W2 = mirror_features(W) if cfg.mirror_pair else None
        if K > 1 and r < cfg.mixture_relabel:
            zp, rec = relabel_components(Xp, Wm, bm, zp, cfg.mixture_min_positives)
            relabels.append({"round": r + 1, **rec})
            log(f"relabel {r + 1}: {rec['moved']} positives moved, counts {rec['counts']}"
                + ("" if rec["applied"] else " (skipped: a component too small)"))
        mix = comps()
        hard = []
        latent = r < cfg.latent_rounds
        if latent:
            P = []
        lat = dict(n_levels=cfg.pos_levels if cfg.latent_per_level else cfg.latent_levels,
                   weights=w, bias=b, shift=cfg.latent_shift, min_iou=cfg.latent_iou,
                   per_level=cfg.latent_per_level)
        for s in pos_imgs:
            lv = pyr(s)
            hard += negative_windows(lv, s, fshape, rng, cfg.mining_per_image, W, b, -1.0,
                                     max_iou=cfg.neg_max_iou, loc=loc, weights2=W2,
                                     components=mix)
            if latent and cfg.mirror_pair:
                # latent orientation: per face, the better of the window and its mirror
                fs = flip_sample(s)
                a = positive_windows(lv, s, fshape, scored=True, **lat)
                m = positive_windows(pyr(fs), fs, fshape, scored=True, **lat)
                for pa, pm in zip(a, m, strict=True):
                    cand = [c for c in (pa, pm) if c is not None]
                    if cand:
                        P.append(max(cand, key=lambda c: c[0])[1])
            elif latent:
                P += positive_windows(lv, s, fshape, **lat)
                if cfg.flip:
                    fs = flip_sample(s)
                    P += positive_windows(pyr(fs), fs, fshape, **lat)
        if latent and P:
            Xp = np.array(P, np.float32)
        for s in neg_imgs:
            hard += negative_windows(pyr(s), s, fshape, rng, cfg.mining_per_image, W, b, -1.0,
                                     max_iou=cfg.neg_max_iou, loc=loc, weights2=W2,
                                     components=mix)
        if hard:
            H = np.array(hard, np.float32)
            if cfg.mirror_pair:
                H = np.vstack([H, mirror_rows(H)])
            Xn = np.vstack([Xn, H])
            # Keep the negative cache bounded (Felzenszwalb: shrink by easy examples).
            if len(Xn) > 60_000:
                sc = max_score(Xn)
                Xn = Xn[np.argsort(-sc)[:60_000]]
        rounds.append({"round": r + 1, "hard_negatives": len(hard), "negatives": len(Xn),
                       "latent_positives": int(len(Xp)) if latent else None})
        log(f"mining round {r + 1}: {len(hard)} hard negatives, cache {len(Xn)}")
        w, b = fit()
    W = w.reshape(fshape[0], fshape[1], -1)
    filt = RootFilter(W, b, OBJECT_CELLS, 8, {"mirror_pair": True} if cfg.mirror_pair else {})
    if K > 1:
        filt.extra_weights = np.ascontiguousarray(Wm[1:].reshape(K - 1, *W.shape))
        filt.extra_bias = np.asarray(bm[1:], np.float64)
        filt.meta.update({"mixture": K,
                          "mixture_components": list(mixture_names(K, cfg.mixture_hard)),
                          "mixture_positives": np.bincount(zp, minlength=K).tolist(),
                          "mixture_relabel": relabels})
    info = {
        "positive_images": len(pos_imgs), "negative_images": len(neg_imgs),
        "positive_windows": int(len(Xp)), "random_negative_windows": int(n_random),
        "final_negative_windows": int(len(Xn)), "mining": rounds,
        "train_accuracy_pos": float(np.mean(max_score(Xp) > 0)),
        "train_accuracy_neg": float(np.mean(max_score(Xn) < 0)),
        "seconds_render": t_render, "seconds_total": time.perf_counter() - t0,
        "train_scenario_seeds": [TRAIN_SEED_BASE + cfg.seed * 10_000,
                                 TRAIN_SEED_BASE + cfg.seed * 10_000 + 5_000
                                 + cfg.n_neg_images - 1],
    }
    return filt, info


def _match_control(out: list, s: Sample) -> tuple[list, int]:
    """Per visible face: best accepted identification (box covering ≥ 50 %) as
    (score, raw peak, std, bbox, target, distance, feature window or None); plus the count
    of accepted detections on nothing (false positives)."""
    rows = []
    used = set()
    for b, c, d in zip(s.boxes, s.centers, s.distances, strict=True):
        best = None
        for k, (ident, dbg) in enumerate(out):
            if not ident.accepted or _iou_cover(np.array([ident.bbox]), b[None])[0] < 0.5:
                continue
            e = float(np.hypot(*(np.array(dbg["raw_peak"]) - c)))
            if best is None or e < best[0]:
                best = (e, k)
        if best is not None:
            ident, dbg = out[best[1]]
            used.add(best[1])
            rows.append((ident.score, dbg["raw_peak"], dbg["std"], ident.bbox, tuple(c), float(d),
                         dbg.get("window"), bool(dbg.get("low_light", False))))
    excl = _excluded(s)
    fp = sum(1 for k, (ident, _) in enumerate(out) if ident.accepted and k not in used
             and _iou_cover(np.array([ident.bbox]), excl).max(initial=0.0) < 0.1)
    return rows, fp


def calibrate(filt: RootFilter, renderer: Renderer, cfg: TrainConfig,
              log: Callable[[str], None] = lambda s: None,
              base: dict[str, Any] | None = None,
              offset_renderer: Renderer | None = None,
              low_light_renderer: Renderer | None = None,
              dark_windows: WindowRenderer | None = None,
              burst: int = 1) -> dict[str, Any]:
    """Fit, on control images (seeds never used for the filter nor for evaluation), the
    detection threshold, the eq. 5.10 correction and the σ scale of the eq. 3.3 covariance,
    then run the calibrated detector on the control pallet images and count exactly like
    ``forksight eval camera`` (``control_statistics``), so that the report predicts the
    held-out evaluation. The pallet images are split: A (even index) fits the offset
    regressor and eq. 5.10, B (odd) the σ scale; the report gives both splits.

    Threshold: ``thr_margin`` above the best accepted detection on the control clutter
    images (a margin for the tail of a larger unseen set), but at most the ``thr_quantile``
    quantile of the matched pallet scores (recall wins when they conflict).
    Offset regressor (``cfg.offset_regressor``, services/camera/offset.py): ridge fit of the
    horizontal true-centre offset from the detection window, on the matched control
    detections of split A plus those on the filter-training pallet images (``offset_renderer``, same
    seeds as train_filter's positives) — the yaw-dependent part eq. 5.10 cannot represent.
    Correction: least squares of (regressed) peak → true face centre (eq. 5.10).
    σ scale: per axis a² = mean((e² − floor²)/σ²) of the corrected peak error on split B,
    so that the mean NEES is ≈ 2 there (the eq. 3.3 σ is a score-map spread, not a pixel
    error; the thesis uses it for rejection, fusion needs it in pixels).
    """
    from services.camera.correction import fit_correction
    from services.camera.identifier import CameraIdentifier, DetectorConfig

    probe_thr = -0.6
    # Levels enter the eq. 3.2 product when they reach the probe threshold − margin, for the
    # probe and the final pass alike (and in the stored model): the detection threshold
    # fitted below then only selects detections.
    level_thr = probe_thr - float((base or {}).get("level_margin", 1.0))

    def ident(thr: float) -> CameraIdentifier:
        return CameraIdentifier(filt, DetectorConfig(**{
            "image_scale": cfg.image_scale, "min_scale": cfg.min_scale,
            "per_octave": cfg.per_octave, **(base or {}), "threshold": thr,
            "level_threshold": level_thr,
            "correction": {"k_w": 0.0, "k_h": 0.0}, "cov_scale": (1.0, 1.0),
            "cov_floor_px": 0.0, "offset_regressor": False}))

    pos = [renderer(CONTROL_SEED_BASE + cfg.seed * 10_000 + i, False,
                    np.random.default_rng([cfg.seed, 4, i])) for i in range(cfg.n_control_images)]
    neg = [renderer(CONTROL_SEED_BASE + cfg.seed * 10_000 + 5_000 + i, True,
                    np.random.default_rng([cfg.seed, 5, i]))
           for i in range(cfg.n_control_neg_images)]
    routed = _routed_frames(cfg, base)
    if routed is not None:  # a gated filter sees only the frames the gate routes to it
        pos, neg = [s for s in pos if routed(s.gray)], [s for s in neg if routed(s.gray)]
        log(f"{'+'.join(cfg.frames)} frames: {len(pos)} pallet + {len(neg)} clutter "
            "control images routed to this filter")
    # One detection pass at the probe threshold serves both the threshold fit and the final
    # numbers: greedy NMS keeps a box depending only on higher-scoring boxes and the level
    # inclusion score is fixed, so the output at threshold t is exactly the probe output
    # restricted to scores > t (up to the max_detections cap, far from reached here).
    probe = ident(probe_thr)
    outs = [probe.identify_debug(s.gray, debug=True) for s in pos]
    scores = []
    for s, out in zip(pos, outs, strict=True):
        scores += [r[0] for r in _match_control(out, s)[0]]
    neg_acc_img = [[d.score for d in probe.identify(s.gray) if d.accepted] for s in neg]
    neg_max = max((v for a in neg_acc_img for v in a), default=-1.0)
    q = float(np.quantile(scores, cfg.thr_quantile)) if scores else 0.0
    thr = float(min(neg_max + cfg.thr_margin, q))
    # Dark frames have the highest clutter tail, and ~15 % of the control clutter is too
    # few to see it: the low-light threshold comes from dark clutter frames of their own
    # (``low_light_renderer``: the control scenes drawn all low-light), best accepted
    # score + margin, never below ``thr`` and without the recall cap.
    # ``dark_windows`` (with ``burst`` > 1): the same scenes as the standing camera's windows
    # (burst.py); the threshold then covers both inputs a dark frame can reach the filter
    # as — alone (a moving vehicle) and averaged (a standing one), whose clutter can score
    # higher for the lower noise.
    thr_low = thr_low_burst = None
    dark_info: dict[str, Any] = {}
    if dark_windows is not None or low_light_renderer is not None:
        seeds = [CONTROL_SEED_BASE + cfg.seed * 10_000 + 5_000 + i
                 for i in range(cfg.n_control_neg_images)]
        single_max = burst_max = -1.0
        n_dark = n_avg = 0
        if dark_windows is not None:
            from services.camera.burst import burst_input

            bprobe = CameraIdentifier(probe.filt, DetectorConfig(**{
                **probe.config.to_dict(), "burst_frames": max(1, int(burst))}))
            for k, seed in enumerate(seeds):
                window = dark_windows(seed)
                if not probe.low_light(window[-1]):
                    continue
                n_dark += 1
                single_max = max([single_max] + [d.score for d in probe.identify(window[-1])
                                                 if d.accepted])
                x, n = burst_input(bprobe, window)
                if n > 1:
                    n_avg += 1
                    burst_max = max([burst_max] + [d.score for d in
                                                   probe.identify(x, frames=n) if d.accepted])
                if (k + 1) % 500 == 0:
                    log(f"dark clutter {k + 1}/{len(seeds)}: best single {single_max:.3f}, "
                        f"best burst {burst_max:.3f}")
        else:
            dark = [low_light_renderer(seed, True, np.random.default_rng([cfg.seed, 5, i]))
                    for i, seed in enumerate(seeds)]
            dark = [s for s in dark if probe.low_light(s.gray)]
            n_dark = len(dark)
            single_max = max((d.score for s in dark for d in probe.identify(s.gray)
                              if d.accepted), default=-1.0)
        # each input its own threshold, as each frame class has its own σ scale
        thr_low = float(max(thr, single_max + cfg.thr_margin))
        if n_avg:
            thr_low_burst = float(max(thr, burst_max + cfg.thr_margin))
        dark_info = {"dark_clutter_frames": n_dark, "dark_clutter_bursts": n_avg,
                     "dark_clutter_max_single": single_max,
                     "dark_clutter_max_burst": burst_max if n_avg else None}
        log(f"low-light threshold {thr_low:.3f}: best accepted score {single_max:.3f} on "
            f"{n_dark} dark clutter frames; on {n_avg} of them averaged {burst_max:.3f}, "
            f"burst threshold {thr_low_burst if n_avg else float('nan'):.3f}")
    final = ident(thr)
    # Splits of the control pallet images: A (even index) fits the positional corrections
    # (offset regressor with the training images, eq. 5.10), B (odd) fits the σ scale, so
    # the NEES reported on A and the recall reported on B are not in-sample for those fits.
    rows, rows_b, fp = [], [], 0
    for i, (s, out) in enumerate(zip(pos, outs, strict=True)):
        r, f = _match_control([(i_, d) for i_, d in out if i_.score > (
            thr_low if thr_low is not None and d["low_light"] else thr)], s)
        (rows if i % 2 == 0 else rows_b).extend(r)
        fp += f
    reg = None
    n_reg = n_reg_train = 0
    if cfg.offset_regressor and rows:
        from services.camera.offset import fit_offset_regressor

        extra = []
        if offset_renderer is not None:
            for i in range(cfg.n_pos_images):
                s = offset_renderer(TRAIN_SEED_BASE + cfg.seed * 10_000 + i, False,
                                    np.random.default_rng([cfg.seed, 1, i]))
                if routed is None or routed(s.gray):
                    extra += _match_control(final.identify_debug(s.gray, debug=True), s)[0]
        fit_rows = [r for r in rows + extra
                    if np.hypot(*(np.subtract(r[4], r[1]))) <= 40.0]  # drop gross mismatches
        if len(fit_rows) >= 20:
            reg = fit_offset_regressor(
                np.array([r[6] for r in fit_rows]),
                np.array([(r[4][0] - r[1][0]) / (r[3][2] - r[3][0]) for r in fit_rows]),
                seed=cfg.seed)
            n_reg, n_reg_train = len(fit_rows), len(extra)
            log(f"offset regressor: {len(fit_rows)} windows ({len(extra)} from training "
                f"images), ridge α {reg.alpha:g}")
        else:
            log(f"offset regressor: only {len(fit_rows)} windows, not fitted")
    fp_neg = sum(v > thr for a, s in zip(neg_acc_img, neg, strict=True) for v in a
                 if thr_low is None or v > thr_low or not probe.low_light(s.gray))

    def arrays(rs: list) -> tuple[np.ndarray, ...]:
        peaks = np.array([r[1] for r in rs], dtype=float).reshape(-1, 2)
        stds = np.array([r[2] for r in rs], dtype=float).reshape(-1, 2)
        bboxes = np.array([r[3] for r in rs], dtype=float).reshape(-1, 4)
        targets = np.array([r[4] for r in rs], dtype=float).reshape(-1, 2)
        if reg is not None and len(rs):  # the regressed offset first, eq. 5.10 on the rest
            peaks[:, 0] += (np.array([reg.predict(r[6]) for r in rs])
                            * (bboxes[:, 2] - bboxes[:, 0]))
        return peaks, stds, bboxes, targets

    from services.camera.correction import PeakCorrection

    floor = 0.5
    if rows:
        peaks, _, bboxes, targets = arrays(rows)
        corr = fit_correction(peaks, bboxes, targets)
    else:
        log("calibration: WARNING no control pallet was accepted; neutral calibration")
        corr = PeakCorrection(0.0, 0.0)
    def sigma_scale(rs: list) -> np.ndarray:
        peaks, stds, bboxes, targets = arrays(rs)
        w = bboxes[:, 2] - bboxes[:, 0]
        h = bboxes[:, 3] - bboxes[:, 1]
        e = targets - (peaks + np.c_[corr.k_w * w, corr.k_h * h])
        return np.sqrt(np.maximum(np.mean((e**2 - floor**2) / np.maximum(stds, 1e-6) ** 2,
                                          axis=0), 1e-6))

    # σ scale per frame class: denoised low-light frames scatter wider than the others for
    # the same eq. 3.3 spread, so each class gets its own (when it has ≥ 10 rows on split B)
    classes = {}
    for low in (False, True):
        rb = [r for r in rows_b if r[7] == low]
        ra = rb if len(rb) >= 10 else [r for r in rows + rows_b if r[7] == low]
        if ra:
            classes[low] = sigma_scale(ra)
    a = classes.get(False, classes.get(True, np.ones(2)))
    a_low = classes.get(True)
    info = {
        "threshold": thr, "level_threshold": level_thr,
        "correction": corr.to_dict(), "cov_scale": [float(a[0]), float(a[1])],
        **({"cov_scale_low_light": [float(a_low[0]), float(a_low[1])]}
           if a_low is not None and False in classes else {}),
        **({"threshold_low_light": thr_low} if thr_low is not None else {}),
        **({"threshold_low_light_burst": thr_low_burst} if thr_low_burst is not None else {}),
        "cov_floor_px": floor,
        **({"offset_regressor": {**reg.to_dict(), "windows": n_reg, "from_training_images":
                                 n_reg_train}} if reg is not None else {}),
    }
    # Control statistics with the fitted pipeline, counted exactly like the evaluation
    # (evaluate.score_image: envelope, IoU ≥ 0.3 match, corrected peak ≤ 10 px).
    stats = control_statistics(filt, info, base, cfg, pos, [i % 2 for i in range(len(pos))])
    n_faces = int(sum(len(s.boxes) for s in pos))
    info["control"] = {
        "images": len(pos), "clutter_images": len(neg), "faces_visible": n_faces,
        **stats,
        "false_accepted_clutter_images": int(fp_neg),
        "score_q02": q, "clutter_max_accepted_score_probe": float(neg_max), **dark_info,
        "calibration_fit_rows": {"positional_A": len(rows), "cov_scale_B": len(rows_b)},
        "scenario_seeds": [CONTROL_SEED_BASE + cfg.seed * 10_000,
                           CONTROL_SEED_BASE + cfg.seed * 10_000 + 5_000 + len(neg) - 1],
    }
    c = info["control"]
    log(f"calibration: threshold {thr:.3f}, k_w {corr.k_w:.3f}, k_h {corr.k_h:.3f}, "
        f"σ scale {a[0]:.3f}/{a[1]:.3f}; control (eval counting) accepted ≤ 10 px "
        f"{c['accepted']}/{c['pallets']} (split B {c['split_B']['accepted']}/"
        f"{c['split_B']['pallets']}), false accepts {fp} + {fp_neg}, NEES A "
        f"{c['split_A']['nees_mean']}")
    return info


def _routed_frames(cfg: TrainConfig, base: dict[str, Any] | None
                   ) -> Callable[[np.ndarray], bool] | None:
    """Which frames the filter being calibrated sees (``cfg.frames``; None = all)."""
    if cfg.frames is None:
        return None
    from services.camera.gate import FRAME_CLASSES, BacklightGate, FrameGate

    bad = set(cfg.frames) - set(FRAME_CLASSES)
    if bad or not cfg.frames:
        raise ValueError(f"frames {cfg.frames!r}: classes of {', '.join(FRAME_CLASSES)}")
    b = base or {}
    gate = FrameGate(BacklightGate(float(b.get("backlight_level", 250.0)),
                                   float(b.get("backlight_min_fraction", 1e-3))),
                     b.get("low_light_mean", cfg.low_light_mean))
    return lambda g: gate(g) in cfg.frames


def _truths(s: Sample) -> list[Any]:
    """Evaluation-style truth records of a Sample (partly visible faces as not visible)."""
    from types import SimpleNamespace

    out = [SimpleNamespace(bbox=tuple(map(float, b)), face_center_px=tuple(map(float, c)),
                           distance=float(d), yaw=float(y), visible=True)
           for b, c, d, y in zip(s.boxes, s.centers, s.distances, s.yaws, strict=True)]
    out += [SimpleNamespace(bbox=tuple(map(float, b)), face_center_px=(0.0, 0.0),
                            distance=0.0, yaw=0.0, visible=False)
            for b in s.conditions.get("_ignore_boxes", [])]
    return out


def control_statistics(filt: RootFilter, info: dict[str, Any], base: dict[str, Any] | None,
                       cfg: TrainConfig, pos: list[Sample], split: list[int]
                       ) -> dict[str, Any]:
    """Run the calibrated detector on the control pallet images and count like
    ``forksight eval camera`` (all images and per split; ``split`` 0 = A, 1 = B)."""
    from dataclasses import replace

    from services.camera.evaluate import EvalConfig, condition_key, score_image
    from services.camera.identifier import CameraIdentifier, DetectorConfig

    f2 = replace(filt, meta={**filt.meta, **info})  # keeps the mixture components
    idf = CameraIdentifier(f2, DetectorConfig(**{
        "image_scale": cfg.image_scale, "min_scale": cfg.min_scale,
        "per_octave": cfg.per_octave, **(base or {})}))
    ecfg = EvalConfig()
    acc: dict[str, Any] = {k: {"pallets": 0, "accepted": 0, "E": [], "C": []}
                           for k in ("all", "A", "B")}
    by: dict[str, list[int]] = {}
    fp = 0
    for s, sp in zip(pos, split, strict=True):
        faces, f = score_image(idf.identify(s.gray), _truths(s), ecfg)
        fp += f
        b = by.setdefault(condition_key(s.conditions), [0, 0])
        for face in faces:
            b[0] += 1
            b[1] += face.good
            for k in ("all", "AB"[sp]):
                acc[k]["pallets"] += 1
                acc[k]["accepted"] += face.good
                if face.match is not None:
                    acc[k]["E"].append(face.error)
                    acc[k]["C"].append(np.array(face.match.covariance))

    def summ(d: dict[str, Any]) -> dict[str, Any]:
        from forksight.uncertainty import nees, nees_band

        E = np.array(d["E"]).reshape(-1, 2)
        C = np.array(d["C"]).reshape(-1, 2, 2)
        v = nees(E, C) if len(E) else np.zeros(0)
        err = np.hypot(E[:, 0], E[:, 1]) if len(E) else np.zeros(0)
        return {"pallets": d["pallets"], "accepted": d["accepted"],
                "accepted_ratio": d["accepted"] / max(d["pallets"], 1), "matched": int(len(E)),
                "peak_error_px_median": float(np.median(err)) if len(err) else None,
                "nees_mean": float(v.mean()) if len(v) else None,
                "nees_band_95": list(nees_band(len(E), 2)) if len(E) else None}

    out = summ(acc["all"])
    out.update({"split_A": summ(acc["A"]), "split_B": summ(acc["B"]),
                "by_condition": {k: {"pallets": v[0], "accepted": v[1]} for k, v in by.items()},
                "false_accepted_pallet_images": int(fp)})
    return out


def training_report(meta: dict[str, Any]) -> str:
    """Markdown training report (docs/qualification/camera_training.md)."""
    t = meta["training"]
    c = meta["control"]
    cfgd = t["config"]
    lines = [
        "# Camera pallet detector — training report", "",
        "Generated by `forksight train camera` (services/camera/train.py). Images come from the",
        "project simulator only (`forksight.sim.camera.render_image` on",
        "`forksight.sim.scenarios.random_scenario`), distance "
        f"{cfgd['distance'][0]}–{cfgd['distance'][1]} m, yaw ±{cfgd['yaw_deg'][1]:.0f}°, random",
        "brightness / low light / backlight / noise / blur / motion blur, random clutter.", "",
        "## Seeds", "",
        f"- filter training scenes: {t['train_scenario_seeds'][0]}–{t['train_scenario_seeds'][1]}"
        f" (range reserved: {TRAIN_SEED_BASE}–{CONTROL_SEED_BASE - 1})",
        f"- control / held-out scenes: {c['scenario_seeds'][0]}–{c['scenario_seeds'][1]}"
        f" (range reserved: {CONTROL_SEED_BASE}–{EVAL_SEED_MIN - 1})",
        f"- evaluation (`forksight eval camera`) refuses seeds < {EVAL_SEED_MIN}.", "",
        "## Dataset", "",
        "| set | images | windows |", "|---|---|---|",
        f"| pallet images (+ mirrored) | {t['positive_images']} | "
        f"{t['positive_windows']} positive |",
        f"| clutter images without pallets | {t['negative_images']} | "
        f"{t['random_negative_windows']} random negatives |",
        f"| after {len(t['mining'])} hard-negative rounds | | "
        f"{t['final_negative_windows']} negatives |", "",
        "Mining rounds: " + ", ".join(f"round {m['round']}: +{m['hard_negatives']}"
                                      for m in t["mining"]) + ".", "",
        f"Linear SVM (liblinear, C = {cfgd['C']}, positive weight {cfgd['pos_weight']}); "
        f"training accuracy: positives {t['train_accuracy_pos']:.3f}, negatives "
        f"{t['train_accuracy_neg']:.3f}. Filter {meta.get('filter_cells', '6×24')} cells of 8 px, "
        "31-dim Felzenszwalb HOG.", "",
        f"Time: {t.get('cpu_seconds_total', float('nan')):.0f} s CPU (single thread), "
        f"{t['seconds_total']:.0f} s wall on the shared machine, rendering included "
        f"(rendering the filter-training images alone: {t['seconds_render']:.0f} s wall).", "",
        "## Control set (full calibrated pipeline, counted like `forksight eval camera`)", "",
        "Fully visible faces inside 1.5–4 m / ±15° count; a face is accepted when an accepted",
        "identification overlaps it by IoU ≥ 0.3 with the corrected peak ≤ 10 px from the true",
        "face centre (`evaluate.score_image`, the evaluation's own code). Split A (even-index",
        "images) fits the offset regressor and eq. 5.10, split B (odd) the σ scale.", "",
        "| quantity | value |", "|---|---|",
        f"| control pallet images / counted faces | {c['images']} / {c['pallets']} |",
        f"| clutter images | {c['clutter_images']} |",
        f"| accepted ≤ 10 px, all | {c['accepted']}/{c['pallets']} = "
        f"{100 * c['accepted_ratio']:.1f} % |",
        f"| accepted ≤ 10 px, split B (not used for the positional fits) | "
        f"{c['split_B']['accepted']}/{c['split_B']['pallets']} = "
        f"{100 * c['split_B']['accepted_ratio']:.1f} % |",
        "| by condition (accepted/faces) | " + ", ".join(
            f"{k} {v['accepted']}/{v['pallets']}" for k, v in sorted(c["by_condition"].items()))
        + " |",
        f"| false accepts in pallet / clutter images | {c['false_accepted_pallet_images']} / "
        f"{c['false_accepted_clutter_images']} |",
        "| median peak error of the matched faces (px) | "
        + (f"{c['peak_error_px_median']:.1f} |" if c["peak_error_px_median"] is not None
           else "— |"),
        "| NEES mean, split A (not used for the σ scale) | " + (
            f"{c['split_A']['nees_mean']:.2f} (χ² 95 % band "
            f"{c['split_A']['nees_band_95'][0]:.2f}–{c['split_A']['nees_band_95'][1]:.2f}) |"
            if c["split_A"]["nees_mean"] is not None else "— (no matched face) |"), "",
        "## Fitted on the control set", "",
        f"- detection threshold {meta['threshold']:.3f} = min(best accepted clutter score at "
        f"the probe threshold + {cfgd.get('thr_margin', 0.02)}, "
        f"{100 * cfgd.get('thr_quantile', 0.02):.0f} % pallet score quantile "
        f"{c['score_q02']:.3f}); best accepted clutter score "
        f"{c['clutter_max_accepted_score_probe']:.3f}",
        f"- eq. 5.10 correction: k_w = {meta['correction']['k_w']:.4f}, "
        f"k_h = {meta['correction']['k_h']:.4f} (thesis: 0.05, 0.12 for its rig/model)",
        f"- covariance: σ = a·σ(eq. 3.3) ⊕ {meta['cov_floor_px']} px, a = "
        f"{meta['cov_scale'][0]:.3f} (u), {meta['cov_scale'][1]:.3f} (v)",
    ]
    reg = meta.get("offset_regressor")
    if reg:
        lines.insert(len(lines) - 2, (
            f"- appearance offset regressor (services/camera/offset.py, applied before eq. 5.10): "
            f"ridge α = {reg['alpha']:g} on {reg.get('windows', '?')} matched detection windows "
            f"({reg.get('from_training_images', '?')} from the filter-training pallet images, "
            "the rest from the control pallet images), each also mirrored"))
    lines.append("")
    return "\n".join(lines)


def calibrate_burst(idf: Any, cfg: TrainConfig, burst: int, n_images: int,
                    log: Callable[[str], None] = lambda s: None,
                    cache_dir: str | None = None) -> dict[str, Any]:
    """σ scale of a dark burst (burst.py: the mean of ``burst`` still frames), fitted like
    ``calibrate``'s per-class σ scale — per axis a² = mean((e² − floor²)/σ²) of the
    corrected peak error — on the calibration pallet scenes (``calibrate``'s seeds, never
    control or evaluation ones) drawn all low-light, of which the camera service averages
    the windows drawn without motion blur. ``idf``: the deployed identifier; only its dark
    bursts' σ scale is fitted (threshold, corrections and the single-frame σ stay).
    Returns the model metadata to add."""
    import pickle
    from pathlib import Path

    from services.camera.burst import identify_window
    from services.camera.evaluate import EvalConfig, render_window, score_image

    ecfg = EvalConfig()
    root = Path(cache_dir) / f"control_burst{burst}_low_light" if cache_dir else None
    floor = float(idf.cov_floor)
    e2, s2, seeds = [], [], []
    images = 0
    for i in range(n_images):
        seed = CONTROL_SEED_BASE + cfg.seed * 10_000 + i
        f = root / f"{seed}.pkl" if root is not None else None
        if f is not None and f.is_file():
            window, truths, cond = pickle.loads(f.read_bytes())
        else:
            window, truths, cond = render_window(seed, False, ecfg.distance, ecfg.yaw_deg,
                                                 (1.0, 0.0), burst)
            window = [to_gray(w).astype(np.uint8) for w in window]
            if f is not None:
                f.parent.mkdir(parents=True, exist_ok=True)
                f.write_bytes(pickle.dumps((window, truths, cond)))
        out, _, n = identify_window(idf, window)
        if n < 2:
            continue
        images += 1
        seeds.append(seed)
        std = {d.id: dbg["std"] for d, dbg in out}
        faces, _ = score_image([d for d, _ in out], truths, ecfg)
        for fr in faces:
            if fr.match is not None:
                e2.append(np.square(fr.error))
                s2.append(np.square(np.maximum(std[fr.match.id], 1e-6)))
        if (i + 1) % 50 == 0:
            log(f"burst calibration: {i + 1}/{n_images} scenes, {images} averaged, "
                f"{len(e2)} matched faces")
    if len(e2) < 10:
        raise ValueError(f"burst calibration: only {len(e2)} matched faces in {images} "
                         "averaged windows; need ≥ 10")
    a = np.sqrt(np.maximum(np.mean((np.array(e2) - floor**2) / np.array(s2), axis=0), 1e-6))
    log(f"burst σ scale {a[0]:.3f} / {a[1]:.3f} from {len(e2)} faces in {images} windows "
        f"(single dark frames: {idf.cov_scale_for(True)})")
    return {"cov_scale_low_light_burst": [float(a[0]), float(a[1])],
            "burst_calibration": {"frames": burst, "scenes": n_images,
                                  "averaged_windows": images, "faces": len(e2),
                                  "seeds": [seeds[0], seeds[-1]] if seeds else None,
                                  "shares": [1.0, 0.0]}}
