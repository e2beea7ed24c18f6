"""The ground-plane consistency check (services/camera/ground.py): its geometry against the
simulator's projection, the fit, the file and its checks, and its place in the identifier."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import yaml

from forksight.errors import InputError
from forksight.sim.rig import Rig
from services.camera import ground as G
from services.camera.cli import DEFAULT_CAMERA_YAML, load_camera_config
from services.camera.identifier import CameraIdentifier


def _geometry() -> G.FloorGeometry:
    r = Rig()
    k = r.intrinsics.K
    return G.FloorGeometry(float(r.camera_xyzrpy[2]), float(r.camera_xyzrpy[4]),
                           float(k[1, 1]), float(k[1, 2]))


def _project_rows(dist: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Rows of floor-frame points (straight ahead at ``dist``, height ``z``) through the
    simulator's own rig transform and pinhole (no distortion) — an independent path."""
    r = Rig()
    cam = r.vehicle_T_camera
    p = np.stack([dist + cam.t[0], np.zeros_like(dist), z], axis=1)  # D from the camera
    pc = (p - cam.t) @ cam.R  # vehicle → optical frame
    k = r.intrinsics.K
    return k[1, 1] * pc[:, 1] / pc[:, 2] + k[1, 2]


def test_rows_and_distances_match_the_simulator_projection():
    g = _geometry()
    d = np.linspace(1.0, 8.0, 15)
    for z in (0.0, 0.072, 0.144):
        v = _project_rows(d, np.full_like(d, z))
        np.testing.assert_allclose(g.row(d, g.camera_height_m - z), v, atol=1e-9)
        np.testing.assert_allclose(g.distance(v, g.camera_height_m - z), d, rtol=1e-9)
    # at and above the horizon no point under the camera is seen
    assert np.isinf(g.distance(np.array([g.row(np.inf, 0.3) - 5.0]), 0.3)).all()


def _floor_boxes(g: G.FloorGeometry, rng: np.random.Generator, n: int, z_c: float, h: float,
                 jitter: float) -> np.ndarray:
    dist = rng.uniform(1.5, 6.0, n)
    top = g.row(dist, g.camera_height_m - z_c - h / 2)
    bot = g.row(dist, g.camera_height_m - z_c + h / 2)
    s = np.exp(rng.normal(0.0, jitter, n))  # the pyramid's scale steps
    c, half = 0.5 * (top + bot), 0.5 * (bot - top) * s
    u0 = rng.uniform(0, 500, n)
    return np.stack([u0, c - half, u0 + 4 * half, c + half], axis=1)


def test_fit_centres_on_the_boxes_and_keeps_floor_boxes():
    """Boxes 20 % taller than the face (a root window's margin), scale-jittered like the
    pyramid's steps: ρ₀ = log 1.2 and fresh boxes of the same law pass."""
    g = _geometry()
    b = _floor_boxes(g, np.random.default_rng(3), 2000, 0.072, 0.144 * 1.2, 0.02)
    chk, stats = G.fit(b, g, 0.144)
    assert chk.center == pytest.approx(np.log(1.2), abs=0.01)
    assert stats["robust_sigma"] == pytest.approx(0.02, rel=0.15)
    assert stats["rejected_faces"] <= 3
    fresh = _floor_boxes(g, np.random.default_rng(4), 500, 0.072, 0.144 * 1.2, 0.02)
    assert chk.consistent(fresh).mean() > 0.99
    # the same boxes 30 % smaller at the same rows are not
    c, h = 0.5 * (fresh[:, 1] + fresh[:, 3]), 0.35 * (fresh[:, 3] - fresh[:, 1])
    small = np.stack([fresh[:, 0], c - h, fresh[:, 2], c + h], axis=1)
    assert chk.consistent(small).mean() < 0.01
    with pytest.raises(ValueError, match="above the horizon"):
        G.fit(np.vstack([b, [[0.0, 0.0, 100.0, 20.0]]]), g, 0.144)
    # foreshortened (yawed) faces only ever shrink the box: the low limit follows them
    shrunk = b.copy()
    k = np.arange(len(b)) % 4 == 0
    c, h = 0.5 * (b[k, 1] + b[k, 3]), 0.5 * (b[k, 3] - b[k, 1]) * 0.85
    shrunk[k, 1], shrunk[k, 3] = c - h, c + h
    asym, _ = G.fit(shrunk, g, 0.144)
    assert asym.low < np.log(0.85) - 0.05 + 0.02 and asym.high < 0.05 + 0.1


