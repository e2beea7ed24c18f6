"""§5.4 time sync: motion model Jacobians, compensation of e = v·δt, covariance honesty."""

import numpy as np
import pytest

from forksight.geometry import Pose2, wrap_angle
from forksight.uncertainty import nees_consistent, numerical_jacobian
from services.fusion.sync import (
    Motion,
    arc_motion,
    beam_time_offset,
    compensate,
    laser_motion,
    match_by_time,
)

VL = Pose2(0.05, 0.01, 0.02)


@pytest.mark.parametrize("v,w,dt", [(1.0, 0.0, 0.1), (0.8, 0.4, -0.07), (0.3, 1e-6, 0.05)])
def test_motion_jacobians_match_numerical(v, w, dt):
    x = [v, w, dt]
    Jn = numerical_jacobian(lambda z: arc_motion(*z)[0].as_array(), x, 1e-6, angle_outputs=[2])
    assert np.allclose(arc_motion(v, w, dt)[1], Jn, atol=1e-7)
    Jn = numerical_jacobian(lambda z: laser_motion(VL, *z)[0].as_array(), x, 1e-6,
                            angle_outputs=[2])
    assert np.allclose(laser_motion(VL, v, w, dt)[1], Jn, atol=1e-7)


def test_straight_motion_is_v_dt():
    pose, _ = arc_motion(1.0, 0.0, 0.1)
    assert np.allclose(pose.as_array(), [0.1, 0.0, 0.0])


def test_compensation_recovers_pallet_at_camera_instant():
    """Driving at 1 m/s toward a pallet 3 m ahead; the image is 100 ms after the scan."""
    v, w, dt = 1.0, 0.2, 0.1
    pallet_world = Pose2(3.0, 0.4, 0.1)
    veh_l = Pose2(0.0, 0.0, 0.0)
    veh_c = veh_l.compose(arc_motion(v, w, dt)[0])
    at = lambda veh: VL.inverse().compose(veh.inverse().compose(pallet_world)).as_array()  # noqa: E731
    p_l, p_c = at(veh_l), at(veh_c)
    assert np.hypot(*(p_l - p_c)[:2]) > 0.09  # uncompensated error ≈ v·δt
    comp = compensate(p_l, np.eye(3) * 1e-6, VL, Motion(v, w, np.zeros((3, 3))), dt)
    assert np.allclose(comp.pose, p_c, atol=1e-9)


def test_compensated_covariance_is_honest():
    rng = np.random.default_rng(3)
    pallet_world = Pose2(3.0, -0.5, -0.2)
    C_p = np.diag([0.01, 0.012, 0.01]) ** 2
    M = Motion(1.0, 0.3, np.diag([0.03, 0.04, 0.005]) ** 2)
    dt = 0.1
    errs = []
    covs = []
    for _ in range(400):
        tv, tw, tdt = np.array([M.v, M.omega, dt]) + rng.multivariate_normal(np.zeros(3), M.cov)
        veh_c = arc_motion(tv, tw, tdt)[0]
        p_l = VL.inverse().compose(pallet_world).as_array()
        truth_c = VL.inverse().compose(veh_c.inverse().compose(VL.compose(Pose2.from_array(p_l))))
        meas = p_l + rng.multivariate_normal(np.zeros(3), C_p)
        comp = compensate(meas, C_p, VL, M, dt)
        e = comp.pose - truth_c.as_array()
        e[2] = wrap_angle(e[2])
        errs.append(e)
        covs.append(comp.cov)
    ok, m, band = nees_consistent(np.array(errs), np.array(covs))
    assert ok, (m, band)


def test_match_by_time():
    pairs = match_by_time([0, 100, 250, 1000], [90, 240, 30], max_dt_ns=50)
    assert pairs == [(0, 2, 30), (1, 0, -10), (2, 1, -10)]


def test_compensation_agrees_with_the_simulator_camera_at_image_time():
    """A moving, asynchronous scenario: the laser pose compensated to the camera instant and
    projected must land where the simulator's camera (pose at scan time + asynchrony) sees
    the face centre at the scan plane; uncompensated it is several pixels off."""
    from calibration.file import default_calibration
    from forksight.sim.scenarios import random_scenario
    from services.fusion.projection import intrinsic_vector, project_camera_points
    from services.fusion.synthetic import true_pixel

    cal = default_calibration()
    scn = random_scenario(3, n_pallets=1, velocity=(1.0, 0.2), asynchrony_s=0.08,
                          distractors=False, warehouse=False)
    p = scn.scene.pallets[0]
    wtl = scn.world_T_laser(0.0).to_pose2()
    rel = wtl.inverse().compose(p.pose).as_array()  # pallet in the laser frame at scan time
    world_pt = np.array([[p.pose.x, p.pose.y, float(scn.world_T_laser(0.0).t[2])]])
    pc = scn.world_T_camera().inverse().transform_points(world_pt)
    ref = project_camera_points(intrinsic_vector(cal.intrinsics), pc)[0]
    comp = compensate(rel, np.eye(3) * 1e-6, cal.vehicle_T_laser_pose,
                      Motion(1.0, 0.2, np.zeros((3, 3))), 0.08)
    got = true_pixel(cal, [comp.pose[:2]], z=0.0)[0][0]  # scan-plane point, as `ref`
    naive = true_pixel(cal, [rel[:2]], z=0.0)[0][0]
    assert np.hypot(*(got - ref)) < 0.01
    assert np.hypot(*(naive - ref)) > 3.0


def test_pallet_is_measured_at_its_beam_time_not_the_scan_stamp():
    """Moving at 1 m/s: the real laser identifier on a simulated scan sees the pallet where
    it was when its own beams fired (stamp + bearing share of the period), ~3 cm from where
    it was at the stamp (first beam). fuse() compensates from that instant."""
    from calibration.file import default_calibration
    from forksight.sim.capture import capture, ground_truth
    from forksight.sim.scenarios import random_scenario
    from services.laser.identifier import identify

    cal = default_calibration()
    found = 0
    for seed in range(4):
        scn = random_scenario(seed, n_pallets=1, velocity=(1.0, 0.2), distractors=False,
                              warehouse=False, distance=(2.0, 3.5), yaw_deg=(-10, 10))
        cap = capture(scn, n_scans=1, image=False)
        p = ground_truth(scn, cap)["pallets"][0]["laser"]
        truth = np.array([p["x"], p["y"], p["theta"]])
        ids = identify(cap.scans, "epal")
        if not ids:
            continue
        found += 1
        m = scn.laser_model
        tb = beam_time_offset([truth[:2]], m.start_angle, m.period_s)[0]
        assert 0.02 < tb < 0.04  # straight ahead: about a quarter of the 120 ms period
        L, _ = laser_motion(cal.vehicle_T_laser_pose, 1.0, 0.2, tb)
        at_beam = L.compose(Pose2.from_array(truth)).as_array()
        assert np.hypot(*(ids[0].pose[:2] - truth[:2])) > 0.02
        assert np.hypot(*(ids[0].pose[:2] - at_beam[:2])) < 0.012
    assert found >= 3


def test_beam_time_offset_follows_the_bearing():
    m = beam_time_offset([[1.0, 0.0], [0.0, 1.0], [1.0, -1.0]], -np.pi / 2, 0.1)
    assert np.allclose(m, [0.025, 0.05, 0.0125])
