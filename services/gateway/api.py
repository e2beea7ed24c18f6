"""HTTP API of the gateway (FastAPI, OpenAPI at /docs and /openapi.json).

Pick requests are forwarded over Zenoh in a worker thread (the zenoh-python API is
synchronous) and the decision is committed to SQLite *before* the reply is sent.
"""

from __future__ import annotations

import asyncio
import json
import logging
import re
import sqlite3
import time
from contextlib import contextmanager
from typing import Annotated, Any, Literal

from fastapi import FastAPI, HTTPException, Path, Query, Response
from fastapi.responses import PlainTextResponse
from pydantic import BaseModel, ConfigDict, Field

from forksight.messages import OutcomeResult, PickDecision, PickOutcome, PickRequest
from services.gateway import db, kpis
from services.gateway.core import Gateway, PickError

log = logging.getLogger("forksight.gateway")
AGV_RE = r"^[A-Za-z0-9_.-]{1,64}$"
AgvPath = Annotated[str, Path(pattern=AGV_RE, description="AGV id")]
API = "/api/v1"


class PickRequestBody(BaseModel):
    model_config = ConfigDict(extra="forbid")
    target: tuple[float, float] | None = Field(
        None, description="Optional pallet hint in the vehicle frame [m]"
    )
    timeout_s: float | None = Field(
        None, gt=0.0, le=10.0, description="Bus timeout; default from config"
    )


class OutcomeBody(BaseModel):
    """How the pick ended (VDA 5050 actionStatus FINISHED/FAILED)."""

    model_config = ConfigDict(extra="forbid")
    decision_id: str = Field(min_length=1, max_length=64)
    result: OutcomeResult
    action_status: Literal["FINISHED", "FAILED"] | None = None
    detail: str | None = Field(None, max_length=2000)


class ErrorBody(BaseModel):
    detail: str


class DecisionPage(BaseModel):
    items: list[dict[str, Any]]
    total: int
    limit: int
    offset: int


class Health(BaseModel):
    status: Literal["ok", "degraded"]
    db: str
    schema_version: int
    bus: bool
    uptime_s: float
    writer: dict[str, int]


def parse_window(window: str) -> float | None:
    """'30m', '1h', '8h', '24h', '7d', '3600' (s) → seconds; 'all' → None."""
    if window == "all":
        return None
    m = re.fullmatch(r"(\d+(?:\.\d+)?)([smhd]?)", window.strip())
    if not m or float(m.group(1)) <= 0:
        raise HTTPException(
            422, f"window must look like 30m, 1h, 8h, 7d, 3600 or 'all', got {window!r}"
        )
    return float(m.group(1)) * {"": 1, "s": 1, "m": 60, "h": 3600, "d": 86400}[m.group(2)]


def _decision_summary(r: sqlite3.Row) -> dict[str, Any]:
    return {
        "id": r["id"],
        "request_id": r["request_id"],
        "agv": r["agv"],
        "t_ns": r["t_ns"],
        "decision": r["decision"],
        "p_safe": r["p_safe"],
        "flags": {k: bool(r[k]) for k in ("pallet", "forkable", "visible", "confirmed")},
        "reasons": json.loads(r["reasons"]),
        "config_version": r["config_version"],
        "latency_ms": r["latency_ms"],
        "source": r["source"],
    }


