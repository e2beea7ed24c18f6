"""Server-side PNGs of the thesis's explanatory pictures for one logged decision.

They are redrawn from what the gateway stored with the decision (fused/laser batches, scan,
image) and the safety check is recomputed with the same algorithm (``policy.assess``), so a
picture shows the numbers the decision was taken on — and says so when they differ. Matplotlib
is used through the object API (``Figure`` + Agg canvas): pyplot's global state is not safe
in the gateway's worker threads.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from typing import Any

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from forksight.formats import LaserScan, scan_from_dict  # noqa: E402
from forksight.geometry import Pose2  # noqa: E402
from forksight.messages import FusedIdentification, LaserIdentification  # noqa: E402
from forksight.profiles import pallet_profile  # noqa: E402
from forksight.uncertainty import ellipse_points  # noqa: E402

PICTURES = {
    "camera": "Camera image: projected laser ellipse (red), camera ellipse (blue) — Fig. 5.12",
    "scan": "Laser scan with the fitted pallet model — Fig. 3.49",
    "chain": "Measurement chain with its 95 % ellipses — Fig. 6.13",
    "region": "Admissible region, inscribed ellipse and P — Fig. 6.15",
}


class PictureUnavailable(Exception):
    """The decision lacks what a picture needs; the message says what is missing."""


@dataclass
class DecisionData:
    """What the gateway kept for one decision (``GET /api/v1/decisions/{id}`` + image)."""

    decision: dict[str, Any]
    inputs: dict[str, Any]
    image_bgr: np.ndarray | None = None
    notes: list[str] = field(default_factory=list)

    def ref(self, kind: str) -> str | None:
        for r in self.decision.get("inputs", []):
            if r.get("kind") == kind:
                return r.get("id")
        return None

    def fused_items(self) -> list[FusedIdentification]:
        b = self.inputs.get("fused")
        return [FusedIdentification.model_validate(i) for i in (b or {}).get("items", [])]

    def chosen(self) -> FusedIdentification | None:
        """The fused identification the policy selected (its id is an input of the decision)."""
        fid = self.ref("fused_identification")
        for f in self.fused_items():
            if f.id == fid:
                return f
        return None

    def laser_items(self) -> list[LaserIdentification]:
        b = self.inputs.get("laser")
        if b and b.get("items"):
            return [LaserIdentification.model_validate(i) for i in b["items"]]
        return [f.laser for f in self.fused_items()]

    def scan(self) -> LaserScan | None:
        s = self.inputs.get("scan")
        return scan_from_dict(s, "stored scan") if s else None


def _png(fig: Figure, dpi: int = 100) -> bytes:
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def _figure(w: float = 6.4, h: float = 4.8) -> tuple[Figure, Any]:
    fig = Figure(figsize=(w, h), layout="constrained")
    return fig, fig.add_subplot(1, 1, 1)


def camera_picture(d: DecisionData) -> bytes:
    """Fig. 5.12: the image with laser projection + C* (red) and camera peak + C (blue)."""
    from services.fusion.plot import draw_fused

    fused = d.fused_items()
    if not fused:
        raise PictureUnavailable("no fused identification was stored with this decision")
    chosen = d.chosen()
    show = [chosen] if chosen is not None else fused
    if d.image_bgr is None:
        if not any(f.projected is not None for f in show):
            raise PictureUnavailable(
                "no camera image was kept for this decision and the laser pallet does not "
                "project into the image"
            )
        from forksight.sim.rig import default_intrinsics

        k = default_intrinsics()  # image plane of the rig: where the projection lands
        h, w = k.height, k.width
        canvas = np.full((h, w, 3), 235, np.uint8)
        img = draw_fused(canvas, show)
        title = "no camera image kept (camera off or down): projection only"
    else:
        img, (u0, v0) = _crop(draw_fused(d.image_bgr, show), show)
        h, w = d.image_bgr.shape[:2]
        title = (f"crop at ({u0}, {v0}) of the {w}×{h} image: laser projection + C* (red), "
                 "camera peak + C (blue)")
    fig, ax = _figure(8.0, 6.3)
    ax.imshow(img[..., ::-1])
    ax.set_title(title, fontsize=9)
    ax.axis("off")
    return _png(fig)


def _crop(img: np.ndarray, fused: list[FusedIdentification]) -> tuple[np.ndarray, tuple]:
    """Zoom on the ellipses (they are tens of pixels wide): 40 % of the image width at least,
    1.4× the camera box, centred on the projection / peak; aspect of the image kept."""
    h, w = img.shape[:2]
    pts, widths = [], []
    for f in fused:
        if f.projected is not None:
            pts.append(f.projected)
        if f.camera is not None:
            pts.append(f.camera.peak)
            widths.append(f.camera.bbox[2] - f.camera.bbox[0])
    pts = [p for p in pts if 0 <= p[0] < w and 0 <= p[1] < h]
    if not pts:
        return img, (0, 0)
    cu, cv = np.mean(np.asarray(pts, float), axis=0)
    cw = int(min(w, max(0.4 * w, 1.4 * max(widths, default=0))))
    ch = int(round(cw * h / w))
    u0 = int(np.clip(cu - cw / 2, 0, w - cw))
    v0 = int(np.clip(cv - ch / 2, 0, h - ch))
    return img[v0:v0 + ch, u0:u0 + cw], (u0, v0)


def _pallet_outline(pose: Pose2, profile: str) -> list[np.ndarray]:
    prof = pallet_profile(profile)
    out = []
    for x0, y0, x1, y1 in prof.block_footprints():
        c = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]])
        out.append(pose.transform_points(c))
    return out


def scan_picture(d: DecisionData) -> bytes:
    """Fig. 3.49: scan points (laser frame) with every identified pallet's block model."""
    scan = d.scan()
    if scan is None:
        raise PictureUnavailable("no laser scan was stored with this decision")
    pts = scan.points()
    laser = d.laser_items()
    chosen = d.chosen()
    fig, ax = _figure(7.0, 5.2)
    ax.plot(pts[:, 0], pts[:, 1], ".", ms=2, color="0.35", label=f"scan ({len(pts)} points)")
    ax.plot([0], [0], marker=(3, 0, -90), ms=10, color="k", ls="none", label="laser")
    for i, li in enumerate(laser):
        sel = chosen is not None and li.id == chosen.laser.id
        col = "tab:red" if sel else "tab:orange"
        pose = Pose2(li.x, li.y, li.theta)
        for k, poly in enumerate(_pallet_outline(pose, li.profile)):
            ax.plot(poly[:, 0], poly[:, 1], color=col, lw=1.5 if sel else 1.0,
                    label=("selected pallet model" if sel else "pallet model") if k == 0 and
                    (sel or i == 0) else None)
        e = ellipse_points(li.pose[:2], li.cov[:2, :2], 0.95, 72)
        ax.plot(e[:, 0], e[:, 1], color=col, lw=0.8, ls=":")
        ax.arrow(li.x, li.y, 0.5 * np.cos(li.theta), 0.5 * np.sin(li.theta), width=0.012,
                 color=col, length_includes_head=True)
    if laser:
        c = np.array([[li.x, li.y] for li in laser])
        lo, hi = c.min(0) - 1.5, c.max(0) + 1.5
        lo = np.minimum(lo, [-0.3, -1.0])
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
    else:
        ax.text(0.5, 0.95, "no pallet identified in this scan", transform=ax.transAxes,
                ha="center", va="top", color="tab:red")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m] (laser frame)")
    ax.set_ylabel("y [m]")
    ax.set_title(PICTURES["scan"], fontsize=9)
    ax.legend(loc="lower left", fontsize=7)
    ax.grid(alpha=0.3)
    return _png(fig)


