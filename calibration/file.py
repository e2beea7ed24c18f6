"""The per-AGV calibration file every service loads the same way.

YAML under ``deploy/calibration/<agv>.yaml``: camera intrinsics (+σ), laser→camera transform
with its 6×6 covariance, vehicle→laser transform with its 3×3 covariance, the camera's
pre-fusion correction (thesis eq. 5.10), sensor model and profiles, plus provenance. A missing
or malformed field is an ``InputError`` naming the field.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from forksight.errors import InputError
from forksight.formats import CameraIntrinsics, intrinsics_from_dict, read_yaml
from forksight.geometry import Pose2, Pose3

SCHEMA_VERSION = 1


@dataclass
class Calibration:
    """Everything a vehicle's services need to turn sensor data into vehicle-frame poses."""

    agv: str
    intrinsics: CameraIntrinsics
    laser_T_camera: np.ndarray  # [x, y, z, roll, pitch, yaw] of the camera optical frame
    laser_T_camera_cov: np.ndarray  # 6×6, same order
    vehicle_T_laser: np.ndarray  # [x, y, theta]
    vehicle_T_laser_cov: np.ndarray  # 3×3
    laser_height: float = 0.06  # scan plane above the floor
    camera_correction: tuple[float, float] = (0.05, 0.12)  # eq. 5.10 fractions of box (w, h)
    laser_model: str = "sick_s3000"
    pallet_profile: str = "epal"
    fork_profile: str = "default"
    created: str = ""
    source: dict[str, Any] = field(default_factory=dict)
    schema_version: int = SCHEMA_VERSION

    @property
    def laser_T_camera_pose(self) -> Pose3:
        return Pose3.from_xyzrpy(self.laser_T_camera)

    @property
    def vehicle_T_laser_pose(self) -> Pose2:
        return Pose2.from_array(self.vehicle_T_laser)

    def to_dict(self) -> dict[str, Any]:
        return {
            "schema_version": self.schema_version,
            "agv": self.agv,
            "created": self.created,
            "source": self.source,
            "camera": self.intrinsics.to_dict(),
            "camera_correction": {
                "du_frac": float(self.camera_correction[0]),
                "dv_frac": float(self.camera_correction[1]),
            },
            "laser_camera": {
                "xyzrpy": [float(v) for v in self.laser_T_camera],
                "covariance": np.asarray(self.laser_T_camera_cov, dtype=float).tolist(),
            },
            "vehicle_laser": {
                "pose": [float(v) for v in self.vehicle_T_laser],
                "z": float(self.laser_height),
                "covariance": np.asarray(self.vehicle_T_laser_cov, dtype=float).tolist(),
            },
            "laser_model": self.laser_model,
            "pallet_profile": self.pallet_profile,
            "fork_profile": self.fork_profile,
        }

    @property
    def version(self) -> str:
        """Content hash: decisions record it so they can be reproduced with the same file."""
        blob = json.dumps(self.to_dict(), sort_keys=True).encode()
        return f"v{self.schema_version}-{hashlib.sha256(blob).hexdigest()[:12]}"


def _get(d: dict, key: str, where: str) -> Any:
    if not isinstance(d, dict) or key not in d:
        raise InputError(f"{where}: missing field '{key}'")
    return d[key]


def _array(v: Any, shape: tuple[int, ...], name: str, where: str) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{where}: field '{name}' must be numeric") from exc
    if a.shape != shape:
        raise InputError(f"{where}: field '{name}' must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{where}: field '{name}' has non-finite values")
    return a


def _cov(v: Any, n: int, name: str, where: str) -> np.ndarray:
    a = _array(v, (n, n), name, where)
    if not np.allclose(a, a.T, atol=1e-12) or np.linalg.eigvalsh(a).min() < -1e-15:
        raise InputError(
            f"{where}: field '{name}' must be a symmetric positive semi-definite matrix"
        )
    return a


def calibration_from_dict(d: Any, where: str = "calibration") -> Calibration:
    if not isinstance(d, dict):
        raise InputError(f"{where}: calibration must be a YAML mapping")
    ver = _get(d, "schema_version", where)
    if ver != SCHEMA_VERSION:
        raise InputError(
            f"{where}: schema_version {ver!r} is not supported (expected {SCHEMA_VERSION})"
        )
    lc = _get(d, "laser_camera", where)
    vl = _get(d, "vehicle_laser", where)
    corr = d.get("camera_correction", {"du_frac": 0.05, "dv_frac": 0.12})
    return Calibration(
        agv=str(_get(d, "agv", where)),
        intrinsics=intrinsics_from_dict(_get(d, "camera", where), f"{where}: camera"),
        laser_T_camera=_array(
            _get(lc, "xyzrpy", f"{where}: laser_camera"), (6,), "laser_camera.xyzrpy", where
        ),
        laser_T_camera_cov=_cov(
            _get(lc, "covariance", f"{where}: laser_camera"), 6, "laser_camera.covariance", where
        ),
        vehicle_T_laser=_array(
            _get(vl, "pose", f"{where}: vehicle_laser"), (3,), "vehicle_laser.pose", where
        ),
        vehicle_T_laser_cov=_cov(
            _get(vl, "covariance", f"{where}: vehicle_laser"), 3, "vehicle_laser.covariance", where
        ),
        laser_height=float(vl.get("z", 0.06)),
        camera_correction=(
            float(_get(corr, "du_frac", f"{where}: camera_correction")),
            float(_get(corr, "dv_frac", f"{where}: camera_correction")),
        ),
        laser_model=str(d.get("laser_model", "sick_s3000")),
        pallet_profile=str(d.get("pallet_profile", "epal")),
        fork_profile=str(d.get("fork_profile", "default")),
        created=str(d.get("created", "")),
        source=dict(d.get("source", {}) or {}),
    )


def load_calibration(path: str | Path) -> Calibration:
    return calibration_from_dict(read_yaml(path, "calibration"), str(path))


def save_calibration(cal: Calibration, path: str | Path) -> None:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(yaml.safe_dump(cal.to_dict(), sort_keys=False))


def default_calibration(agv: str = "agv0") -> Calibration:
    """The simulated rig's nominal mounting with realistic calibration uncertainty.

    σ values are of the order the thesis reports after calibration (Table 4.6: ~0.7 cm and
    ~0.6° for vehicle→laser; §4.2 laser→camera to a few mm / tenths of a degree).
    """
    from forksight.sim.rig import Rig

    rig = Rig()
    lc = rig.laser_T_camera.as_xyzrpy()
    vl = rig.vehicle_T_laser
    sig_lc = np.array([0.004, 0.004, 0.004, np.deg2rad(0.2), np.deg2rad(0.2), np.deg2rad(0.2)])
    sig_vl = np.array([0.003, 0.003, np.deg2rad(0.1)])
    return Calibration(
        agv=agv,
        intrinsics=rig.intrinsics,
        laser_T_camera=lc,
        laser_T_camera_cov=np.diag(sig_lc**2),
        vehicle_T_laser=np.array([vl.t[0], vl.t[1], float(vl.to_pose2().theta)]),
        vehicle_T_laser_cov=np.diag(sig_vl**2),
        laser_height=float(vl.t[2]),
        created=dt.datetime(2026, 1, 1, tzinfo=dt.UTC).isoformat(),
        source={"dataset": "simulated rig nominal", "method": "default"},
    )
