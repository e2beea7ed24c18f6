"""Training and calibration of the candidate verifier (verifier.py).

Training candidates: the deployed detector (its filters, gate, bursts) run at the proposal
score on training scenes (seeds 110000–119999: the training range, not the root filter's
own 100000–109999), drawn like the evaluation's inside the envelope, each as the standing
camera's window (burst.py). Calibration: the same detector on the calibration clutter
scenes the root thresholds were fitted on (control seeds 205000+, never control-set or
evaluation seeds) — per frame class the best verifier score that passes the shape tests,
plus the margin. Rendering and detection run in ``workers`` spawned processes (each scene is
independent and seeded, so the result does not depend on the worker count).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from services.camera.pool import parallel_map
from services.camera.verifier import (
    FRAME_CLASSES,
    POOLED,
    SHAPE_NAMES,
    candidate_labels,
    features,
    fit_thresholds,
    frame_class,
    shape_features,
)

VERIFIER_SEED_BASE = 110_000  # pallet scenes 110000 + i, clutter scenes 115000 + i
# training scene kinds → (low light, backlight) shares, with their own seed blocks: the
# evaluation's mix, and scenes all dark / all backlit for those classes' hard candidates
TRAIN_SHARES = {"train": (0.15, 0.15), "train_low_light": (1.0, 0.0),
                "train_backlight": (0.0, 1.0)}
TRAIN_BASES = {"train": 110_000, "train_low_light": 120_000, "train_backlight": 130_000}
CALIBRATION_CLUTTER_BASE = 205_000  # train.CONTROL_SEED_BASE + 5000 (calibrate's clutter)
# calibration clutter sources: (cache sub-directory, shares (low light, backlight), burst)
SOURCES = {"env": ("control_env", (0.15, 0.15)),
           "low_light": ("control_env_low_light", (1.0, 0.0)),
           "backlight": ("control_env_backlight", (0.0, 1.0))}


@dataclass
class Candidates:
    X: np.ndarray  # (n, D) verifier features
    rows: list[dict[str, Any]]  # per candidate: seed, neg, cls, score, shape_ok, iou, err

    def column(self, key: str) -> np.ndarray:
        return np.array([r[key] for r in self.rows])


_STATE: dict[str, Any] = {}


def _init(det: dict[str, Any], proposal: float, cache: str | None, burst: int) -> None:
    from services.camera.identifier import CameraIdentifier, DetectorConfig

    cfg = DetectorConfig(**{**det, "verifier_model": None, "threshold": proposal})
    idf = CameraIdentifier.load(None, cfg)
    for sp in idf.specialists.values():
        sp.config.threshold = proposal
    _STATE.update(idf=idf, cache=cache, burst=burst)


def _window(kind: str, seed: int, no_pallets: bool) -> tuple[list[np.ndarray], list[Any]]:
    """The frame window of one scene: a training scene rendered as the standing camera's
    window, or a cached calibration scene (single frame; ``burst`` = the dark windows)."""
    from services.camera import train as T
    from services.camera.evaluate import EvalConfig, render_window

    cache, burst = _STATE["cache"], _STATE["burst"]
    if kind in TRAIN_SHARES:
        ecfg = EvalConfig()
        window, truths, _ = render_window(seed, no_pallets, ecfg.distance, ecfg.yaw_deg,
                                          TRAIN_SHARES[kind], burst=burst)
        return window, truths
    if kind == "burst":
        sub = f"control_burst{burst}_low_light_neg"
        return T.dark_window_renderer(burst, os.path.join(cache, sub) if cache else None)(
            seed), []
    sub, shares = SOURCES[kind]
    rend = T.cached(T.envelope_renderer(shares=shares), os.path.join(cache, sub)
                    if cache else None)
    s = rend(seed, no_pallets, np.random.default_rng([0, 5, seed]))
    return [s.gray], []


def _candidates(job: tuple[str, int, bool]) -> tuple[list[np.ndarray], list[dict[str, Any]]]:
    from services.camera.burst import identify_window
    from services.camera.evaluate import _iou

    kind, seed, no_pallets = job
    idf = _STATE["idf"]
    window, truths = _window(kind, seed, no_pallets)
    if kind in ("low_light", "backlight"):
        window = window[-1:]  # the forced-class calibration frames run alone
    out, _, n = identify_window(idf, window, debug=True)
    X, rows = [], []
    for d, g in out:
        cls = frame_class(g["filter"], g["low_light"], g["frames"])
        ious = [(_iou(d.bbox, t.bbox), k, t) for k, t in enumerate(truths)]
        iou, face, t = max(ious, key=lambda z: z[0], default=(0.0, None, None))
        shape_ok = d.reason is None or d.reason.startswith("verifier")
        X.append(features(half(g["window"]), shape_features(
            d.score, d.bbox, g["raw_peak"], g["std"], g["levels"], idf.max_levels, cls)))
        rows.append({"kind": kind, "seed": seed, "neg": no_pallets, "cls": cls,
                     "face": face, "bbox": [float(v) for v in d.bbox],
                     "score": d.score, "shape_ok": shape_ok, "iou": iou,
                     "openings": float(g["openings"]),
                     "err": None if t is None else float(np.hypot(
                         d.peak[0] - t.face_center_px[0], d.peak[1] - t.face_center_px[1]))})
    return X, rows


def half(a: np.ndarray) -> np.ndarray:
    """HOG windows are kept at float16 precision (features in [0, 0.4]: ≤ 2e-4 rounding, far
    below what moves a linear SVM), which halves the candidate store; applied to fresh and
    stored candidates alike (idempotent), so a fit does not depend on where they came from."""
    return np.asarray(a).astype(np.float16).astype(np.float32)


def collect(det: dict[str, Any], jobs: list[tuple[str, int, bool]], proposal: float,
            cache: str | None = None, burst: int = 3, workers: int = 1,
            log: Callable[[str], None] = lambda s: None, dim: int = 0) -> Candidates:
    """Candidates of every job (kind, seed, no_pallets), in job order."""
    X: list[np.ndarray] = []
    rows: list[dict[str, Any]] = []
    for x, r in parallel_map(_candidates, jobs, _init, (det, proposal, cache, burst), workers,
                             log, "scenes"):
        X += x
        rows += r
    return Candidates(np.array(X, np.float32).reshape(len(X), -1 if X else dim), rows)


def fit(cands: Candidates, C: float, pos_weight: float, groups: dict[str, str] = POOLED,
        seed: int = 0) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """One linear SVM per weight group (``groups``: frame class → group) on its labelled
    candidates (train.fit_svm, the root filter's solver)."""
    from services.camera.train import fit_svm

    y = candidate_labels(cands.column("iou"), ~cands.column("neg").astype(bool))
    grp = np.array([groups[c] for c in cands.column("cls")]) if cands.rows else np.zeros(0)
    W: dict[str, np.ndarray] = {}
    B: dict[str, float] = {}
    for g in sorted(set(groups.values())):
        k = (y >= 0) & (grp == g)
        if (y[k] == 1).sum() < 10 or (y[k] == 0).sum() < 10:
            raise ValueError(f"verifier ({g} frames): {(y[k] == 1).sum()} face and "
                             f"{(y[k] == 0).sum()} clutter candidates; need ≥ 10 of each")
        w, b = fit_svm(cands.X[k], y[k], C, pos_weight, seed)
        W[g], B[g] = np.asarray(w, np.float32).reshape(-1), float(b)
    return W, B


def scores(W: dict[str, np.ndarray], B: dict[str, float], cands: Candidates,
           groups: dict[str, str] = POOLED) -> np.ndarray:
    """Every candidate's verifier score with its own group's weights."""
    v = np.zeros(len(cands.rows))
    if not cands.rows:
        return v
    grp = np.array([groups[c] for c in cands.column("cls")])
    for g in W:
        m = grp == g
        v[m] = cands.X[m] @ W[g] + B[g]
    return v


def recall_at(cands: Candidates, scores: np.ndarray, thresholds: dict[str, float],
              max_err: float = 10.0) -> dict[str, dict[str, int]]:
    """Per frame class: good face candidates (IoU ≥ 0.5, peak ≤ max_err px, shape tests
    passed) and how many of them the verifier accepts; clutter candidates accepted."""
    out: dict[str, dict[str, int]] = {}
    for i, r in enumerate(cands.rows):
        o = out.setdefault(r["cls"], {"faces": 0, "accepted": 0, "clutter_accepted": 0})
        ok = r["shape_ok"] and scores[i] >= thresholds[r["cls"]]
        if (not r["neg"] and r["iou"] >= 0.5 and r["shape_ok"] and r["err"] is not None
                and r["err"] <= max_err):
            o["faces"] += 1
            o["accepted"] += int(ok)
        if r["neg"]:
            o["clutter_accepted"] += int(ok)
    return out


def calibration_jobs(n_env: int, n_dark: int, n_burst: int, n_backlight: int
                     ) -> list[tuple[str, int, bool]]:
    b = CALIBRATION_CLUTTER_BASE
    return ([("env", b + i, True) for i in range(n_env)]
            + [("low_light", b + i, True) for i in range(n_dark)]
            + [("burst", b + i, True) for i in range(n_burst)]
            + [("backlight", b + i, True) for i in range(n_backlight)])


def train_jobs(n_pos: int, n_neg: int, kind: str = "train") -> list[tuple[str, int, bool]]:
    """Pallet scenes base + i and clutter scenes base + 5000 + i of one training kind."""
    b = TRAIN_BASES[kind]
    return ([(kind, b + i, False) for i in range(n_pos)]
            + [(kind, b + 5_000 + i, True) for i in range(n_neg)])


def save_candidates(c: Candidates, path: str) -> None:
    import json

    np.savez(path, X=c.X, rows=np.array(json.dumps(c.rows)))


def load_candidates(path: str) -> Candidates:
    import json

    with np.load(path, allow_pickle=False) as z:
        X = z["X"].astype(np.float32)
        rows = json.loads(str(z["rows"]))
    n = X.shape[1] - len(SHAPE_NAMES) if X.ndim == 2 else 0
    if n > 0:
        X[:, :n] = half(X[:, :n])
    return Candidates(X, rows)


def collect_cached(det: dict[str, Any], name: str, jobs: list[tuple[str, int, bool]],
                   proposal: float, store: str | None, **kw: Any) -> Candidates:
    """``collect``, kept under ``store``/``name``.npz (the candidates do not depend on the
    verifier, so re-fitting it with other settings re-uses them)."""
    if store is None:
        return collect(det, jobs, proposal, **kw)
    f = os.path.join(store, f"{name}.npz")
    if os.path.isfile(f):
        return load_candidates(f)
    c = collect(det, jobs, proposal, **kw)
    os.makedirs(store, exist_ok=True)
    save_candidates(c, f)
    return c


def concat(*cs: Candidates) -> Candidates:
    return Candidates(np.concatenate([c.X for c in cs]), [r for c in cs for r in c.rows])


def calibrate(W: dict[str, np.ndarray], B: dict[str, float], cal: Candidates, margin: float,
              groups: dict[str, str] = POOLED) -> tuple[dict[str, float], dict[str, Any]]:
    """Per-class thresholds from the calibration clutter (fit_thresholds) and a summary."""
    v = scores(W, B, cal, groups)
    ok = cal.column("shape_ok").astype(bool) if cal.rows else np.zeros(0, bool)
    cls = cal.column("cls") if cal.rows else np.zeros(0, str)
    by = {c: v[ok & (cls == c)] for c in FRAME_CLASSES}
    thr = fit_thresholds(by, margin)
    info = {c: {"clutter_candidates": int(len(by[c])),
                "best": float(by[c].max()) if len(by[c]) else None,
                "threshold": thr[c]} for c in FRAME_CLASSES}
    return thr, info
