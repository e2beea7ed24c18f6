"""The session-6 fast paths (issue #3 speed target) against the code they replaced, kept
here as references: each must give *the same bits* (the benchmark's answers are compared
byte for byte), not merely close values."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from scipy.optimize import leastsq

from forksight.uncertainty import polar_to_cartesian_cov
from services.laser.candidates import find_triplets
from services.laser.config import LaserConfig
from services.laser.covariance import _cond_ok
from services.laser.matching import (
    _EdgeRange,
    _facing,
    _lm,
    edge_hits,
    first_hits,
    first_hits_sets,
    match,
    ray_cast_model,
)
from services.laser.model import pallet_model
from services.laser.preprocess import prepare
from services.laser.segments import (
    _end_trims,
    _lam_dir,
    _layout,
    _row_median,
    batched_lmeds,
    chi2_quantile,
)
from services.laser.silhouette import corner_bearing_pose, corner_points, observe

sys.path.insert(0, str(Path(__file__).parent))
from helpers import PROFILE, model_scan, scan_from_ranges  # noqa: E402

MDL = pallet_model(PROFILE)
POSE = np.array([2.5, 0.3, 0.3])


def _triplets_reference(sa, profile, cfg) -> np.ndarray:
    """find_triplets as it was: every (outer, mid, outer) combination tested at once."""
    y = np.asarray(profile.column_centers_y, dtype=float)
    w = np.asarray(profile.column_widths, dtype=float)
    tol = profile.tolerance
    C, U, L, N, sp = sa["C"], sa["U"], sa["L"], sa["N"], sa["spacing"]
    ok = N >= cfg.min_segment_points
    from services.laser.candidates import length_compatible

    fits = {float(v): ok & length_compatible(L, sp, v, tol.block_width, cfg.length_slack,
                                             cfg.edge_beams_lost) for v in set(w.tolist())}
    oi = np.nonzero(fits[float(w[0])] | fits[float(w[2])])[0]
    mi = np.nonzero(fits[float(w[1])])[0]
    if oi.size < 2 or mi.size < 1:
        return np.zeros((0, 3), dtype=int)
    slack = tol.spacing + cfg.spacing_slack
    a, m, b = (v.ravel() for v in np.meshgrid(oi, mi, oi, indexing="ij"))
    sel = a != b
    a, m, b = a[sel], m[sel], b[sel]
    dam = np.linalg.norm(C[m] - C[a], axis=1)
    dmb = np.linalg.norm(C[b] - C[m], axis=1)
    sel = (np.abs(dam - (y[1] - y[0])) <= slack + 0.5 * (sp[a] + sp[m])) & \
        (np.abs(dmb - (y[2] - y[1])) <= slack + 0.5 * (sp[m] + sp[b]))
    a, m, b = a[sel], m[sel], b[sel]
    if a.size == 0:
        return np.zeros((0, 3), dtype=int)
    v1, v2 = C[m] - C[a], C[b] - C[m]
    ang = np.abs(np.arctan2(v1[:, 0] * v2[:, 1] - v1[:, 1] * v2[:, 0], (v1 * v2).sum(axis=1)))
    face = C[b] - C[a]
    face /= np.linalg.norm(face, axis=1)[:, None]
    base = np.deg2rad(cfg.segment_direction_tol_deg)
    cap = np.deg2rad(max(cfg.segment_direction_max_deg, cfg.segment_direction_tol_deg))
    cos_k = np.cos(np.minimum(np.maximum(base, cfg.segment_direction_k * sa["dir_sigma"]), cap))
    along = np.minimum.reduce([np.abs(U[k, 0] * face[:, 0] + U[k, 1] * face[:, 1]) - cos_k[k]
                               for k in (a, m, b)])
    ccw = (C[a, 0] * C[b, 1] - C[a, 1] * C[b, 0]) > 0
    sel = (ang <= np.deg2rad(tol.angle_deg)) & (along >= 0.0) & ccw
    return np.stack([a[sel], m[sel], b[sel]], axis=1)


def _random_segments(rng: np.random.Generator, k: int) -> dict[str, np.ndarray]:
    """Segment arrays of a face-like row of blocks plus random clutter segments."""
    y = np.concatenate([np.array([-0.3525, 0.0, 0.3525]) + rng.normal(0, 0.01, 3),
                        rng.uniform(-1.5, 1.5, k)])
    x = np.concatenate([np.full(3, rng.uniform(1.5, 4.0)), rng.uniform(1.0, 5.0, k)])
    C = np.stack([x, y], axis=1)
    th = np.concatenate([np.full(3, np.pi / 2), rng.uniform(-np.pi, np.pi, k)]) + \
        rng.normal(0, 0.05, 3 + k)
    U = np.stack([np.cos(th), np.sin(th)], axis=1)
    L = np.concatenate([[0.10, 0.145, 0.10], rng.uniform(0.05, 0.2, k)])
    N = rng.integers(3, 12, 3 + k)
    sp = rng.uniform(0.005, 0.03, 3 + k)
    return {"C": C, "U": U, "L": L, "N": N, "spacing": sp, "cos_inc": np.ones(3 + k),
            "dir_sigma": rng.uniform(0.0, 0.3, 3 + k)}


def test_pairwise_triplet_search_equals_all_combinations() -> None:
    rng = np.random.default_rng(4)
    found = 0
    for cfg in (LaserConfig(), LaserConfig().with_(spacing_slack=0.1)):
        for _ in range(40):
            sa = _random_segments(rng, int(rng.integers(3, 40)))
            got, ref = find_triplets(sa, PROFILE, cfg), _triplets_reference(sa, PROFILE, cfg)
            assert got.shape == ref.shape and np.array_equal(got, ref)
            found += len(got)
    assert found > 40  # many triplets compared, not only empty answers


def _lmeds_reference(P, pid, off, n, rng, n_pairs, k, floor, refits):
    """batched_lmeds as it was: (M, pairs) planes transposed, six bincounts per pass."""
    K = len(n)
    u1, u2 = rng.random((K, n_pairs)), rng.random((K, n_pairs))
    i = np.minimum((u1 * n[:, None]).astype(int), n[:, None] - 1)
    j = (i + 1 + np.minimum((u2 * (n[:, None] - 1)).astype(int), n[:, None] - 2)) % n[:, None]
    Px, Py = P[:, 0], P[:, 1]
    ia, ib = off[:, None] + i, off[:, None] + j
    ax, ay = Px[ia], Py[ia]
    dx, dy = Px[ib] - ax, Py[ib] - ay
    ln = np.hypot(dx, dy)
    lc = np.maximum(ln, 1e-12)
    nx, ny = -dy / lc, dx / lc
    res = ((Px[:, None] - ax[pid]) * nx[pid] + (Py[:, None] - ay[pid]) * ny[pid]).T
    r2 = res * res
    np.minimum(r2, 1.0, out=r2)
    np.copyto(r2, 1.0, where=(ln <= 1e-9)[pid].T)
    r2 += 2.0 * pid
    r2.sort(axis=1)
    a_med, b_med = off + (n - 1) // 2, off + n // 2
    p2 = 2.0 * pid[a_med]
    med = 0.5 * ((r2[:, a_med] - p2) + (r2[:, b_med] - p2)).T
    best = np.argmin(med, axis=1)
    mb = med[np.arange(K), best]
    scale = 1.4826 * (1.0 + 5.0 / np.maximum(n - 2, 1)) * np.sqrt(np.maximum(mb, 0.0))
    scale = np.maximum(scale, floor)
    inl = np.abs(res[best[pid], np.arange(len(pid))]) <= k * scale[pid]
    inl |= (np.bincount(pid, weights=inl, minlength=K) < 2)[pid]
    x, y = P[:, 0] - P[off[pid], 0], P[:, 1] - P[off[pid], 1]
    for it in range(refits + 1):
        w = inl.astype(float)
        sums = tuple(np.bincount(pid, weights=w * v, minlength=K)
                     for v in (np.ones_like(x), x, y, x * x, x * y, y * y))
        _, ang = _lam_dir(*sums)
        c = np.stack([sums[1], sums[2]], axis=1) / np.maximum(sums[0], 1)[:, None]
        if it == refits:
            break
        r = (x - c[pid, 0]) * -np.sin(ang)[pid] + (y - c[pid, 1]) * np.cos(ang)[pid]
        new = np.abs(r) <= k * scale[pid]
        keep = np.bincount(pid, weights=new, minlength=K) >= 2
        inl = np.where(keep[pid], new, inl)
    return c + P[off], np.stack([np.cos(ang), np.sin(ang)], axis=1), inl, scale


def _pieces(rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """Bent and straight noisy point pieces laid out contiguously."""
    n = rng.integers(3, 25, int(rng.integers(1, 20)))
    starts = np.concatenate([[0], np.cumsum(n)[:-1]])
    n_, off, pid, gidx, pos = _layout(starts, starts + n)
    t = pos / np.maximum(n_[pid] - 1, 1)
    bend = np.where(t > 0.7, (t - 0.7) * rng.uniform(0, 2, n.size)[pid], 0.0)
    P = np.stack([rng.uniform(1, 5, n.size)[pid] + bend, rng.uniform(-2, 2, n.size)[pid]
                  + 0.15 * t], axis=1) + rng.normal(0, 0.01, (pid.size, 2))
    return P, pid, off, n_, pos


def test_batched_lmeds_equals_the_transposed_six_bincount_version() -> None:
    rng = np.random.default_rng(8)
    for refits in (0, 1, 2):
        for _ in range(25):
            P, pid, off, n, _ = _pieces(rng)
            floor = np.full(n.size, 0.01)
            seed = int(rng.integers(1 << 30))
            got = batched_lmeds(P, pid, off, n, np.random.default_rng(seed), 40, 2.5, floor,
                                refits)
            ref = _lmeds_reference(P, pid, off, n, np.random.default_rng(seed), 40, 2.5,
                                   floor, refits)
            for g, r in zip(got, ref, strict=True):
                assert np.array_equal(g, r)


def _end_trims_reference(pre, suf, one, off, n, floor, m, p):
    K = len(n)
    t0, t1 = np.zeros(K, dtype=int), np.zeros(K, dtype=int)
    best0, best1 = np.zeros(K), np.zeros(K)
    for k in (1, 2):
        ok = (n - k >= max(m, 3)) & np.isfinite(one)
        thr = chi2_quantile(p, k) * floor**2
        rest0 = _lam_dir(*suf[:, np.minimum(off + k, off + n - 1)])[0]
        rest1 = _lam_dir(*pre[:, np.maximum(off + n - 1 - k, off)])[0]
        g0, g1 = (one - rest0) / thr, (one - rest1) / thr
        for t, g, b in ((t0, g0, best0), (t1, g1, best1)):
            take = ok & (g > 1.0) & (g > b)
            t[take], b[take] = k, g[take]
    return t0, t1


def test_vectorised_end_trims_equal_the_per_k_loop() -> None:
    rng = np.random.default_rng(9)
    trimmed = 0
    for _ in range(60):
        P, pid, off, n, pos = _pieces(rng)
        if rng.random() < 0.5:  # one or two side beams off the line at a piece's end
            e = off + n - 1
            P[e, 0] += rng.uniform(0.02, 0.06, n.size)
        x, y = P[:, 0] - P[off[pid], 0], P[:, 1] - P[off[pid], 1]
        cs = np.cumsum(np.stack([np.ones_like(x), x, y, x * x, x * y, y * y]), axis=1)
        base = np.where(off > 0, cs[:, np.maximum(off - 1, 0)], 0.0)
        tot = cs[:, off + n - 1] - base
        one = _lam_dir(*tot)[0]
        pre = cs - base[:, pid]
        suf = tot[:, pid] - np.concatenate([np.zeros((6, 1)), pre[:, :-1]], axis=1)
        suf = np.where(pos > 0, suf, tot[:, pid])
        floor = np.full(n.size, 0.01)
        for p in (0.9, 0.99):
            got = _end_trims(pre, suf, one, off, n, floor, 3, p)
            ref = _end_trims_reference(pre, suf, one, off, n, floor, 3, p)
            assert np.array_equal(got[0], ref[0]) and np.array_equal(got[1], ref[1])
            trimmed += int((got[0] > 0).sum() + (got[1] > 0).sum())
    assert trimmed > 20


def test_row_median_is_numpys_median() -> None:
    rng = np.random.default_rng(2)
    for n in range(1, 40):
        a = rng.normal(size=(40, n)) ** 2
        assert np.array_equal(_row_median(a), np.median(a, axis=1))


def test_wear_shifted_casts_in_one_pass_equal_one_cast_each() -> None:
    rng = np.random.default_rng(6)
    sets = [MDL.shrunk_ends(0.01, 0.012), MDL.shrunk_ends(-0.005, -0.006), MDL.ends]
    hits = 0
    for _ in range(10):
        pose = np.array([rng.uniform(1.5, 4), rng.uniform(-0.6, 0.6), rng.uniform(-0.5, 0.5)])
        phi = np.linspace(-0.6, 0.6, 500)
        got = first_hits_sets(phi, pose, MDL, sets)
        for g, e in zip(got, sets, strict=True):
            ref = first_hits(phi, pose, MDL, ends=e)[0]
            assert np.array_equal(g, ref)
            hits += int((g >= 0).sum())
    assert hits > 1000


def test_stacked_facing_equals_three_products() -> None:
    rng = np.random.default_rng(7)
    for _ in range(50):
        pose = np.array([rng.uniform(-4, 4), rng.uniform(-4, 4), rng.uniform(-np.pi, np.pi)])
        for ends in (None, MDL.shrunk_ends(0.01, 0.01)):
            ev, A, B = _facing(pose, MDL, ends)
            c, s = np.cos(pose[2]), np.sin(pose[2])
            R = np.array([[c, -s], [s, c]])
            a_p, b_p = MDL.ends if ends is None else ends
            A0, B0 = a_p @ R.T + pose[:2], b_p @ R.T + pose[:2]
            ev0 = np.nonzero(((MDL.normal @ R.T) * (A0 + B0)).sum(axis=1) < 0)[0]
            assert np.array_equal(ev, ev0)
            assert np.array_equal(A, A0[ev0]) and np.array_equal(B, B0[ev0])


def test_all_hit_fast_path_of_edge_hits_is_the_masked_path() -> None:
    phi = np.linspace(-0.2, 0.4, 300)
    e = ray_cast_model(phi, POSE, MDL).edge
    hit = np.nonzero(e >= 0)[0]
    assert 0 < hit.size < phi.size
    full = edge_hits(phi, POSE, MDL, e)  # misses present: the masked path
    fast = edge_hits(phi[hit], POSE, MDL, e[hit])  # every beam hits
    for f in ("rho", "edge", "lam", "d_pose", "d_phi", "d_q", "edge_len"):
        assert np.array_equal(getattr(full, f)[hit], getattr(fast, f)), f


def _leastsq_reference(rho, phi, sd, e, start, anchor, sil):
    """_lm as it was: scipy's leastsq wrapper, (k, 3) Jacobian rows."""
    er = _EdgeRange(phi, MDL, e)
    p_sil = corner_points(MDL, sil.block, sil.sign)
    sd_sil, w = np.sqrt(sil.var), 1.0 / anchor

    def fun(x):
        pc, _ = corner_bearing_pose(x, p_sil)
        wrap = np.pi - np.mod(np.pi - (sil.phi_obs - pc), 2.0 * np.pi)
        return np.concatenate([(rho - er(x)[0]) / sd, wrap / sd_sil, (x - start) * w])

    def jac(x):
        _, Jc = corner_bearing_pose(x, p_sil)
        return np.vstack([-er(x)[1] / sd[:, None], -Jc / sd_sil[:, None], np.diag(w)])

    x, _, info, _, ier = leastsq(fun, start, Dfun=jac, full_output=True, ftol=1e-4,
                                 xtol=1e-4, gtol=1e-8, maxfev=30, factor=100.0,
                                 diag=1.0 / np.array([0.05, 0.05, 0.05]))
    return x, info["nfev"], ier


