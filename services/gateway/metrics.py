"""Prometheus text exposition (format 0.0.4) without a client library: counters ``*_total``
and latency histograms in seconds. Labels are bounded (agv, decision, kind, code) — never
pallet or decision ids, whose cardinality grows without limit."""

from __future__ import annotations

import bisect
import threading
from collections import defaultdict

BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.02, 0.03, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0)
_FORBIDDEN = {"pallet", "pallet_id", "decision_id", "id", "request_id"}

Labels = tuple[tuple[str, str], ...]


def _labels(labels: dict[str, str]) -> Labels:
    bad = _FORBIDDEN & set(labels)
    if bad:
        raise ValueError(f"unbounded label(s) {sorted(bad)} not allowed in metrics")
    return tuple(sorted((k, str(v)) for k, v in labels.items()))


def _fmt(labels: Labels, extra: tuple[tuple[str, str], ...] = ()) -> str:
    items = labels + extra
    if not items:
        return ""
    esc = [(k, v.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")) for k, v in items]
    return "{" + ",".join(f'{k}="{v}"' for k, v in esc) + "}"


class Registry:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._help: dict[str, tuple[str, str]] = {}
        self._counters: dict[str, dict[Labels, float]] = defaultdict(dict)
        self._gauges: dict[str, dict[Labels, float]] = defaultdict(dict)
        self._hist: dict[str, dict[Labels, list]] = defaultdict(dict)

    def describe(self, name: str, kind: str, text: str) -> None:
        if kind == "counter" and not name.endswith("_total"):
            raise ValueError(f"counter {name} must end in _total")
        self._help[name] = (kind, text)

    def inc(self, name: str, value: float = 1.0, **labels: str) -> None:
        key = _labels(labels)
        with self._lock:
            d = self._counters[name]
            d[key] = d.get(key, 0.0) + value

    def set(self, name: str, value: float, **labels: str) -> None:
        with self._lock:
            self._gauges[name][_labels(labels)] = value

    def clear_gauge(self, name: str) -> None:
        with self._lock:
            self._gauges[name].clear()

    def observe(self, name: str, seconds: float, **labels: str) -> None:
        key = _labels(labels)
        with self._lock:
            h = self._hist[name].get(key)
            if h is None:
                h = self._hist[name][key] = [[0] * len(BUCKETS), 0.0, 0]
            i = bisect.bisect_left(BUCKETS, seconds)
            if i < len(BUCKETS):
                h[0][i] += 1
            h[1] += seconds
            h[2] += 1

    def render(self) -> str:
        out: list[str] = []
        with self._lock:
            names = sorted(
                set(self._counters) | set(self._gauges) | set(self._hist) | set(self._help)
            )
            for name in names:
                kind, text = self._help.get(name, ("untyped", ""))
                out.append(f"# HELP {name} {text}")
                out.append(f"# TYPE {name} {kind}")
                for key, v in sorted(self._counters.get(name, {}).items()):
                    out.append(f"{name}{_fmt(key)} {v:g}")
                for key, v in sorted(self._gauges.get(name, {}).items()):
                    out.append(f"{name}{_fmt(key)} {v:g}")
                for key, (counts, total, n) in sorted(self._hist.get(name, {}).items()):
                    cum = 0
                    for b, c in zip(BUCKETS, counts, strict=True):
                        cum += c
                        out.append(f"{name}_bucket{_fmt(key, (('le', f'{b:g}'),))} {cum}")
                    out.append(f"{name}_bucket{_fmt(key, (('le', '+Inf'),))} {n}")
                    out.append(f"{name}_sum{_fmt(key)} {total:g}")
                    out.append(f"{name}_count{_fmt(key)} {n}")
        return "\n".join(out) + "\n"
