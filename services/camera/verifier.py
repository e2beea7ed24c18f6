"""Second-stage candidate verifier: a linear SVM on each candidate's root-filter window plus
the shape of its eq. 3.3 score map.

Why: the root filter is trained on windows (sliding, before NMS) and its single threshold
has to do two jobs at once — find dim or backlit pallets and stay above the rare clutter
that looks like one (plank stacks, box pairs, a column's shadow). The verifier sees what the
detector actually hands on: NMS survivors inside the envelope, with the eq. 3.2–3.3 values
(peak displacement, map spread, how many levels identify the object) that separate a real
face's sharp, centred map from clutter's. Trained on the detector's own candidates on
training scenes, it lets the root threshold drop to a proposal level while a per-frame-class
verifier threshold, fitted on calibration clutter, keeps the false accepts out. The thesis's
rejection tests (§3.2.3.1, 20 % shift / 50 % ellipse) still run first, unchanged.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

# Frame classes with their own verifier threshold (their clutter tails differ: gate.py,
# burst.py): normal light, a single dark frame, a dark burst, a backlit frame.
FRAME_CLASSES = ("normal", "low_light", "low_light_burst", "backlight")
SHAPE_NAMES = ("score", "std_u/w", "std_v/h", "shift_u/w", "shift_v/h", "levels/max",
               "low_light", "burst", "backlight")


def frame_class(filter_name: str, low_light: bool, frames: int) -> str:
    """The verifier's frame class of one identification (its filter, light and burst)."""
    if filter_name == "backlight":
        return "backlight"
    if low_light:
        return "low_light_burst" if frames > 1 else "low_light"
    return "normal"


def shape_features(score: float, bbox: tuple[float, float, float, float],
                   peak: tuple[float, float], std: tuple[float, float], levels: int,
                   max_levels: int, cls: str) -> np.ndarray:
    """The candidate's score and eq. 3.3 map shape, in box units (scale-free): σ / box size,
    raw peak − box centre / box size, the share of levels that identify the object (eq. 3.2
    product), and the frame class as indicators. ``bbox`` and ``peak`` in the same frame."""
    u0, v0, u1, v1 = bbox
    w, h = max(u1 - u0, 1e-6), max(v1 - v0, 1e-6)
    return np.array([score, std[0] / w, std[1] / h, (peak[0] - 0.5 * (u0 + u1)) / w,
                     (peak[1] - 0.5 * (v0 + v1)) / h, levels / max(max_levels, 1),
                     float(cls in ("low_light", "low_light_burst")),
                     float(cls == "low_light_burst"), float(cls == "backlight")], np.float32)


