"""fuse(): confirmation, visibility, ambiguity, asynchrony compensation, camera correction."""

import numpy as np

from calibration.file import default_calibration
from forksight.geometry import Pose2
from services.fusion.fuse import FusionConfig, fuse
from services.fusion.sync import Motion, arc_motion
from services.fusion.synthetic import camera_id, laser_id, true_pixel

C_L = np.diag([0.01, 0.012, np.deg2rad(1.0)]) ** 2
C_C = np.diag([3.0, 3.0]) ** 2
T0 = 1_000_000_000


def _scene(pose, rng, cal=None, t_l=T0, t_c=T0):
    cal = cal or default_calibration()
    uv, z = true_pixel(cal, [pose[:2]])
    return cal, laser_id(pose, C_L, rng, t_l), camera_id(uv[0], z[0], cal, C_C, rng, t_c)


def test_matching_pallet_is_confirmed_and_visible():
    rng = np.random.default_rng(0)
    n_conf = 0
    for _ in range(50):
        pose = [rng.uniform(1.5, 4.0), rng.uniform(-0.3, 0.3), np.deg2rad(rng.uniform(-15, 15))]
        cal, li, ci = _scene(pose, rng)
        f = fuse([li], [ci], cal, T0, T0)[0]
        assert f.visible
        n_conf += f.confirmed
        if f.confirmed:
            assert f.reason is None and f.camera is not None and f.mahalanobis < 3.0
            assert abs(f.distance - np.hypot(li.x, li.y)) < 1e-12
    assert n_conf >= 45  # χ²₂: P(MHD < 3) ≈ 0.989 when the covariances are honest


def test_camera_far_away_not_confirmed():
    rng = np.random.default_rng(1)
    cal, li, ci = _scene([3.0, 0.0, 0.0], rng)
    ci = ci.model_copy(update={"peak": (ci.peak[0] + 80.0, ci.peak[1])})
    f = fuse([li], [ci], cal, T0, T0)[0]
    assert f.visible and not f.confirmed and "no compatible" in f.reason


def test_out_of_view_is_not_visible_not_a_miss():
    cal = default_calibration()
    behind = laser_id([-2.0, 0.0, 0.0], C_L, None, T0)
    aside = laser_id([1.5, 2.5, 0.0], C_L, None, T0)
    edge = laser_id([2.0, 0.62, 0.0], C_L, None, T0)  # centre in view, one face end out
    out = fuse([behind, aside, edge], [], cal, T0, T0)
    assert [f.visible for f in out] == [False, False, False]
    assert "behind" in out[0].reason and "outside" in out[1].reason
    assert not any(f.confirmed for f in out)
    loose = fuse([edge], [], cal, T0, T0, config=FusionConfig(require_full_face=False))[0]
    assert loose.visible and "no compatible" in loose.reason


def test_ambiguity_rejects_both_sides():
    rng = np.random.default_rng(2)
    cal, li, ci = _scene([3.0, 0.2, 0.0], None)
    twin = ci.model_copy(update={"peak": (ci.peak[0] + 2.0, ci.peak[1] + 1.0)})
    f = fuse([li], [ci, twin], cal, T0, T0)[0]
    assert not f.confirmed and "ambiguous" in f.reason
    li2 = laser_id([3.0, 0.205, 0.0], C_L, rng, T0)  # second laser pallet on the same spot
    out = fuse([li, li2], [ci], cal, T0, T0)
    assert not any(f.confirmed for f in out)
    assert all("ambiguous" in f.reason for f in out)


def test_unaccepted_camera_ids_are_ignored():
    cal, li, ci = _scene([3.0, 0.2, 0.0], None)
    f = fuse([li], [ci.model_copy(update={"accepted": False})], cal, T0, T0)[0]
    assert not f.confirmed and f.camera is None


def _moving(v, w, dt, pose_l, cal):
    """Laser sees pose_l at t; the image at t + dt sees the pallet after the motion."""
    vl = cal.vehicle_T_laser_pose
    M = arc_motion(v, w, dt)[0]
    p_c = vl.inverse().compose(M.inverse().compose(vl.compose(Pose2.from_array(pose_l))))
    uv, z = true_pixel(cal, [[p_c.x, p_c.y]])
    t_c = T0 + int(dt * 1e9)
    return (laser_id(pose_l, C_L, None, T0), camera_id(uv[0], z[0], cal, C_C, None, t_c), t_c)


def test_asynchrony_compensated_with_odometry():
    cal = default_calibration()
    v, w, dt = 1.0, 0.5, 0.1  # 1 m/s, 100 ms, turning
    li, ci, t_c = _moving(v, w, dt, [3.0, 0.3, 0.0], cal)
    motion = Motion(v, w, np.diag([0.03, 0.02, 0.002]) ** 2)
    ok = fuse([li], [ci], cal, T0, t_c, odometry=motion)[0]
    assert ok.confirmed and ok.mahalanobis < 1.0
    naive = fuse([li], [ci], cal, t_c, t_c)[0]  # pretending the scan was simultaneous
    assert not naive.confirmed and naive.mahalanobis > 3.0
    blind = fuse([li], [ci], cal, T0, t_c)[0]  # no odometry → refuse, do not guess
    assert not blind.confirmed and "no odometry" in blind.reason


