"""Gateway endpoints the ops dashboard (issue 8) needs beyond the core API (issue 7).

* ``GET /api/v1/stream/decisions`` — Server-Sent Events of newly logged decisions (HTTP and
  bus paths alike: it follows the SQLite log by rowid, so what is shown is what is durable).
* ``GET /api/v1/kpis/timeseries`` — the Appendix-A KPIs per time bucket.
* ``GET /api/v1/services`` — liveliness *with history*: a service that was seen and whose
  token went away is reported ``alive: false`` (``/api/v1/agvs`` only lists live tokens).
* ``GET /api/v1/alerts`` — KPI thresholds (``gateway.dashboard.alerts`` in the config) and
  services down.
* ``GET /api/v1/decisions/{id}/pictures[/{name}.png]`` — the thesis pictures of a decision.
* ``GET /api/v1/floorplan``, ``GET /api/v1/qualification`` — map background and campaigns.

Camera images are not part of the decision log (issue 7 keeps JSON inputs); this module keeps
the last images per AGV in memory and, when a decision that used one is published, stores
it as a JPEG next to the database so the Fig. 5.12 picture can be redrawn later.
"""

from __future__ import annotations

import asyncio
import collections
import json
import logging
import sqlite3
import threading
import time
from collections import OrderedDict
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any, Literal

import cv2
import numpy as np
from fastapi import APIRouter, FastAPI, HTTPException, Query, Request
from fastapi import Path as PathParam
from fastapi.responses import Response
from sse_starlette.sse import EventSourceResponse

from forksight.bus.keys import fleet, parse
from services.gateway import db, kpis
from services.gateway.api import AGV_RE, _decision_summary, parse_window

log = logging.getLogger("forksight.gateway.dashboard")
API = "/api/v1"
ROOT = Path(__file__).resolve().parents[2]
EXPECTED = ("sim-agv", "laser", "camera", "fusion", "safety")

# Alert thresholds on the fleet and per-AGV KPIs: (kpi, "min"|"max", limit, minimum count of
# verified samples before the alert may fire). Overridable in gateway.dashboard.alerts.
DEFAULT_ALERTS: dict[str, dict[str, Any]] = {
    "identification_ratio": {"min": 0.90, "min_samples": 5},
    "false_detection_ratio": {"max": 0.05, "min_samples": 5},
    "unsuccessful_elaboration": {"max": 0.25, "min_samples": 5},
    "efficiency": {"min": 0.50, "min_samples": 5},
    "pick_success_rate": {"min": 0.95, "min_samples": 3},
    "impact_rate": {"max": 0.0, "min_samples": 1},
    "latency_p99_ms": {"max": 50.0, "min_samples": 5},
}
SAMPLES = {  # which count makes a KPI meaningful
    "identification_ratio": lambda k: k["true_identifications"] + k["false_identifications"],
    "false_detection_ratio": lambda k: k["true_identifications"] + k["false_identifications"],
    "unsuccessful_elaboration": lambda k: k["identifications"],
    "efficiency": lambda k: k["requests"],
    "pick_success_rate": lambda k: k["picks_with_outcome"],
    "impact_rate": lambda k: k["picks_with_outcome"],
    "latency_p99_ms": lambda k: k["latency_ms"]["n"],
}


def kpi_value(k: dict[str, Any], name: str) -> float | None:
    return k["latency_ms"]["p99"] if name == "latency_p99_ms" else k.get(name)


