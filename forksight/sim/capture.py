"""Run the simulated sensors on a scenario and write what they saw plus the ground truth.

Sensor noise uses its own seeded streams (laser = [seed, 1], camera = [seed, 2]) so the
same scenario and seed give bit-identical scans, images and truth files.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from forksight.errors import InputError
from forksight.formats import LaserScan, write_intrinsics, write_scan, write_scans_jsonl
from forksight.geometry import Pose2, Pose3
from forksight.profiles import pallet_profile
from forksight.sim.laser import ray_cast, simulate_scan
from forksight.sim.scenarios import Scenario
from forksight.sim.scene import PalletInstance, Scene

# Relative laser reflectivity per kind (diffuse, 0..1): wood and cardboard mid, painted
# steel and stretch-wrapped loads brighter, fabric dark. Used for the optional intensities.
REFLECTIVITY = {
    "board": 0.55,
    "block": 0.55,
    "cross_board": 0.55,
    "deck": 0.55,
    "loose_block": 0.55,
    "planks": 0.55,
    "crate": 0.55,
    "box": 0.5,
    "load": 0.7,
    "rack_upright": 0.8,
    "rack_beam": 0.8,
    "post": 0.75,
    "leg": 0.7,
    "wall": 0.45,
    "column": 0.45,
    "person_leg": 0.25,
    "person": 0.25,
    "furniture": 0.5,
    "plate": 0.6,
}


def laser_subscene(
    scene: Scene, world_T_laser: Pose3, max_range: float, margin_deg: float = 1.0
) -> tuple[Scene, np.ndarray]:
    """Only the boxes a scan plane can reach (its height band over ``max_range``), and
    their indices in ``scene``: racks' upper beams and loads cost nothing then."""
    z = float(world_T_laser.t[2])
    tilt = math.acos(float(np.clip(world_T_laser.R[2, 2], -1.0, 1.0))) + math.radians(margin_deg)
    spread = max_range * math.sin(min(tilt, math.pi / 2))
    lo = scene.centers[:, 2] - scene.sizes[:, 2] / 2
    hi = scene.centers[:, 2] + scene.sizes[:, 2] / 2
    keep = np.flatnonzero((hi >= z - spread) & (lo <= z + spread))
    sub = Scene(
        centers=scene.centers[keep],
        sizes=scene.sizes[keep],
        yaws=scene.yaws[keep],
        kinds=[scene.kinds[i] for i in keep],
        owners=[scene.owners[i] for i in keep],
        pallets=scene.pallets,
        bounds=scene.bounds,
        seed=scene.seed,
    )
    return sub, keep


def scan_scenario(
    scn: Scenario, n: int = 1, rng: np.random.Generator | None = None, intensities: bool = True
) -> tuple[list[LaserScan], list[np.ndarray]]:
    """``n`` consecutive scans (one scan period apart, the vehicle moving) and, per scan, the
    scene index of the box hit by each beam's centre ray (−1 = nothing / floor)."""
    model = scn.laser_model
    rng = rng if rng is not None else np.random.default_rng([scn.seed, 1])
    scans, truth = [], []
    for k in range(n):
        dt = k * model.period_s
        veh = scn.vehicle_at(dt)
        wtl = scn.rig.world_T_laser(veh)
        sub, keep = laser_subscene(scn.scene, wtl, model.max_range)
        scan, idx = simulate_scan(
            sub,
            wtl,
            model,
            rng,
            t_ns=scn.t0_ns + int(round(dt * 1e9)),
            velocity=scn.laser_velocity(veh),
            return_truth=True,
        )
        full = np.where(idx >= 0, keep[np.clip(idx, 0, None)] if len(keep) else -1, -1)
        if intensities:
            scan.intensities = _intensities(scn.scene, scan.ranges, full, rng)
        scan.pose = _pose_dict(wtl)
        scan.frame_id = "laser"
        scan.id = f"{scn.name}-s{scn.seed}-scan{k}"
        scans.append(scan)
        truth.append(full)
    return scans, truth


