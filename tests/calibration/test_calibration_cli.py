"""CLI: simulated dataset → `forksight calibrate camera` → calibration file; bad input → exit 2."""

import json

import pytest

from calibration.file import load_calibration
from forksight.cli.main import main


def test_sim_dataset_then_calibrate_camera(tmp_path, capsys):
    ds = tmp_path / "cam"
    with pytest.raises(SystemExit) as ex:
        main(["sim", "calib-dataset", "camera", "--out", str(ds), "--seed", "4", "--count", "8"])
    assert ex.value.code == 0
    capsys.readouterr()
    out = tmp_path / "agv7.yaml"
    with pytest.raises(SystemExit) as ex:
        main(["calibrate", "camera", str(ds), "--out", str(out)])
    assert ex.value.code == 0
    summary = json.loads(capsys.readouterr().out)
    cal = load_calibration(out)
    assert cal.agv == "agv7"
    assert cal.intrinsics.fx == pytest.approx(summary["params"]["fx"])
    assert cal.intrinsics.K_std[0, 0] == pytest.approx(summary["sigmas"]["fx"])
    assert cal.source["camera"]["images"] == 8


def test_bad_dataset_exits_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as ex:
        main(["calibrate", "vehicle-laser", str(tmp_path), "--out", str(tmp_path / "x.yaml")])
    assert ex.value.code == 2
    assert "dataset.yaml" in capsys.readouterr().err
