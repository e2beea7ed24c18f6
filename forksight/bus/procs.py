"""Start and stop service processes (demo, tests, benchmarks).

Every service is a fresh ``python -m forksight serve …`` process started with subprocess
(never os.fork after a Zenoh session exists) and stopped with SIGTERM, then SIGKILL."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import httpx

STACK = ("laser", "camera", "fusion", "safety", "sim-agv")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def serve_cmd(service: str, *args: str) -> list[str]:
    return [sys.executable, "-m", "forksight", "serve", service, *args]


@dataclass
class Proc:
    name: str
    cmd: list[str]
    log: Path | None = None
    popen: subprocess.Popen | None = None
    env: dict[str, str] = field(default_factory=dict)

    def start(self) -> Proc:
        out = open(self.log, "ab") if self.log else subprocess.DEVNULL  # noqa: SIM115
        env = {**os.environ, "PYTHONUNBUFFERED": "1", **self.env}
        self.popen = subprocess.Popen(
            self.cmd, stdout=out, stderr=subprocess.STDOUT, env=env, start_new_session=True
        )
        return self

    @property
    def alive(self) -> bool:
        return self.popen is not None and self.popen.poll() is None

    def stop(self, timeout: float = 5.0) -> int | None:
        p = self.popen
        if p is None:
            return None
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        return p.returncode

    def kill(self) -> None:
        if self.popen is not None and self.popen.poll() is None:
            self.popen.kill()
            self.popen.wait(5)


class Fleet:
    """Router + gateway + per-AGV stacks on loopback, with chosen ports."""

    def __init__(
        self,
        workdir: Path,
        router_port: int | None = None,
        http_port: int | None = None,
        config: Path | None = None,
    ) -> None:
        self.dir = Path(workdir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.router_port = router_port or free_port()
        self.http_port = http_port or free_port()
        self.config = config
        self.endpoint = f"tcp/127.0.0.1:{self.router_port}"
        self.url = f"http://127.0.0.1:{self.http_port}"
        self.db = self.dir / "forksight.db"
        self.procs: dict[str, Proc] = {}

    def _common(self) -> list[str]:
        args = ["--connect", self.endpoint]
        if self.config:
            args += ["--config", str(self.config)]
        return args

    def add(self, name: str, cmd: list[str], env: dict[str, str] | None = None) -> Proc:
        p = Proc(name, cmd, self.dir / f"{name}.log", env=env or {}).start()
        self.procs[name] = p
        return p

    def start_router(self) -> Proc:
        args = ["--listen", self.endpoint] + (["--config", str(self.config)] if self.config else [])
        p = self.add("router", serve_cmd("router", *args))
        wait_port(self.router_port)
        return p

    def start_gateway(self, env: dict[str, str] | None = None) -> Proc:
        p = self.add(
            "gateway",
            serve_cmd(
                "gateway", *self._common(), "--port", str(self.http_port), "--db", str(self.db)
            ),
            env,
        )
        wait_http(f"{self.url}/healthz")
        return p

    def agv_cmd(self, agv: str, service: str) -> list[str]:
        return serve_cmd(service, "--agv", agv, *self._common())

    def start_service(self, agv: str, service: str, env: dict[str, str] | None = None) -> Proc:
        env = {"FORKSIGHT_GATEWAY_URL": self.url, **(env or {})}
        return self.add(f"{agv}-{service}", self.agv_cmd(agv, service), env)

    def start_agv(
        self, agv: str, services: Sequence[str] = STACK, env: dict[str, str] | None = None
    ) -> None:
        for s in services:
            self.start_service(agv, s, env)

    def stop(self) -> None:
        for name in list(self.procs)[::-1]:
            self.procs[name].stop()

    def dead(self) -> list[str]:
        return [n for n, p in self.procs.items() if not p.alive]


def wait_port(port: int, timeout: float = 15.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise TimeoutError(f"nothing listening on 127.0.0.1:{port} after {timeout} s")


def wait_http(url: str, timeout: float = 60.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            if httpx.get(url, timeout=1.0).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    raise TimeoutError(f"{url} not up after {timeout} s")
