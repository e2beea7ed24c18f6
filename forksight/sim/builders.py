"""Scene builders: the warehouse shell and hard-negative distractors.

A distractor is useful only if it looks like a pallet to ONE sensor: to the laser a row of
10–15 cm segments about 35 cm apart (thesis §3.3.1 looks for a 14.5 cm centre block and
its two neighbours), to the camera a striped wooden face. Each builder adds cuboids with a
distinctive ``kind`` (the camera renderer maps kinds to materials) and returns a
``SceneObject`` saying what it is and which sensor it is meant to fool, so evaluations can
count false positives per distractor type.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from forksight.geometry import Pose2
from forksight.profiles import pallet_profile
from forksight.sim.scene import PalletInstance, Scene

# kinds the renderer should draw as wood (same material family as pallet parts)
WOOD_KINDS = {"planks", "crate", "loose_block"}


@dataclass
class SceneObject:
    """One non-pallet thing in the scene (a distractor or a piece of the building)."""

    name: str
    type: str
    pose: Pose2
    looks_like: str  # "laser", "camera", "both" or "none": which sensor it may fool
    params: dict[str, Any] = field(default_factory=dict)
    radius: float = 0.5  # footprint radius around pose, for placement and occlusion checks

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "type": self.type,
            "pose": {"x": self.pose.x, "y": self.pose.y, "theta": self.pose.theta},
            "looks_like": self.looks_like,
            "params": {k: _plain(v) for k, v in self.params.items()},
        }


def _plain(v: Any) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def _add_local(
    scene: Scene,
    pose: Pose2,
    center: tuple[float, float, float],
    size: tuple[float, float, float],
    kind: str,
    owner: str,
    yaw: float = 0.0,
) -> None:
    """Add a box given in the object's local frame (x forward, y left, z up)."""
    xy = pose.transform_points([center[0], center[1]])[0]
    scene.add_box((xy[0], xy[1], center[2]), size, pose.theta + yaw, kind, owner)


# --------------------------------------------------------------------------- warehouse


