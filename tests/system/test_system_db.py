"""Decision log: batched single writer loses nothing, migrations are versioned."""

from __future__ import annotations

import sqlite3
import threading

import pytest

from forksight.messages import Decision, Flags, OutcomeResult, PickDecision, PickOutcome
from services.gateway import db


def _decision(i: int, agv: str = "a1") -> PickDecision:
    return PickDecision(
        agv=agv,
        request_id=f"r{i}",
        decision=Decision.PICK,
        p_safe=0.995,
        flags=Flags(pallet=True, confirmed=True),
        reasons=[],
    )


def test_batched_writer_zero_loss_from_many_threads(tmp_path):
    w = db.Writer(tmp_path / "log.db", batch_max=64, synchronous="NORMAL")
    n_threads, per = 8, 250
    futs = []
    lock = threading.Lock()

    def work(t: int) -> None:
        for i in range(per):
            f = w.submit("decision", db.decision_row(_decision(t * per + i), "bus"))
            with lock:
                futs.append(f)

    ths = [threading.Thread(target=work, args=(t,)) for t in range(n_threads)]
    for t in ths:
        t.start()
    for t in ths:
        t.join()
    for f in futs:
        f.result(10)
    w.flush()
    con = sqlite3.connect(tmp_path / "log.db")
    assert con.execute("SELECT COUNT(*) FROM decisions").fetchone()[0] == n_threads * per
    assert w.stats.written == n_threads * per
    assert w.stats.transactions < n_threads * per  # batching actually happened
    w.close()


def test_duplicate_decision_ids_are_one_row(tmp_path):
    w = db.Writer(tmp_path / "log.db")
    d = _decision(1)
    w.submit("decision", db.decision_row(d, "http")).result(5)
    w.submit("decision", db.decision_row(d, "bus")).result(5)
    con = sqlite3.connect(tmp_path / "log.db")
    rows = con.execute("SELECT source FROM decisions").fetchall()
    assert rows == [("http",)]
    w.close()


def test_failed_batch_reports_error_to_every_future(tmp_path):
    w = db.Writer(tmp_path / "log.db")
    bad = list(db.decision_row(_decision(1), "bus"))
    bad[4] = None  # decision NOT NULL
    fut = w.submit("decision", tuple(bad))
    with pytest.raises(sqlite3.IntegrityError):
        fut.result(5)
    assert w.stats.errors == 1
    w.submit("decision", db.decision_row(_decision(2), "bus")).result(5)  # writer still alive
    w.close()


def test_migrations_from_v1_keep_rows_and_reach_latest(tmp_path):
    p = tmp_path / "old.db"
    con = db.connect(p)
    con.execute("BEGIN")
    for stmt in db.MIGRATIONS[0].split(";"):
        if stmt.strip():
            con.execute(stmt)
    con.execute("PRAGMA user_version=1")
    con.execute("COMMIT")
    con.execute("BEGIN")
    con.execute(
        db._SQL["outcome"],
        db.outcome_row(PickOutcome(agv="a1", decision_id="d1", result=OutcomeResult.PICKED)),
    )
    con.execute("COMMIT")
    con.close()
    w = db.Writer(p)
    assert w.migrated_from == 1
    con = sqlite3.connect(p)
    assert con.execute("PRAGMA user_version").fetchone()[0] == db.SCHEMA_VERSION
    assert con.execute("SELECT COUNT(*) FROM outcomes").fetchone()[0] == 1
    assert con.execute("SELECT COUNT(*) FROM decision_inputs").fetchone()[0] == 0
    assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    w.close()


def test_newer_schema_is_refused(tmp_path):
    p = tmp_path / "new.db"
    con = sqlite3.connect(p)
    con.execute(f"PRAGMA user_version={db.SCHEMA_VERSION + 1}")
    con.close()
    with pytest.raises(RuntimeError, match="newer"):
        db.Writer(p)


def test_bad_row_fails_alone_in_its_batch(tmp_path):
    w = db.Writer(tmp_path / "log.db")
    bad = list(db.decision_row(_decision(0), "bus"))
    bad[4] = None
    good = [db.decision_row(_decision(i), "bus") for i in range(1, 6)]
    # queue them back to back so they share a batch
    futs = [w.submit("decision", good[0]), w.submit("decision", tuple(bad))]
    futs += [w.submit("decision", g) for g in good[1:]]
    with pytest.raises(sqlite3.IntegrityError):
        futs[1].result(5)
    for f in futs[:1] + futs[2:]:
        f.result(5)
    con = sqlite3.connect(tmp_path / "log.db")
    assert con.execute("SELECT COUNT(*) FROM decisions").fetchone()[0] == 5
    w.close()
