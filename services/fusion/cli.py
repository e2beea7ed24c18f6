"""`forksight qualify fusion`: the fusion qualification campaign (issue 6)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer

from forksight.errors import InputError

DEFAULT_POOLS = Path("docs/qualification/fusion_pools.json")


def qualify_fusion(
    seed: int = typer.Option(0, help="Campaign seed."),
    json_out: Path | None = typer.Option(None, "--json", help="Also write the JSON here."),
    scenes: int = typer.Option(10_000, help="Statistical-tier scenes (identifier outputs "
                               "drawn from measured statistics)."),
    rendered: int = typer.Option(0, help="Rendered-tier scenes through the real identifiers "
                                 "(~2–5 s each); they refresh the pools."),
    pools: Path = typer.Option(DEFAULT_POOLS, help="Measured identifier statistics: written "
                               "by --rendered, read otherwise (assumed statistics if absent)."),
    no_safety: bool = typer.Option(False, help="Skip the services/safety figures."),
    plots: Path | None = typer.Option(None, help="Write charts (and rendered examples) here."),
    report: Path | None = typer.Option(None, help="Also write the Markdown table here."),
    camera_model: str | None = typer.Option(None, help="Camera model file for the rendered "
                                            "tier (default: the camera module's)."),
    cache: Path | None = typer.Option(None, help="Cache the rendered tier's captures here "
                                      "(seeded, so only time changes)."),
    prerender_only: bool = typer.Option(False, help="Only fill --cache for --rendered N."),
    safety_recompute: int = typer.Option(0, help="Re-run the services/safety campaign "
                                         "with the measured laser errors and N samples "
                                         "(heavy); 0 = read its result file."),
    depth_gate: float | None = typer.Option(None, help="max_depth_ambiguity_m (m) of the "
                                            "qualified configuration (default: FusionConfig; "
                                            "0 = off)."),
    fit_pools: Path | None = typer.Option(None, help="Pools of a seed DISJOINT from --seed: "
                                          "the size gate is refitted on them."),
    separation_trials: int = typer.Option(400, help="Trials per separation in the "
                                          "distractor-separation study (0 = skip)."),
    stationary_scans: int | None = typer.Option(None, help="Scans identified per request "
                                                "while the vehicle stands still (moving: 1); "
                                                "default: laser.scans of deploy/agv.yaml."),
    calibration: str = typer.Option("deploy/calibration/agv0.yaml", help="Calibration file "
                                    "whose covariance the simulated vehicles' calibrations "
                                    "have (the deployed one by default); 'stand-in' = the "
                                    "uncorrelated 0.2°/4 mm default_calibration()."),
) -> None:
    """Confirmation rate in the 1.5–4 m / ±15° envelope and confirmed false positives."""
    from dataclasses import replace

    from rich.console import Console

    from services.fusion.qualify import CampaignConfig, markdown_report, run_campaign

    if scenes < 0 or rendered < 0:
        raise InputError("--scenes/--rendered: must be ≥ 0")
    if scenes + rendered == 0:
        raise InputError("--scenes/--rendered: nothing to run (both are 0)")
    err = Console(stderr=True)
    if separation_trials < 0:
        raise InputError("--separation-trials: must be ≥ 0")
    if stationary_scans is not None and stationary_scans < 1:
        raise InputError("--stationary-scans: must be ≥ 1")
    cc = CampaignConfig(seed=seed, scenes=scenes, rendered=rendered,
                        separation_trials=separation_trials)
    if stationary_scans is not None:
        cc = replace(cc, stationary_scans=stationary_scans)
    from services.fusion.fuse import FusionConfig

    fc = FusionConfig()
    if depth_gate is not None:
        if depth_gate < 0:
            raise InputError("--depth-gate: must be ≥ 0 (0 = off)")
        fc = replace(fc, max_depth_ambiguity_m=depth_gate or None)
    if fit_pools is not None and not fit_pools.is_file():
        raise InputError(f"--fit-pools: {fit_pools}: no such file")
    if fit_pools is not None and pools.resolve() == fit_pools.resolve():
        raise InputError("--fit-pools: must differ from --pools (fit on a disjoint seed)")
    cal_path: Path | None = None if calibration == "stand-in" else Path(calibration)
    if cal_path is not None and not cal_path.is_file():
        raise InputError(f"--calibration: {cal_path}: no such file")
    if prerender_only:
        from services.fusion.qualify import prerender

        if cache is None or rendered == 0:
            raise InputError("--prerender-only: needs --cache DIR and --rendered N")
        prerender(cc, cache, lambda k: err.log(f"prerendered {k}/{rendered}"))
        return
    examples: list = []
    res = run_campaign(cc, pools_path=pools, with_safety=not no_safety,
                       progress=lambda s: err.log(s), examples=examples,
                       camera_model=camera_model, cache=cache, fc=fc,
                       safety_recompute=safety_recompute, fit_pools_path=fit_pools,
                       calibration=cal_path)
    if plots is not None:
        import cv2

        from services.fusion.plot import campaign_charts, draw_fused

        campaign_charts(res, plots)
        for i, image, fused in examples:
            cv2.imwrite(str(plots / f"fusion_example_{i}.png"), draw_fused(image, fused))
    res.pop("_mhd", None)
    if report is not None:
        report.parent.mkdir(parents=True, exist_ok=True)
        report.write_text(markdown_report(res))
    text = json.dumps(res, indent=2)
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(text + "\n")
    sys.stdout.write(text + "\n")


def register(groups: dict[str, typer.Typer], root: typer.Typer) -> None:
    groups["qualify"].command("fusion")(qualify_fusion)
