"""KPIs follow the thesis's Appendix A definitions (Table 3.3 reproduced from counts)."""

from __future__ import annotations

import pytest

from services.gateway import kpis


def _rows(n_true: int, n_false: int, n_none: int, n_unver: int = 0):
    decs, outs = [], []
    i = 0
    for kind, count in (("true", n_true), ("false", n_false), ("none", n_none), ("unver", n_unver)):
        for _ in range(count):
            did = f"d{i}"
            i += 1
            if kind == "none":
                decs.append({"id": did, "decision": "NO_PALLET", "pallet": 0, "latency_ms": 2.0})
                continue
            decs.append({"id": did, "decision": "PICK", "pallet": 1, "latency_ms": float(i % 10)})
            if kind == "true":
                outs.append({"decision_id": did, "result": "picked", "t_ns": i})
            elif kind == "false":
                outs.append(
                    {
                        "decision_id": did,
                        "result": "impact" if i % 2 else "no_pallet_found",
                        "t_ns": i,
                    }
                )
    return decs, outs


def test_thesis_table_3_3_ratios():
    # Table 3.3 counts (the thesis's 18 "null" ids have no outcome analogue: left out)
    decs, outs = _rows(8978, 4, 913)
    k = kpis.compute(decs, outs)
    assert k["requests"] == 8978 + 4 + 913
    assert k["theoretical_identifications"] == 8982
    assert k["identification_ratio"] == pytest.approx(8978 / 8982)
    assert k["false_detection_ratio"] == pytest.approx(4 / 8982)
    assert k["unsuccessful_elaboration"] == pytest.approx(913 / 8982)
    assert k["efficiency"] == pytest.approx(8978 / (8978 + 4 + 913))
    # the thesis's rounded percentages, within the effect of the 18 null ids
    assert round(100 * k["identification_ratio"], 2) == pytest.approx(99.76, abs=0.2)
    assert round(100 * k["false_detection_ratio"], 2) == pytest.approx(0.04, abs=0.01)


def test_unverified_count_in_neither_ratio_and_lower_efficiency():
    decs, outs = _rows(10, 0, 0, n_unver=10)
    k = kpis.compute(decs, outs)
    assert k["identification_ratio"] == 1.0
    assert k["unverified_identifications"] == 10
    assert k["efficiency"] == 0.5


def test_latest_outcome_wins_and_rates_from_outcomes():
    decs = [
        {"id": "a", "decision": "PICK", "pallet": 1, "latency_ms": 1.0},
        {"id": "b", "decision": "PICK", "pallet": 1, "latency_ms": 3.0},
    ]
    outs = [
        {"decision_id": "a", "result": "aborted", "t_ns": 1},
        {"decision_id": "a", "result": "picked", "t_ns": 2},
        {"decision_id": "b", "result": "impact", "t_ns": 1},
    ]
    k = kpis.compute(decs, outs)
    assert k["pick_success_rate"] == 0.5
    assert k["impact_rate"] == 0.5
    assert k["latency_ms"]["p50"] == 2.0


def test_empty_is_none_not_zero():
    k = kpis.compute([], [])
    for key in (
        "identification_ratio",
        "false_detection_ratio",
        "unsuccessful_elaboration",
        "efficiency",
        "pick_success_rate",
        "impact_rate",
    ):
        assert k[key] is None
    assert k["latency_ms"]["p99"] is None
