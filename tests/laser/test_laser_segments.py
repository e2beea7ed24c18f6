"""Clustering, LMedS against outliers and break-point splitting."""

from __future__ import annotations

import numpy as np

from services.laser.config import LaserConfig
from services.laser.segments import batched_lmeds, cluster_bounds, segment_scan


def _line(n: int, rng: np.random.Generator, angle: float = 0.4, noise: float = 0.003):
    t = np.linspace(0.0, 0.5, n)
    u = np.array([np.cos(angle), np.sin(angle)])
    return np.array([2.0, 0.5]) + t[:, None] * u + rng.normal(0, noise, (n, 2)), u


def test_clusters_split_at_gaps_larger_than_threshold() -> None:
    p = np.array([[0, 0], [0.05, 0], [0.1, 0], [0.3, 0], [0.35, 0], [1.0, 0]], dtype=float)
    b = cluster_bounds(p, 0.114)
    assert b.tolist() == [[0, 3], [3, 5], [5, 6]]


def test_lmeds_ignores_30_percent_outliers_where_least_squares_fails() -> None:
    rng = np.random.default_rng(1)
    pts, u = _line(40, rng)
    bad = rng.choice(40, 12, replace=False)
    pts[bad] += rng.normal(0, 0.15, (12, 2))
    pid = np.zeros(40, dtype=int)
    c, d, inl, _ = batched_lmeds(pts, pid, np.array([0]), np.array([40]), rng, 60, 2.5,
                                 np.array([0.003]))
    ang_err = np.degrees(np.arccos(min(1.0, abs(float(d[0] @ u)))))
    assert ang_err < 1.0
    assert not inl[bad].any() or inl[bad].mean() < 0.2
    # plain least squares (TLS on everything) is pulled off by the outliers
    cc = pts - pts.mean(axis=0)
    w, v = np.linalg.eigh(cc.T @ cc)
    ls_err = np.degrees(np.arccos(min(1.0, abs(float(v[:, 1] @ u)))))
    assert ls_err > 3 * ang_err


def test_bent_cluster_is_split_into_front_and_side() -> None:
    rng = np.random.default_rng(2)
    front = np.stack([np.full(12, 2.0), np.linspace(-0.07, 0.07, 12)], axis=1)
    side = np.stack([np.linspace(2.0, 2.14, 10)[1:], np.full(9, 0.07)], axis=1)
    pts = np.vstack([front, side]) + rng.normal(0, 0.002, (21, 2))
    cfg = LaserConfig()
    segs = segment_scan(pts, np.full(len(pts), 0.003), 0.114, cfg, rng)
    lengths = sorted(round(s.length, 2) for s in segs)
    assert len(segs) == 2, lengths
    assert abs(lengths[1] - 0.14) < 0.02 and 0.09 < lengths[0] < 0.15
    dirs = [abs(s.direction[1]) for s in segs]
    assert max(dirs) > 0.95 and min(dirs) < 0.2  # one along y (front), one along x (side)


def test_straight_noisy_cluster_is_not_split() -> None:
    rng = np.random.default_rng(3)
    pts, _ = _line(30, rng, noise=0.008)
    segs = segment_scan(pts, np.full(30, 0.01), 0.114, LaserConfig(), rng)
    assert len(segs) == 1
    assert segs[0].n >= 27


def _outer_block_1scan(seed: int) -> np.ndarray:
    """An outer face block (10 cm, 8 beams at 3 m) and 4 beams on its side, one scan (1 cm)."""
    rng = np.random.default_rng(seed)
    front = np.stack([np.full(8, 3.0), np.linspace(-0.05, 0.05, 8)], axis=1)
    side = np.stack([np.linspace(3.0, 3.12, 5)[1:], np.full(4, 0.05)], axis=1)
    return np.vstack([front, side]) + rng.normal(0, 0.01, (12, 2))