def reassess(d: DecisionData, calibration: Any, safety_config: Any) -> Any:
    """Recompute the safety assessment of the selected pallet (policy.assess)."""
    from services.safety.policy import assess, config_version

    f = d.chosen()
    if f is None:
        why = "; ".join(d.decision.get("reasons", [])) or "no pallet selected"
        raise PictureUnavailable(f"the decision selected no identified pallet ({why})")
    scan = d.scan()
    pts = scan.points() if scan is not None else np.zeros((0, 2))
    a = assess(f, calibration, pts, safety_config)
    p = d.decision.get("p_safe")
    used = d.decision.get("config_version")
    mine = config_version(calibration, safety_config)
    if used and used != mine:
        d.notes.append(f"redrawn with configuration {mine}; the decision used {used}")
    if p is not None and abs(a.safety.p_safe - p) > 1e-6:
        d.notes.append(f"redrawn P = {a.safety.p_safe:.4f}, decision P = {p:.4f}")
    return a


def chain_picture(d: DecisionData, assessment: Any) -> bytes:
    """Fig. 6.13: vehicle frame, footprint, laser/pallet/reference poses and 95 % ellipses."""
    from services.safety.plots import plot_chain, plot_chain_zoom

    scan = d.scan()
    pts_v = None
    if scan is not None:
        pts_v = assessment.chain.vehicle_T_laser.transform_points(scan.points())
    fig = Figure(figsize=(9.6, 5.0), layout="constrained")
    ax0, ax1 = fig.subplots(1, 2, width_ratios=[2.4, 1])
    plot_chain(ax0, assessment, pts_v)
    p = assessment.chain.vehicle_T_pallet
    ax0.set_xlim(-1.0, p.x + 2.0)
    ax0.set_ylim(min(-1.5, p.y - 1.5), max(1.5, p.y + 1.5))
    plot_chain_zoom(ax1, assessment)
    if d.notes:
        fig.suptitle("; ".join(d.notes), fontsize=8, color="tab:red")
    return _png(fig)


def region_picture(d: DecisionData, assessment: Any) -> bytes:
    """Fig. 6.15: (y, θ) admissible region, polygon, inscribed ellipse and its P."""
    from services.safety.plots import plot_region

    fig, ax = _figure(7.0, 5.4)
    plot_region(ax, assessment.region, assessment.safety)
    s = assessment.safety
    ax.text(0.02, 0.02, f"P(safe) = {s.p_safe:.4f}   k = {s.k:.2f}", transform=ax.transAxes,
            fontsize=9, color="tab:red")
    if d.notes:
        fig.suptitle("; ".join(d.notes), fontsize=8, color="tab:red")
    return _png(fig)


def render(name: str, d: DecisionData, calibration: Any, safety_config: Any) -> bytes:
    if name == "camera":
        return camera_picture(d)
    if name == "scan":
        return scan_picture(d)
    if name in ("chain", "region"):
        a = reassess(d, calibration, safety_config)
        return chain_picture(d, a) if name == "chain" else region_picture(d, a)
    raise KeyError(name)
