"""Stationary low-light bursts: a standing camera averages its last frames of a dark scene.

Why: a dark frame's pallets are lost in sensor noise, not in contrast (HOG is gain-invariant;
camera.md, "Why low light is left": the missed faces score inside the dark clutter's tail).
While the vehicle stands still the picture does not change, so K frames of it average the
read and shot noise down by √K — the camera's version of the laser service's stationary
scan window (thesis §3.3). Only frames of the low-light class are averaged (gate.py's rule,
mean grey < low_light_mean), so normal and backlit frames reach their filters exactly as
they were calibrated; a moving vehicle (odometry) clears the window, so a blurred or shifted
picture is never averaged.
"""

from __future__ import annotations

import collections
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from forksight.errors import InputError
from services.camera.hog import to_gray


def is_dark(idf: Any, gray: np.ndarray) -> bool:
    """The frame is in the low-light class of ``idf`` (its denoising rule, and not backlit
    when the identifier gates frames)."""
    if not idf.low_light(gray):
        return False
    return idf.gate is None or idf.gate(gray) == "low_light"


def average_frames(frames: Sequence[np.ndarray]) -> np.ndarray:
    """Mean grey image (float32) of frames of one size (uint8 BGR or grey)."""
    if not frames:
        raise InputError("burst: no frames")
    shape = frames[0].shape[:2]
    if any(f.shape[:2] != shape for f in frames):
        raise InputError("burst: frames of different sizes")
    acc = np.zeros(shape, np.float32)
    for f in frames:
        acc += to_gray(f)
    return acc / np.float32(len(frames))


def burst_input(idf: Any, window: Sequence[np.ndarray]) -> tuple[np.ndarray, int]:
    """The image ``idf`` identifies from a stationary window (oldest → newest) and how many
    frames it averages: the mean of its last ``burst_frames`` frames when every one of them
    is dark (a light switched on mid-window is not averaged in), else the newest frame."""
    if not window:
        raise InputError("burst: empty window")
    newest = window[-1]
    n = int(getattr(idf.config, "burst_frames", 1))
    frames = [f for f in window[-n:] if f.shape == newest.shape] if n > 1 else [newest]
    if len(frames) < 2:
        return newest, 1
    grays = []
    for f in reversed(frames):  # newest first: a bright scene stops at one grey conversion
        g = to_gray(f)
        if not is_dark(idf, g):
            return newest, 1
        grays.append(g)
    return average_frames(grays[::-1]), len(grays)


@dataclass
class FrameWindow:
    """The camera service's last ``size`` frames taken while the vehicle stood still and
    within ``window_s`` of the newest (a moving vehicle clears it)."""

    size: int = 3
    window_s: float = 1.6
    _frames: collections.deque = field(default_factory=collections.deque, repr=False)

    def push(self, t_ns: int, image: np.ndarray, moving: bool) -> list[np.ndarray]:
        if moving or self.size <= 1:
            self._frames.clear()
        self._frames.append((int(t_ns), image))
        while len(self._frames) > max(1, self.size):
            self._frames.popleft()
        while self._frames and (t_ns - self._frames[0][0]) > self.window_s * 1e9:
            self._frames.popleft()
        return [img for _, img in self._frames]


def identify_window(idf: Any, window: Sequence[np.ndarray], image_id: str | None = None,
                    debug: bool = False, **envelope: Any) -> tuple[list, np.ndarray, int]:
    """``idf.identify_debug`` on the window's input (``burst_input``), told how many frames
    it averages; returns (identifications with debug values, the image, frames)."""
    x, n = burst_input(idf, window)
    return idf.identify_debug(x, image_id, debug=debug, frames=n, **envelope), x, n