def evaluate_alerts(
    kp: dict[str, Any],
    services: dict[str, dict[str, dict[str, Any]]],
    rules: dict[str, Any],
    expected: tuple[str, ...] = (),
) -> list[dict[str, Any]]:
    """Alerts for KPIs beyond their limits (with enough samples), services down and expected
    services never seen on an AGV whose other services are up."""
    out: list[dict[str, Any]] = []
    scopes = [("fleet", kp["fleet"])] + sorted(kp["agvs"].items())
    for scope, k in scopes:
        for name, rule in rules.items():
            v = kpi_value(k, name)
            n = SAMPLES[name](k) if name in SAMPLES else 0
            if v is None or n < int(rule.get("min_samples", 1)):
                continue
            if "min" in rule and v < rule["min"]:
                out.append({"level": "warning", "scope": scope, "kpi": name, "value": v,
                            "limit": rule["min"], "op": "<", "samples": n})
            if "max" in rule and v > rule["max"]:
                out.append({"level": "warning", "scope": scope, "kpi": name, "value": v,
                            "limit": rule["max"], "op": ">", "samples": n})
    for agv, sv in sorted(services.items()):
        for s, st in sorted(sv.items()):
            if not st["alive"]:
                out.append({"level": "error", "scope": agv, "service": s,
                            "since": st["changed"], "kpi": None})
        if any(st["alive"] for st in sv.values()):
            for s in expected:
                if s not in sv:  # the AGV is up but this part of its stack never came up
                    out.append({"level": "warning", "scope": agv, "service": s,
                                "since": None, "kpi": None})
    return out


def bucket_kpis(
    decisions: list[dict[str, Any]],
    outcomes: list[dict[str, Any]],
    t0_ns: int,
    t1_ns: int,
    buckets: int,
) -> dict[str, Any]:
    """KPIs per equal time bucket; an outcome counts in its *decision's* bucket."""
    edges = np.linspace(t0_ns, t1_ns, buckets + 1)
    by_dec: dict[str, list[dict[str, Any]]] = collections.defaultdict(list)
    for o in outcomes:
        by_dec[o["decision_id"]].append(o)
    idx = np.clip(np.searchsorted(edges, [d["t_ns"] for d in decisions], "right") - 1,
                  0, buckets - 1) if decisions else np.zeros(0, int)
    groups: list[list[dict[str, Any]]] = [[] for _ in range(buckets)]
    for d, i in zip(decisions, idx, strict=True):
        groups[int(i)].append(d)
    rows = []
    for g in groups:
        rows.append(kpis.compute(g, [o for d in g for o in by_dec.get(d["id"], [])]))
    names = ["identification_ratio", "false_detection_ratio", "unsuccessful_elaboration",
             "efficiency", "pick_success_rate", "impact_rate"]
    series: dict[str, list[Any]] = {n: [r[n] for r in rows] for n in names}
    series["requests"] = [r["requests"] for r in rows]
    series["latency_p50_ms"] = [r["latency_ms"]["p50"] for r in rows]
    series["latency_p99_ms"] = [r["latency_ms"]["p99"] for r in rows]
    for dname in ("PICK", "APPROACH", "REJECT", "NO_PALLET"):
        series[f"decisions_{dname}"] = [r["decisions"].get(dname, 0) for r in rows]
    return {
        "t": [float(e) / 1e9 for e in edges[:-1]],
        "bucket_s": float(edges[1] - edges[0]) / 1e9,
        "series": series,
    }


class Liveliness:
    """Every service token ever seen, with its state and when it last changed."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._state: dict[tuple[str, str], tuple[bool, float]] = {}

    def update(self, agv: str, service: str, alive: bool, t: float | None = None) -> None:
        with self._lock:
            self._state[(agv, service)] = (alive, time.time() if t is None else t)

    def snapshot(self, live: dict[str, dict[str, float]]) -> dict[str, dict[str, Any]]:
        """Merge with the gateway's own live set (authoritative for 'alive')."""
        with self._lock:
            for a, sv in live.items():
                for s, since in sv.items():
                    if not self._state.get((a, s), (False, 0))[0]:
                        self._state[(a, s)] = (True, since)
            items = list(self._state.items())
        out: dict[str, dict[str, Any]] = {}
        for (a, s), (alive, t) in items:
            if a == "gateway":
                continue
            alive = s in live.get(a, {})
            out.setdefault(a, {})[s] = {"alive": alive, "changed": t}
        return out


