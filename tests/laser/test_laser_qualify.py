"""The quick qualification campaign: the targets that make the identifier usable."""

from __future__ import annotations

import json

from services.laser.qualify import QUICK, run_campaign
from services.laser.report import markdown_tables, write_figures


def test_quick_campaign_meets_targets(tmp_path) -> None:
    res = run_campaign(QUICK, seed=1)
    for n in ("1", "3", "5"):
        assert res["overall"][n]["false"] == 0, res["overall"][n]
    for n in (3, 5):
        assert res[f"scans_{n}"]["identification_ratio"] >= 0.999
    assert res["negatives"]["identifications"] == 0, res["negatives"]
    assert res["random_scenes"]["false"] == 0, res["random_scenes"]
    rep = res["repeatability"]
    assert rep["n"] >= 0.9 * QUICK.repeat_n and max(rep["sigma"][:2]) < 0.01
    md = markdown_tables(res)
    assert "Identification Ratio" in md and "NEES" in md
    paths = write_figures(res, tmp_path)
    assert all(p.stat().st_size > 1000 for p in paths)
    json.dumps(res)  # the --json output is serialisable
