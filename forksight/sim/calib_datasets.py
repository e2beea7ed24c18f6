"""Simulated calibration datasets with known ground truth (thesis chapter 4 procedures).

- camera: checkerboard images rendered by projecting each square with OpenCV (pinhole +
  plumb_bob distortion), supersampled, blurred and noised;
- laser_camera: the board held across the scan plane at different poses; the image as above,
  the scan from ``simulate_scan`` of a background room with the board cut in analytically
  (``Scene`` boxes only yaw, and a calibration board must also pitch and roll);
- vehicle_laser: stops along a path in a warehouse-like room, odometry from wheel ticks
  (eq. 4.1–4.4) and one scan per stop from the true laser pose.
"""

from __future__ import annotations

import numpy as np

from calibration.datasets import (
    BoardSpec,
    CameraDataset,
    LaserCameraDataset,
    LaserSpec,
    VehicleLaserDataset,
)
from forksight.formats import CameraIntrinsics, LaserScan
from forksight.geometry import BODY_R_OPTICAL, Pose2, Pose3, rpy_to_matrix
from forksight.sim.laser import LaserModel, laser_model, simulate_scan
from forksight.sim.odometry import OdometryModel, simulate_drive
from forksight.sim.rig import Rig, default_intrinsics
from forksight.sim.scene import PalletInstance, Scene

CAMERA_BOARD = BoardSpec(cols=9, rows=6, square=0.03, margin=0.03)
LASER_BOARD = BoardSpec(cols=7, rows=5, square=0.08, margin=0.04)


# --------------------------------------------------------------------------- rendering


def _background(rng: np.random.Generator, w: int, h: int) -> np.ndarray:
    """Smooth random grey background (a real room is not uniform)."""
    small = rng.uniform(60, 170, (6, 8)).astype(np.float32)
    import cv2

    return cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)


def render_board(
    board: BoardSpec,
    cam_T_board: Pose3,
    intr: CameraIntrinsics,
    rng: np.random.Generator,
    base: np.ndarray | None = None,
    supersample: int = 3,
    blur_sigma: float = 0.6,
    noise_sigma: float = 2.0,
) -> np.ndarray:
    """BGR image of the board at ``cam_T_board`` (optical frame). Square edges are subdivided
    before projection so lens distortion bends them as it would on a real lens."""
    import cv2

    s = supersample
    w, h = intr.width, intr.height
    img = _background(rng, w, h) if base is None else base.astype(np.float32)
    big = cv2.resize(img, (w * s, h * s), interpolation=cv2.INTER_NEAREST)
    Ks = intr.K.copy() * s
    Ks[2, 2] = 1.0
    Ks[0, 2] = intr.K[0, 2] * s + (s - 1) / 2
    Ks[1, 2] = intr.K[1, 2] * s + (s - 1) / 2
    rvec = cv2.Rodrigues(cam_T_board.R)[0]
    tvec = cam_T_board.t.reshape(3, 1)
    sub = 6

    def poly(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
        t = np.linspace(0, 1, sub, endpoint=False)
        edge = np.concatenate(
            [
                np.stack([x0 + (x1 - x0) * t, np.full(sub, y0)], 1),
                np.stack([np.full(sub, x1), y0 + (y1 - y0) * t], 1),
                np.stack([x1 - (x1 - x0) * t, np.full(sub, y1)], 1),
                np.stack([np.full(sub, x0), y1 - (y1 - y0) * t], 1),
            ]
        )
        return np.hstack([edge, np.zeros((edge.shape[0], 1))])

    x0, y0, x1, y1 = board.extent
    sq = board.square
    polys = [poly(x0, y0, x1, y1)]
    blacks = []
    for i in range(-1, board.cols):
        for j in range(-1, board.rows):
            if (i + j) % 2 == 0:
                blacks.append(poly(i * sq, j * sq, (i + 1) * sq, (j + 1) * sq))
    allp = np.concatenate(polys + blacks)
    uv = cv2.projectPoints(allp, rvec, tvec, Ks, intr.D)[0].reshape(-1, 2)
    n = polys[0].shape[0]
    shift = 4
    to_int = (uv * (1 << shift)).round().astype(np.int32)
    white = float(rng.uniform(190, 230))
    black = float(rng.uniform(20, 45))
    cv2.fillPoly(big, [to_int[:n]], white, lineType=cv2.LINE_8, shift=shift)
    cv2.fillPoly(
        big,
        [to_int[n + k * n : n + (k + 1) * n] for k in range(len(blacks))],
        black,
        lineType=cv2.LINE_8,
        shift=shift,
    )
    out = cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA)
    if blur_sigma > 0:
        out = cv2.GaussianBlur(out, (0, 0), blur_sigma)
    out = out + rng.normal(0.0, noise_sigma, out.shape).astype(np.float32)
    gray = np.clip(out, 0, 255).astype(np.uint8)
    return cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)


