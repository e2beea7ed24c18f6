"""MCAP record/replay of an AGV's bus traffic.

Each bus key gets a *native* channel (exactly what travelled, so replay is bit-faithful)
whose schema is a Foxglove well-known one where it exists — ``foxglove.LaserScan`` for scans
(no-return beams written as 0, which the scan reader maps back to NaN) and
``foxglove.CompressedImage`` for images — and the forksight JSON schema otherwise. Derived
channels make the file useful in Foxglove: ``foxglove.FrameTransform`` (world → vehicle) from
odometry and ``foxglove.SceneUpdate`` cubes for laser/fused identifications. Replay reads
native channels only.
"""

from __future__ import annotations

import base64
import json
import logging
import math
import signal
import threading
import time
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap.writer import Writer

from forksight.bus import codec
from forksight.bus.keys import Keys, parse
from forksight.bus.qos import Inbox, Msg, reliable_publisher, sensor_publisher
from forksight.bus.runner import Service
from forksight.errors import InputError
from forksight.messages import CameraImage, Timestamp

log = logging.getLogger("forksight.mcap")

_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_VEC3 = {"type": "object", "properties": {k: {"type": "number"} for k in "xyz"}}
_QUAT = {"type": "object", "properties": {k: {"type": "number"} for k in "xyzw"}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}
FOXGLOVE: dict[str, dict] = {
    "foxglove.LaserScan": {
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "pose": _POSE,
            "start_angle": {"type": "number"},
            "end_angle": {"type": "number"},
            "ranges": {"type": "array", "items": {"type": "number"}},
            "intensities": {"type": "array", "items": {"type": "number"}},
        },
    },
    "foxglove.CompressedImage": {
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "data": {"type": "string", "contentEncoding": "base64"},
            "format": {"type": "string"},
        },
    },
    "foxglove.FrameTransform": {
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "parent_frame_id": {"type": "string"},
            "child_frame_id": {"type": "string"},
            "translation": _VEC3,
            "rotation": _QUAT,
        },
    },
    "foxglove.SceneUpdate": {
        "type": "object",
        "properties": {"deletions": {"type": "array"}, "entities": {"type": "array"}},
    },
}


def _quat_yaw(yaw: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}


def _ts(ns: int) -> dict[str, int]:
    t = Timestamp.from_ns(ns)
    return {"sec": t.sec, "nsec": t.nsec}


class McapSink:
    """Native + derived channels, created on first use."""

    def __init__(self, path: Path) -> None:
        self._f = open(path, "wb")  # noqa: SIM115 — closed in close()
        self.w = Writer(self._f)
        self.w.start(profile="", library="forksight")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.count = 0

    def _schema(self, name: str) -> int:
        if name not in self._schemas:
            if name in FOXGLOVE:
                js = FOXGLOVE[name]
            else:
                js = codec.SCHEMAS[name].model_json_schema()
            self._schemas[name] = self.w.register_schema(
                name, "jsonschema", json.dumps(js).encode()
            )
        return self._schemas[name]

    def _channel(self, topic: str, schema: str, native: str = "") -> int:
        if topic not in self._channels:
            meta = {"key": native, "native": "1"} if native else {"native": "0"}
            self._channels[topic] = self.w.register_channel(
                topic, "json", self._schema(schema), meta
            )
        return self._channels[topic]

    def write(self, topic: str, schema: str, obj: Any, t_ns: int, native: str = "") -> None:
        ch = self._channel(topic, schema, native)
        now = time.time_ns()
        self.w.add_message(
            ch,
            log_time=now,
            publish_time=t_ns or now,
            data=json.dumps(obj, separators=(",", ":")).encode(),
        )
        self.count += 1

    def add(self, m: Msg) -> None:
        _, agv, suffix = parse(m.key)
        topic = "/" + m.key
        if suffix == "sensor/scan":
            d = json.loads(m.payload)
            d["ranges"] = [0.0 if r is None else r for r in d["ranges"]]
            self.write(topic, "foxglove.LaserScan", d, Timestamp(**d["timestamp"]).ns, m.key)
        elif suffix == "sensor/image":
            meta = codec.decode_image(m.attachment or b"")
            d = {
                "timestamp": meta.timestamp.model_dump(),
                "frame_id": meta.frame_id,
                "data": base64.b64encode(m.payload).decode(),
                "format": meta.format,
                "meta": meta.model_dump(mode="json"),
            }
            self.write(topic, "foxglove.CompressedImage", d, meta.t_ns, m.key)
        else:
            schema = codec.schema_of(m.encoding) or ""
            if schema not in codec.SCHEMAS:
                log.warning("skipping %s: unknown schema %r", m.key, m.encoding)
                return
            d = json.loads(m.payload)
            t_ns = Timestamp(**d["timestamp"]).ns
            self.write(topic, schema, d, t_ns, m.key)
            if suffix == "sensor/odom":
                x, y, th = d["pose"]
                self.write(
                    f"/tf/{agv}",
                    "foxglove.FrameTransform",
                    {
                        "timestamp": _ts(t_ns),
                        "parent_frame_id": "world",
                        "child_frame_id": f"{agv}/vehicle",
                        "translation": {"x": x, "y": y, "z": 0.0},
                        "rotation": _quat_yaw(th),
                    },
                    t_ns,
                )
            elif suffix in ("ident/laser", "ident/fused"):
                self.write(
                    f"/scene/{agv}/{suffix}", "foxglove.SceneUpdate", _scene(d, suffix, t_ns), t_ns
                )

    def close(self) -> None:
        self.w.finish()
        self._f.close()


