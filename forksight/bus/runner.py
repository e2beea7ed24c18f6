"""What every service process shares: open the session after start, announce liveliness
(``…/alive/<service>``), stop cleanly on SIGTERM/SIGINT and close the session."""

from __future__ import annotations

import logging
import signal
import sys
import threading
import time
from typing import Any

import zenoh

from forksight.bus.keys import Keys
from forksight.bus.session import open_session

log = logging.getLogger("forksight.bus")


def setup_logging(name: str) -> None:
    logging.basicConfig(
        level=logging.INFO,
        stream=sys.stderr,
        format=f"%(asctime)s {name} %(levelname)s %(message)s",
    )


class Alive:
    """Which liveliness tokens exist under a key expression (history=True: the tokens that
    were already there are reported at declaration). The callback only touches a set."""

    def __init__(self, session: zenoh.Session, key_expr: str) -> None:
        self._lock = threading.Lock()
        self._keys: set[str] = set()
        self._since: dict[str, float] = {}
        self.changes = 0
        self._sub = session.liveliness().declare_subscriber(key_expr, self._cb, history=True)

    def _cb(self, sample: zenoh.Sample) -> None:
        k = str(sample.key_expr)
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._keys.add(k)
                self._since[k] = time.time()
            else:
                self._keys.discard(k)
                self._since.pop(k, None)
            self.changes += 1

    def __contains__(self, key: str) -> bool:
        with self._lock:
            return key in self._keys

    def snapshot(self) -> dict[str, float]:
        with self._lock:
            return dict(self._since)

    def undeclare(self) -> None:
        self._sub.undeclare()


class Service:
    """Context manager around one service's session and liveliness token."""

    def __init__(self, name: str, cfg: dict[str, Any], install_signals: bool = True) -> None:
        self.name = name
        self.cfg = cfg
        self.keys = Keys(cfg["site"], cfg["agv"])
        self.stop = threading.Event()
        self.session: zenoh.Session | None = None
        self._token = None
        self._decl: list[Any] = []
        self._signals = install_signals

    def _on_signal(self, signum, _frame) -> None:
        log.info("signal %s: stopping", signum)
        self.stop.set()

    def __enter__(self) -> Service:
        setup_logging(f"{self.name}[{self.cfg['agv']}]")
        if self._signals and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, self._on_signal)
            signal.signal(signal.SIGINT, self._on_signal)
        self.session = open_session(self.cfg)
        self._token = self.session.liveliness().declare_token(self.keys.alive(self.name))
        log.info("up: %s (connect %s)", self.keys.alive(self.name), self.cfg["zenoh"]["connect"])
        return self

    def keep(self, obj: Any) -> Any:
        """Hold a declared entity so it is undeclared before the session closes."""
        self._decl.append(obj)
        return obj

    def __exit__(self, *exc: Any) -> None:
        for d in reversed(self._decl):
            try:
                d.undeclare()
            except Exception:  # noqa: BLE001 — best effort on shutdown
                pass
        if self._token is not None:
            self._token.undeclare()
        if self.session is not None:
            self.session.close()
        log.info("down")


def run_router(cfg: dict[str, Any]) -> None:
    """A Zenoh router in Python (the PyPI wheel ships no zenohd): listens, routes, waits."""
    from forksight.bus.session import open_router

    setup_logging("router")
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    s = open_router(cfg)
    log.info("router listening on %s", cfg["router"]["listen"])
    try:
        while not stop.wait(0.5):
            pass
    finally:
        s.close()
        log.info("router stopped")