def add_warehouse(
    scene: Scene,
    rng: np.random.Generator,
    x_min: float = -4.0,
    x_max: float = 22.0,
    half_width: float = 4.5,
    rack_depth: float = 1.1,
    bay: float = 2.7,
    levels: tuple[float, ...] = (1.4, 2.8, 4.2),
    racks: bool = True,
    walls: bool = True,
    columns: bool = True,
    fill: float = 0.7,
) -> list[SceneObject]:
    """An aisle along +x: pallet racks on both sides (uprights, beams, stored loads), walls
    behind them and a back wall, building columns along the walls. Sets the floor bounds.

    The lowest beam sits well above the scan plane, so the laser sees only the uprights
    (8–10 cm posts every bay — a classic false-positive source) and the walls.
    """
    outer = half_width + rack_depth
    wall_y = outer + 0.9
    scene.bounds = (x_min, -wall_y - 0.2, x_max, wall_y + 0.2)
    objs: list[SceneObject] = []
    height = max(levels) + 0.3 if levels else 2.0
    if racks:
        n_bays = max(1, int((x_max - x_min - 2.0) // bay))
        xs = x_min + 1.0 + bay * np.arange(n_bays + 1)
        for side in (-1.0, 1.0):
            name = f"rack_{'left' if side > 0 else 'right'}"
            for x in xs:
                for y in (side * half_width, side * outer):
                    scene.add_box(
                        (x, y, height / 2), (0.10, 0.08, height), 0.0, "rack_upright", name
                    )
            for x0, x1 in zip(xs[:-1], xs[1:], strict=True):
                xc, span = 0.5 * (x0 + x1), x1 - x0 - 0.10
                for z in levels:
                    for y in (side * half_width, side * outer):
                        scene.add_box((xc, y, z), (span, 0.05, 0.12), 0.0, "rack_beam", name)
                    # stored unit loads sitting on the beams (two per bay)
                    for k in (-0.25, 0.25):
                        if rng.random() < fill:
                            h = float(rng.uniform(0.6, 1.0))
                            scene.add_box(
                                (
                                    xc + k * span,
                                    side * (half_width + outer) / 2,
                                    z + 0.06 + 0.144 + h / 2,
                                ),
                                (0.8, rack_depth - 0.1, h),
                                0.0,
                                "load",
                                name,
                            )
            objs.append(
                SceneObject(
                    name,
                    "rack",
                    Pose2(0.5 * (x_min + x_max), side * half_width, 0.0),
                    "laser",
                    {"bays": n_bays, "bay": bay},
                    radius=0.0,
                )
            )
    if walls:
        length = x_max - x_min
        for side in (-1.0, 1.0):
            scene.add_box(
                (0.5 * (x_min + x_max), side * wall_y, 3.0),
                (length, 0.2, 6.0),
                0.0,
                "wall",
                "walls",
            )
        scene.add_box((x_max, 0.0, 3.0), (0.2, 2 * wall_y, 6.0), 0.0, "wall", "walls")
        objs.append(SceneObject("walls", "wall", Pose2(x_max, 0.0, 0.0), "none", radius=0.0))
    if columns:
        for x in np.arange(x_min + 2.0, x_max - 1.0, 8.0):
            for side in (-1.0, 1.0):
                scene.add_box(
                    (float(x), side * (wall_y - 0.35), 3.0),
                    (0.4, 0.4, 6.0),
                    0.0,
                    "column",
                    "columns",
                )
        objs.append(SceneObject("columns", "column", Pose2(x_min, 0.0, 0.0), "none", radius=0.0))
    return objs


# --------------------------------------------------------------------------- distractors


def add_shelf(
    scene: Scene,
    rng: np.random.Generator,
    pose: Pose2,
    name: str = "shelf",
    legs: int = 3,
    leg_width: float = 0.06,
    spacing: float = 0.38,
    depth: float = 0.4,
    height: float = 1.2,
) -> SceneObject:
    """A light shelf whose front legs are a row of thin posts at pallet-like spacing."""
    ys = (np.arange(legs) - (legs - 1) / 2) * spacing
    for y in ys:
        for x in (0.0, depth):
            _add_local(
                scene, pose, (x, float(y), height / 2), (leg_width, leg_width, height), "leg", name
            )
    width = spacing * (legs - 1) + leg_width
    for z in (0.35, 0.75, height - 0.01):
        _add_local(
            scene, pose, (depth / 2, 0.0, z), (depth + leg_width, width, 0.02), "furniture", name
        )
    return SceneObject(
        name,
        "shelf",
        pose,
        "laser",
        _params(legs=legs, leg_width=leg_width, spacing=spacing),
        radius=max(width, depth) / 2 + 0.1,
    )


def add_table(
    scene: Scene,
    rng: np.random.Generator,
    pose: Pose2,
    name: str = "table",
    width: float = 1.2,
    depth: float = 0.7,
    height: float = 0.75,
    leg_width: float = 0.05,
) -> SceneObject:
    """Furniture: four legs and a top."""
    for x in (leg_width / 2, depth - leg_width / 2):
        for y in (-width / 2 + leg_width / 2, width / 2 - leg_width / 2):
            _add_local(scene, pose, (x, y, height / 2), (leg_width, leg_width, height), "leg", name)
    _add_local(
        scene, pose, (depth / 2, 0.0, height - 0.015), (depth, width, 0.03), "furniture", name
    )
    return SceneObject(
        name,
        "table",
        pose,
        "laser",
        _params(width=width, depth=depth),
        radius=max(width, depth) / 2 + 0.1,
    )


def add_fence(
    scene: Scene,
    rng: np.random.Generator,
    pose: Pose2,
    name: str = "fence",
    posts: int = 4,
    post_width: float = 0.10,
    spacing: float = 0.9,
    height: float = 1.1,
) -> SceneObject:
    """Fence posts in a row with two rails above the scan plane (only the posts are seen)."""
    ys = (np.arange(posts) - (posts - 1) / 2) * spacing
    for y in ys:
        _add_local(
            scene, pose, (0.0, float(y), height / 2), (post_width, post_width, height), "post", name
        )
    length = spacing * (posts - 1) + post_width
    for z in (0.5, height - 0.05):
        _add_local(scene, pose, (0.0, 0.0, z), (0.04, length, 0.05), "post", name)
    return SceneObject(
        name,
        "fence",
        pose,
        "laser",
        _params(posts=posts, post_width=post_width, spacing=spacing),
        radius=length / 2 + 0.1,
    )


def add_loose_blocks(
    scene: Scene,
    rng: np.random.Generator,
    pose: Pose2,
    name: str = "loose_blocks",
    count: int = 3,
    spacing: float = 0.35,
    aligned: bool = True,
) -> SceneObject:
    """Loose pallet blocks on the floor. Aligned at 35 cm they are the hardest laser negative:
    the face is a pallet's, but there is no deck or bottom board behind it."""
    prof = pallet_profile("epal")
    z0, z1 = 0.0, prof.block_height
    widths = [0.100, 0.145, 0.100] if count == 3 else [0.145] * count
    ys = (np.arange(count) - (count - 1) / 2) * spacing
    for y, w in zip(ys, widths, strict=True):
        jitter = (
            (0.0, 0.0, 0.0)
            if aligned
            else (rng.normal(0, 0.05), rng.normal(0, 0.05), rng.normal(0, 0.3))
        )
        _add_local(
            scene,
            pose,
            (0.0725 + jitter[0], float(y) + jitter[1], (z0 + z1) / 2),
            (0.145, w, z1 - z0),
            "loose_block",
            name,
            yaw=jitter[2],
        )
    return SceneObject(
        name,
        "loose_blocks",
        pose,
        "laser",
        _params(count=count, spacing=spacing, aligned=aligned),
        radius=spacing * count / 2 + 0.15,
    )


def add_box_row(
    scene: Scene,
    rng: np.random.Generator,
    pose: Pose2,
    name: str = "box_row",
    count: int = 3,
    spacing: float = 0.35,
    width_min: float = 0.10,
    width_max: float = 0.15,
    height: float = 0.3,
) -> SceneObject:
    """Small boxes in a row, 10–15 cm wide at ~35 cm: a laser face with a pallet's rhythm."""
    ys = (np.arange(count) - (count - 1) / 2) * spacing + rng.normal(0.0, 0.01, count)
    for y in ys:
        w = float(rng.uniform(width_min, width_max))
        d = float(rng.uniform(0.12, 0.3))
        h = float(height * rng.uniform(0.8, 1.2))
        _add_local(scene, pose, (d / 2, float(y), h / 2), (d, w, h), "box", name)
    return SceneObject(
        name,
        "box_row",
        pose,
        "laser",
        _params(count=count, spacing=spacing),
        radius=spacing * count / 2 + 0.2,
    )


def add_person(
    scene: Scene,
    rng: np.random.Generator,
    pose: Pose2,
    name: str = "person",
    stance: float = 0.25,
    leg_width: float = 0.13,
) -> SceneObject:
    """A standing person: two legs (the laser's two short arcs), torso and head above."""
    for y in (-stance / 2, stance / 2):
        _add_local(scene, pose, (0.0, y, 0.43), (leg_width, leg_width, 0.86), "person_leg", name)
    _add_local(scene, pose, (0.0, 0.0, 1.16), (0.24, 0.42, 0.60), "person", name)
    _add_local(scene, pose, (0.0, 0.0, 1.58), (0.20, 0.18, 0.24), "person", name)
    return SceneObject(name, "person", pose, "laser", _params(stance=stance), radius=0.35)


def add_planks(
    scene: Scene,
    rng: np.random.Generator,
    pose: Pose2,
    name: str = "planks",
    length: float = 1.0,
    layers: int = 4,
    board_width: float = 0.12,
    boards: int = 5,
    sleeper: bool = True,
) -> SceneObject:
    """A stack of sawn planks with spacer battens: striped wood to the camera. On a solid
    sleeper the laser sees one flat face, so only the camera can be fooled."""
    z = 0.0
    if sleeper:
        _add_local(
            scene,
            pose,
            (length / 2, 0.0, 0.05),
            (length, boards * board_width * 1.3, 0.10),
            "planks",
            name,
        )
        z = 0.10
    gap = board_width * 0.3
    ys = (np.arange(boards) - (boards - 1) / 2) * (board_width + gap)
    for _ in range(layers):
        for y in ys:
            _add_local(
                scene,
                pose,
                (length / 2, float(y), z + 0.0125),
                (length, board_width, 0.025),
                "planks",
                name,
            )
        z += 0.025
        for x in (0.05, length / 2, length - 0.05):
            _add_local(
                scene,
                pose,
                (x, 0.0, z + 0.02),
                (0.06, boards * (board_width + gap), 0.04),
                "planks",
                name,
            )
        z += 0.04
    return SceneObject(
        name,
        "planks",
        pose,
        "camera",
        _params(layers=layers, boards=boards, sleeper=sleeper),
        radius=max(length, boards * board_width * 1.3) / 2 + 0.1,
    )


def add_crate(
    scene: Scene,
    rng: np.random.Generator,
    pose: Pose2,
    name: str = "crate",
    width: float = 0.8,
    depth: float = 1.0,
    height: float = 0.6,
    slats: int = 4,
) -> SceneObject:
    """A slatted wooden crate on a solid skid (laser: a flat face; camera: wood slats)."""
    skid = 0.12
    _add_local(scene, pose, (depth / 2, 0.0, skid / 2), (depth, width, skid), "crate", name)
    post = 0.07
    for x in (post / 2, depth - post / 2):
        for y in (-width / 2 + post / 2, width / 2 - post / 2):
            _add_local(scene, pose, (x, y, skid + height / 2), (post, post, height), "crate", name)
    sh = height / (2 * slats - 1)
    for k in range(slats):
        zc = skid + sh * (2 * k + 0.5)
        for x in (0.01, depth - 0.01):  # front and back faces
            _add_local(scene, pose, (x, 0.0, zc), (0.02, width, sh), "crate", name)
        for y in (-width / 2 + 0.01, width / 2 - 0.01):  # sides
            _add_local(scene, pose, (depth / 2, y, zc), (depth, 0.02, sh), "crate", name)
    return SceneObject(
        name,
        "crate",
        pose,
        "camera",
        _params(width=width, depth=depth, height=height),
        radius=np.hypot(width, depth) / 2 + 0.05,
    )


def add_plate(scene: Scene, pallet: PalletInstance, margin: float = 0.1) -> None:
    """A floor plate (or scale) under a pallet raised by ``pallet.base_z``."""
    if pallet.base_z <= 0:
        return
    prof = pallet_profile(pallet.profile)
    _add_local(
        scene,
        pallet.pose,
        (prof.depth / 2, 0.0, pallet.base_z / 2),
        (prof.depth + 2 * margin, prof.width + 2 * margin, pallet.base_z),
        "plate",
        f"{pallet.id}_plate",
    )


def _params(**kw: Any) -> dict[str, Any]:
    return {k: _plain(v) for k, v in kw.items()}


Builder = Callable[..., SceneObject]

DISTRACTORS: dict[str, Builder] = {
    "shelf": add_shelf,
    "table": add_table,
    "fence": add_fence,
    "loose_blocks": add_loose_blocks,
    "box_row": add_box_row,
    "person": add_person,
    "planks": add_planks,
    "crate": add_crate,
}
