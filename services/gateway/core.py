"""The gateway's bus side: fleet-wide subscribers → SQLite writer, liveliness, pallet map,
and the pick-request forwarder (Zenoh get with a timeout)."""

from __future__ import annotations

import collections
import json
import logging
import threading
import time
from typing import Any

import numpy as np
import zenoh

from forksight.bus import codec
from forksight.bus.keys import Keys, fleet, parse
from forksight.bus.qos import Inbox, Msg
from forksight.bus.session import open_session
from forksight.messages import Odometry, PickDecision, PickOutcome, PickRequest
from services.gateway import db
from services.gateway.metrics import Registry
from services.gateway.pallets import PalletMap, chain

log = logging.getLogger("forksight.gateway")


class PickError(Exception):
    """Forwarding failed: ``status`` is the HTTP code to answer with."""

    def __init__(self, status: int, detail: str) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail


def _vehicle_laser(cfg: dict[str, Any], agv: str) -> tuple[np.ndarray, np.ndarray]:
    from calibration.file import default_calibration, load_calibration

    cal = (
        load_calibration(cfg["calibration"]) if cfg.get("calibration") else default_calibration(agv)
    )
    return np.asarray(cal.vehicle_T_laser, float), np.asarray(cal.vehicle_T_laser_cov, float)


