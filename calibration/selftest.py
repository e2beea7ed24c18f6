"""Self-test and consistency study: simulate datasets of every kind, calibrate, compare with
the ground truth. NEES uses each calibration's full covariance; the camera's 8 intrinsics
use the covariance recovered from the calibration Jacobian (the σ OpenCV reports are its
diagonal)."""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from calibration.camera import calibrate_camera, intrinsics_vector
from calibration.datasets import (
    read_camera_dataset,
    read_laser_camera_dataset,
    read_vehicle_laser_dataset,
    write_camera_dataset,
    write_laser_camera_dataset,
    write_vehicle_laser_dataset,
)
from calibration.laser_camera import calibrate_laser_camera
from calibration.vehicle_laser import calibrate_vehicle_laser
from forksight.errors import InputError
from forksight.formats import intrinsics_from_dict
from forksight.geometry import Pose3, wrap_angle
from forksight.sim.calib_datasets import camera_dataset, laser_camera_dataset, vehicle_laser_dataset
from forksight.uncertainty import nees_band

DOF = {"camera": 8, "laser_camera": 6, "vehicle_laser": 3}


@dataclass
class Trial:
    kind: str
    seed: int
    error: np.ndarray
    cov: np.ndarray
    seconds: float

    @property
    def nees(self) -> float:
        return float(self.error @ np.linalg.solve(self.cov, self.error))

    @property
    def z(self) -> np.ndarray:
        return self.error / np.sqrt(np.diag(self.cov))


def run_seed(
    seed: int, via_files: bool = True, n_images: int = 16, n_pairs: int = 16
) -> tuple[list[Trial], dict[str, Any]]:
    """One dataset of each kind. With ``via_files`` every dataset goes through its directory
    format on disk, as a user's would."""
    trials: list[Trial] = []
    extra: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="fs-calib-") as tmp:
        root = Path(tmp)
        cam = camera_dataset(seed, n_images)
        lc = laser_camera_dataset(seed + 100_000, n_pairs)
        vl = vehicle_laser_dataset(seed + 200_000)
        if via_files:
            cam = read_camera_dataset(write_camera_dataset(cam, root / "camera"))
            lc = read_laser_camera_dataset(write_laser_camera_dataset(lc, root / "laser_camera"))
            vl = read_vehicle_laser_dataset(write_vehicle_laser_dataset(vl, root / "vehicle_laser"))
        t = time.perf_counter()
        cc = calibrate_camera(cam)
        dt = time.perf_counter() - t
        true_i = intrinsics_vector(intrinsics_from_dict(cam.truth["intrinsics"]))
        trials.append(Trial("camera", seed, (cc.params - true_i)[:8], cc.cov, dt))
        extra["camera_rms_px"] = cc.rms
        # laser–camera with the intrinsics (and their covariance) just calibrated
        t = time.perf_counter()
        icov = np.zeros((9, 9))
        icov[:8, :8] = cc.cov
        lcc = calibrate_laser_camera(lc, cc.intrinsics, icov)
        dt = time.perf_counter() - t
        e = lcc.laser_T_camera - np.asarray(lc.truth["laser_T_camera"], dtype=float)
        e[3:] = wrap_angle(e[3:])
        trials.append(Trial("laser_camera", seed, e, lcc.cov, dt))
        Rt = Pose3.from_xyzrpy(lc.truth["laser_T_camera"]).R
        Re = Pose3.from_xyzrpy(lcc.laser_T_camera).R
        ang = np.degrees(np.arccos(np.clip((np.trace(Rt.T @ Re) - 1) / 2, -1, 1)))
        extra["laser_camera_error_mm"] = float(np.linalg.norm(e[:3]) * 1000)
        extra["laser_camera_error_deg"] = float(ang)
        t = time.perf_counter()
        vlc = calibrate_vehicle_laser(vl)
        dt = time.perf_counter() - t
        e = vlc.vehicle_T_laser - np.asarray(vl.truth["vehicle_T_laser"], dtype=float)
        e[2] = wrap_angle(e[2])
        trials.append(Trial("vehicle_laser", seed, e, vlc.cov, dt))
        extra["vehicle_laser_error_cm"] = float(np.hypot(e[0], e[1]) * 100)
        extra["vehicle_laser_error_deg"] = float(abs(np.degrees(e[2])))
    return trials, extra


