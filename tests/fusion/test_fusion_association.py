"""Eq. 5.9 compatibility and the thesis's brute-force ambiguity rule."""

import numpy as np

from forksight.uncertainty import mahalanobis
from services.fusion.association import associate, corrected_peak, mahalanobis_matrix


def test_mahalanobis_matrix_sums_covariances():
    rng = np.random.default_rng(0)
    ml, mc = rng.normal(0, 10, (3, 2)), rng.normal(0, 10, (4, 2))
    A = rng.normal(size=(3, 2, 2))
    B = rng.normal(size=(4, 2, 2))
    Cl = A @ A.transpose(0, 2, 1) + np.eye(2)
    Cc = B @ B.transpose(0, 2, 1) + np.eye(2)
    D = mahalanobis_matrix(ml, Cl, mc, Cc)
    for i in range(3):
        for j in range(4):
            assert np.isclose(D[i, j], mahalanobis(ml[i] - mc[j], Cl[i] + Cc[j]))


def test_unique_pairs_confirmed():
    D = np.array([[0.5, 9.0], [8.0, 1.2]])
    a = associate(D, 3.0)
    assert a.match.tolist() == [0, 1]
    assert not a.ambiguous_laser.any() and not a.ambiguous_camera.any()


def test_laser_compatible_with_two_cameras_rejects_all_involved():
    D = np.array([[0.5, 2.0, 9.0], [9.0, 9.0, 1.0]])
    a = associate(D, 3.0)
    assert a.match.tolist() == [-1, 2]  # laser 0 rejected, the unrelated pair survives
    assert a.ambiguous_laser.tolist() == [True, False]
    assert a.ambiguous_camera.tolist() == [True, True, False]


def test_camera_compatible_with_two_lasers_rejects_all_involved():
    # camera 0 matches lasers 0 and 1; laser 1 is also uniquely compatible with... nothing else
    D = np.array([[1.0, 9.0], [2.5, 9.0], [9.0, 0.2]])
    a = associate(D, 3.0)
    assert a.match.tolist() == [-1, -1, 1]
    assert a.ambiguous_laser.tolist() == [True, True, False]
    assert a.ambiguous_camera.tolist() == [True, False]


def test_chain_propagates_rejection_to_partners():
    # laser 0 ↔ camera 0 unique on laser 0's row, but camera 0 also matches laser 1, which
    # also matches camera 1: every identification touching an ambiguous one is rejected.
    D = np.array([[1.0, 9.0], [1.0, 1.0]])
    a = associate(D, 3.0)
    assert a.match.tolist() == [-1, -1]
    assert a.ambiguous_camera.tolist() == [True, True]


def test_threshold_is_configurable_and_masks_exclude():
    D = np.array([[2.5]])
    assert associate(D, 3.0).match[0] == 0
    assert associate(D, 2.0).match[0] == -1
    assert associate(D, 3.0, laser_mask=[False]).match[0] == -1


def test_pre_fusion_correction_eq_5_10():
    p = corrected_peak([[100.0, 200.0]], [[50.0, 180.0, 250.0, 220.0]], (0.05, 0.12))
    assert np.allclose(p, [[110.0, 204.8]])
