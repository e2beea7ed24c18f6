"""`forksight serve camera`: images → CameraIdentifier.identify → …/ident/camera.

Keeps the frames taken while the vehicle stands still (odometry, like the laser service's
scan window): a dark frame is identified on the mean of the last ``burst_frames`` of them
(services/camera/burst.py), every other frame alone.
"""

from __future__ import annotations

import logging
from typing import Any

import cv2
import numpy as np

from forksight.bus import codec
from forksight.bus.common import need, put_model, with_agv
from forksight.bus.qos import Inbox, reliable_publisher, subscribe
from forksight.bus.runner import Service
from forksight.messages import Odometry, Timestamp

log = logging.getLogger("forksight.camera")


def decode_bgr(meta, data: bytes) -> np.ndarray:
    if meta.format == "raw_bgr8":
        return np.frombuffer(data, np.uint8).reshape(meta.height, meta.width, 3)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"image {meta.id}: cannot decode {meta.format}")
    return img


def run(cfg: dict[str, Any]) -> None:
    cls = need("services.camera.identifier", "CameraIdentifier")
    load_yaml = need("services.camera.cli", "load_camera_config")
    default_yaml = need("services.camera.cli", "DEFAULT_CAMERA_YAML")
    # the detector settings the model was calibrated with (denoising, backlight filter …)
    _, det = load_yaml(cfg["camera"].get("yaml") or default_yaml)
    ident = cls.load(cfg["camera"].get("model"), det)
    burst = need("services.camera.burst", "identify_window")
    window = need("services.camera.burst", "FrameWindow")(
        det.burst_frames, float(cfg["camera"].get("window_s", 1.6)))
    with Service("camera", cfg) as svc:
        k = svc.keys
        # a burst needs every frame of the window, not only the newest
        inbox = Inbox(size=max(1, det.burst_frames), ring=True)
        odom_in = Inbox(size=1, ring=True)
        svc.keep(subscribe(svc.session, k.image, inbox))
        svc.keep(subscribe(svc.session, k.odom, odom_in))
        pub = svc.keep(reliable_publisher(svc.session, k.ident_camera))
        moving = False
        while not svc.stop.is_set():
            o = odom_in.drain()
            if o:
                moving = codec.decode_model(o[-1].payload, Odometry).moving
            m = inbox.get(timeout=0.2)
            if m is None:
                continue
            error, items, n = None, [], 1
            try:
                meta = codec.decode_image(m.attachment or b"")
            except Exception as exc:  # noqa: BLE001
                log.warning("image without valid metadata: %s", exc)
                continue
            try:
                img = decode_bgr(meta, m.payload)
                frames = window.push(meta.timestamp.ns, img, moving)
                out, _, n = burst(ident, frames, image_id=meta.id, agv=cfg["agv"],
                                  timestamp=meta.timestamp)
                items = with_agv([d for d, _ in out], cfg["agv"])
                if n > 1:
                    log.debug("image %s: dark, identified on a %d-frame burst", meta.id, n)
            except Exception as exc:  # noqa: BLE001
                error = f"{type(exc).__name__}: {exc}"
                log.warning("identify failed: %s", error)
            put_model(
                pub,
                codec.CameraIdentBatch(
                    agv=cfg["agv"],
                    timestamp=meta.timestamp,
                    publish_time=Timestamp.now(),
                    image_id=meta.id,
                    items=items,
                    error=error,
                    frames=n,
                ),
            )
