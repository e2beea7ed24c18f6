"""The simulated warehouse: a flat list of yaw-oriented cuboids plus what they mean.

Both the laser ray caster and the camera renderer read the same ``Scene`` so the two
sensors always agree on the world. Pallets are built from their profile (boards, blocks,
cross boards, deck), optionally "worn" (each part perturbed within the profile's
manufacturing tolerance) and optionally loaded.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from forksight.geometry import Pose2
from forksight.profiles import PalletProfile, pallet_profile

# Semantic kinds; the renderer maps them to materials, the evaluators to ground truth.
PALLET_KINDS = {"board", "block", "cross_board", "deck"}


@dataclass
class PalletInstance:
    """A pallet in the world: ``pose`` is world_T_pallet, origin at the fork-face centre,
    x into the pallet along the fork-entry axis."""

    id: str
    pose: Pose2
    profile: str = "epal"
    loaded: bool = False
    worn: float = 0.0  # 0 = nominal, 1 = parts perturbed by their full tolerance
    load_height: float = 0.9
    base_z: float = 0.0  # floor height under the pallet (a raised plate > 0, a recess < 0)


@dataclass
class Scene:
    """Cuboids in world coordinates (z up from the floor) with per-box yaw about z."""

    centers: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    sizes: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    yaws: np.ndarray = field(default_factory=lambda: np.zeros(0))
    kinds: list[str] = field(default_factory=list)
    owners: list[str] = field(default_factory=list)  # pallet id or object name
    pallets: list[PalletInstance] = field(default_factory=list)
    bounds: tuple[float, float, float, float] = (-5.0, -10.0, 25.0, 10.0)  # floor x0 y0 x1 y1
    seed: int = 0

    def __len__(self) -> int:
        return len(self.kinds)

    def add_box(
        self,
        center: tuple[float, float, float],
        size: tuple[float, float, float],
        yaw: float = 0.0,
        kind: str = "box",
        owner: str = "",
    ) -> None:
        self.centers = np.vstack([self.centers, np.asarray(center, dtype=float)[None]])
        self.sizes = np.vstack([self.sizes, np.asarray(size, dtype=float)[None]])
        self.yaws = np.append(self.yaws, float(yaw))
        self.kinds.append(kind)
        self.owners.append(owner)

    def add_pallet(self, pallet: PalletInstance, rng: np.random.Generator | None = None) -> None:
        prof = pallet_profile(pallet.profile)
        for c, s, kind in pallet_parts(prof, pallet, rng):
            self.add_box(c, s, pallet.pose.theta, kind, pallet.id)
        self.pallets.append(pallet)

    def mask(self, kinds: set[str]) -> np.ndarray:
        return np.array([k in kinds for k in self.kinds], dtype=bool)

    def pallet(self, pid: str) -> PalletInstance:
        for p in self.pallets:
            if p.id == pid:
                return p
        raise KeyError(pid)


def pallet_parts(
    prof: PalletProfile, pallet: PalletInstance, rng: np.random.Generator | None = None
) -> list[tuple[np.ndarray, np.ndarray, str]]:
    """World-frame (center, size, kind) of every part of a pallet instance."""
    parts = prof.boxes()
    out = []
    tol = prof.tolerance
    for part in parts:
        c = np.asarray(part.center, dtype=float)
        s = np.asarray(part.size, dtype=float)
        if pallet.worn > 0 and rng is not None and part.kind == "block":
            s = s + pallet.worn * rng.uniform(-1, 1, 3) * np.array(
                [tol.block_depth, tol.block_width, 0.0]
            )
            c = c + pallet.worn * rng.uniform(-1, 1, 3) * np.array(
                [tol.position, tol.position, 0.0]
            )
        xy = pallet.pose.transform_points(c[:2])[0]
        out.append((np.array([xy[0], xy[1], c[2] + pallet.base_z]), s, part.kind))
    if pallet.loaded:
        h = pallet.load_height
        c = np.array([prof.depth / 2, 0.0, pallet.base_z + prof.height + h / 2])
        xy = pallet.pose.transform_points(c[:2])[0]
        out.append(
            (
                np.array([xy[0], xy[1], c[2]]),
                np.array([prof.depth - 0.02, prof.width - 0.02, h]),
                "load",
            )
        )
    return out
