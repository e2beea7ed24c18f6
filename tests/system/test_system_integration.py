"""Real processes over real Zenoh on loopback: router + gateway + one AGV stack.

Done-when of issue 7: a pick request over HTTP returns a decision that is in SQLite with
its inputs; killing the laser service makes the next pick request answer a clear REJECT/
unavailable; restarting it recovers; MCAP record → replay reproduces the identifications.
"""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
import yaml

from forksight.bus.mcap_io import read_native
from forksight.bus.procs import Fleet

pytestmark = [pytest.mark.integration, pytest.mark.timeout(170)]

AGV = "t1"
CONFIG = {
    "site": "itest",
    "laser": {"scans": 3, "window_s": 1.0},
    "fusion": {"wait_camera_s": 0.1},
    "safety": {"stale_s": 3.0, "require": ["laser", "fusion"]},
    "gateway": {"pick_timeout_s": 2.0, "synchronous": "NORMAL"},
    # standing 1.8 m squarely in front of pallet P00 of the fleet world (fork face at x = 8)
    "sim": {
        "mission": False,
        "camera": False,
        "laser_hz": 4.0,
        "odom_hz": 5.0,
        "seed": 3,
        "start_pose": [6.2, 0.0, 0.0],
    },
}
# the stack this test runs as processes (compared with docker-compose.yml below)
STARTED = {
    ("router",),
    ("gateway",),
    ("laser",),
    ("fusion",),
    ("safety",),
    ("sim-agv",),
    ("camera",),
}


def wait_for(pred, timeout: float, what: str, step: float = 0.2):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(step)
    raise AssertionError(f"timed out waiting for {what}")


def alive(url: str) -> dict:
    return httpx.get(f"{url}/api/v1/agvs", timeout=5).json()["agvs"]


def n_fused(db: Path, agv: str) -> int:
    con = sqlite3.connect(db)
    try:
        return con.execute(
            "SELECT COUNT(*) FROM identifications WHERE agv=? AND kind='fused'", (agv,)
        ).fetchone()[0]
    finally:
        con.close()


def pick(url: str) -> httpx.Response:
    return httpx.post(f"{url}/api/v1/agvs/{AGV}/pick-requests", json={}, timeout=10)


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    d = tmp_path_factory.mktemp("fleet")
    cfg = d / "agv.yaml"
    cfg.write_text(yaml.safe_dump(CONFIG))
    f = Fleet(d, config=cfg)
    try:
        f.start_router()
        f.start_gateway()
        f.start_agv(AGV, ["laser", "fusion", "safety", "sim-agv"])
        wait_for(
            lambda: {"laser", "fusion", "safety", "sim-agv"} <= set(alive(f.url).get(AGV, {})),
            40,
            "the AGV stack to be alive",
        )
        wait_for(lambda: n_fused(f.db, AGV) >= 2, 40, "fused identifications in SQLite")
        yield f
    finally:
        f.stop()
        for p in sorted(d.glob("*.log")):
            tail = p.read_text(errors="replace")[-1500:]
            print(f"--- {p.name}\n{tail}", file=sys.stderr)


def test_pick_decision_is_logged_with_inputs(fleet):
    r = pick(fleet.url)
    assert r.status_code == 200, r.text
    d = r.json()
    assert d["agv"] == AGV and d["decision"] in ("PICK", "APPROACH", "REJECT", "NO_PALLET")
    assert not any(x.startswith("unavailable") for x in d["reasons"])
    kinds = {i["kind"] for i in d["inputs"]}
    assert {"fused", "laser", "scan"} <= kinds
    con = sqlite3.connect(fleet.db)
    row = con.execute("SELECT decision, body FROM decisions WHERE id=?", (d["id"],)).fetchone()
    assert row is not None and row[0] == d["decision"]
    assert json.loads(row[1])["request_id"] == d["request_id"]
    stored = {
        k
        for (k,) in con.execute("SELECT kind FROM decision_inputs WHERE decision_id=?", (d["id"],))
    }
    assert {"fused", "laser", "scan", "odom"} <= stored
    det = httpx.get(f"{fleet.url}/api/v1/decisions/{d['id']}", timeout=5).json()
    fused_in = det["inputs"]["fused"]
    assert fused_in["id"] in {i["id"] for i in d["inputs"]}


