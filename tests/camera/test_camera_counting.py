"""The evaluation's counting (evaluate.score_image), shared by eval, calibration and the
control benchmark, on hand-made identifications with known answers."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from forksight.messages import CameraIdentification
from services.camera.evaluate import EvalConfig, score_image


def _truth(bbox, d=3.0, yaw_deg=0.0, visible=True):
    u0, v0, u1, v1 = bbox
    return SimpleNamespace(bbox=bbox, face_center_px=(0.5 * (u0 + u1), 0.5 * (v0 + v1)),
                           distance=d, yaw=np.radians(yaw_deg), visible=visible)


def _ident(bbox, peak, accepted=True):
    return CameraIdentification(bbox=bbox, peak=peak, covariance=[[4.0, 0.0], [0.0, 4.0]],
                                score=1.0, accepted=accepted)


def test_score_image_counts_like_the_evaluation():
    a = _truth((100.0, 100.0, 300.0, 150.0))  # counted, centre (200, 125)
    far = _truth((400.0, 100.0, 500.0, 125.0), d=4.5)  # outside 1.5–4 m: not counted
    yawed = _truth((100.0, 300.0, 300.0, 350.0), yaw_deg=20.0)  # outside ±15°
    good_b = _truth((600.0, 100.0, 800.0, 150.0))  # counted, centre (700, 125)
    partial = _truth((100.0, 500.0, 200.0, 550.0), visible=False)
    ids = [
        _ident((102.0, 101.0, 298.0, 151.0), (207.0, 126.0)),  # on a, 7.1 px: good
        _ident((90.0, 95.0, 310.0, 155.0), (214.0, 125.0)),  # on a, worse: not the match
        _ident((400.0, 100.0, 500.0, 125.0), (450.0, 112.0)),  # on `far`: claimed, no FP
        _ident((600.0, 100.0, 800.0, 150.0), (712.0, 125.0)),  # on good_b, 12 px: not good
        _ident((100.0, 500.0, 200.0, 550.0), (150.0, 525.0)),  # on the partial face: no FP
        _ident((900.0, 600.0, 1000.0, 620.0), (950.0, 610.0)),  # on nothing: FP
        _ident((900.0, 700.0, 1000.0, 720.0), (950.0, 710.0), accepted=False),  # rejected
        _ident((150.0, 300.0, 250.0, 330.0), (200.0, 318.0)),  # IoU 0.3 with yawed: claimed
    ]
    faces, fp = score_image(ids, [a, far, yawed, good_b, partial], EvalConfig())
    assert [f.truth for f in faces] == [a, good_b]
    assert faces[0].good and faces[0].match is ids[0]
    np.testing.assert_allclose(faces[0].error, [7.0, 1.0])
    assert not faces[1].good and faces[1].match is ids[3]
    assert fp == 1
    # a face whose only overlapping identification is rejected is counted, unmatched
    faces, fp = score_image([ids[6]], [_truth((900.0, 700.0, 1000.0, 720.0))], EvalConfig())
    assert len(faces) == 1 and faces[0].match is None and not faces[0].good and fp == 0