def test_direct_lmder_is_leastsq_bit_for_bit() -> None:
    rng = np.random.default_rng(12)
    with_sil = 0
    for _ in range(8):
        phi_all, rho_all, _ = model_scan(POSE, rng)
        h = ray_cast_model(phi_all, POSE, MDL)
        sel = np.nonzero(np.isfinite(h.rho) & (np.abs(rho_all - h.rho) < 0.05))[0]
        phi, rho, e = phi_all[sel], rho_all[sel], h.edge[sel]
        sd = np.full(sel.size, 0.01)
        start = POSE + rng.normal(0, [0.02, 0.02, 0.02])
        anchor = np.array([0.05, 0.05, 0.05])
        sil = observe(phi_all, rho_all, start, MDL, 0.05, np.deg2rad(0.1), np.deg2rad(0.05),
                      float(phi_all[1] - phi_all[0]))
        with_sil += len(sil) > 0
        x, nfev, ok = _lm(rho, phi, sd, e, start, MDL, anchor, sil, 1e-4)
        xr, nfev_r, ier = _leastsq_reference(rho, phi, sd, e, start, anchor, sil)
        assert ok and ier in (1, 2, 3, 4)
        assert np.array_equal(x, xr) and nfev == nfev_r
    assert with_sil >= 4  # silhouette residuals took part