class ImageStore:
    """Last few images per AGV (bytes as received) and the JPEGs kept for decisions."""

    def __init__(self, directory: Path, per_agv: int = 6, max_kept: int = 500) -> None:
        self.dir = directory
        self.max_kept = max_kept  # ~100 kB each: bound the disk used by a long demo
        self._lock = threading.Lock()
        self._recent: dict[str, collections.deque] = collections.defaultdict(
            lambda: collections.deque(maxlen=per_agv)
        )

    def add(self, agv: str, image_id: str, fmt: str, w: int, h: int, data: bytes) -> None:
        with self._lock:
            self._recent[agv].append((image_id, fmt, w, h, data))

    def find(self, agv: str, image_id: str) -> tuple[str, int, int, bytes] | None:
        with self._lock:
            for i, fmt, w, h, data in self._recent.get(agv, ()):
                if i == image_id:
                    return fmt, w, h, data
        return None

    def path(self, decision_id: str) -> Path:
        return self.dir / f"{decision_id}.jpg"

    def keep(self, decision_id: str, agv: str, image_id: str) -> bool:
        found = self.find(agv, image_id)
        if found is None:
            return False
        fmt, w, h, data = found
        if fmt == "raw_bgr8":
            img = np.frombuffer(data, np.uint8).reshape(h, w, 3)
        else:
            img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            return False
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])
        if not ok:
            return False
        self.dir.mkdir(parents=True, exist_ok=True)
        tmp = self.path(decision_id).with_suffix(".tmp")
        tmp.write_bytes(buf.tobytes())
        tmp.replace(self.path(decision_id))
        self._prune()
        return True

    def _prune(self) -> None:
        files = sorted(self.dir.glob("*.jpg"), key=lambda p: p.stat().st_mtime)
        for p in files[: max(0, len(files) - self.max_kept)]:
            p.unlink(missing_ok=True)  # the oldest decisions' pictures fall back to "no image"

    def load(self, decision_id: str) -> np.ndarray | None:
        p = self.path(decision_id)
        if not p.is_file():
            return None
        return cv2.imdecode(np.frombuffer(p.read_bytes(), np.uint8), cv2.IMREAD_COLOR)