def _intensities(
    scene: Scene, ranges: np.ndarray, hit: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    refl = np.array([REFLECTIVITY.get(k, 0.5) for k in scene.kinds] + [0.2])  # last = floor
    base = refl[np.where(hit >= 0, hit, len(scene.kinds))]
    with np.errstate(invalid="ignore"):
        val = (
            1000.0
            * base
            / (1.0 + (ranges / 15.0) ** 2)
            * (1.0 + rng.normal(0.0, 0.03, ranges.size))
        )
    return np.where(np.isfinite(ranges), np.round(np.clip(val, 0.0, None), 1), 0.0)


def _pose_dict(p: Pose3) -> dict[str, Any]:
    """Pose of the laser in the world as a Foxglove pose (position + unit quaternion)."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(p.R).as_quat()  # x, y, z, w
    return {
        "position": {"x": float(p.t[0]), "y": float(p.t[1]), "z": float(p.t[2])},
        "orientation": {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])},
    }


# --------------------------------------------------------------------------- camera


def render_scenario(scn: Scenario, rng: np.random.Generator | None = None) -> Any:
    """Render the camera image at laser time + asynchrony; needs forksight.sim.camera."""
    try:
        from forksight.sim.camera import ImageConditions, render_image
    except ImportError as exc:
        raise InputError(
            f"the camera renderer (forksight.sim.camera) is not available yet: {exc}"
        ) from exc
    rng = rng if rng is not None else np.random.default_rng([scn.seed, 2])
    cond = ImageConditions.from_dict(scn.conditions or None, f"{scn.name}: camera")
    # the laser's height above the floor at the camera time, for the scan-plane truth pixel
    scan_height = float(scn.world_T_laser(scn.asynchrony_s).t[2])
    return render_image(
        scn.scene, scn.world_T_camera(), scn.rig.intrinsics, rng, cond, scan_height=scan_height
    )


# --------------------------------------------------------------------------- truth


def _p2(p: Pose2) -> dict[str, float]:
    return {"x": round(p.x, 6), "y": round(p.y, 6), "theta": round(p.theta, 6)}


def _floats(v: Any) -> list[float] | None:
    return None if v is None else [round(float(x), 4) for x in v]


def _xyzrpy(p: Pose3) -> list[float]:
    return [round(float(v), 6) for v in p.as_xyzrpy()]


@dataclass
class Capture:
    scans: list[LaserScan]
    hits: list[np.ndarray]
    render: Any | None = None
    image_error: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def capture(scn: Scenario, n_scans: int = 1, image: bool = True) -> Capture:
    scans, hits = scan_scenario(scn, n_scans)
    cap = Capture(scans, hits)
    if image:
        try:
            cap.render = render_scenario(scn)
        except InputError as exc:
            cap.image_error = str(exc)
    return cap


def laser_face_occlusion(scene: Scene, wtl: Pose3, pallet: PalletInstance,
                         step: float = 0.005, tol: float = 0.01) -> float:
    """Share of a pallet's fork face (its block faces at the scan-plane height) hidden from
    the laser by anything nearer: the laser's twin of the camera's ``occluded_fraction``.
    A point counts as visible when the ray towards it travels at least its distance − tol
    (a worn block that lets the ray pass is not an occlusion); 1.0 when the scan plane does
    not cross the face (nothing of it can be seen)."""
    prof = pallet_profile(pallet.profile)
    z_lo, z_hi = prof.block_z
    if not z_lo < float(wtl.t[2]) - pallet.base_z < z_hi:
        return 1.0
    segs = prof.front_face_segments()  # (cols, 2, 2) pallet frame
    n = np.maximum(np.ceil((segs[:, 1, 1] - segs[:, 0, 1]) / step).astype(int), 1)
    pts = np.concatenate([s[0] + ((np.arange(k) + 0.5) / k)[:, None] * (s[1] - s[0])
                          for s, k in zip(segs, n, strict=True)])
    world = pallet.pose.transform_points(pts)
    o = np.asarray(wtl.t, dtype=float)
    tgt = np.column_stack([world, np.full(len(world), o[2])])
    d = tgt - o
    dist = np.linalg.norm(d, axis=1)
    hit, _ = ray_cast(scene, np.repeat(o[None, :], len(d), axis=0), d / dist[:, None],
                      float(dist.max()) + 1.0)
    seen = np.isnan(hit) | (hit >= dist - tol)
    return float(1.0 - seen.mean())


def ground_truth(scn: Scenario, cap: Capture) -> dict[str, Any]:
    """Pallet poses in the world and in the laser frame (fork-face centre at the scan plane),
    how many beams hit each pallet's face blocks, the camera boxes, distractors and rig."""
    wtl = scn.world_T_laser(0.0)
    laser2 = wtl.to_pose2()
    scene = scn.scene
    hit = cap.hits[0] if cap.hits else np.zeros(0, dtype=int)
    owners = np.array(scene.owners + [""], dtype=object)
    kinds = np.array(scene.kinds + ["floor"], dtype=object)
    hit_owner = owners[np.where(hit >= 0, hit, len(scene.owners))]
    hit_kind = kinds[np.where(hit >= 0, hit, len(scene.kinds))]
    cam = {}
    if cap.render is not None:
        for t in cap.render.pallets:
            cam[t.id] = {
                "bbox": _floats(t.bbox),
                "face_center_px": _floats(t.face_center_px),
                "scanplane_center_px": _floats(t.scanplane_center_px),
                "visible": bool(t.visible),
                "distance": round(float(t.distance), 6),
                "yaw": round(float(getattr(t, "yaw", float("nan"))), 6),
                "inside_fraction": round(float(getattr(t, "inside_fraction", 0.0)), 4),
                "occluded_fraction": round(float(getattr(t, "occluded_fraction", 0.0)), 4),
            }
    pallets = []
    for p in scene.pallets:
        prof = pallet_profile(p.profile)
        rel = laser2.inverse().compose(p.pose)
        z_lo, z_hi = prof.block_z
        plane_z = float(wtl.t[2]) - p.base_z
        face_hits = int(np.sum((hit_owner == p.id) & (hit_kind == "block")))
        any_hits = int(np.sum(hit_owner == p.id))
        pallets.append(
            {
                "id": p.id,
                "profile": p.profile,
                "loaded": p.loaded,
                "worn": p.worn,
                "base_z": p.base_z,
                "world": _p2(p.pose),
                "laser": _p2(rel),
            "vehicle": _p2(scn.vehicle.inverse().compose(p.pose)),
                "range": round(math.hypot(rel.x, rel.y), 6),
                "bearing": round(math.atan2(rel.y, rel.x), 6),
                "scan_plane_in_blocks": bool(z_lo < plane_z < z_hi),
                "laser_block_beams": face_hits,
                "laser_beams": any_hits,
                # share of the face blocks hidden from the laser by nearer objects
                "laser_occluded_fraction": round(laser_face_occlusion(scene, wtl, p), 4),
                "camera": cam.get(p.id),
            }
        )
    kinds_count: dict[str, int] = {}
    for k in scene.kinds:
        kinds_count[k] = kinds_count.get(k, 0) + 1
    scan = cap.scans[0] if cap.scans else None
    return {
        "scenario": scn.name,
        "description": scn.description,
        "seed": scn.seed,
        "laser_model": scn.laser,
        "frames": "pallet pose = fork-face centre at the scan plane, theta = fork-entry axis",
        "scan": None
        if scan is None
        else {
            "id": scan.id,
            "t_ns": scan.t_ns,
            "beams": int(scan.ranges.size),
            "returns": int(scan.valid.sum()),
        },
        "image": None
        if cap.render is None
        else {
            "t_ns": scn.t0_ns + int(round(scn.asynchrony_s * 1e9)),
            "width": scn.rig.intrinsics.width,
            "height": scn.rig.intrinsics.height,
        },
        "image_error": cap.image_error,
        "asynchrony_s": scn.asynchrony_s,
        "velocity": {"v": scn.velocity[0], "omega": scn.velocity[1]},
        "vehicle": {"at_scan": _p2(scn.vehicle), "at_image": _p2(scn.vehicle_at(scn.asynchrony_s))},
        "rig": {
            "vehicle_T_laser": _xyzrpy(scn.rig.vehicle_T_laser),
            "vehicle_T_camera": _xyzrpy(scn.rig.vehicle_T_camera),
            "laser_T_camera": _xyzrpy(scn.rig.laser_T_camera),
            "world_T_laser": _xyzrpy(wtl),
            "world_T_camera": _xyzrpy(scn.world_T_camera()),
        },
        "pallets": pallets,
        "objects": [o.to_dict() for o in scn.objects],
        "kinds": kinds_count,
    }


def write_scene(scn: Scenario, out: str | Path, n_scans: int = 1) -> dict[str, Any]:
    """scan.json (or scans.jsonl), image.png, camera.yaml, ground_truth.json in ``out``."""
    from forksight.formats import write_image

    d = Path(out)
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{d}: cannot create output directory ({exc.strerror})") from exc
    cap = capture(scn, n_scans)
    files: dict[str, str] = {}
    if n_scans == 1:
        files["scan"] = str(d / "scan.json")
        write_scan(cap.scans[0], files["scan"])
    else:
        files["scans"] = str(d / "scans.jsonl")
        write_scans_jsonl(cap.scans, files["scans"])
    files["camera_info"] = str(d / "camera.yaml")
    write_intrinsics(scn.rig.intrinsics, files["camera_info"])
    if cap.render is not None:
        files["image"] = str(d / "image.png")
        write_image(cap.render.image, files["image"])
    truth = ground_truth(scn, cap)
    files["ground_truth"] = str(d / "ground_truth.json")
    Path(files["ground_truth"]).write_text(json.dumps(truth, indent=1) + "\n")
    return {"files": files, "truth": truth, "image_error": cap.image_error}
