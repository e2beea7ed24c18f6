"""What the openings check (services/camera/openings.py) sees: the pocket band's contrast of
the calibration faces it was fitted on, per frame class, against the clutter candidates of
4,000 independent scenes that pass the thesis's shape tests at a positive root score and
stand on the floor at their size (what the verifier and the ground check let through);
those the root rule or the verifier would accept are ringed.

    .venv/bin/forksight train camera-openings --rows var/openings_rows.json   # the faces
    .venv/bin/python benchmarks/camera_verifier_clutter.py --candidates var/clutter.npz
    .venv/bin/python benchmarks/camera_openings_figure.py var/openings_rows.json \\
        var/clutter.npz [--out docs/qualification/figures/camera_openings.png]

Dashed line: the class's limit. Clutter left of it shows no fork pockets and is rejected.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from services.camera import verifier_fit as VF
from services.camera.cli import DEFAULT_CAMERA_YAML, load_camera_config
from services.camera.identifier import CameraIdentifier
from services.camera.verifier import FRAME_CLASSES

sys.path.insert(0, str(Path(__file__).resolve().parent))
from camera_verifier_clutter import rules  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rows")
    ap.add_argument("clutter")
    ap.add_argument("--camera", default=str(DEFAULT_CAMERA_YAML))
    ap.add_argument("--out", default="docs/qualification/figures/camera_openings.png")
    a = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    _, det = load_camera_config(a.camera)
    det.roi = None
    idf = CameraIdentifier.load(None, det)
    chk = idf.openings
    if chk is None or idf.verifier is None:
        raise SystemExit(f"{a.camera}: needs openings_model and verifier_model")
    rows = json.loads(Path(a.rows).read_text())
    fv, fc = np.array([r["openings"] for r in rows], float), np.array([r["cls"] for r in rows])
    c = VF.load_candidates(a.clutter)
    cv, cc = np.array([r["openings"] for r in c.rows], float), c.column("cls")
    ok, sc = c.column("shape_ok").astype(bool), c.column("score")
    on_floor = (idf.ground.consistent(np.array([r["bbox"] for r in c.rows], float))
                if idf.ground is not None else np.ones(len(c.rows), bool))
    accepts, _ = rules(c, idf)
    seen = ok & (sc >= 0.0) & on_floor
    strong = seen & (accepts["root"] | accepts["verifier"])
    bins = np.geomspace(0.01, 1.0, 61)
    fig, axes = plt.subplots(len(FRAME_CLASSES), 1, figsize=(8, 8.4), sharex=True)
    for ax, k in zip(axes, FRAME_CLASSES, strict=True):
        f, m = fv[fc == k], seen & (cc == k)
        ax.hist(f, bins, color="tab:green", alpha=0.6, label=f"calibration faces ({f.size})")
        ax2 = ax.twinx()
        ax2.hist(np.clip(cv[m], 0.011, 1.0), bins, color="tab:red", alpha=0.5,
                 label=f"clutter candidates, root ≥ 0, on the floor ({int(m.sum())})")
        s = strong & (cc == k)
        ax2.scatter(np.clip(cv[s], 0.011, 1.0), np.full(int(s.sum()), 0.5), s=90,
                    facecolors="none", edgecolors="k",
                    label=f"… accepted by the root rule or the verifier ({int(s.sum())})")
        lim = chk.limit(k)
        ax.axvline(lim, ls="--", c="0.3", lw=1)
        ax.set_xscale("log")
        ax.set_ylabel(f"{k}\nfaces")
        ax2.set_ylabel("clutter")
        ax2.set_ylim(0, max(ax2.get_ylim()[1], 1.0))
        ax.text(lim, ax.get_ylim()[1] * 0.5, f" limit {lim:.3f}", fontsize=8, va="center")
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        ax.legend(h1 + h2, l1 + l2, loc="upper left", fontsize=7)
    axes[-1].set_xlabel("pocket-band contrast (q85 − q15) / (q85 + q15 + 1), log scale")
    axes[0].set_title("Openings check: pallet faces vs clutter the HOG filters propose")
    fig.tight_layout()
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=110)
    below = ~(cv >= np.array([chk.limit(k) for k in cc]))
    print(f"wrote {a.out}: {int(seen.sum())} clutter candidates at root ≥ 0 on the floor, "
          f"{int((seen & below).sum())} without pockets; accepted by a rule "
          f"{int(strong.sum())}, of them without pockets {int((strong & below).sum())}")


if __name__ == "__main__":
    main()
