"""The fork-pocket openings check (services/camera/openings.py): the statistic on simulated
pallets against a solid face of the same outline, its fit, the file and its checks, and its
place in the identifier."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from forksight.errors import InputError
from services.camera import openings as O
from services.camera.cli import DEFAULT_CAMERA_YAML, load_camera_config
from services.camera.identifier import CameraIdentifier


def _pallet_and_solid(seed: int, distance: float, yaw_deg: float = 0.0
                      ) -> tuple[np.ndarray, np.ndarray, tuple[float, ...]]:
    """Grey images of one simulated pallet and of the same scene with a solid wooden block
    of the pallet's outline in its place (a plank stack's sleeper), and the face's box."""
    from forksight.sim.camera import render_image
    from forksight.sim.scenarios import random_scenario
    from services.camera.hog import to_gray

    scn = random_scenario(seed, n_pallets=1, distance=(distance, distance),
                          yaw_deg=(yaw_deg, yaw_deg), distractors=False)
    res = render_image(scn.scene, scn.world_T_camera(), scn.rig.intrinsics,
                       np.random.default_rng(0))
    p = scn.scene.pallets[0]
    xy = p.pose.transform_points(np.array([[0.6, 0.0]]))[0]
    scn.scene.add_box((float(xy[0]), float(xy[1]), 0.0725), (1.21, 0.81, 0.145),
                      p.pose.theta, "planks", "sleeper")
    solid = render_image(scn.scene, scn.world_T_camera(), scn.rig.intrinsics,
                         np.random.default_rng(0))
    return to_gray(res.image), to_gray(solid.image), res.pallets[0].bbox


@pytest.mark.parametrize(("seed", "distance", "yaw"), [(3, 2.0, 0.0), (4, 4.0, 12.0),
                                                       (5, 5.5, -25.0)])
def test_a_pallet_shows_openings_and_a_solid_face_of_its_outline_does_not(seed, distance,
                                                                            yaw):
    pallet, solid, box = _pallet_and_solid(seed, distance, yaw)
    limit = O.load(DEFAULT_CAMERA_YAML.parent / "models" / "camera_openings.json").limit(
        "normal")
    c_pallet, c_solid = O.opening_contrast(pallet, box), O.opening_contrast(solid, box)
    assert c_pallet > 3 * limit
    assert c_solid < 0.75 * limit


def test_contrast_is_gain_invariant_and_reads_the_band_only():
    img = np.full((100, 200), 150.0, np.float32)
    box = (20.0, 20.0, 180.0, 60.0)  # 40 rows: the band is rows 38–54
    img[38:55, 60:100] = 30.0  # an opening in the band
    c = O.opening_contrast(img, box)
    assert c == pytest.approx((150 - 30) / (150 + 30 + 1), rel=0.02)
    assert O.opening_contrast(0.25 * img, box) == pytest.approx(c, rel=0.05)
    top = np.full((100, 200), 150.0, np.float32)
    top[20:30, 60:100] = 30.0  # a gap above the band (deck boards) is not an opening
    assert O.opening_contrast(top, box) == pytest.approx(0.0, abs=1e-6)
    assert np.isnan(O.opening_contrast(img, (300.0, 20.0, 400.0, 60.0)))  # outside the image


def test_fit_follows_the_log_normal_tail_and_never_exceeds_the_lowest_face():
    rng = np.random.default_rng(1)
    v = np.exp(rng.normal(np.log(0.35), 0.3, 5000))
    cls = np.array(["normal"] * 4000 + ["backlight"] * 960 + ["low_light"] * 40)
    tail, _ = O.fit(v, cls, margin=0.0)  # 4,000 faces reach ~3.5σ: the tail decides
    assert tail.limits["normal"] == pytest.approx(0.35 * np.exp(-3.719 * 0.3), rel=0.05)
    chk, st = O.fit(v, cls)
    assert chk.limits["backlight"] <= 0.9 * v[4000:4960].min() + 1e-12
    assert "low_light" not in chk.limits  # 40 faces: too few for its own limit …
    assert chk.limit("low_light") == min(chk.limits.values())  # … it takes the lowest
    assert st["rejected_faces"] <= 2
    with pytest.raises(ValueError, match="without a band"):
        O.fit(np.array([0.3, np.nan]), np.array(["normal"] * 2))
    with pytest.raises(ValueError, match="no frame class"):
        O.fit(v[:10], cls[:10])