def create_app(gw: Gateway) -> FastAPI:
    app = FastAPI(
        title="forksight gateway",
        version="1",
        description="Decision log, pick forwarding, pallet map and KPIs for the AGV fleet.",
    )
    app.state.gateway = gw
    errors = {503: {"model": ErrorBody}, 504: {"model": ErrorBody}, 502: {"model": ErrorBody}}

    @contextmanager
    def reader():
        con = db.connect(gw.db_path, readonly=True)
        try:
            yield con
        finally:
            con.close()

    @app.post(
        f"{API}/agvs/{{agv}}/pick-requests",
        response_model=PickDecision,
        responses=errors,
        summary="Ask an AGV's safety service for a pick decision (logged before reply)",
    )
    async def pick_request(
        agv: AgvPath, response: Response, body: PickRequestBody | None = None
    ) -> PickDecision:
        body = body or PickRequestBody()
        t0 = time.perf_counter()
        req = PickRequest(
            agv=agv, target=body.target, timeout_s=body.timeout_s or gw.pick_timeout_s
        )
        try:
            d = await asyncio.to_thread(gw.query_pick, req)
        except PickError as exc:
            gw.metrics.inc("forksight_pick_errors_total", agv=agv, code=str(exc.status))
            raise HTTPException(exc.status, exc.detail) from exc
        if d.agv != agv:
            raise HTTPException(502, f"AGV {agv}: reply claims to be from {d.agv}")
        t1 = time.perf_counter()
        try:
            await asyncio.wrap_future(gw.writer.submit_many(gw.decision_rows(d)))
        except Exception as exc:  # no durable log → no decision handed out
            gw.metrics.inc("forksight_pick_errors_total", agv=agv, code="503")
            raise HTTPException(503, f"decision {d.id} could not be logged: {exc}") from exc
        dt = time.perf_counter() - t0
        response.headers["Server-Timing"] = (
            f"bus;dur={1e3 * (t1 - t0):.2f}, db;dur={1e3 * (time.perf_counter() - t1):.2f}, "
            f"decide;dur={d.latency_ms or 0.0:.2f}"
        )
        gw.metrics.inc("forksight_pick_requests_total", agv=agv, decision=d.decision.value)
        gw.metrics.observe("forksight_pick_latency_seconds", dt, agv=agv)
        return d

    @app.post(
        f"{API}/agvs/{{agv}}/outcomes",
        response_model=PickOutcome,
        status_code=201,
        responses={404: {"model": ErrorBody}, 409: {"model": ErrorBody}},
        summary="Report how a pick ended (makes the KPIs real)",
    )
    async def post_outcome(agv: AgvPath, body: OutcomeBody) -> PickOutcome:
        def lookup() -> sqlite3.Row | None:
            with reader() as con:
                return con.execute(
                    "SELECT agv FROM decisions WHERE id=?", (body.decision_id,)
                ).fetchone()

        row = await asyncio.to_thread(lookup)
        if row is None:
            raise HTTPException(404, f"decision {body.decision_id} not found")
        if row["agv"] != agv:
            raise HTTPException(
                409, f"decision {body.decision_id} belongs to AGV {row['agv']}, not {agv}"
            )
        status = body.action_status or (
            "FINISHED" if body.result == OutcomeResult.PICKED else "FAILED"
        )
        o = PickOutcome(
            agv=agv,
            decision_id=body.decision_id,
            result=body.result,
            action_status=status,
            detail=body.detail,
        )
        await asyncio.wrap_future(gw.writer.submit("outcome", db.outcome_row(o)))
        gw.metrics.inc("forksight_outcomes_total", agv=agv, result=o.result.value)
        return o

    @app.get(f"{API}/decisions", response_model=DecisionPage, summary="Decision log (paged)")
    def list_decisions(
        agv: Annotated[str | None, Query(pattern=AGV_RE)] = None,
        decision: Annotated[
            Literal["PICK", "APPROACH", "REJECT", "NO_PALLET"] | None, Query()
        ] = None,
        since_ns: Annotated[int | None, Query(ge=0)] = None,
        until_ns: Annotated[int | None, Query(ge=0)] = None,
        limit: Annotated[int, Query(ge=1, le=1000)] = 50,
        offset: Annotated[int, Query(ge=0)] = 0,
    ) -> DecisionPage:
        where, args = [], []
        for col, op, v in (
            ("agv", "=", agv),
            ("decision", "=", decision),
            ("t_ns", ">=", since_ns),
            ("t_ns", "<", until_ns),
        ):
            if v is not None:
                where.append(f"{col} {op} ?")
                args.append(v)
        w = ("WHERE " + " AND ".join(where)) if where else ""
        with reader() as con:
            total = con.execute(f"SELECT COUNT(*) FROM decisions {w}", args).fetchone()[0]
            rows = con.execute(
                f"SELECT * FROM decisions {w} ORDER BY t_ns DESC, id LIMIT ? OFFSET ?",
                [*args, limit, offset],
            ).fetchall()
        return DecisionPage(
            items=[_decision_summary(r) for r in rows], total=total, limit=limit, offset=offset
        )

    @app.get(
        f"{API}/decisions/{{decision_id}}",
        responses={404: {"model": ErrorBody}},
        summary="One decision with its inputs and outcomes",
    )
    def get_decision(
        decision_id: Annotated[str, Path(min_length=1, max_length=64)],
    ) -> dict[str, Any]:
        with reader() as con:
            r = con.execute("SELECT * FROM decisions WHERE id=?", (decision_id,)).fetchone()
            if r is None:
                raise HTTPException(404, f"decision {decision_id} not found")
            inputs = {
                k: json.loads(b)
                for k, b in con.execute(
                    "SELECT kind, body FROM decision_inputs WHERE decision_id=?", (decision_id,)
                )
            }
            outs = [
                json.loads(o["body"])
                for o in con.execute(
                    "SELECT body FROM outcomes WHERE decision_id=? ORDER BY t_ns", (decision_id,)
                )
            ]
        return {
            "decision": json.loads(r["body"]),
            "source": r["source"],
            "inputs": inputs,
            "outcomes": outs,
        }

    @app.get(f"{API}/kpis", summary="Fleet and per-AGV KPIs (thesis Appendix A definitions)")
    def get_kpis(
        agv: Annotated[str | None, Query(pattern=AGV_RE)] = None,
        window: str = "24h",
    ) -> dict[str, Any]:
        win = parse_window(window)
        since = 0 if win is None else time.time_ns() - int(win * 1e9)
        aw, args = ("AND agv=?", [agv]) if agv else ("", [])
        with reader() as con:
            decs = [
                dict(r)
                for r in con.execute(
                    "SELECT id, agv, decision, pallet, latency_ms FROM decisions"
                    f" WHERE t_ns >= ? {aw}",
                    [since, *args],
                )
            ]
            outs = [
                dict(r)
                for r in con.execute(
                    f"SELECT decision_id, agv, result, t_ns FROM outcomes WHERE t_ns >= ? {aw}",
                    [since, *args],
                )
            ]
        agvs = sorted({d["agv"] for d in decs} | ({agv} if agv else set()))
        per = {
            a: kpis.compute([d for d in decs if d["agv"] == a], [o for o in outs if o["agv"] == a])
            for a in agvs
        }
        return {
            "window": window,
            "window_s": win,
            "definitions": kpis.__doc__.strip(),
            "fleet": kpis.compute(decs, outs),
            "agvs": per,
        }

    @app.get(f"{API}/pallets", summary="Available pallets in world coordinates (merged map)")
    def get_pallets(
        zone: str | None = None,
        site: Annotated[str | None, Query(pattern=AGV_RE)] = None,
    ) -> dict[str, Any]:
        if site is not None and site != gw.site:
            raise HTTPException(
                404, f"site {site!r} is not served by this gateway (site {gw.site!r})"
            )
        if zone is not None and zone not in gw.pallets.zones:
            raise HTTPException(404, f"unknown zone {zone!r}; known: {sorted(gw.pallets.zones)}")
        agv_poses = {}
        for a, hist in list(gw._odom.items()):
            if hist:
                o = hist[-1]
                agv_poses[a] = {"pose": list(o.pose), "covariance": o.covariance, "t_ns": o.t_ns}
        return {
            "site": gw.site,
            "frame_id": "world",
            "pallets": gw.pallets.snapshot(zone),
            "agvs": agv_poses,
        }

    @app.get(f"{API}/agvs", summary="AGVs and which of their services are alive (liveliness)")
    def get_agvs() -> dict[str, Any]:
        now = time.time()
        return {
            "agvs": {
                a: {s: {"alive": True, "since_s": now - t} for s, t in sv.items()}
                for a, sv in gw.alive().items()
                if a != "gateway"
            }
        }

    @app.get("/healthz", response_model=Health)
    def healthz() -> Health:
        with reader() as con:
            v = con.execute("PRAGMA user_version").fetchone()[0]
        st = gw.writer.stats
        ok = v == db.SCHEMA_VERSION and gw.session is not None and st.errors == 0
        return Health(
            status="ok" if ok else "degraded",
            db=str(gw.db_path),
            schema_version=v,
            bus=gw.session is not None,
            uptime_s=time.time() - gw.started,
            writer={
                "submitted": st.submitted,
                "written": st.written,
                "transactions": st.transactions,
                "errors": st.errors,
            },
        )

    @app.get("/metrics", response_class=PlainTextResponse)
    def metrics() -> PlainTextResponse:
        m = gw.metrics
        st = gw.writer.stats
        m.set("forksight_db_rows_written_total", float(st.written))
        m.set("forksight_db_transactions_total", float(st.transactions))
        m.clear_gauge("forksight_service_up")
        for a, sv in gw.alive().items():
            for s in sv:
                m.set("forksight_service_up", 1.0, agv=a, service=s)
        return PlainTextResponse(m.render(), media_type="text/plain; version=0.0.4")

    try:  # the ops dashboard (issue 8) mounts itself at "/" when it is installed
        from dashboard import mount  # type: ignore[attr-defined]
    except ImportError:
        log.warning("dashboard package not installed: API only")
    else:
        try:
            mount(app, gw)
        except Exception:  # a broken dashboard must not take the decision log down
            log.exception("dashboard failed to mount: API only")
    return app
