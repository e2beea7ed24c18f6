"""`forksight serve safety`: the queryable …/pick. Holds the latest fused identifications
and scan; a pick request is answered by services.safety.policy.decide and the
decision is also published (reliable) on …/decision.

Availability comes first: if a service the decision depends on (``safety.require``) has
no liveliness token, or no fused identification arrived within ``safety.stale_s``, the
answer is REJECT with an explicit ``unavailable: …`` reason — never a guess from old data."""

from __future__ import annotations

import collections
import logging
import queue
import time
from typing import Any

import numpy as np

from forksight.bus import codec
from forksight.bus.common import calibration, need, put_model
from forksight.bus.qos import Inbox, reliable_publisher, subscribe
from forksight.bus.runner import Alive, Service
from forksight.messages import (
    Decision,
    Flags,
    FusedIdentification,
    InputRef,
    LaserIdentification,
    PickDecision,
    PickRequest,
    Timestamp,
)

log = logging.getLogger("forksight.safety")


def unavailable(req: PickRequest, reasons: list[str], config_version: str) -> PickDecision:
    return PickDecision(
        agv=req.agv,
        request_id=req.request_id,
        decision=Decision.REJECT,
        flags=Flags(),
        reasons=reasons,
        config_version=config_version,
    )


def _warm_up(decide, cal, pconf) -> None:
    """The policy's first real call builds its caches (admissible region, path tables:
    ~1.6 s); do it on a throw-away request so the first pick does not pay for it. The result
    is discarded: it is never published or logged."""
    li = LaserIdentification(
        x=2.5, y=0.0, theta=0.0, covariance=np.diag([1e-4, 1e-4, 1e-4]).tolist()
    )
    f = FusedIdentification(laser=li, distance=2.5, visible=True, confirmed=True)
    try:
        decide(PickRequest(agv="warm-up"), [f], cal, config=pconf)
    except Exception as exc:  # noqa: BLE001 — a real request will report it properly
        log.warning("warm-up decide failed: %s", exc)


def run(cfg: dict[str, Any]) -> None:
    decide = need("services.safety.policy", "decide")
    sc = cfg["safety"]
    stale_ns = int(float(sc["stale_s"]) * 1e9)
    require = list(sc["require"])
    cal = calibration(cfg)
    pconf = need("services.safety.policy", "SafetyConfig")(**(sc.get("config") or {}))
    version = need("services.safety.policy", "config_version")(cal, pconf)
    _warm_up(decide, cal, pconf)  # before the liveliness token: "alive" means ready
    with Service("safety", cfg) as svc:
        k = svc.keys
        fused_in, scan_in = Inbox(ring=False), Inbox(size=1)
        svc.keep(subscribe(svc.session, k.ident_fused, fused_in))
        svc.keep(subscribe(svc.session, k.scan, scan_in))
        alive = Alive(svc.session, f"{k.prefix}/alive/*")
        svc.keep(alive)
        queries: queue.Queue = queue.Queue()
        svc.keep(svc.session.declare_queryable(k.pick, queries.put))
        pub = svc.keep(reliable_publisher(svc.session, k.decision))
        fused: collections.deque[tuple[codec.FusedBatch, int]] = collections.deque(maxlen=10)
        last_scan: tuple[Any, int] | None = None
        while not svc.stop.is_set():
            for m in fused_in.drain():
                fused.append((codec.decode_model(m.payload, codec.FusedBatch), time.monotonic_ns()))
            for m in scan_in.drain():
                last_scan = (m.payload, time.monotonic_ns())
            try:
                q = queries.get(timeout=0.05)
            except queue.Empty:
                continue
            for m in fused_in.drain():  # freshest data for this request
                fused.append((codec.decode_model(m.payload, codec.FusedBatch), time.monotonic_ns()))
            t0 = time.perf_counter()
            try:
                req = PickRequest.model_validate_json(q.payload.to_bytes() if q.payload else b"{}")
            except Exception as exc:  # noqa: BLE001
                q.reply_err(f"bad pick request: {exc}".encode())
                q.drop()
                continue
            now = time.monotonic_ns()
            down = [s for s in require if k.alive(s) not in alive]
            recent = [(b, t) for b, t in fused if now - t <= stale_ns]
            if down:
                d = unavailable(
                    req, [f"unavailable: {s} service is not alive" for s in down], version
                )
            elif not recent:
                d = unavailable(
                    req,
                    [f"unavailable: no fused identification in the last {sc['stale_s']} s"],
                    version,
                )
            else:
                # prefer the newest batch that had camera evidence, else the newest
                with_cam = [b for b, _ in recent if b.camera_batch_id]
                batch = with_cam[-1] if with_cam else recent[-1][0]
                scan = None
                if last_scan is not None and now - last_scan[1] <= stale_ns:
                    scan = codec.decode_scan(last_scan[0])
                try:
                    d = decide(req, batch.items, cal, config=pconf, scan=scan)
                except Exception as exc:  # noqa: BLE001 — tell the caller, do not guess
                    log.exception("decide failed")
                    q.reply_err(f"safety policy failed: {type(exc).__name__}: {exc}".encode())
                    q.drop()
                    continue
                refs = [
                    InputRef(kind="fused", id=batch.id, timestamp=batch.timestamp),
                    InputRef(kind="laser", id=batch.laser_batch_id, timestamp=batch.timestamp),
                ]
                if batch.camera_batch_id:
                    refs.append(
                        InputRef(kind="camera", id=batch.camera_batch_id, timestamp=batch.timestamp)
                    )
                if scan is not None:
                    refs.append(
                        InputRef(kind="scan", id=scan.id, timestamp=Timestamp.from_ns(scan.t_ns))
                    )
                known = {(r.kind, r.id) for r in d.inputs}
                d = d.model_copy(
                    update={
                        "agv": req.agv,
                        "request_id": req.request_id,
                        "inputs": list(d.inputs) + [r for r in refs if (r.kind, r.id) not in known],
                        "config_version": d.config_version or version,
                    }
                )
            d = d.model_copy(
                update={
                    "latency_ms": 1e3 * (time.perf_counter() - t0),
                    "publish_time": Timestamp.now(),
                }
            )
            data, enc = codec.encode_model(d)
            q.reply(q.key_expr, data, encoding=enc)
            q.drop()
            put_model(pub, d)
