"""Calibration file and dataset readers: a malformed or missing field is an error naming it."""

import copy

import pytest
import yaml

from calibration.datasets import (
    read_camera_dataset,
    read_laser_camera_dataset,
    write_laser_camera_dataset,
)
from calibration.file import (
    calibration_from_dict,
    default_calibration,
    load_calibration,
    save_calibration,
)
from forksight.errors import InputError
from forksight.sim.calib_datasets import laser_camera_dataset


def test_round_trip(tmp_path):
    cal = default_calibration("agvX")
    save_calibration(cal, tmp_path / "agvX.yaml")
    back = load_calibration(tmp_path / "agvX.yaml")
    assert back.version == cal.version


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda d: d.pop("laser_camera"), "laser_camera"),
        (lambda d: d["laser_camera"].pop("covariance"), "covariance"),
        (
            lambda d: d["vehicle_laser"].__setitem__("covariance", [[1, 0], [0, 1]]),
            "vehicle_laser.covariance",
        ),
        (lambda d: d["vehicle_laser"].__setitem__("pose", [0, "a", 0]), "vehicle_laser.pose"),
        (lambda d: d.__setitem__("schema_version", 7), "schema_version"),
        (lambda d: d["camera"].pop("camera_matrix"), "camera_matrix"),
    ],
)
def test_bad_calibration_names_the_field(mutate, field):
    d = copy.deepcopy(default_calibration().to_dict())
    mutate(d)
    with pytest.raises(InputError, match=field):
        calibration_from_dict(d, "agv0.yaml")


def test_missing_file_is_input_error(tmp_path):
    with pytest.raises(InputError, match="cannot read"):
        load_calibration(tmp_path / "nope.yaml")


def test_dataset_errors_name_the_field(tmp_path):
    ds = laser_camera_dataset(3, n_pairs=3)
    root = write_laser_camera_dataset(ds, tmp_path / "lc")
    meta = yaml.safe_load((root / "dataset.yaml").read_text())
    meta["pairs"][1]["beams"] = [[5000, 5010]]
    (root / "dataset.yaml").write_text(yaml.safe_dump(meta))
    with pytest.raises(InputError, match=r"pairs\[1\].*beams"):
        read_laser_camera_dataset(root)
    meta["pairs"][1].pop("beams")
    meta.pop("board")
    (root / "dataset.yaml").write_text(yaml.safe_dump(meta))
    with pytest.raises(InputError, match="board"):
        read_laser_camera_dataset(root)
    (tmp_path / "cam").mkdir()
    (tmp_path / "cam" / "dataset.yaml").write_text(
        "kind: camera\nboard: {cols: 9, rows: 6, square: 0.03}\n"
    )
    with pytest.raises(InputError, match="image_size"):
        read_camera_dataset(tmp_path / "cam")


def test_deployed_agv0_matches_the_simulated_rig_within_3_sigma():
    """deploy/calibration/agv0.yaml was calibrated from nominal-rig simulated datasets."""
    from pathlib import Path

    import numpy as np

    from forksight.geometry import wrap_angle
    from forksight.sim.rig import Rig

    cal = load_calibration(Path(__file__).parents[2] / "deploy/calibration/agv0.yaml")
    rig = Rig()
    e = cal.laser_T_camera - rig.laser_T_camera.as_xyzrpy()
    e[3:] = wrap_angle(e[3:])
    assert np.all(np.abs(e) <= 3 * np.sqrt(np.diag(cal.laser_T_camera_cov)))
    v = rig.vehicle_T_laser
    e = cal.vehicle_T_laser - np.array([v.t[0], v.t[1], 0.0])
    assert np.all(np.abs(e) <= 3 * np.sqrt(np.diag(cal.vehicle_T_laser_cov)))
    assert cal.intrinsics.K_std is not None and cal.intrinsics.K_std[0, 0] > 0
    assert set(cal.source) >= {"camera", "laser_camera", "vehicle_laser"}
