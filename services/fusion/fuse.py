"""Laser–camera fusion: one FusedIdentification per laser pallet (thesis §5.3–5.4).

Pipeline per call: time-sync each laser pose to the camera instant (odometry, §5.4) →
project it with uncertainty (eq. 5.1–5.8) → visibility → Mahalanobis compatibility with the
accepted camera identifications (eq. 5.9, optionally after the eq. 5.10 correction) →
brute-force ambiguity rule. A laser pallet outside the camera's view is ``visible = False``
(not a miss); ``confirmed`` means exactly one compatible camera identification, no ambiguity.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from calibration.file import Calibration
from forksight.messages import (
    CameraIdentification,
    FusedIdentification,
    LaserIdentification,
    Odometry,
    Timestamp,
)
from services.fusion.association import associate, corrected_peak, mahalanobis_matrix
from services.fusion.projection import (
    intrinsic_vector,
    laser_to_camera,
    project_camera_points,
    project_identifications,
)
from services.fusion.sync import Motion, beam_time_offset, compensate


@dataclass(frozen=True)
class FusionConfig:
    """Thresholds of the fusion; defaults follow the thesis where it gives a number."""

    threshold: float = 3.0  # eq. 5.9 compatibility (thesis: < 3)
    divergence_deg: float | None = None  # beam cone δ; None → the calibration's laser model
    # Where eq. 5.10 is applied. services.camera.identifier already shifts accepted peaks
    # with its fitted (k_w, k_h) → "camera" (default: nothing more here). "fusion" shifts the
    # raw peak here with Calibration.camera_correction (for a camera module that does not).
    camera_correction: Literal["fusion", "camera"] = "camera"
    # Which point of the fork face the (corrected) camera peak denotes: the thesis brings it
    # to the laser's scan-plane point; services.camera fits eq. 5.10 to the face centre
    # (half the profile height above the floor, camera_training.md), 1.2 cm above the
    # S3000 plane — 6.5 px at 2.5 m, so the laser point is projected at that height.
    camera_reference: Literal["scan_plane", "face_centre"] = "face_centre"
    sync_tolerance_s: float = 0.002  # |δt| treated as simultaneous without odometry
    max_dt_s: float = 0.25  # refuse pairs further apart in time
    max_motion_sigma_m: float = 0.03  # refuse when the motion adds more position σ than this
    sigma_v: tuple[float, float] = (0.01, 0.03)  # odometry σ_v = a + b·|v|   (m/s)
    sigma_omega: tuple[float, float] = (0.005, 0.03)  # σ_ω = a + b·|ω|   (rad/s)
    sigma_dt: float = 0.002  # timestamp jitter between the two sensors (s)
    # §5.4: a scan is stamped at its first beam; the pallet's own beams fire later (its
    # bearing / 2π of a period). With odometry, fuse() compensates from that instant.
    beam_timing: bool = True
    min_depth_m: float = 0.1  # in front of the camera
    image_margin_px: float = 0.0
    require_full_face: bool = True  # both face edges at the scan plane must be in view
    face_width_m: float | None = None  # None → the calibration's pallet profile
    # Extension (not in the thesis): the camera box width must agree with the face width the
    # laser pose predicts, |ln(w_box / (size_ratio · w_expected))| ≤ size_gate: a gross scale
    # mismatch means the two sensors saw different objects. size_ratio = the camera model's
    # box / face convention. Fitted on the seed-1 rendered pools (disjoint from the reported
    # seed 0; docs/qualification/fusion_pools_fit.json, camera model of 00:06 UTC Dec 13):
    # median box/face ratio and 1.25 × the 99.5 % quantile of |ln(r / median)|. Refit
    # (`forksight qualify fusion --fit-pools`) when the camera model changes.
    # None = off (thesis behaviour).
    size_gate: float | None = 0.212
    size_ratio: float = 1.056
    # Extension: eq. 5.9 cannot tell a point from one further along the floor on the same
    # camera ray; the pixel shift per metre shrinks like d². The ambiguity rule is applied to
    # the laser pallet's "twins", hypothetical objects on the floor D = max_depth_ambiguity_m
    # away from it in every direction: a pair is confirmable only if the camera
    # identification is incompatible (MHD ≥ threshold) with all of them — the image itself
    # must rule out another object D away. To first order an object s metres away can then
    # be confirmed only if s < min(Δd, D − Δd) ≤ D/2 (Δd = the eq. 5.9 slide along the ray,
    # depth_ambiguity()): D = 1.0 m keeps every confusable object within 0.5 m, below the
    # campaign's 0.8 m distractor spacing; true pairs are refused only where Δd ≳ D (beyond
    # ~5.5 m). Chosen on seed 1 (see fusion_method.md). None = off (thesis behaviour).
    max_depth_ambiguity_m: float | None = 1.0
    # The first-order bound above failed once in the worst-case tier (seed 0: an object
    # 0.81 m in front of a pallet on nearly the same camera ray, confirmed): the twins are
    # therefore tested on circles from twin_band_start·D to D (twin_band_steps radii), so
    # that the image itself rules out every object 0.75–1 m away, not only those exactly
    # D away. Starting at D/2 would refuse true pairs from 3.5 m (σ 3 px camera), inside
    # the envelope; 0.75 D refuses them from 4.5 m. Objects nearer than 0.75 m to a pallet
    # on its camera ray stay a stated limit (the campaign keeps objects 0.8 m apart).
    twin_band_start: float = 0.75
    twin_band_steps: int = 5

    @classmethod
    def thesis(cls, **kw: object) -> FusionConfig:
        """The thesis's fusion alone: eq. 5.9 + ambiguity rule, no extension gates."""
        return cls(**{"size_gate": None, "max_depth_ambiguity_m": None, **kw})


