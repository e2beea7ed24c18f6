"""Clusters and robust segments (thesis §3.3.1, Fig. 3.41–3.42).

Points are clustered by the distance between consecutive returns; each cluster is fitted
with Least Median of Squares (Rousseeuw 1984) over random point pairs, all pairs scored at
once; a cluster that bends (front and side of a block) is split at the break point that
minimises the summed total-least-squares residual of the two sides, computed for every
break position at once from cumulative sums (Tavernini's break-point feature).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.stats import chi2


@dataclass
class Segment:
    """A fitted segment: ``members`` index the inlier points (PreparedScan order)."""

    members: np.ndarray
    centre: np.ndarray  # (2,) midpoint of the inlier extent on the line
    direction: np.ndarray  # (2,) unit, from first to last point in scan order
    p0: np.ndarray
    p1: np.ndarray
    scale: float  # robust residual scale

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.p1 - self.p0))

    @property
    def n(self) -> int:
        return int(self.members.size)


@lru_cache(maxsize=8)
def _chi2_table(p: float, size: int) -> np.ndarray:
    """χ² quantile ``p`` for 0…size−1 degrees of freedom (0 → that of 1): scipy's ppf
    costs ~0.1 ms a call, the split test asks once per depth for every piece."""
    t = chi2.ppf(p, np.maximum(np.arange(size), 1))
    t.setflags(write=False)
    return t


def chi2_quantile(p: float, dof: np.ndarray | int) -> np.ndarray:
    """``chi2.ppf(p, max(dof, 1))`` from a cached table (exactly the same values)."""
    d = np.maximum(np.asarray(dof, dtype=int), 1)
    size = 1024
    while int(d.max(initial=1)) >= size:
        size *= 2
    return _chi2_table(float(p), size)[d]


def cluster_bounds(points: np.ndarray, threshold: float) -> np.ndarray:
    """(K, 2) [start, stop) of clusters of consecutive points closer than ``threshold``."""
    if len(points) == 0:
        return np.zeros((0, 2), dtype=int)
    gap = np.linalg.norm(np.diff(points, axis=0), axis=1) > threshold
    starts = np.concatenate([[0], np.nonzero(gap)[0] + 1])
    stops = np.concatenate([starts[1:], [len(points)]])
    return np.stack([starts, stops], axis=1)


def tls_line(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Total-least-squares line: centroid, unit direction, sum of squared distances."""
    c = pts.mean(axis=0)
    d = pts - c
    sxx, syy, sxy = float(d[:, 0] @ d[:, 0]), float(d[:, 1] @ d[:, 1]), float(d[:, 0] @ d[:, 1])
    ang = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    u = np.array([np.cos(ang), np.sin(ang)])
    half = 0.5 * (sxx + syy)
    lam = half - np.sqrt(0.25 * (sxx - syy) ** 2 + sxy**2)
    return c, u, max(float(lam), 0.0)


