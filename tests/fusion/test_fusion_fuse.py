"""fuse(): confirmation, visibility, ambiguity, asynchrony compensation, camera correction."""

import numpy as np

from calibration.file import default_calibration
from forksight.geometry import Pose2
from services.fusion.fuse import FusionConfig, fuse
from services.fusion.sync import Motion, arc_motion, beam_time_offset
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
    # the scan is stamped at its first beam; the pallet's beams fired at T0
    off = int(round(beam_time_offset([pose_l[:2]], -np.deg2rad(95.0), 0.12)[0] * 1e9))
    return (laser_id(pose_l, C_L, None, T0 - off), camera_id(uv[0], z[0], cal, C_C, None, t_c),
            t_c)


def test_asynchrony_compensated_with_odometry():
    cal = default_calibration()
    v, w, dt = 1.0, 0.5, 0.1  # 1 m/s, 100 ms, turning
    li, ci, t_c = _moving(v, w, dt, [3.0, 0.3, 0.0], cal)
    motion = Motion(v, w, np.diag([0.03, 0.02, 0.002]) ** 2)
    ok = fuse([li], [ci], cal, None, t_c, odometry=motion)[0]  # li's own (first-beam) stamp
    assert ok.confirmed and ok.mahalanobis < 1.0
    late_beam = fuse([li], [ci], cal, None, t_c, odometry=motion,
                     config=FusionConfig(beam_timing=False))[0]  # pallet taken at the stamp
    assert late_beam.mahalanobis > 2.0 * ok.mahalanobis + 1.0
    naive = fuse([li], [ci], cal, t_c, t_c)[0]  # pretending the scan was simultaneous
    assert not naive.confirmed and naive.mahalanobis > 3.0
    blind = fuse([li], [ci], cal, T0, t_c)[0]  # no odometry → refuse, do not guess
    assert not blind.confirmed and "no odometry" in blind.reason


def test_refuse_when_motion_uncertainty_too_large():
    cal = default_calibration()
    li, ci, t_c = _moving(1.0, 0.0, 0.1, [3.0, 0.3, 0.0], cal)
    shaky = Motion(1.0, 0.0, np.diag([0.5, 0.5, 0.002]) ** 2)
    f = fuse([li], [ci], cal, None, t_c, odometry=shaky)[0]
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
    """Off in the thesis configuration; on, a box of the wrong apparent size is not
    confirmed (the default gate is fitted to the camera model's box convention)."""
    cal, li, ci = _scene([3.0, 0.1, 0.0], None)
    u0, v0, u1, v1 = ci.bbox
    big = ci.model_copy(update={"bbox": (u0 - 60, v0, u1 + 60, v1)})  # ~1.5× too wide
    gate = FusionConfig(size_gate=0.25, size_ratio=1.0)
    assert fuse([li], [big], cal, T0, T0, config=FusionConfig.thesis())[0].confirmed
    huge = ci.model_copy(update={"bbox": (u0 - 200, v0, u1 + 200, v1)})  # ~2.3× too wide
    assert not fuse([li], [huge], cal, T0, T0)[0].confirmed  # default: gate on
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
        uv2, _ = true_pixel(cal, [p[0, :2] + eps * r], z=0.0)  # as projected above
        m = mahalanobis_matrix(proj.uv, proj.cov, uv2, C_C[None])[0, 0]
        assert abs(m * dd / eps - 3.0) < 0.03, (d, dd, m)
    near, far = (_scene([d, 0.0, 0.0], None) for d in (3.0, 6.0))
    gate = FusionConfig.thesis(max_depth_ambiguity_m=1.0)
    assert fuse([near[1]], [near[2]], near[0], T0, T0, config=gate)[0].confirmed
    f = fuse([far[1]], [far[2]], far[0], T0, T0, config=gate)[0]
    assert not f.confirmed and "depth ambiguous" in f.reason
    assert not fuse([far[1]], [far[2]], far[0], T0, T0)[0].confirmed  # default: ray twins at 1 m
    assert fuse([far[1]], [far[2]], far[0], T0, T0,
                config=FusionConfig.thesis())[0].confirmed  # thesis: no gate


