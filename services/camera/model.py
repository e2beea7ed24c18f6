"""Linear root filter (Dalal–Triggs / Felzenszwalb root) scored densely on a HOG pyramid.

The score at every cell of every level is β·Φ(x) (thesis §3.2.3), computed as a filter
correlation: one BLAS product F·Wᵀ gives every (cell, filter-tap) partial dot product and
the fh·fw shifted slices of it are summed — no per-window Python loop.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.camera.hog import N_FEAT


@dataclass
class RootFilter:
    """Filter weights (fh, fw, 31) and bias; the object occupies the inner box
    ``object_cells`` = (top, left, bottom, right) in filter cells (the rest is context)."""

    weights: np.ndarray
    bias: float
    object_cells: tuple[float, float, float, float]
    cell: int = 8
    meta: dict = field(default_factory=dict)

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.weights.shape[0]), int(self.weights.shape[1])

    def save(self, path: str | Path) -> None:
        import json

        np.savez_compressed(
            path,
            weights=self.weights.astype(np.float32),
            bias=np.float64(self.bias),
            object_cells=np.asarray(self.object_cells, dtype=np.float64),
            cell=np.int64(self.cell),
            meta=np.array(json.dumps(self.meta)),
        )

    @classmethod
    def load(cls, path: str | Path) -> RootFilter:
        import json

        with np.load(path, allow_pickle=False) as z:
            w = z["weights"].astype(np.float32)
            if w.ndim != 3 or w.shape[2] != N_FEAT:
                raise ValueError(f"{path}: filter shape {w.shape} is not (fh, fw, {N_FEAT})")
            return cls(
                weights=w,
                bias=float(z["bias"]),
                object_cells=tuple(float(v) for v in z["object_cells"]),
                cell=int(z["cell"]),
                meta=json.loads(str(z["meta"])),
            )


def score_map(features: np.ndarray, weights: np.ndarray, bias: float = 0.0) -> np.ndarray:
    """Dense correlation score s[y, x] = Σ w[dy, dx, :]·F[y+dy, x+dx, :] + b,
    shape (h−fh+1, w−fw+1); empty when the level is smaller than the filter."""
    h, w, d = features.shape
    fh, fw, _ = weights.shape
    oh, ow = h - fh + 1, w - fw + 1
    if oh <= 0 or ow <= 0:
        return np.zeros((max(oh, 0), max(ow, 0)), np.float32)
    f2 = np.ascontiguousarray(features, dtype=np.float32).reshape(h * w, d)
    taps = np.ascontiguousarray(weights, dtype=np.float32).reshape(fh * fw, d)
    return _sum_shifted(taps @ f2.T, h, w, fh, fw) + np.float32(bias)


def _sum_shifted(g: np.ndarray, h: int, w: int, fh: int, fw: int) -> np.ndarray:
    """Σ_(dy,dx) plane_(dy,dx)[y+dy, x+dx] for g = (fh·fw, h·w) tap planes, in ONE numpy
    reduction: in the flat layout, tap t = dy·fw + dx at output pixel p = y·w + x sits at
    t·hw + p + dy·w + dx = p + dy·(fw·hw + w) + dx·(hw + 1), a fixed-stride 3-D view."""
    from numpy.lib.stride_tricks import as_strided

    oh, ow = h - fh + 1, w - fw + 1
    hw = h * w
    n = (oh - 1) * w + ow  # last valid output pixel + 1 (all reads stay inside g)
    it = g.itemsize
    g = np.ascontiguousarray(g)
    v = as_strided(g, shape=(fh, fw, n), strides=((fw * hw + w) * it, (hw + 1) * it, it),
                   writeable=False)
    out = np.empty(oh * w, np.float32)
    out[:n] = v.sum(axis=(0, 1))
    return out.reshape(oh, w)[:, :ow]


def score_map_max(features: np.ndarray, weights: list[np.ndarray], bias: float = 0.0
                  ) -> np.ndarray:
    """Mixture score max_k (W_k ⋆ F) + b of equally sized filters (Felzenszwalb's mixture
    with a shared bias: a filter and its mirrored twin): one BLAS product for all taps."""
    if len(weights) == 1:
        return score_map(features, weights[0], bias)
    h, w, d = features.shape
    fh, fw, _ = weights[0].shape
    oh, ow = h - fh + 1, w - fw + 1
    if oh <= 0 or ow <= 0:
        return np.zeros((max(oh, 0), max(ow, 0)), np.float32)
    k = fh * fw
    f2 = np.ascontiguousarray(features, dtype=np.float32).reshape(h * w, d)
    taps = np.concatenate([np.asarray(wk, np.float32).reshape(k, d) for wk in weights])
    g = taps @ f2.T
    out = _sum_shifted(g[:k], h, w, fh, fw)
    for c in range(1, len(weights)):
        out = np.maximum(out, _sum_shifted(g[c * k:(c + 1) * k], h, w, fh, fw))
    return out + np.float32(bias)


def score_planes_max(planes: np.ndarray, weights: list[np.ndarray], bias: float = 0.0,
                     pad: tuple[int, int] = (0, 0)) -> np.ndarray:
    """``score_map_max`` of the features zero-padded by ``pad`` = (rows, cols), for
    channel-first features (31, h, w) (``hog.felzenszwalb_planes``).

    Same numbers, less work: the tap planes of the zero border are exactly 0, so the BLAS
    product is run only on the real cells, one feature row at a time straight into the
    zeroed padded tap-plane buffer (each output element is the same K = 31 dot product, so
    the values are bit-identical to the product over the padded map), and no padded or
    transposed feature copy is made.
    """
    d, h0, w0 = planes.shape
    py, px = pad
    h, w = h0 + 2 * py, w0 + 2 * px
    fh, fw, _ = weights[0].shape
    oh, ow = h - fh + 1, w - fw + 1
    if oh <= 0 or ow <= 0:
        return np.zeros((max(oh, 0), max(ow, 0)), np.float32)
    k = fh * fw
    taps = np.concatenate([np.asarray(wk, np.float32).reshape(k, d) for wk in weights])
    g = np.zeros((taps.shape[0], h, w), np.float32)
    for r in range(h0):
        np.matmul(taps, planes[:, r, :], out=g[:, py + r, px:px + w0])
    g = g.reshape(taps.shape[0], h * w)
    out = _sum_shifted(g[:k], h, w, fh, fw)
    for c in range(1, len(weights)):
        out = np.maximum(out, _sum_shifted(g[c * k:(c + 1) * k], h, w, fh, fw))
    return out + np.float32(bias)


def window_features(features: np.ndarray, y: int, x: int, fh: int, fw: int) -> np.ndarray:
    """The flattened filter-sized feature window at cell (y, x) (training samples)."""
    return features[y:y + fh, x:x + fw].reshape(-1)
