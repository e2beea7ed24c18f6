"""What the ground check (services/camera/ground.py) sees: ρ − ρ₀ (the box's size against the
size its floor row implies, log) over the box's floor distance, for the calibration faces it
was fitted on and for the clutter candidates of 4,000 independent scenes that pass the
thesis's shape tests at a positive root score (what the verifier sees); those the root rule
or the verifier would accept are ringed.

    .venv/bin/forksight train camera-covariance --rows var/cov_rows.json   # the faces
    .venv/bin/python benchmarks/camera_verifier_clutter.py --candidates var/clutter.npz
    .venv/bin/python benchmarks/camera_ground_figure.py var/cov_rows.json var/clutter.npz \\
        [--out docs/qualification/figures/camera_ground.png]

Dashed curves: the limits [low, high], widened with distance by the mount's pitch
uncertainty (k·σ·|∂ρ/∂pitch| of a pallet's box there). Clutter outside them is rejected by
geometry alone.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from services.camera import verifier_fit as VF
from services.camera.cli import DEFAULT_CAMERA_YAML, load_camera_config
from services.camera.identifier import CameraIdentifier


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rows")
    ap.add_argument("clutter")
    ap.add_argument("--camera", default=str(DEFAULT_CAMERA_YAML))
    ap.add_argument("--out", default="docs/qualification/figures/camera_ground.png")
    a = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    _, det = load_camera_config(a.camera)
    idf = CameraIdentifier.load(None, det)
    chk = idf.ground
    if chk is None:
        raise SystemExit(f"{a.camera}: no ground_model configured")
    rows = json.loads(Path(a.rows).read_text())
    fb = np.array([r["bbox"] for r in rows], float)
    c = VF.load_candidates(a.clutter)
    cb = np.array([r["bbox"] for r in c.rows], float)
    ver, root = idf.verifier, idf.root_thresholds()
    cls, ok, sc = c.column("cls"), c.column("shape_ok").astype(bool), c.column("score")
    v = VF.scores(ver.weights, ver.bias, c, ver.class_groups) if ver is not None else sc
    seen = ok & (sc >= 0.0)
    strong = ok & ((sc > np.array([root[k] for k in cls])) |
                   np.array([k in (ver.decides if ver else ()) and v[i] >= ver.thresholds[k]
                             for i, k in enumerate(cls)], bool))

    def dist(b: np.ndarray) -> np.ndarray:
        g = chk.geometry
        return g.distance(0.5 * (b[:, 1] + b[:, 3]), g.camera_height_m - chk.box_center_m)

    fig, ax = plt.subplots(figsize=(8, 4.8))
    ax.scatter(dist(fb), chk.log_ratio(fb) - chk.center, s=2, c="tab:green", alpha=0.25,
               label=f"calibration faces ({len(fb)})")
    cr = np.clip(chk.log_ratio(cb) - chk.center, -1.5, 1.5)
    cd = np.clip(dist(cb), 0, 12)
    out = ~chk.consistent(cb)
    for m, mk, col, lab in ((seen & out, "x", "tab:red", "rejected by the floor"),
                            (seen & ~out, "+", "tab:blue", "on the floor at their size")):
        ax.scatter(cd[m], cr[m], s=12, marker=mk, c=col,
                   label=f"clutter candidates, root ≥ 0, {lab} ({int(m.sum())})")
    ax.scatter(cd[strong], cr[strong], s=90, facecolors="none", edgecolors="k",
               label=f"… accepted by the root rule or the verifier ({int(strong.sum())})")
    g = chk.geometry
    ds = np.linspace(1.0, 12.0, 200)  # a pallet's box at each distance: its pitch slack
    below = g.camera_height_m - chk.box_center_m
    top, bot = g.row(ds, below - chk.box_height_m / 2), g.row(ds, below + chk.box_height_m / 2)
    slack = chk.pitch_slack(np.stack([np.zeros_like(ds), top, np.full_like(ds, 300.0), bot],
                                     axis=1))
    ax.plot(ds, chk.low - slack, "--", c="0.3", lw=1)
    ax.plot(ds, chk.high + slack, "--", c="0.3", lw=1)
    ax.set_xlabel("floor distance of the box centre row (m; clipped at 12)")
    ax.set_ylabel("ρ − ρ₀ = log(box height / floor-implied height)")
    ax.set_title("Ground check: pallet faces vs clutter that the HOG filters accept")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=110)
    print(f"wrote {a.out}: {int(seen.sum())} clutter candidates at root ≥ 0, "
          f"{int((seen & out).sum())} outside [{chk.low:+.3f}, {chk.high:+.3f}] (+ pitch); "
          "accepted by a rule "
          f"{int(strong.sum())}, of them outside {int((strong & out).sum())}")


if __name__ == "__main__":
    main()