def _divergence(cal: Calibration, cfg: FusionConfig) -> float:
    if cfg.divergence_deg is not None:
        return float(cfg.divergence_deg)
    from forksight.sim.laser import laser_model

    return float(laser_model(cal.laser_model).divergence_deg)


def _beam_offsets_ns(laser_ids: list[LaserIdentification], cal: Calibration) -> np.ndarray:
    """ns from each identification's stamp to the instant its pallet was scanned."""
    from forksight.sim.laser import laser_model

    m = laser_model(cal.laser_model)
    xy = np.array([[li.x, li.y] for li in laser_ids], dtype=float).reshape(-1, 2)
    off = beam_time_offset(xy, float(m.start_angle), float(m.period_s))
    return np.round(off * 1e9).astype(np.int64)


def reference_height(cal: Calibration, cfg: FusionConfig) -> float:
    """z in the laser frame of the face point the camera peak denotes (0 = scan plane)."""
    if cfg.camera_reference == "scan_plane":
        return 0.0
    from forksight.profiles import pallet_profile

    return 0.5 * float(pallet_profile(cal.pallet_profile).height) - float(cal.laser_height)


def _face_width(cal: Calibration, cfg: FusionConfig) -> float:
    if cfg.face_width_m is not None:
        return float(cfg.face_width_m)
    from forksight.profiles import pallet_profile

    return float(pallet_profile(cal.pallet_profile).width)


def _in_image(uv: np.ndarray, depth: np.ndarray, w: int, h: int, margin: float) -> np.ndarray:
    return ((depth > 0) & (uv[:, 0] >= margin) & (uv[:, 0] <= w - 1 - margin)
            & (uv[:, 1] >= margin) & (uv[:, 1] <= h - 1 - margin))


