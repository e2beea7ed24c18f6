"""The decision log: SQLite in WAL mode with ONE writer thread that batches transactions.

Why one writer: SQLite serialises writers anyway; a dedicated thread turns N concurrent
inserts into one transaction (one fsync) and makes "durable before reply" a future that
completes after COMMIT. Readers open their own connections (WAL lets them run alongside).
Schema is versioned (``PRAGMA user_version``) and migrated forward on open.
"""

from __future__ import annotations

import json
import queue
import sqlite3
import threading
import time
from collections.abc import Iterable
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from forksight.messages import PickDecision, PickOutcome

# Each entry migrates from version i to i + 1; never edit a released entry, append one.
MIGRATIONS: list[str] = [
    """
    CREATE TABLE decisions (
        id TEXT PRIMARY KEY, request_id TEXT NOT NULL, agv TEXT NOT NULL,
        t_ns INTEGER NOT NULL, decision TEXT NOT NULL, p_safe REAL,
        pallet INTEGER, forkable INTEGER, visible INTEGER, confirmed INTEGER,
        reasons TEXT NOT NULL, inputs TEXT NOT NULL, config_version TEXT,
        latency_ms REAL, source TEXT NOT NULL, body TEXT NOT NULL, logged_ns INTEGER NOT NULL
    );
    CREATE INDEX decisions_agv_t ON decisions(agv, t_ns);
    CREATE INDEX decisions_t ON decisions(t_ns);
    CREATE TABLE identifications (
        id TEXT PRIMARY KEY, agv TEXT NOT NULL, kind TEXT NOT NULL, t_ns INTEGER NOT NULL,
        n_items INTEGER NOT NULL, n_confirmed INTEGER NOT NULL, error TEXT,
        summary TEXT NOT NULL, logged_ns INTEGER NOT NULL
    );
    CREATE INDEX identifications_agv_t ON identifications(agv, kind, t_ns);
    CREATE TABLE outcomes (
        id TEXT PRIMARY KEY, decision_id TEXT NOT NULL, agv TEXT NOT NULL,
        t_ns INTEGER NOT NULL, result TEXT NOT NULL, action_status TEXT NOT NULL,
        detail TEXT, body TEXT NOT NULL, logged_ns INTEGER NOT NULL
    );
    CREATE INDEX outcomes_decision ON outcomes(decision_id);
    CREATE INDEX outcomes_agv_t ON outcomes(agv, t_ns);
    """,
    # v2: decision detail needs the full input payloads (thesis pictures) — kept separately so
    # list queries stay small.
    """
    CREATE TABLE decision_inputs (
        decision_id TEXT NOT NULL, kind TEXT NOT NULL, body TEXT NOT NULL,
        PRIMARY KEY (decision_id, kind)
    );
    """,
]
SCHEMA_VERSION = len(MIGRATIONS)


def connect(path: str | Path, readonly: bool = False) -> sqlite3.Connection:
    p = str(path)
    if readonly and p != ":memory:":
        con = sqlite3.connect(f"file:{p}?mode=ro", uri=True, check_same_thread=False)
    else:
        con = sqlite3.connect(p, check_same_thread=False, isolation_level=None)
    con.row_factory = sqlite3.Row
    con.execute("PRAGMA busy_timeout=5000")
    return con


def migrate(con: sqlite3.Connection) -> int:
    """Bring the schema to SCHEMA_VERSION; returns the version found before."""
    before = con.execute("PRAGMA user_version").fetchone()[0]
    if before > SCHEMA_VERSION:
        raise RuntimeError(f"database schema v{before} is newer than this code (v{SCHEMA_VERSION})")
    for v in range(before, SCHEMA_VERSION):
        con.execute("BEGIN IMMEDIATE")
        try:
            for stmt in MIGRATIONS[v].split(";"):
                if stmt.strip():
                    con.execute(stmt)
            con.execute(f"PRAGMA user_version={v + 1}")
            con.execute("COMMIT")
        except Exception:
            con.execute("ROLLBACK")
            raise
    return before


_SQL = {
    "decision": (
        "INSERT INTO decisions (id, request_id, agv, t_ns, decision, p_safe, pallet,"
        " forkable, visible, confirmed, reasons, inputs, config_version, latency_ms, source,"
        " body, logged_ns) VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?) ON CONFLICT(id) DO NOTHING"
    ),
    "ident": (
        "INSERT INTO identifications (id, agv, kind, t_ns, n_items, n_confirmed,"
        " error, summary, logged_ns) VALUES (?,?,?,?,?,?,?,?,?) ON CONFLICT(id) DO NOTHING"
    ),
    "outcome": (
        "INSERT INTO outcomes (id, decision_id, agv, t_ns, result, action_status,"
        " detail, body, logged_ns) VALUES (?,?,?,?,?,?,?,?,?) ON CONFLICT(id) DO NOTHING"
    ),
    "input": (
        "INSERT INTO decision_inputs (decision_id, kind, body) VALUES (?,?,?)"
        " ON CONFLICT(decision_id, kind) DO NOTHING"
    ),
}


