"""Model ray casting, its analytic Jacobians, and the ICP-like LM match."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from forksight.uncertainty import numerical_jacobian
from services.laser.matching import edge_hits, match, ray_cast_model
from services.laser.model import pallet_model

sys.path.insert(0, str(Path(__file__).parent))
from helpers import PROFILE, model_scan  # noqa: E402

MDL = pallet_model(PROFILE)
POSE = np.array([2.5, 0.3, 0.3])


def _hits():
    phi = np.linspace(-0.2, 0.4, 300)
    h = ray_cast_model(phi, POSE, MDL)
    ok = np.nonzero(h.edge >= 0)[0][::5]
    return phi[ok], h.edge[ok], edge_hits(phi[ok], POSE, MDL, h.edge[ok])


def test_ray_cast_hits_front_face_at_expected_range() -> None:
    h = ray_cast_model(np.array([0.0]), np.array([2.0, 0.0, 0.0]), MDL)
    assert abs(h.rho[0] - 2.0) < 1e-12 and MDL.face[h.edge[0]]
    miss = ray_cast_model(np.array([1.2]), np.array([2.0, 0.0, 0.0]), MDL)
    assert not np.isfinite(miss.rho[0]) and miss.edge[0] == -1


def test_pose_jacobian_matches_numerical() -> None:
    phi, e, h = _hits()
    J = numerical_jacobian(lambda x: edge_hits(phi, x, MDL, e).rho, POSE)
    assert np.allclose(J, h.d_pose, atol=1e-6)


def test_bearing_jacobian_matches_numerical() -> None:
    phi, e, h = _hits()
    J = np.array([numerical_jacobian(lambda x, i=i: edge_hits(x, POSE, MDL, e[i:i + 1]).rho,
                                     phi[i:i + 1])[0, 0] for i in range(len(phi))])
    assert np.allclose(J, h.d_phi, atol=1e-6)


def test_tolerance_jacobian_matches_numerical() -> None:
    phi, e, h = _hits()

    def f(q):
        return edge_hits(phi, POSE, replace(MDL, blocks=q.reshape(-1, 4)), e).rho

    J = numerical_jacobian(f, MDL.blocks.ravel())
    blk = MDL.block[e]
    Ja = np.zeros_like(J)
    for i in range(len(e)):
        Ja[i, 4 * blk[i]:4 * blk[i] + 4] = h.d_q[i]
    assert np.allclose(J, Ja, atol=1e-6)


def test_match_converges_from_a_perturbed_candidate() -> None:
    rng = np.random.default_rng(0)
    for _ in range(5):
        phi, rho, _ = model_scan(POSE, rng)
        ok = np.abs(rho - 2.8) < 1.2
        sr = np.full(ok.sum(), 0.01)
        sp = np.full(ok.sum(), np.deg2rad(0.05))
        start = POSE + np.array([0.03, -0.03, np.deg2rad(4.0)])
        m = match(rho[ok], phi[ok], sr, sp, start, MDL, 0.2, 3.5, 8)
        assert m.success and m.coupled.size > 40
        assert np.hypot(*(m.pose[:2] - POSE[:2])) < 0.015
        assert abs(m.pose[2] - POSE[2]) < np.deg2rad(1.0)


def test_footprint_variance_is_slope_times_divergence_on_a_face_and_inf_off_the_model(
) -> None:
    from services.laser.matching import cast_with_footprint, first_hits

    half = np.radians(0.1)
    phi = np.linspace(-0.2, 0.4, 400)
    h, fpv = cast_with_footprint(phi, POSE, MDL, half)
    lam = np.nan_to_num(h.lam, nan=-1.0)
    same = (first_hits(phi - half, POSE, MDL)[0] == h.edge) & \
        (first_hits(phi + half, POSE, MDL)[0] == h.edge)
    inner = np.isfinite(h.rho) & (lam > 0.2) & (lam < 0.8) & same  # the cone on one face
    assert inner.sum() > 20
    # on a plane the spread over the cone is |∂ρ/∂φ| · divergence (to first order)
    expect = (h.d_phi[inner] * 2 * half) ** 2 / 12.0
    assert np.allclose(fpv[inner], expect, rtol=0.05, atol=1e-10)
    # beams whose cone leaves the model (silhouettes) cannot be weighted: inf
    miss = ~np.isfinite(h.rho)
    assert np.all(~np.isfinite(fpv[miss]))
    assert (~np.isfinite(fpv[np.isfinite(h.rho)])).any()  # some silhouette beams on the model


def test_footprint_half_width_adds_bearing_noise_at_equal_variance() -> None:
    from services.laser.config import LaserConfig
    from services.laser.identifier import footprint_half

    cfg = LaserConfig()
    h = np.deg2rad(cfg.beam_divergence_deg) / 2
    s = np.array([0.0, np.deg2rad(0.05), np.deg2rad(0.05) / np.sqrt(5)])
    he = footprint_half(cfg, s)
    # uniform cone variance h²/3 plus bearing variance σ²: same variance as ±he uniform
    assert np.allclose(he**2 / 3.0, h**2 / 3.0 + s**2)
    assert footprint_half(cfg.with_(footprint_bearing=False), s) == h


def test_footprint_variance_on_a_plane_is_the_linear_bearing_term() -> None:
    """On a face seen obliquely the spread of the model ranges over ±half is |∂ρ/∂φ|·2·half,
    so the footprint variance equals (∂ρ/∂φ)² half²/3 (uniform over the cone)."""
    from services.laser.matching import cast_with_footprint

    phi = np.array([0.0, 0.004])  # the centre block's face
    pose = np.array([2.5, 0.0, 0.5])
    half = np.array([0.002, 0.003])
    h, fpv = cast_with_footprint(phi, pose, MDL, half)
    assert np.all(np.isfinite(fpv))
    assert np.allclose(fpv, (h.d_phi * half) ** 2 / 3.0, rtol=0.02)


def test_anchor_stops_lm_drifting_along_a_frontal_face() -> None:
    """Only the three front faces (collinear segments) seen: no range observes a shift
    along them. Without the anchor LM has wandered up to metres; with it the match stays
    where the points put it."""
    pose = np.array([3.0, 0.0, 0.0])
    drift = {}
    for name, anchor in (("off", None), ("on", np.array([0.05, 0.05, 0.05]))):
        dys = []
        for k in range(10):
            phi, rho, _ = model_scan(pose, np.random.default_rng(k))
            ok = np.abs(rho - 3.05) < 0.1  # the fork face of the three blocks only
            sr, sp = np.full(ok.sum(), 0.01), np.full(ok.sum(), np.deg2rad(0.05))
            m = match(rho[ok], phi[ok], sr, sp, pose + [0.0, 0.01, 0.0], MDL, 0.2, 3.5, 8,
                      corner=0.01, anchor=anchor)
            dys.append(abs(m.pose[1] - pose[1]))
        drift[name] = max(dys)
    assert drift["on"] < 0.02
    assert drift["off"] > 0.2  # the failure the anchor is for (remove it and this fails)
