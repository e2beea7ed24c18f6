"""Pick decision (thesis §6.1/§6.3): PICK, APPROACH (move closer, re-check), REJECT, NO_PALLET.

PICK needs a camera-confirmed pallet, a collision-free approach path and an inscribed-ellipse
probability P ≥ p_pick. With p_min ≤ P < p_pick the vehicle is sent to a closer standoff
pose on the pallet axis — the thesis's answer for far pallets, whose reference pose suffers
the calibration's lever arm — and asked to re-check. Everything else is a REJECT with reasons.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from calibration.file import Calibration
from forksight.errors import InputError
from forksight.geometry import Pose2
from forksight.messages import (
    Decision,
    Flags,
    FusedIdentification,
    InputRef,
    PickDecision,
    PickRequest,
    Timestamp,
)
from forksight.profiles import ForkProfile, PalletProfile, fork_profile, pallet_profile
from services.safety.chain import ChainResult, measurement_chain
from services.safety.path import (
    ApproachPath,
    Footprint,
    ForkableResult,
    check_forkable,
    plan_path,
)
from services.safety.probability import SafetyResult, safety_probability, warm_polygon_cache
from services.safety.region import AdmissibleRegion

Array = NDArray[np.float64]


@dataclass(frozen=True)
class SafetyConfig:
    p_pick: float = 0.99  # PICK threshold on P(safe)
    p_min: float = 0.50  # below: REJECT; between: APPROACH (thesis: 60–65 % at 4 m → approach)
    standoff_margin: float = 0.10  # reference pose = tine length + this in front of the face
    clearance: float = 0.05  # fork root stops this far before the face at full insertion
    approach_standoff: float = 2.2  # fork root → face distance of the APPROACH pose
    approach_min_gain: float = 0.3  # APPROACH only if it gets at least this much closer
    x_sigma: float = 4.0  # longitudinal band of the 2D region (± x_sigma·σₓ)
    with_3d: bool = False  # also compute the 3D ellipsoid probability (χ², 3 dof)
    motion_sigma: tuple[float, float, float] = (0.0, 0.0, 0.0)  # vehicle tracking error
    body_length: float = 1.0
    body_width: float = 0.9
    approach_margin: float = 0.05
    tine_margin: float = 0.02
    entry_margin: float = 0.005
    max_curvature: float = 2.0  # vehicle limit (0.5 m radius at the fork root); assumed
    min_entry_points: int = 2  # returns needed inside the tines' entry sweep to block it
    require_confirmed: bool = True
    target_gate: float = 1.0  # a target hint selects the pallet within this distance
    path_step: float = 0.02

    @property
    def footprint(self) -> Footprint:
        return Footprint(self.body_length, self.body_width)

    def digest(self) -> str:
        return _digest(self)


@lru_cache(maxsize=64)
def _digest(config: SafetyConfig) -> str:
    blob = json.dumps(asdict(config), sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:8]


PolicyConfig = SafetyConfig  # name the bus service looks for


def config_version(calibration: Calibration, config: SafetyConfig) -> str:
    return f"{calibration.version}+safety-{config.digest()}"


@lru_cache(maxsize=32)
def admissible_region(
    pallet: PalletProfile,
    fork: ForkProfile,
    standoff: float,
    clearance: float,
    body_half_width: float,
    warm: bool = True,
) -> AdmissibleRegion:
    """One region per geometry, its polygons precomputed (about 0.3 s once)."""
    region = AdmissibleRegion(pallet, fork, standoff, clearance, body_half_width)
    if warm:
        warm_polygon_cache(region)
    return region


@dataclass
class Assessment:
    """Everything behind one decision, for plots and reports."""

    fused: FusedIdentification
    chain: ChainResult
    safety: SafetyResult
    region: AdmissibleRegion
    path: ApproachPath
    forkable: ForkableResult
    longitudinal_distance: float  # fork root → pallet face along the pallet axis
    notes: list[str] = field(default_factory=list)


def assess(
    fused: FusedIdentification,
    calibration: Calibration,
    scan_points: ArrayLike,
    config: SafetyConfig | dict | None = None,
) -> Assessment:
    """Measurement chain, safety probability, path and footprint for one identification."""
    config = _as_config(config)
    pallet = pallet_profile(fused.laser.profile or calibration.pallet_profile)
    fork = fork_profile(calibration.fork_profile)
    standoff = fork.tine_length + config.standoff_margin
    chain = measurement_chain(
        calibration.vehicle_T_laser,
        calibration.vehicle_T_laser_cov,
        fused.laser.pose,
        fused.laser.cov,
        standoff,
    )
    cov_local = chain.cov_reference_local + np.diag(np.square(config.motion_sigma))
    region = admissible_region(pallet, fork, standoff, config.clearance, config.body_width / 2)
    safety = safety_probability(region, cov_local, config.x_sigma, config.with_3d)
    v2l = calibration.vehicle_T_laser_pose
    pts = np.asarray(scan_points, dtype=float).reshape(-1, 2)
    pts_v = v2l.transform_points(pts[np.all(np.isfinite(pts), axis=1)])
    path = plan_path(Pose2(), chain.reference, standoff - config.clearance, config.path_step)
    fk = check_forkable(
        path,
        pts_v,
        fork,
        config.footprint,
        approach_margin=config.approach_margin,
        tine_margin=config.tine_margin,
        entry_margin=config.entry_margin,
        max_curvature=config.max_curvature,
        min_entry_points=config.min_entry_points,
    )
    long_dist = -chain.vehicle_T_pallet.inverse().x  # vehicle origin in pallet axes
    return Assessment(fused, chain, safety, region, path, fk, float(long_dist))


def _as_config(config: SafetyConfig | dict | None) -> SafetyConfig:
    if isinstance(config, dict):  # e.g. straight from a YAML section
        try:
            return SafetyConfig(**config)
        except TypeError as exc:
            raise InputError(f"safety config: {exc}") from exc
    return config or SafetyConfig()


def _p_at_standoff(
    a: Assessment, standoff_pose: Pose2, calibration: Calibration, config: SafetyConfig
) -> float:
    """P(safe) if the pallet were identified from the standoff pose with the same laser-frame
    covariance: only the calibration's lever arm shrinks. A forecast, not a decision."""
    v2l = calibration.vehicle_T_laser_pose
    laser_after = standoff_pose.compose(v2l)  # laser pose after the move (vehicle frame now)
    l2p = laser_after.inverse().compose(a.chain.vehicle_T_pallet)
    ch = measurement_chain(
        v2l, calibration.vehicle_T_laser_cov, l2p, a.chain.cov_identification, a.chain.standoff
    )
    cov = ch.cov_reference_local + np.diag(np.square(config.motion_sigma))
    return safety_probability(a.region, cov, config.x_sigma).p_safe


