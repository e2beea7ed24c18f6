"""`forksight serve sim-agv`: a simulated AGV on the bus.

A sensor thread publishes odometry, laser scans (ring/drop QoS) and — at each pick station —
one camera image taken together with a scan at the same instant (thesis §5.4: the request
triggers the acquisition). The mission loop drives to pallet stations of a shared warehouse
row, stops, waits until its image has been elaborated, asks the gateway for a pick decision
over HTTP and reports the outcome computed from ground truth (fork tines vs the real
pallet's blocks, exact rectangle overlap)."""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Any

import cv2
import httpx
import numpy as np

from forksight.bus import codec
from forksight.bus.qos import Inbox, sensor_publisher, subscribe
from forksight.bus.runner import Alive, Service
from forksight.geometry import Pose2, wrap_angle
from forksight.messages import CameraImage, Odometry, PickDecision, Timestamp
from forksight.profiles import fork_profile, pallet_profile
from forksight.sim.laser import laser_model, simulate_scan
from forksight.sim.rig import Rig
from forksight.sim.scene import PalletInstance, Scene

log = logging.getLogger("forksight.sim-agv")

ROW_X = 8.0  # fork faces of the pallet row
PITCH_Y = 3.0  # pallet spacing along the row
N_PALLETS = 6


def fleet_world(seed: int, n_pallets: int = N_PALLETS) -> Scene:
    """The warehouse row every simulated AGV of a site shares (same seed → same world), so
    the gateway's map sees the same pallet from several AGVs."""
    rng = np.random.default_rng([seed, 7])
    s = Scene(bounds=(-2.0, -3.0, ROW_X + 4.0, PITCH_Y * n_pallets), seed=seed)
    for j in range(n_pallets):
        yaw = float(rng.uniform(-np.deg2rad(4), np.deg2rad(4)))
        s.add_pallet(
            PalletInstance(
                f"P{j:02d}",
                Pose2(ROW_X, PITCH_Y * j, yaw),
                loaded=bool(rng.random() < 0.5),
                worn=float(rng.uniform(0, 0.5)),
            ),
            rng,
        )
    s.add_box(
        (ROW_X + 2.2, PITCH_Y * (n_pallets - 1) / 2, 1.5),
        (0.2, PITCH_Y * n_pallets + 4, 3.0),
        0.0,
        "wall",
        "wall",
    )
    for j in range(n_pallets - 1):  # distractor boxes between pallets
        s.add_box(
            (ROW_X + 0.4, PITCH_Y * (j + 0.5), 0.3),
            (0.6, 0.5, 0.6),
            float(rng.uniform(-0.5, 0.5)),
            "box",
            f"box{j}",
        )
    return s


def station(scene: Scene, j: int, rng: np.random.Generator) -> Pose2:
    """A stop in front of pallet j: 2–3.5 m from the face, ±0.2 m, ±8° (the thesis's
    identification envelope)."""
    p = scene.pallets[j].pose
    d = rng.uniform(2.0, 3.5)
    lat = rng.uniform(-0.2, 0.2)
    yaw = p.theta + rng.uniform(-np.deg2rad(8), np.deg2rad(8))
    x = p.x - d * math.cos(p.theta) - lat * math.sin(p.theta)
    y = p.y - d * math.sin(p.theta) + lat * math.cos(p.theta)
    return Pose2(x, y, float(wrap_angle(yaw)))


def _rect(cx: float, cy: float, th: float, length: float, width: float) -> np.ndarray:
    """Corners of a rectangle whose rear-centre is (cx, cy), extending along heading th."""
    c, s = math.cos(th), math.sin(th)
    local = np.array([[0, -width / 2], [length, -width / 2], [length, width / 2], [0, width / 2]])
    return local @ np.array([[c, s], [-s, c]]) + [cx, cy]