def test_reason_and_file_round_trip_and_bad_files(tmp_path):
    chk = O.OpeningsCheck({"normal": 0.1, "backlight": 0.08})
    assert chk.reason(0.2, "normal") is None
    assert chk.reason(0.09, "normal").startswith("no fork pockets: contrast 0.090 < 0.100")
    assert chk.reason(0.09, "low_light") is None  # unfitted class: the lowest limit
    assert "no band in the image" in chk.reason(float("nan"), "normal")
    f = tmp_path / "o.json"
    O.save(chk, f, {"fit": {"faces": 3}})
    assert O.load(f) == chk
    good = json.loads(f.read_text())
    for bad in ({**good, "format": "x"}, {**good, "limits": {"normal": 1.5}},
                {**good, "limits": {"nope": 0.1}}, {**good, "band": [0.6, 0.2]},
                {k: v for k, v in good.items() if k != "limits"}):
        (tmp_path / "bad.json").write_text(json.dumps(bad))
        with pytest.raises(InputError, match="not a camera openings file"):
            O.load(tmp_path / "bad.json")
    with pytest.raises(InputError, match="no such camera openings file"):
        O.load(tmp_path / "none.json")


def test_the_identifier_rejects_a_pallet_only_when_the_limit_says_so(tmp_path,
                                                                      simulated_pallet):
    """The same simulated pallet: kept with the committed file, rejected (before eq.
    3.1–3.3, with the reason) by a file whose limit no face can reach."""
    img = simulated_pallet(5, 0.0, 2.5)
    _, det = load_camera_config(DEFAULT_CAMERA_YAML)
    assert det.openings_model is not None  # the camera YAML configures the check
    ok = CameraIdentifier.load(None, det).identify(img)
    assert [d.accepted for d in ok].count(True) == 1
    f = tmp_path / "high.json"
    O.save(O.OpeningsCheck(dict.fromkeys(("normal", "backlight"), 0.99)), f)
    bad = CameraIdentifier.load(None, replace(det, openings_model=str(f))).identify(img)
    assert not any(d.accepted for d in bad)
    assert any((d.reason or "").startswith("no fork pockets") for d in bad)


def test_train_camera_openings_cli(tmp_path, cli):
    """Bad input exits 2 with one line; kept face rows are fitted without rendering a scene,
    and the file the command writes loads and keeps every row it was fitted on."""
    for argv, msg in ((["--p-reject", "0.5"], "--p-reject"), (["--margin", "1.5"], "--margin"),
                      (["--out", str(tmp_path / "no" / "o.json")], "no such directory")):
        code, _, err = cli(["train", "camera-openings", *argv])
        assert code == 2 and msg in err and err.strip().count("\n") == 0
    rng = np.random.default_rng(4)
    v = np.exp(rng.normal(np.log(0.3), 0.25, 600))
    rows = tmp_path / "rows.json"
    rows.write_text(json.dumps([{"cls": "normal" if i % 3 else "backlight", "openings": float(x)}
                                for i, x in enumerate(v)]))
    (tmp_path / "bad.json").write_text(json.dumps([{"cls": "normal"}] * 60))
    code, _, err = cli(["train", "camera-openings", "--rows", str(tmp_path / "bad.json"),
                        "--out", str(tmp_path / "o.json")])
    last = err.strip().splitlines()[-1]  # after the progress line: one error line
    assert code == 2 and "60 face rows without an 'openings' value" in last
    out = tmp_path / "o.json"
    code, stdout, _ = cli(["train", "camera-openings", "--rows", str(rows), "--out", str(out)])
    assert code == 0
    chk = O.load(out)
    assert set(chk.limits) == {"normal", "backlight"}
    assert json.loads(stdout)["fit"]["rejected_faces"] == 0
    assert all(chk.reason(float(x), "normal") is None for x in v)