def test_unknown_agv_is_503_not_a_hang(fleet):
    r = httpx.post(
        f"{fleet.url}/api/v1/agvs/ghost/pick-requests", json={"timeout_s": 0.5}, timeout=10
    )
    assert r.status_code == 503
    assert "ghost" in r.json()["detail"]


def test_frozen_safety_service_is_504_within_timeout(fleet):
    """A safety process that is alive (token still there) but not answering: SIGSTOP it."""
    import signal

    p = fleet.procs[f"{AGV}-safety"].popen
    p.send_signal(signal.SIGSTOP)
    try:
        r = httpx.post(
            f"{fleet.url}/api/v1/agvs/{AGV}/pick-requests", json={"timeout_s": 0.5}, timeout=10
        )
    finally:
        p.send_signal(signal.SIGCONT)
    assert r.status_code == 504, r.text
    assert "did not answer" in r.json()["detail"]
    wait_for(lambda: pick(fleet.url).status_code == 200, 20, "safety to answer again")


def test_laser_down_rejects_then_recovers(fleet):
    fleet.procs[f"{AGV}-laser"].kill()  # a crash, not a clean stop
    wait_for(lambda: "laser" not in alive(fleet.url).get(AGV, {}), 20, "laser liveliness to drop")
    r = pick(fleet.url)
    assert r.status_code == 200, r.text
    d = r.json()
    assert d["decision"] == "REJECT"
    assert any(x.startswith("unavailable") and "laser" in x for x in d["reasons"])
    assert d["flags"]["pallet"] is False
    before = n_fused(fleet.db, AGV)
    fleet.start_service(AGV, "laser")
    wait_for(lambda: "laser" in alive(fleet.url).get(AGV, {}), 30, "laser to come back")
    wait_for(lambda: n_fused(fleet.db, AGV) > before + 1, 30, "new identifications")
    r = pick(fleet.url)
    assert r.status_code == 200
    assert not any(x.startswith("unavailable") for x in r.json()["reasons"])


def _laser_batches(path: Path, agv: str) -> dict[tuple[str, ...], list]:
    out = {}
    for key, _schema, data, _t in read_native(path):
        if key.endswith(f"/agv/{agv}/ident/laser"):
            b = json.loads(data)
            out[tuple(b["scan_ids"])] = [
                (i["x"], i["y"], i["theta"], i["covariance"]) for i in b["items"]
            ]
    return out