class Dashboard:
    """State of the dashboard side of the gateway (bus subscribers, caches, config)."""

    def __init__(self, gw: Any) -> None:
        self.gw = gw
        dcfg = (gw.cfg.get("gateway") or {}).get("dashboard") or {}
        self.alerts = {**DEFAULT_ALERTS, **(dcfg.get("alerts") or {})}
        self.qual_dir = Path(dcfg.get("qualification_dir") or ROOT / "docs" / "qualification")
        self.floorplan_file = dcfg.get("floorplan")
        self.expected = tuple(dcfg.get("expected_services") or EXPECTED)
        dbp = str(gw.db_path)
        if dbp == ":memory:":
            import tempfile

            img_dir = Path(tempfile.mkdtemp(prefix="forksight-images-"))
        else:
            img_dir = Path(dbp).with_name(Path(dbp).stem + "-images")
        self.images = ImageStore(img_dir, max_kept=int(dcfg.get("max_images", 500)))
        self.live = Liveliness()
        self._png: OrderedDict[tuple[str, str], bytes] = OrderedDict()
        self._png_lock = threading.Lock()
        self._render_lock = threading.Lock()
        self._decisions: collections.deque = collections.deque()
        self._cv = threading.Condition()
        self._stop = threading.Event()
        self._decl: list[Any] = []
        self._thread: threading.Thread | None = None
        if getattr(gw, "session", None) is not None:
            self._start_bus(gw.session)

    # ------------------------------------------------------------------ bus
    def _start_bus(self, s: Any) -> None:
        site = self.gw.site
        self._decl.append(s.declare_subscriber(fleet(site, "sensor/image"), self._image_cb))
        self._decl.append(s.declare_subscriber(fleet(site, "decision"), self._decision_cb))
        self._decl.append(
            s.liveliness().declare_subscriber(fleet(site, "alive/*"), self._alive_cb,
                                              history=True)
        )
        self._thread = threading.Thread(target=self._loop, daemon=True, name="dashboard-images")
        self._thread.start()

    def _alive_cb(self, sample: Any) -> None:
        import zenoh

        try:
            _, agv, suffix = parse(str(sample.key_expr))
        except ValueError:
            return
        self.live.update(agv, suffix.split("/", 1)[1], sample.kind == zenoh.SampleKind.PUT)

    def _image_cb(self, sample: Any) -> None:
        try:
            from forksight.bus import codec

            _, agv, _ = parse(str(sample.key_expr))
            att = sample.attachment
            meta = codec.decode_image(att.to_bytes() if att is not None else b"")
            self.images.add(agv, meta.id, meta.format, meta.width, meta.height,
                            sample.payload.to_bytes())
        except Exception as exc:  # noqa: BLE001 — a bad image must not break the session
            log.warning("image not kept: %s", exc)

    def _decision_cb(self, sample: Any) -> None:
        with self._cv:
            self._decisions.append(sample.payload.to_bytes())
            self._cv.notify()

    def _loop(self) -> None:
        from forksight.messages import PickDecision

        while not self._stop.is_set():
            with self._cv:
                if not self._decisions:
                    self._cv.wait(0.2)
                batch = list(self._decisions)
                self._decisions.clear()
            for raw in batch:
                try:
                    d = PickDecision.model_validate_json(raw)
                    img = next((r.id for r in d.inputs if r.kind == "image"), None)
                    if img is None:  # not confirmed: the image of its fused batch shows why
                        img = self._batch_image(d)
                    if img and not self.images.keep(d.id, d.agv, img):
                        log.info("decision %s: image %s no longer in memory", d.id, img)
                except Exception as exc:  # noqa: BLE001
                    log.warning("decision image not kept: %s", exc)

    def _batch_image(self, d: Any) -> str | None:
        fid = next((r.id for r in d.inputs if r.kind == "fused"), None)
        for b in list(self.gw._recent.get((d.agv, "fused"), ())):
            if b.id == fid:
                return b.image_id
        return None

    def close(self) -> None:
        self._stop.set()
        for d in self._decl:
            try:
                d.undeclare()
            except Exception:  # noqa: BLE001
                pass
        if self._thread is not None:
            self._thread.join(2)

    # ------------------------------------------------------------------ helpers
    @contextmanager
    def reader(self):
        con = db.connect(self.gw.db_path, readonly=True)
        try:
            yield con
        finally:
            con.close()

    def services(self) -> dict[str, dict[str, Any]]:
        return self.live.snapshot(self.gw.alive())

    def decision_data(self, decision_id: str):
        from dashboard.pictures import DecisionData

        with self.reader() as con:
            r = con.execute("SELECT body FROM decisions WHERE id=?", (decision_id,)).fetchone()
            if r is None:
                raise HTTPException(404, f"decision {decision_id} not found")
            inputs = {
                k: json.loads(b)
                for k, b in con.execute(
                    "SELECT kind, body FROM decision_inputs WHERE decision_id=?", (decision_id,)
                )
            }
        return DecisionData(json.loads(r["body"]), inputs, self.images.load(decision_id))

    def safety_setup(self, agv: str) -> tuple[Any, Any]:
        from forksight.bus.common import calibration
        from services.safety.policy import SafetyConfig

        cfg = {**self.gw.cfg, "agv": agv}
        sc = (self.gw.cfg.get("safety") or {}).get("config") or {}
        return calibration(cfg), SafetyConfig(**sc)

    def picture(self, decision_id: str, name: str) -> bytes:
        from dashboard import pictures

        key = (decision_id, name)
        with self._png_lock:
            if key in self._png:
                self._png.move_to_end(key)
                return self._png[key]
        d = self.decision_data(decision_id)
        cal, sc = self.safety_setup(d.decision["agv"])
        with self._render_lock:  # one matplotlib render at a time: 2 cores, many clients
            png = pictures.render(name, d, cal, sc)
        with self._png_lock:
            self._png[key] = png
            while len(self._png) > 64:
                self._png.popitem(last=False)
        return png

    def floorplan(self) -> dict[str, Any]:
        """Configured floor plan (JSON/YAML file of rectangles) or the simulated site's."""
        if self.floorplan_file:
            import yaml

            p = Path(self.floorplan_file)
            data = yaml.safe_load(p.read_text())
            return {"source": str(p), "profiles": _profiles(), **data}
        from forksight.sim.agv_service import fleet_world

        seed = int((self.gw.cfg.get("sim") or {}).get("seed", 1))
        scene = fleet_world(seed)
        objs = []
        for c, s, yaw, kind, owner in zip(scene.centers, scene.sizes, scene.yaws, scene.kinds,
                                          scene.owners, strict=True):
            if kind not in ("wall", "box"):
                continue  # pallets are what the map is *measuring*: not drawn from truth
            hx, hy = s[0] / 2, s[1] / 2
            loc = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy], [-hx, -hy]])
            R = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
            objs.append({"kind": str(kind), "id": str(owner),
                         "polygon": (loc @ R.T + c[:2]).round(4).tolist()})
        return {
            "source": f"simulated warehouse (sim.seed {seed})",
            "frame_id": "world",
            "bounds": [float(b) for b in scene.bounds],
            "objects": objs,
            "zones": (self.gw.cfg.get("gateway") or {}).get("zones") or {},
            "profiles": _profiles(),
            "pallet_max_age_s": float(self.gw.cfg["gateway"].get("pallet_max_age_s", 600.0)),
        }

    def latest_identifications(self, max_age_s: float = 30.0) -> list[dict[str, Any]]:
        """Each AGV's newest fused batch placed in the world (same chain as the pallet map),
        so the map can also show what the laser sees but the camera did not confirm."""
        from services.gateway.core import _vehicle_laser
        from services.gateway.pallets import chain

        gw = self.gw
        now = time.time_ns()
        out = []
        for (agv, kind), dq in list(gw._recent.items()):
            if kind != "fused" or not dq:
                continue
            b = dq[-1]
            if now - b.t_ns > max_age_s * 1e9:
                continue
            odo = gw.odom_at(agv, b.t_ns)
            if odo is None or abs(odo.t_ns - b.t_ns) > 500_000_000:
                continue
            vl, c_vl = gw._calib.get(agv) or _vehicle_laser(gw.cfg, agv)
            for i in b.items:
                pose, cov = chain(np.asarray(odo.pose), np.asarray(odo.covariance), vl, c_vl,
                                  i.laser.pose, i.laser.cov)
                out.append({"agv": agv, "x": float(pose[0]), "y": float(pose[1]),
                            "theta": float(pose[2]), "covariance": cov.tolist(),
                            "confirmed": i.confirmed, "visible": i.visible, "reason": i.reason,
                            "profile": i.laser.profile, "age_s": (now - b.t_ns) / 1e9})
        return out

    def qualification(self) -> list[dict[str, Any]]:
        out = []
        if not self.qual_dir.is_dir():
            return out
        # campaign reports (laser.md, fusion.md, …) first, then method notes, then raw JSON
        for p in sorted(self.qual_dir.glob("*.md"), key=lambda p: ("_method" in p.stem, p.name)):
            try:
                out.append({"name": p.name, "mtime": p.stat().st_mtime,
                            "markdown": p.read_text(errors="replace")})
            except OSError as exc:
                out.append({"name": p.name, "error": f"unreadable: {exc}"})
        for p in sorted(self.qual_dir.glob("*.json")):
            try:
                data = json.loads(p.read_text())
            except (OSError, ValueError) as exc:
                out.append({"name": p.name, "error": f"unreadable: {exc}"})
                continue
            out.append({"name": p.name, "mtime": p.stat().st_mtime, "data": data})
        return out