def board_corners_visible(
    board: BoardSpec, cam_T_board: Pose3, intr: CameraIntrinsics, margin: float = 25.0
) -> bool:
    """The whole board outline projects inside the image, in front of the camera."""
    import cv2

    x0, y0, x1, y1 = board.extent
    pts = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], dtype=float)
    pc = cam_T_board.transform_points(pts)
    if np.any(pc[:, 2] < 0.2):
        return False
    uv = cv2.projectPoints(pts, cv2.Rodrigues(cam_T_board.R)[0], cam_T_board.t, intr.K, intr.D)[
        0
    ].reshape(-1, 2)
    return bool(
        np.all(
            (uv[:, 0] > margin)
            & (uv[:, 0] < intr.width - margin)
            & (uv[:, 1] > margin)
            & (uv[:, 1] < intr.height - margin)
        )
    )


# --------------------------------------------------------------------------- camera


def camera_dataset(
    seed: int,
    n_images: int = 16,
    intr: CameraIntrinsics | None = None,
    board: BoardSpec = CAMERA_BOARD,
) -> CameraDataset:
    """Board poses spread over the image and tilted in every direction (Bouguet's advice)."""
    rng = np.random.default_rng(seed)
    intr = intr or default_intrinsics()
    x0, y0, x1, y1 = board.extent
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    images, names, poses = [], [], []
    tries = 0
    while len(images) < n_images:
        tries += 1
        if tries > 5000:
            raise RuntimeError("could not place the board in view")
        dist = rng.uniform(0.55, 1.3)
        u = rng.uniform(0.15, 0.85) * intr.width
        v = rng.uniform(0.15, 0.85) * intr.height
        ray = np.linalg.solve(intr.K, [u, v, 1.0])
        ang = np.deg2rad(rng.uniform(-40, 40, 3) * np.array([1.0, 1.0, 0.75]))
        R = rpy_to_matrix(*ang)
        t = ray / np.linalg.norm(ray) * dist - R @ centre
        pose = Pose3(R, t)
        if not board_corners_visible(board, pose, intr):
            continue
        images.append(render_board(board, pose, intr, rng))
        names.append(f"img_{len(images) - 1:03d}.png")
        poses.append(pose.as_xyzrpy())
    truth = {"intrinsics": intr.to_dict(), "board_poses": np.array(poses)}
    return CameraDataset(board, (intr.width, intr.height), images, names, truth)


# --------------------------------------------------------------------------- laser–camera


def _room(rng: np.random.Generator, half_width: float = 4.0, depth: float = 7.0) -> Scene:
    sc = Scene()
    sc.add_box((depth, 0.0, 1.5), (0.2, 2 * half_width, 3.0), kind="wall", owner="wall")
    sc.add_box((depth / 2, half_width, 1.5), (depth, 0.2, 3.0), kind="wall", owner="wall")
    sc.add_box((depth / 2, -half_width, 1.5), (depth, 0.2, 3.0), kind="wall", owner="wall")
    for k in range(4):
        sc.add_box(
            (rng.uniform(3.8, depth - 0.8), rng.uniform(-half_width + 0.6, half_width - 0.6), 0.4),
            (0.6, 0.6, 0.8),
            yaw=rng.uniform(-1, 1),
            kind="box",
            owner=f"box{k}",
        )
    return sc