def test_mcap_record_replay_reproduces_identifications(fleet, tmp_path):
    rec = tmp_path / "live.mcap"
    base = [sys.executable, "-m", "forksight"]
    common = ["--connect", fleet.endpoint, "--config", str(fleet.config)]
    subprocess.run(
        [*base, "record", "--agv", AGV, str(rec), "--duration", "6", *common],
        check=True,
        capture_output=True,
        timeout=60,
    )
    live = _laser_batches(rec, AGV)
    assert len(live) >= 3
    keys_in = {k for k, *_ in read_native(rec)}
    assert f"forksight/itest/agv/{AGV}/sensor/scan" in keys_in
    # replay the recorded scans as another AGV whose laser service is fresh
    fleet.start_service("r1", "laser")
    wait_for(lambda: "laser" in alive(fleet.url).get("r1", {}), 30, "replay laser service")
    out = tmp_path / "replayed.mcap"
    recorder = subprocess.Popen(
        [*base, "record", "--agv", "r1", str(out), "--duration", "20", *common],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    time.sleep(1.5)  # recorder subscribed
    subprocess.run(
        [
            *base,
            "replay",
            str(rec),
            "--agv",
            "r1",
            "--speed",
            "1",
            "--topics",
            "sensor/scan,sensor/odom",
            *common,
        ],
        check=True,
        capture_output=True,
        timeout=60,
    )
    time.sleep(1.5)
    recorder.terminate()
    recorder.wait(20)
    fleet.procs["r1-laser"].stop()
    again = _laser_batches(out, "r1")
    common_keys = set(live) & set(again)
    assert len(common_keys) >= 3, (len(live), len(again))
    for k in common_keys:
        assert again[k] == live[k]
    assert any(live[k] for k in common_keys), "the recording should contain pallets"


def test_camera_service_process_starts_or_says_why(fleet):
    """The camera needs its trained model; without it the process must exit 3 with one clear
    line (no fake detector), with it the service must come up on the bus."""
    from services.camera.identifier import DetectorConfig

    p = fleet.start_service(AGV, "camera")
    if Path(DetectorConfig().model).is_file():
        wait_for(lambda: "camera" in alive(fleet.url).get(AGV, {}), 30, "camera service")
        try:
            _dark_frames_are_averaged_while_standing(fleet)
        finally:
            p.stop()
    else:
        assert p.popen.wait(60) in (2, 3)  # bad input (missing file) / missing algorithm
        log = Path(p.log).read_text()
        assert "camera model" in log and "Traceback" not in log


def _dark_frames_are_averaged_while_standing(fleet) -> None:
    """The vehicle stands (sim-agv without a mission): the camera service identifies the
    k-th dark frame of a still window on a k-frame burst (camera.yaml burst_frames: 3), a
    bright frame alone (services/camera/burst.py)."""
    import numpy as np

    from forksight.bus import codec
    from forksight.bus.keys import Keys
    from forksight.bus.qos import Inbox, sensor_publisher, subscribe
    from forksight.bus.session import open_session
    from forksight.messages import CameraImage, Timestamp

    keys = Keys(CONFIG["site"], AGV)
    ses = open_session({"zenoh": {"mode": "client", "connect": [fleet.endpoint], "listen": []}})
    try:
        inbox = Inbox(size=16, ring=True)
        sub = subscribe(ses, keys.ident_camera, inbox)
        pub = sensor_publisher(ses, keys.image)
        time.sleep(1.0)  # routes declared
        rng = np.random.default_rng(5)
        t0 = time.time_ns()
        got = []
        for i, level in enumerate((18, 18, 18, 18, 120)):
            img = np.clip(rng.normal(level, 8.0, (768, 1024, 3)), 0, 255).astype(np.uint8)
            meta = CameraImage(agv=AGV, timestamp=Timestamp.from_ns(t0 + i * 300_000_000),
                               width=1024, height=768, format="raw_bgr8",
                               publish_time=Timestamp.now())
            data, enc, att = codec.encode_image(meta, img.tobytes())
            pub.put(data, encoding=enc, attachment=att)

            def batch(image_id=meta.id):
                for m in inbox.drain():
                    b = codec.decode_model(m.payload, codec.CameraIdentBatch)
                    if b.image_id == image_id:
                        return b
                return None

            b = wait_for(batch, 30, f"camera batch of frame {i}")
            assert b.error is None, b.error
            got.append(b.frames)
        assert got == [1, 2, 3, 3, 1]
        sub.undeclare()
        pub.undeclare()
    finally:
        ses.close()


def test_compose_services_are_the_processes_tested():
    compose = yaml.safe_load(Path("docker-compose.yml").read_text())
    cmds = set()
    for name, svc in compose["services"].items():
        cmd = svc["command"]
        assert cmd[0] == "serve", f"{name}: compose command must be `forksight serve …`"
        cmds.add((cmd[1],))
        assert "--config" in cmd
        if cmd[1] not in ("router", "gateway"):
            assert "--agv" in cmd, name
    assert cmds <= STARTED, cmds - STARTED


def test_compose_file_is_valid():
    import shutil

    if subprocess.run(["docker", "compose", "version"], capture_output=True).returncode == 0:
        cmd = ["docker", "compose", "-f", "docker-compose.yml", "config", "-q"]
    elif shutil.which("docker-compose"):
        cmd = ["docker-compose", "-f", "docker-compose.yml", "config", "-q"]
    else:
        pytest.fail(
            "neither `docker compose` nor `docker-compose` is installed "
            "(`make compose-check` installs Debian's docker-compose)"
        )
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