def _select(
    fused: list[FusedIdentification],
    calibration: Calibration,
    request: PickRequest,
    config: SafetyConfig,
) -> tuple[FusedIdentification | None, str]:
    v2l = calibration.vehicle_T_laser_pose
    if request.target is not None:
        tgt = np.asarray(request.target, dtype=float)
        d = [float(np.hypot(*(v2l.transform_points(f.laser.pose[:2])[0] - tgt))) for f in fused]
        i = int(np.argmin(d))
        if d[i] > config.target_gate:
            return None, (
                f"no identified pallet within {config.target_gate:.2f} m of the target "
                f"(nearest {d[i]:.2f} m)"
            )
        return fused[i], f"pallet nearest to the target ({d[i]:.2f} m) of {len(fused)}"
    order = sorted(range(len(fused)), key=lambda i: (not fused[i].confirmed, fused[i].distance))
    f = fused[order[0]]
    return f, f"{'confirmed ' if f.confirmed else ''}pallet nearest to the vehicle of {len(fused)}"


def _inputs(
    request: PickRequest, f: FusedIdentification | None, scan_refs: list[InputRef] | None
) -> list[InputRef]:
    refs = [InputRef(kind="pick_request", id=request.request_id, timestamp=request.timestamp)]
    if f is not None:
        refs.append(InputRef(kind="fused_identification", id=f.id, timestamp=f.timestamp))
        refs.append(
            InputRef(kind="laser_identification", id=f.laser.id, timestamp=f.laser.timestamp)
        )
        if f.camera is not None:
            refs.append(
                InputRef(kind="camera_identification", id=f.camera.id, timestamp=f.camera.timestamp)
            )
            if f.camera.image_id:
                refs.append(
                    InputRef(kind="image", id=f.camera.image_id, timestamp=f.camera.timestamp)
                )
        if not scan_refs:
            refs += [
                InputRef(kind="scan", id=s, timestamp=f.laser.timestamp) for s in f.laser.scan_ids
            ]
    refs += list(scan_refs or [])
    return refs


