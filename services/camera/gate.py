"""Frame gate: which root filter a frame is scored with.

A pallet in front of an open dock door (thesis Fig. 3.37) is a different picture from a
pallet under the hall lights: auto-exposure meters on the daylight, the face is dark and
low-contrast, and veiling glare washes its edges out. One linear filter cannot serve both
(camera_training.md, sixth round: a backlit mixture component finds +11 of 67 backlit control
faces, but scoring both components at every cell costs 1.3× and raises the clutter tail
that sets the threshold). The frame itself says which case it is: a backlit frame holds a
saturated region — the door the exposure was metered on — and the hall lights never
saturate a pallet scene. So the frame is routed to ONE filter, at one filter's cost, and
each filter keeps its own fitted threshold and calibration (identifier.py).

A dark frame is the other case (thesis §3.2.4, low light): HOG is gain-invariant, so it fails
on sensor noise, and the detector already recognises it by its mean grey level (the
low-light denoising rule). It can get its own filter the same way.

The gate reads only the image (never the rendered condition), on the whole frame (also when
the detector runs on a ROI: the door is above the floor band).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BacklightGate:
    """Backlit = at least ``min_fraction`` of the frame at grey level ≥ ``level``.

    Defaults from the filter-training images (seeds 100000–105449, never the control or
    evaluation images): every one of 253 backlit frames has ≥ 0.12 % saturated pixels, 553
    of 554 normal-light frames and all 193 low-light frames have < 0.014 % (one frame at
    brightness 1.28 has 0.95 %, a glossy surface; it gets the backlight filter)."""

    level: float = 250.0
    min_fraction: float = 1e-3

    def saturated_fraction(self, gray: np.ndarray) -> float:
        return float(np.count_nonzero(gray >= self.level)) / max(gray.size, 1)

    def __call__(self, gray: np.ndarray) -> bool:
        return self.saturated_fraction(gray) >= self.min_fraction


FRAME_CLASSES = ("normal", "low_light", "backlight")


@dataclass(frozen=True)
class FrameGate:
    """The class of a frame: backlit (saturated region) first, then low light (mean grey
    below ``low_light_mean``, the denoising rule), else normal."""

    backlight: BacklightGate = BacklightGate()
    low_light_mean: float | None = 36.0

    def __call__(self, gray: np.ndarray) -> str:
        if self.backlight(gray):
            return "backlight"
        if self.low_light_mean is not None and float(gray.mean()) < self.low_light_mean:
            return "low_light"
        return "normal"
