"""Synthetic fused identifications: exercise the safety check without the sensors
(tests, latency benchmark, documentation examples)."""

from __future__ import annotations

import numpy as np

from forksight.messages import CameraIdentification, FusedIdentification, LaserIdentification


def make_fused(
    x: float,
    y: float = 0.0,
    theta: float = 0.0,
    sigma: tuple[float, float, float] = (0.004, 0.004, float(np.deg2rad(0.2))),
    confirmed: bool = True,
    visible: bool = True,
) -> FusedIdentification:
    """A pallet at laser-frame pose (x, y, θ) with diagonal covariance σ², optionally
    confirmed by a camera identification."""
    lid = LaserIdentification(
        x=x, y=y, theta=theta, covariance=np.diag(np.square(sigma)).tolist(), scan_ids=["s1", "s2"]
    )
    cam = (
        CameraIdentification(
            bbox=(400, 300, 600, 400),
            peak=(500, 350),
            covariance=[[9.0, 0.0], [0.0, 9.0]],
            score=1.0,
            accepted=True,
            image_id="img1",
        )
        if confirmed
        else None
    )
    return FusedIdentification(
        laser=lid,
        camera=cam,
        distance=float(np.hypot(x, y)),
        visible=visible,
        confirmed=confirmed,
        reason=None if confirmed else "no camera identification",
    )
