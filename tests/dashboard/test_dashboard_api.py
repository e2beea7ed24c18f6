"""Dashboard endpoints without the bus: pictures redrawn from stored decisions, time-series
KPIs, alerts, liveliness history, kept images."""

from __future__ import annotations

import json
import os

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from calibration.file import default_calibration
from forksight.bus import codec
from forksight.bus.config import load_config
from forksight.messages import (
    CameraIdentification,
    FusedIdentification,
    PickRequest,
)
from forksight.sim.agv_service import fleet_world, station
from forksight.sim.laser import laser_model, simulate_scan
from forksight.sim.rig import Rig
from services.fusion.fuse import fuse
from services.gateway import kpis
from services.gateway.api import create_app
from services.gateway.core import Gateway
from services.gateway.dashboard_api import (
    DEFAULT_ALERTS,
    ImageStore,
    Liveliness,
    bucket_kpis,
    evaluate_alerts,
)
from services.safety.policy import SafetyConfig, decide
from services.safety.synthetic import make_fused

AGV = "agv1"


def _scene_decision(seed: int = 4):
    """A simulated scan of the shared warehouse row and the pallet it sees, identified at its
    true pose with a laser-like covariance (the laser identifier has its own tests), then the
    real safety policy — what the gateway stores for a decision without camera."""
    scene = fleet_world(3)
    rig = Rig()
    rng = np.random.default_rng(seed)
    vehicle = station(scene, 1, rng)
    w_T_l = rig.world_T_laser(vehicle)
    scan = simulate_scan(scene, w_T_l, laser_model("sick_s3000"), rng, t_ns=1_000_000_000,
                         agv=AGV)
    truth = w_T_l.to_pose2().inverse().compose(scene.pallets[1].pose)
    f = make_fused(truth.x, truth.y, truth.theta, confirmed=False)
    li = f.laser.model_copy(update={"agv": AGV, "scan_ids": [scan.id]})
    cal = default_calibration(AGV)
    fused = fuse([li], [], cal)  # the fusion service's projection, no camera ids
    assert fused and fused[0].projected is not None
    req = PickRequest(agv=AGV)
    d = decide(req, fused, cal, scan=scan, config=SafetyConfig())
    lb = codec.LaserIdentBatch(agv=AGV, scan_ids=[scan.id], items=[li])
    fb = codec.FusedBatch(agv=AGV, laser_batch_id=lb.id, items=fused)
    return d, {"fused": fb.model_dump_json(), "laser": lb.model_dump_json(),
               "scan": json.dumps(scan.to_dict())}


@pytest.fixture()
def app(tmp_path):
    cfg = load_config(None)
    cfg["gateway"]["db"] = str(tmp_path / "gw.db")
    q = tmp_path / "qual"
    q.mkdir()
    (q / "laser.md").write_text("# Laser\n\n| a | b |\n|---|---|\n| 1 | 2 |\n")
    (q / "laser.json").write_text(json.dumps({"all": {"requests": 10, "true": 9}}))
    (q / "broken.json").write_text("{not json")
    cfg["gateway"]["dashboard"] = {"qualification_dir": str(q),
                                   "alerts": {"impact_rate": {"max": 0.01, "min_samples": 2}}}
    gw = Gateway(cfg, connect_bus=False)
    with TestClient(create_app(gw)) as c:
        c.gw = gw
        yield c
    gw.close()


def _store(gw, d, inputs):
    from services.gateway import db

    rows = [("decision", db.decision_row(d, "http"))]
    rows += [("input", (d.id, k, b)) for k, b in inputs.items()]
    gw.writer.submit_many(rows).result(10)


def test_pictures_are_drawn_from_the_stored_decision(app):
    d, inputs = _scene_decision()
    assert d.flags.pallet and d.p_safe is not None
    _store(app.gw, d, inputs)
    idx = app.get(f"/api/v1/decisions/{d.id}/pictures").json()
    assert [p["name"] for p in idx["pictures"]] == ["camera", "scan", "chain", "region"]
    assert all(p["available"] for p in idx["pictures"]), idx
    assert idx["image_kept"] is False
    for p in idx["pictures"]:
        r = app.get(p["url"])
        assert r.status_code == 200 and r.headers["content-type"] == "image/png"
        img = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR)
        assert img is not None and img.shape[0] > 300 and img.shape[1] > 400
        assert img.std() > 5, f"{p['name']}: picture is blank"


def test_redrawn_safety_check_reproduces_the_decision(app):
    """Fig. 6.13/6.15 must show the P the decision was taken on, not a different one."""
    from dashboard.pictures import DecisionData, reassess

    d, inputs = _scene_decision(seed=9)
    data = DecisionData(json.loads(d.model_dump_json()), {k: json.loads(v)
                                                          for k, v in inputs.items()})
    a = reassess(data, default_calibration(AGV), SafetyConfig())
    assert a.safety.p_safe == pytest.approx(d.p_safe, abs=1e-9)
    assert data.notes == []
    other = DecisionData(json.loads(d.model_dump_json()), {k: json.loads(v)
                                                           for k, v in inputs.items()})
    reassess(other, default_calibration(AGV), SafetyConfig(x_sigma=2.0))
    assert any("configuration" in n for n in other.notes)  # a different config is said aloud