def test_match_returns_the_all_beam_cast_only_at_its_pose() -> None:
    rng = np.random.default_rng(3)
    seen = 0
    for _ in range(6):
        phi, rho, _ = model_scan(POSE, rng)
        ok = np.abs(rho - 2.8) < 1.2
        sr, sp = np.full(ok.sum(), 0.01), np.full(ok.sum(), np.deg2rad(0.05))
        start = POSE + np.array([0.02, -0.02, np.deg2rad(2.0)])
        for iters in (1, 8):  # one iteration: the last cast was before the LM run
            m = match(rho[ok], phi[ok], sr, sp, start, MDL, 0.2, 3.5, iters, corner=0.01,
                      half_divergence=np.deg2rad(0.1), anchor=np.array([0.05, 0.05, 0.05]),
                      lm_tol=1e-4)
            if iters == 1:
                assert m.all_hits is None
                continue
            assert m.all_hits is not None
            ref = ray_cast_model(phi[ok], m.pose, MDL, pose_jac=False)
            for f in ("rho", "edge", "lam", "d_phi", "d_q", "edge_len"):
                assert np.array_equal(getattr(m.all_hits, f), getattr(ref, f), equal_nan=True)
            seen += 1
    assert seen == 6


def test_condition_gate_is_numpys_cond() -> None:
    rng = np.random.default_rng(1)
    for scale in (1.0, 1e-5, 1e-7, 0.0):
        for _ in range(20):
            A = rng.normal(size=(3, 3))
            H = A @ A.T
            H[2] *= scale
            H[:, 2] *= scale
            assert _cond_ok(H) == (not np.linalg.cond(H) > 1e12)


def test_prepared_scan_covariance_on_demand_is_eq_3_8() -> None:
    rng = np.random.default_rng(0)
    phi, rho, _ = model_scan(POSE, rng)
    prep = prepare([scan_from_ranges(rho)], LaserConfig())
    ref = polar_to_cartesian_cov(prep.rho, prep.phi, prep.sigma_rho, prep.sigma_phi)
    assert prep.cov.shape == (prep.rho.size, 2, 2) and np.array_equal(prep.cov, ref)
    assert not prep.all_phi.flags.writeable  # the cached bearings are shared: read-only
