"""Pictures of the safety check: admissible region with the inscribed ellipse (thesis Fig.
6.14–6.15), the measurement chain with its ellipses (Fig. 6.13) and the image with the laser
(red) and camera (blue) ellipses (Fig. 5.12)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from forksight.errors import InputError  # noqa: E402
from forksight.geometry import Pose2  # noqa: E402
from forksight.uncertainty import ellipse_points  # noqa: E402
from services.safety.path import Footprint  # noqa: E402
from services.safety.probability import SafetyResult  # noqa: E402
from services.safety.region import AdmissibleRegion  # noqa: E402


def _k_ellipse(C: np.ndarray, k: float, n: int = 200) -> np.ndarray:
    L = np.linalg.cholesky(C + 1e-300 * np.eye(2))
    t = np.linspace(0, 2 * np.pi, n)
    return (np.stack([np.cos(t), np.sin(t)], 1) * k) @ L.T


def plot_region(ax: Any, region: AdmissibleRegion, safety: SafetyResult | None = None) -> None:
    """(y, θ) plane: the eight boundary functions, the polygon, the ellipses."""
    lim = region.theta_limits(safety.x_band if safety else (0.0,))
    span = 1.3 * (max(abs(lim[0]), abs(lim[1])) if lim else 0.1)
    t = np.linspace(-span, span, 600)
    g = region.boundary(t, 0.0)
    for c, gc in zip(region.constraints, g, strict=True):
        style = "-" if c.check == "face" else "--"
        ax.plot(
            gc,
            np.rad2deg(t),
            style,
            lw=0.8,
            color="tab:orange" if c.side > 0 else "tab:green",
            alpha=0.7,
        )
    if safety is not None and len(safety.polygon):
        P = np.vstack([safety.polygon, safety.polygon[:1]])
        ax.fill(
            P[:, 0], np.rad2deg(P[:, 1]), color="tab:blue", alpha=0.15, label="admissible polygon"
        )
        ax.plot(P[:, 0], np.rad2deg(P[:, 1]), color="tab:blue", lw=1.5)
        C2 = safety.cov_local[1:, 1:]
        e95 = _k_ellipse(C2, float(np.sqrt(-2 * np.log(0.05))))
        ax.plot(
            e95[:, 0], np.rad2deg(e95[:, 1]), color="tab:red", lw=1, ls=":", label="95 % ellipse"
        )
        if safety.k > 0:
            ek = _k_ellipse(C2, safety.k)
            ax.plot(
                ek[:, 0],
                np.rad2deg(ek[:, 1]),
                color="tab:red",
                lw=2,
                label=f"inscribed: k = {safety.k:.2f}, P = {safety.p_ellipse:.4f}",
            )
    ax.axhline(0, color="k", lw=0.4)
    ax.axvline(0, color="k", lw=0.4)
    ax.set_xlim(-0.25, 0.25)
    ax.set_ylim(np.rad2deg(-span), np.rad2deg(span))
    ax.set_xlabel("lateral error y [m]")
    ax.set_ylabel("angular error θ [deg]")
    ax.set_title("Admissible error region and inscribed ellipse (Fig. 6.14–6.15)")
    ax.legend(loc="upper right", fontsize=7)


def _pose_arrow(ax: Any, p: Pose2, color: str, label: str, length: float = 0.3) -> None:
    ax.arrow(
        p.x,
        p.y,
        length * np.cos(p.theta),
        length * np.sin(p.theta),
        width=0.01,
        color=color,
        length_includes_head=True,
    )
    ax.annotate(
        label, (p.x, p.y), textcoords="offset points", xytext=(4, -10), fontsize=7, color=color
    )


def plot_chain(
    ax: Any, assessment: Any, scan_points_vehicle: np.ndarray | None = None, p: float = 0.95
) -> None:
    """Vehicle frame: footprint, laser, pallet blocks, reference pose, path, 95 % ellipses."""
    ch = assessment.chain
    fork = assessment.region.fork
    fp = Footprint()
    for x0, y0, x1, y1 in fp.rectangles(fork):
        ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, color="0.4", lw=0.8))
    if scan_points_vehicle is not None and len(scan_points_vehicle):
        ax.plot(scan_points_vehicle[:, 0], scan_points_vehicle[:, 1], ".", ms=1.5, color="0.5")
    blocks = assessment.region.pallet.block_footprints()
    for x0, y0, x1, y1 in blocks:
        c = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]])
        w = ch.vehicle_T_pallet.transform_points(c)
        ax.plot(w[:, 0], w[:, 1], color="saddlebrown", lw=1)
    path = assessment.path.poses
    ax.plot(path[:, 0], path[:, 1], color="tab:purple", lw=1.2, label="clothoid path + entry")
    for pose, cov, col, lab in (
        (ch.vehicle_T_laser, ch.cov_laser, "tab:green", "laser (C_V2L)"),
        (ch.vehicle_T_pallet, ch.cov_pallet, "tab:orange", "pallet (C_V2P)"),
        (ch.reference, ch.cov_reference, "tab:red", "reference (C*)"),
    ):
        e = ellipse_points(pose.as_array()[:2], cov[:2, :2], p, 100)
        ax.plot(e[:, 0], e[:, 1], color=col, lw=1.5, label=lab)
        _pose_arrow(ax, pose, col, lab.split(" ")[0])
    xy = np.vstack([path[:, :2], ch.vehicle_T_pallet.transform_points(blocks[:, :2])])
    lo, hi = xy.min(axis=0) - 1.2, xy.max(axis=0) + 1.2
    ax.set_xlim(min(lo[0], -1.5), hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (vehicle)")
    ax.set_ylabel("y [m]")
    ax.set_title("Measurement chain, 95 % ellipses (Fig. 6.13)")
    ax.legend(loc="upper left", fontsize=7)


def plot_chain_zoom(ax: Any, assessment: Any, p: float = 0.95) -> None:
    """The three ellipses around their poses, magnified (they are centimetres wide)."""
    ch = assessment.chain
    for cov, col, lab in (
        (ch.cov_laser, "tab:green", "laser"),
        (ch.cov_pallet, "tab:orange", "pallet"),
        (ch.cov_reference, "tab:red", "reference"),
    ):
        e = ellipse_points(np.zeros(2), cov[:2, :2], p, 100) * 100.0
        ax.plot(
            e[:, 0], e[:, 1], color=col, lw=1.5, label=f"{lab} ±{np.sqrt(cov[2, 2]) * 57.3:.2f}°"
        )
    ax.set_aspect("equal")
    ax.set_xlabel("Δx [cm]")
    ax.set_ylabel("Δy [cm]")
    ax.set_title("Ellipses centred (cm)")
    ax.legend(fontsize=7)


def _check_out(out: str | Path) -> Path:
    p = Path(out)
    if not p.parent.exists():
        raise InputError(f"{p}: directory {p.parent} does not exist")
    if p.suffix.lower() not in (".png", ".jpg", ".jpeg", ".svg", ".pdf"):
        raise InputError(f"{p}: plot file must end in .png, .jpg, .svg or .pdf")
    return p


def save_region_figure(out: str | Path, region: AdmissibleRegion, safety: SafetyResult) -> Path:
    p = _check_out(out)
    fig, ax = plt.subplots(figsize=(7, 5.5))
    plot_region(ax, region, safety)
    fig.tight_layout()
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return p


def save_decision_figure(
    out: str | Path,
    assessment: Any,
    scan_points_vehicle: np.ndarray,
    image_bgr: np.ndarray | None = None,
    fused: list | None = None,
    title: str = "",
) -> Path:
    p = _check_out(out)
    n = 4 if image_bgr is not None else 3
    fig, axes = plt.subplots(1, n, figsize=(6 * n, 5.5))
    plot_chain(axes[0], assessment, scan_points_vehicle)
    plot_chain_zoom(axes[1], assessment)
    plot_region(axes[2], assessment.region, assessment.safety)
    if image_bgr is not None:
        img = image_bgr
        try:
            from services.fusion.plot import draw_fused

            img = draw_fused(image_bgr, fused or [])
        except ImportError:  # fusion pictures not available: plain image
            pass
        axes[3].imshow(img[..., ::-1])
        axes[3].set_title("Laser projection (red) vs camera (blue), Fig. 5.12")
        axes[3].axis("off")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p