def test_decision_without_pallet_says_what_is_missing(app):
    cal = default_calibration(AGV)
    d = decide(PickRequest(agv=AGV), [], cal)
    _store(app.gw, d, {})
    idx = app.get(f"/api/v1/decisions/{d.id}/pictures").json()
    miss = {p["name"]: p["missing"] for p in idx["pictures"] if not p["available"]}
    assert set(miss) == {"camera", "scan", "chain", "region"}
    r = app.get(f"/api/v1/decisions/{d.id}/pictures/region.png")
    assert r.status_code == 404 and "no identified pallet" in r.json()["detail"]
    assert app.get("/api/v1/decisions/nope/pictures").status_code == 404
    assert app.get(f"/api/v1/decisions/{d.id}/pictures/other.png").status_code == 422


def test_camera_picture_draws_red_laser_and_blue_camera_ellipses(tmp_path):
    from dashboard.pictures import DecisionData, camera_picture

    d, inputs = _scene_decision()
    fb = json.loads(inputs["fused"])
    f = FusedIdentification.model_validate(fb["items"][0])
    cam = CameraIdentification(agv=AGV, bbox=(420, 300, 620, 420), peak=(515, 372),
                               covariance=[[64.0, 0.0], [0.0, 36.0]], score=1.2, accepted=True,
                               image_id="img1")
    f = f.model_copy(update={"camera": cam, "projected": (500.0, 360.0),
                             "projected_covariance": [[200.0, 30.0], [30.0, 120.0]],
                             "mahalanobis": 1.1, "confirmed": True})
    fb["items"] = [json.loads(f.model_dump_json())]
    dec = json.loads(d.model_dump_json())
    dec["inputs"] = [r for r in dec["inputs"] if r["kind"] != "fused_identification"]
    dec["inputs"].append({"kind": "fused_identification", "id": f.id,
                          "timestamp": {"sec": 1, "nsec": 0}})
    # the image goes through the gateway's image store (PNG in → JPEG kept → decoded)
    store = ImageStore(tmp_path / "img")
    gray = np.full((768, 1024, 3), 128, np.uint8)
    ok, png = cv2.imencode(".png", gray)
    store.add(AGV, "img1", "png", 1024, 768, png.tobytes())
    assert store.keep(dec["id"], AGV, "img1") and not store.keep("x", AGV, "unknown")
    small = ImageStore(tmp_path / "few", max_kept=2)  # retention: only the newest are kept
    small.add(AGV, "img1", "png", 1024, 768, png.tobytes())
    for i in range(4):
        assert small.keep(f"d{i}", AGV, "img1")
        os.utime(small.path(f"d{i}"), (1000.0 + i, 1000.0 + i))
    small._prune()
    assert sorted(p.stem for p in small.dir.glob("*.jpg")) == ["d2", "d3"]
    img = store.load(dec["id"])
    assert img.shape == (768, 1024, 3)
    out = camera_picture(DecisionData(dec, {"fused": fb}, img))
    pic = cv2.imdecode(np.frombuffer(out, np.uint8), cv2.IMREAD_COLOR).astype(int)
    b, g, r = pic[..., 0], pic[..., 1], pic[..., 2]
    assert np.count_nonzero((r > 180) & (b < 110) & (g < 110)) > 50  # red: laser projection
    assert np.count_nonzero((b > 180) & (r < 90)) > 50  # blue: camera peak covariance


def _rows(t_ns, n, pallet=True, dec="PICK", agv=AGV, start=0):
    return [{"id": f"d{start + i}", "agv": agv, "t_ns": t_ns, "decision": dec, "pallet": pallet,
             "latency_ms": 1.0 + i} for i in range(n)]


def test_bucket_kpis_add_up_and_attribute_outcomes_to_the_decision():
    t0, t1 = 0, 4_000_000_000
    decs = _rows(500_000_000, 3) + _rows(3_500_000_000, 2, start=3)
    outs = [{"decision_id": "d0", "agv": AGV, "result": "picked", "t_ns": 3_900_000_000},
            {"decision_id": "d3", "agv": AGV, "result": "impact", "t_ns": 3_900_000_000}]
    ts = bucket_kpis(decs, outs, t0, t1, 4)
    s = ts["series"]
    assert ts["bucket_s"] == pytest.approx(1.0)
    assert s["requests"] == [3, 0, 0, 2]
    # the outcome of d0 arrived in the last bucket but belongs to the first decision's bucket
    assert s["identification_ratio"] == [1.0, None, None, 0.0]
    assert s["pick_success_rate"] == [1.0, None, None, 0.0]
    assert s["impact_rate"][3] == 1.0
    whole = bucket_kpis(decs, outs, t0, t1, 1)["series"]
    ref = kpis.compute(decs, outs)
    for k in ("identification_ratio", "efficiency", "pick_success_rate", "requests"):
        assert whole[k][0] == ref[k]


