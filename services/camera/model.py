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
    ``object_cells`` = (top, left, bottom, right) in filter cells (the rest is context).

    ``extra_weights`` (K−1, fh, fw, 31) / ``extra_bias`` (K−1,): further components of a
    Felzenszwalb mixture (2010, §"Mixture models") — equal-size root filters, each with its own
    bias, trained jointly so their scores are comparable; the score is max_k(W_k ⋆ F + b_k).
    None = the single root filter (component 0 = ``weights`` / ``bias``)."""

    weights: np.ndarray
    bias: float
    object_cells: tuple[float, float, float, float]
    cell: int = 8
    meta: dict = field(default_factory=dict)
    extra_weights: np.ndarray | None = None
    extra_bias: np.ndarray | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.weights.shape[0]), int(self.weights.shape[1])

    @property
    def n_components(self) -> int:
        return 1 + (0 if self.extra_weights is None else int(len(self.extra_weights)))

    def components(self) -> tuple[list[np.ndarray], list[float]]:
        """Weights and biases of every mixture component (component 0 first)."""
        ws = [self.weights]
        bs = [float(self.bias)]
        if self.extra_weights is not None:
            ws += [np.asarray(w, np.float32) for w in self.extra_weights]
            bs += [float(b) for b in np.asarray(self.extra_bias, np.float64).reshape(-1)]
        return ws, bs

    def save(self, path: str | Path) -> None:
        import json

        extra = {}
        if self.extra_weights is not None:  # mixture components (absent for one filter)
            extra = {"extra_weights": np.asarray(self.extra_weights, np.float32),
                     "extra_bias": np.asarray(self.extra_bias, np.float64).reshape(-1)}
        np.savez_compressed(
            path,
            weights=self.weights.astype(np.float32),
            bias=np.float64(self.bias),
            object_cells=np.asarray(self.object_cells, dtype=np.float64),
            cell=np.int64(self.cell),
            meta=np.array(json.dumps(self.meta)),
            **extra,
        )

    @classmethod
    def load(cls, path: str | Path) -> RootFilter:
        import json

        with np.load(path, allow_pickle=False) as z:
            w = z["weights"].astype(np.float32)
            if w.ndim != 3 or w.shape[2] != N_FEAT:
                raise ValueError(f"{path}: filter shape {w.shape} is not (fh, fw, {N_FEAT})")
            ew = eb = None
            if "extra_weights" in z.files:
                ew = z["extra_weights"].astype(np.float32)
                eb = z["extra_bias"].astype(np.float64).reshape(-1)
                if ew.ndim != 4 or ew.shape[1:] != w.shape or len(eb) != len(ew):
                    raise ValueError(f"{path}: mixture components {ew.shape} / {eb.shape} do "
                                     f"not match the root filter {w.shape}")
            return cls(
                weights=w,
                bias=float(z["bias"]),
                object_cells=tuple(float(v) for v in z["object_cells"]),
                cell=int(z["cell"]),
                meta=json.loads(str(z["meta"])),
                extra_weights=ew,
                extra_bias=eb,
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


def _sum_shifted(g: np.ndarray, h: int, w: int, fh: int, fw: int, plane: int | None = None,
                 ow: int | None = None) -> np.ndarray:
    """Σ_(dy,dx) plane_(dy,dx)[y+dy, x+dx] for g = (fh·fw, h·w) tap planes, in ONE numpy
    reduction: in the flat layout, tap t = dy·fw + dx at output pixel p = y·w + x sits at
    t·hw + p + dy·w + dx = p + dy·(fw·hw + w) + dx·(hw + 1), a fixed-stride 3-D view.
    ``plane`` (default h·w): the flat length of one tap plane (rows of period ``w``, plus a
    tail); ``ow`` (default w − fw + 1): the output row length (``score_planes_max``'s
    shared-gap layout)."""
    from numpy.lib.stride_tricks import as_strided

    oh = h - fh + 1
    ow = w - fw + 1 if ow is None else ow
    hw = h * w if plane is None else plane
    n = (oh - 1) * w + ow  # last valid output pixel + 1 (all reads stay inside g)
    it = g.itemsize
    g = np.ascontiguousarray(g)
    v = as_strided(g, shape=(fh, fw, n), strides=((fw * hw + w) * it, (hw + 1) * it, it),
                   writeable=False)
    out = np.empty(oh * w, np.float32)
    out[:n] = v.sum(axis=(0, 1))
    return out.reshape(oh, w)[:, :ow]


def score_map_max(features: np.ndarray, weights: list[np.ndarray], bias: float = 0.0,
                  biases: list[float] | None = None) -> np.ndarray:
    """Mixture score max_k (W_k ⋆ F) + b of equally sized filters (Felzenszwalb's mixture
    with a shared bias: a filter and its mirrored twin): one BLAS product for all taps.
    ``biases`` (one per filter, mixture components): max_k (W_k ⋆ F + b_k) instead."""
    if len(weights) == 1 and biases is None:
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
    return _max_shifted(g, len(weights), h, w, fh, fw, bias, biases)


def _max_shifted(g: np.ndarray, n: int, h: int, w: int, fh: int, fw: int, bias: float,
                 biases: list[float] | None, plane: int | None = None,
                 ow: int | None = None) -> np.ndarray:
    """max over the n filters' shifted sums of the stacked tap planes g (n·fh·fw, plane):
    + a shared ``bias`` (mirrored twins), or max_k(S_k + b_k) with per-filter ``biases``;
    ``plane`` / ``ow``: see ``_sum_shifted``."""
    k = fh * fw

    def ssum(c: int) -> np.ndarray:
        return _sum_shifted(g[c * k:(c + 1) * k], h, w, fh, fw, plane, ow)

    if biases is None:
        out = ssum(0)
        for c in range(1, n):
            out = np.maximum(out, ssum(c))
        return out + np.float32(bias)
    if len(biases) != n:
        raise ValueError(f"{len(biases)} biases for {n} filters")
    out = ssum(0) + np.float32(biases[0])
    for c in range(1, n):
        np.maximum(out, ssum(c) + np.float32(biases[c]), out=out)
    return out


def score_planes_max(planes: np.ndarray, weights: list[np.ndarray], bias: float = 0.0,
                     pad: tuple[int, int] = (0, 0), biases: list[float] | None = None
                     ) -> np.ndarray:
    """``score_map_max`` of the features zero-padded by ``pad`` = (rows, cols), for
    channel-first features (31, h, w) (``hog.felzenszwalb_planes``).

    Same numbers, less work: the tap planes of the zero border are exactly 0, so the BLAS
    product is run only on the real rows (each output element is the same K = 31 dot
    product as over the padded map). The
    buffer's rows share their zero columns: in the flat layout the right padding of row r
    and the left padding of row r + 1 are adjacent, so ONE gap of G = max(px, 2·px − fw + 1)
    zero columns (row period w0 + G, plus a px tail) gives every window the same taps in the
    same order as the 2·px-padded map — the same float32 sums, equal to their rounding
    (tested; bit-identical where the BLAS blocks both shapes alike) — on a buffer up to
    ≈ 1.4× smaller, filled by one BLAS call per level and
    filter instead of one per feature row. ``biases``: per-filter biases, see
    ``score_map_max``.
    """
    d, h0, w0 = planes.shape
    py, px = pad
    h = h0 + 2 * py
    fh, fw, _ = weights[0].shape
    oh, ow = h - fh + 1, w0 + 2 * px - fw + 1
    if oh <= 0 or ow <= 0:
        return np.zeros((max(oh, 0), max(ow, 0)), np.float32)
    gap = max(px, 2 * px - fw + 1)
    wp = w0 + gap  # row period of the shared-gap layout
    plane = h * wp + px
    k = fh * fw
    if biases is not None and len(biases) != len(weights):
        raise ValueError(f"{len(biases)} biases for {len(weights)} filters")
    # The real rows with their gaps are ONE product on gap-padded features, straight into
    # the tap-plane buffer (whose rows are strided views of it); the gap columns come out as
    # sums of w·0 = ±0, which leave every window sum unchanged (x + (±0) = x), so only the
    # zero rows above/below and the tail need zeroing.
    fp = np.empty((d, h0, wp), np.float32)
    fp[:, :, w0:] = 0.0
    fp[:, :, :w0] = planes
    s0 = py * wp + px  # first real cell
    g = np.empty((k, plane), np.float32)
    g[:, :s0] = 0.0
    g[:, s0 + h0 * wp:] = 0.0
    # One filter at a time through the same buffer (a mixture's K products are the same dot
    # products as one stacked product; a K-times smaller buffer stays in cache for the sum).
    out: np.ndarray | None = None
    for c, wk in enumerate(weights):
        np.matmul(np.asarray(wk, np.float32).reshape(k, d), fp.reshape(d, h0 * wp),
                  out=g[:, s0:s0 + h0 * wp])
        sc = _sum_shifted(g, h, wp, fh, fw, plane, ow)
        if biases is not None:
            sc = sc + np.float32(biases[c])
        out = sc if out is None else np.maximum(out, sc, out=out)
    assert out is not None
    return out + np.float32(bias) if biases is None else out


def window_features(features: np.ndarray, y: int, x: int, fh: int, fw: int) -> np.ndarray:
    """The flattened filter-sized feature window at cell (y, x) (training samples)."""
    return features[y:y + fh, x:x + fw].reshape(-1)