def _board_hits(
    board: BoardSpec, world_T_board: Pose3, origin: np.ndarray, dirs: np.ndarray
) -> np.ndarray:
    """Range along each ray to the board's front face (NaN = miss)."""
    n = world_T_board.R[:, 2]
    den = dirs @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        s = ((world_T_board.t - origin) @ n) / den
    p = origin + s[..., None] * dirs
    q = (p - world_T_board.t) @ world_T_board.R
    x0, y0, x1, y1 = board.extent
    inside = (q[..., 0] >= x0) & (q[..., 0] <= x1) & (q[..., 1] >= y0) & (q[..., 1] <= y1)
    return np.where(inside & (s > 0) & np.isfinite(s), s, np.nan)


def scan_with_board(
    scene: Scene,
    board: BoardSpec,
    world_T_board: Pose3,
    world_T_laser: Pose3,
    model: LaserModel,
    rng: np.random.Generator,
) -> tuple[LaserScan, np.ndarray]:
    """Background scan from ``simulate_scan`` with the (arbitrarily oriented) board cut in with
    the same noise model; returns the scan and the mask of beams whose centre ray hit it."""
    scan = simulate_scan(scene, world_T_laser, model, rng)
    nb = model.n_beams
    bearing = np.linspace(model.start_angle, model.end_angle, nb)
    bearing = bearing + rng.normal(0.0, np.deg2rad(model.bearing_sigma_deg), nb)
    h = np.deg2rad(model.divergence_deg) / 2
    sub = np.stack([bearing, bearing - h, bearing + h], axis=1)
    local = np.stack([np.cos(sub), np.sin(sub), np.zeros_like(sub)], axis=-1)
    dirs = local @ world_T_laser.R.T
    r = _board_hits(board, world_T_board, world_T_laser.t, dirs)
    centre = r[:, 0]
    nhit = np.isfinite(r).sum(axis=1)
    bg = scan.ranges
    closer = np.isfinite(centre) & (~np.isfinite(bg) | (centre < bg + 0.05))
    edge = closer & (nhit < 3)
    blend = edge & (rng.random(nb) < model.mixed_pixel) & np.isfinite(bg)
    rng_board = centre + rng.normal(0.0, model.range_sigma, nb)
    rng_board = np.where(blend, 0.5 * (centre + np.where(np.isfinite(bg), bg, centre)), rng_board)
    if model.range_quantum > 0:
        rng_board = np.round(rng_board / model.range_quantum) * model.range_quantum
    ranges = np.where(closer, rng_board, bg)
    ranges[closer & (rng.random(nb) < model.dropout)] = np.nan
    scan.ranges = ranges
    return scan, closer & ~edge