def test_gates_never_resolve_an_ambiguity():
    cal, li, ci = _scene([3.0, 0.1, 0.0], None)
    u0, v0, u1, v1 = ci.bbox
    twin = ci.model_copy(update={"peak": (ci.peak[0] + 2.0, ci.peak[1]),
                                 "bbox": (u0 - 80, v0, u1 + 80, v1)})  # vetoed by the size gate
    f = fuse([li], [ci, twin], cal, T0, T0, config=FusionConfig(size_gate=0.25))[0]
    assert not f.confirmed and "ambiguous" in f.reason


def test_twin_rule_rejects_a_camera_object_behind_a_laser_ghost():
    """A laser-fooling object at 4.8 m and a camera-fooling one 0.82 m further along the same
    camera ray (the campaign's closest spacing is 0.8 m): eq. 5.9 finds them compatible; the
    twin rule sees that the camera identification fits an object ~1 m away at least as
    well, and refuses. A true pair at 3.8 m on the same bearing is still confirmed."""
    from services.fusion.fuse import reference_height, twin_distance

    cal = default_calibration()
    ghost = np.array([4.67, -1.25, 0.32])
    foot = np.asarray(cal.laser_T_camera)[:2]
    r = (ghost[:2] - foot) / np.linalg.norm(ghost[:2] - foot)
    behind = ghost[:2] + 0.82 * r
    C_cam = np.diag([4.8, 1.3]) ** 2
    uv, z = true_pixel(cal, [behind])
    li = laser_id(ghost, C_L, None, T0)
    cam = camera_id(uv[0], z[0], cal, C_cam, None, T0)
    thesis = fuse([li], [cam], cal, T0, T0, config=FusionConfig.thesis())[0]
    assert thesis.confirmed  # eq. 5.9 alone is fooled
    f = fuse([li], [cam], cal, T0, T0)[0]
    assert not f.confirmed and "depth ambiguous" in f.reason
    tw = twin_distance(ghost[None], np.array(f.projected_covariance)[None],
                           np.array([cam.peak]), C_cam[None], cal, FusionConfig(), 0.82)
    assert tw[0, 0] < 0.05  # the camera sits exactly on the far twin
    pallet = np.array([*(foot + 3.8 * r), 0.1])  # inside the envelope, same bearing
    uv_t, z_t = true_pixel(cal, [pallet[:2]], reference_height(cal, FusionConfig()))
    true_cam = camera_id(uv_t[0], z_t[0], cal, C_cam, None, T0)
    assert fuse([laser_id(pallet, C_L, None, T0)], [true_cam], cal, T0, T0)[0].confirmed


def test_twin_rule_also_covers_objects_off_the_camera_ray():
    """Seed-0 case that a ray-only twin test let through: a camera-fooling object ~0.9 m
    from a laser ghost at 4.8 m and off its camera ray, seen at MHD 2.5 from the ghost
    (peak and σ as the campaign drew them). A twin 1 m away in its direction fits it as
    well, so the pair is refused; the nearer/further twins alone (n_dir=2) did not."""
    from services.fusion.fuse import twin_distance

    cal = default_calibration()
    ghost = np.array([4.666, -1.253, 0.319])
    C_cam = np.diag([6.0, 1.3]) ** 2
    li = laser_id(ghost, np.diag([0.0035, 0.0035, 0.007]) ** 2, None, T0)
    cam = camera_id([883.2, 261.6], 5.6, cal, C_cam, None, T0)
    thesis = fuse([li], [cam], cal, T0, T0, config=FusionConfig.thesis())[0]
    assert thesis.confirmed and 2.0 < thesis.mahalanobis < 3.0
    f = fuse([li], [cam], cal, T0, T0)[0]
    assert not f.confirmed and "depth ambiguous" in f.reason
    ray_only = twin_distance(ghost[None], np.array(f.projected_covariance)[None],
                             np.array([cam.peak]), C_cam[None], cal, FusionConfig(), 1.0,
                             n_dir=2)
    assert ray_only[0, 0] >= 3.0
