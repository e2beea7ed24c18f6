"""Wire messages: envelopes, covariance validation, JSON round trips."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from forksight.messages import (
    CameraIdentification,
    Decision,
    FusedIdentification,
    LaserIdentification,
    Odometry,
    PickDecision,
    PickOutcome,
    Timestamp,
)

COV3 = [[1e-4, 0.0, 0.0], [0.0, 1e-4, 0.0], [0.0, 0.0, 1e-3]]


def _laser(**kw):
    args = dict(x=3.0, y=0.1, theta=0.05, covariance=COV3, timestamp=Timestamp(sec=5, nsec=7))
    args.update(kw)
    return LaserIdentification(**args)


def test_timestamp_ns_round_trip():
    t = Timestamp.from_ns(12_345_678_901)
    assert (t.sec, t.nsec) == (12, 345_678_901) and t.ns == 12_345_678_901
    with pytest.raises(ValidationError):
        Timestamp(sec=1, nsec=1_000_000_000)
    with pytest.raises(ValidationError):
        Timestamp(sec=-1, nsec=0)


@pytest.mark.parametrize(
    "cov",
    [
        [[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],  # asymmetric
        [[1.0, 0.0], [0.0, 1.0]],  # wrong shape
        [[float("nan"), 0, 0], [0, 1, 0], [0, 0, 1]],  # non-finite
        [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],  # ragged rows
    ],
)
def test_bad_covariance_rejected(cov):
    with pytest.raises((ValidationError, ValueError)):
        _laser(covariance=cov)


def test_laser_identification_round_trip_and_envelope():
    a = _laser()
    b = LaserIdentification.model_validate_json(a.model_dump_json())
    assert b == a and b.t_ns == 5_000_000_007
    np.testing.assert_allclose(b.cov, COV3)
    np.testing.assert_allclose(b.pose, [3.0, 0.1, 0.05])
    assert a.id != _laser().id  # unique ids
    assert a.frame_id == "laser" and a.agv == "agv0"
    with pytest.raises(ValidationError):
        LaserIdentification.model_validate({**a.model_dump(), "bogus": 1})


def test_camera_fused_decision_outcome_messages():
    cam = CameraIdentification(
        bbox=(1, 2, 30, 40),
        peak=(10, 20),
        covariance=[[4.0, 0.0], [0.0, 9.0]],
        score=1.2,
        accepted=True,
    )
    with pytest.raises(ValidationError):
        CameraIdentification(
            bbox=(1, 2, 3, 4), peak=(1, 1), covariance=COV3, score=0, accepted=False
        )
    fused = FusedIdentification(
        laser=_laser(), camera=cam, distance=3.0, visible=True, confirmed=True
    )
    assert FusedIdentification.model_validate_json(fused.model_dump_json()) == fused
    dec = PickDecision(request_id="r1", decision=Decision.PICK, p_safe=0.999)
    assert PickDecision.model_validate_json(dec.model_dump_json()).decision is Decision.PICK
    with pytest.raises(ValidationError):
        PickOutcome(decision_id=dec.id, result="picked", action_status="DONE")
    odo = Odometry(pose=(0, 0, 0), covariance=COV3)
    assert odo.frame_id == "world"
