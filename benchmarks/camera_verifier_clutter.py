"""False accepts of the root thresholds against the candidate verifier on clutter scenes
that neither was fitted on: control seeds 401000+ (inside the control range 200000–499999,
past the 1,000 clutter scenes `camera_control.py` uses), drawn like the evaluation's.

    .venv/bin/python benchmarks/camera_verifier_clutter.py [--scenes 4000] [--base 401000]
        [--workers 2]
        [--candidates var/camera_verifier_clutter.npz] [--json OUT.json]

The deployed detector (camera.yaml) runs once at the verifier's proposal score without the
verifier, the ground check and the openings check (`verifier_fit.collect`, the training's
own collection); the rules are then applied to the same candidates: the root rule (shape
tests + the model's per-class root threshold), the verifier's (shape tests + its class
threshold and the root floor where it decides, else the root threshold), and, when
camera.yaml configures a ground check (ground.py) or an openings check (openings.py), each
of them with it. Duplicate boxes are not suppressed here, so the counts are upper bounds.
~17 min for 4,000 scenes on 2 workers; ``--candidates`` keeps them.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np

from services.camera import verifier_fit as VF
from services.camera.cli import DEFAULT_CAMERA_YAML, load_camera_config
from services.camera.identifier import CameraIdentifier

BASE = 401_000


def rules(c: VF.Candidates, idf: CameraIdentifier) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Which candidates every rule accepts — the root thresholds, the verifier as deployed
    (its floor, the classes it decides), and each with the ground check (ground.py) and the
    openings check (openings.py) when the camera configures them — and the verifier scores."""
    ver = idf.verifier
    root = idf.root_thresholds()
    v = VF.scores(ver.weights, ver.bias, c, ver.class_groups)
    cls, ok, sc = c.column("cls"), c.column("shape_ok").astype(bool), c.column("score")
    floor = idf.config.verifier_floor
    r_acc = ok & (sc > np.array([root[k] for k in cls]))
    v_acc = ok & np.array([(v[i] >= ver.thresholds[k] and (floor is None or sc[i] >= floor))
                           if k in ver.decides else sc[i] > root[k]
                           for i, k in enumerate(cls)], bool)
    out = {"root": r_acc, "verifier": v_acc}
    if idf.ground is not None:
        on_floor = idf.ground.consistent(np.array([r["bbox"] for r in c.rows], float))
        out.update({"root+ground": r_acc & on_floor, "verifier+ground": v_acc & on_floor})
    if idf.openings is not None:  # candidates collected before openings.py lack the value
        op = np.array([r.get("openings", np.inf) for r in c.rows], float)
        pockets = op >= np.array([idf.openings.limit(k) for k in cls])  # nan (no band) fails
        for name in list(out):
            out[f"{name}+openings"] = out[name] & pockets
    return out, v


def compare(c: VF.Candidates, idf: CameraIdentifier) -> dict:
    """False accepts of every rule (``rules``) on the same candidates, in all and per
    frame class."""
    ver = idf.verifier
    root = idf.root_thresholds()
    accepts, v = rules(c, idf)
    cls, ok, sc = c.column("cls"), c.column("shape_ok").astype(bool), c.column("score")
    seeds = c.column("seed")
    per = {k: {"shape_ok_candidates": int((ok & (cls == k)).sum()),
               "root_threshold": root[k], "verifier_threshold": ver.thresholds[k],
               "verifier_decides": k in ver.decides,
               "best_root": float(sc[ok & (cls == k)].max(initial=-9.0)),
               "best_verifier": float(v[ok & (cls == k)].max(initial=-9.0)),
               **{f"{name}_false_accepts": int((acc & (cls == k)).sum())
                  for name, acc in accepts.items()}} for k in root}
    out = {"scenes_with_candidates": len(set(seeds.tolist())), "candidates": len(c.rows),
           "verifier_floor": idf.config.verifier_floor}
    for name, acc in accepts.items():
        out[f"{name}_false_accepts"] = int(acc.sum())
        out[f"{name}_false_accept_scenes"] = sorted({int(s) for s in seeds[acc]})
    return {**out, "by_class": per}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=4000)
    ap.add_argument("--base", type=int, default=BASE, help="first clutter seed (401000–499999)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--camera", default=str(DEFAULT_CAMERA_YAML))
    ap.add_argument("--candidates", default="var/camera_verifier_clutter.npz")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    if a.scenes < 1 or a.base < BASE or a.base + a.scenes > 500_000:
        raise SystemExit("--base/--scenes: control seeds 401000–499999 only")
    _, det = load_camera_config(a.camera)
    det.roi = None
    idf = CameraIdentifier.load(None, det)
    if idf.verifier is None:
        raise SystemExit(f"{a.camera}: no verifier_model configured")
    f = Path(a.candidates)
    if f.is_file():
        c = VF.load_candidates(str(f))
    else:
        d = {**det.to_dict(), "verifier_model": None, "ground_model": None,
             "openings_model": None}  # applied here
        jobs = [("train", a.base + i, True) for i in range(a.scenes)]  # "train": the eval mix
        c = VF.collect(d, jobs, idf.verifier.proposal, None, max(2, det.burst_frames),
                       a.workers, print, 0)
        f.parent.mkdir(parents=True, exist_ok=True)
        VF.save_candidates(c, str(f))
    out = {"scenes": a.scenes, "seeds": [a.base, a.base + a.scenes - 1], **compare(c, idf)}
    text = json.dumps(out, indent=2)
    print(text)
    if a.json:
        Path(a.json).write_text(text + "\n")


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
