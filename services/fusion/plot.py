"""Pictures of the fusion: the image with the projected laser ellipse (red) and the camera
ellipse (blue), thesis Fig. 5.8/5.12, and the qualification charts."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from forksight.messages import FusedIdentification
from forksight.uncertainty import ellipse_points

RED, BLUE, GREEN, GREY = (40, 40, 230), (230, 120, 30), (60, 200, 60), (160, 160, 160)


def _ellipse(img: np.ndarray, mean: Any, cov: Any, colour: tuple[int, int, int], p: float,
             thickness: int = 2) -> None:
    pts = ellipse_points(np.asarray(mean, dtype=float), np.asarray(cov, dtype=float), p, 72)
    cv2.polylines(img, [np.round(pts).astype(np.int32).reshape(-1, 1, 2)], True, colour,
                  thickness, cv2.LINE_AA)


def draw_fused(image_bgr: np.ndarray, fused: list[FusedIdentification], p: float = 0.95
               ) -> np.ndarray:
    """Overlay: laser projection + C* (red), camera peak + covariance (blue), box green if
    confirmed else grey, and the Mahalanobis distance."""
    img = image_bgr.copy()
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    for f in fused:
        if f.camera is not None:
            u0, v0, u1, v1 = (int(round(v)) for v in f.camera.bbox)
            cv2.rectangle(img, (u0, v0), (u1, v1), GREEN if f.confirmed else GREY, 1)
            _ellipse(img, f.camera.peak, f.camera.covariance, BLUE, p)
        if f.projected is not None and f.projected_covariance is not None:
            _ellipse(img, f.projected, f.projected_covariance, RED, p)
            u, v = (int(round(c)) for c in f.projected)
            label = "confirmed" if f.confirmed else (f.reason or "")[:40]
            if f.mahalanobis is not None:
                label += f"  MHD {f.mahalanobis:.2f}"
            cv2.putText(img, label, (u + 8, v - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.45, RED, 1,
                        cv2.LINE_AA)
    return img


def _save(fig: Any, path: Path) -> Path:
    """Lay out, write (120 dpi) and close a campaign chart."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def campaign_charts(result: dict[str, Any], out_dir: Path) -> list[Path]:
    """Confirmation ratio by distance (each tier) and the eq. 5.9 distance of true pallets."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    files = []
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for name, tier in result["tiers"].items():
        if not tier:
            continue
        bins = tier["by_distance"]
        xs = list(bins)
        ax.plot(xs, [bins[k]["confirmed_ratio"] or 0 for k in xs], "o-", label=f"{name}: confirmed")
        ax.plot(xs, [bins[k]["laser_found"] / bins[k]["pallets"] if bins[k]["pallets"] else 0
                     for k in xs], "x--", label=f"{name}: laser found")
    ax.axhline(0.95, color="k", lw=0.8, ls=":")
    ax.set_xlabel("distance bin (m)")
    ax.set_ylabel("share of pallets in view")
    ax.set_ylim(0, 1.02)
    ax.legend(fontsize=7)
    ax.set_title("Fusion: confirmed pallets by distance (|yaw| ≤ 30°)")
    files.append(_save(fig, out_dir / "fusion_confirmed_by_distance.png"))
    f3 = motion_chart(result, out_dir)
    if f3 is not None:
        files.append(f3)
    hist = result.get("_mhd", {})
    if hist:
        fig, ax = plt.subplots(figsize=(6, 3.5))
        r = np.linspace(0, 6, 200)
        for name, vals in hist.items():
            v = np.asarray(vals, dtype=float)
            if v.size:
                near = v[v < 6.0]
                ax.hist(near, bins=48, range=(0, 6), alpha=0.5,
                        weights=np.full(near.size, 8.0 / v.size),
                        label=f"{name} (n={v.size}; {np.sum(v >= 6)} ≥ 6 not shown)")
        ax.plot(r, r * np.exp(-r * r / 2), "k-", lw=1, label="honest covariances (χ₂)")
        ax.axvline(3.0, color="r", lw=0.8, ls=":", label="threshold 3")
        ax.set_xlabel("eq. 5.9 distance of true pairs (laser pallet ↔ its camera id)")
        ax.legend(fontsize=7)
        files.append(_save(fig, out_dir / "fusion_mahalanobis.png"))
    return files


def motion_chart(result: dict[str, Any], out_dir: Path) -> Path | None:
    """Envelope confirmed ratio per tier, overall and by motion state, with the Wilson 95 %
    intervals: where the misses are (stationary = multi-scan, moving = one scan)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tiers = [(n, t) for n, t in result["tiers"].items() if t and t.get("by_motion")]
    if not tiers:
        return None
    fig, ax = plt.subplots(figsize=(6, 3.5))
    width = 0.8 / len(tiers)
    for j, (name, t) in enumerate(tiers):
        cells = [(t["confirmed_ratio"], t.get("confirmed_ratio_ci95"), t["pallets_in_envelope"])]
        cells += [(t["by_motion"][s]["confirmed_ratio"], t["by_motion"][s]["confirmed_ratio_ci95"],
                   t["by_motion"][s]["pallets_in_envelope"]) for s in ("stationary", "moving")]
        xs = np.arange(3) + (j - (len(tiers) - 1) / 2) * width
        ys = [c[0] or 0.0 for c in cells]
        err = np.array([[y - c[1][0], c[1][1] - y] if c[1] else [0.0, 0.0]
                        for y, c in zip(ys, cells, strict=True)]).T
        ax.bar(xs, ys, width * 0.9, yerr=err, capsize=3, label=name)
        for x, c in zip(xs, cells, strict=True):
            ax.text(x, 0.02, f"n={c[2]}", ha="center", fontsize=6, rotation=90, color="w")
    ax.axhline(0.95, color="k", lw=0.8, ls=":")
    ax.set_xticks(range(3), ["all", "stationary", "moving"])
    ax.set_ylim(0, 1.02)
    ax.set_ylabel("confirmed share in the envelope")
    ax.set_title("Fusion: confirmed by motion state (Wilson 95 %)")
    ax.legend(fontsize=7)
    return _save(fig, out_dir / "fusion_confirmed_by_motion.png")