def laser_camera_dataset(
    seed: int,
    n_pairs: int = 16,
    intr: CameraIntrinsics | None = None,
    board: BoardSpec = LASER_BOARD,
    rig: Rig | None = None,
    laser: str = "sick_s3000",
) -> LaserCameraDataset:
    """Board held 1.2–3 m ahead, crossing the scan plane, yawed/pitched/rolled at random.
    The vehicle stands at the world origin, so world = vehicle frame."""
    rng = np.random.default_rng(seed)
    if rig is None:  # every seed mounts the camera a little differently
        base = Rig().camera_xyzrpy
        jitter = rng.normal(0, 1, 6) * np.array([0.01, 0.01, 0.01, *np.deg2rad([1.0, 1.0, 1.0])])
        rig = Rig(camera_xyzrpy=base + jitter)
    intr = intr or rig.intrinsics
    known = perturbed_intrinsics(intr, rng)  # what a previous camera calibration delivered
    model = laser_model(laser)
    scene = _room(rng)
    w_T_cam = rig.vehicle_T_camera
    w_T_laser = rig.vehicle_T_laser
    z_plane = float(w_T_laser.t[2])
    x0, y0, x1, y1 = board.extent
    images, scans, names, beams, poses = [], [], [], [], []
    tries = 0
    while len(images) < n_pairs:
        tries += 1
        if tries > 5000:
            raise RuntimeError("could not place the board in view of both sensors")
        yaw, pitch, roll = (
            np.deg2rad(rng.uniform(-40, 40)),
            np.deg2rad(rng.uniform(-30, 30)),
            np.deg2rad(rng.uniform(-20, 20)),
        )
        R = rpy_to_matrix(roll, pitch, yaw) @ BODY_R_OPTICAL
        d = rng.uniform(1.2, 2.8)
        lat = rng.uniform(-0.3, 0.3) * d
        # choose where (in board coordinates) the scan plane crosses the board's vertical axis
        frac = rng.uniform(0.55, 0.85)  # fraction from the top edge (board y points down)
        yb = y0 + frac * (y1 - y0)
        xb = rng.uniform(x0 + 0.3 * (x1 - x0), x1 - 0.3 * (x1 - x0))
        anchor = np.array([d, lat, z_plane])
        t = anchor - R @ np.array([xb, yb, 0.0])
        w_T_board = Pose3(R, t)
        cam_T_board = w_T_cam.inverse().compose(w_T_board)
        if not board_corners_visible(board, cam_T_board, intr, margin=15.0):
            continue
        if cam_T_board.R[:, 2] @ (cam_T_board.t / np.linalg.norm(cam_T_board.t)) < 0.35:
            continue  # board seen too obliquely for reliable corners
        scan, on_board = scan_with_board(scene, board, w_T_board, w_T_laser, model, rng)
        if on_board.sum() < 25:
            continue
        img = render_board(board, cam_T_board, intr, rng)
        k = len(images)
        images.append(img)
        scans.append(scan)
        names.append(f"pair_{k:03d}")
        beams.append(None)
        poses.append(cam_T_board.as_xyzrpy())
    truth = {
        "laser_T_camera": rig.laser_T_camera.as_xyzrpy(),
        "camera_T_board": np.array(poses),
        "intrinsics": intr.to_dict(),
    }
    spec = LaserSpec(model.name, model.range_sigma, model.bearing_sigma_deg)
    # the mounting drawing, before calibration: nominal rig, off by a couple of cm / degrees
    guess = Rig().laser_T_camera.as_xyzrpy()
    return LaserCameraDataset(board, known, spec, images, scans, names, beams, guess, truth)


def perturbed_intrinsics(intr: CameraIntrinsics, rng: np.random.Generator) -> CameraIntrinsics:
    """Intrinsics off the truth by their own stated σ (a calibration is never exact)."""
    from dataclasses import replace

    K = intr.K.copy()
    D = intr.D.copy()
    if intr.K_std is not None:
        K = K + rng.normal(0, 1, (3, 3)) * intr.K_std
    if intr.D_std is not None:
        D = D + rng.normal(0, 1, D.shape) * intr.D_std
    return replace(intr, K=K, D=D)


# --------------------------------------------------------------------------- vehicle–laser


def warehouse_scene(rng: np.random.Generator) -> Scene:
    """A 14 × 10 m bay: walls, rack uprights, pallets and boxes at laser height."""
    sc = Scene()
    for c, s in (
        ((6.0, 5.0, 1.5), (14.0, 0.2, 3.0)),
        ((6.0, -5.0, 1.5), (14.0, 0.2, 3.0)),
        ((-1.0, 0.0, 1.5), (0.2, 10.0, 3.0)),
        ((13.0, 0.0, 1.5), (0.2, 10.0, 3.0)),
    ):
        sc.add_box(c, s, kind="wall", owner="wall")
    for x in np.arange(1.0, 12.0, 2.7):  # rack uprights along both long walls
        for y in (4.2, -4.2):
            sc.add_box((x, y, 1.5), (0.1, 0.1, 3.0), kind="rack", owner="rack")
    for k in range(5):
        pose = Pose2(rng.uniform(6.5, 11.5), rng.uniform(-3.0, 3.0), rng.uniform(-np.pi, np.pi))
        sc.add_pallet(PalletInstance(f"p{k}", pose, loaded=bool(k % 2)), rng)
    for k in range(6):
        sc.add_box(
            (rng.uniform(0.0, 12.0), rng.choice([-1, 1]) * rng.uniform(3.0, 3.8), 0.5),
            (rng.uniform(0.4, 1.0), rng.uniform(0.4, 1.0), 1.0),
            yaw=rng.uniform(-1, 1),
            kind="box",
            owner=f"box{k}",
        )
    return sc


