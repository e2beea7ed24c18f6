"""Ground-plane consistency: a pallet on the floor has the box size its floor row implies.

Why: the camera looks down at pallets standing on the floor (thesis §3.2.3: the ROI is the
floor band where they appear). For a pinhole camera at a known height and pitch over a flat
floor, the row of a detection box's bottom edge fixes the object's distance, and that
distance fixes how tall the box must be. Pallet-like clutter that the HOG filters accept —
the top layer of a plank stack, a shelf board, a box on a box — is the right texture at the
wrong size for its row: a plank stack's top deck at 3.9 m by its row with the box of a pallet
at 6 m by its size (seed 1330722, eleventh round). The test needs no appearance at all, so
it is independent of the root filter and the verifier, whose tails it is there to cut.

Geometry (level frame: forward D, down d below the optical centre; pitch θ down):
    row(D, d) = c_y + f_y · tan(atan2(d, D) − θ),   D(row, d) = d / tan(θ + atan((row − c_y)/f_y))
The box's centre row v_c is taken to lie at the face's mid-height z_c = H/2 (the centre, not
the bottom edge, because a yawed face's near corner reaches lower than its centre's distance
implies); with D = D(v_c, h_c − z_c) the statistic is ρ = log(h_box / h_floor),
h_floor = row(D, h_c − z_c + H/2) − row(D, h_c − z_c − H/2). The detector's box is its root
window, not the face, so ρ of pallets is not 0 but ρ₀, fitted on calibration faces.
A detection is rejected when ρ − ρ₀ leaves [low, high], widened by the mount's pitch
uncertainty propagated to ρ (it matters at long range, where rays meet the floor shallowly).
Lateral position does not enter: for a level camera rotated about its x axis the row
depends on (D, d) only (no roll modelled).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from services.camera import fitted_file

FORMAT = "forksight-camera-ground/1"


@dataclass(frozen=True)
class FloorGeometry:
    """The camera over a flat floor: optical centre height, pitch below the horizontal,
    and the two intrinsics a row needs."""

    camera_height_m: float
    pitch_rad: float
    fy: float
    cy: float

    def distance(self, v: np.ndarray, below_m: float | np.ndarray) -> np.ndarray:
        """Horizontal distance of a point ``below_m`` under the optical centre seen at row
        ``v`` (inf at or above the horizon row, where no such point can be seen)."""
        a = self.pitch_rad + np.arctan((np.asarray(v, float) - self.cy) / self.fy)
        with np.errstate(divide="ignore"):
            return np.where(a > 1e-9, np.asarray(below_m, float) / np.tan(np.maximum(a, 1e-9)),
                            np.inf)

    def row(self, dist: np.ndarray, below_m: float | np.ndarray) -> np.ndarray:
        """Row of a point ``below_m`` under the optical centre at horizontal distance
        ``dist`` (inf distance: the horizon row)."""
        return self.cy + self.fy * np.tan(np.arctan2(below_m, np.asarray(dist, float))
                                          - self.pitch_rad)


@dataclass(frozen=True)
class GroundCheck:
    geometry: FloorGeometry
    box_center_m: float  # z_c: height the box's centre row is taken at (the face's middle)
    box_height_m: float  # H: the pallet face's height
    center: float  # ρ₀: median log ratio on the calibration faces
    low: float  # ρ − ρ₀ below this (a box too small for its row): not on the floor …
    high: float  # … above this (too large)
    # 1σ uncertainty of the pitch (rad) the check believes (the camera calibration's): the
    # limits widen by ``k_pitch``·σ·|∂ρ/∂pitch|, which grows with distance (shallow rays)
    pitch_std_rad: float = 0.0
    k_pitch: float = 2.0

    def log_ratio(self, bboxes: np.ndarray, geometry: FloorGeometry | None = None
                  ) -> np.ndarray:
        """ρ of every box [u0, v0, u1, v1] (full-frame rows); +inf when the floor
        predicts no positive height (a box centre at or above the horizon)."""
        b = np.asarray(bboxes, float).reshape(-1, 4)
        return log_ratio(b[:, 1], b[:, 3], geometry or self.geometry, self.box_center_m,
                         self.box_height_m)

    def pitch_slack(self, bboxes: np.ndarray) -> np.ndarray:
        """k·σ_pitch·|∂ρ/∂pitch| per box (central difference; 0 without a pitch σ)."""
        b = np.asarray(bboxes, float).reshape(-1, 4)
        if self.pitch_std_rad <= 0:
            return np.zeros(len(b))
        h = 1e-4
        g = self.geometry
        up = self.log_ratio(b, replace(g, pitch_rad=g.pitch_rad + h))
        dn = self.log_ratio(b, replace(g, pitch_rad=g.pitch_rad - h))
        with np.errstate(invalid="ignore"):
            d = np.abs(up - dn) / (2 * h)
        return self.k_pitch * self.pitch_std_rad * np.where(np.isfinite(d), d, 0.0)

    def deviation(self, bboxes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(ρ − ρ₀, low limit, high limit) per box, the limits widened by the pitch slack."""
        r = self.log_ratio(bboxes) - self.center
        slack = self.pitch_slack(bboxes)
        return r, self.low - slack, self.high + slack

    def consistent(self, bboxes: np.ndarray) -> np.ndarray:
        r, lo, hi = self.deviation(bboxes)
        return (r >= lo) & (r <= hi)

    def reason(self, bbox: tuple[float, float, float, float]) -> str | None:
        """None when the box sits on the floor at its size, else the rejection reason."""
        r, lo, hi = (float(x[0]) for x in self.deviation(np.asarray(bbox)))
        if lo <= r <= hi:
            return None
        h = bbox[3] - bbox[1]
        pred = h / np.exp(r) if np.isfinite(r) else 0.0  # a pallet's box there (ρ = ρ₀)
        return f"not on the floor: box {h:.0f} px tall, its floor row predicts {pred:.0f} px"

    def to_dict(self) -> dict[str, Any]:
        return {"format": FORMAT, "geometry": asdict(self.geometry),
                **{k: float(getattr(self, k)) for k in (
                    "box_center_m", "box_height_m", "center", "low", "high",
                    "pitch_std_rad", "k_pitch")}}


