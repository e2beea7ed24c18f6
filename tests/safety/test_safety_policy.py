"""Decision policy branches and the thesis's 1° @ 5 m example (§6.2)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from forksight.formats import LaserScan
from forksight.geometry import Pose2
from forksight.messages import Decision, PickRequest
from forksight.profiles import fork_profile, pallet_profile
from services.safety.chain import chain_pose
from services.safety.montecarlo import entry_collides
from services.safety.policy import SafetyConfig, decide
from services.safety.synthetic import make_fused

GOOD_ID = (0.003, 0.003, np.deg2rad(0.2))


def _good_cal(cal):
    return replace(cal, vehicle_T_laser_cov=np.diag([0.001**2, 0.001**2, np.deg2rad(0.05) ** 2]))


def test_one_degree_at_five_metres_turns_pick_into_approach_or_reject(calibration):
    """A pallet at 5 m is PICKed with a well-calibrated mounting; the same scene with a
    mounting whose reported yaw is 1° off — and whose covariance honestly says so (σθ = 1°) —
    is not."""
    good = _good_cal(calibration)
    f = make_fused(5.0, 0.0, 0.0, GOOD_ID)
    d_good = decide(PickRequest(), [f], good, np.zeros((0, 2)))
    assert d_good.decision == Decision.PICK and d_good.p_safe >= 0.99
    honest = replace(
        good,
        vehicle_T_laser=good.vehicle_T_laser + [0.0, 0.0, np.deg2rad(1.0)],
        vehicle_T_laser_cov=np.diag([0.001**2, 0.001**2, np.deg2rad(1.0) ** 2]),
    )
    d_bad = decide(PickRequest(), [f], honest, np.zeros((0, 2)))
    assert d_bad.decision in (Decision.APPROACH, Decision.REJECT)
    assert d_bad.p_safe < 0.99


def test_one_degree_error_with_a_dishonest_covariance_would_hit_the_pallet(calibration):
    """Why the covariance must be honest: the 1° error reported with σθ = 0.05° still says
    PICK, and the true fork entry (ground truth) collides with a block (thesis Fig. 6.2)."""
    good = _good_cal(calibration)
    truth_v2l = good.vehicle_T_laser.copy()
    lying = replace(good, vehicle_T_laser=truth_v2l + [0.0, 0.0, np.deg2rad(1.0)])
    l2p = np.array([5.0, 0.0, 0.0])
    f = make_fused(*l2p, GOOD_ID)
    d = decide(PickRequest(), [f], lying, np.zeros((0, 2)))
    assert d.decision == Decision.PICK
    standoff = fork_profile().tine_length + SafetyConfig().standoff_margin
    ref_est = chain_pose(np.r_[lying.vehicle_T_laser, l2p], standoff)
    pallet_true = Pose2.from_array(truth_v2l).compose(Pose2.from_array(l2p))
    start = pallet_true.inverse().compose(Pose2.from_array(ref_est)).as_array()
    assert entry_collides(start, pallet_profile(), fork_profile(), standoff)[0]
    # and with the true mounting the same entry is clean
    ref_true = chain_pose(np.r_[truth_v2l, l2p], standoff)
    start_ok = pallet_true.inverse().compose(Pose2.from_array(ref_true)).as_array()
    assert not entry_collides(start_ok, pallet_profile(), fork_profile(), standoff)[0]


def test_no_pallet(calibration):
    d = decide(PickRequest(), [], calibration, np.zeros((0, 2)))
    assert d.decision == Decision.NO_PALLET and d.reasons and d.p_safe is None
    d = decide(PickRequest(target=(0.0, 3.0)), [make_fused(3.0)], calibration, np.zeros((0, 2)))
    assert d.decision == Decision.NO_PALLET and "target" in d.reasons[0]


def test_unconfirmed_is_rejected_with_reason(calibration):
    f = make_fused(2.5, 0.1, 0.05, GOOD_ID, confirmed=False)
    d = decide(PickRequest(), [f], calibration, np.zeros((0, 2)))
    assert d.decision == Decision.REJECT
    assert not d.flags.confirmed and d.flags.pallet
    assert any("not confirmed" in r for r in d.reasons)


def test_pick_carries_everything(calibration):
    f = make_fused(3.0, 0.2, 0.05, GOOD_ID)
    req = PickRequest(agv="agv7")
    d = decide(req, [f], calibration, np.zeros((0, 2)))
    assert d.decision == Decision.PICK
    assert d.flags.pallet and d.flags.forkable and d.flags.visible and d.flags.confirmed
    assert d.request_id == req.request_id and d.agv == "agv7"
    assert d.config_version.startswith(calibration.version + "+safety-")
    kinds = {i.kind for i in d.inputs}
    assert {
        "pick_request",
        "fused_identification",
        "laser_identification",
        "camera_identification",
        "scan",
    } <= kinds
    assert np.asarray(d.reference_covariance).shape == (3, 3)
    # the path starts at the vehicle and ends with the straight entry along the pallet axis
    path = np.asarray(d.path)
    np.testing.assert_allclose(path[0], [0, 0, 0], atol=1e-9)
    np.testing.assert_allclose(path[-1, 2], d.reference_pose[2], atol=1e-9)
    assert d.latency_ms is not None and d.latency_ms > 0
    assert SafetyConfig(p_pick=0.95).digest() != SafetyConfig().digest()


def test_obstacle_on_the_path_is_not_forkable(calibration):
    f = make_fused(3.5, 0.0, 0.0, GOOD_ID)
    # a post on the straight line half-way (laser frame)
    post = np.array([[1.2, 0.0], [1.21, 0.02], [1.2, -0.02]])
    d = decide(PickRequest(), [f], calibration, post)
    assert d.decision == Decision.REJECT and not d.flags.forkable
    assert any("footprint" in r for r in d.reasons)
    # the same obstacle well to the side does not matter
    d2 = decide(PickRequest(), [f], calibration, post + [0.0, 2.5])
    assert d2.decision == Decision.PICK


def test_something_in_the_opening_blocks_the_entry(calibration):
    f = make_fused(3.0, 0.0, 0.0, GOOD_ID)
    box = np.array([[3.05, 0.17], [3.05, 0.19], [3.05, 0.21]])  # an object in the left opening
    d = decide(PickRequest(), [f], calibration, box)
    assert d.decision == Decision.REJECT
    assert any("fork-entry" in r for r in d.reasons)
    # one lone return there (a mixed pixel at a block edge) does not block it
    d = decide(PickRequest(), [f], calibration, box[:1])
    assert d.decision == Decision.PICK


def test_approach_then_reject_by_probability(calibration):
    mid = (0.012, 0.012, np.deg2rad(1.0))
    f = make_fused(5.0, 0.0, 0.0, mid)
    d = decide(PickRequest(), [f], calibration, np.zeros((0, 2)))
    assert 0.5 <= d.p_safe < 0.99
    assert d.decision == Decision.APPROACH
    sp = np.asarray(d.standoff_pose)
    np.testing.assert_allclose(np.asarray(d.path)[-1], sp, atol=1e-3)
    pallet = calibration.vehicle_T_laser_pose.compose(Pose2(5.0, 0.0, 0.0))
    assert pallet.inverse().compose(Pose2.from_array(sp)).x == pytest.approx(
        -SafetyConfig().approach_standoff, abs=1e-9
    )
    # far worse identification: below p_min → REJECT
    d = decide(
        PickRequest(),
        [make_fused(5.0, 0, 0, (0.03, 0.03, np.deg2rad(2.0)))],
        calibration,
        np.zeros((0, 2)),
    )
    assert d.decision == Decision.REJECT and d.p_safe < 0.5
    # already close: approaching cannot help → REJECT
    d = decide(
        PickRequest(),
        [make_fused(2.0, 0, 0, (0.02, 0.02, np.deg2rad(1.0)))],
        calibration,
        np.zeros((0, 2)),
        SafetyConfig(p_min=0.01),
    )
    assert d.decision == Decision.REJECT and any("approach" in r for r in d.reasons)


def test_target_hint_and_confirmed_preference(calibration):
    near_unconf = make_fused(2.0, 0.0, 0.0, GOOD_ID, confirmed=False)
    far_conf = make_fused(3.0, 1.5, 0.0, GOOD_ID)
    d = decide(PickRequest(), [near_unconf, far_conf], calibration, np.zeros((0, 2)))
    assert any(i.id == far_conf.id for i in d.inputs)
    d = decide(
        PickRequest(target=(2.05, 0.0)), [near_unconf, far_conf], calibration, np.zeros((0, 2))
    )
    assert any(i.id == near_unconf.id for i in d.inputs) and d.decision == Decision.REJECT


def test_scan_argument_like_the_bus_service(calibration):
    n = 361
    scan = LaserScan(
        ranges=np.full(n, np.nan), start_angle=-np.pi / 2, end_angle=np.pi / 2, t_ns=123, id="scanX"
    )
    d = decide(
        request=PickRequest(),
        fused=[make_fused(3.0, 0, 0, GOOD_ID)],
        calibration=calibration,
        scan=scan,
        config=None,
    )
    assert d.decision == Decision.PICK
    assert any(i.kind == "scan" and i.id == "scanX" for i in d.inputs)
