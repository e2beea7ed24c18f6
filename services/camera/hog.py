"""Dense HOG feature pyramid (Felzenszwalb et al. 2010, 31-dim cells), thesis §3.2.3.

Vectorised with OpenCV/numpy primitives only (cv2.Sobel, cv2.cartToPolar, np.bincount):
no per-window or per-cell Python loops, so one 1024×768 pyramid costs tens of ms.
``cv2.HOGDescriptor`` is deliberately NOT used here (it is only the benchmark baseline).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import cv2
import numpy as np

N_SIGNED = 18
N_FEAT = 31  # 18 signed + 9 unsigned + 4 texture (Felzenszwalb's reduced HOG)
_CELL_INDEX_CACHE: dict[tuple[int, int, int], np.ndarray] = {}


def _cell_index(h: int, w: int, cell: int) -> np.ndarray:
    """Flat (cell × 19) histogram index of every pixel, cached per level shape."""
    key = (h, w, cell)
    idx = _CELL_INDEX_CACHE.get(key)
    if idx is None:
        wc = w // cell
        rows = (np.arange(h) // cell)[:, None] * wc
        cols = (np.arange(w) // cell)[None, :]
        idx = ((rows + cols) * (N_SIGNED + 1)).astype(np.intp).ravel()
        if len(_CELL_INDEX_CACHE) > 256:
            _CELL_INDEX_CACHE.clear()
        _CELL_INDEX_CACHE[key] = idx
    return idx


def cell_histograms(gray: np.ndarray, cell: int = 8) -> np.ndarray:
    """(Hc, Wc, 18) gradient-magnitude histograms over signed orientation, soft-binned
    between the two nearest orientations (hard spatial binning into cells)."""
    return _histograms(gray, cell, None, False)[0]


def gradient_floor(mag: np.ndarray) -> float:
    """Noise floor of the gradient magnitude: the median |∇I| (every 4th pixel and row).
    Measured where HOG uses it — after any denoising, at the level's own resolution — so
    blurred (correlated) noise is covered too; in a pure-noise region the median of the
    Rayleigh-distributed |∇| is 1.18 × the per-component gradient noise σ."""
    return float(np.median(mag[::4, ::4])) if mag.size else 0.0


_HIST_BAND_CELLS = 16  # cell rows per bincount band (``_histograms``)


def _histograms(gray: np.ndarray, cell: int, floor_k: float | None, want_floor: bool
                ) -> tuple[np.ndarray, float]:
    """``cell_histograms`` plus the level's gradient floor g (``gradient_floor``, 0 unless
    ``want_floor`` or ``floor_k``); ``floor_k``: soft-threshold every gradient magnitude by
    floor_k·g before binning (pure-noise gradients then mostly vanish)."""
    h = (gray.shape[0] // cell) * cell
    w = (gray.shape[1] // cell) * cell
    g = np.ascontiguousarray(gray[:h, :w], dtype=np.float32)
    dx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=1)  # [-1 0 1], as Felzenszwalb
    dy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=1)
    mag, ang = cv2.cartToPolar(dx, dy)  # ang in [0, 2π)
    gfl = gradient_floor(mag) if (want_floor or floor_k is not None) else 0.0
    if floor_k is not None and floor_k > 0 and gfl > 0:
        np.subtract(mag, np.float32(floor_k * gfl), out=mag)
        np.maximum(mag, np.float32(0.0), out=mag)
    # Bands of whole cell rows (16): every cell's votes lie in one band and keep their order
    # (the w0 halves in pixel order, then the w1 halves), so each float64 bin sum is the same
    # sequence of additions as one bincount over the frame — same bits (tested) — while the
    # per-band buffers stay in cache.
    hc, wc = h // cell, w // cell
    out = np.empty((hc, wc, N_SIGNED), np.float32)
    band = _HIST_BAND_CELLS * cell
    for r0 in range(0, h, band):
        r1 = min(r0 + band, h)
        out[r0 // cell:r1 // cell] = _band_histograms(ang[r0:r1], mag[r0:r1], cell)
    return out, gfl



def _band_histograms(ang: np.ndarray, mag: np.ndarray, cell: int) -> np.ndarray:
    """(rows/cell, cols/cell, 18) float64 soft-binned histograms of one band of whole cell
    rows (``ang``, ``mag``: contiguous row slices; both are overwritten)."""
    h, w = ang.shape
    b = ang.reshape(-1)
    b *= np.float32(N_SIGNED / (2 * np.pi))
    # ONE np.bincount over both soft-binning halves, in intp/float64 buffers filled in place
    # (bincount would otherwise cast the index and float32 weights to new copies).
    # The products stay float32, as before; only the float64 bin sums are grouped
    # differently, far below the float32 rounding of the result.
    npx = b.size
    idx = np.empty(2 * npx, np.intp)
    b0 = idx[:npx]
    np.copyto(b0, b, casting="unsafe")  # floor (b ≥ 0); b0 + 1 may be 18 → folded onto bin 0
    frac = b - b0.astype(np.float32)
    m = mag.reshape(-1)
    w1 = np.multiply(frac, m, out=frac)
    wts = np.empty(2 * npx, np.float64)
    wts[:npx] = np.subtract(m, w1, out=m)  # float32 products, then widened (unbuffered cast)
    wts[npx:] = w1
    b0 += _cell_index(h, w, cell)
    np.add(b0, 1, out=idx[npx:])
    nb = N_SIGNED + 1
    n = (h // cell) * (w // cell) * nb
    hist = np.bincount(idx, weights=wts, minlength=n + 1)[:n]
    hist = hist.reshape(h // cell, w // cell, nb)
    hist[:, :, 0] += hist[:, :, N_SIGNED]
    return hist[:, :, :N_SIGNED]


def _normalisers(hist: np.ndarray, eps: float = 1e-4) -> tuple[np.ndarray, list[np.ndarray]]:
    """Unsigned sums (Hc, Wc, 9) and the four 1/‖block‖ maps of every interior cell;
    ``eps`` is added to every block energy (``noise_energy``: a noise-scaled ε)."""
    unsigned = hist[:, :, :9] + hist[:, :, 9:]
    return unsigned, _block_norms(np.einsum("ijk,ijk->ij", unsigned, unsigned), eps)


def _block_norms(energy: np.ndarray, eps: float) -> list[np.ndarray]:
    """The four 1/‖block‖ maps of every interior cell from the (Hc, Wc) cell energies."""
    # Energy of each 2×2 block whose top-left cell is (i, j).
    blk = energy[:-1, :-1] + energy[1:, :-1] + energy[:-1, 1:] + energy[1:, 1:]
    inv = (1.0 / np.sqrt(blk + eps)).astype(np.float32)
    # For interior cell (i, j) the four blocks have top-left (i-1|i, j-1|j).
    return [inv[:-1, :-1], inv[:-1, 1:], inv[1:, :-1], inv[1:, 1:]]


def felzenszwalb_features(hist: np.ndarray, eps: float = 1e-4) -> np.ndarray:
    """31-dim normalised features for the interior cells, shape (Hc-2, Wc-2, 31).

    Each cell is normalised by the energy of the four 2×2 cell blocks that contain it,
    truncated at 0.2, then projected to 18 signed + 9 unsigned orientation sums and
    4 texture (per-normaliser) sums — Felzenszwalb et al. 2010 §6.
    """
    hc, wc, _ = hist.shape
    if hc < 3 or wc < 3:
        return np.zeros((max(hc - 2, 0), max(wc - 2, 0), N_FEAT), np.float32)
    unsigned, norms = _normalisers(hist, eps)
    hs = np.ascontiguousarray(hist[1:-1, 1:-1])
    hu = np.ascontiguousarray(unsigned[1:-1, 1:-1])
    out = np.empty((hc - 2, wc - 2, N_FEAT), np.float32)
    sig = np.zeros_like(hs)
    uns = np.zeros_like(hu)
    ts = np.empty_like(hs)
    tu = np.empty_like(hu)
    ones = np.full(N_SIGNED, 0.2357, np.float32)
    for k, nk in enumerate(norms):
        n3 = nk[:, :, None]
        np.multiply(hs, n3, out=ts)
        np.minimum(ts, np.float32(0.2), out=ts)
        sig += ts
        np.multiply(hu, n3, out=tu)
        np.minimum(tu, np.float32(0.2), out=tu)
        uns += tu
        out[:, :, 27 + k] = (ts.reshape(-1, N_SIGNED) @ ones).reshape(ts.shape[:2])  # BLAS
    out[:, :, :18] = sig * np.float32(0.5)
    out[:, :, 18:27] = uns * np.float32(0.5)
    return out


def felzenszwalb_planes(hist: np.ndarray, eps: float = 1e-4) -> np.ndarray:
    """``felzenszwalb_features`` channel-first: (Hc, Wc, 18) histograms → (31, Hc-2, Wc-2).

    Detection hot path: channel-first planes make the per-normaliser products contiguous
    (an (H, W, 1) broadcast runs numpy's inner loop over only 18 channels) and are already
    the (31, h·w) operand of the filter product (no transposed copy). Every value is the
    same float32 operation in the same order as ``felzenszwalb_features`` (the texture sums
    are the same BLAS call on a (cells, 18) copy), so the features are bit-identical (tested).
    """
    hc, wc, _ = hist.shape
    ho, wo = max(hc - 2, 0), max(wc - 2, 0)
    if ho == 0 or wo == 0:
        return np.zeros((N_FEAT, ho, wo), np.float32)
    out = np.empty((N_FEAT, ho, wo), np.float32)  # all 31 channels are written below
    unsigned, norms = _normalisers(hist, eps)
    hsu = np.empty((27, ho, wo), np.float32)
    hsu[:N_SIGNED] = hist[1:-1, 1:-1].transpose(2, 0, 1)
    hsu[N_SIGNED:] = unsigned[1:-1, 1:-1].transpose(2, 0, 1)
    acc = np.zeros_like(hsu)
    t = np.empty_like(hsu)
    ts = np.empty((ho * wo, N_SIGNED), np.float32)
    ones = np.full(N_SIGNED, 0.2357, np.float32)
    for k, nk in enumerate(norms):
        np.multiply(hsu, np.ascontiguousarray(nk), out=t)
        np.minimum(t, np.float32(0.2), out=t)
        acc += t
        # Texture sum: the same BLAS call on the same (cells, 18) row-major operand as
        # felzenszwalb_features, so the reduction order (and every bit) is identical.
        np.copyto(ts, t[:N_SIGNED].reshape(N_SIGNED, -1).T)
        out[27 + k] = (ts @ ones).reshape(ho, wo)
    np.multiply(acc, np.float32(0.5), out=out[:27])
    return out


def planes_from_chw(hist: np.ndarray, eps: float = 1e-4) -> np.ndarray:
    """``felzenszwalb_planes`` of channel-first histograms (18, Hc, Wc) → (31, Hc-2, Wc-2),
    the detection hot path. Bit-identical (tested): every float32 product, truncation and sum
    is the same operation in the same order; only the data movement differs — the histograms
    are already channel-first (no HWC→CHW copies), the block energies are the same einsum on a
    cv2.transpose'd (cells, 9) copy, the (cells, 18) texture operand of the same BLAS call is
    a cv2.transpose, and the truncation min(·, 0.2) is cv2.threshold(THRESH_TRUNC) (the same
    value for every finite input — the features are finite — and ≈ 4× faster than numpy's
    NaN-propagating np.minimum with a scalar)."""
    _, hc, wc = hist.shape
    ho, wo = max(hc - 2, 0), max(wc - 2, 0)
    if ho == 0 or wo == 0:
        return np.zeros((N_FEAT, ho, wo), np.float32)
    unsigned = hist[:9] + hist[9:]
    uh = cv2.transpose(unsigned.reshape(9, hc * wc))  # (cells, 9), the einsum's HWC operand
    norms = _block_norms(np.einsum("ij,ij->i", uh, uh).reshape(hc, wc), eps)
    out = np.empty((N_FEAT, ho, wo), np.float32)
    acc = out[:27]
    # Contiguous interior copies, so each product below is ONE long broadcast inner loop
    # (a (27, ho, wo) view × (ho, wo) view would run numpy's inner loop per row of wo cells).
    hsu = np.empty((27, ho * wo), np.float32)
    hsu[:N_SIGNED].reshape(N_SIGNED, ho, wo)[...] = hist[:, 1:-1, 1:-1]
    hsu[N_SIGNED:].reshape(9, ho, wo)[...] = unsigned[:, 1:-1, 1:-1]
    t = np.empty((27, ho, wo), np.float32)
    t1 = t.reshape(27, ho * wo)
    t2 = t.reshape(27 * ho, wo)
    ones = np.full(N_SIGNED, 0.2357, np.float32)
    for k, nk in enumerate(norms):
        np.multiply(hsu, np.ascontiguousarray(nk).reshape(ho * wo), out=t1)
        cv2.threshold(t2, 0.2, 0.2, cv2.THRESH_TRUNC, dst=t2)  # min(·, 0.2) in float32
        if k == 0:
            np.add(t, np.float32(0.0), out=acc)  # = 0 + t, the reference's zero start
        else:
            acc += t
        ts = cv2.transpose(t[:N_SIGNED].reshape(N_SIGNED, ho * wo))  # (cells, 18) row-major
        out[27 + k] = (ts @ ones).reshape(ho, wo)
    acc *= np.float32(0.5)
    return out


def _resize_planes(parts: list[np.ndarray], w: int, h: int, gain: float) -> np.ndarray:
    """``_resize_channels`` into a channel-first (C, h, w) map: the same ≤4-channel
    INTER_AREA resizes of the split (H, W, C) map, each result cv2.transpose'd straight into
    its output planes (a pure copy), times ``gain`` — the same values (tested)."""
    c_total = sum(p.shape[2] for p in parts)
    out = np.empty((c_total, h, w), np.float32)
    c = 0
    for p in parts:
        n = p.shape[2]
        r = cv2.resize(p, (w, h), interpolation=cv2.INTER_AREA).reshape(h * w, n)
        cv2.transpose(r, dst=out[c:c + n].reshape(n, h * w))
        c += n
    if gain != 1.0:
        out *= np.float32(gain)
    return out


def hog_features(gray: np.ndarray, cell: int = 8) -> np.ndarray:
    """Feature map of one image; feature cell (i, j) covers pixels
    [(i+1)·cell, (i+2)·cell) × [(j+1)·cell, (j+2)·cell) (one border cell is consumed)."""
    return felzenszwalb_features(cell_histograms(gray, cell))


@dataclass
class Level:
    scale: float  # level pixels = image pixels × scale
    features: np.ndarray  # (h, w, 31); feature cell (i, j) starts at level pixel 8·(i+1)
    exact: bool = True  # False when resampled from the octave above (fast pyramid)


def pyramid_scales(
    image_shape: tuple[int, int], min_scale: float, max_scale: float, per_octave: int,
    min_cells: tuple[int, int], cell: int = 8,
) -> list[float]:
    """Scales max_scale·2^(−k/per_octave) down to min_scale, stopping when a level can no
    longer hold ``min_cells`` (rows, cols) feature cells (the filter size)."""
    h, w = image_shape
    out = []
    for k in range(10 * per_octave):
        s = max_scale * 2.0 ** (-k / per_octave)
        if s < min_scale * (1 - 1e-9):
            break
        if int(h * s) // cell - 2 < min_cells[0] or int(w * s) // cell - 2 < min_cells[1]:
            break
        out.append(s)
    return out


def _resize(img: np.ndarray, s: float) -> np.ndarray:
    h, w = img.shape[:2]
    size = (max(int(round(w * s)), 1), max(int(round(h * s)), 1))
    interp = cv2.INTER_AREA if s < 1.0 else cv2.INTER_CUBIC
    return cv2.resize(img, size, interpolation=interp)


def _split4(a: np.ndarray) -> list[np.ndarray]:
    """Contiguous ≤4-channel slices (cv2's INTER_AREA takes at most 4 channels)."""
    return [np.ascontiguousarray(a[:, :, c:c + 4]) for c in range(0, a.shape[2], 4)]


def _resize_channels(parts: list[np.ndarray], w: int, h: int, gain: float) -> np.ndarray:
    """Area-resample a split (H, W, C) map to (h, w, C), times ``gain``."""
    c_total = sum(p.shape[2] for p in parts)
    out = np.empty((h, w, c_total), np.float32)
    c = 0
    for p in parts:
        r = cv2.resize(p, (w, h), interpolation=cv2.INTER_AREA).reshape(h, w, -1)
        out[:, :, c:c + p.shape[2]] = r
        c += p.shape[2]
    if gain != 1.0:
        out *= np.float32(gain)
    return out


def noise_energy(beta: float | None, floor: float, cell: int = 8) -> float:
    """Block-energy ε of the HOG normalisation from the gradient floor g of the level
    (``gradient_floor``): β² × the energy of a 2×2 block whose every cell holds cell²
    gradients of magnitude g spread evenly over the 9 unsigned bins, = β²·4·(cell²·g)²/9
    (+ Felzenszwalb's 1e-4). A pure-noise block is then normalised to ≈ 1/√(1+β²) of its
    ε-free value instead of up to full contrast; blocks far above the floor are unchanged.
    ``beta`` None = the plain 1e-4."""
    if beta is None or beta <= 0:
        return 1e-4
    return 1e-4 + beta * beta * 4.0 * (cell * cell * floor) ** 2 / 9.0


def _pyramid_histograms(
    gray: np.ndarray, scales: list[float], cell: int, per_octave: int, fast: bool,
    noise_eps: float | None = None, noise_floor: float | None = None, chw: bool = False,
) -> Iterator[tuple[float, np.ndarray, bool, float]]:
    """(scale, cell histograms, exact, normalisation ε) for every level — see
    ``feature_pyramid``. Resampled levels inherit the octave's ε times the histogram gain².
    ``chw``: histograms channel-first (18, Hc, Wc), the same values (``plane_pyramid``)."""
    parts: list[np.ndarray] | None = None
    s_oct = 1.0
    eps_oct = 1e-4
    want = noise_eps is not None and noise_eps > 0
    for k, s in enumerate(scales):
        if not fast or k % per_octave == 0 or parts is None:
            img = gray if abs(s - 1.0) < 1e-9 else _resize(gray, s)
            hist, gfl = _histograms(img, cell, noise_floor, want)
            parts, s_oct = _split4(hist), s
            eps_oct = noise_energy(noise_eps, gfl, cell)
            if chw:  # a pure copy; the cell-major bincount is the cache-friendly one
                hc, wc = hist.shape[:2]
                hist = cv2.transpose(hist.reshape(hc * wc, N_SIGNED)).reshape(N_SIGNED, hc, wc)
            yield s, hist, True, eps_oct
        else:
            r = s / s_oct
            hh = int(gray.shape[0] * s) // cell
            ww = int(gray.shape[1] * s) // cell
            eps = eps_oct / r**4 if want else 1e-4
            resize = _resize_planes if chw else _resize_channels
            yield s, resize(parts, ww, hh, 1.0 / r**2), False, eps


def feature_pyramid(
    gray: np.ndarray, scales: list[float], cell: int = 8, per_octave: int = 10, fast: bool = True,
    noise_eps: float | None = None, noise_floor: float | None = None,
) -> list[Level]:
    """HOG features at every scale.

    ``fast``: gradient histograms are computed exactly only once per octave (the first
    scale, then every ``per_octave`` levels); the levels in between area-resample the
    octave's cell histograms (Dollár et al., "Fast Feature Pyramids", PAMI 2014), scaled by
    the pixel-count ratio 1/r². Block normalisation removes any remaining power-law
    magnitude factor. This cuts the pixels processed from ~3.9× to ~1.33× the image.
    ``noise_eps`` (β of ``noise_energy``) / ``noise_floor`` (k of the gradient soft
    threshold k·g): the noise floor inside the HOG (None = off, Felzenszwalb's features).
    """
    return [Level(s, felzenszwalb_features(hist, eps), exact)
            for s, hist, exact, eps in _pyramid_histograms(
                gray, scales, cell, per_octave, fast, noise_eps, noise_floor)]


def plane_pyramid(
    gray: np.ndarray, scales: list[float], cell: int = 8, per_octave: int = 10,
    fast: bool = True, noise_eps: float | None = None, noise_floor: float | None = None,
) -> list[np.ndarray]:
    """``feature_pyramid`` as channel-first planes (``felzenszwalb_planes``), the layout the
    dense filter product consumes directly (detection hot path); built channel-first from the
    histograms on (``planes_from_chw``), bit-identical to the HWC reference (tested)."""
    return [planes_from_chw(hist, eps)
            for _, hist, _, eps in _pyramid_histograms(
                gray, scales, cell, per_octave, fast, noise_eps, noise_floor, chw=True)]


def gamma_compress(gray: np.ndarray, gamma: float | None) -> np.ndarray:
    """Photometric compression 255·(I/255)^γ before HOG (Dalal–Triggs: √ gamma): a dark face
    against a bright background (backlight) keeps more of its internal gradients relative
    to the bright edges of the same block. None or 1 = off."""
    if gamma is None or abs(gamma - 1.0) < 1e-12:
        return gray
    g = np.clip(np.asarray(gray, np.float32), 0.0, 255.0) * np.float32(1.0 / 255.0)
    return (np.power(g, np.float32(gamma)) * np.float32(255.0)).astype(np.float32)


def _rows(gray: np.ndarray, rows: tuple[int, int] | None) -> np.ndarray:
    return gray if rows is None else gray[rows[0]:rows[1]]


def _blur(gray: np.ndarray, sigma: float, rows: tuple[int, int] | None) -> np.ndarray:
    """Gaussian blur of the frame, or only of its rows [v0, v1) (a region of interest): the
    band is blurred with a margin of one kernel size on either side (clipped to the frame, so
    the frame's own border handling applies where the margin reaches it) and cut — the rows
    kept see exactly the source rows and arithmetic of the whole-frame blur (tested)."""
    if rows is None:
        return cv2.GaussianBlur(np.asarray(gray, np.float32), (0, 0), sigma)
    v0, v1 = rows
    ksize = int(round(sigma * 8 + 1)) | 1  # OpenCV's size for (0, 0) on float32 images
    a, b = max(v0 - ksize, 0), min(v1 + ksize, gray.shape[0])
    band = cv2.GaussianBlur(np.asarray(gray[a:b], np.float32), (0, 0), sigma)
    return band[v0 - a:v1 - a]


def denoise_low_light(gray: np.ndarray, mean_below: float | None, sigma: float,
                      rows: tuple[int, int] | None = None) -> np.ndarray:
    """HOG is gain-invariant, so a dark frame fails on sensor noise, not on contrast: a frame
    whose mean grey level is below ``mean_below`` is smoothed with a Gaussian of ``sigma`` px
    (the same step in training and detection, so the filter sees what it will be shown).
    ``rows``: return only these rows (the decision is still the whole frame's)."""
    if not takes_low_light_blur(gray, mean_below, sigma):
        return _rows(gray, rows)
    return _blur(gray, sigma, rows)


def takes_low_light_blur(gray: np.ndarray, mean_below: float | None, sigma: float) -> bool:
    """The mean-grey rule of ``denoise_low_light`` (also the low-light frame class)."""
    return mean_below is not None and sigma > 0 and float(gray.mean()) < mean_below


_IMMERKAER = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)


def estimate_noise(gray: np.ndarray) -> float:
    """σ of the additive sensor noise (grey levels), Immerkær 1996 ("Fast noise variance
    estimation"): the 3×3 kernel (difference of two Laplacians) cancels locally linear image
    structure, so σ = √(π/2)/6 · mean|I ∗ N| over the interior. An observable of the frame
    itself (no simulator condition): low-light frames measure 6–13, all others ≤ 4.5 on the
    control set (docs/qualification/camera_training.md)."""
    full = np.asarray(gray, dtype=np.float32)
    if full.shape[0] < 3 or full.shape[1] < 3:
        return 0.0
    r = cv2.filter2D(full, cv2.CV_32F, _IMMERKAER, borderType=cv2.BORDER_REFLECT)
    return float(np.sqrt(np.pi / 2.0) / 6.0 * np.abs(r[1:-1, 1:-1]).mean())


def denoise_by_noise(gray: np.ndarray, k: float | None, min_noise: float,
                     max_sigma: float, rows: tuple[int, int] | None = None) -> np.ndarray:
    """Denoising chosen by the measured noise (``estimate_noise``), not by a lighting flag:
    HOG's block normalisation is gain-invariant, so what fails in a dark frame is the
    signal-to-noise ratio. A frame whose noise σ̂ ≥ ``min_noise`` grey levels is smoothed with
    a Gaussian of min(k·σ̂, ``max_sigma``) px (white noise falls ∝ 1/σ_blur), the same step in
    training and detection. ``k`` None = off. ``rows``: return only these rows (the noise is
    still measured on the whole frame)."""
    if k is None or k <= 0:
        return _rows(gray, rows)
    sn = estimate_noise(gray)
    if sn < min_noise:
        return _rows(gray, rows)
    return _blur(gray, min(k * sn, max_sigma), rows)


def to_gray(image: np.ndarray) -> np.ndarray:
    if image.ndim == 2:
        return image.astype(np.float32)
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float32)


# Horizontal mirror of the 31 Felzenszwalb channels: gradient angle θ → π − θ, so signed bin
# b (angle 20°·b) → (9 − b) mod 18, unsigned bin k → (−k) mod 9; the four texture channels
# (normalisers up-left, up-right, down-left, down-right) swap left and right.
MIRROR_CHANNELS = np.array(
    [(9 - b) % 18 for b in range(18)] + [18 + (-k) % 9 for k in range(9)] + [28, 27, 30, 29],
    dtype=np.int64)


def mirror_features(f: np.ndarray) -> np.ndarray:
    """Features of the left–right mirrored image (cells reversed, channels permuted); the
    same map turns a filter into its mirrored twin (the permutation is an involution)."""
    return np.ascontiguousarray(f[:, ::-1][..., MIRROR_CHANNELS])