def log_ratio(v0: np.ndarray, v1: np.ndarray, g: FloorGeometry, z_c: float, height: float
              ) -> np.ndarray:
    """ρ = log(h_box / h_floor) for box rows v0 (top) < v1 (bottom)."""
    v0, v1 = np.asarray(v0, float), np.asarray(v1, float)
    below = g.camera_height_m - z_c
    dist = g.distance(0.5 * (v0 + v1), below)
    h_floor = g.row(dist, below + 0.5 * height) - g.row(dist, below - 0.5 * height)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.log(np.maximum(v1 - v0, 1e-9) / h_floor)
    return np.where(np.isfinite(dist) & (h_floor > 0), r, np.inf)


def fit(bboxes: np.ndarray, geometry: FloorGeometry, face_height_m: float,
        keep: float = 0.999, margin: float = 0.05, pitch_std_rad: float = 0.0,
        k_pitch: float = 2.0) -> tuple[GroundCheck, dict[str, Any]]:
    """The check from calibration faces' accepted boxes over the operating range: the face's
    own height and centre (z_c = H / 2) for the geometry — the box's size relative to the
    face is one number, ρ₀, their median ρ (z_c and H cannot be told apart from the boxes:
    both only scale the predicted height) — and the limits the central ``keep`` share of
    ρ − ρ₀ plus ``margin`` each side (the unseen tail: 0.05 in ρ is 1 px on a 20 px box).
    Asymmetric, because a yawed face is foreshortened, so its box is only ever smaller.
    ``pitch_std_rad``: the mount's pitch uncertainty, which the calibration faces (rendered
    with the nominal mount) do not contain; it widens the limits per box."""
    b = np.asarray(bboxes, float).reshape(-1, 4)
    if len(b) < 30:
        raise ValueError(f"ground check: {len(b)} faces, need ≥ 30")
    r = log_ratio(b[:, 1], b[:, 3], geometry, 0.5 * face_height_m, face_height_m)
    if not np.isfinite(r).all():
        raise ValueError(f"ground check: {int((~np.isfinite(r)).sum())} faces above the "
                         "horizon — wrong camera height or pitch?")
    center = float(np.median(r))
    dev = r - center
    tail = 0.5 * (1.0 - keep)
    lo, hi = float(np.quantile(dev, tail)) - margin, float(np.quantile(dev, 1 - tail)) + margin
    chk = GroundCheck(geometry, 0.5 * face_height_m, face_height_m, center, lo, hi,
                      pitch_std_rad, k_pitch)
    stats = {"faces": len(b), "keep": keep, "margin": margin,
             "robust_sigma": float(1.4826 * np.median(np.abs(dev))),
             "dev_quantiles": {q: float(np.quantile(dev, float(q)))
                               for q in ("0.0005", "0.001", "0.01", "0.5", "0.99", "0.999",
                                         "0.9995")},
             "dev_min": float(dev.min()), "dev_max": float(dev.max()),
             "rejected_faces": int((~chk.consistent(b)).sum())}
    return chk, stats


def save(chk: GroundCheck, path: str | Path, extra: dict[str, Any] | None = None) -> None:
    fitted_file.write({**chk.to_dict(), **(extra or {})}, path)


def load(path: str | Path) -> GroundCheck:
    """A ground-check file, checked: its format, a pitch and height that see the floor,
    positive box height and limit."""
    with fitted_file.read(path, FORMAT, "ground-check") as m:
        g = FloorGeometry(**{k: float(m["geometry"][k]) for k in (
            "camera_height_m", "pitch_rad", "fy", "cy")})
        chk = GroundCheck(g, float(m["box_center_m"]), float(m["box_height_m"]),
                          float(m["center"]), float(m["low"]), float(m["high"]),
                          float(m.get("pitch_std_rad", 0.0)), float(m.get("k_pitch", 2.0)))
        if g.camera_height_m <= 0 or g.fy <= 0 or not -0.5 < g.pitch_rad < 1.5:
            raise ValueError("camera height and f_y must be > 0, pitch in (−0.5, 1.5) rad")
        if chk.box_height_m <= 0 or not chk.low < 0 < chk.high or chk.pitch_std_rad < 0:
            raise ValueError("box_height_m > 0, low < 0 < high and pitch_std_rad ≥ 0 needed")
    return chk
