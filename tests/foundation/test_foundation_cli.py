"""The CLI through a real subprocess: bad input gives exit 2 and one stderr line (no
traceback); good input gives deterministic, readable output files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from forksight.formats import iter_scans_jsonl, read_intrinsics, read_scan, scan_from_dict

ROOT = Path(__file__).resolve().parents[2]


def run(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "forksight", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
    )


def assert_clean_error(p: subprocess.CompletedProcess, needle: str) -> None:
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert lines[0].startswith("forksight: error:") and needle in lines[0]
    assert "Traceback" not in p.stderr


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("pallets:\n  - {x: 1, y: abc}\n", "pallets[0].y"),
        ("pallets: [\n", "invalid YAML"),
    ],
)
def test_bad_scenario_file(tmp_path, text, needle):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    assert_clean_error(run("sim", "scan", "--scenario", str(f)), needle)


def test_bad_arguments(tmp_path):
    assert_clean_error(run("sim", "scan", "--laser", "sick_s9000"), "sick_s9000")
    assert_clean_error(
        run("sim", "scene", "--out", str(tmp_path), "--scenario", "atlantis"), "atlantis"
    )
    assert_clean_error(run("sim", "image", "--out", str(tmp_path / "x.txt")), ".png")


def test_scan_stdout_is_foxglove_json_and_deterministic(tmp_path):
    from forksight.sim.capture import scan_scenario
    from forksight.sim.scenarios import load_scenario

    a = run("sim", "scan", "--seed", "4")
    assert a.returncode == 0, a.stderr
    # the CLI prints exactly what the library computes for the same scenario and seed
    (ref,), _ = scan_scenario(load_scenario("single_pallet", seed=4), 1)
    assert json.loads(a.stdout) == json.loads(json.dumps(ref.to_dict()))
    scan = scan_from_dict(json.loads(a.stdout))
    assert scan.ranges.size == 761 and scan.valid.sum() > 600
    assert len(json.loads(a.stdout)["intensities"]) == 761
    out = tmp_path / "s.jsonl"
    p = run(
        "sim",
        "scan",
        "--scenario",
        "two_pallets",
        "--scans",
        "3",
        "--out",
        str(out),
        "--laser",
        "sick_nanoscan3",
    )
    assert p.returncode == 0, p.stderr
    scans = list(iter_scans_jsonl(out))
    assert len(scans) == 3 and scans[0].ranges.size == 1619
    assert scans[2].t_ns - scans[0].t_ns == 2 * 40_000_000


def test_scene_and_demo_write_real_files(tmp_path):
    p = run("sim", "scene", "--out", str(tmp_path / "scene"), "--seed", "2")
    assert p.returncode == 0, p.stderr
    files = json.loads(p.stdout)["files"]
    scan = read_scan(files["scan"])
    cam = read_intrinsics(files["camera_info"])
    assert (cam.width, cam.height) == (1024, 768)
    truth = json.loads(Path(files["ground_truth"]).read_text())
    (pal,) = truth["pallets"]
    assert pal["laser"] == {"x": 3.0, "y": 0.0, "theta": 0.0}
    assert pal["laser_block_beams"] > 20 and truth["scan"]["beams"] == scan.ranges.size
    if "image" in files:  # the camera renderer is present
        assert Path(files["image"]).stat().st_size > 10_000
        assert pal["camera"]["visible"] is True
        u0, v0, u1, v1 = pal["camera"]["bbox"]
        u, v = pal["camera"]["face_center_px"]
        assert u0 < u < u1 and v0 < v < v1
    d = run("sim", "demo", "--out", str(tmp_path / "demo"), "--scenario", "two_pallets")
    assert d.returncode == 0, d.stderr
    assert "761 beams" in d.stdout and "2 of 2 pallets in view" in d.stdout
    assert (tmp_path / "demo" / "scan.json").is_file()