def decision_row(d: PickDecision, source: str) -> tuple:
    f = d.flags
    return (
        d.id,
        d.request_id,
        d.agv,
        d.t_ns,
        d.decision.value,
        d.p_safe,
        int(f.pallet),
        int(f.forkable),
        int(f.visible),
        int(f.confirmed),
        json.dumps(d.reasons),
        json.dumps([i.model_dump(mode="json") for i in d.inputs]),
        d.config_version,
        d.latency_ms,
        source,
        d.model_dump_json(),
        time.time_ns(),
    )


def outcome_row(o: PickOutcome) -> tuple:
    return (
        o.id,
        o.decision_id,
        o.agv,
        o.t_ns,
        o.result.value,
        o.action_status,
        o.detail,
        o.model_dump_json(),
        time.time_ns(),
    )


def ident_row(
    id_: str,
    agv: str,
    kind: str,
    t_ns: int,
    n: int,
    n_conf: int,
    error: str | None,
    summary: Any,
) -> tuple:
    return (id_, agv, kind, t_ns, n, n_conf, error, json.dumps(summary), time.time_ns())


@dataclass
class WriterStats:
    submitted: int = 0
    written: int = 0  # rows the INSERTs reported (duplicates by id are ignored, not counted)
    transactions: int = 0
    errors: int = 0
    last_batch: int = 0


class Writer:
    """The single writer. ``submit`` is thread-safe; the returned future completes after
    the COMMIT that contains the row (so awaiting it means the row is durable)."""

    def __init__(self, path: str | Path, batch_max: int = 1000, synchronous: str = "FULL") -> None:
        if synchronous not in ("OFF", "NORMAL", "FULL", "EXTRA"):
            raise ValueError(f"synchronous must be OFF/NORMAL/FULL/EXTRA, got {synchronous!r}")
        self.path = str(path)
        if self.path != ":memory:":
            Path(self.path).parent.mkdir(parents=True, exist_ok=True)
        self.batch_max = batch_max
        self._q: queue.Queue = queue.Queue()
        self.stats = WriterStats()
        self._con = connect(self.path)
        self._con.execute("PRAGMA journal_mode=WAL")
        self._con.execute(f"PRAGMA synchronous={synchronous}")
        self.migrated_from = migrate(self._con)
        self._stop = object()
        self._thread = threading.Thread(target=self._run, name="sqlite-writer", daemon=True)
        self._thread.start()

    def submit(self, kind: str, row: tuple) -> Future:
        if kind not in _SQL:
            raise ValueError(f"unknown row kind {kind!r}")
        fut: Future = Future()
        self.stats.submitted += 1
        self._q.put((kind, row, fut))
        return fut

    def submit_many(self, items: Iterable[tuple[str, tuple]]) -> Future:
        """Several rows in the same transaction; one future for all of them."""
        items = list(items)
        fut: Future = Future()
        self.stats.submitted += len(items)
        self._q.put(("many", items, fut))
        return fut

    def _run(self) -> None:
        while True:
            first = self._q.get()
            if first is self._stop:
                return
            batch = [first]
            stop_after = False
            while len(batch) < self.batch_max:
                try:
                    nxt = self._q.get_nowait()
                except queue.Empty:
                    break
                if nxt is self._stop:
                    stop_after = True
                    break
                batch.append(nxt)
            self._commit(batch)
            if stop_after:
                return

    def _write(self, batch: list) -> int:
        """One transaction for the whole batch; returns rows inserted."""
        groups: dict[str, list[tuple]] = {k: [] for k in _SQL}
        for kind, row, _ in batch:
            if kind == "many":
                for k, r in row:
                    groups[k].append(r)
            else:
                groups[kind].append(row)
        con = self._con
        con.execute("BEGIN")
        try:
            n = 0
            for kind, rows in groups.items():
                if rows:
                    n += con.executemany(_SQL[kind], rows).rowcount
            con.execute("COMMIT")
        except BaseException:
            con.execute("ROLLBACK")
            raise
        return n

    def _commit(self, batch: list) -> None:
        try:
            n = self._write(batch)
        except Exception:  # noqa: BLE001
            # One bad item must not fail its neighbours: retry each on its own, so only the
            # culprit's future carries the error.
            for item in batch:
                try:
                    self.stats.written += self._write([item])
                    self.stats.transactions += 1
                    item[2].set_result(None)
                except Exception as exc:  # noqa: BLE001
                    self.stats.errors += 1
                    item[2].set_exception(exc)
            return
        self.stats.written += n
        self.stats.transactions += 1
        self.stats.last_batch = len(batch)
        for _, _, fut in batch:
            fut.set_result(None)

    def flush(self, timeout: float = 10.0) -> None:
        """Wait until everything submitted so far is committed."""
        self.submit_many([]).result(timeout)

    def close(self) -> None:
        self._q.put(self._stop)
        self._thread.join(10)
        self._con.close()
