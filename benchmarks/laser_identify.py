"""Single-scan laser identification time: one 761-beam SICK S3000 scan with one worn
pallet and warehouse clutter (wall, shelf legs, box row, fence posts), one thread.

Run:  OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 \\
      .venv/bin/python benchmarks/laser_identify.py [--n 300] [--json out.json]

Reports wall-clock and process-CPU median / p99 per identification (the machine may be
shared: CPU time is the better estimate of the cost), and the ratio to the 40 ms period
of a modern safety scanner (nanoScan3) and the 120 ms of the thesis's S3000. Scans are
simulated beforehand; only `identify` is timed. ``--dump`` writes the answers (to compare
two versions on identical inputs), ``--profile`` a cProfile of the timed loop. ``--ab DIR``
times another checkout's ``services/laser`` (e.g. ``git archive HEAD | tar -x -C DIR``) on
the same scans in the same process, alternating scan by scan: on a shared machine the CPU
ratio of the two is far steadier than two runs a minute apart. ``--repeat R`` times the
same scans R times: this machine's speed moves by ±25 % from one minute to the next (other
tenants; the same code gave 8.2 and 12.7 ms medians ten minutes apart on an "idle" load
average), so the headline is the run with the lowest CPU median (interference only ever
adds time, as timeit assumes) and every run is listed.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import math
import os
import sys
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

from forksight.geometry import Pose2  # noqa: E402
from forksight.profiles import pallet_profile  # noqa: E402
from services.laser.config import LaserConfig  # noqa: E402
from services.laser.identifier import identify  # noqa: E402
from services.laser.qualify import CampaignConfig, Simulator, pallet_scene  # noqa: E402


def load_other(root: str):
    """``identify`` and ``LaserConfig`` of another checkout's services/laser, imported as
    the package ``ab_laser`` (its modules import each other relatively; forksight is ours)."""
    pkg = Path(root) / "services" / "laser"
    spec = importlib.util.spec_from_file_location("ab_laser", pkg / "__init__.py",
                                                  submodule_search_locations=[str(pkg)])
    mod = importlib.util.module_from_spec(spec)
    sys.modules["ab_laser"] = mod
    spec.loader.exec_module(mod)
    ident = importlib.import_module("ab_laser.identifier")
    return ident.identify, importlib.import_module("ab_laser.config").LaserConfig


def timed_run(scans: list, prof, cfg, other) -> dict:
    """One timed pass over every scan (with ``other`` interleaved, alternating which goes
    first); per-scan wall and process-CPU seconds, the answers and the load at the end."""
    wall, cpu, found, answers = [], [], 0, []
    o_cpu, o_found = [], 0
    for i, s in enumerate(scans):
        if other and i % 2:  # the other version first on every second scan
            c0 = time.process_time()
            o_found += bool(other[0](s, prof, other[1]))
            o_cpu.append(time.process_time() - c0)
        t0, c0 = time.perf_counter(), time.process_time()
        ids = identify(s, prof, cfg)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        found += bool(ids)
        answers.append([[d.x, d.y, d.theta, d.covariance] for d in ids])
        if other and not i % 2:
            c0 = time.process_time()
            o_found += bool(other[0](s, prof, other[1]))
            o_cpu.append(time.process_time() - c0)
    return {"wall": wall, "cpu": cpu, "found": found, "answers": answers, "o_cpu": o_cpu,
            "o_found": o_found, "load_average": os.getloadavg()}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None)
    ap.add_argument("--dump", default=None, metavar="FILE",
                    help="write every scan's identifications (x, y, θ, covariance) here, "
                         "to compare two versions on identical inputs")
    ap.add_argument("--profile", default=None, metavar="FILE.pstats",
                    help="cProfile the timed loop (timings then include its overhead)")
    ap.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE",
                    help="LaserConfig overrides for a before/after comparison")
    ap.add_argument("--repeat", type=int, default=1, metavar="R",
                    help="time the same scans R times; the headline is the run with the "
                         "lowest CPU median (timeit's rule: interference only adds time), "
                         "every run is listed under 'runs'")
    ap.add_argument("--ab", default=None, metavar="DIR",
                    help="also time DIR/services/laser (default config), interleaved")
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    sim = Simulator(CampaignConfig())
    prof = pallet_profile("epal")
    base = LaserConfig()
    cfg = base.with_(**{k: type(getattr(base, k))(float(v))
                        for k, v in (x.split("=") for x in a.set)})
    scans, truths = [], []
    for _ in range(a.n):
        lp = Pose2(-rng.uniform(1.5, 3.5), rng.uniform(-0.6, 0.6),
                   math.radians(rng.uniform(-30, 30)))
        s, t = sim.scans(pallet_scene(rng, 1.0), lp, 1, rng)
        scans.append(s)
        truths.append(t[0])
    assert scans[0][0].ranges.size == 761
    other = None
    if a.ab:
        o_identify, o_config = load_other(a.ab)
        o_cfg = o_config()
        other = (o_identify, o_cfg)
    for s in scans[:10]:  # warm-up (imports, caches)
        identify(s, prof, cfg)
        if other:
            other[0](s, prof, other[1])
    pr = None
    if a.profile:
        import cProfile

        pr = cProfile.Profile()
        pr.enable()
    runs = [timed_run(scans, prof, cfg, other) for _ in range(a.repeat)]
    if pr is not None:
        pr.disable()
        pr.dump_stats(a.profile)
    best = min(range(a.repeat), key=lambda r: float(np.median(runs[r]["cpu"])))
    wall, cpu, found, answers, o_cpu, o_found = (runs[best][k] for k in (
        "wall", "cpu", "found", "answers", "o_cpu", "o_found"))
    w, c = np.array(wall) * 1e3, np.array(cpu) * 1e3
    out = {
        "n": a.n, "beams": 761, "identified": found,
        "wall_ms": {"median": float(np.median(w)), "p99": float(np.percentile(w, 99))},
        "cpu_ms": {"median": float(np.median(c)), "p99": float(np.percentile(c, 99))},
        "load_average": runs[best]["load_average"], "overrides": a.set,
        "runs": [{"cpu_ms_median": float(np.median(r["cpu"]) * 1e3),
                  "cpu_ms_p99": float(np.percentile(r["cpu"], 99) * 1e3),
                  "wall_ms_median": float(np.median(r["wall"]) * 1e3),
                  "load_average": r["load_average"]} for r in runs],
        "headline_run": best,
    }
    out["ratio_to_40ms_period"] = {"median_cpu": out["cpu_ms"]["median"] / 40.0,
                                   "p99_cpu": out["cpu_ms"]["p99"] / 40.0,
                                   "median_wall": out["wall_ms"]["median"] / 40.0}
    out["ratio_to_120ms_s3000"] = out["cpu_ms"]["median"] / 120.0
    if other:
        oc = np.array(o_cpu) * 1e3
        om = float(np.median(oc))
        out["ab"] = {"dir": a.ab, "identified": o_found,
                     "cpu_ms": {"median": om, "p99": float(np.percentile(oc, 99))},
                     "cpu_median_ratio_this_to_other": out["cpu_ms"]["median"] / om,
                     "cpu_mean_ratio_this_to_other": float(c.mean() / oc.mean())}
    print(json.dumps(out, indent=1))
    if a.dump:
        with open(a.dump, "w") as fh:
            json.dump(answers, fh)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
