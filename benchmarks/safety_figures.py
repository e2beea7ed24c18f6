"""Figures for docs/qualification/safety.md: admissible region + inscribed ellipse for a
good and a 1°-error calibration at 5 m (thesis Fig. 6.14–6.15), and one full decision on a
simulated scene (Fig. 6.13 + Fig. 5.12).

    .venv/bin/python benchmarks/safety_figures.py [--scene DIR]
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from calibration.file import default_calibration
from forksight.formats import iter_scans_jsonl, read_image
from forksight.messages import FusedIdentification, PickRequest
from forksight.profiles import fork_profile, pallet_profile
from services.safety.chain import measurement_chain
from services.safety.plots import save_decision_figure, save_region_figure
from services.safety.policy import SafetyConfig, admissible_region, decide
from services.safety.probability import safety_probability

OUT = Path(__file__).resolve().parents[1] / "docs" / "qualification"


def region_figures() -> dict:
    cfg = SafetyConfig()
    pal, fk = pallet_profile("epal"), fork_profile("default")
    standoff = fk.tine_length + cfg.standoff_margin
    region = admissible_region(pal, fk, standoff, cfg.clearance, cfg.body_width / 2)
    c_id = np.diag([0.004**2, 0.004**2, np.deg2rad(0.25) ** 2])
    out = {}
    for name, sig_deg in (("good_0.05deg", 0.05), ("one_degree", 1.0)):
        c_v2l = np.diag([0.001**2, 0.001**2, np.deg2rad(sig_deg) ** 2])
        ch = measurement_chain([0.05, 0, 0], c_v2l, [5.0, 0.0, 0.0], c_id, standoff)
        s = safety_probability(region, ch.cov_reference_local, cfg.x_sigma, with_3d=True)
        save_region_figure(OUT / f"safety_region_{name}.png", region, s)
        out[name] = {"k": s.k, "p_safe": s.p_safe, "k3": s.k3, "p3": s.p3}
    out["area_error_eq_6_2"] = region.area_error()
    out["volume"] = region.volume()
    return out


def decision_figure(scene: Path) -> dict:
    """Laser identification on the simulated scans; confirmation is the fusion's job — when
    no camera model is trained yet, the identification is marked confirmed by hand and the
    figure says so."""
    from services.laser.identifier import identify

    cal = default_calibration()
    scans = list(iter_scans_jsonl(scene / "scans.jsonl"))
    img = read_image(scene / "image.png")
    ids = identify(scans, cal.pallet_profile)
    fused, how = [], "laser + camera fusion"
    try:
        from services.camera.identifier import CameraIdentifier
        from services.fusion.fuse import fuse

        cam = CameraIdentifier.load().identify(img, image_id="image.png")
        fused = fuse(ids, cam, cal, laser_t_ns=scans[-1].t_ns, camera_t_ns=scans[-1].t_ns)
    except Exception as exc:  # noqa: BLE001 — camera model not trained yet
        how = f"laser only, confirmation assumed ({type(exc).__name__}: {exc})"
        fused = [
            FusedIdentification(
                laser=i,
                distance=float(np.hypot(i.x, i.y)),
                visible=True,
                confirmed=True,
                reason="assumed",
            )
            for i in ids
        ]
    pts = scans[-1].points()
    dec, a = decide(PickRequest(), fused, cal, pts, return_assessment=True)
    if a is not None:
        save_decision_figure(
            OUT / "safety_decision.png",
            a,
            cal.vehicle_T_laser_pose.transform_points(pts),
            img,
            fused,
            title=f"{dec.decision.value}  P(safe) = {dec.p_safe:.4f}  ({how})",
        )
    bad = replace(
        cal,
        vehicle_T_laser=cal.vehicle_T_laser + [0, 0, np.deg2rad(1.0)],
        vehicle_T_laser_cov=np.diag([0.003**2, 0.003**2, np.deg2rad(1.0) ** 2]),
    )
    dec_bad = decide(PickRequest(), fused, bad, pts)
    return {
        "how": how,
        "decision": dec.decision.value,
        "p_safe": dec.p_safe,
        "reasons": dec.reasons,
        "one_degree_decision": dec_bad.decision.value,
        "one_degree_p_safe": dec_bad.p_safe,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", type=Path, default=None)
    a = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    res = {"region": region_figures()}
    if a.scene is not None:
        res["decision"] = decision_figure(a.scene)
    (OUT / "safety_figures.json").write_text(json.dumps(res, indent=1, default=float))
    print(json.dumps(res, indent=1, default=float))


if __name__ == "__main__":
    main()
