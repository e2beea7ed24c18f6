"""Pick-request round trip over HTTP → gateway → Zenoh query → safety decide → reply →
durable SQLite commit → HTTP reply, with 10 AGVs live (10 safety service processes).

The safety services are real; their inputs come from a feeder process that publishes, for
each AGV, fused batches at 2 Hz and scans at 1 Hz. The fused identifications are computed once
per AGV by the real laser identifier on a simulated scan and the real fusion, with the camera
evidence synthesised from the true pixel (services.fusion.synthetic) because the camera model
is trained separately. ``safety.require`` is empty here (the feeder is not a laser/fusion
service, and must not pretend to be one with their liveliness tokens).
Target: p99 ≤ 30 ms on loopback."""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _system_common import pct, save  # noqa: E402

from forksight.bus.procs import Fleet  # noqa: E402


def feeder(endpoint: str, agvs: list[str]) -> None:
    import numpy as np

    from calibration.file import default_calibration
    from forksight.bus import codec
    from forksight.bus.config import load_config
    from forksight.bus.keys import Keys
    from forksight.bus.qos import reliable_publisher, sensor_publisher
    from forksight.bus.session import open_session
    from forksight.geometry import Pose2
    from forksight.messages import Timestamp
    from forksight.sim.laser import laser_model, simulate_scan
    from forksight.sim.rig import Rig
    from forksight.sim.scene import PalletInstance, Scene
    from services.fusion.fuse import fuse
    from services.fusion.synthetic import camera_id, laser_id, true_pixel
    from services.laser.identifier import identify

    rig, cal = Rig(), default_calibration()
    data = {}
    for i, a in enumerate(agvs):
        rng = np.random.default_rng(i)
        s = Scene()
        s.add_pallet(PalletInstance("P", Pose2(2.5 + 0.1 * i, 0.05 * i, 0.02)), rng)
        scans = [
            simulate_scan(
                s,
                rig.world_T_laser(Pose2()),
                laser_model("sick_s3000"),
                rng,
                t_ns=time.time_ns(),
                agv=a,
            )
            for _ in range(3)
        ]
        lids = identify(scans, "epal")
        source = "laser identifier"
        if not lids:  # identifier found nothing on this scan: ground truth + its noise model
            truth = rig.world_T_laser(Pose2()).to_pose2().inverse().compose(s.pallets[0].pose)
            cov = np.diag([0.01, 0.01, np.deg2rad(0.5)]) ** 2
            lids = [laser_id(truth.as_array(), cov, rng, t_ns=scans[-1].t_ns, agv=a)]
            source = "synthetic (services.fusion.synthetic.laser_id)"
        cams = []
        for li in lids:
            uv, depth = true_pixel(cal, [[li.x, li.y]])
            cams.append(
                camera_id(
                    uv[0], float(depth[0]), cal, np.diag([4.0, 4.0]), rng, t_ns=scans[-1].t_ns
                )
            )
        fused = fuse(lids, cams, cal, laser_t_ns=scans[-1].t_ns, camera_t_ns=scans[-1].t_ns)
        data[a] = (scans[-1], fused)
        print(
            f"{a}: {len(lids)} laser ids from {source}, confirmed {[f.confirmed for f in fused]}",
            file=sys.stderr,
            flush=True,
        )
    cfg = load_config(None, connect=endpoint)
    cfg["site"] = "bench"
    ses = open_session(cfg)
    pf = {a: reliable_publisher(ses, Keys("bench", a).ident_fused) for a in agvs}
    ps = {a: sensor_publisher(ses, Keys("bench", a).scan) for a in agvs}
    print("feeding", file=sys.stderr, flush=True)
    k = 0
    while True:
        for a in agvs:
            scan, fused = data[a]
            now = time.time_ns()
            b = codec.FusedBatch(
                agv=a,
                timestamp=Timestamp.from_ns(now),
                laser_batch_id=f"L{k}",
                camera_batch_id=f"C{k}",
                items=fused,
            )
            payload, enc = codec.encode_model(b)
            pf[a].put(payload, encoding=enc)
            if k % 2 == 0:
                scan.t_ns = now
                payload, enc = codec.encode_scan(scan)
                ps[a].put(payload, encoding=enc)
        k += 1
        time.sleep(0.5)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--agvs", type=int, default=10)
    ap.add_argument("--requests", type=int, default=600)
    ap.add_argument("--peer", action="store_true", help="services in peer mode (direct links)")
    ap.add_argument("--synchronous", default="FULL", choices=["FULL", "NORMAL"])
    ap.add_argument("--out", default="system_pick")
    a = ap.parse_args()
    agvs = [f"b{i + 1}" for i in range(a.agvs)]
    with tempfile.TemporaryDirectory() as d:
        cfgp = Path(d) / "bench.yaml"
        zen = {"mode": "peer", "listen": ["tcp/127.0.0.1:0"]} if a.peer else {}
        cfgp.write_text(
            yaml.safe_dump(
                {
                    "zenoh": zen,
                    "site": "bench",
                    "safety": {"require": [], "stale_s": 3.0},
                    "gateway": {"pick_timeout_s": 2.0, "synchronous": a.synchronous},
                }
            )
        )
        f = Fleet(Path(d), config=cfgp)
        feed = None
        try:
            f.start_router()
            f.start_gateway()
            for ag in agvs:
                f.start_service(ag, "safety")
            feed_log = Path(d) / "feeder.log"
            feed = subprocess.Popen(
                [sys.executable, __file__, "--feed", f.endpoint, ",".join(agvs)],
                stderr=open(feed_log, "w"),  # noqa: SIM115
            )
            with httpx.Client(timeout=10) as c:
                end = time.monotonic() + 120
                while time.monotonic() < end:
                    up = c.get(f"{f.url}/api/v1/agvs").json()["agvs"]
                    if all("safety" in up.get(x, {}) for x in agvs):
                        break
                    time.sleep(0.5)
                time.sleep(3.0)  # feeder running
                decisions: dict[str, int] = {}
                for i in range(30):  # warm-up
                    c.post(f"{f.url}/api/v1/agvs/{agvs[i % len(agvs)]}/pick-requests", json={})
                seq = []
                parts: dict[str, list[float]] = {"bus": [], "db": [], "decide": []}
                for i in range(a.requests):
                    t0 = time.perf_counter()
                    r = c.post(f"{f.url}/api/v1/agvs/{agvs[i % len(agvs)]}/pick-requests", json={})
                    seq.append(1e3 * (time.perf_counter() - t0))
                    r.raise_for_status()
                    for item in r.headers.get("server-timing", "").split(","):
                        name, _, dur = item.strip().partition(";dur=")
                        if name in parts:
                            parts[name].append(float(dur))
                    dec = r.json()["decision"]
                    decisions[dec] = decisions.get(dec, 0) + 1
                reasons = r.json()["reasons"]
            conc: list[float] = []
            lock = threading.Lock()

            def worker(ag: str) -> None:
                with httpx.Client(timeout=10) as c:
                    for _ in range(a.requests // len(agvs)):
                        t0 = time.perf_counter()
                        c.post(
                            f"{f.url}/api/v1/agvs/{ag}/pick-requests", json={}
                        ).raise_for_status()
                        with lock:
                            conc.append(1e3 * (time.perf_counter() - t0))

            ths = [threading.Thread(target=worker, args=(ag,)) for ag in agvs]
            t0 = time.perf_counter()
            for t in ths:
                t.start()
            for t in ths:
                t.join()
            wall = time.perf_counter() - t0
            safety_ms = []
            import sqlite3

            con = sqlite3.connect(f.db)
            safety_ms = [
                r[0]
                for r in con.execute(
                    "SELECT latency_ms FROM decisions WHERE latency_ms IS NOT NULL"
                )
            ]
            inputs = [ln for ln in feed_log.read_text().splitlines() if "laser ids" in ln]
        finally:
            if feed is not None:
                feed.terminate()
                feed.wait(10)
            f.stop()
    save(
        a.out,
        {
            "agvs": a.agvs,
            "zenoh_mode": "peer" if a.peer else "client",
            "sqlite_synchronous": a.synchronous,
            "inputs": inputs,
            "sequential_round_robin_ms": pct(seq),
            "sequential_breakdown_ms": {k: pct(v) for k, v in parts.items() if v},
            "concurrent_one_client_per_agv_ms": pct(conc) | {"throughput_per_s": len(conc) / wall},
            "safety_decide_ms": pct(safety_ms),
            "decisions": decisions,
            "last_reasons": reasons,
            "target": "p99 <= 30 ms with 10 AGVs live",
        },
    )


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--feed":
        feeder(sys.argv[2], sys.argv[3].split(","))
    else:
        main()
