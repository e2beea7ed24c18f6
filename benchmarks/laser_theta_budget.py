"""θ error budget of the laser covariance by range (docs/qualification/laser_method.md,
session 8): the RMS θ error of worn pallets straight ahead against the RMS of each reported
part (Censi's sensor part, its first-order wear part, the θ term), and — with a noise-free
scanner — whether the wear error is first-order at all.

With ``--linear`` (implies the noise-free scanner) each identification's linear wear error
Δx = −H⁻¹ Gᵀ (∂r/∂q · δq) is computed from the block parameters the simulator drew, with the
matcher's own final association, and regressed on the actual error: slope 1 and corr ≈ 1
mean eq. 3.14's wear part is exact. The identifier does not return its association, so the
script captures the arguments of its ``censi_covariance`` call (a diagnostic hook only).

Run:  OMP_NUM_THREADS=1 .venv/bin/python benchmarks/laser_theta_budget.py
      [--distances 1.5 2.1 2.7 4.0] [--scans 1] [--n 300] [--worn 1.0] [--noise-free]
      [--linear] [--set FIELD=VALUE ...] [--json FILE] [--plot FILE.png]
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np
from laser_axis_consistency import emit, overrides  # benchmarks/ is the script's directory

import services.laser.identifier as ident
from forksight.geometry import Pose2, wrap_angle
from forksight.profiles import pallet_profile
from services.laser.config import LaserConfig
from services.laser.covariance import stacked_residuals
from services.laser.model import pallet_model
from services.laser.preprocess import prepare
from services.laser.qualify import CampaignConfig, Simulator, pallet_scene

PROFILE = pallet_profile("epal")
MDEG = 180e3 / math.pi
_CAPTURED: dict[str, tuple] = {}


def _capture(fn):
    def wrapped(hits, variance, *args, **kw):
        _CAPTURED["last"] = (hits, variance, args[2] if len(args) > 2 else kw["model"],
                             kw.get("sil"), kw.get("pose"))
        return fn(hits, variance, *args, **kw)
    return wrapped


def true_block_delta(scene, model) -> np.ndarray:
    """(B·4,) simulator block parameters minus the model's nominal ones (pallet at the
    world origin, as ``pallet_scene`` places it)."""
    k = [i for i, (kd, ow) in enumerate(zip(scene.kinds, scene.owners, strict=True))
         if kd == "block" and ow == "pallet"]
    q = np.array([[scene.centers[i][0], scene.centers[i][1], scene.sizes[i][0],
                   scene.sizes[i][1]] for i in k])
    return (q - model.blocks).ravel()


def linear_wear_error(captured: tuple, dq: np.ndarray) -> np.ndarray:
    """−H⁻¹ Gᵀ (∂r/∂q · δq) over the ranges and silhouettes the identifier matched."""
    jx, w, d_q, blk = stacked_residuals(*captured)
    g = w[:, None] * jx
    rq = (d_q * dq.reshape(-1, 4)[blk]).sum(axis=1)
    return -np.linalg.solve(jx.T @ g, g.T @ rq)


def cell(sim: Simulator, cfg: LaserConfig, d: float, k: int, n: int, worn: float,
         linear: bool, rng: np.random.Generator) -> dict:
    model = pallet_model(PROFILE, cfg.tolerance_scale)
    err, parts, pred, requests = [], [], [], 0
    while len(err) < n and requests < 3 * n:
        requests += 1
        scene = pallet_scene(rng, worn)
        scans, truth = sim.scans(scene, Pose2(-d, 0.0, 0.0), k, rng)
        prep = prepare(scans, cfg)
        acc = []  # as identify_prepared: every candidate, the best accepted one reported
        for c in ident.candidates(prep, PROFILE, cfg, np.random.default_rng(cfg.seed)):
            det = ident.evaluate_candidate(prep, c, PROFILE, model, cfg)
            if det.accepted:
                acc.append((det.quality["residual_chi2"], len(acc), det, _CAPTURED.get("last")))
        if not acc:
            continue
        _, _, det, cap = min(acc)
        e = det.pose - truth[0]
        e[2] = wrap_angle(e[2])
        cs, cw = det.cov_parts
        err.append(e)
        parts.append([cs[2, 2], cw[2, 2], det.covariance[2, 2]])
        if linear:
            pred.append(linear_wear_error(cap, true_block_delta(scene, model)))
    e, p = np.array(err), np.array(parts)
    out = {"distance": d, "scans": k, "requests": requests, "identified": len(e),
           "theta_rms_error_mdeg": round(float(np.sqrt(np.mean(e[:, 2] ** 2)) * MDEG), 1),
           "theta_rms_sensor_mdeg": round(float(np.sqrt(p[:, 0].mean()) * MDEG), 1),
           "theta_rms_wear_mdeg": round(float(np.sqrt(p[:, 1].mean()) * MDEG), 1),
           "theta_rms_total_mdeg": round(float(np.sqrt(p[:, 2].mean()) * MDEG), 1),
           "theta_z2": round(float(np.mean(e[:, 2] ** 2 / p[:, 2])), 3)}
    if linear:
        q = np.array(pred)
        for j, name in enumerate(("x", "y", "theta")):
            out[f"{name}_slope"] = round(float(np.polyfit(q[:, j], e[:, j], 1)[0]), 3)
            out[f"{name}_corr"] = round(float(np.corrcoef(q[:, j], e[:, j])[0, 1]), 3)
        out["theta_rms_linear_mdeg"] = round(float(np.sqrt(np.mean(q[:, 2] ** 2)) * MDEG), 1)
    return out


def plot(out: dict, path: str) -> None:
    """RMS θ error against the reported parts by range (one panel per scan count)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ks = sorted({c["scans"] for c in out["cells"]})
    fig, axes = plt.subplots(1, len(ks), figsize=(5.5 * len(ks), 4), squeeze=False)
    for ax, k in zip(axes[0], ks, strict=True):
        cs = [c for c in out["cells"] if c["scans"] == k]
        d = [c["distance"] for c in cs]
        for key, label, style in (("theta_rms_error_mdeg", "actual θ error (RMS)", "ko-"),
                                  ("theta_rms_total_mdeg", "reported σθ (RMS)", "b^-"),
                                  ("theta_rms_wear_mdeg", "its first-order wear part", "g--"),
                                  ("theta_rms_sensor_mdeg", "its sensor part", "c:")):
            ax.plot(d, [c[key] for c in cs], style, label=label)
        if "theta_rms_linear_mdeg" in cs[0]:
            ax.plot(d, [c["theta_rms_linear_mdeg"] for c in cs], "rs-",
                    label="linear wear error (true δq)")
        ax.set_xlabel("range (m)")
        ax.set_ylabel("mdeg")
        ax.set_title(f"{k} scan(s), worn {out['worn']}, noise-free {out['noise_free']}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--distances", type=float, nargs="+", default=[1.5, 2.1, 2.7, 4.0])
    ap.add_argument("--scans", type=int, nargs="+", default=[1])
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--worn", type=float, default=1.0)
    ap.add_argument("--noise-free", action="store_true")
    ap.add_argument("--linear", action="store_true")
    ap.add_argument("--seed", type=int, default=9)
    ap.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE")
    ap.add_argument("--json", default=None)
    ap.add_argument("--plot", default=None, metavar="FILE.png")
    a = ap.parse_args()
    cfg = LaserConfig().with_(**overrides(a.set, LaserConfig()))
    sim = Simulator(CampaignConfig())
    if a.noise_free or a.linear:
        sim.model = sim.model.with_(range_sigma=1e-6, bearing_sigma_deg=1e-6, mixed_pixel=0.0)
    if a.linear:
        ident.censi_covariance = _capture(ident.censi_covariance)
    rng = np.random.default_rng(a.seed)
    cells = []
    for d in a.distances:
        for k in a.scans:
            c = cell(sim, cfg, d, k, a.n, a.worn, a.linear, rng)
            cells.append(c)
            print(json.dumps(c), file=sys.stderr, flush=True)
    out = {"worn": a.worn, "noise_free": bool(a.noise_free or a.linear), "set": a.set,
           "seed": a.seed, "cells": cells}
    emit(out, a.json)
    if a.plot:
        plot(out, a.plot)


if __name__ == "__main__":
    main()