def test_the_pitch_uncertainty_widens_the_limits_where_rays_are_shallow():
    """A floor box seen by a camera pitched 0.4° less than the check believes: at 6 m the
    nominal limits reject it; with the mount's σ = 0.2° (k = 2) they keep it, and the
    slack is k·σ·|∂ρ/∂pitch| — checked against a direct difference — growing with distance."""
    g = _geometry()
    true = replace(g, pitch_rad=g.pitch_rad - np.radians(0.4))
    tight = G.GroundCheck(g, 0.072, 0.144, 0.0, -0.05, 0.05)
    loose = replace(tight, pitch_std_rad=np.radians(0.2))
    boxes = []
    for d in (2.0, 4.0, 6.0):
        top = float(true.row(d, g.camera_height_m - 0.144))
        bot = float(true.row(d, g.camera_height_m))
        boxes.append([100.0, top, 400.0, bot])
    b = np.array(boxes)
    assert not tight.consistent(b)[2] and loose.consistent(b).all()
    slack = loose.pitch_slack(b)
    assert np.all(np.diff(slack) > 0)
    e = np.radians(0.2)
    direct = np.abs(tight.log_ratio(b, replace(g, pitch_rad=g.pitch_rad + e))
                    - tight.log_ratio(b, replace(g, pitch_rad=g.pitch_rad - e))) / 2
    np.testing.assert_allclose(slack, 2 * direct, rtol=0.02)


def test_a_box_of_the_wrong_size_for_its_row_is_rejected():
    """The eleventh round's plank stack: a deck 30 px tall at a row where the floor
    predicts ~50 px (a pallet 6 m away by its size, 3.9 m by its row)."""
    g = _geometry()
    chk = G.GroundCheck(g, 0.072, 0.144, 0.0, -0.2, 0.2)
    d = 3.9
    top = float(g.row(d, g.camera_height_m - 0.144))
    bot = float(g.row(d, g.camera_height_m))
    c = 0.5 * (top + bot)
    assert chk.reason((100.0, top, 300.0, bot)) is None
    small = (100.0, c - 0.3 * (bot - top), 220.0, c + 0.3 * (bot - top))
    msg = chk.reason(small)
    assert msg is not None and msg.startswith("not on the floor")
    # above the horizon nothing stands on the floor
    hz = float(g.row(np.inf, 0.3))
    assert not chk.consistent(np.array([[0.0, hz - 60, 200.0, hz - 10]]))[0]


def test_file_round_trip_and_bad_files(tmp_path):
    g = _geometry()
    chk = G.GroundCheck(g, 0.08, 0.16, 0.01, -0.3, 0.2, 0.003, 2.0)
    p = tmp_path / "ground.json"
    G.save(chk, p, {"fit": {"faces": 1}})
    assert G.load(p) == chk
    with pytest.raises(InputError, match="no such"):
        G.load(tmp_path / "nope.json")
    for bad in ({"format": "x"}, {**chk.to_dict(), "low": 0.1},
                {**chk.to_dict(), "pitch_std_rad": -1.0},
                {**chk.to_dict(), "geometry": {"fy": 1.0}}):
        (tmp_path / "bad.json").write_text(json.dumps(bad))
        with pytest.raises(InputError, match="not a camera ground-check file"):
            G.load(tmp_path / "bad.json")


