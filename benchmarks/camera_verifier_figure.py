"""What the candidate verifier (services/camera/verifier.py) sees: root score against
verifier score, per frame class, for the control faces and for every candidate on 4,000
independent clutter scenes that passed the thesis's shape tests.

    .venv/bin/python benchmarks/camera_control.py --pos 400 --neg 1000 --rows var/ctl_rows.json
    .venv/bin/python benchmarks/camera_verifier_clutter.py   # var/camera_verifier_clutter.npz
    .venv/bin/python benchmarks/camera_verifier_figure.py var/ctl_rows.json \\
        var/camera_verifier_clutter.npz [--out docs/qualification/figures/camera_verifier.png]

Dashed vertical lines: the root thresholds; solid horizontal lines: the verifier's. A clutter
candidate is a false accept of the root rule right of the dashed line, of the verifier
above the solid one (single dark frames: the verifier does not decide, the root line does).
Faces: each face's best verifier-scored candidate, green when accepted within 10 px.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from services.camera import verifier_fit as VF
from services.camera.cli import DEFAULT_CAMERA_YAML, load_camera_config
from services.camera.identifier import CameraIdentifier
from services.camera.verifier import FRAME_CLASSES


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rows")
    ap.add_argument("clutter")
    ap.add_argument("--camera", default=str(DEFAULT_CAMERA_YAML))
    ap.add_argument("--out", default="docs/qualification/figures/camera_verifier.png")
    a = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    _, det = load_camera_config(a.camera)
    idf = CameraIdentifier.load(None, det)
    if idf.verifier is None:
        raise SystemExit(f"{a.camera}: no verifier_model configured")
    old = idf.root_thresholds()
    faces = json.loads(Path(a.rows).read_text())
    cands = VF.load_candidates(a.clutter)
    ver = idf.verifier
    v = VF.scores(ver.weights, ver.bias, cands, ver.class_groups)
    ok = cands.column("shape_ok").astype(bool)
    clutter = [{"frame_class": r["cls"], "score": r["score"], "verifier": float(v[i])}
               for i, r in enumerate(cands.rows) if ok[i]]
    fig, axes = plt.subplots(1, 4, figsize=(15, 4.2), sharey=True)
    for ax, cls in zip(axes, FRAME_CLASSES, strict=True):
        cl = [c for c in clutter if c["frame_class"] == cls and c["verifier"] is not None]
        ax.scatter([c["score"] for c in cl], [c["verifier"] for c in cl], s=9, c="tab:red",
                   alpha=0.5, label=f"clutter candidates, shape tests passed ({len(cl)})")
        good = bad = 0
        for r in faces:
            if r.get("frame_class") != cls:
                continue
            pts = [(n[0], x) for n, x in zip(r["near"], r["verifier"], strict=True)
                   if x is not None]
            if not pts:
                continue
            s, x = max(pts, key=lambda p: p[1])
            ax.scatter([s], [x], s=9, c="tab:green" if r["good"] else "0.55", alpha=0.7)
            good += r["good"]
            bad += not r["good"]
        ax.scatter([], [], s=9, c="tab:green", label=f"faces accepted ≤ 10 px ({good})")
        ax.scatter([], [], s=9, c="0.55", label=f"faces not counted ({bad})")
        ax.axvline(old[cls], color="k", ls="--", lw=1, label=f"root threshold "
                   f"({old[cls]:.2f})")
        t = idf.verifier.thresholds[cls]
        ax.axhline(t, color="k", lw=1, label=f"verifier threshold ({t:.2f})")
        ax.set_title(cls.replace("_", " ") + ("" if cls in ver.decides
                                               else " (root threshold decides)"))
        ax.set_xlabel("root filter score")
        ax.legend(fontsize=7, loc="upper left")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("verifier score")
    fig.suptitle("Candidate verifier: control faces (scenes 300000+) and 4,000 independent "
                 "clutter scenes (401000+)")
    fig.tight_layout()
    fig.savefig(a.out, dpi=110)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
