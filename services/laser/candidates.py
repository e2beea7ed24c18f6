"""Global search (thesis §3.3.1, Fig. 3.43–3.45): block-sized segments, triplets that look
like the fork face, refinement on the merged face, and the frontal check."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forksight.errors import InputError
from forksight.geometry import wrap_angle
from forksight.profiles import PalletProfile

from .config import LaserConfig
from .segments import Segment, lmeds_line


@dataclass
class Candidate:
    pose: np.ndarray  # [x, y, θ] of the face centre in the laser frame
    segments: tuple[int, int, int]  # indices of the three face segments
    members: np.ndarray  # point indices of the merged face


def _face_columns(profile: PalletProfile) -> tuple[np.ndarray, np.ndarray]:
    y = np.asarray(profile.column_centers_y, dtype=float)
    w = np.asarray(profile.column_widths, dtype=float)
    if y.size != 3:
        raise InputError(f"pallet profile '{profile.name}': the laser identifier needs 3 face "
                         f"block columns, the profile has {y.size}")
    return y, w


def segment_arrays(segs: list[Segment], increment: float) -> dict[str, np.ndarray]:
    """Centres, directions, lengths and the beam spacing along each segment's surface."""
    C = np.array([s.centre for s in segs]).reshape(-1, 2)
    U = np.array([s.direction for s in segs]).reshape(-1, 2)
    d = np.array([s.p1 - s.p0 for s in segs]).reshape(-1, 2)
    L = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])  # Segment.length, all at once
    N = np.array([s.members.size for s in segs])
    r = np.hypot(C[:, 0], C[:, 1])
    beam = C / np.maximum(r, 1e-9)[:, None]
    cos_inc = np.abs(beam[:, 0] * U[:, 1] - beam[:, 1] * U[:, 0])  # |beam · normal|
    spacing = r * increment / np.maximum(cos_inc, 0.1)
    return {"C": C, "U": U, "L": L, "N": N, "spacing": spacing, "cos_inc": cos_inc}


def length_compatible(L: np.ndarray, spacing: np.ndarray, width: float, tol: float,
                      slack: float, lost: float = 1.0) -> np.ndarray:
    """Measured length ≤ true width ≤ measured + 2 (1 + lost) beam spacings: at each end
    the edge falls between two beams, and ``lost`` more beams may be mixed pixels that the
    segment fit left out; true width within the profile tolerance (thesis: 14.5 ± 1 cm)."""
    return (L <= width + tol + slack) & (L + 2.0 * (1.0 + lost) * spacing >= width - tol - slack)


def find_triplets(sa: dict[str, np.ndarray], profile: PalletProfile,
                  cfg: LaserConfig) -> np.ndarray:
    """(T, 3) segment indices (col 0, centre, col 2) of face-like triplets: centres 35 ± 2 cm
    apart and aligned within 8° (thesis), segments along the face, lengths per column."""
    y, w = _face_columns(profile)
    tol = profile.tolerance
    C, U, L, N, sp = sa["C"], sa["U"], sa["L"], sa["N"], sa["spacing"]
    ok = N >= cfg.min_segment_points
    lost = cfg.edge_beams_lost
    fits = {float(v): ok & length_compatible(L, sp, v, tol.block_width, cfg.length_slack,
                                             lost) for v in set(w.tolist())}  # EPAL: 2 widths
    outer = fits[float(w[0])] | fits[float(w[2])]
    mid = fits[float(w[1])]
    oi, mi = np.nonzero(outer)[0], np.nonzero(mid)[0]
    if oi.size < 2 or mi.size < 1:
        return np.zeros((0, 3), dtype=int)
    s_lo, s_hi = y[1] - y[0], y[2] - y[1]
    slack = tol.spacing + cfg.spacing_slack
    # all (outer a, mid m, outer b) combinations at once
    a, m, b = np.meshgrid(oi, mi, oi, indexing="ij")
    a, m, b = a.ravel(), m.ravel(), b.ravel()
    sel = a != b
    a, m, b = a[sel], m[sel], b[sel]
    dam = np.linalg.norm(C[m] - C[a], axis=1)
    dmb = np.linalg.norm(C[b] - C[m], axis=1)
    allow = 0.5 * (sp[a] + sp[m]), 0.5 * (sp[m] + sp[b])
    sel = (np.abs(dam - s_lo) <= slack + allow[0]) & (np.abs(dmb - s_hi) <= slack + allow[1])
    a, m, b = a[sel], m[sel], b[sel]
    if a.size == 0:
        return np.zeros((0, 3), dtype=int)
    v1, v2 = C[m] - C[a], C[b] - C[m]
    ang = np.abs(np.arctan2(v1[:, 0] * v2[:, 1] - v1[:, 1] * v2[:, 0], (v1 * v2).sum(axis=1)))
    face = C[b] - C[a]
    face /= np.linalg.norm(face, axis=1)[:, None]
    dir_tol = np.cos(np.deg2rad(cfg.segment_direction_tol_deg))
    along = np.minimum.reduce([np.abs((U[k] * face).sum(axis=1)) for k in (a, m, b)])
    # a must be column 0: with x into the pallet, column y grows with the scan bearing
    ccw = (C[a, 0] * C[b, 1] - C[a, 1] * C[b, 0]) > 0
    sel = (ang <= np.deg2rad(tol.angle_deg)) & (along >= dir_tol) & ccw
    return np.stack([a[sel], m[sel], b[sel]], axis=1)


