"""`forksight sim scan|image|scene` and the interim `forksight demo` (simulator only)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from forksight.errors import InputError

ScenarioOpt = Annotated[
    str,
    typer.Option(
        "--scenario", help="Scenario name in deploy/scenarios/, a YAML file, or 'random'."
    ),
]
SeedOpt = Annotated[int | None, typer.Option("--seed", help="Seed (default: the scenario's own).")]


def _load(scenario: str, seed: int | None, laser: str | None = None):
    from forksight.sim.laser import laser_model
    from forksight.sim.scenarios import load_scenario

    scn = load_scenario(scenario, seed)
    if laser is not None:
        laser_model(laser)  # InputError naming the known models
        scn.laser = laser
    return scn


def sim_scan(
    scenario: ScenarioOpt = "single_pallet",
    seed: SeedOpt = None,
    laser: Annotated[
        str | None, typer.Option("--laser", help="Laser model, e.g. sick_s3000.")
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", help="Write here (.json, or .jsonl with --scans).")
    ] = None,
    scans: Annotated[int, typer.Option("--scans", min=1, max=10000, help="Consecutive scans.")] = 1,
) -> None:
    """Simulate laser scans (Foxglove LaserScan JSON; JSONL for several)."""
    from forksight.formats import write_scan, write_scans_jsonl
    from forksight.sim.capture import scan_scenario

    scn = _load(scenario, seed, laser)
    result, _ = scan_scenario(scn, scans)
    if out is None:
        for s in result:
            sys.stdout.write(json.dumps(s.to_dict()) + "\n")
        return
    _check_parent(out)
    if scans > 1 or out.suffix == ".jsonl":
        write_scans_jsonl(result, out)
    else:
        write_scan(result[0], out)
    print(str(out))


def sim_image(
    scenario: ScenarioOpt = "single_pallet",
    seed: SeedOpt = None,
    out: Annotated[Path, typer.Option("--out", help="PNG/JPEG file to write.")] = Path("image.png"),
) -> None:
    """Render the camera image of a scenario (PNG); prints the ground-truth boxes as JSON."""
    from forksight.formats import write_image
    from forksight.sim.capture import render_scenario

    if out.suffix.lower() not in (".png", ".jpg", ".jpeg"):
        raise InputError(f"{out}: image output must end in .png, .jpg or .jpeg")
    _check_parent(out)
    scn = _load(scenario, seed)
    res = render_scenario(scn)
    write_image(res.image, out)
    pallets = [
        {
            "id": t.id,
            "bbox": _floats(t.bbox),
            "face_center_px": _floats(t.face_center_px),
            "visible": bool(t.visible),
            "distance": float(t.distance),
        }
        for t in res.pallets
    ]
    print(
        json.dumps(
            {
                "image": str(out),
                "width": int(res.image.shape[1]),
                "height": int(res.image.shape[0]),
                "pallets": pallets,
            }
        )
    )


def sim_scene(
    out: Annotated[
        Path, typer.Option("--out", help="Directory for scan, image, camera.yaml, truth.")
    ],
    scenario: ScenarioOpt = "single_pallet",
    seed: SeedOpt = None,
    laser: Annotated[
        str | None, typer.Option("--laser", help="Laser model, e.g. sick_s3000.")
    ] = None,
    scans: Annotated[int, typer.Option("--scans", min=1, max=10000, help="Consecutive scans.")] = 1,
) -> None:
    """Write scan.json, image.png, camera.yaml and ground_truth.json of one scene."""
    from forksight.sim.capture import write_scene

    scn = _load(scenario, seed, laser)
    res = write_scene(scn, out, scans)
    if res["image_error"]:
        print(f"forksight: warning: no image written: {res['image_error']}", file=sys.stderr)
    print(json.dumps({"files": res["files"], "pallets": res["truth"]["pallets"]}))


def sim_demo(
    out: str | Path = "var/demo", scenario: str = "single_pallet", seed: int | None = None
) -> dict[str, Any]:
    """Simulate one scene into ``out`` and return the file paths and a one-line summary."""
    from forksight.sim.capture import write_scene

    scn = _load(scenario, seed)
    res = write_scene(scn, out)
    t = res["truth"]
    in_view = [
        p
        for p in t["pallets"]
        if p["laser_block_beams"] > 0 or (p["camera"] is not None and p["camera"]["visible"])
    ]
    cam = "no image" if res["image_error"] else "1 image"
    summary = (
        f"{scn.name} seed {scn.seed}: {t['scan']['beams']} beams, {t['scan']['returns']} returns, "
        f"{len(in_view)} of {len(t['pallets'])} pallets in view, {cam}"
    )
    return {"files": res["files"], "summary": summary, "image_error": res["image_error"]}


def demo(
    out: Annotated[Path, typer.Option("--out", help="Output directory.")] = Path("var/demo"),
    scenario: ScenarioOpt = "single_pallet",
    seed: SeedOpt = None,
) -> None:
    """Simulate a warehouse scene: write a scan, an image and the ground truth, print them."""
    res = sim_demo(out, scenario, seed)
    for kind, path in res["files"].items():
        print(f"{kind:13s} {path}")
    print(res["summary"])
    if res["image_error"]:
        print(f"forksight: warning: {res['image_error']}", file=sys.stderr)


def _floats(v: Any) -> list[float] | None:
    return None if v is None else [float(x) for x in v]


def _check_parent(out: Path) -> None:
    if not out.parent.exists():
        raise InputError(f"{out}: directory {out.parent} does not exist")


def register(groups: dict[str, typer.Typer], root: typer.Typer) -> None:
    groups["sim"].command("scan")(sim_scan)
    groups["sim"].command("image")(sim_image)
    groups["sim"].command("scene")(sim_scene)
    # `forksight demo` (root) belongs to the fleet system (forksight.bus.cli); the simulator-only
    # demo lives on as `forksight sim demo` and as sim_demo() for reuse.
    groups["sim"].command("demo")(demo)