def test_alerts_respect_limits_samples_and_services():
    ok = kpis.compute(_rows(1, 10), [{"decision_id": f"d{i}", "agv": AGV, "result": "picked",
                                      "t_ns": 2} for i in range(10)])
    bad_rows = _rows(1, 10, agv="agv2", start=100)
    bad = kpis.compute(bad_rows, [{"decision_id": f"d{100 + i}", "agv": "agv2",
                                   "result": "impact" if i < 3 else "picked", "t_ns": 2}
                                  for i in range(10)])
    few = kpis.compute(_rows(1, 1, agv="agv3", start=200),
                       [{"decision_id": "d200", "agv": "agv3", "result": "no_pallet_found",
                         "t_ns": 2}])
    kp = {"fleet": ok, "agvs": {AGV: ok, "agv2": bad, "agv3": few}}
    services = {AGV: {"laser": {"alive": True, "changed": 1.0}},
                "agv2": {"laser": {"alive": False, "changed": 5.0},
                         "fusion": {"alive": True, "changed": 1.0}}}
    al = evaluate_alerts(kp, services, DEFAULT_ALERTS, ("laser", "fusion"))
    kpi_alerts = {(a["scope"], a["kpi"]) for a in al if a["kpi"]}
    assert ("agv2", "impact_rate") in kpi_alerts and ("agv2", "identification_ratio") in kpi_alerts
    assert not any(s == AGV or s == "fleet" for s, _ in kpi_alerts)
    assert not any(s == "agv3" for s, _ in kpi_alerts)  # 1 sample < min_samples (except impact)
    svc = {(a["scope"], a["service"], a["since"]) for a in al if not a["kpi"]}
    assert ("agv2", "laser", 5.0) in svc  # went down
    assert (AGV, "fusion", None) in svc  # never came up while the AGV is alive


def test_liveliness_keeps_services_that_went_down():
    lv = Liveliness()
    lv.update(AGV, "laser", True, 10.0)
    lv.update(AGV, "laser", False, 20.0)
    snap = lv.snapshot({AGV: {"fusion": 12.0}})
    assert snap[AGV]["laser"] == {"alive": False, "changed": 20.0}
    assert snap[AGV]["fusion"]["alive"] is True


def test_timeseries_alerts_floorplan_qualification_endpoints(app):
    d, inputs = _scene_decision()
    _store(app.gw, d, inputs)
    ts = app.get("/api/v1/kpis/timeseries?window=1h&buckets=6").json()
    assert len(ts["t"]) == 6 and sum(ts["series"]["requests"]) == 1
    assert app.get("/api/v1/kpis/timeseries?window=bad").status_code == 422
    al = app.get("/api/v1/alerts?window=24h").json()
    assert al["rules"]["impact_rate"] == {"max": 0.01, "min_samples": 2}  # from the config
    assert al["rules"]["efficiency"] == DEFAULT_ALERTS["efficiency"]
    fp = app.get("/api/v1/floorplan").json()
    assert fp["frame_id"] == "world" and any(o["kind"] == "wall" for o in fp["objects"])
    assert "epal" in fp["profiles"]
    q = {f["name"]: f for f in app.get("/api/v1/qualification").json()["files"]}
    assert q["laser.md"]["markdown"].startswith("# Laser")
    assert q["laser.json"]["data"]["all"]["true"] == 9
    assert "unreadable" in q["broken.json"]["error"]
    assert app.get("/api/v1/identifications/latest").json()["items"] == []
    for page in ("/", "/live", "/map", "/qualification", f"/decisions/{d.id}"):
        r = app.get(page)
        assert r.status_code == 200 and "<html" in r.text
    js = app.get("/static/vendor/plotly.min.js")
    assert js.status_code == 200 and len(js.content) > 1_000_000


def test_stream_cursor_delivers_every_decision_once_in_log_order(app):
    """The SSE feed follows the log by rowid: bursts larger than a page, filters, backlog."""
    from forksight.messages import Decision, PickDecision
    from services.gateway import db
    from services.gateway.dashboard_api import stream_fetch

    def burst(n: int, start: int) -> list[str]:
        ds = [PickDecision(agv=("agv1", "agv2")[i % 2], request_id=f"r{start + i}",
                           decision=Decision.NO_PALLET) for i in range(n)]
        app.gw.writer.submit_many([("decision", db.decision_row(d, "bus")) for d in ds]
                                  ).result(10)
        return [d.id for d in ds]

    con = db.connect(app.gw.db_path, readonly=True)
    try:
        first = burst(5, 0)
        cur, items = stream_fetch(con, None, backlog=3)
        assert [i["id"] for i in items] == first[-3:]
        cur2, items = stream_fetch(con, None)
        assert items == [] and cur2 == cur
        ids = burst(450, 5)
        seen: list[str] = []
        for _ in range(10):
            cur, items = stream_fetch(con, cur, limit=200)
            seen += [i["id"] for i in items]
        assert seen == ids  # nothing lost, nothing twice, commit order
        ids2 = burst(20, 500)
        _, items = stream_fetch(con, cur, agv="agv2")
        assert [i["id"] for i in items] == ids2[1::2]
        assert all(i["agv"] == "agv2" for i in items)
    finally:
        con.close()