def summarise(
    trials: list[Trial], extras: list[dict[str, Any]], seeds: list[int]
) -> dict[str, Any]:
    z = np.concatenate([t.z for t in trials])
    total = sum(t.nees for t in trials)
    dof = sum(DOF[t.kind] for t in trials)
    lo = float(stats.chi2.ppf(0.025, dof) / dof)
    hi = float(stats.chi2.ppf(0.975, dof) / dof)
    by_kind: dict[str, Any] = {}
    for kind, d in DOF.items():
        ts = [t for t in trials if t.kind == kind]
        if not ts:
            continue
        vals = np.array([t.nees for t in ts])
        band = nees_band(len(ts), d)
        zz = np.concatenate([t.z for t in ts])
        by_kind[kind] = {
            "datasets": len(ts),
            "dof": d,
            "nees_mean": float(vals.mean()),
            "nees_band": [band[0], band[1]],
            "consistent": bool(band[0] <= vals.mean() <= band[1]),
            "within_3sigma_ratio": float(np.mean(np.abs(zz) <= 3)),
            "seconds_max": float(max(t.seconds for t in ts)),
            "rmse_per_param": np.sqrt(np.mean([t.error**2 for t in ts], axis=0)).tolist(),
            "mean_sigma_per_param": np.mean([np.sqrt(np.diag(t.cov)) for t in ts], axis=0).tolist(),
        }

    def mean_of(key: str) -> float:
        return float(np.mean([e[key] for e in extras]))

    def max_of(key: str) -> float:
        return float(np.max([e[key] for e in extras]))

    return {
        "seeds": seeds,
        "datasets": len(trials),
        "within_3sigma_ratio": float(np.mean(np.abs(z) <= 3)),
        "nees_mean": total / dof,  # normalised: NEES per degree of freedom, 1 when honest
        "nees_band": [lo, hi],
        "nees_by_kind": by_kind,
        "vehicle_laser_error_cm": mean_of("vehicle_laser_error_cm"),
        "vehicle_laser_error_deg": mean_of("vehicle_laser_error_deg"),
        "vehicle_laser_error_cm_max": max_of("vehicle_laser_error_cm"),
        "vehicle_laser_error_deg_max": max_of("vehicle_laser_error_deg"),
        "laser_camera_error_mm": mean_of("laser_camera_error_mm"),
        "laser_camera_error_deg": mean_of("laser_camera_error_deg"),
        "camera_rms_px": mean_of("camera_rms_px"),
        "calibration_seconds_max": float(max(t.seconds for t in trials)),
    }


def selftest(seed: int = 0, n: int = 1, via_files: bool = True, progress=None) -> dict[str, Any]:
    trials: list[Trial] = []
    extras: list[dict[str, Any]] = []
    seeds = list(range(seed, seed + n))
    failures: dict[int, str] = {}
    for s in seeds:
        try:
            t, e = run_seed(s, via_files=via_files)
        except InputError as exc:  # a calibration that gives up is reported, not hidden
            failures[s] = str(exc)
            continue
        trials += t
        extras.append(e)
        if progress:
            progress(s, t, e)
    if not trials:
        raise InputError(f"selftest: every seed failed: {failures}")
    res = summarise(trials, extras, [s for s in seeds if s not in failures])
    res["failures"] = {str(k): v for k, v in failures.items()}
    return res


def markdown_table(res: dict[str, Any]) -> str:
    names = {
        "camera": "camera intrinsics [fx fy cx cy k1 k2 p1 p2]",
        "laser_camera": "laser→camera [x y z roll pitch yaw]",
        "vehicle_laser": "vehicle→laser [x y θ]",
    }
    lines = [
        f"Seeds {res['seeds'][0]}–{res['seeds'][-1]} ({len(res['seeds'])} datasets of each kind), "
        "`forksight calibrate selftest`.",
        "",
        "| calibration | datasets | dof | mean NEES | χ² 95 % band | consistent | within 3σ "
        "| max time [s] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for k, v in res["nees_by_kind"].items():
        lines.append(
            f"| {names[k]} | {v['datasets']} | {v['dof']} | {v['nees_mean']:.2f} | "
            f"[{v['nees_band'][0]:.2f}, {v['nees_band'][1]:.2f}] | "
            f"{'yes' if v['consistent'] else 'NO'} | "
            f"{100 * v['within_3sigma_ratio']:.1f} % | {v['seconds_max']:.1f} |"
        )
    fails = res.get("failures", {})
    lines += [
        "",
        f"Failed calibrations: {len(fails)}" + (f" {fails}" if fails else ""),
        "",
        f"All parameters: {100 * res['within_3sigma_ratio']:.1f} % within 3σ; NEES per dof "
        f"{res['nees_mean']:.3f} (band [{res['nees_band'][0]:.3f}, {res['nees_band'][1]:.3f}]).",
        "",
        "| error (mean over datasets) | value |",
        "|---|---|",
        f"| vehicle→laser position [cm] | {res['vehicle_laser_error_cm']:.3f} "
        f"(max {res['vehicle_laser_error_cm_max']:.3f}) |",
        f"| vehicle→laser angle [deg] | {res['vehicle_laser_error_deg']:.4f} "
        f"(max {res['vehicle_laser_error_deg_max']:.4f}) |",
        f"| laser→camera position [mm] | {res['laser_camera_error_mm']:.2f} |",
        f"| laser→camera rotation [deg] | {res['laser_camera_error_deg']:.3f} |",
        f"| camera reprojection RMS [px] | {res['camera_rms_px']:.3f} |",
        "",
        "RMSE vs mean reported σ per parameter (units: px / m / rad):",
        "",
    ]
    for k, v in res["nees_by_kind"].items():
        rm = ", ".join(f"{a:.3g}" for a in v["rmse_per_param"])
        sg = ", ".join(f"{a:.3g}" for a in v["mean_sigma_per_param"])
        lines.append(f"- {k}: RMSE [{rm}]; σ [{sg}]")
    return "\n".join(lines) + "\n"