def _row_median(a: np.ndarray) -> np.ndarray:
    """``np.median(a, axis=1)`` for finite ``a`` (the same values: the middle order
    statistic, or the mean (x + y) / 2 of the two), by one sort, without its wrappers."""
    n = a.shape[1]
    s = np.sort(a, axis=1)
    if n % 2:
        return s[:, n // 2]
    return (s[:, n // 2 - 1] + s[:, n // 2]) / 2.0


def lmeds_line(
    pts: np.ndarray, rng: np.random.Generator, n_pairs: int, k: float, floor: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Least Median of Squares line through pairs of points, then TLS on the inliers.

    Returns (centroid, unit direction, inlier mask, robust scale).
    """
    n = len(pts)
    if n < 3:
        c, u, _ = tls_line(pts) if n == 2 else (pts.mean(axis=0), np.array([1.0, 0.0]), 0.0)
        return c, u, np.ones(n, dtype=bool), floor
    if n * (n - 1) // 2 <= n_pairs:
        i, j = np.triu_indices(n, 1)
    else:
        i = rng.integers(0, n, n_pairs)
        j = (i + rng.integers(1, n, n_pairs)) % n
    d = pts[j] - pts[i]
    ln = np.hypot(d[:, 0], d[:, 1])
    good = ln > 1e-9
    i, d, ln = i[good], d[good], ln[good]
    nrm = np.stack([-d[:, 1], d[:, 0]], axis=1) / ln[:, None]
    res = (pts[None, :, 0] - pts[i, None, 0]) * nrm[:, None, 0] \
        + (pts[None, :, 1] - pts[i, None, 1]) * nrm[:, None, 1]  # (pairs, n)
    med = _row_median(res**2)
    b = int(np.argmin(med))
    scale = 1.4826 * (1.0 + 5.0 / max(n - 2, 1)) * np.sqrt(med[b])  # Rousseeuw's scale
    scale = max(float(scale), floor)
    inl = np.abs(res[b]) <= k * scale
    if inl.sum() < 2:
        inl = np.ones(n, dtype=bool)
    c, u, _ = tls_line(pts[inl])
    return c, u, inl, scale


def _segments_of(P: np.ndarray, gidx: np.ndarray, pid: np.ndarray, off: np.ndarray,
                 n: np.ndarray, c: np.ndarray, u: np.ndarray, inl: np.ndarray,
                 scale: np.ndarray, fin: np.ndarray) -> list[Segment]:
    """Segments of the pieces ``fin`` at once: direction along the scan, inlier extent
    on the line (segmented min/max), one small object per piece at the end."""
    if fin.size == 0:
        return []
    last = off + n - 1
    uf = u.copy()
    flip = (uf * (P[last] - P[off])).sum(axis=1) < 0
    uf[flip] = -uf[flip]
    t = ((P - c[pid]) * uf[pid]).sum(axis=1)
    tmin = np.minimum.reduceat(np.where(inl, t, np.inf), off)
    tmax = np.maximum.reduceat(np.where(inl, t, -np.inf), off)
    p0, p1 = c + tmin[:, None] * uf, c + tmax[:, None] * uf
    mid = 0.5 * (p0 + p1)
    # every finished piece's inliers with one mask and one split (pieces are contiguous)
    done = np.zeros(len(n), dtype=bool)
    done[fin] = True
    keep = inl & done[pid]
    members = np.split(gidx[keep], np.cumsum(np.bincount(pid[keep], minlength=len(n))[fin])[:-1])
    return [Segment(mb, mid[q], uf[q], p0[q], p1[q], sc)
            for mb, q, sc in zip(members, fin.tolist(), scale[fin].tolist(), strict=True)]


def _seg_sums(pid: np.ndarray, k: int, w: np.ndarray, x: np.ndarray, y: np.ndarray
              ) -> tuple[np.ndarray, ...]:
    """Per-piece weighted sums [n, Σx, Σy, Σxx, Σxy, Σyy] (segmented with bincount)."""
    return tuple(np.bincount(pid, weights=w * v, minlength=k)
                 for v in (np.ones_like(x), x, y, x * x, x * y, y * y))


def _scatter(n, sx, sy, sxx, sxy, syy) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centred scatter sums (cxx, cxy, cyy) from the raw sums."""
    with np.errstate(invalid="ignore", divide="ignore"):
        m = np.maximum(n, 1e-12)
        return sxx - sx * sx / m, sxy - sx * sy / m, syy - sy * sy / m


def _lam(n, sx, sy, sxx, sxy, syy) -> np.ndarray:
    """TLS residual (smallest scatter eigenvalue) from the sums: ``_lam_dir``'s first half."""
    cxx, cxy, cyy = _scatter(n, sx, sy, sxx, sxy, syy)
    return np.maximum(0.5 * (cxx + cyy) - np.sqrt(0.25 * (cxx - cyy) ** 2 + cxy**2), 0.0)


def _dir(n, sx, sy, sxx, sxy, syy) -> np.ndarray:
    """TLS line angle from the sums: ``_lam_dir``'s second half."""
    cxx, cxy, cyy = _scatter(n, sx, sy, sxx, sxy, syy)
    return 0.5 * np.arctan2(2.0 * cxy, cxx - cyy)


def _lam_dir(n, sx, sy, sxx, sxy, syy) -> tuple[np.ndarray, np.ndarray]:
    """TLS residual (smallest scatter eigenvalue) and line angle from the sums."""
    cxx, cxy, cyy = _scatter(n, sx, sy, sxx, sxy, syy)
    lam = np.maximum(0.5 * (cxx + cyy) - np.sqrt(0.25 * (cxx - cyy) ** 2 + cxy**2), 0.0)
    return lam, 0.5 * np.arctan2(2.0 * cxy, cxx - cyy)


def batched_lmeds(P: np.ndarray, pid: np.ndarray, off: np.ndarray, n: np.ndarray,
                  rng: np.random.Generator, n_pairs: int, k: float, floor: np.ndarray,
                  refits: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """LMedS lines of many pieces at once. ``P`` (M, 2) are the pieces' points laid out
    contiguously (piece c at off[c]:off[c]+n[c]); every piece gets ``n_pairs`` random pairs,
    all scored in one (M, pairs) array, medians by one segmented sort. Returns centroids
    (K, 2), unit directions (K, 2), the inlier mask (M,) and robust scales (K,)."""
    K = len(n)
    u1 = rng.random((K, n_pairs))
    u2 = rng.random((K, n_pairs))
    i = np.minimum((u1 * n[:, None]).astype(int), n[:, None] - 1)
    j = (i + 1 + np.minimum((u2 * (n[:, None] - 1)).astype(int), n[:, None] - 2)) % n[:, None]
    Px, Py = P[:, 0], P[:, 1]
    # pairs-major from the start, (pairs, K) planes and (pairs, M) residuals, C-ordered,
    # so that the segmented sort runs along contiguous rows (a transposed (M, pairs)
    # product is F-ordered, and every row sort then walks strided memory)
    ia, ib = (off[:, None] + i).T, (off[:, None] + j).T
    ax, ay = Px[ia], Py[ia]
    dx, dy = Px[ib] - ax, Py[ib] - ay
    ln = np.hypot(dx, dy)
    lc = np.maximum(ln, 1e-12)
    nx, ny = -dy / lc, dx / lc
    # residuals of every point to every pair line of its piece (each piece's columns
    # repeated over its points: np.repeat(…, n, axis=1) is the gather [:, pid])
    res = (Px - np.repeat(ax, n, axis=1)) * np.repeat(nx, n, axis=1) \
        + (Py - np.repeat(ay, n, axis=1)) * np.repeat(ny, n, axis=1)
    r2 = res * res  # in place from here: (pairs, M) is the largest array of the search
    np.minimum(r2, 1.0, out=r2)
    degenerate = ln <= 1e-9  # (a pair of coincident points: no line)
    if degenerate.any():
        np.copyto(r2, 1.0, where=np.repeat(degenerate, n, axis=1))
    r2 += 2.0 * pid
    r2.sort(axis=1)
    a_med, b_med = off + (n - 1) // 2, off + n // 2
    p2 = 2.0 * pid[a_med]  # the piece offset, subtracted again only where it is read
    med = 0.5 * ((r2[:, a_med] - p2) + (r2[:, b_med] - p2)).T  # (K, pairs)
    best = np.argmin(med, axis=1)
    mb = med[np.arange(K), best]
    scale = 1.4826 * (1.0 + 5.0 / np.maximum(n - 2, 1)) * np.sqrt(np.maximum(mb, 0.0))
    scale = np.maximum(scale, floor)
    rb = res[best[pid], np.arange(len(pid))]
    inl = np.abs(rb) <= k * scale[pid]
    few = np.bincount(pid, weights=inl, minlength=K) < 2
    inl |= few[pid]
    x, y = P[:, 0] - P[off[pid], 0], P[:, 1] - P[off[pid], 1]
    # the six per-piece sums of _seg_sums in one bincount (feature f in bins f·K … f·K +
    # K − 1; each bin still adds its points in order, so the sums are the same)
    feats = np.stack([np.ones_like(x), x, y, x * x, x * y, y * y])
    bins = (pid + K * np.arange(6)[:, None]).ravel()
    for it in range(refits + 1):
        sums = np.bincount(bins, weights=(inl * feats).ravel(), minlength=6 * K).reshape(6, K)
        ang = _dir(*sums)
        c = sums[1:3].T / np.maximum(sums[0], 1)[:, None]  # centroids (K, 2)
        if it == refits:
            break
        # reweighted LS (Rousseeuw & Leroy): inliers again from the TLS line, at the same
        # robust scale — a short piece's best pair line can be tilted by one noisy point,
        # dropping good points that the TLS line of the inliers keeps
        r = (x - c[pid, 0]) * -np.sin(ang)[pid] + (y - c[pid, 1]) * np.cos(ang)[pid]
        new = np.abs(r) <= k * scale[pid]
        keep = np.bincount(pid, weights=new, minlength=K) >= 2
        inl = np.where(keep[pid], new, inl)
    u = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    return c + P[off], u, inl, scale


def _layout(starts: np.ndarray, stops: np.ndarray) -> tuple[np.ndarray, ...]:
    n = stops - starts
    off = np.concatenate([[0], np.cumsum(n)[:-1]]).astype(int)
    pid = np.repeat(np.arange(len(n)), n)
    pos = np.arange(int(n.sum())) - off[pid]
    return n, off, pid, starts[pid] + pos, pos


def _end_trims(pre: np.ndarray, suf: np.ndarray, one: np.ndarray, off: np.ndarray,
               n: np.ndarray, floor: np.ndarray, m: int, p: float | None
               ) -> tuple[np.ndarray, np.ndarray]:
    """Points (0, 1 or 2) to drop at each end of every piece: the end points whose residual
    to the line of the others exceeds the χ²(k) ``p`` quantile at the points' σ. The split
    test needs ≥ m points a side, so a block's side seen by 1–2 beams stays on its face and
    tilts and lengthens the segment; the LMedS scale (small-sample inflated) keeps them."""
    K = len(n)
    t0, t1 = np.zeros(K, dtype=int), np.zeros(K, dtype=int)
    if p is None:
        return t0, t1
    # both ends and k = 1, 2 in one _lam: rows [k=1 start, k=1 end, k=2 start, k=2 end]
    # (elementwise, so the same values as four calls)
    last = off + n - 1
    rest = _lam(*np.concatenate(
        [suf[:, np.minimum(off + 1, last)], pre[:, np.maximum(last - 1, off)],  # k = 1
         suf[:, np.minimum(off + 2, last)], pre[:, np.maximum(last - 2, off)]],  # k = 2
        axis=1)).reshape(4, K)
    fin = np.isfinite(one)
    f2 = floor**2
    g1 = (one - rest[:2]) / (chi2_quantile(p, 1) * f2)  # (2, K): start, end
    g2 = (one - rest[2:]) / (chi2_quantile(p, 2) * f2)
    take1 = ((n - 1 >= max(m, 3)) & fin) & (g1 > 1.0) & (g1 > 0.0)
    b1 = np.where(take1, g1, 0.0)
    take2 = ((n - 2 >= max(m, 3)) & fin) & (g2 > 1.0) & (g2 > b1)
    t = np.where(take2, 2, np.where(take1, 1, 0))
    return t[0], t[1]


def batched_segments(points: np.ndarray, sigma: np.ndarray, starts: np.ndarray,
                     stops: np.ndarray, cfg, rng: np.random.Generator) -> list[Segment]:
    """Segments of many clusters at once: LMedS, edge outliers trimmed, break-point splits
    (every break of every piece scored from cumulative sums), up to ``split_max_depth``."""
    out: list[Segment] = []
    m = max(cfg.split_min_points, 2)
    starts, stops = starts.astype(int), stops.astype(int)
    for depth in range(cfg.split_max_depth + 1):
        keep = stops - starts >= 2
        starts, stops = starts[keep], stops[keep]
        if starts.size == 0:
            break
        n, off, pid, gidx, pos = _layout(starts, stops)
        P = points[gidx]
        floor = np.bincount(pid, weights=sigma[gidx]) / n
        c1, u1, inl1, scale1 = batched_lmeds(P, pid, off, n, rng, cfg.lmeds_pairs,
                                             cfg.lmeds_inlier_k, floor, cfg.lmeds_refits)
        # trim up to two outliers at each end (mixed pixels sit at edges); a longer outlier
        # run is no mixed pixel but the other leg of a corner (a block's face beside its
        # side): kept whole for the split test, which cuts it off at the corner
        o0, o1 = ~inl1[off], ~inl1[np.minimum(off + 1, off + n - 1)]
        e0, e1 = ~inl1[off + n - 1], ~inl1[np.maximum(off + n - 2, off)]
        leg0 = o0 & o1 & ~inl1[np.minimum(off + 2, off + n - 1)] & (n >= 3)
        leg1 = e0 & e1 & ~inl1[np.maximum(off + n - 3, off)] & (n >= 3)
        o0, o1, e0, e1 = o0 & ~leg0, o1 & ~leg0, e0 & ~leg1, e1 & ~leg1
        trimmed = o0 | e0
        if not trimmed.any():  # nothing trimmed: the same pieces, layout, fits, inliers
            c, u, scale, inl = c1, u1, scale1, inl1
        else:
            starts = starts + o0 + (o0 & o1)
            stops = stops - e0 - (e0 & e1)
            ok = stops - starts >= 2
            same = (~trimmed)[ok]  # untouched pieces keep their fit; only trimmed ones refit
            same_pts1 = (~trimmed & ok)[pid]
            c1, u1, scale1 = c1[ok], u1[ok], scale1[ok]
            starts, stops = starts[ok], stops[ok]
            n, off, pid, gidx, pos = _layout(starts, stops)
            P = points[gidx]
            floor = np.bincount(pid, weights=sigma[gidx]) / n
            c, u, scale = c1, u1, scale1.copy()
            inl = np.zeros(len(pid), dtype=bool)
            inl[same[pid]] = inl1[same_pts1]
            if not same.all():
                t = np.nonzero(~same)[0]
                nt, offt, pidt, gidxt, _ = _layout(starts[t], stops[t])
                ct, ut, inlt, sct = batched_lmeds(points[gidxt], pidt, offt, nt, rng,
                                                  cfg.lmeds_pairs, cfg.lmeds_inlier_k, floor[t],
                                                  cfg.lmeds_refits)
                c[t], u[t], scale[t] = ct, ut, sct
                inl[~same[pid]] = inlt
        split = np.zeros(len(n), dtype=bool)
        kbest = np.zeros(len(n), dtype=int)
        trim = np.zeros(len(n), dtype=bool)  # pieces that lose end points (then refit)
        t0 = t1 = np.zeros(len(n), dtype=int)
        if depth < cfg.split_max_depth:
            x = P[:, 0] - P[off[pid], 0]
            y = P[:, 1] - P[off[pid], 1]
            feats = np.stack([np.ones_like(x), x, y, x * x, x * y, y * y])
            cs = np.cumsum(feats, axis=1)
            base = np.where(off > 0, cs[:, np.maximum(off - 1, 0)], 0.0)  # (6, K)
            tot = cs[:, off + n - 1] - base
            pre = cs - base[:, pid]  # points 0..pos of each piece
            suf = tot[:, pid] - np.concatenate([np.zeros((6, 1)), pre[:, :-1]], axis=1)
            suf = np.where(pos > 0, suf, tot[:, pid])  # points pos..n-1
            # the residuals of every piece, prefix and suffix in one (elementwise) pass
            M = pid.size
            lam_all = _lam(*np.concatenate([tot, pre, suf], axis=1))
            one, cost = lam_all[:len(n)], lam_all[len(n):len(n) + M] + lam_all[len(n) + M:]
            valid = (pos >= m - 1) & (pos <= n[pid] - m)
            cost = np.where(valid, cost, np.inf)
            order = np.lexsort((cost, pid))
            first = order[off]  # lowest cost per piece
            two = cost[first]
            kbest = pos[first]
            # one line must fail to explain the points at their noise σ (χ², n − 2 dof,
            # eq. 3.4 σ shrinking with the scans averaged): a fixed multiple of σ (RMS > 2σ)
            # kept the face and side of an outer block as one segment in single scans
            # ... and two lines must explain it better: by the fixed gain, or by a χ² test
            # of the residual the second line removes (2 more parameters, at the points' σ;
            # the fixed gain grows with n, so a long face kept a short side piece)
            better = (one > cfg.split_gain * two) | (
                one - two > chi2_quantile(cfg.split_corner_p, 2) * floor**2)
            split = np.isfinite(two) & better & \
                (one > chi2_quantile(cfg.split_noise_p, n - 2) * floor**2) & \
                (n >= 2 * m - 1)
            t0, t1 = _end_trims(pre, suf, one, off, n, floor, m, cfg.end_trim_p)
            trim = ~split & ((t0 > 0) | (t1 > 0))
        out.extend(_segments_of(P, gidx, pid, off, n, c, u, inl, scale,
                                np.nonzero(~split & ~trim & (n >= 2))[0]))
        s, e, kb = starts[split], stops[split], kbest[split]
        starts = np.concatenate([s, s + kb, starts[trim] + t0[trim]])
        stops = np.concatenate([s + kb + 1, e, stops[trim] - t1[trim]])
    return out


def segment_scan(points: np.ndarray, sigma: np.ndarray, threshold: float, cfg,
                 rng: np.random.Generator, min_extent: float = 0.0) -> list[Segment]:
    """All segments of the clusters whose extent could hold a block face."""
    bounds = cluster_bounds(points, threshold)
    if bounds.size == 0:
        return []
    n = bounds[:, 1] - bounds[:, 0]
    ext = np.linalg.norm(points[np.maximum(bounds[:, 1] - 1, 0)] - points[bounds[:, 0]], axis=1)
    keep = (n >= cfg.min_segment_points) & (ext <= cfg.max_cluster_extent) & (ext >= min_extent)
    if not keep.any():
        return []
    return batched_segments(points, sigma, bounds[keep, 0], bounds[keep, 1], cfg, rng)
