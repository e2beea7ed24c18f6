"""Calibration dataset directories: one documented layout for simulated and real data.

See docs/calibration/datasets.md. Each directory holds a ``dataset.yaml`` naming its kind
and its files; the simulator also writes ``truth.yaml`` (ignored by the calibrations, used
by the self-test). Readers raise ``InputError`` naming the file and field that is wrong.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from forksight.errors import InputError
from forksight.formats import (
    CameraIntrinsics,
    LaserScan,
    intrinsics_from_dict,
    iter_scans_jsonl,
    read_image,
    read_scan,
    write_image,
    write_scan,
    write_scans_jsonl,
)
from forksight.sim.odometry import OdometryModel

KINDS = ("camera", "laser_camera", "vehicle_laser")


@dataclass(frozen=True)
class BoardSpec:
    """Checkerboard: ``cols``×``rows`` inner corners, ``square`` metres, white ``margin``
    beyond the outer squares. Board frame = OpenCV object frame: origin at the first inner
    corner, x along the columns, y along the rows, z into the board."""

    cols: int = 9
    rows: int = 6
    square: float = 0.03
    margin: float = 0.03

    def object_points(self) -> np.ndarray:
        j, i = np.mgrid[0 : self.rows, 0 : self.cols]
        return np.stack(
            [i.ravel() * self.square, j.ravel() * self.square, np.zeros(i.size)], axis=1
        ).astype(np.float64)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """Board outline (x0, y0, x1, y1) in the board frame."""
        e = self.square + self.margin
        return (-e, -e, (self.cols - 1) * self.square + e, (self.rows - 1) * self.square + e)

    def to_dict(self) -> dict[str, Any]:
        return {"cols": self.cols, "rows": self.rows, "square": self.square, "margin": self.margin}


def board_from_dict(d: Any, where: str) -> BoardSpec:
    if not isinstance(d, dict):
        raise InputError(f"{where}: field 'board' must be a mapping with cols, rows, square")
    try:
        b = BoardSpec(
            int(_need(d, "cols", where + ": board")),
            int(_need(d, "rows", where + ": board")),
            float(_need(d, "square", where + ": board")),
            float(d.get("margin", 0.03)),
        )
    except (TypeError, ValueError) as exc:
        raise InputError(f"{where}: field 'board' has a non-numeric value") from exc
    if b.cols < 3 or b.rows < 3 or b.square <= 0:
        raise InputError(f"{where}: field 'board' needs cols, rows ≥ 3 and square > 0")
    return b


@dataclass
class CameraDataset:
    board: BoardSpec
    image_size: tuple[int, int]
    images: list[np.ndarray]
    names: list[str]
    truth: dict[str, Any] = field(default_factory=dict)


@dataclass
class LaserSpec:
    """What the calibration needs to know about the scanner (datasheet figures)."""

    model: str = "sick_s3000"
    range_sigma: float = 0.010
    bearing_sigma_deg: float = 0.05

    def to_dict(self) -> dict[str, Any]:
        return {
            "model": self.model,
            "range_sigma": self.range_sigma,
            "bearing_sigma_deg": self.bearing_sigma_deg,
        }


@dataclass
class LaserCameraDataset:
    board: BoardSpec
    intrinsics: CameraIntrinsics
    laser: LaserSpec
    images: list[np.ndarray]
    scans: list[LaserScan]
    names: list[str]
    beams: list[list[tuple[int, int]] | None]  # manual beam-index ranges per pair, or None
    initial_guess: np.ndarray | None = None  # laser_T_camera xyzrpy, e.g. from the drawing
    truth: dict[str, Any] = field(default_factory=dict)


@dataclass
class VehicleLaserDataset:
    laser: LaserSpec
    source: str  # "odometry" or "localization"
    stops: np.ndarray  # (n, 3) vehicle poses reported at the stops
    scans: list[LaserScan]  # one per stop
    stop_samples: np.ndarray | None = None  # odometry sample index of each stop
    ticks: np.ndarray | None = None  # (T, 2) right/left tick increments
    odometry: OdometryModel | None = None
    localization_sigma: np.ndarray | None = None  # [σx, σy, σθ] of a global localisation
    laser_z: float = 0.06
    truth: dict[str, Any] = field(default_factory=dict)


# --------------------------------------------------------------------------- helpers


def _need(d: dict, key: str, where: str) -> Any:
    if not isinstance(d, dict) or key not in d:
        raise InputError(f"{where}: missing field '{key}'")
    return d[key]


def _load_yaml(p: Path) -> Any:
    try:
        return yaml.safe_load(p.read_text())
    except OSError as exc:
        raise InputError(f"{p}: cannot read ({exc.strerror})") from exc
    except yaml.YAMLError as exc:
        raise InputError(f"{p}: invalid YAML ({exc})") from exc


def _dump(p: Path, data: Any) -> None:
    p.write_text(yaml.safe_dump(data, sort_keys=False))


def _to_plain(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, dict):
        return {k: _to_plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_to_plain(x) for x in v]
    return v


def dataset_kind(root: str | Path) -> str:
    p = Path(root) / "dataset.yaml"
    if not p.is_file():
        raise InputError(f"{root}: not a calibration dataset (no dataset.yaml)")
    d = _load_yaml(p)
    kind = _need(d, "kind", str(p))
    if kind not in KINDS:
        raise InputError(f"{p}: field 'kind' must be one of {', '.join(KINDS)}, got {kind!r}")
    return str(kind)


def read_truth(root: str | Path) -> dict[str, Any]:
    p = Path(root) / "truth.yaml"
    return dict(_load_yaml(p) or {}) if p.is_file() else {}


# --------------------------------------------------------------------------- camera


def write_camera_dataset(ds: CameraDataset, root: str | Path) -> Path:
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    for img, name in zip(ds.images, ds.names, strict=True):
        write_image(img, root / name)
    _dump(
        root / "dataset.yaml",
        {
            "kind": "camera",
            "board": ds.board.to_dict(),
            "image_size": list(ds.image_size),
            "images": ds.names,
        },
    )
    if ds.truth:
        _dump(root / "truth.yaml", _to_plain(ds.truth))
    return root


def read_camera_dataset(root: str | Path) -> CameraDataset:
    root = Path(root)
    where = str(root / "dataset.yaml")
    d = _load_yaml(root / "dataset.yaml")
    if _need(d, "kind", where) != "camera":
        raise InputError(f"{where}: field 'kind' must be 'camera'")
    board = board_from_dict(_need(d, "board", where), where)
    size = _need(d, "image_size", where)
    if not (isinstance(size, list) and len(size) == 2 and all(isinstance(v, int) for v in size)):
        raise InputError(f"{where}: field 'image_size' must be [width, height]")
    names = d.get("images") or sorted(p.name for p in root.glob("*.png"))
    if not isinstance(names, list) or len(names) < 3:
        raise InputError(f"{where}: field 'images' must list at least 3 images")
    images = [read_image(root / n, expect=(size[0], size[1])) for n in names]
    return CameraDataset(board, (size[0], size[1]), images, list(names), read_truth(root))


# --------------------------------------------------------------------------- laser–camera


def _laser_from_dict(d: Any, where: str) -> LaserSpec:
    if d is None:
        return LaserSpec()
    if not isinstance(d, dict):
        raise InputError(f"{where}: field 'laser' must be a mapping")
    try:
        return LaserSpec(
            str(d.get("model", "sick_s3000")),
            float(d.get("range_sigma", 0.01)),
            float(d.get("bearing_sigma_deg", 0.05)),
        )
    except (TypeError, ValueError) as exc:
        raise InputError(f"{where}: field 'laser' has a non-numeric sigma") from exc


def write_laser_camera_dataset(ds: LaserCameraDataset, root: str | Path) -> Path:
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    pairs = []
    for img, scan, name, beams in zip(ds.images, ds.scans, ds.names, ds.beams, strict=True):
        write_image(img, root / f"{name}.png")
        write_scan(scan, root / f"{name}.json")
        entry: dict[str, Any] = {"image": f"{name}.png", "scan": f"{name}.json"}
        if beams is not None:
            entry["beams"] = [[int(a), int(b)] for a, b in beams]
        pairs.append(entry)
    _dump(root / "camera.yaml", ds.intrinsics.to_dict())
    out: dict[str, Any] = {
        "kind": "laser_camera",
        "board": ds.board.to_dict(),
        "intrinsics": "camera.yaml",
        "laser": ds.laser.to_dict(),
        "pairs": pairs,
    }
    if ds.initial_guess is not None:
        out["initial_guess"] = [float(v) for v in ds.initial_guess]
    _dump(root / "dataset.yaml", out)
    if ds.truth:
        _dump(root / "truth.yaml", _to_plain(ds.truth))
    return root


def read_laser_camera_dataset(
    root: str | Path, intrinsics: CameraIntrinsics | None = None
) -> LaserCameraDataset:
    """``intrinsics`` (e.g. a fresh camera calibration) overrides the dataset's camera.yaml."""
    root = Path(root)
    where = str(root / "dataset.yaml")
    d = _load_yaml(root / "dataset.yaml")
    if _need(d, "kind", where) != "laser_camera":
        raise InputError(f"{where}: field 'kind' must be 'laser_camera'")
    board = board_from_dict(_need(d, "board", where), where)
    if intrinsics is None:
        ipath = root / str(_need(d, "intrinsics", where))
        intrinsics = intrinsics_from_dict(_load_yaml(ipath), str(ipath))
    laser = _laser_from_dict(d.get("laser"), where)
    pairs = _need(d, "pairs", where)
    if not isinstance(pairs, list) or len(pairs) < 3:
        raise InputError(f"{where}: field 'pairs' must list at least 3 image/scan pairs")
    images, scans, names, beams = [], [], [], []
    for k, e in enumerate(pairs):
        w = f"{where}: pairs[{k}]"
        images.append(
            read_image(
                root / str(_need(e, "image", w)), expect=(intrinsics.width, intrinsics.height)
            )
        )
        scans.append(read_scan(root / str(_need(e, "scan", w))))
        names.append(Path(str(e["image"])).stem)
        b = e.get("beams")
        if b is not None:
            try:
                rng = [(int(a), int(c)) for a, c in b]
            except (TypeError, ValueError) as exc:
                raise InputError(
                    f"{w}: field 'beams' must be a list of [first, last] beam indices"
                ) from exc
            n = scans[-1].ranges.size
            if any(not (0 <= a <= c < n) for a, c in rng):
                raise InputError(f"{w}: field 'beams' index out of range 0..{n - 1}")
            beams.append(rng)
        else:
            beams.append(None)
    guess = d.get("initial_guess")
    g = None
    if guess is not None:
        g = np.asarray(guess, dtype=float)
        if g.shape != (6,):
            raise InputError(f"{where}: field 'initial_guess' must be [x, y, z, roll, pitch, yaw]")
    return LaserCameraDataset(
        board, intrinsics, laser, images, scans, names, beams, g, read_truth(root)
    )


