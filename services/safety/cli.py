"""Commands: ``forksight decide`` (scan(s) + image → PICK/APPROACH/REJECT/NO_PALLET JSON) and
``forksight safety region`` (admissible region + inscribed ellipse for a calibration)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import typer

from forksight.errors import InputError
from forksight.messages import InputRef, PickRequest, Timestamp


def _parse_floats(text: str, n: int, name: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError as exc:
        raise InputError(f"--{name}: expected {n} comma-separated numbers, got '{text}'") from exc
    if len(vals) != n or not all(np.isfinite(vals)):
        raise InputError(f"--{name}: expected {n} comma-separated finite numbers, got '{text}'")
    return vals


def decide_cmd(
    scan: list[Path] = typer.Option(
        ..., "--scan", help="Foxglove LaserScan JSON or .jsonl (repeatable)."
    ),
    image: Path = typer.Option(..., "--image", help="Camera image (PNG/JPEG)."),
    calibration: Path = typer.Option(..., "--calibration", help="Calibration YAML."),
    plot: Path | None = typer.Option(None, "--plot", help="Draw chain, region and image here."),
    camera_model: Path | None = typer.Option(None, "--camera-model", help="Camera model file."),
    image_t_ns: int | None = typer.Option(
        None, "--image-t-ns", help="Image acquisition time (default: last scan's)."
    ),
    target: str | None = typer.Option(None, "--target", help="Target hint 'x,y' (vehicle frame)."),
    p_pick: float = typer.Option(0.99, "--p-pick", help="P(safe) needed to PICK."),
) -> None:
    """Identify pallets in the scans and the image, fuse them and decide the pick."""
    from calibration.file import load_calibration
    from forksight.formats import iter_scans_jsonl, read_image, read_scan
    from services.safety.policy import SafetyConfig, decide

    if not 0.0 < p_pick < 1.0:
        raise InputError(f"--p-pick: must be in (0, 1), got {p_pick}")
    tgt = tuple(_parse_floats(target, 2, "target")) if target else None
    cal = load_calibration(calibration)
    scans = []
    for p in scan:  # single Foxglove LaserScan JSON, or JSONL of consecutive scans
        scans += list(iter_scans_jsonl(p)) if p.suffix == ".jsonl" else [read_scan(p)]
    if not scans:
        raise InputError(f"{scan[0]}: no scans")
    img = read_image(image, expect=(cal.intrinsics.width, cal.intrinsics.height))
    try:
        from services.camera.identifier import CameraIdentifier
        from services.fusion.fuse import fuse
        from services.laser.identifier import identify
    except ImportError as exc:  # pragma: no cover - only before the other services exist
        raise InputError(f"decide needs the laser, camera and fusion services: {exc}") from exc
    t_img = int(image_t_ns) if image_t_ns is not None else int(scans[-1].t_ns)
    laser_ids = identify(scans, cal.pallet_profile)
    from services.camera.cli import DEFAULT_CAMERA_YAML, load_camera_config

    _, det = load_camera_config(DEFAULT_CAMERA_YAML)  # the calibrated detector settings
    cam = CameraIdentifier.load(camera_model, det)
    camera_ids = cam.identify(img, image_id=image.name, timestamp=Timestamp.from_ns(t_img))
    fused = fuse(laser_ids, camera_ids, cal, laser_t_ns=int(scans[-1].t_ns), camera_t_ns=t_img)
    cfg = SafetyConfig(p_pick=p_pick)
    req = PickRequest(agv=scans[-1].agv, target=tgt)
    refs = [InputRef(kind="scan", id=s.id, timestamp=Timestamp.from_ns(s.t_ns)) for s in scans]
    refs.append(InputRef(kind="image", id=image.name, timestamp=Timestamp.from_ns(t_img)))
    pts = scans[-1].points()
    dec, a = decide(req, fused, cal, pts, cfg, scan_refs=refs, return_assessment=True)
    if plot is not None:
        from services.safety.plots import save_decision_figure

        if a is None:
            print(f"forksight: no plot: {dec.decision.value}", file=sys.stderr)
        else:
            save_decision_figure(
                plot,
                a,
                cal.vehicle_T_laser_pose.transform_points(pts),
                img,
                fused,
                title=f"{dec.decision.value}  P(safe) = {dec.p_safe:.4f}",
            )
            print(f"plot written to {plot}", file=sys.stderr)
    print(dec.model_dump_json(indent=2))


def region_cmd(
    calibration: Path = typer.Option(..., "--calibration", help="Calibration YAML."),
    plot: Path | None = typer.Option(None, "--plot", help="Figure output (PNG)."),
    distance: float = typer.Option(
        3.0, "--distance", help="Example pallet distance from the laser [m]."
    ),
    angle_deg: float = typer.Option(0.0, "--angle-deg", help="Example pallet yaw [deg]."),
    id_sigma: str = typer.Option(
        "0.006,0.006,0.5", "--id-sigma", help="Identification σx,σy [m], σθ [deg]."
    ),
    with_3d: bool = typer.Option(True, "--3d/--no-3d", help="Also the 3D ellipsoid (χ², 3 dof)."),
) -> None:
    """Admissible error region of the calibration's fork and pallet profiles with the
    inscribed ellipse of an example pallet's reference-pose covariance."""
    from calibration.file import load_calibration
    from forksight.profiles import fork_profile, pallet_profile
    from services.safety.chain import measurement_chain
    from services.safety.policy import SafetyConfig, admissible_region
    from services.safety.probability import safety_probability
    from services.safety.region import polygon_area

    if not 0.5 <= distance <= 30.0:
        raise InputError(f"--distance: must be within 0.5–30 m, got {distance}")
    sx, sy, sth = _parse_floats(id_sigma, 3, "id-sigma")
    if min(sx, sy, sth) <= 0:
        raise InputError("--id-sigma: standard deviations must be positive")
    cal = load_calibration(calibration)
    cfg = SafetyConfig()
    pal, fk = pallet_profile(cal.pallet_profile), fork_profile(cal.fork_profile)
    standoff = fk.tine_length + cfg.standoff_margin
    region = admissible_region(pal, fk, standoff, cfg.clearance, cfg.body_width / 2)
    ch = measurement_chain(
        cal.vehicle_T_laser,
        cal.vehicle_T_laser_cov,
        [distance, 0.0, np.deg2rad(angle_deg)],
        np.diag([sx**2, sy**2, np.deg2rad(sth) ** 2]),
        standoff,
    )
    s = safety_probability(region, ch.cov_reference_local, cfg.x_sigma, with_3d)
    out = {
        "pallet_profile": pal.name,
        "fork_profile": fk.name,
        "standoff": standoff,
        "polygon_y_theta": s.polygon.tolist(),
        "polygon_area": polygon_area(s.polygon),
        "area_error_eq_6_2": region.area_error(),
        "volume_3d": region.volume(),
        "reference_pose": ch.reference.as_array().tolist(),
        "reference_covariance": ch.cov_reference.tolist(),
        "k": s.k,
        "p_ellipse": s.p_ellipse,
        "p_safe": s.p_safe,
        "k3": s.k3,
        "p3": s.p3,
        "x_band": list(s.x_band),
        "calibration_version": cal.version,
    }
    if plot is not None:
        from services.safety.plots import save_region_figure

        save_region_figure(plot, region, s)
        print(f"plot written to {plot}", file=sys.stderr)
    print(json.dumps(out, indent=2))


def register(groups: dict[str, typer.Typer], root: typer.Typer) -> None:
    root.command("decide")(decide_cmd)
    groups["safety"].command("region")(region_cmd)
