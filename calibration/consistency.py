"""The 50-dataset consistency study behind docs/calibration/consistency.md.

Run: ``python -m calibration.consistency --n 50 --out docs/calibration`` (≈ 10–25 min on a
shared 2-core machine). Same code path as ``forksight calibrate selftest --n 50``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from calibration.selftest import markdown_table, selftest


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("docs/calibration"))
    a = ap.parse_args(argv)
    t0 = time.time()

    def progress(s, trials, extra):
        nees = " ".join(f"{t.kind}={t.nees:.2f}" for t in trials)
        print(
            f"seed {s}: {nees} vl={extra['vehicle_laser_error_cm']:.3f}cm "
            f"t={time.time() - t0:.0f}s",
            file=sys.stderr,
            flush=True,
        )

    res = selftest(a.seed, a.n, progress=progress)
    res["wall_seconds"] = time.time() - t0
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "consistency.json").write_text(json.dumps(res, indent=2))
    (a.out / "consistency.md").write_text(
        "# Calibration consistency study\n\n" + markdown_table(res)
    )
    print(json.dumps({k: res[k] for k in ("within_3sigma_ratio", "nees_mean", "nees_band")}))


if __name__ == "__main__":
    main()