def _face_ends_px(poses: np.ndarray, cal: Calibration, cfg: FusionConfig
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (2N, 2) of both fork-face ends at the scan plane (left ends first) and depths."""
    half = 0.5 * _face_width(cal, cfg)
    n = np.stack([-np.sin(poses[:, 2]), np.cos(poses[:, 2])], axis=1)  # along the face
    ends = np.concatenate([poses[:, :2] + half * n, poses[:, :2] - half * n])
    pts = np.column_stack([ends, np.zeros(len(ends))])
    pc = laser_to_camera(cal.laser_T_camera, pts)
    ok = pc[:, 2] > cfg.min_depth_m
    uv = np.full((len(pc), 2), -1.0)
    uv[ok] = project_camera_points(intrinsic_vector(cal.intrinsics), pc[ok])
    return uv, np.where(ok, pc[:, 2], -1.0)


def face_in_view(poses: np.ndarray, cal: Calibration, cfg: FusionConfig) -> np.ndarray:
    """Both ends of the fork face at the scan plane project inside the image."""
    if len(poses) == 0:
        return np.zeros(0, dtype=bool)
    uv, depth = _face_ends_px(poses, cal, cfg)
    inside = _in_image(uv, depth, cal.intrinsics.width, cal.intrinsics.height,
                       cfg.image_margin_px)
    m = len(poses)
    return inside[:m] & inside[m:]


def expected_face_width_px(poses: np.ndarray, cal: Calibration, cfg: FusionConfig
                           ) -> np.ndarray:
    """Apparent width (px) of the fork face the laser pose predicts (NaN if behind)."""
    if len(poses) == 0:
        return np.zeros(0)
    uv, depth = _face_ends_px(poses, cal, cfg)
    m = len(poses)
    w = np.abs(uv[:m, 0] - uv[m:, 0])
    return np.where((depth[:m] > 0) & (depth[m:] > 0), w, np.nan)


def depth_ambiguity(poses: np.ndarray, J: np.ndarray, C_l: np.ndarray, C_c: np.ndarray,
                    cal: Calibration, threshold: float) -> np.ndarray:
    """(L, C) metres a scan-plane point can slide along the floor away from / towards the
    camera before eq. 5.9 reaches ``threshold``: threshold / ‖g‖_S with g = ∂uv/∂s."""
    if len(poses) == 0 or len(C_c) == 0:
        return np.zeros((len(poses), len(C_c)))
    foot = np.asarray(cal.laser_T_camera, dtype=float)[:2]
    r = poses[:, :2] - foot
    r /= np.maximum(np.linalg.norm(r, axis=1, keepdims=True), 1e-9)
    g = np.einsum("nij,nj->ni", J[:, :, 16:18], r)  # pixel shift per metre (N, 2)
    S = C_l[:, None] + C_c[None, :]  # (L, C, 2, 2)
    G = np.broadcast_to(g[:, None, :], S.shape[:3])
    m2 = np.einsum("lcd,lcd->lc", G, np.linalg.solve(S, G[..., None])[..., 0])
    return threshold / np.sqrt(np.maximum(m2, 1e-18))


def twin_distance(poses: np.ndarray, C_l: np.ndarray, peaks: np.ndarray, C_c: np.ndarray,
                  cal: Calibration, cfg: FusionConfig, radius_m: float | np.ndarray,
                  n_dir: int = 72) -> np.ndarray:
    """(L, C) smallest eq. 5.9 distance between each camera identification and the laser
    point's "twins": hypothetical objects on the floor ``radius_m`` away from it (one
    radius or several) in n_dir directions (the first along the camera's floor ray, so the
    nearer/further twins are exact). ∞ for twins behind the camera. Small = the camera
    could as well be seeing an object that far from the laser's pallet."""
    n, m = len(poses), len(peaks)
    if n == 0 or m == 0:
        return np.full((n, m), np.inf)
    radii = np.atleast_1d(np.asarray(radius_m, dtype=float))
    k = radii.size * n_dir
    foot = np.asarray(cal.laser_T_camera, dtype=float)[:2]
    ray = np.arctan2(poses[:, 1] - foot[1], poses[:, 0] - foot[0])
    phi = ray[:, None] + 2.0 * np.pi * np.arange(n_dir)[None, :] / n_dir  # (L, K)
    unit = np.stack([np.cos(phi), np.sin(phi)], axis=-1)  # (L, K, 2)
    twins = poses[:, None, None, :2] + radii[None, :, None, None] * unit[:, None]  # (L, R, K, 2)
    pts = np.column_stack([twins.reshape(-1, 2), np.full(n * k, reference_height(cal, cfg))])
    pc = laser_to_camera(cal.laser_T_camera, pts)
    ok = pc[:, 2] > cfg.min_depth_m
    uv = np.zeros((n * k, 2))
    uv[ok] = project_camera_points(intrinsic_vector(cal.intrinsics), pc[ok])
    Cl = np.repeat(C_l, k, axis=0)  # the laser's C* carried to its twins (first order)
    D = mahalanobis_matrix(uv, Cl, peaks, C_c)  # eq. 5.9, (L·R·K, C)
    D[~ok] = np.inf
    return D.reshape(n, k, m).min(axis=1)