def _profiles() -> dict[str, dict[str, float]]:
    """Pallet outlines for the map (footprint in the pallet frame: face at x = 0)."""
    from forksight.profiles import pallet_profiles

    return {n: {"width": p.width, "depth": p.depth} for n, p in pallet_profiles().items()}


def _window_rows(
    con: sqlite3.Connection, since: int, agv: str | None
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    aw, args = ("AND agv=?", [agv]) if agv else ("", [])
    decs = [dict(r) for r in con.execute(
        f"SELECT id, agv, t_ns, decision, pallet, latency_ms FROM decisions WHERE t_ns >= ? {aw}",
        [since, *args])]
    outs = [dict(r) for r in con.execute(
        "SELECT o.decision_id, o.agv, o.result, o.t_ns FROM outcomes o JOIN decisions d"
        f" ON d.id = o.decision_id WHERE d.t_ns >= ? {aw.replace('agv', 'd.agv')}",
        [since, *args])]
    return decs, outs


def stream_fetch(
    con: sqlite3.Connection,
    after: int | None,
    agv: str | None = None,
    decision: str | None = None,
    backlog: int = 0,
    limit: int = 200,
) -> tuple[int, list[dict[str, Any]]]:
    """Decisions logged after rowid ``after`` (None: start now, with ``backlog`` recent ones);
    returns the rowid to continue from. Follows the log by rowid = commit order."""
    where, args = [], []
    for col, v in (("agv", agv), ("decision", decision)):
        if v is not None:
            where.append(f"{col} = ?")
            args.append(v)
    # bound the scan by the newest rowid read *first*: a row committed between the two
    # queries is then picked up by the next poll instead of being skipped
    top = int(con.execute("SELECT COALESCE(MAX(rowid), 0) FROM decisions").fetchone()[0])
    if after is None:
        if not backlog:
            return top, []
        w = ("WHERE " + " AND ".join(["rowid <= ?", *where]))
        rows = con.execute(
            f"SELECT rowid AS rid, * FROM decisions {w} ORDER BY rowid DESC LIMIT ?",
            [top, *args, backlog]).fetchall()[::-1]
        return top, [_decision_summary(x) for x in rows]
    w = " AND ".join(["rowid > ?", "rowid <= ?", *where])
    rows = con.execute(
        f"SELECT rowid AS rid, * FROM decisions WHERE {w} ORDER BY rowid LIMIT ?",
        [after, top, *args, limit]).fetchall()
    nxt = int(rows[-1]["rid"]) if len(rows) == limit else max(after, top)
    return nxt, [_decision_summary(x) for x in rows]


def build_router(dash: Dashboard) -> APIRouter:
    r = APIRouter(prefix=API, tags=["dashboard"])

    @r.get("/services", summary="Liveliness of every service ever seen (alive or down, since)")
    def services() -> dict[str, Any]:
        return {"expected": list(dash.expected), "agvs": dash.services(), "now": time.time()}

    @r.get("/kpis/timeseries", summary="Appendix-A KPIs per time bucket")
    def timeseries(
        agv: Annotated[str | None, Query(pattern=AGV_RE)] = None,
        window: str = "1h",
        buckets: Annotated[int, Query(ge=1, le=500)] = 24,
    ) -> dict[str, Any]:
        win = parse_window(window)
        now = time.time_ns()
        with dash.reader() as con:
            if win is None:
                first = con.execute("SELECT MIN(t_ns) FROM decisions").fetchone()[0]
                since = int(first) if first is not None else now - 3600 * 10**9
            else:
                since = now - int(win * 1e9)
            decs, outs = _window_rows(con, since, agv)
        return {"window": window, "agv": agv, **bucket_kpis(decs, outs, since, now, buckets)}

    @r.get("/alerts", summary="KPIs beyond their configured limits and services down")
    def alerts(window: str = "1h") -> dict[str, Any]:
        win = parse_window(window)
        since = 0 if win is None else time.time_ns() - int(win * 1e9)
        with dash.reader() as con:
            decs, outs = _window_rows(con, since, None)
        agvs = sorted({d["agv"] for d in decs})
        kp = {
            "fleet": kpis.compute(decs, outs),
            "agvs": {a: kpis.compute([d for d in decs if d["agv"] == a],
                                     [o for o in outs if o["agv"] == a]) for a in agvs},
        }
        return {"window": window, "rules": dash.alerts,
                "alerts": evaluate_alerts(kp, dash.services(), dash.alerts, dash.expected)}

    @r.get("/stream/decisions", summary="Server-Sent Events: each newly logged decision")
    async def stream(
        request: Request,
        agv: Annotated[str | None, Query(pattern=AGV_RE)] = None,
        decision: Literal["PICK", "APPROACH", "REJECT", "NO_PALLET"] | None = None,
        backlog: Annotated[int, Query(ge=0, le=200)] = 0,
    ) -> EventSourceResponse:
        def fetch(after: int | None) -> tuple[int, list[dict[str, Any]]]:
            with dash.reader() as con:
                return stream_fetch(con, after, agv, decision, backlog)

        async def events():
            last, items = await asyncio.to_thread(fetch, None)
            yield {"event": "hello", "data": json.dumps({"t": time.time()})}
            for it in items:
                yield {"event": "decision", "id": it["id"], "data": json.dumps(it)}
            while not await request.is_disconnected():
                await asyncio.sleep(0.25)
                last, items = await asyncio.to_thread(fetch, last)
                for it in items:
                    yield {"event": "decision", "id": it["id"], "data": json.dumps(it)}

        return EventSourceResponse(events(), ping=15)

    @r.get("/decisions/{decision_id}/pictures",
           summary="Which thesis pictures can be drawn for a decision, and why not")
    def picture_index(
        decision_id: Annotated[str, PathParam(min_length=1, max_length=64)],
    ) -> dict[str, Any]:
        from dashboard.pictures import PICTURES

        d = dash.decision_data(decision_id)
        chosen = d.chosen()
        why_none = "the decision selected no identified pallet"
        fused = d.fused_items()
        cam_ok = bool(fused) and (d.image_bgr is not None or any(
            f.projected is not None for f in ([chosen] if chosen is not None else fused)))
        cam_why = ("no fused identification was stored with this decision" if not fused else
                   None if cam_ok else "no camera image was kept and the laser pallet does not "
                   "project into the image")
        avail = {
            "camera": (cam_ok, cam_why),
            "scan": ("scan" in d.inputs, None if "scan" in d.inputs else
                     "no laser scan was stored with this decision"),
            "chain": (chosen is not None, None if chosen is not None else why_none),
            "region": (chosen is not None, None if chosen is not None else why_none),
        }
        return {
            "decision_id": decision_id,
            "image_kept": d.image_bgr is not None,
            "pictures": [
                {"name": n, "title": t, "available": avail[n][0], "missing": avail[n][1],
                 "url": f"{API}/decisions/{decision_id}/pictures/{n}.png"}
                for n, t in PICTURES.items()
            ],
        }

    @r.get("/decisions/{decision_id}/pictures/{name}.png",
           responses={200: {"content": {"image/png": {}}}, 404: {}},
           summary="One thesis picture of a decision (PNG)")
    async def picture(
        decision_id: Annotated[str, PathParam(min_length=1, max_length=64)],
        name: Literal["camera", "scan", "chain", "region"],
    ) -> Response:
        from dashboard.pictures import PictureUnavailable

        try:
            png = await asyncio.to_thread(dash.picture, decision_id, name)
        except PictureUnavailable as exc:
            raise HTTPException(404, str(exc)) from exc
        return Response(png, media_type="image/png",
                        headers={"Cache-Control": "private, max-age=3600"})

    @r.get("/identifications/latest",
           summary="Each AGV's newest fused identifications in world coordinates")
    def latest() -> dict[str, Any]:
        return {"frame_id": "world", "items": dash.latest_identifications()}

    @r.get("/floorplan", summary="Warehouse floor plan (world frame) for the pallet map")
    def floorplan() -> dict[str, Any]:
        return dash.floorplan()

    @r.get("/qualification", summary="Latest qualification campaign results (docs/qualification)")
    def qualification() -> dict[str, Any]:
        return {"dir": str(dash.qual_dir), "files": dash.qualification()}

    return r


def include(app: FastAPI, gw: Any) -> Dashboard:
    """Add the dashboard endpoints to the gateway app (called by ``dashboard.mount``)."""
    dash = Dashboard(gw)
    app.state.dashboard = dash
    app.include_router(build_router(dash))
    close = gw.close

    def close_all() -> None:  # stop our subscribers before the gateway closes its session
        dash.close()
        close()

    gw.close = close_all
    return dash
