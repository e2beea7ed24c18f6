"""How well the backlight gate (services/camera/gate.py) separates the frame classes.

    .venv/bin/python benchmarks/camera_gate.py [--pos 550] [--neg 450] [--cache DIR]
        [--json OUT.json] [--plot OUT.png]

The gate's rule was read off the filter-training images, so this plots exactly those: the
training renderer (`train.sim_renderer`, shares 0.20 low light / 0.25 backlight, the
committed models' recipe) on the training seeds 100000+ (pallet) and 105000+ (clutter). It
prints, per rendered condition, the range of the saturated-pixel fraction and how many frames
the gate sends to the backlight filter. ``--cache`` reuses a training cache
(`forksight train camera --cache`); without one the 1,000 frames render in ~6 min.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from services.camera import train as T  # noqa: E402
from services.camera.evaluate import condition_key  # noqa: E402
from services.camera.gate import BacklightGate  # noqa: E402


def fractions(n_pos: int, n_neg: int, cache: str | None) -> dict[str, list[float]]:
    """Saturated fraction of every training frame, by its rendered condition."""
    c = T.TrainConfig()
    r = T.cached(T.sim_renderer(c.distance, c.yaw_deg, p_low_light=0.2, p_backlight=0.25),
                 cache)
    gate = BacklightGate()
    out: dict[str, list[float]] = {"normal": [], "low_light": [], "backlight": []}
    seeds = [(T.TRAIN_SEED_BASE + i, False, [0, 1, i]) for i in range(n_pos)]
    seeds += [(T.TRAIN_SEED_BASE + 5_000 + i, True, [0, 2, i]) for i in range(n_neg)]
    for k, (seed, neg, rs) in enumerate(seeds):
        s = r(seed, neg, np.random.default_rng(rs))
        out[condition_key(s.conditions)].append(gate.saturated_fraction(s.gray))
        if (k + 1) % 100 == 0:
            print(f"{k + 1}/{len(seeds)} frames", flush=True)
    return out


def plot(fr: dict[str, list[float]], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    floor = 1e-6  # frames without a saturated pixel, drawn at the left edge
    bins = np.logspace(-6, 0, 49)
    fig, ax = plt.subplots(figsize=(7, 3.6))
    colours = {"normal": "tab:blue", "low_light": "tab:gray", "backlight": "tab:orange"}
    for k, v in fr.items():
        ax.hist(np.maximum(v, floor), bins=bins, alpha=0.6, color=colours[k],
                label=f"{k.replace('_', ' ')} ({len(v)} frames)")
    ax.axvline(BacklightGate().min_fraction, color="k", ls="--", lw=1,
               label="gate: ≥ 0.1 % of pixels at grey ≥ 250")
    ax.set_xscale("log")
    ax.set_yscale("log")  # the few frames near the gate must stay visible
    ax.set_ylim(0.7, 2000)
    ax.set_xlabel("share of saturated pixels (grey ≥ 250); none → 1e-6")
    ax.set_ylabel("frames")
    ax.set_title("Backlight gate on the filter-training frames")
    ax.legend(fontsize=8, loc="upper center")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pos", type=int, default=550)
    ap.add_argument("--neg", type=int, default=450)
    ap.add_argument("--cache", default=None)
    ap.add_argument("--json", default=None)
    ap.add_argument("--plot", default=None)
    a = ap.parse_args()
    fr = fractions(a.pos, a.neg, a.cache)
    t = BacklightGate().min_fraction
    summ = {k: {"frames": len(v), "min": float(min(v, default=0.0)),
                "max": float(max(v, default=0.0)),
                "to_backlight_filter": int(sum(x >= t for x in v))} for k, v in fr.items()}
    print(json.dumps(summ, indent=2))
    if a.json:
        Path(a.json).write_text(json.dumps(summ, indent=2) + "\n")
    if a.plot:
        plot(fr, a.plot)


if __name__ == "__main__":
    main()