def test_single_scan_face_and_side_split_while_straight_faces_stay_whole() -> None:
    # the split's noise guard is a χ² test at the points' σ: a fixed "RMS > 2σ" guard (the
    # χ² quantile 1 − 1e-7 for 12 points) kept face and side together in most single scans
    sigma = np.full(12, 0.01)

    def splits(cfg: LaserConfig, make) -> int:
        return sum(len(segment_scan(make(s), sigma, 0.114, cfg, np.random.default_rng(s))) >= 2
                   for s in range(100))

    def straight(s: int) -> np.ndarray:
        line = np.stack([np.full(12, 3.0), np.linspace(-0.07, 0.07, 12)], axis=1)
        return line + np.random.default_rng(s).normal(0, 0.01, (12, 2))

    cfg = LaserConfig()
    strict = cfg.with_(split_noise_p=1 - 1e-7)
    n_default = splits(cfg, _outer_block_1scan)
    assert n_default >= 85
    assert splits(strict, _outer_block_1scan) <= n_default - 25
    assert splits(cfg, straight) <= 2


def test_chi2_table_gives_scipys_quantiles_for_any_dof() -> None:
    from scipy.stats import chi2

    from services.laser.segments import chi2_quantile

    dof = np.array([-3, 0, 1, 2, 7, 500, 1023, 1024, 5000])
    for p in (0.5, 0.9, 0.999):
        assert np.array_equal(chi2_quantile(p, dof), chi2.ppf(p, np.maximum(dof, 1)))
    assert float(chi2_quantile(0.9, 10)) == chi2.ppf(0.9, 10)


def _yawed_block(seed: int, n_face: int, n_side: int) -> np.ndarray:
    """A yawed outer block at 2 m, one scan (1 cm noise): face beams and side beams."""
    face = np.stack([np.full(n_face, 2.0), np.linspace(-0.05, 0.05, n_face)], axis=1)
    side = np.stack([np.linspace(2.0, 2.0 + 0.025 * n_side, n_side + 1)[1:],
                     np.full(n_side, 0.05)], axis=1)
    noise = np.random.default_rng(seed).normal(0, 0.01, (n_face + n_side, 2))
    return np.vstack([face, side]) + noise


def test_corner_with_a_long_side_leg_is_split_not_trimmed() -> None:
    """The side leaves the face's LMedS line as an outlier run at the cluster end; a run
    longer than the mixed pixels an edge makes is kept and cut off at the corner (χ²
    corner test), so the face segment keeps its length and its direction. With 5 + 5
    beams the previous trimming + gain-only split kept the face in 90 of 200 scans."""

    def faces_ok(n_face: int, n_side: int) -> int:
        ok = 0
        sigma = np.full(n_face + n_side, 0.01)
        for s in range(200):
            segs = segment_scan(_yawed_block(s, n_face, n_side), sigma, 0.114, LaserConfig(),
                                np.random.default_rng(s))
            front = [g for g in segs if abs(g.direction[1]) > np.cos(np.deg2rad(30))]
            ok += len(front) == 1 and 0.06 < front[0].length < 0.12
        return ok

    assert faces_ok(5, 5) >= 115
    assert faces_ok(10, 4) >= 160


def test_one_or_two_side_beams_leave_the_face_segment() -> None:
    """A block's side seen by 1–2 beams cannot be split off (the split needs ≥ 3 points a
    side) and sits inside the small-sample LMedS scale, so it tilted and lengthened the face
    segment until the triplet search dropped it. The χ²(k) end test at the points' σ trims
    them; a straight face loses its edge points only at about the test's level."""

    def faces_ok(cfg: LaserConfig, n_face: int, n_side: int) -> int:
        ok = 0
        for s in range(300):
            pts = _yawed_block(s, n_face, n_side)
            segs = segment_scan(pts, np.full(len(pts), 0.01), 0.114, cfg,
                                np.random.default_rng(s))
            front = [g for g in segs if abs(g.direction[1]) > np.cos(np.deg2rad(20))]
            ok += len(front) == 1 and 0.06 < front[0].length < 0.115
        return ok

    cfg = LaserConfig()
    off = cfg.with_(end_trim_p=None)
    assert faces_ok(cfg, 8, 2) >= faces_ok(off, 8, 2) + 10
    assert faces_ok(cfg, 6, 2) >= faces_ok(off, 6, 2) + 5

    lost2 = 0
    for s in range(1000):
        rng = np.random.default_rng(s)
        line = np.stack([np.full(8, 3.0), np.linspace(-0.05, 0.05, 8)], axis=1)
        segs = segment_scan(line + rng.normal(0, 0.01, (8, 2)), np.full(8, 0.01), 0.114, cfg,
                            rng)
        lost2 += 8 - max((g.n for g in segs), default=0) >= 2
    assert lost2 <= 50  # ≤ 5 % of straight 8-beam faces lose two or more points
