"""Fleet KPIs with the thesis's Appendix A / §3.3 definitions (``forksight.kpi``), made
real by outcomes.

A *request* is a pick request; it ends with an identification (a decision with the pallet
flag) or without one (*none*). Whether an identification was *true* or *false* comes from
the AGV's reported outcome: ``picked`` = true, ``impact`` or ``no_pallet_found`` = false (the
pose was not the pallet's within the fork clearances). Identified decisions without such an
outcome (rejected, aborted, not reported) are *unverified*: they are left out of the
"theoretical" count (true + false) that the ratios divide by, and are not correct for the
efficiency (true / requests), which is therefore conservative. A ratio whose denominator is
zero is ``None`` — "no data", never 0 %. Unsuccessful elaboration = none / theoretical can
exceed 100 % (thesis definition).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from forksight.kpi import IdentCounts

CORRECT = {"picked"}
WRONG = {"impact", "no_pallet_found"}


def _ratio(num: int, den: int) -> float | None:
    return num / den if den > 0 else None


def compute(decisions: Iterable[Mapping[str, Any]], outcomes: Iterable[Mapping[str, Any]]) -> dict:
    """``decisions``: rows with id, decision, pallet, latency_ms; ``outcomes``: rows with
    decision_id, result, t_ns (the latest outcome of a decision wins)."""
    last: dict[str, Mapping[str, Any]] = {}
    for o in sorted(outcomes, key=lambda r: r["t_ns"]):
        last[o["decision_id"]] = o
    requests = identified = true_id = false_id = 0
    by_decision: dict[str, int] = {"PICK": 0, "APPROACH": 0, "REJECT": 0, "NO_PALLET": 0}
    lat: list[float] = []
    pick_out = {"picked": 0, "impact": 0, "no_pallet_found": 0, "aborted": 0}
    for d in decisions:
        requests += 1
        by_decision[d["decision"]] = by_decision.get(d["decision"], 0) + 1
        if d.get("latency_ms") is not None:
            lat.append(float(d["latency_ms"]))
        o = last.get(d["id"])
        if d["pallet"]:
            identified += 1
            if o is not None and o["result"] in CORRECT:
                true_id += 1
            elif o is not None and o["result"] in WRONG:
                false_id += 1
        if d["decision"] == "PICK" and o is not None:
            pick_out[o["result"]] = pick_out.get(o["result"], 0) + 1
    no_id = requests - identified
    verified = true_id + false_id
    counts = IdentCounts(requests=requests, true=true_id, false=false_id, null=0, none=no_id)
    ratios = counts.ratios()
    picks_reported = sum(pick_out.values())
    pct = (
        {f"p{q}": float(np.percentile(lat, q)) for q in (50, 95, 99)}
        if lat
        else {"p50": None, "p95": None, "p99": None}
    )
    return {
        "requests": requests,
        "identifications": identified,
        "true_identifications": true_id,
        "false_identifications": false_id,
        "unverified_identifications": identified - verified,
        "no_identifications": no_id,
        "theoretical_identifications": counts.theoretical,
        **ratios,
        "decisions": by_decision,
        "picks_with_outcome": picks_reported,
        "pick_success_rate": _ratio(pick_out["picked"], picks_reported),
        "impact_rate": _ratio(pick_out["impact"], picks_reported),
        "outcomes": pick_out,
        "latency_ms": pct | {"n": len(lat)},
    }
