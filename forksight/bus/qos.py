"""QoS on purpose and the callback → queue hand-off.

* Sensor streams (scan, image, odom): congestion DROP, best effort, data priority — a late
  scan is worthless, so the subscriber keeps only the newest (ring inbox).
* Identifications, decisions, outcomes: RELIABLE + BLOCK, interactive priority — losing one
  would make the decision log and KPIs lie (FIFO inbox).
Zenoh callbacks only copy bytes into an inbox; nothing blocks or calls Zenoh there.
"""

from __future__ import annotations

import collections
import threading
from dataclasses import dataclass

import zenoh


def sensor_publisher(session: zenoh.Session, key: str, encoding: zenoh.Encoding | None = None):
    return session.declare_publisher(
        key,
        encoding=encoding,
        congestion_control=zenoh.CongestionControl.DROP,
        priority=zenoh.Priority.DATA,
        reliability=zenoh.Reliability.BEST_EFFORT,
    )


def reliable_publisher(session: zenoh.Session, key: str, encoding: zenoh.Encoding | None = None):
    return session.declare_publisher(
        key,
        encoding=encoding,
        congestion_control=zenoh.CongestionControl.BLOCK,
        priority=zenoh.Priority.INTERACTIVE_HIGH,
        reliability=zenoh.Reliability.RELIABLE,
    )


@dataclass(frozen=True)
class Msg:
    """A received sample copied out of Zenoh (safe to keep after the callback returns)."""

    key: str
    payload: bytes
    encoding: str
    attachment: bytes | None
    kind: str  # "PUT" / "DELETE"


def _copy(sample: zenoh.Sample) -> Msg:
    att = sample.attachment
    return Msg(
        key=str(sample.key_expr),
        payload=sample.payload.to_bytes(),
        encoding=str(sample.encoding),
        attachment=att.to_bytes() if att is not None else None,
        kind=str(sample.kind).rsplit(".", 1)[-1],
    )


class Inbox:
    """Thread-safe queue fed by a Zenoh callback. ``ring=True`` keeps only the newest
    ``size`` messages (sensor streams); otherwise FIFO without loss (reliable streams)."""

    def __init__(self, size: int = 1, ring: bool = True) -> None:
        self._q: collections.deque[Msg] = collections.deque(maxlen=size if ring else None)
        self._cv = threading.Condition()
        self.received = 0
        self.dropped = 0
        self._ring = ring
        self._size = size

    def callback(self, sample: zenoh.Sample) -> None:
        msg = _copy(sample)
        with self._cv:
            if self._ring and len(self._q) == self._size:
                self.dropped += 1
            self._q.append(msg)
            self.received += 1
            self._cv.notify()

    def put(self, msg: Msg) -> None:
        with self._cv:
            self._q.append(msg)
            self._cv.notify()

    def get(self, timeout: float | None = None) -> Msg | None:
        with self._cv:
            if not self._q and not self._cv.wait_for(lambda: bool(self._q), timeout):
                return None
            return self._q.popleft()

    def drain(self) -> list[Msg]:
        with self._cv:
            out = list(self._q)
            self._q.clear()
            return out

    def __len__(self) -> int:
        return len(self._q)


def subscribe(session: zenoh.Session, key: str, inbox: Inbox):
    return session.declare_subscriber(key, inbox.callback)
