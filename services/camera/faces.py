"""Matched faces of the deployed camera pipeline on seeded scenes (its own calibrations).

Why: the covariance (covariance_fit.py) and the appearance offset (offset_fit.py) are fitted
on what the deployed detector — filters, gate, bursts, verifier — actually accepts, counted
with the evaluation's matching (``evaluate.score_image``), on scenes drawn like the
evaluation's (``evaluate.render_window``: the camera service's frame window) in a chosen mix
of light. Rendering and detection run in spawned workers (``pool.parallel_map``); every scene
is seeded, so the rows do not depend on the worker count.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from services.camera.pool import parallel_map
from services.camera.verifier import frame_class

# scene kinds → (low light, backlight) shares of the draw
SHARES = {"env": (0.15, 0.15), "dark": (1.0, 0.0), "backlit": (0.0, 1.0), "wide": (0.15, 0.15)}
# … and their envelope (distance m, yaw °), drawn and counted: the evaluation's (thesis)
# one, or the detector's whole operating range (the ground check must hold over all of it)
WIDE = ((1.0, 6.0), (-30.0, 30.0))
MAX_SCENES = 10_000  # per kind and seed block

_STATE: dict[str, Any] = {}


def _init(det: dict[str, Any], windows: bool) -> None:
    from services.camera.identifier import CameraIdentifier, DetectorConfig

    # as deployed: which faces are accepted does not depend on the covariance or the offset,
    # and the rows keep what does not either (eq. 3.3 σ, the peak before the offset)
    _STATE.update(idf=CameraIdentifier.load(None, DetectorConfig(**det)), windows=windows)


def _rows(job: tuple[str, int]) -> list[dict[str, Any]]:
    """Matched faces of one scene: frame class, peak error, eq. 3.3 σ, box, score; with
    ``windows`` also the root window and the raw peak (before the appearance offset)."""
    from services.camera.burst import identify_window
    from services.camera.evaluate import EvalConfig, render_window, score_image

    kind, seed = job
    idf, want = _STATE["idf"], _STATE["windows"]
    ecfg = EvalConfig(distance=WIDE[0], yaw_deg=WIDE[1]) if kind == "wide" else EvalConfig()
    window, truths, _ = render_window(seed, False, ecfg.distance, ecfg.yaw_deg, SHARES[kind],
                                      burst=int(idf.config.burst_frames))
    out, _, _ = identify_window(idf, window, debug=want)
    dbg = {d.id: g for d, g in out}
    faces, _ = score_image([d for d, _ in out], truths, ecfg)
    rows = []
    for f in faces:
        if f.match is None:
            continue
        g, b = dbg[f.match.id], f.match.bbox
        r = {"kind": kind, "seed": seed,
             "cls": frame_class(g["filter"], g["low_light"], g["frames"]),
             "err": [float(v) for v in f.error], "std": [float(v) for v in g["std"]],
             "size": [float(b[2] - b[0]), float(b[3] - b[1])], "bbox": [float(v) for v in b],
             "score": float(f.match.score), "good": bool(f.good),
             "openings": float(g["openings"]),
             "distance": float(f.truth.distance),
             "yaw_deg": float(np.degrees(f.truth.yaw))}
        if want:
            r.update(window=np.asarray(g["window"], np.float16),
                     raw_u=float(g["raw_peak"][0]), offset_px=float(g["offset_px"]),
                     center_u=float(f.truth.face_center_px[0]))
        rows.append(r)
    return rows


def jobs(blocks: list[tuple[str, int, int]]) -> list[tuple[str, int]]:
    """(kind, seed base, scenes) blocks → scene jobs; blocks must not overlap."""
    out: list[tuple[str, int]] = []
    spans = []
    for kind, base, n in blocks:
        if kind not in SHARES or not 0 <= n <= MAX_SCENES:
            raise ValueError(f"scene block {kind!r}: {n} scenes (kinds {', '.join(SHARES)}, "
                             f"≤ {MAX_SCENES} each)")
        if any(base < b1 and b0 < base + n for b0, b1 in spans):
            raise ValueError(f"scene block {kind} {base}+{n} overlaps another block")
        spans.append((base, base + n))
        out += [(kind, base + i) for i in range(n)]
    return out


def collect(det: dict[str, Any], job_list: list[tuple[str, int]], workers: int = 1,
            log: Callable[[str], None] = lambda s: None, windows: bool = False
            ) -> list[dict[str, Any]]:
    """Matched-face rows of every scene, in job order."""
    rows: list[dict[str, Any]] = []
    for r in parallel_map(_rows, job_list, _init, (det, windows), workers, log, "scenes"):
        rows += r
    return rows


def save_rows(rows: list[dict[str, Any]], path: str | Path) -> None:
    """Rows (with or without windows) as one npz: the windows stacked, the rest as JSON."""
    import json

    wins = [r["window"] for r in rows if "window" in r]
    if wins and len(wins) != len(rows):
        raise ValueError("rows with and without windows")
    plain = [{k: v for k, v in r.items() if k != "window"} for r in rows]
    extra = {"windows": np.stack(wins).astype(np.float16)} if wins else {}
    np.savez(path, rows=np.array(json.dumps(plain)), **extra)


def load_rows(path: str | Path) -> list[dict[str, Any]]:
    import json

    with np.load(path, allow_pickle=False) as z:
        rows = json.loads(str(z["rows"]))
        if "windows" in z.files:
            for r, w in zip(rows, z["windows"], strict=True):
                r["window"] = w
    return rows
