"""`forksight serve fusion`: pairs each laser batch with the camera batch nearest in time
(thesis §5.4; the fusion module compensates the residual δt with odometry and refuses when
it is too large) and publishes …/ident/fused. A laser batch with no camera batch near it
is published after ``fusion.wait_camera_s`` with the camera missing (never confirmed)."""

from __future__ import annotations

import collections
import logging
import time
from typing import Any

from forksight.bus import codec
from forksight.bus.common import calibration, need, put_model, with_agv
from forksight.bus.qos import Inbox, reliable_publisher, subscribe
from forksight.bus.runner import Service
from forksight.messages import Odometry, Timestamp

log = logging.getLogger("forksight.fusion")


def run(cfg: dict[str, Any]) -> None:
    fuse = need("services.fusion.fuse", "fuse")
    fcfg_cls = need("services.fusion.fuse", "FusionConfig")
    fc = cfg["fusion"]
    fconf = fcfg_cls(**(fc.get("config") or {}))
    max_dt_ns = int(float(fconf.max_dt_s) * 1e9)
    wait_ns = int(float(fc.get("wait_camera_s", 0.6)) * 1e9)
    cal = calibration(cfg)
    with Service("fusion", cfg) as svc:
        k = svc.keys
        inbox = Inbox(ring=False)
        odom_in = Inbox(size=50, ring=True)
        svc.keep(subscribe(svc.session, k.ident_laser, inbox))
        svc.keep(subscribe(svc.session, k.ident_camera, inbox))
        svc.keep(subscribe(svc.session, k.odom, odom_in))
        pub = svc.keep(reliable_publisher(svc.session, k.ident_fused))
        pending: collections.deque[tuple[codec.LaserIdentBatch, int]] = collections.deque(maxlen=20)
        cams: collections.deque[codec.CameraIdentBatch] = collections.deque(maxlen=10)
        history: collections.deque[codec.LaserIdentBatch] = collections.deque(maxlen=50)
        odoms: collections.deque[Odometry] = collections.deque(maxlen=100)

        def odom_near(t_ns: int) -> Odometry | None:
            return min(odoms, key=lambda o: abs(o.t_ns - t_ns)) if odoms else None

        def emit(lb: codec.LaserIdentBatch, cb: codec.CameraIdentBatch | None) -> None:
            error = lb.error
            items: list = []
            try:
                if lb.items:
                    items = fuse(
                        lb.items,
                        [c for c in cb.items if c.accepted] if cb else [],
                        cal,
                        laser_t_ns=lb.t_ns,
                        camera_t_ns=cb.t_ns if cb else None,
                        odometry=odom_near(lb.t_ns),
                        config=fconf,
                    )
                    items = with_agv(items, cfg["agv"])
            except Exception as exc:  # noqa: BLE001
                error = f"{type(exc).__name__}: {exc}"
                log.warning("fuse failed: %s", error)
            put_model(
                pub,
                codec.FusedBatch(
                    agv=cfg["agv"],
                    timestamp=lb.timestamp,
                    publish_time=Timestamp.now(),
                    laser_batch_id=lb.id,
                    camera_batch_id=cb.id if cb else None,
                    image_id=cb.image_id if cb else None,
                    items=items,
                    error=error,
                ),
            )

        while not svc.stop.is_set():
            for o in odom_in.drain():
                odoms.append(codec.decode_model(o.payload, Odometry))
            m = inbox.get(timeout=0.05)
            if m is not None:
                if m.key.endswith("/ident/laser"):
                    lb = codec.decode_model(m.payload, codec.LaserIdentBatch)
                    pending.append((lb, time.monotonic_ns()))
                    history.append(lb)
                else:
                    cb = codec.decode_model(m.payload, codec.CameraIdentBatch)
                    cams.append(cb)
                    # a slow camera: pair it with the laser batch of its instant even if that
                    # one was already published without camera evidence
                    waiting = {lb.id for lb, _ in pending}
                    near = [
                        lb
                        for lb in history
                        if abs(lb.t_ns - cb.t_ns) <= max_dt_ns and lb.id not in waiting
                    ]
                    if near:
                        emit(min(near, key=lambda lb: abs(lb.t_ns - cb.t_ns)), cb)
            now = time.monotonic_ns()
            keep: list[tuple[codec.LaserIdentBatch, int]] = []
            for lb, arrived in pending:
                near = [c for c in cams if abs(c.t_ns - lb.t_ns) <= max_dt_ns]
                if near:
                    emit(lb, min(near, key=lambda c: abs(c.t_ns - lb.t_ns)))
                elif now - arrived > wait_ns or any(c.t_ns > lb.t_ns + max_dt_ns for c in cams):
                    emit(lb, None)  # no camera image close enough in time
                else:
                    keep.append((lb, arrived))
            pending.clear()
            pending.extend(keep)