class Gateway:
    def __init__(self, cfg: dict[str, Any], connect_bus: bool = True) -> None:
        g = cfg["gateway"]
        self.cfg = cfg
        self.site = cfg["site"]
        self.db_path = g["db"]
        self.writer = db.Writer(
            g["db"], batch_max=int(g["batch_max"]), synchronous=g["synchronous"]
        )
        self.pick_timeout_s = float(g["pick_timeout_s"])
        self.metrics = Registry()
        self._describe()
        self.pallets = PalletMap(max_age_s=float(g["pallet_max_age_s"]), zones=g.get("zones") or {})
        self.started = time.time()
        self._odom: dict[str, collections.deque] = collections.defaultdict(
            lambda: collections.deque(maxlen=200)
        )
        self._recent: dict[tuple[str, str], collections.deque] = collections.defaultdict(
            lambda: collections.deque(maxlen=20)
        )
        self._calib: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._inbox = Inbox(ring=False)
        self._sensor_inbox = Inbox(size=2000, ring=True)
        self._stop = threading.Event()
        self.session: zenoh.Session | None = None
        self._alive_keys: dict[str, float] = {}
        self._alive_lock = threading.Lock()
        self._decl: list[Any] = []
        self._threads: list[threading.Thread] = []
        self._token = None
        if connect_bus:
            self._start_bus()

    # ------------------------------------------------------------------ lifecycle
    def _describe(self) -> None:
        m = self.metrics
        m.describe(
            "forksight_pick_requests_total",
            "counter",
            "Pick requests answered, by AGV and decision",
        )
        m.describe(
            "forksight_pick_errors_total",
            "counter",
            "Pick requests that failed, by AGV and HTTP status",
        )
        m.describe(
            "forksight_pick_latency_seconds",
            "histogram",
            "HTTP pick round trip (bus + durable log)",
        )
        m.describe("forksight_bus_messages_total", "counter", "Bus messages ingested, by kind")
        m.describe("forksight_db_rows_written_total", "counter", "Rows committed to SQLite")
        m.describe("forksight_db_transactions_total", "counter", "SQLite write transactions")
        m.describe(
            "forksight_outcomes_total", "counter", "Pick outcomes reported, by AGV and result"
        )
        m.describe(
            "forksight_service_up", "gauge", "1 when a service's liveliness token is present"
        )
        m.describe("forksight_pallets_available", "gauge", "Confirmed pallets in the fleet map")

    def _start_bus(self) -> None:
        self.session = open_session(self.cfg)
        s = self.session
        self._token = s.liveliness().declare_token(Keys(self.site, "gateway").alive("gateway"))
        for suffix in ("ident/*", "decision", "outcome"):
            self._decl.append(s.declare_subscriber(fleet(self.site, suffix), self._inbox.callback))
        for suffix in ("sensor/odom", "sensor/scan"):
            self._decl.append(
                s.declare_subscriber(fleet(self.site, suffix), self._sensor_inbox.callback)
            )
        self._decl.append(
            s.liveliness().declare_subscriber(
                fleet(self.site, "alive/*"), self._alive_cb, history=True
            )
        )
        for target in (self._ingest_loop, self._sensor_loop):
            t = threading.Thread(target=target, daemon=True, name=target.__name__)
            t.start()
            self._threads.append(t)

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(5)
        for d in self._decl:
            try:
                d.undeclare()
            except Exception:  # noqa: BLE001
                pass
        if self._token is not None:
            self._token.undeclare()
        if self.session is not None:
            self.session.close()
        self.writer.close()

    # ------------------------------------------------------------------ liveliness
    def _alive_cb(self, sample: zenoh.Sample) -> None:
        k = str(sample.key_expr)
        with self._alive_lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive_keys[k] = time.time()
            else:
                self._alive_keys.pop(k, None)

    def alive(self) -> dict[str, dict[str, float]]:
        """{agv: {service: since_epoch_s}} for every live token."""
        out: dict[str, dict[str, float]] = {}
        with self._alive_lock:
            items = list(self._alive_keys.items())
        for k, since in items:
            try:
                _, agv, suffix = parse(k)
            except ValueError:
                continue
            out.setdefault(agv, {})[suffix.split("/", 1)[1]] = since
        return out

    def is_alive(self, agv: str, service: str) -> bool:
        with self._alive_lock:
            return Keys(self.site, agv).alive(service) in self._alive_keys

    # ------------------------------------------------------------------ ingest
    def _sensor_loop(self) -> None:
        while not self._stop.is_set():
            m = self._sensor_inbox.get(timeout=0.2)
            if m is None:
                continue
            try:
                _, agv, suffix = parse(m.key)
                if suffix == "sensor/odom":
                    o = codec.decode_model(m.payload, Odometry)
                    self._odom[agv].append(o)
                elif suffix == "sensor/scan":
                    self._recent[(agv, "scan")].append(json.loads(m.payload))
            except Exception as exc:  # noqa: BLE001 — a bad message must not stop the loop
                log.warning("bad sensor message on %s: %s", m.key, exc)

    def _ingest_loop(self) -> None:
        while not self._stop.is_set():
            m = self._inbox.get(timeout=0.2)
            if m is None:
                continue
            batch = [m] + self._inbox.drain()
            rows: list[tuple[str, tuple]] = []
            for msg in batch:
                try:
                    rows.extend(self._rows_for(msg))
                except Exception as exc:  # noqa: BLE001
                    log.warning("bad message on %s: %s", msg.key, exc)
            if rows:
                fut = self.writer.submit_many(rows)
                fut.add_done_callback(self._count_written)

    def _count_written(self, fut) -> None:
        if fut.exception() is not None:
            log.error("sqlite write failed: %s", fut.exception())

    def _rows_for(self, m: Msg) -> list[tuple[str, tuple]]:
        _, agv, suffix = parse(m.key)
        kind = suffix.replace("/", "_")
        self.metrics.inc("forksight_bus_messages_total", kind=kind)
        if suffix == "decision":
            d = codec.decode_model(m.payload, PickDecision)
            return [("decision", db.decision_row(d, "bus"))]
        if suffix == "outcome":
            o = codec.decode_model(m.payload, PickOutcome)
            self.metrics.inc("forksight_outcomes_total", agv=agv, result=o.result.value)
            return [("outcome", db.outcome_row(o))]
        if suffix == "ident/laser":
            b = codec.decode_model(m.payload, codec.LaserIdentBatch)
            self._recent[(agv, "laser")].append(b)
            summ = [{"x": i.x, "y": i.y, "theta": i.theta} for i in b.items]
            return [
                ("ident", db.ident_row(b.id, agv, "laser", b.t_ns, len(b.items), 0, b.error, summ))
            ]
        if suffix == "ident/camera":
            b = codec.decode_model(m.payload, codec.CameraIdentBatch)
            self._recent[(agv, "camera")].append(b)
            summ = [{"peak": i.peak, "score": i.score, "accepted": i.accepted} for i in b.items]
            n_acc = sum(i.accepted for i in b.items)
            return [
                (
                    "ident",
                    db.ident_row(b.id, agv, "camera", b.t_ns, len(b.items), n_acc, b.error, summ),
                )
            ]
        if suffix == "ident/fused":
            b = codec.decode_model(m.payload, codec.FusedBatch)
            self._recent[(agv, "fused")].append(b)
            self._map_update(agv, b)
            summ = [
                {
                    "x": i.laser.x,
                    "y": i.laser.y,
                    "theta": i.laser.theta,
                    "confirmed": i.confirmed,
                    "visible": i.visible,
                    "mahalanobis": i.mahalanobis,
                }
                for i in b.items
            ]
            n_conf = sum(i.confirmed for i in b.items)
            return [
                (
                    "ident",
                    db.ident_row(b.id, agv, "fused", b.t_ns, len(b.items), n_conf, b.error, summ),
                )
            ]
        return []

    # ------------------------------------------------------------------ pallet map
    def odom_at(self, agv: str, t_ns: int) -> Odometry | None:
        hist = list(self._odom.get(agv, ()))
        if not hist:
            return None
        return min(hist, key=lambda o: abs(o.t_ns - t_ns))

    def _map_update(self, agv: str, b: codec.FusedBatch) -> None:
        conf = [i for i in b.items if i.confirmed]
        if not conf:
            return
        odo = self.odom_at(agv, b.t_ns)
        if odo is None or abs(odo.t_ns - b.t_ns) > 500_000_000:
            return  # no localisation near that instant: cannot place the pallet in the world
        if agv not in self._calib:
            self._calib[agv] = _vehicle_laser(self.cfg, agv)
        vl, c_vl = self._calib[agv]
        for i in conf:
            pose, cov = chain(
                np.asarray(odo.pose),
                np.asarray(odo.covariance),
                vl,
                c_vl,
                i.laser.pose,
                i.laser.cov,
            )
            self.pallets.update(agv, pose, cov, i.laser.profile)
        self.metrics.set("forksight_pallets_available", float(len(self.pallets)))

    # ------------------------------------------------------------------ pick requests
    def query_pick(self, req: PickRequest) -> PickDecision:
        """Blocking Zenoh get; raises PickError(503/504/502). Run it in a worker thread."""
        if self.session is None:
            raise PickError(503, "gateway is not connected to the bus")
        keys = Keys(self.site, req.agv)
        if not self.is_alive(req.agv, "safety"):
            raise PickError(503, f"AGV {req.agv}: no live safety service ({keys.alive('safety')})")
        t0 = time.monotonic()
        replies = self.session.get(
            keys.pick,
            payload=req.model_dump_json().encode(),
            encoding=codec.json_encoding("forksight.PickRequest"),
            timeout=req.timeout_s,
            target=zenoh.QueryTarget.BEST_MATCHING,
        )
        for r in replies:
            if r.ok is not None:
                d = codec.decode_model(r.ok.payload.to_bytes(), PickDecision)
                if d.request_id != req.request_id:
                    continue
                return d
            if r.err is not None:
                why = r.err.payload.to_bytes().decode(errors="replace")
                if why == "Timeout":  # Zenoh reports the query timeout as an error reply
                    break
                raise PickError(502, f"AGV {req.agv}: safety service error: {why}")
        elapsed = time.monotonic() - t0
        if elapsed >= 0.9 * req.timeout_s:
            raise PickError(
                504, f"AGV {req.agv}: safety service did not answer within {req.timeout_s:.3f} s"
            )
        raise PickError(503, f"AGV {req.agv}: no safety service answered on {keys.pick}")

    def decision_rows(self, d: PickDecision) -> list[tuple[str, tuple]]:
        """The decision plus the inputs the dashboard's detail pictures need."""
        rows: list[tuple[str, tuple]] = [("decision", db.decision_row(d, "http"))]
        ids = {i.id for i in d.inputs}
        for kind in ("fused", "laser", "camera", "scan"):
            recent = list(self._recent.get((d.agv, kind), ()))
            match = [r for r in recent if (r["id"] if isinstance(r, dict) else r.id) in ids]
            pick = match[-1] if match else None  # only what the decision actually used
            if pick is not None:
                body = json.dumps(pick) if isinstance(pick, dict) else pick.model_dump_json()
                rows.append(("input", (d.id, kind, body)))
        odo = self.odom_at(d.agv, d.t_ns)
        if odo is not None:
            rows.append(("input", (d.id, "odom", odo.model_dump_json())))
        return rows