def test_refuse_when_motion_uncertainty_too_large():
    cal = default_calibration()
    li, ci, t_c = _moving(1.0, 0.0, 0.1, [3.0, 0.3, 0.0], cal)
    shaky = Motion(1.0, 0.0, np.diag([0.5, 0.5, 0.002]) ** 2)
    f = fuse([li], [ci], cal, T0, t_c, odometry=shaky)[0]
    assert not f.confirmed and "motion σ" in f.reason
    late = fuse([li], [ci], cal, T0, T0 + 400_000_000, odometry=shaky)[0]
    assert not late.confirmed and "δt" in late.reason


def test_camera_correction_where_applied():
    cal = default_calibration()
    uv, z = true_pixel(cal, [[1.6, 0.1]])  # close: the eq. 5.10 shift is large
    li = laser_id([1.6, 0.1, 0.0], C_L, None, T0)
    raw = camera_id(uv[0], z[0], cal, C_C, None, T0, corrected=False)
    done = camera_id(uv[0], z[0], cal, C_C, None, T0, corrected=True)
    here = FusionConfig(camera_correction="fusion")
    assert fuse([li], [raw], cal, T0, T0, config=here)[0].mahalanobis < 1e-6
    assert fuse([li], [done], cal, T0, T0)[0].mahalanobis < 1e-6  # default: camera did it
    assert fuse([li], [raw], cal, T0, T0)[0].mahalanobis > 1.0  # not applied twice/here


def test_size_gate_extension():
    """Off by default (thesis); when on, a box of the wrong apparent size is not confirmed."""
    cal, li, ci = _scene([3.0, 0.1, 0.0], None)
    u0, v0, u1, v1 = ci.bbox
    big = ci.model_copy(update={"bbox": (u0 - 60, v0, u1 + 60, v1)})  # ~1.5× too wide
    gate = FusionConfig(size_gate=0.25)
    assert fuse([li], [big], cal, T0, T0)[0].confirmed
    assert fuse([li], [ci], cal, T0, T0, config=gate)[0].confirmed
    f = fuse([li], [big], cal, T0, T0, config=gate)[0]
    assert not f.confirmed and "size gate" in f.reason


def test_depth_ambiguity_gate_extension():
    """Δd from depth_ambiguity(): sliding the point along the floor away from the camera by
    ε changes eq. 5.9 by 3·ε/Δd (first order)."""
    from services.fusion.association import mahalanobis_matrix
    from services.fusion.fuse import depth_ambiguity
    from services.fusion.projection import project_identifications

    cal = default_calibration()
    for d in (2.0, 6.0):
        p = np.array([[d, 0.4, 0.0]])
        proj = project_identifications(p[:, :2], C_L[None, :2, :2], cal.laser_T_camera,
                                       cal.laser_T_camera_cov, cal.intrinsics, 0.2)
        dd = depth_ambiguity(p, proj.jacobian, proj.cov, C_C[None], cal, 3.0)[0, 0]
        foot = cal.laser_T_camera[:2]
        r = (p[0, :2] - foot) / np.linalg.norm(p[0, :2] - foot)
        eps = 0.005
        uv2, _ = true_pixel(cal, [p[0, :2] + eps * r])
        m = mahalanobis_matrix(proj.uv, proj.cov, uv2, C_C[None])[0, 0]
        assert abs(m * dd / eps - 3.0) < 0.03, (d, dd, m)
    near, far = (_scene([d, 0.0, 0.0], None) for d in (3.0, 6.0))
    gate = FusionConfig(max_depth_ambiguity_m=1.0)
    assert fuse([near[1]], [near[2]], near[0], T0, T0, config=gate)[0].confirmed
    f = fuse([far[1]], [far[2]], far[0], T0, T0, config=gate)[0]
    assert not f.confirmed and "depth ambiguous" in f.reason
    assert fuse([far[1]], [far[2]], far[0], T0, T0)[0].confirmed  # thesis default: no gate


def test_gates_never_resolve_an_ambiguity():
    cal, li, ci = _scene([3.0, 0.1, 0.0], None)
    u0, v0, u1, v1 = ci.bbox
    twin = ci.model_copy(update={"peak": (ci.peak[0] + 2.0, ci.peak[1]),
                                 "bbox": (u0 - 80, v0, u1 + 80, v1)})  # vetoed by the size gate
    f = fuse([li], [ci, twin], cal, T0, T0, config=FusionConfig(size_gate=0.25))[0]
    assert not f.confirmed and "ambiguous" in f.reason
