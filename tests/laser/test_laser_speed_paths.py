"""The fast paths of the identifier (issue #3 speed target) against their references: the
pallet-frame LM evaluation and lean hit paths, the all-at-once silhouette search, the
settled-association ICP stop and the working-distance pre-gate."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from forksight.uncertainty import numerical_jacobian
from services.laser.matching import _EdgeRange, edge_hits, match, ray_cast_model
from services.laser.model import pallet_model
from services.laser.silhouette import (
    EMPTY,
    Silhouettes,
    block_ranges,
    corner_bearing,
    front_block_ranges,
    observe,
)

sys.path.insert(0, str(Path(__file__).parent))
from helpers import PROFILE, model_scan  # noqa: E402

MDL = pallet_model(PROFILE)
POSE = np.array([2.5, 0.3, 0.3])


def _hits() -> tuple[np.ndarray, np.ndarray]:
    phi = np.linspace(-0.2, 0.4, 300)
    h = ray_cast_model(phi, POSE, MDL)
    ok = np.nonzero(h.edge >= 0)[0][::3]
    return phi[ok], h.edge[ok]


def test_lm_evaluation_matches_edge_hits_and_its_jacobian_is_the_numerical_one() -> None:
    phi, e = _hits()
    er = _EdgeRange(phi, MDL, e)
    for pose in (POSE, POSE + np.array([0.02, -0.03, 0.05])):
        rho, J = er(pose)
        h = edge_hits(phi, pose, MDL, e)
        assert np.allclose(rho, h.rho, atol=1e-12)
        assert np.allclose(J, h.d_pose, atol=1e-9)
        Jn = numerical_jacobian(lambda x: er(x)[0], pose)
        assert np.allclose(J, Jn, atol=1e-6)


def test_hits_without_pose_jacobian_are_the_same_hits() -> None:
    phi, e = _hits()
    full = edge_hits(phi, POSE, MDL, e)
    lean = edge_hits(phi, POSE, MDL, e, pose_jac=False)
    assert lean.d_pose.shape == (phi.size, 0)
    for f in ("rho", "edge", "lam", "d_phi", "d_q", "edge_len"):
        assert np.array_equal(getattr(full, f), getattr(lean, f), equal_nan=True), f


def test_front_block_ranges_are_each_rows_own_column_of_block_ranges() -> None:
    rng = np.random.default_rng(3)
    ncol = MDL.n_columns
    for _ in range(5):
        pose = np.array([rng.uniform(1.5, 4.0), rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5)])
        phi = rng.uniform(-0.4, 0.4, (ncol, 12))
        got = front_block_ranges(phi, pose, MDL, 0.03)
        ref = block_ranges(phi.ravel(), pose, MDL, np.arange(ncol), 0.03)
        ref = ref[np.arange(phi.size), np.repeat(np.arange(ncol), 12)].reshape(phi.shape)
        assert np.array_equal(got, ref)
        assert np.isfinite(got).any()


def _observe_reference(all_phi, all_rho, pose, model, tol, half_cone, sigma_phi, increment,
                       window=4, jump=0.10) -> Silhouettes:
    """The per-block, per-side loop the vectorised ``observe`` replaced (commit c0ac5d8)."""
    ncol = model.n_columns
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=float)
    nb = all_phi.size
    blocks = np.arange(ncol)
    phis = corner_bearing(pose, model, np.repeat(blocks, 4), np.tile(corners, (ncol, 1)))[0]
    phis = phis.reshape(ncol, 4)
    kk = np.stack([phis.argmin(axis=1), phis.argmax(axis=1)], axis=1)
    steps = np.array([-1, 1])
    cen = np.searchsorted(all_phi, phis[blocks[:, None], kk])
    offs = np.arange(-window - 1, window + 1)
    idx = np.clip(cen[..., None] + offs, 0, nb - 1)
    r_all = block_ranges(all_phi[idx.ravel()], pose, model, blocks, 0.03)
    r_b = r_all[np.arange(idx.size), np.repeat(blocks, 2 * offs.size)].reshape(idx.shape)
    meas = all_rho[idx]
    with np.errstate(invalid="ignore"):
        on = np.isfinite(r_b) & (np.abs(meas - r_b) <= tol)
    out_phi, out_blk, out_sign = [], [], []
    for b in blocks:
        for t in range(2):
            o = on[b, t]
            if not o.any():
                continue
            step = steps[t]
            j = int(np.nonzero(o)[0].max() if step > 0 else np.nonzero(o)[0].min())
            jo = j + step
            if jo < 0 or jo >= o.size or o[jo] or idx[b, t, jo] == idx[b, t, j]:
                continue
            mo = meas[b, t, jo]
            if np.isfinite(mo) and mo < r_b[b, t, j] + jump:
                continue
            out_phi.append(0.5 * (all_phi[idx[b, t, j]] + all_phi[idx[b, t, jo]]))
            out_blk.append(int(b))
            out_sign.append(corners[kk[b, t]])
    if not out_phi:
        return EMPTY
    var = np.full(len(out_phi), (increment + 2.0 * half_cone) ** 2 / 12.0 + sigma_phi**2)
    return Silhouettes(np.array(out_phi), var, np.array(out_blk, dtype=int),
                       np.array(out_sign).reshape(-1, 2))


def test_vectorised_silhouette_search_equals_the_reference_loop() -> None:
    rng = np.random.default_rng(11)
    found = 0
    for k in range(12):
        pose = np.array([rng.uniform(1.5, 4.0), rng.uniform(-0.5, 0.5),
                         np.deg2rad(rng.uniform(-30, 30))])
        phi, rho, _ = model_scan(pose, rng)
        if k % 3 == 0:  # dropouts and an occluder in front of one block edge
            rho[rng.integers(0, rho.size, 40)] = np.nan
        est = pose + rng.normal(0.0, [0.01, 0.01, 0.005])
        args = (phi, rho, est, MDL, 0.05, np.deg2rad(0.1), np.deg2rad(0.05),
                float(phi[1] - phi[0]))
        got, ref = observe(*args), _observe_reference(*args)
        assert len(got) == len(ref)
        for f in ("phi_obs", "var", "block", "sign"):
            assert np.array_equal(getattr(got, f), getattr(ref, f)), f
        found += len(got)
    assert found > 20  # the comparison saw many steps, not only empty answers


def test_settled_icp_stop_stays_within_a_fraction_of_sigma_and_saves_lm_runs() -> None:
    rng = np.random.default_rng(5)
    runs = {0: 0, 1: 0}
    for _ in range(8):
        phi, rho, _ = model_scan(POSE, rng)
        ok = np.abs(rho - 2.8) < 1.2
        sr = np.full(ok.sum(), 0.01)
        sp = np.full(ok.sum(), np.deg2rad(0.05))
        start = POSE + np.array([0.03, -0.03, np.deg2rad(4.0)])
        res = {}
        for settle in (0, 1):
            calls = []
            m = match(rho[ok], phi[ok], sr, sp, start, MDL, 0.2, 3.5, 8, corner=0.01,
                      anchor=np.array([0.05, 0.05, 0.05]), lm_tol=1e-4, settle=settle,
                      silhouettes=lambda p, c=calls: c.append(1) or EMPTY)
            runs[settle] += len(calls)
            res[settle] = m
            assert m.success and m.coupled.size > 40
        # the pose moves by far less than its noise (σ ≈ 1-2 mm, 1 mrad here)
        d = res[1].pose - res[0].pose
        assert np.hypot(d[0], d[1]) < 1.5e-3 and abs(d[2]) < 1e-3
    assert runs[1] <= runs[0]


def test_candidate_beyond_working_distance_is_rejected_without_matching(monkeypatch) -> None:
    import services.laser.identifier as ident
    from services.laser.candidates import Candidate
    from services.laser.config import LaserConfig
    from services.laser.preprocess import PreparedScan

    cfg = LaserConfig()
    far = cfg.max_distance + cfg.max_refine_shift + 0.05
    pts = np.stack([np.full(40, far + 0.1), np.linspace(-0.3, 0.3, 40)], axis=1)
    rho, phi = np.hypot(pts[:, 0], pts[:, 1]), np.arctan2(pts[:, 1], pts[:, 0])
    n = rho.size
    prep = PreparedScan(rho, phi, pts, np.zeros((n, 2, 2)), np.full(n, 0.01),
                        np.full(n, 1e-3), np.arange(n), phi, rho, float(phi[1] - phi[0]), 1)

    def boom(*a, **k):
        raise AssertionError("matched a candidate that cannot be accepted")

    monkeypatch.setattr(ident, "match", boom)
    d = ident.evaluate_candidate(prep, Candidate(np.array([far, 0.0, 0.0]), (0, 1, 2),
                                                 np.arange(n)), PROFILE, MDL, cfg)
    assert not d.accepted and d.reasons == ["beyond working distance"]
