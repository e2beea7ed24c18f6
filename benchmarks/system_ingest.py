"""Gateway ingest: decisions published on the bus by a separate process (10 AGV keys,
reliable/blocking QoS) → gateway subscriber → single batched SQLite writer (WAL,
synchronous=FULL). Target ≥ 2,000 decisions/s sustained with zero loss (count in = rows out).

Two runs: a paced run at --rate for --seconds (is the rate sustained: does the log keep up?)
and an unpaced burst (the ceiling)."""

from __future__ import annotations

import argparse
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _system_common import save  # noqa: E402

from forksight.bus.procs import Fleet  # noqa: E402


def publish(endpoint: str, site: str, n: int, rate: float, agvs: int) -> None:
    """Runs in the publisher subprocess."""
    from forksight.bus import codec
    from forksight.bus.config import load_config
    from forksight.bus.keys import Keys
    from forksight.bus.qos import reliable_publisher
    from forksight.bus.session import open_session
    from forksight.messages import Decision, Flags, PickDecision

    cfg = load_config(None, connect=endpoint)
    s = open_session(cfg)
    pubs = [reliable_publisher(s, Keys(site, f"b{i}").decision) for i in range(agvs)]
    time.sleep(1.0)  # let the gateway's subscription reach us
    t0 = time.perf_counter()
    for i in range(n):
        if rate > 0:
            due = t0 + i / rate
            while time.perf_counter() < due:
                time.sleep(max(0.0, min(0.001, due - time.perf_counter())))
        d = PickDecision(
            agv=f"b{i % agvs}",
            request_id=f"r{i}",
            decision=Decision.REJECT,
            p_safe=0.5,
            flags=Flags(pallet=True),
            reasons=["bench"],
            latency_ms=1.0,
        )
        data, enc = codec.encode_model(d)
        pubs[i % agvs].put(data, encoding=enc)
    dt = time.perf_counter() - t0
    print(f"published {n} in {dt:.3f} s = {n / dt:.0f}/s", file=sys.stderr)
    time.sleep(1.0)
    s.close()


def count(db: Path) -> int:
    con = sqlite3.connect(db)
    try:
        return con.execute("SELECT COUNT(*) FROM decisions").fetchone()[0]
    except sqlite3.OperationalError:
        return 0
    finally:
        con.close()


def run_once(f: Fleet, n: int, rate: float, agvs: int, offset: int) -> dict:
    t0 = time.perf_counter()
    pub = subprocess.Popen(
        [sys.executable, __file__, "--publish", f.endpoint, str(n), str(rate), str(agvs)],
        stderr=subprocess.PIPE,
        text=True,
    )
    samples = []
    last, last_change = offset, time.perf_counter()
    while True:
        time.sleep(0.25)
        c = count(f.db)
        now = time.perf_counter()
        samples.append((now - t0, c - offset))
        if c != last:
            last, last_change = c, now
        if c - offset >= n or (pub.poll() is not None and now - last_change > 5.0):
            break
    err = pub.communicate(timeout=30)[1]
    rows = last - offset
    # sustained rate: rows committed per second between 10 % and 90 % of the run
    lo = next(t for t, c in samples if c >= 0.1 * rows)
    hi = next(t for t, c in samples if c >= 0.9 * rows)
    return {
        "published": n,
        "rows": rows,
        "lost": n - rows,
        "target_rate": rate,
        "committed_rate_10_90": 0.8 * rows / max(hi - lo, 1e-9),
        "wall_s": samples[-1][0],
        "publisher": err.strip().splitlines()[-1:],
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rate", type=float, default=2500.0)
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--agvs", type=int, default=10)
    ap.add_argument("--burst", type=int, default=30000)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        f = Fleet(Path(d))
        cfg = Path(d) / "cfg.yaml"
        cfg.write_text("site: demo\n")
        try:
            f.start_router()
            f.start_gateway()
            paced = run_once(f, int(a.rate * a.seconds), a.rate, a.agvs, 0)
            burst = run_once(f, a.burst, 0.0, a.agvs, paced["rows"])
            import httpx

            health = httpx.get(f"{f.url}/healthz").json()
        finally:
            f.stop()
    save(
        "system_ingest",
        {
            "paced": paced,
            "burst": burst,
            "gateway_writer": health["writer"],
            "synchronous": "FULL",
            "target": ">= 2000 decisions/s, zero loss",
        },
    )


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--publish":
        publish(sys.argv[2], "demo", int(sys.argv[3]), float(sys.argv[4]), int(sys.argv[5]))
    else:
        main()
