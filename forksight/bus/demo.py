"""`forksight demo`: the whole fleet on one machine, on embedded defaults.

Router + gateway (HTTP 127.0.0.1:8000, SQLite under var/) + N simulated AGVs each with
sim-agv, laser, camera, fusion and safety; prints the dashboard URL and a one-line-per-AGV
KPI summary every few seconds; Ctrl-C stops every process it started."""

from __future__ import annotations

import signal
import sys
import threading
import time
from pathlib import Path

import httpx

from forksight.bus.procs import Fleet


def _pct(v: float | None) -> str:
    return "  –  " if v is None else f"{100 * v:5.1f}%"


def summary_lines(kpis: dict, alive: dict) -> list[str]:
    lines = []
    for agv, k in sorted(kpis.get("agvs", {}).items()):
        up = sorted(alive.get(agv, {}))
        lat = k["latency_ms"]["p99"]
        lines.append(
            f"{agv:>6}  req {k['requests']:4d}  id {_pct(k['identification_ratio'])}  "
            f"false {_pct(k['false_detection_ratio'])}  "
            f"unsucc {_pct(k['unsuccessful_elaboration'])}  "
            f"eff {_pct(k['efficiency'])}  pick {_pct(k['pick_success_rate'])}  "
            f"impact {_pct(k['impact_rate'])}  p99 {'–' if lat is None else f'{lat:.1f} ms'}  "
            f"up {','.join(up) or 'none'}"
        )
    return lines or ["(no pick requests yet)"]


def run_demo(
    n_agvs: int, port: int, router_port: int, duration: float | None, config: Path | None
) -> None:
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    fleet = Fleet(Path("var/demo"), router_port, port, config)
    print(f"forksight demo: {n_agvs} AGVs, logs in {fleet.dir}/", file=sys.stderr)
    try:
        fleet.start_router()
        fleet.start_gateway()
        for i in range(1, n_agvs + 1):
            fleet.start_agv(f"agv{i}")
        print(
            f"dashboard: {fleet.url}/   API: {fleet.url}/docs   metrics: {fleet.url}/metrics",
            flush=True,
        )
        end = None if duration is None else time.monotonic() + duration
        while not stop.wait(5.0):
            try:
                k = httpx.get(f"{fleet.url}/api/v1/kpis?window=1h", timeout=5).json()
                a = httpx.get(f"{fleet.url}/api/v1/agvs", timeout=5).json()["agvs"]
                print(time.strftime("%H:%M:%S"), flush=True)
                for line in summary_lines(k, a):
                    print("  " + line, flush=True)
            except httpx.HTTPError as exc:
                print(f"gateway not answering: {exc}", file=sys.stderr)
            dead = fleet.dead()
            if dead:
                print(
                    f"stopped processes: {', '.join(dead)} (see {fleet.dir}/<name>.log)",
                    file=sys.stderr,
                )
            if end is not None and time.monotonic() > end:
                break
    finally:
        print("stopping…", file=sys.stderr)
        fleet.stop()