def shape_bounds(score: float, max_shift: float, max_std: float, max_levels: int, cls: str
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper ends of every shape feature for a candidate that passes the thesis's
    tests: |shift| ≤ max_shift, 0 ≤ σ/box ≤ max_std (the ellipse limit), 1 ≤ levels ≤ max;
    score and frame class are known before eq. 3.3 runs."""
    unit = (0.0, 0.0, 1.0, 1.0)
    lo = shape_features(score, unit, (0.5 - max_shift, 0.5 - max_shift), (0.0, 0.0), 1,
                        max_levels, cls)
    hi = shape_features(score, unit, (0.5 + max_shift, 0.5 + max_shift), (max_std, max_std),
                        max_levels, max_levels, cls)
    return lo, hi


def features(window: np.ndarray, shape: np.ndarray) -> np.ndarray:
    """Verifier input: the (fh, fw, 31) root window, flattened, then the shape features."""
    return np.concatenate([np.asarray(window, np.float32).reshape(-1),
                           np.asarray(shape, np.float32)])


# Frame class → weight group. POOLED: one SVM for all (the class enters as indicator
# features) — chosen on the held-out training scenes, where it beat LIGHT_GROUPS (one SVM per
# light: dark frames look different, backlit ones have their own root filter) in bursts.
POOLED = dict.fromkeys(FRAME_CLASSES, "all")
LIGHT_GROUPS = {"normal": "normal", "low_light": "dark", "low_light_burst": "dark",
                "backlight": "backlight"}
GROUPINGS = {"pooled": POOLED, "light": LIGHT_GROUPS}


@dataclass
class Verifier:
    weights: dict[str, np.ndarray]  # group → (fh·fw·31 + len(SHAPE_NAMES),)
    bias: dict[str, float]  # group → bias
    window_shape: tuple[int, int]  # (fh, fw) of the root filter it was trained on
    proposal: float  # root-score proposal threshold (replaces the model's thresholds)
    thresholds: dict[str, float] = field(default_factory=dict)  # frame class → threshold
    meta: dict[str, Any] = field(default_factory=dict)
    class_groups: dict[str, str] = field(default_factory=lambda: dict(POOLED))
    # frame classes the verifier decides; the others keep the root filter's own threshold
    # (train_camera_verifier: where the verifier did not find more held-out faces)
    decides: tuple[str, ...] = FRAME_CLASSES

    def _wb(self, cls: str) -> tuple[np.ndarray, float]:
        g = self.class_groups.get(cls)
        if g not in self.weights:
            raise ValueError(f"verifier has no weights for frame class {cls!r} "
                             f"(groups {sorted(self.weights)})")
        return self.weights[g], self.bias[g]

    def score(self, window: np.ndarray, shape: np.ndarray, cls: str) -> float:
        if window.shape[:2] != self.window_shape:
            raise ValueError(f"verifier window {window.shape[:2]} is not {self.window_shape}")
        w, b = self._wb(cls)
        return float(features(window, shape) @ w + b)

    def upper_bound(self, window: np.ndarray, lo: np.ndarray, hi: np.ndarray, cls: str
                    ) -> float:
        """The highest score the candidate can reach over the shape box [lo, hi]
        (shape_bounds): when even that is below the threshold, eq. 3.1–3.3 need not run —
        the decision is the same (a linear score is maximal at a corner of the box)."""
        w, b = self._wb(cls)
        n = len(SHAPE_NAMES)
        ws = w[-n:]
        return float(np.asarray(window, np.float32).reshape(-1) @ w[:-n]
                     + np.maximum(ws * lo, ws * hi).sum() + b)

    def threshold_for(self, cls: str) -> float:
        if cls not in self.thresholds:
            raise ValueError(f"verifier has no threshold for frame class {cls!r} "
                             f"(has {sorted(self.thresholds)})")
        return float(self.thresholds[cls])

    def save(self, path: str | Path) -> None:
        groups = sorted(self.weights)
        meta = {**self.meta, "proposal": self.proposal, "thresholds": self.thresholds,
                "window_shape": list(self.window_shape), "shape_features": list(SHAPE_NAMES),
                "groups": groups, "bias": {g: float(self.bias[g]) for g in groups},
                "class_groups": self.class_groups, "decides": list(self.decides)}
        np.savez(path, weights=np.stack([self.weights[g] for g in groups]).astype(np.float32),
                 meta=np.array(json.dumps(meta)))

    @classmethod
    def load(cls, path: str | Path) -> Verifier:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            w = z["weights"].astype(np.float32)
        fh, fw = (int(v) for v in meta["window_shape"])
        groups = list(meta["groups"])
        if w.shape != (len(groups), fh * fw * 31 + len(SHAPE_NAMES)):
            raise ValueError(f"{path}: weights {w.shape} do not match {len(groups)} groups "
                             f"of window {fh}×{fw}")
        return cls(dict(zip(groups, w, strict=True)),
                   {g: float(meta["bias"][g]) for g in groups}, (fh, fw),
                   float(meta["proposal"]),
                   {k: float(v) for k, v in meta.get("thresholds", {}).items()},
                   {k: v for k, v in meta.items() if k not in (
                       "proposal", "thresholds", "window_shape", "groups", "bias",
                       "class_groups", "decides")},
                   dict(meta["class_groups"]), tuple(meta.get("decides", FRAME_CLASSES)))


def candidate_labels(ious: np.ndarray, on_pallet_image: np.ndarray, pos_iou: float = 0.5,
                     neg_iou: float = 0.2) -> np.ndarray:
    """1 = a pallet face's candidate (IoU ≥ pos_iou on a pallet scene), 0 = clutter (IoU <
    neg_iou with every face), −1 = ambiguous (left out of the fit)."""
    y = np.full(len(ious), -1, np.int64)
    y[(ious >= pos_iou) & on_pallet_image] = 1
    y[ious < neg_iou] = 0
    return y


def fit_thresholds(scores: dict[str, np.ndarray], margin: float) -> dict[str, float]:
    """Per frame class: the best verifier score among the calibration clutter's candidates
    that pass the thesis's shape tests, plus ``margin`` (the root threshold's rule, for the
    tail of a larger unseen set). A class without clutter candidates gets the best over all
    classes + margin (never an unmeasured, permissive value)."""
    best = {c: float(np.max(v)) for c, v in scores.items() if len(v)}
    if not best:
        raise ValueError("verifier calibration: no clutter candidates at all")
    top = max(best.values())
    return {c: (best[c] if c in best else top) + margin for c in FRAME_CLASSES}
