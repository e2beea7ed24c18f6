"""`forksight identify laser` files, --batch and bad input."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from forksight.cli.main import main
from forksight.formats import write_scan, write_scans_jsonl
from forksight.geometry import Pose2

sys.path.insert(0, str(Path(__file__).parent))
from helpers import laser_pose_scans, pallet_in_front  # noqa: E402


def _run(argv, capsys):
    with pytest.raises(SystemExit) as ex:
        main(argv)
    out = capsys.readouterr()
    return ex.value.code or 0, out.out, out.err


def test_identify_files_and_batch(tmp_path, capsys) -> None:
    rng = np.random.default_rng(3)
    sc = pallet_in_front(rng, 2.5, 0.2, 10.0)
    scans, truth = laser_pose_scans(sc, Pose2(), 3, rng)
    files = []
    for i, s in enumerate(scans):
        files.append(tmp_path / f"s{i}.json")
        write_scan(s, files[-1])
    code, out, _ = _run(["identify", "laser", *map(str, files)], capsys)
    assert code == 0
    items = json.loads(out)["identifications"]
    assert len(items) == 1
    it = items[0]
    assert abs(it["x"] - truth[0][0]) < 0.05 and abs(it["theta"] - truth[0][2]) < 0.05
    assert np.asarray(it["covariance"]).shape == (3, 3)
    assert set(it["quality"]) >= {"n_points", "coupled_ratio", "residual_rms"}
    empty = laser_pose_scans(pallet_in_front(rng, 9.0), Pose2(), 2, rng)[0]
    write_scans_jsonl(scans + empty, tmp_path / "b.jsonl")
    code, out, _ = _run(["identify", "laser", "--batch", str(tmp_path / "b.jsonl"),
                         "--scans", "1"], capsys)
    lines = [json.loads(x) for x in out.splitlines()]
    assert code == 0 and [x["index"] for x in lines] == [0, 1, 2, 3, 4]
    assert [len(x["identifications"]) for x in lines][3:] == [0, 0]


def test_bad_input_exits_2_naming_file_and_line(tmp_path, capsys) -> None:
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"timestamp": {"sec": 0, "nsec": 0}, "start_angle": 0, "end_angle": 1, '
                   '"ranges": [1, 2, 3]}\n{"oops": 1}\n')
    code, out, err = _run(["identify", "laser", "--batch", str(bad)], capsys)
    assert code == 2 and f"{bad}:2" in err and "Traceback" not in err
    code, _, err = _run(["identify", "laser", str(tmp_path / "missing.json")], capsys)
    assert code == 2 and "missing.json" in err
    code, _, err = _run(["identify", "laser", str(bad), "--pallet", "nope"], capsys)
    assert code == 2 and "nope" in err