def refine_face(points: np.ndarray, segs: list[Segment], trip: np.ndarray,
                profile: PalletProfile, cfg: LaserConfig, floor: float,
                rng: np.random.Generator) -> Candidate | None:
    """Refit the merged three-block face (Fig. 3.44): the long lever arm steadies θ."""
    y, _ = _face_columns(profile)
    members = np.concatenate([segs[k].members for k in trip])
    c, u, inl, _ = lmeds_line(points[members], rng, cfg.lmeds_pairs, cfg.lmeds_inlier_k, floor)
    nrm = np.array([u[1], -u[0]])
    if nrm @ c < 0:  # x axis of the pallet points away from the scanner, into the pallet
        nrm = -nrm
    cos_inc = abs(nrm @ c) / max(np.linalg.norm(c), 1e-9)
    if cos_inc < np.cos(np.deg2rad(cfg.max_incidence_deg)):
        return None
    theta = float(np.arctan2(nrm[1], nrm[0]))
    ey = np.array([-nrm[1], nrm[0]])
    cent = np.array([segs[k].centre for k in trip])
    proj = c + ((cent - c) @ ey)[:, None] * ey  # segment centres on the face line
    x_face = profile.row_centers_x[0] - profile.row_depths[0] / 2
    origin = proj.mean(axis=0) - y.mean() * ey - x_face * nrm
    return Candidate(np.array([origin[0], origin[1], theta]), tuple(int(k) for k in trip),
                     members[inl])


def frontal_check(cands: list[Candidate], profile: PalletProfile,
                  cfg: LaserConfig) -> list[Candidate]:
    """Drop candidates that are rows behind another aligned candidate (Fig. 3.45) and
    duplicates of the same face."""
    if len(cands) < 2:
        return cands
    P = np.array([c.pose for c in cands])
    n = len(P)
    dx = P[None, :, 0] - P[:, None, 0]
    dy = P[None, :, 1] - P[:, None, 1]
    c, s = np.cos(P[:, 2])[:, None], np.sin(P[:, 2])[:, None]
    xr = c * dx + s * dy  # position of candidate j in the frame of candidate i
    yr = -s * dx + c * dy
    dth = np.abs(wrap_angle(P[None, :, 2] - P[:, None, 2]))
    aligned = dth <= np.deg2rad(profile.tolerance.angle_deg)
    spacing = profile.block_spacing
    in_front = aligned & (xr < -cfg.duplicate_distance) & (xr > -(profile.depth + 0.1)) \
        & (np.abs(yr) < spacing)
    drop = in_front.any(axis=1)
    dup = (np.hypot(dx, dy) < cfg.duplicate_distance) & (dth < np.deg2rad(cfg.duplicate_angle_deg))
    dup &= np.triu(np.ones((n, n), dtype=bool), 1)  # keep the first of a duplicate group
    drop |= dup.any(axis=0)
    return [cd for cd, d in zip(cands, drop, strict=True) if not d]
