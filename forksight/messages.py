"""Wire messages shared by every service (pydantic v2).

Every message carries a unique ``id``, the ``agv`` it belongs to, a ``frame_id`` and an
acquisition ``timestamp`` (Foxglove ``{sec, nsec}`` on the wire; ``.t_ns`` inside).
Covariances travel as row-major nested lists in SI units, ordered [x, y, θ] or [u, v].
"""

from __future__ import annotations

import time
import uuid
from enum import StrEnum
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

SCHEMA_VERSION = 1


def new_id() -> str:
    return uuid.uuid4().hex


class Timestamp(BaseModel):
    """Foxglove time: whole seconds and nanoseconds."""

    model_config = ConfigDict(frozen=True)
    sec: int = Field(ge=0)
    nsec: int = Field(ge=0, lt=1_000_000_000)

    @staticmethod
    def from_ns(ns: int) -> Timestamp:
        return Timestamp(sec=int(ns) // 1_000_000_000, nsec=int(ns) % 1_000_000_000)

    @staticmethod
    def now() -> Timestamp:
        return Timestamp.from_ns(time.time_ns())

    @property
    def ns(self) -> int:
        return self.sec * 1_000_000_000 + self.nsec


def _square(n: int):
    def check(v: list[list[float]]) -> list[list[float]]:
        a = np.asarray(v, dtype=float)
        if a.shape != (n, n):
            raise ValueError(f"covariance must be {n}x{n}, got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("covariance has non-finite entries")
        if not np.allclose(a, a.T, rtol=1e-6, atol=1e-12):
            raise ValueError("covariance must be symmetric")
        return a.tolist()

    return check


class Envelope(BaseModel):
    """Fields every message has."""

    model_config = ConfigDict(extra="forbid")
    id: str = Field(default_factory=new_id)
    agv: str = "agv0"
    frame_id: str = ""
    timestamp: Timestamp = Field(default_factory=Timestamp.now)
    publish_time: Timestamp | None = None

    @property
    def t_ns(self) -> int:
        return self.timestamp.ns


MOVING_EPS = 0.01  # m/s and rad/s: below both the vehicle stands still


def is_moving(v: float, omega: float) -> bool:
    """The services' motion test on the odometry twist: a standing vehicle's laser scans
    and camera frames may be combined (stationary windows), a moving one's may not."""
    return abs(v) > MOVING_EPS or abs(omega) > MOVING_EPS


class Odometry(Envelope):
    """Vehicle pose in ``frame_id`` (world/odom) with covariance and body velocities."""

    frame_id: str = "world"
    pose: tuple[float, float, float]
    covariance: list[list[float]]
    v: float = 0.0
    omega: float = 0.0
    _c = field_validator("covariance")(_square(3))

    @property
    def moving(self) -> bool:
        return is_moving(self.v, self.omega)


class CameraImage(Envelope):
    """Image metadata; the bytes travel separately (Zenoh payload with an encoding)."""

    frame_id: str = "camera"
    width: int = Field(gt=0)
    height: int = Field(gt=0)
    format: Literal["png", "jpeg", "raw_bgr8"] = "png"


class LaserQuality(BaseModel):
    """Why an identification is trusted: thesis Algorithm 4 statistics."""

    model_config = ConfigDict(extra="allow")
    n_points: int = 0
    coupled_ratio: float = 0.0
    residual_rms: float = 0.0
    iterations: int = 0


class LaserIdentification(Envelope):
    """Pallet pose in the laser frame: centre of the fork face at the scan plane, θ along
    the fork-entry axis (face → into the pallet)."""

    frame_id: str = "laser"
    x: float
    y: float
    theta: float
    covariance: list[list[float]]
    profile: str = "epal"
    quality: LaserQuality = Field(default_factory=LaserQuality)
    scan_ids: list[str] = Field(default_factory=list)
    _c = field_validator("covariance")(_square(3))

    @property
    def pose(self) -> np.ndarray:
        return np.array([self.x, self.y, self.theta])

    @property
    def cov(self) -> np.ndarray:
        return np.asarray(self.covariance)


class CameraIdentification(Envelope):
    """Pallet face in the image: HOG box, score-map peak pixel and its 2×2 covariance."""

    frame_id: str = "camera"
    bbox: tuple[float, float, float, float]
    peak: tuple[float, float]
    covariance: list[list[float]]
    score: float
    accepted: bool
    reason: str | None = None
    image_id: str | None = None
    _c = field_validator("covariance")(_square(2))


class FusedIdentification(Envelope):
    """A laser pallet checked against the camera (thesis §5.3)."""

    frame_id: str = "laser"
    laser: LaserIdentification
    camera: CameraIdentification | None = None
    projected: tuple[float, float] | None = None
    projected_covariance: list[list[float]] | None = None
    mahalanobis: float | None = None
    distance: float
    visible: bool
    confirmed: bool
    reason: str | None = None


class Decision(StrEnum):
    PICK = "PICK"
    APPROACH = "APPROACH"
    REJECT = "REJECT"
    NO_PALLET = "NO_PALLET"


class PickRequest(Envelope):
    frame_id: str = "vehicle"
    request_id: str = Field(default_factory=new_id)
    target: tuple[float, float] | None = None  # optional hint in the vehicle frame
    timeout_s: float = 1.0


class Flags(BaseModel):
    pallet: bool = False
    forkable: bool = False
    visible: bool = False
    confirmed: bool = False


class InputRef(BaseModel):
    """Pointer to an input of a decision: enough to find it in a recording."""

    kind: str
    id: str
    timestamp: Timestamp


class PickDecision(Envelope):
    frame_id: str = "vehicle"
    request_id: str
    decision: Decision
    p_safe: float | None = None
    flags: Flags = Field(default_factory=Flags)
    reasons: list[str] = Field(default_factory=list)
    reference_pose: tuple[float, float, float] | None = None
    reference_covariance: list[list[float]] | None = None
    standoff_pose: tuple[float, float, float] | None = None
    path: list[tuple[float, float, float]] = Field(default_factory=list)
    inputs: list[InputRef] = Field(default_factory=list)
    config_version: str = ""
    latency_ms: float | None = None


class OutcomeResult(StrEnum):
    PICKED = "picked"
    NO_PALLET_FOUND = "no_pallet_found"
    IMPACT = "impact"
    ABORTED = "aborted"


class PickOutcome(Envelope):
    """How a pick ended; VDA 5050 words where they fit (actionStatus FINISHED/FAILED)."""

    frame_id: str = "vehicle"
    decision_id: str
    result: OutcomeResult
    action_status: Annotated[str, Field(pattern="^(FINISHED|FAILED)$")] = "FINISHED"
    detail: str | None = None
