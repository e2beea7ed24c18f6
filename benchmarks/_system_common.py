"""Shared by the system benchmarks: a results file and percentile helpers."""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import numpy as np

RESULTS = Path("var/bench")


def pct(v, qs=(50, 95, 99)) -> dict[str, float]:
    a = np.asarray(v, float)
    return {f"p{q}": float(np.percentile(a, q)) for q in qs} | {
        "n": int(a.size),
        "max": float(a.max()),
    }


def save(name: str, data: dict) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    data = {
        "benchmark": name,
        "when": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "load_avg_1m": os.getloadavg()[0],
        **data,
    }
    p = RESULTS / f"{name}.json"
    p.write_text(json.dumps(data, indent=2))
    print(json.dumps(data, indent=2))
    return p
