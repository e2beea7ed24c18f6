"""How many simulated AGVs does this machine sustain at 1 Hz laser?

For each fleet size N: router + gateway + N × (sim-agv with its mission, laser, fusion,
safety), camera off (rendering costs seconds per frame). After warm-up, over a window:
per-AGV fused identification rate (1 Hz expected), acquisition → gateway-commit lag of the
fused batches, pick decisions and their latency, and the CPU the fleet used (from
/proc/<pid>/stat). Sustained = every AGV ≥ 0.9 fused batches/s (keeps up with its laser) and
lag p95 ≤ 2 s (no backlog beyond two scan periods), with no process dead."""

from __future__ import annotations

import argparse
import os
import sqlite3
import sys
import tempfile
import time
from pathlib import Path

import httpx
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _system_common import pct, save  # noqa: E402

from forksight.bus.procs import Fleet  # noqa: E402

TICK = os.sysconf("SC_CLK_TCK")


def cpu_s(pids: list[int]) -> float:
    tot = 0
    for p in pids:
        try:
            f = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
            tot += int(f[11]) + int(f[12])
        except (OSError, IndexError):
            pass
    return tot / TICK


def measure(n: int, seconds: float, warmup: float) -> dict:
    agvs = [f"f{i + 1}" for i in range(n)]
    with tempfile.TemporaryDirectory() as d:
        cfgp = Path(d) / "fleet.yaml"
        cfgp.write_text(
            yaml.safe_dump(
                {
                    "site": "fleet",
                    "laser": {"scans": 1},
                    "sim": {"laser_hz": 1.0, "odom_hz": 5.0, "camera": False, "settle_s": 1.2},
                    "gateway": {"pick_timeout_s": 2.0},
                    "fusion": {"wait_camera_s": 0.05},
                }
            )
        )
        f = Fleet(Path(d), config=cfgp)
        t_start = time.monotonic()
        try:
            f.start_router()
            f.start_gateway()
            for a in agvs:
                f.start_agv(a, ["laser", "fusion", "safety", "sim-agv"])
            need = {"laser", "fusion", "safety", "sim-agv"}
            end = time.monotonic() + 300
            while time.monotonic() < end:
                up = httpx.get(f"{f.url}/api/v1/agvs", timeout=10).json()["agvs"]
                if all(need <= set(up.get(a, {})) for a in agvs):
                    break
                time.sleep(1.0)
            else:
                return {"agvs": n, "error": "stack did not come up in 300 s"}
            startup = time.monotonic() - t_start
            time.sleep(warmup)
            pids = [p.popen.pid for p in f.procs.values() if p.popen]
            by_kind: dict[str, list[int]] = {}
            for name, p in f.procs.items():
                by_kind.setdefault(name.split("-", 1)[-1], []).append(p.popen.pid)
            k0 = {k: cpu_s(v) for k, v in by_kind.items()}
            c0, t0_ns, w0 = cpu_s(pids), time.time_ns(), time.monotonic()
            time.sleep(seconds)
            c1, t1_ns, w1 = cpu_s(pids), time.time_ns(), time.monotonic()
            per_kind = {k: (cpu_s(v) - k0[k]) / (w1 - w0) for k, v in by_kind.items()}
            time.sleep(1.5)  # let the window's batches reach SQLite
            con = sqlite3.connect(f.db)
            rates, lags = {}, []
            for a in agvs:
                rows = con.execute(
                    "SELECT t_ns, logged_ns FROM identifications WHERE agv=? AND kind='fused'"
                    " AND t_ns >= ? AND t_ns < ?",
                    (a, t0_ns, t1_ns),
                ).fetchall()
                rates[a] = len(rows) / ((t1_ns - t0_ns) * 1e-9)
                lags += [(lg - t) * 1e-9 for t, lg in rows]
            dec = con.execute(
                "SELECT decision, latency_ms FROM decisions WHERE t_ns >= ? AND t_ns < ?",
                (t0_ns, t1_ns),
            ).fetchall()
            kinds: dict[str, int] = {}
            for k, _ in dec:
                kinds[k] = kinds.get(k, 0) + 1
            dead = f.dead()
        finally:
            f.stop()
    r = sorted(rates.values())
    lag = pct(lags) if lags else {}
    ok = bool(r) and r[0] >= 0.9 and lag.get("p95", 9e9) <= 2.0 and not dead
    return {
        "agvs": n,
        "processes": 2 + 4 * n,
        "startup_s": startup,
        "window_s": w1 - w0,
        "cpu_cores_used": (c1 - c0) / (w1 - w0),
        "cpu_cores_by_service": per_kind,
        "fused_rate_min_hz": r[0] if r else 0,
        "fused_rate_median_hz": r[len(r) // 2] if r else 0,
        "lag_s": lag,
        "decisions": kinds,
        "decision_latency_ms": pct([x for _, x in dec if x is not None]) if dec else {},
        "dead_processes": dead,
        "sustained": ok,
        "load_avg_1m": os.getloadavg()[0],
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="5,10,20")
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--warmup", type=float, default=15.0)
    a = ap.parse_args()
    results = []
    for n in [int(x) for x in a.sizes.split(",")]:
        res = measure(n, a.seconds, a.warmup)
        print(res, file=sys.stderr, flush=True)
        results.append(res)
        save("system_fleet_partial", {"runs": results})
    ok = [r["agvs"] for r in results if r.get("sustained")]
    save(
        "system_fleet",
        {
            "runs": results,
            "max_sustained_agvs": max(ok) if ok else 0,
            "target": "20 AGVs at 1 Hz laser on 2 cores, or the limit",
        },
    )


if __name__ == "__main__":
    main()
