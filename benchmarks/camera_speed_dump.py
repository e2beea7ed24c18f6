"""Byte-for-byte output check for camera speed work (issue #4, round 7): dump every
identification (bbox, peak, covariance, score, accepted, reason) of the camera code under ROOT
to JSON, for the old and the new code, and ``cmp`` the two files.

    mkdir -p /tmp/cam7_head && git archive HEAD | tar -x -C /tmp/cam7_head
    .venv/bin/python benchmarks/camera_speed_dump.py /tmp/cam7_head /tmp/head.json \
        --n 300 --model var/cam6/m_t3.npz
    .venv/bin/python benchmarks/camera_speed_dump.py . /tmp/new.json \
        --n 300 --model var/cam6/m_t3.npz
    cmp /tmp/head.json /tmp/new.json

Images: the 30 ``camera_speed.py`` frames (seeds 910000+, full frame and ROI) and ``--n``
control renders (seeds 300000+, every third a pallet-free clutter image, all lighting
conditions; full frame, ROI and threshold −1.2, see ``camera_speed_equivalence.py``), with the
committed model; each ``--model`` adds the 30 frames and min(n, 60) control renders with that
model (e.g. a K = 2 mixture, whose scoring path differs). JSON floats are printed with
repr precision, so equal files mean bit-identical answers.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

for _k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_k, "1")

FIELDS = ("bbox", "peak", "covariance", "score", "accepted", "reason")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("root", help="checkout whose services/camera is dumped")
    ap.add_argument("out")
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--model", action="append", default=[], help="extra model file(s)")
    a = ap.parse_args()
    root = os.path.abspath(a.root)
    models = [os.path.abspath(m) for m in a.model]
    sys.path[:0] = [root, os.path.join(root, "benchmarks")]
    os.chdir(root)
    import cv2

    import services.camera.identifier as ci

    if not ci.__file__.startswith(root):
        raise SystemExit(f"imported {ci.__file__}, not the code under {root}")
    import camera_speed_equivalence as eq
    from camera_speed import bench_frames

    cv2.setNumThreads(1)

    def dump(idfs: dict, img) -> dict:
        return {k: [{f: getattr(d, f) for f in FIELDS} for d in idf.identify(img)]
                for k, idf in idfs.items()}

    res: dict = {}
    for m in [None, *models]:
        idfs = eq.identifiers(m)
        tag = m or "committed"
        res[tag + "/camera_speed"] = [dump({k: idfs[k] for k in ("full", "roi")}, im)
                                      for im in bench_frames(910_000, 30)]
        recs = []
        for s in range(300_000, 300_000 + (a.n if m is None else min(a.n, 60))):
            img, cond = eq.render(s)
            recs.append({"seed": s, "conditions": cond, "outputs": dump(idfs, img)})
        res[tag + "/control"] = recs
        print(tag, "done", file=sys.stderr, flush=True)
    with open(a.out, "w") as f:
        json.dump(res, f, indent=0, sort_keys=True)
    n_id = sum(len(v) for t in res.values() for r in t
               for v in (r["outputs"] if "outputs" in r else r).values())
    print(f"{n_id} identifications", file=sys.stderr)


if __name__ == "__main__":
    main()