def _overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test for two convex quadrilaterals."""
    for poly in (a, b):
        for i in range(4):
            e = poly[(i + 1) % 4] - poly[i]
            n = np.array([-e[1], e[0]])
            pa, pb = a @ n, b @ n
            if pa.max() < pb.min() - 1e-12 or pb.max() < pa.min() - 1e-12:
                return False
    return True


def pick_outcome(
    scene: Scene, vehicle: Pose2, d: PickDecision, fork: str = "default"
) -> tuple[str, str]:
    """Ground truth of a PICK: the forks travel along the reference pose's axis; impact if a
    tine overlaps a block of the real pallet, no_pallet_found if no real pallet is there."""
    if d.reference_pose is None:
        return "aborted", "PICK without a reference pose"
    ref = vehicle.compose(Pose2.from_array(d.reference_pose))
    fp = fork_profile(fork)
    best = None
    for p in scene.pallets:
        loc = p.pose.inverse().compose(ref)  # reference in the real pallet frame
        # lateral position where the fork axis crosses the face (x = 0)
        if abs(math.cos(loc.theta)) < 0.3:
            continue
        y0 = loc.y - loc.x * math.tan(loc.theta)
        if best is None or abs(y0) < abs(best[1]):
            best = (p, y0, loc)
    if best is None or abs(best[1]) > 0.35 or abs(best[2].theta) > np.deg2rad(20):
        return "no_pallet_found", "no pallet where the decision said"
    p, y0, loc = best
    prof = pallet_profile(p.profile)
    depth = min(fp.tine_length, prof.depth)
    th = loc.theta
    root_x = depth - fp.tine_length  # fork root this far before the face when fully inserted
    root_y = y0 + root_x * math.tan(th)
    blocks = prof.block_footprints()
    for side in (-1.0, 1.0):
        oy = side * fp.interaxis / 2
        tx, ty = root_x - oy * math.sin(th), root_y + oy * math.cos(th)
        tine = _rect(tx, ty, th, fp.tine_length, fp.tine_width)
        for x0, y0b, x1, y1 in blocks:
            box = np.array([[x0, y0b], [x1, y0b], [x1, y1], [x0, y1]])
            if _overlap(tine, box):
                return "impact", f"tine {'left' if side > 0 else 'right'} hits a block of {p.id}"
    return "picked", f"{p.id} picked (face offset {y0 * 100:.1f} cm, {math.degrees(th):.1f}°)"


@dataclass
class Motion:
    pose: Pose2
    v: float = 0.0
    omega: float = 0.0


class Sensors:
    """Publishes odometry and scans from the current motion state in its own thread."""

    def __init__(self, svc: Service, scene: Scene, cfg: dict[str, Any], rng: np.random.Generator):
        self.svc, self.scene, self.rng = svc, scene, rng
        sc = cfg["sim"]
        self.rig = Rig()
        self.model = laser_model(sc["laser_model"])
        self.laser_dt = 1.0 / float(sc["laser_hz"])
        self.odom_dt = 1.0 / float(sc["odom_hz"])
        self.state = Motion(Pose2())
        self.lock = threading.Lock()
        k = svc.keys
        self.pub_scan = svc.keep(
            sensor_publisher(svc.session, k.scan, codec.json_encoding(codec.SCAN_SCHEMA))
        )
        self.pub_odom = svc.keep(sensor_publisher(svc.session, k.odom))
        self.pub_img = svc.keep(sensor_publisher(svc.session, k.image))
        self.sigma = np.array([0.01, 0.01, np.deg2rad(0.2)])  # localisation σ reported
        self.scans = 0
        self.alive: Any = ()
        self.rng_lock = threading.Lock()  # numpy Generators are not thread-safe
        self.img_rng = np.random.default_rng(rng.integers(2**63))

    def set(self, m: Motion) -> None:
        with self.lock:
            self.state = m

    def get(self) -> Motion:
        with self.lock:
            return self.state

    def odom(self, t_ns: int) -> None:
        m = self.get()
        with self.rng_lock:
            noisy = m.pose.as_array() + self.rng.normal(0, self.sigma)
        o = Odometry(
            agv=self.svc.cfg["agv"],
            timestamp=Timestamp.from_ns(t_ns),
            pose=tuple(noisy),
            covariance=np.diag(self.sigma**2).tolist(),
            v=m.v,
            omega=m.omega,
            publish_time=Timestamp.now(),
        )
        data, enc = codec.encode_model(o)
        self.pub_odom.put(data, encoding=enc)

    def scan(self, t_ns: int):
        m = self.get()
        c, s = math.cos(m.pose.theta), math.sin(m.pose.theta)
        vel = (m.v * c, m.v * s, m.omega)
        with self.rng_lock:
            sc = simulate_scan(
                self.scene,
                self.rig.world_T_laser(m.pose),
                self.model,
                self.rng,
                t_ns=t_ns,
                velocity=vel,
                agv=self.svc.cfg["agv"],
            )
        data, enc = codec.encode_scan(sc)
        self.pub_scan.put(data, encoding=enc)
        self.scans += 1
        return sc

    def image(self, t_ns: int) -> str | None:
        """Render and publish one image taken at t_ns (slow: seconds). Returns its id."""
        try:
            from forksight.sim.camera import render_image
        except ImportError as exc:
            log.warning("no camera renderer (%s): image skipped", exc)
            return None
        m = self.get()
        res = render_image(
            self.scene, self.rig.world_T_camera(m.pose), self.rig.intrinsics, self.img_rng
        )
        ok, buf = cv2.imencode(".png", res.image)
        if not ok:
            return None
        h, w = res.image.shape[:2]
        meta = CameraImage(
            agv=self.svc.cfg["agv"],
            timestamp=Timestamp.from_ns(t_ns),
            width=w,
            height=h,
            format="png",
            publish_time=Timestamp.now(),
        )
        data, enc, att = codec.encode_image(meta, buf.tobytes())
        self.pub_img.put(data, encoding=enc, attachment=att)
        return meta.id

    def loop(self) -> None:
        next_scan = next_odom = time.monotonic()
        while not self.svc.stop.is_set():
            now = time.monotonic()
            if now >= next_odom:
                self.odom(time.time_ns())
                next_odom += self.odom_dt
            if now >= next_scan:
                self.scan(time.time_ns())
                next_scan += self.laser_dt
                if next_scan < time.monotonic():  # overloaded: skip, do not pile up
                    next_scan = time.monotonic() + self.laser_dt
            time.sleep(max(0.0, min(next_odom, next_scan) - time.monotonic()))


def drive(
    sensors: Sensors, goal: Pose2, speed: float, stop: threading.Event, dt: float = 0.05
) -> None:
    """Straight-line drive with a turn on the spot (simulated kinematics, published live)."""
    start = sensors.get().pose
    dist = math.hypot(goal.x - start.x, goal.y - start.y)
    dth = float(wrap_angle(goal.theta - start.theta))
    dur = max(dist / speed, abs(dth) / 0.8, dt)
    t0 = time.monotonic()
    while not stop.is_set():
        f = min(1.0, (time.monotonic() - t0) / dur)
        pose = Pose2(
            start.x + f * (goal.x - start.x),
            start.y + f * (goal.y - start.y),
            float(wrap_angle(start.theta + f * dth)),
        )
        if f >= 1.0:
            sensors.set(Motion(goal))
            return
        sensors.set(Motion(pose, dist / dur, dth / dur))
        time.sleep(dt)


def run(cfg: dict[str, Any]) -> None:
    sc = cfg["sim"]
    agv = cfg["agv"]
    idx = sum(ord(c) for c in agv)
    scene = fleet_world(int(sc["seed"]))
    rng = np.random.default_rng([int(sc["seed"]), idx])
    with Service("sim-agv", cfg) as svc:
        sensors = Sensors(svc, scene, cfg, rng)
        logging.getLogger("httpx").setLevel(logging.WARNING)
        fused = Inbox(ring=False)
        svc.keep(subscribe(svc.session, svc.keys.ident_fused, fused))
        sensors.alive = svc.keep(Alive(svc.session, f"{svc.keys.prefix}/alive/*"))
        start = sc.get("start_pose")
        first = Pose2.from_array(start) if start else station(scene, idx % len(scene.pallets), rng)
        sensors.set(Motion(first))
        t = threading.Thread(target=sensors.loop, daemon=True, name="sensors")
        t.start()
        try:
            if sc["mission"]:
                mission(svc, sensors, scene, fused, cfg, rng, idx)
            else:
                svc.stop.wait()
        finally:
            svc.stop.set()
            t.join(5)


def _wait_elaborated(
    fused: Inbox, image_id: str | None, stop: threading.Event, timeout: float
) -> bool:
    if image_id is None:
        return False
    end = time.monotonic() + timeout
    while not stop.is_set() and time.monotonic() < end:
        m = fused.get(timeout=0.1)
        if m is not None and codec.decode_model(m.payload, codec.FusedBatch).image_id == image_id:
            return True
    return False


def mission(
    svc: Service,
    sensors: Sensors,
    scene: Scene,
    fused: Inbox,
    cfg: dict[str, Any],
    rng: np.random.Generator,
    idx: int,
) -> None:
    sc = cfg["sim"]
    url = sc["gateway_url"].rstrip("/")
    agv = cfg["agv"]
    j = idx % len(scene.pallets)
    with httpx.Client(timeout=10.0) as http:
        while not svc.stop.is_set():
            drive(sensors, station(scene, j, rng), float(sc["speed"]), svc.stop)
            for attempt in range(3):
                if svc.stop.wait(float(sc["settle_s"])):
                    return
                t_img = time.time_ns()
                sensors.scan(t_img)  # scan and image of the same instant
                camera_up = svc.keys.alive("camera") in sensors.alive
                image_id = sensors.image(t_img) if sc["camera"] and camera_up else None
                fused.drain()
                if not _wait_elaborated(fused, image_id, svc.stop, 15.0) and image_id:
                    log.warning("image %s not elaborated in time", image_id)
                try:
                    r = http.post(f"{url}/api/v1/agvs/{agv}/pick-requests", json={})
                except httpx.HTTPError as exc:
                    log.warning("gateway unreachable: %s", exc)
                    break
                if r.status_code != 200:
                    log.warning("pick request → %s %s", r.status_code, r.text[:200])
                    break
                d = PickDecision.model_validate(r.json())
                log.info(
                    "pallet %s attempt %d: %s p=%s %s",
                    scene.pallets[j].id,
                    attempt,
                    d.decision.value,
                    d.p_safe,
                    "; ".join(d.reasons)[:120],
                )
                if d.decision.value == "APPROACH" and d.standoff_pose is not None and attempt < 2:
                    goal = sensors.get().pose.compose(Pose2.from_array(d.standoff_pose))
                    drive(sensors, goal, 0.5 * float(sc["speed"]), svc.stop)
                    continue
                if d.decision.value == "PICK":
                    result, detail = pick_outcome(scene, sensors.get().pose, d)
                else:
                    result, detail = "aborted", f"{d.decision.value}: " + "; ".join(d.reasons)[:300]
                try:
                    http.post(
                        f"{url}/api/v1/agvs/{agv}/outcomes",
                        json={"decision_id": d.id, "result": result, "detail": detail},
                    )
                except httpx.HTTPError as exc:
                    log.warning("outcome not reported: %s", exc)
                break
            j = (j + 1) % len(scene.pallets)