def default_path() -> list[Pose2]:
    """Stops of the default calibration run: a loop with turns both ways and spins on the spot,
    since the mounting offset is only observable through rotations."""
    pts = [
        (0.0, 0.0, 0.0),
        (0.0, 0.0, 0.8),
        (1.0, 0.5, 0.3),
        (2.0, 0.5, -0.6),
        (2.5, -0.5, -1.6),
        (2.5, -0.5, 0.5),
        (3.5, 0.0, 1.2),
        (3.5, 1.2, 2.4),
        (2.5, 1.5, 3.1),
        (1.5, 1.2, -2.6),
        (1.5, 1.2, -1.2),
        (1.0, -0.3, -2.4),
        (0.0, -0.8, 2.8),
        (-0.2, 0.3, 1.3),
        (0.5, 0.8, 0.0),
        (0.5, 0.8, -1.5),
    ]
    return [Pose2(*p) for p in pts]


def vehicle_laser_dataset(
    seed: int,
    path: list[Pose2] | None = None,
    laser: str = "sick_s3000",
    odometry: OdometryModel | None = None,
    mount_sigma: tuple[float, float, float] = (0.03, 0.03, np.deg2rad(1.5)),
    start: Pose2 = Pose2(3.0, 0.0, 0.0),
) -> VehicleLaserDataset:
    """The true laser mounting is the rig's nominal one moved by ``mount_sigma`` (the thing
    the calibration must find); the vehicle drives ``path`` (relative to ``start``)."""
    rng = np.random.default_rng(seed)
    rig = Rig()
    model = laser_model(laser)
    odo = odometry or OdometryModel()
    scene = warehouse_scene(rng)
    nominal = rig.vehicle_T_laser
    truth_xyt = np.array([nominal.t[0], nominal.t[1], 0.0]) + rng.normal(0, 1, 3) * np.array(
        mount_sigma
    )
    v_T_l = Pose3.from_xyzrpy([truth_xyt[0], truth_xyt[1], nominal.t[2], 0.0, 0.0, truth_xyt[2]])
    path = path or default_path()
    world_path = [start.compose(p) for p in path]
    drive = simulate_drive(world_path, rng, odo)
    # the odometry frame starts at the first stop: report poses relative to it
    w0 = Pose2.from_array(drive.odom_poses[0])
    stops_true = drive.true_poses[drive.stop_index]
    scans = []
    for k, p in enumerate(stops_true):
        w_T_l = Pose3.from_pose2(Pose2.from_array(p)).compose(v_T_l)
        scans.append(simulate_scan(scene, w_T_l, model, rng, t_ns=int(k * 1e9)))
    odom_stops = np.array(
        [w0.between(Pose2.from_array(p)).as_array() for p in drive.odom_poses[drive.stop_index]]
    )
    rel_true = np.array(
        [
            Pose2.from_array(stops_true[0]).between(Pose2.from_array(p)).as_array()
            for p in stops_true
        ]
    )
    truth = {
        "vehicle_T_laser": truth_xyt,
        "vehicle_stops": rel_true,
        "wheel_params": drive.true_params,
    }
    spec = LaserSpec(model.name, model.range_sigma, model.bearing_sigma_deg)
    return VehicleLaserDataset(
        spec,
        "odometry",
        odom_stops,
        scans,
        drive.stop_index,
        drive.ticks,
        odo,
        laser_z=float(nominal.t[2]),
        truth=truth,
    )