def decide(
    request: PickRequest,
    fused: list[FusedIdentification],
    calibration: Calibration,
    scan_points: ArrayLike | None = None,
    config: SafetyConfig | dict | None = None,
    scan_refs: list[InputRef] | None = None,
    return_assessment: bool = False,
    scan: Any = None,
) -> PickDecision | tuple[PickDecision, Assessment | None]:
    """Answer a pick request from identifications that are already computed.

    ``scan_points`` are (N, 2) laser-frame points for the footprint check; a ``LaserScan``
    may be given as ``scan`` instead (the bus service does). With neither, the footprint
    check runs on no points and the reasons say so.
    """
    t0 = time.perf_counter()
    config = _as_config(config)
    no_points_note = None
    if scan_points is None:
        if scan is not None:
            scan_points = scan.points()
            if scan_refs is None and getattr(scan, "id", None):
                scan_refs = [
                    InputRef(
                        kind="scan", id=str(scan.id), timestamp=Timestamp.from_ns(int(scan.t_ns))
                    )
                ]
        else:
            scan_points = np.zeros((0, 2))
            no_points_note = "no scan given: footprint checked against no obstacles"
    version = config_version(calibration, config)
    base = dict(
        agv=request.agv,
        request_id=request.request_id,
        config_version=version,
        timestamp=Timestamp.now(),
    )
    if not fused:
        dec = PickDecision(
            **base,
            decision=Decision.NO_PALLET,
            reasons=["no pallet identified"],
            inputs=_inputs(request, None, scan_refs),
        )
        dec.latency_ms = (time.perf_counter() - t0) * 1e3
        return (dec, None) if return_assessment else dec
    f, why = _select(fused, calibration, request, config)
    if f is None:
        dec = PickDecision(
            **base,
            decision=Decision.NO_PALLET,
            reasons=[why],
            inputs=_inputs(request, None, scan_refs),
        )
        dec.latency_ms = (time.perf_counter() - t0) * 1e3
        return (dec, None) if return_assessment else dec
    a = assess(f, calibration, scan_points, config)
    p = a.safety.p_safe
    flags = Flags(
        pallet=True, forkable=a.forkable.forkable, visible=f.visible, confirmed=f.confirmed
    )
    reasons = [why, f"P(safe) = {p:.4f} (k = {a.safety.k:.2f})"]
    if no_points_note:
        reasons.append(no_points_note)
    standoff_pose = None
    path = a.path.poses
    standoff = a.chain.standoff
    if a.longitudinal_distance < standoff - 1e-6:
        decision = Decision.REJECT
        reasons.append(
            f"vehicle is {a.longitudinal_distance:.2f} m from the face, closer than the "
            f"{standoff:.2f} m reference pose: back off first"
        )
    elif config.require_confirmed and not f.confirmed:
        decision = Decision.REJECT
        reasons.append(
            "pallet not confirmed by the camera"
            + (f": {f.reason}" if f.reason else (": not visible" if not f.visible else ""))
        )
    elif p >= config.p_pick:
        if a.forkable.forkable:
            decision = Decision.PICK
        else:
            decision = Decision.REJECT
            reasons += ["not forkable", *a.forkable.reasons]
    elif p >= config.p_min:
        gain = a.longitudinal_distance - config.approach_standoff
        if gain < config.approach_min_gain:
            decision = Decision.REJECT
            reasons.append(
                f"P(safe) below {config.p_pick} and already within "
                f"{config.approach_standoff + config.approach_min_gain:.2f} m: "
                "cannot improve by approaching"
            )
        else:
            sp = a.chain.vehicle_T_pallet.compose(Pose2(-config.approach_standoff, 0.0, 0.0))
            app = plan_path(Pose2(), sp, 0.0, config.path_step)
            fk = check_forkable(
                app,
                calibration.vehicle_T_laser_pose.transform_points(
                    np.asarray(scan_points, dtype=float).reshape(-1, 2)
                ),
                a.region.fork,
                config.footprint,
                approach_margin=config.approach_margin,
                tine_margin=config.tine_margin,
                entry_margin=config.entry_margin,
                max_curvature=config.max_curvature,
                min_entry_points=config.min_entry_points,
            )
            if fk.forkable:
                decision = Decision.APPROACH
                standoff_pose = (sp.x, sp.y, sp.theta)
                path = app.poses
                reasons.append(
                    f"P(safe) below {config.p_pick}: approach to "
                    f"{config.approach_standoff:.2f} m and re-check"
                    f" (expected P(safe) there ≈ {_p_at_standoff(a, sp, calibration, config):.3f}"
                    " with the same identification covariance)"
                )
            else:
                decision = Decision.REJECT
                reasons += [
                    f"P(safe) below {config.p_pick} and the approach path is blocked",
                    *fk.reasons,
                ]
    else:
        decision = Decision.REJECT
        reasons.append(f"P(safe) {p:.3f} below p_min {config.p_min}")
    ref = a.chain.reference
    dec = PickDecision(
        **base,
        decision=decision,
        p_safe=float(p),
        flags=flags,
        reasons=reasons,
        reference_pose=(ref.x, ref.y, ref.theta),
        reference_covariance=a.chain.cov_reference.tolist(),
        standoff_pose=standoff_pose,
        path=[tuple(map(float, q)) for q in path],
        inputs=_inputs(request, f, scan_refs),
    )
    dec.latency_ms = (time.perf_counter() - t0) * 1e3
    return (dec, a) if return_assessment else dec