def test_the_identifier_rejects_a_pallet_the_file_says_cannot_stand_there(
        tmp_path, simulated_pallet):
    """The same simulated pallet: kept with the rig's true geometry, rejected by a file
    that puts the camera 1 m higher (its floor row then predicts a smaller box)."""
    img = simulated_pallet(5, 0.0, 2.5)
    _, det = load_camera_config(DEFAULT_CAMERA_YAML)
    g = _geometry()
    true = tmp_path / "true.json"
    G.save(G.GroundCheck(g, 0.072, 0.144, 0.0, -0.25, 0.25), true)
    wrong = tmp_path / "wrong.json"
    G.save(G.GroundCheck(replace(g, camera_height_m=1.5), 0.072, 0.144, 0.0, -0.25, 0.25),
           wrong)
    ok = CameraIdentifier.load(None, replace(det, ground_model=str(true))).identify(img)
    assert [d.accepted for d in ok].count(True) == 1
    bad = CameraIdentifier.load(None, replace(det, ground_model=str(wrong))).identify(img)
    assert not any(d.accepted for d in bad)
    assert any((d.reason or "").startswith("not on the floor") for d in bad)


def test_camera_yaml_refuses_a_ground_file_of_another_camera(tmp_path):
    g = replace(_geometry(), fy=900.0)
    G.save(G.GroundCheck(g, 0.072, 0.144, 0.0, -0.2, 0.2), tmp_path / "g.json")
    data = yaml.safe_load(DEFAULT_CAMERA_YAML.read_text())
    det = data["pallet_detector"]
    for k, v in det.items():
        if isinstance(v, str) and v.startswith("models/"):
            det[k] = str(DEFAULT_CAMERA_YAML.parent / v)
    det["ground_model"] = str(tmp_path / "g.json")
    y = tmp_path / "camera.yaml"
    y.write_text(yaml.safe_dump(data))
    with pytest.raises(InputError, match="fitted for f_y 900.00"):
        load_camera_config(y)


def test_train_camera_ground_cli(tmp_path, cli):
    """Bad input exits 2 with one line; kept face rows (the covariance's --rows) are fitted
    without rendering a scene, and the file the command writes loads."""
    for argv, msg in ((["--profile", "nope"], "--profile"), (["--keep", "0.2"], "--keep"),
                      (["--out", str(tmp_path / "no" / "g.json")], "no such directory")):
        code, _, err = cli(["train", "camera-ground", *argv])
        assert code == 2 and msg in err and err.strip().count("\n") == 0
    g = _geometry()
    b = _floor_boxes(g, np.random.default_rng(9), 400, 0.072, 0.144 * 1.15, 0.03)
    rows = tmp_path / "rows.json"
    rows.write_text(json.dumps([{"cls": "normal", "bbox": list(map(float, x))} for x in b]))
    out = tmp_path / "g.json"
    code, stdout, _ = cli(["train", "camera-ground", "--rows", str(rows), "--out", str(out)])
    assert code == 0
    chk = G.load(out)
    assert chk.center == pytest.approx(np.log(1.15), abs=0.01)
    assert chk.geometry == g  # the rig's mounting, the camera YAML's f_y and c_y
    assert json.loads(stdout)["fit"]["rejected_by_class"]["normal"][1] == 400


def test_the_check_reads_full_frame_rows_under_a_roi(tmp_path, simulated_pallet):
    """With the floor-band ROI the boxes come back in full-frame rows, and the check must
    judge those: the pallet is kept with the ROI as without it (a check fed ROI rows would
    put its box 240 rows too high and reject it)."""
    img = simulated_pallet(5, 0.0, 2.5)
    _, det = load_camera_config(DEFAULT_CAMERA_YAML)
    g = _geometry()
    f = tmp_path / "g.json"
    G.save(G.GroundCheck(g, 0.072, 0.144, 0.0, -0.25, 0.25), f)
    full = CameraIdentifier.load(None, replace(det, ground_model=str(f))).identify(img)
    roi = CameraIdentifier.load(None, replace(det, ground_model=str(f), roi=(240, 490)))
    band = roi.identify(img)
    assert [d.accepted for d in full].count(True) == 1
    assert [d.accepted for d in band].count(True) == 1
    b = next(d for d in band if d.accepted).bbox
    chk = roi.ground
    assert chk.reason(b) is None  # judged in full-frame rows it stands on the floor …
    assert chk.reason((b[0], b[1] - 240, b[2], b[3] - 240)) is not None  # … in ROI rows not