# --------------------------------------------------------------------------- vehicle–laser


def write_vehicle_laser_dataset(ds: VehicleLaserDataset, root: str | Path) -> Path:
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    write_scans_jsonl(ds.scans, root / "scans.jsonl")
    with (root / "stops.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["stop", "sample", "x", "y", "theta"])
        for k, p in enumerate(ds.stops):
            s = -1 if ds.stop_samples is None else int(ds.stop_samples[k])
            w.writerow([k, s, f"{p[0]:.6f}", f"{p[1]:.6f}", f"{p[2]:.8f}"])
    veh: dict[str, Any] = {"source": ds.source}
    if ds.source == "odometry":
        assert ds.ticks is not None and ds.odometry is not None
        np.savetxt(
            root / "ticks.csv", ds.ticks, fmt="%d", delimiter=",", header="right,left", comments=""
        )
        m = ds.odometry
        veh["ticks"] = "ticks.csv"
        veh["odometry"] = {
            "R_R": m.R_R,
            "R_L": m.R_L,
            "b": m.b,
            "ticks_per_rev": m.ticks_per_rev,
            "sigma_R": m.sigma_R,
            "sigma_b": m.sigma_b,
            "sigma_eps": list(m.sigma_eps),
            "rate_hz": m.rate_hz,
        }
    else:
        veh["localization_sigma"] = [float(v) for v in np.asarray(ds.localization_sigma)]
    _dump(
        root / "dataset.yaml",
        {
            "kind": "vehicle_laser",
            "laser": ds.laser.to_dict(),
            "laser_z": ds.laser_z,
            "vehicle": veh,
            "stops": "stops.csv",
            "scans": "scans.jsonl",
        },
    )
    if ds.truth:
        _dump(root / "truth.yaml", _to_plain(ds.truth))
    return root


def read_vehicle_laser_dataset(root: str | Path) -> VehicleLaserDataset:
    root = Path(root)
    where = str(root / "dataset.yaml")
    d = _load_yaml(root / "dataset.yaml")
    if _need(d, "kind", where) != "vehicle_laser":
        raise InputError(f"{where}: field 'kind' must be 'vehicle_laser'")
    laser = _laser_from_dict(d.get("laser"), where)
    veh = _need(d, "vehicle", where)
    source = _need(veh, "source", where + ": vehicle")
    if source not in ("odometry", "localization"):
        raise InputError(f"{where}: field 'vehicle.source' must be 'odometry' or 'localization'")
    spath = root / str(d.get("stops", "stops.csv"))
    try:
        rows = list(csv.DictReader(spath.open()))
    except OSError as exc:
        raise InputError(f"{spath}: cannot read ({exc.strerror})") from exc
    try:
        stops = np.array([[float(r["x"]), float(r["y"]), float(r["theta"])] for r in rows])
        samples = np.array([int(r.get("sample", -1)) for r in rows])
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{spath}: each row needs numeric stop, sample, x, y, theta") from exc
    scans = list(iter_scans_jsonl(root / str(d.get("scans", "scans.jsonl"))))
    if len(scans) != len(stops) or len(stops) < 4:
        raise InputError(
            f"{where}: need one scan per stop and at least 4 stops "
            f"(got {len(stops)} stops, {len(scans)} scans)"
        )
    ds = VehicleLaserDataset(
        laser,
        str(source),
        stops,
        scans,
        samples,
        laser_z=float(d.get("laser_z", 0.06)),
        truth=read_truth(root),
    )
    if source == "odometry":
        om = _need(veh, "odometry", where + ": vehicle")
        try:
            ds.odometry = OdometryModel(
                R_R=float(om["R_R"]),
                R_L=float(om["R_L"]),
                b=float(om["b"]),
                ticks_per_rev=int(om["ticks_per_rev"]),
                sigma_R=float(om["sigma_R"]),
                sigma_b=float(om["sigma_b"]),
                sigma_eps=tuple(float(v) for v in om["sigma_eps"]),  # type: ignore[arg-type]
                rate_hz=float(om.get("rate_hz", 50.0)),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(
                f"{where}: field 'vehicle.odometry' needs R_R, R_L, b, ticks_per_rev, "
                f"sigma_R, sigma_b, sigma_eps ({exc})"
            ) from exc
        tpath = root / str(_need(veh, "ticks", where + ": vehicle"))
        try:
            ds.ticks = np.loadtxt(tpath, delimiter=",", skiprows=1, dtype=np.int64).reshape(-1, 2)
        except (OSError, ValueError) as exc:
            raise InputError(f"{tpath}: ticks must be integer 'right,left' rows ({exc})") from exc
        if np.any(samples < 0) or np.any(samples > len(ds.ticks)):
            raise InputError(
                f"{spath}: column 'sample' must index the ticks file (0..{len(ds.ticks)})"
            )
    else:
        sig = np.asarray(_need(veh, "localization_sigma", where + ": vehicle"), dtype=float)
        if sig.shape != (3,) or np.any(sig <= 0):
            raise InputError(
                f"{where}: field 'vehicle.localization_sigma' must be 3 positive values"
            )
        ds.localization_sigma = sig
    return ds
