"""The pallet model the matcher aligns: every block outline as four edges, with the
manufacturing tolerance of each block as parameters (eq. 3.9: uncertain end points)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from forksight.profiles import PalletProfile

# corners of a block, counter-clockwise, as (sign along x, sign along y)
_CORNERS = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=float)


@dataclass(frozen=True)
class PalletModel:
    """``blocks`` (B, 4) = [cx, cy, depth, width] nominal; edge e goes from corner
    ``sign_a[e]`` to ``sign_b[e]`` of block ``block[e]`` with outward ``normal[e]``."""

    blocks: np.ndarray
    block: np.ndarray  # (E,)
    sign_a: np.ndarray  # (E, 2)
    sign_b: np.ndarray  # (E, 2)
    normal: np.ndarray  # (E, 2) pallet frame
    face: np.ndarray  # (E,) bool: fork-face edge of a front-row block
    q_var: np.ndarray  # (4B,) variance of [cx, cy, depth, width] per block
    footprint: tuple[float, float, float, float]  # x0, y0, x1, y1 of the pallet
    n_columns: int = 3

    @property
    def ends(self) -> tuple[np.ndarray, np.ndarray]:
        """Nominal edge end points (cached: the matcher reads them at every evaluation)."""
        cached = self.__dict__.get("_ends")
        if cached is None:
            cached = self.endpoints()
            object.__setattr__(self, "_ends", cached)
        return cached

    def shrunk_ends(self, dx: float, dy: float) -> tuple[np.ndarray, np.ndarray]:
        """End points with every block shrunk by dx (along x) and dy (along y) per side: a
        beam that hits this smaller model hits the real pallet whatever its wear."""
        key = f"_shrunk_{dx:.4f}_{dy:.4f}"
        cached = self.__dict__.get(key)
        if cached is None:
            q = self.blocks.copy()
            q[:, 2] = np.maximum(q[:, 2] - 2 * dx, 0.01)
            q[:, 3] = np.maximum(q[:, 3] - 2 * dy, 0.01)
            cached = self.endpoints(q)
            object.__setattr__(self, key, cached)
        return cached

    @property
    def front_edges(self) -> np.ndarray:
        """(n_columns, 4) edge indices of each front-row block, in edge order (cached:
        the silhouette search reads them at every ICP iteration)."""
        cached = self.__dict__.get("_front_edges")
        if cached is None:
            cached = np.stack([np.nonzero(self.block == b)[0] for b in range(self.n_columns)])
            object.__setattr__(self, "_front_edges", cached)
        return cached

    @property
    def n_blocks(self) -> int:
        return int(self.blocks.shape[0])

    def endpoints(self, q: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(E, 2) edge start and end points in the pallet frame for block parameters q."""
        b = self.blocks if q is None else q.reshape(-1, 4)
        bb = b[self.block]
        half = 0.5 * bb[:, 2:4]
        return bb[:, :2] + self.sign_a * half, bb[:, :2] + self.sign_b * half


@lru_cache(maxsize=16)
def _build(profile: PalletProfile, tolerance_scale: float) -> PalletModel:
    rects = profile.block_footprints()  # [x0, y0, x1, y1]
    blocks = np.stack([(rects[:, 0] + rects[:, 2]) / 2, (rects[:, 1] + rects[:, 3]) / 2,
                       rects[:, 2] - rects[:, 0], rects[:, 3] - rects[:, 1]], axis=1)
    nb = len(blocks)
    block = np.repeat(np.arange(nb), 4)
    sa = np.tile(_CORNERS, (nb, 1))
    sb = np.tile(np.roll(_CORNERS, -1, axis=0), (nb, 1))
    d = sb - sa
    normal = np.stack([d[:, 1], -d[:, 0]], axis=1) / 2.0  # outward for a CCW outline
    n_front = len(profile.column_centers_y)
    face = (block < n_front) & (normal[:, 0] < -0.5)
    tol = profile.tolerance
    # simulator and real wear: uniform ±tol → σ² = tol²/3 (position, position, depth, width)
    per = (tolerance_scale**2 / 3.0) * np.array(
        [tol.position**2, tol.position**2, tol.block_depth**2, tol.block_width**2])
    q_var = np.tile(per, nb)
    fp = (0.0, -profile.width / 2, profile.depth, profile.width / 2)
    return PalletModel(blocks, block, sa, sb, normal, face, q_var, fp, n_front)


def pallet_model(profile: PalletProfile, tolerance_scale: float = 1.0) -> PalletModel:
    return _build(profile, float(tolerance_scale))