def band_twin_distance(poses: np.ndarray, C_l: np.ndarray, peaks: np.ndarray, C_c: np.ndarray,
                       cal: Calibration, cfg: FusionConfig) -> np.ndarray:
    """(L, C) ``twin_distance`` minimised over the twin band (twin_band_start·D … D): small
    = the camera could be seeing an object anywhere in that band around the laser pallet."""
    assert cfg.max_depth_ambiguity_m is not None
    radii = cfg.max_depth_ambiguity_m * np.linspace(cfg.twin_band_start, 1.0,
                                                    max(cfg.twin_band_steps, 1))
    return twin_distance(poses, C_l, peaks, C_c, cal, cfg, radii)


def _motion(odometry: Odometry | Motion | None, cfg: FusionConfig) -> Motion | None:
    if odometry is None or isinstance(odometry, Motion):
        return odometry
    return Motion.from_odometry(odometry, cfg.sigma_v, cfg.sigma_omega, cfg.sigma_dt)


def fuse(laser_ids: list[LaserIdentification], camera_ids: list[CameraIdentification],
         calibration: Calibration, laser_t_ns: int | Sequence[int] | None = None,
         camera_t_ns: int | None = None, odometry: Odometry | Motion | None = None,
         config: FusionConfig = FusionConfig()) -> list[FusedIdentification]:
    """Fuse one image's camera identifications with the laser identifications.

    ``laser_t_ns`` is one stamp for all laser ids, one per id, or None (each id's own
    timestamp); ``camera_t_ns`` None → the first camera id's timestamp (or the laser's).
    """
    cal, cfg = calibration, config
    n = len(laser_ids)
    if laser_t_ns is None:
        lt = np.array([li.t_ns for li in laser_ids], dtype=np.int64)
    else:
        lt = np.broadcast_to(np.asarray(laser_t_ns, dtype=np.int64), (n,)).copy()
    if camera_t_ns is None:
        camera_t_ns = camera_ids[0].t_ns if camera_ids else (int(lt[0]) if n else 0)
    motion = _motion(odometry, cfg)
    if motion is not None and cfg.beam_timing and n:
        # without odometry the stamps are compared as reported (nothing to compensate with)
        lt = lt + _beam_offsets_ns(laser_ids, cal)
    vl = cal.vehicle_T_laser_pose

    poses = np.zeros((n, 3))
    covs = np.zeros((n, 3, 3))
    refused: list[str | None] = [None] * n
    for i, li in enumerate(laser_ids):
        dt = (int(camera_t_ns) - int(lt[i])) * 1e-9
        poses[i], covs[i] = li.pose, li.cov
        if abs(dt) <= cfg.sync_tolerance_s:
            continue
        if abs(dt) > cfg.max_dt_s:
            refused[i] = f"asynchrony: |δt| = {abs(dt) * 1e3:.0f} ms > {cfg.max_dt_s * 1e3:.0f} ms"
            continue
        if motion is None:
            refused[i] = f"asynchrony: δt = {dt * 1e3:.0f} ms and no odometry to compensate"
            continue
        comp = compensate(li.pose, li.cov, vl, motion, dt)  # §5.4: laser at the camera instant
        s_m = float(np.sqrt(np.trace(comp.motion_cov[:2, :2])))
        if s_m > cfg.max_motion_sigma_m:
            refused[i] = (f"asynchrony: motion σ {s_m * 100:.1f} cm over δt = {dt * 1e3:.0f} ms "
                          f"> {cfg.max_motion_sigma_m * 100:.1f} cm")
        poses[i], covs[i] = comp.pose, comp.cov

    proj = project_identifications(poses[:, :2], covs[:, :2, :2], cal.laser_T_camera,
                                   cal.laser_T_camera_cov, cal.intrinsics, _divergence(cal, cfg),
                                   reference_height(cal, cfg))
    centre_in = _in_image(proj.uv, proj.depth - cfg.min_depth_m + 1e-12, cal.intrinsics.width,
                          cal.intrinsics.height, cfg.image_margin_px)
    visible = centre_in & (face_in_view(poses, cal, cfg) if cfg.require_full_face else True)

    cams = [c for c in camera_ids if c.accepted]
    if cams:
        peaks = np.array([c.peak for c in cams], dtype=float)
        if cfg.camera_correction == "fusion":  # eq. 5.10 applied here
            peaks = corrected_peak(peaks, np.array([c.bbox for c in cams]), cal.camera_correction)
        ccov = np.array([c.covariance for c in cams], dtype=float)
    else:
        peaks, ccov = np.zeros((0, 2)), np.zeros((0, 2, 2))
    usable = visible & np.array([r is None for r in refused], dtype=bool)
    D = mahalanobis_matrix(proj.uv, proj.cov, peaks, ccov)  # eq. 5.9
    pair_mask = None
    if cfg.size_gate is not None and cams:
        exp_w = expected_face_width_px(poses, cal, cfg) * cfg.size_ratio
        box_w = np.array([c.bbox[2] - c.bbox[0] for c in cams], dtype=float)
        with np.errstate(invalid="ignore", divide="ignore"):
            pair_mask = np.abs(np.log(box_w[None, :] / exp_w[:, None])) <= cfg.size_gate
    depth_ok = np.ones(D.shape, dtype=bool)
    if cfg.max_depth_ambiguity_m is not None and cams:
        depth_ok = band_twin_distance(poses, proj.cov, peaks, ccov, cal, cfg) >= cfg.threshold
        pair_mask = depth_ok if pair_mask is None else pair_mask & depth_ok
    # The ambiguity rule sees eq. 5.9 alone: an extra gate may veto a pair but never
    # resolve an ambiguity ("better a missed identification than a wrong one").
    assoc = associate(D, cfg.threshold, laser_mask=usable)
    gated = assoc.match.copy()
    if pair_mask is not None:
        has = gated >= 0
        gated[has] = np.where(pair_mask[np.flatnonzero(has), gated[has]], gated[has], -1)

    out: list[FusedIdentification] = []
    for i, li in enumerate(laser_ids):
        j = int(gated[i])
        row = D[i] if D.shape[1] else np.zeros(0)
        best = int(np.argmin(row)) if row.size else -1
        confirmed = bool(usable[i] and j >= 0)
        if refused[i] is not None:
            reason = refused[i]
        elif not visible[i]:
            reason = ("not visible: behind the camera" if proj.depth[i] <= cfg.min_depth_m
                      else "not visible: outside the image")
        elif assoc.ambiguous_laser[i]:
            k = int(assoc.compatible[i].sum())
            reason = (f"ambiguous: compatible with {k} camera identifications" if k > 1
                      else "ambiguous: its camera identification matches several laser pallets")
        elif j < 0 and pair_mask is not None and bool(
                np.any((row < cfg.threshold) & ~pair_mask[i])):
            k_ = int(np.argmin(np.where(row < cfg.threshold, row, np.inf)))
            reason = (f"depth ambiguous: the camera identification also fits an object "
                      f"{cfg.twin_band_start * cfg.max_depth_ambiguity_m:.2f}–"
                      f"{cfg.max_depth_ambiguity_m:.2f} m away from the laser pallet"
                      if not depth_ok[i, k_]
                      else "camera box size disagrees with the laser distance (size gate)")
        elif j < 0:
            reason = ("no compatible camera identification" if best < 0
                      else f"no compatible camera identification (min distance {row[best]:.2f}"
                           f" ≥ {cfg.threshold:g})")
        else:
            reason = None
        k = j if j >= 0 else best
        uv_ok = bool(np.all(np.isfinite(proj.uv[i]))) and proj.depth[i] > 0
        out.append(FusedIdentification(
            agv=li.agv,
            timestamp=Timestamp.from_ns(int(camera_t_ns)),
            laser=li,
            camera=cams[k] if k >= 0 else None,
            projected=tuple(map(float, proj.uv[i])) if uv_ok else None,
            projected_covariance=proj.cov[i].tolist() if uv_ok else None,
            mahalanobis=float(row[k]) if k >= 0 and usable[i] else None,
            distance=float(np.hypot(li.x, li.y)),
            visible=bool(visible[i]),
            confirmed=confirmed,
            reason=reason,
        ))
    return out
