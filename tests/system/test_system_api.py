"""Gateway HTTP API without the bus: clear 4xx, durable outcomes, metrics hygiene."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from forksight.bus.config import load_config
from forksight.messages import Decision, Flags, PickDecision
from services.gateway import db
from services.gateway.api import create_app
from services.gateway.core import Gateway
from services.gateway.metrics import Registry


@pytest.fixture()
def client(tmp_path):
    cfg = load_config(None)
    cfg["gateway"]["db"] = str(tmp_path / "gw.db")
    cfg["gateway"]["zones"] = {"A": [0, 0, 10, 10]}
    gw = Gateway(cfg, connect_bus=False)
    d = PickDecision(
        agv="agv1",
        request_id="r1",
        decision=Decision.PICK,
        p_safe=0.999,
        flags=Flags(pallet=True, forkable=True, visible=True, confirmed=True),
        latency_ms=3.0,
    )
    gw.writer.submit_many(gw.decision_rows(d)).result(5)
    with TestClient(create_app(gw)) as c:
        c.decision = d
        c.gw = gw
        yield c
    gw.close()


@pytest.mark.parametrize(
    "path,body,code",
    [
        ("/api/v1/agvs/bad id/pick-requests", {}, 422),
        ("/api/v1/agvs/agv1/pick-requests", {"timeout_s": 60}, 422),
        ("/api/v1/agvs/agv1/pick-requests", {"timeout_s": 0}, 422),
        ("/api/v1/agvs/agv1/pick-requests", {"surprise": 1}, 422),
        ("/api/v1/agvs/agv1/pick-requests", {"target": [1.0]}, 422),
        ("/api/v1/agvs/agv1/outcomes", {"decision_id": "x", "result": "exploded"}, 422),
        ("/api/v1/agvs/agv1/outcomes", {"result": "picked"}, 422),
        ("/api/v1/agvs/agv1/outcomes", {"decision_id": "nope", "result": "picked"}, 404),
    ],
)
def test_post_4xx(client, path, body, code):
    r = client.post(path, json=body)
    assert r.status_code == code, r.text
    assert "detail" in r.json()


def test_pick_without_bus_is_503_with_reason(client):
    r = client.post("/api/v1/agvs/agv1/pick-requests", json={})
    assert r.status_code == 503
    assert "bus" in r.json()["detail"]


def test_outcome_for_other_agv_is_409_and_own_is_durable(client):
    did = client.decision.id
    r = client.post("/api/v1/agvs/agv2/outcomes", json={"decision_id": did, "result": "picked"})
    assert r.status_code == 409
    r = client.post("/api/v1/agvs/agv1/outcomes", json={"decision_id": did, "result": "picked"})
    assert r.status_code == 201
    assert r.json()["action_status"] == "FINISHED"
    con = db.connect(client.gw.db_path)
    assert (
        con.execute("SELECT result FROM outcomes WHERE decision_id=?", (did,)).fetchone()[0]
        == "picked"
    )
    k = client.get("/api/v1/kpis?agv=agv1&window=1h").json()["agvs"]["agv1"]
    assert k["pick_success_rate"] == 1.0 and k["identification_ratio"] == 1.0


@pytest.mark.parametrize(
    "url,code",
    [
        ("/api/v1/decisions?limit=0", 422),
        ("/api/v1/decisions?limit=5000", 422),
        ("/api/v1/decisions?decision=MAYBE", 422),
        ("/api/v1/decisions?agv=a%20b", 422),
        ("/api/v1/decisions/doesnotexist", 404),
        ("/api/v1/kpis?window=forever", 422),
        ("/api/v1/kpis?window=0h", 422),
        ("/api/v1/pallets?zone=Z", 404),
        ("/api/v1/pallets?site=elsewhere", 404),
    ],
)
def test_get_4xx(client, url, code):
    r = client.get(url)
    assert r.status_code == code, r.text
    assert "detail" in r.json()


def test_decision_list_detail_and_openapi(client):
    page = client.get("/api/v1/decisions?agv=agv1&decision=PICK").json()
    assert page["total"] == 1 and page["items"][0]["id"] == client.decision.id
    assert client.get("/api/v1/decisions?agv=agv9").json()["total"] == 0
    det = client.get(f"/api/v1/decisions/{client.decision.id}").json()
    assert det["decision"]["p_safe"] == pytest.approx(0.999)
    spec = client.get("/openapi.json").json()
    for p in (
        "/api/v1/agvs/{agv}/pick-requests",
        "/api/v1/agvs/{agv}/outcomes",
        "/api/v1/pallets",
        "/api/v1/kpis",
        "/api/v1/decisions",
        "/api/v1/decisions/{decision_id}",
        "/healthz",
    ):
        assert p in spec["paths"]


def test_kpis_empty_window_and_pallets_ok(client):
    k = client.get("/api/v1/kpis?window=all").json()
    assert k["fleet"]["requests"] == 1
    assert k["fleet"]["identification_ratio"] is None  # no outcome yet: no data, not 0 %
    assert client.get("/api/v1/pallets?zone=A").json()["pallets"] == []


def test_metrics_text_has_no_ids(client):
    did = client.decision.id
    client.post("/api/v1/agvs/agv1/outcomes", json={"decision_id": did, "result": "impact"})
    text = client.get("/metrics").text
    assert 'forksight_outcomes_total{agv="agv1",result="impact"} 1' in text
    assert did not in text
    assert "# TYPE forksight_pick_latency_seconds histogram" in text


def test_registry_rejects_unbounded_labels_and_renders_histogram():
    m = Registry()
    with pytest.raises(ValueError):
        m.inc("x_total", pallet_id="P1")
    with pytest.raises(ValueError):
        m.describe("requests", "counter", "bad name")
    m.describe("lat_seconds", "histogram", "h")
    for v in (0.004, 0.02, 7.0):
        m.observe("lat_seconds", v, agv="a")
    t = m.render()
    assert 'lat_seconds_bucket{agv="a",le="0.005"} 1' in t
    assert 'lat_seconds_bucket{agv="a",le="0.03"} 2' in t
    assert 'lat_seconds_bucket{agv="a",le="+Inf"} 3' in t
    assert 'lat_seconds_count{agv="a"} 3' in t
