"""Ground truth recovered within the reported uncertainty on small simulated datasets."""

from dataclasses import replace

import numpy as np
import pytest

from calibration.camera import calibrate_camera, intrinsics_vector
from calibration.laser_camera import calibrate_laser_camera
from calibration.vehicle_laser import calibrate_vehicle_laser
from forksight.formats import intrinsics_from_dict
from forksight.geometry import wrap_angle
from forksight.sim.calib_datasets import camera_dataset, laser_camera_dataset, vehicle_laser_dataset


@pytest.fixture(scope="module")
def camera_result():
    ds = camera_dataset(11, n_images=10)
    return ds, calibrate_camera(ds)


def test_camera_intrinsics_within_3_sigma(camera_result):
    ds, cal = camera_result
    truth = intrinsics_vector(intrinsics_from_dict(ds.truth["intrinsics"]))
    err = (cal.params - truth)[:8]
    assert np.all(np.abs(err) <= 3 * cal.sigmas[:8]), err / cal.sigmas[:8]
    # our full covariance has OpenCV's σ on its diagonal; the σ land in the camera_info
    np.testing.assert_allclose(np.sqrt(np.diag(cal.cov)), cal.sigmas[:8], rtol=1e-3)
    assert cal.intrinsics.K_std[0, 0] == pytest.approx(cal.sigmas[0])
    assert cal.intrinsics.D_std[0] == pytest.approx(cal.sigmas[4])
    assert cal.rms < 0.5


@pytest.fixture(scope="module")
def lc_dataset():
    return laser_camera_dataset(21, n_pairs=10)


def test_laser_camera_within_3_sigma(lc_dataset):
    cal = calibrate_laser_camera(lc_dataset)
    err = cal.laser_T_camera - np.asarray(lc_dataset.truth["laser_T_camera"])
    err[3:] = wrap_angle(err[3:])
    sig = np.sqrt(np.diag(cal.cov))
    assert np.all(np.abs(err) <= 3 * sig), err / sig
    assert np.linalg.norm(err[:3]) < 0.02
    # the linear Zhang–Pless step alone is already close (it seeds LM, not the guess)
    lin = cal.linear_init - np.asarray(lc_dataset.truth["laser_T_camera"])
    assert np.linalg.norm(lin[:3]) < 0.1


def test_laser_camera_manual_beams_and_no_guess(lc_dataset):
    auto = calibrate_laser_camera(lc_dataset)
    ds = lc_dataset
    manual = [[(int(v.beams.min()), int(v.beams.max()))] for v in auto.views]
    ds_manual = type(ds)(
        ds.board, ds.intrinsics, ds.laser, ds.images, ds.scans, ds.names, manual, None, ds.truth
    )
    cal = calibrate_laser_camera(ds_manual)
    assert np.allclose(cal.laser_T_camera, auto.laser_T_camera, atol=3e-3)
    ds_noguess = type(ds)(
        ds.board,
        ds.intrinsics,
        ds.laser,
        ds.images,
        ds.scans,
        ds.names,
        [None] * len(ds.names),
        None,
        ds.truth,
    )
    cal2 = calibrate_laser_camera(ds_noguess)
    err = cal2.laser_T_camera - np.asarray(ds.truth["laser_T_camera"])
    assert np.all(np.abs(err) <= 3 * np.sqrt(np.diag(cal2.cov)))


@pytest.fixture(scope="module")
def vl_dataset():
    return vehicle_laser_dataset(31)


def test_vehicle_laser_default_path_targets(vl_dataset):
    ds = vl_dataset
    cal = calibrate_vehicle_laser(ds)
    err = cal.vehicle_T_laser - np.asarray(ds.truth["vehicle_T_laser"])
    err[2] = wrap_angle(err[2])
    sig = np.sqrt(np.diag(cal.cov))
    assert np.all(np.abs(err) <= 3 * sig), err / sig
    assert np.hypot(err[0], err[1]) <= 0.01 and abs(np.degrees(err[2])) <= 0.3
    # the solution is found from the identity: the true mounting is far from it
    assert np.hypot(*ds.truth["vehicle_T_laser"][:2]) > 0.01


def test_vehicle_laser_with_global_localisation(vl_dataset):
    """Same scans, vehicle poses from a localisation with constant independent σ."""
    rng = np.random.default_rng(3)
    sig = np.array([0.004, 0.004, 0.002])
    truth = np.asarray(vl_dataset.truth["vehicle_stops"])
    ds = replace(vl_dataset, source="localization", ticks=None, odometry=None,
                 stops=truth + rng.normal(0, 1, truth.shape) * sig, localization_sigma=sig)
    cal = calibrate_vehicle_laser(ds)
    err = cal.vehicle_T_laser - np.asarray(ds.truth["vehicle_T_laser"])
    err[2] = wrap_angle(err[2])
    s = np.sqrt(np.diag(cal.cov))
    assert np.all(np.abs(err) <= 3 * s), err / s
    assert s[0] > 1e-4  # 4 mm pose noise cannot give a µm-level calibration