def _scene(d: dict, suffix: str, t_ns: int) -> dict:
    ents = []
    for i, it in enumerate(d.get("items", [])):
        li = it["laser"] if suffix == "ident/fused" else it
        conf = it.get("confirmed", False) if suffix == "ident/fused" else False
        color = (
            {"r": 0.1, "g": 0.8, "b": 0.2, "a": 0.8}
            if conf
            else {"r": 1.0, "g": 0.2, "b": 0.1, "a": 0.6}
        )
        cx = li["x"] + 0.6 * math.cos(li["theta"])  # pallet centre: face + depth/2 along θ
        cy = li["y"] + 0.6 * math.sin(li["theta"])
        ents.append(
            {
                "timestamp": _ts(t_ns),
                "frame_id": "laser",
                "id": f"{suffix}/{i}",
                "lifetime": {"sec": 1, "nsec": 0},
                "frame_locked": False,
                "cubes": [
                    {
                        "pose": {
                            "position": {"x": cx, "y": cy, "z": 0.07},
                            "orientation": _quat_yaw(li["theta"]),
                        },
                        "size": {"x": 1.2, "y": 0.8, "z": 0.144},
                        "color": color,
                    }
                ],
            }
        )
    return {"deletions": [], "entities": ents}


def record(
    cfg: dict[str, Any],
    out: Path,
    duration: float | None = None,
    ready: threading.Event | None = None,
    stop: threading.Event | None = None,
) -> int:
    if out.suffix != ".mcap":
        raise InputError(f"{out}: the output file must end in .mcap")
    if not out.parent.exists():
        raise InputError(f"{out}: directory {out.parent} does not exist")
    sink = McapSink(out)
    with Service("recorder", cfg, install_signals=False) as svc:
        if stop is not None:
            svc.stop = stop
        elif threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, lambda *_: svc.stop.set())
            signal.signal(signal.SIGINT, lambda *_: svc.stop.set())
        inbox = Inbox(ring=False)
        svc.keep(svc.session.declare_subscriber(svc.keys.all, inbox.callback))
        if ready is not None:
            ready.set()
        end = None if duration is None else time.monotonic() + duration
        try:
            while not svc.stop.is_set() and (end is None or time.monotonic() < end):
                m = inbox.get(timeout=0.1)
                if m is not None and "/alive/" not in m.key:
                    sink.add(m)
            for m in inbox.drain():
                sink.add(m)
        finally:
            sink.close()
    return sink.count


def read_native(path: Path) -> list[tuple[str, str, bytes, int]]:
    """(key, schema, data, log_time) of every native message, in log-time order."""
    if not path.is_file():
        raise InputError(f"{path}: no such recording")
    out = []
    with open(path, "rb") as f:
        try:
            for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
                if channel.metadata.get("native") == "1":
                    out.append(
                        (channel.metadata["key"], schema.name, message.data, message.log_time)
                    )
        except Exception as exc:  # noqa: BLE001 — any reader failure is a bad file
            raise InputError(f"{path}: not a readable MCAP file ({exc})") from exc
    return out


def replay(
    cfg: dict[str, Any],
    path: Path,
    speed: float = 1.0,
    agv: str | None = None,
    suffixes: list[str] | None = None,
) -> int:
    msgs = read_native(path)
    suffixes = suffixes or ["sensor/scan", "sensor/image", "sensor/odom"]
    sel = []
    for key, schema, data, t in msgs:
        _, rec_agv, suffix = parse(key)
        if suffix in suffixes:
            sel.append((suffix, rec_agv, schema, data, t))
    if not sel:
        raise InputError(f"{path}: no messages on {suffixes}")
    cfg = dict(cfg)
    cfg["agv"] = agv or sel[0][1]
    n = 0
    with Service("replay", cfg, install_signals=True) as svc:
        k: Keys = svc.keys
        pubs: dict[str, Any] = {}
        t_first, w_first = sel[0][4], time.monotonic()
        for suffix, _, _schema, data, t in sel:
            if svc.stop.is_set():
                break
            if speed > 0:
                due = w_first + (t - t_first) * 1e-9 / speed
                time.sleep(max(0.0, due - time.monotonic()))
            key = f"{k.prefix}/{suffix}"
            if key not in pubs:
                fn = sensor_publisher if suffix.startswith("sensor/") else reliable_publisher
                pubs[key] = svc.keep(fn(svc.session, key))
            if suffix == "sensor/scan":
                payload, enc = codec.encode_scan(codec.decode_scan(data))
                pubs[key].put(payload, encoding=enc)
            elif suffix == "sensor/image":
                d = json.loads(data)
                meta = CameraImage.model_validate(d["meta"])
                payload, enc, att = codec.encode_image(meta, base64.b64decode(d["data"]))
                pubs[key].put(payload, encoding=enc, attachment=att)
            else:
                schema = _schema
                pubs[key].put(data, encoding=codec.json_encoding(schema))
            n += 1
        time.sleep(0.2)  # let the last reliable samples leave before the session closes
    return n
