"""Commands of the distributed system: `forksight serve <service>`, `record`, `replay`, `demo`."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path
from typing import Annotated

import typer

from forksight.bus.common import MissingAlgorithm
from forksight.bus.config import load_config

AgvOpt = Annotated[str | None, typer.Option("--agv", help="AGV id (overrides the config).")]
ConfigOpt = Annotated[
    Path | None, typer.Option("--config", help="Deployment YAML (deploy/agv.yaml).")
]
ConnectOpt = Annotated[
    str | None, typer.Option("--connect", help="Zenoh endpoint(s), comma separated.")
]

SERVICES = {
    "laser": "services.laser.service",
    "camera": "services.camera.service",
    "fusion": "services.fusion.service",
    "safety": "services.safety.service",
    "sim-agv": "forksight.sim.agv_service",
}


def _serve(module: str, agv: str | None, config: Path | None, connect: str | None) -> None:
    cfg = load_config(config, agv, connect)
    try:
        importlib.import_module(module).run(cfg)
    except MissingAlgorithm as exc:
        print(f"forksight: error: {exc}", file=sys.stderr)
        raise typer.Exit(3) from exc


def _make(name: str, module: str):
    def cmd(agv: AgvOpt = None, config: ConfigOpt = None, connect: ConnectOpt = None) -> None:
        _serve(module, agv, config, connect)

    cmd.__doc__ = f"Run the {name} service of one AGV on the bus."
    cmd.__name__ = f"serve_{name.replace('-', '_')}"
    return cmd


def serve_gateway(
    config: ConfigOpt = None,
    connect: ConnectOpt = None,
    host: Annotated[str | None, typer.Option(help="HTTP bind address.")] = None,
    port: Annotated[int | None, typer.Option(help="HTTP port.")] = None,
    db: Annotated[Path | None, typer.Option(help="SQLite file.")] = None,
    agv: AgvOpt = None,
) -> None:
    """Run the fleet gateway: bus → SQLite decision log, HTTP API, KPIs, pallet map."""
    from services.gateway.service import run

    cfg = load_config(config, agv, connect)
    if db is not None:
        cfg["gateway"]["db"] = str(db)
    run(cfg, host, port)


def serve_router(
    config: ConfigOpt = None,
    listen: Annotated[
        str | None, typer.Option(help="Endpoint(s) to listen on, comma separated.")
    ] = None,
    agv: AgvOpt = None,
) -> None:
    """Run a Zenoh router (Python; the PyPI wheel has no zenohd)."""
    from forksight.bus.runner import run_router

    cfg = load_config(config, agv)
    if listen:
        cfg["router"]["listen"] = [e for e in listen.split(",") if e]
    run_router(cfg)


def record(
    out: Annotated[Path, typer.Argument(help="Output .mcap file.")],
    agv: AgvOpt = None,
    config: ConfigOpt = None,
    connect: ConnectOpt = None,
    duration: Annotated[float | None, typer.Option(help="Stop after this many seconds.")] = None,
) -> None:
    """Record an AGV's bus traffic to MCAP with Foxglove schemas (Ctrl-C to stop)."""
    from forksight.bus.mcap_io import record as rec

    cfg = load_config(config, agv, connect)
    n = rec(cfg, out, duration)
    print(f'{{"file": "{out}", "messages": {n}}}')


def replay(
    file: Annotated[Path, typer.Argument(help="Recording (.mcap) to publish.")],
    speed: Annotated[float, typer.Option(help="1 = recorded pace; 0 = as fast as possible.")] = 1.0,
    agv: Annotated[
        str | None, typer.Option("--agv", help="Publish as this AGV (default: recorded).")
    ] = None,
    config: ConfigOpt = None,
    connect: ConnectOpt = None,
    topics: Annotated[
        str, typer.Option(help="Suffixes to publish, comma separated.")
    ] = "sensor/scan,sensor/image,sensor/odom",
) -> None:
    """Publish a recording back onto the bus (sensor streams by default)."""
    from forksight.bus.mcap_io import replay as rep
    from forksight.errors import InputError

    if speed < 0:
        raise InputError(f"--speed must be ≥ 0, got {speed}")
    cfg = load_config(config, agv, connect)
    n = rep(cfg, file, speed, agv, [t for t in topics.split(",") if t])
    print(f'{{"file": "{file}", "published": {n}}}')


def demo(
    agvs: Annotated[int, typer.Option(help="Number of simulated AGVs.")] = 3,
    port: Annotated[int, typer.Option(help="Gateway HTTP port.")] = 8000,
    router_port: Annotated[int, typer.Option(help="Zenoh router port.")] = 7447,
    duration: Annotated[float | None, typer.Option(help="Stop after this many seconds.")] = None,
    config: ConfigOpt = None,
) -> None:
    """The fleet demo: router, gateway, N simulated AGVs with their service stacks."""
    from forksight.bus.demo import run_demo

    if agvs < 1 or agvs > 50:
        from forksight.errors import InputError

        raise InputError(f"--agvs must be between 1 and 50, got {agvs}")
    run_demo(agvs, port, router_port, duration, config)


def register(groups: dict[str, typer.Typer], root: typer.Typer) -> None:
    for name, module in SERVICES.items():
        groups["serve"].command(name)(_make(name, module))
    groups["serve"].command("gateway")(serve_gateway)
    groups["serve"].command("router")(serve_router)
    root.command("record")(record)
    root.command("replay")(replay)
    root.command("demo")(demo)
