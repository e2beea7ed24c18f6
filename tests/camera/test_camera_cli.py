"""`forksight identify camera` bad input → exit status 2 with one clear line."""

from __future__ import annotations

import numpy as np
import pytest

from forksight.cli.main import main


def run(argv: list[str], capsys) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as ex:
        main(argv)
    out, err = capsys.readouterr()
    return int(ex.value.code or 0), out, err


def test_missing_image_exit_2(tmp_path, capsys):
    code, out, err = run(["identify", "camera", str(tmp_path / "nope.png")], capsys)
    assert code == 2 and "nope.png" in err and err.count("\n") == 1 and out == ""


def test_not_an_image_exit_2(tmp_path, capsys):
    p = tmp_path / "bad.png"
    p.write_text("not a png")
    code, _, err = run(["identify", "camera", str(p)], capsys)
    assert code == 2 and "bad.png" in err


def test_wrong_image_size_exit_2(tmp_path, capsys):
    import cv2
    p = tmp_path / "small.png"
    cv2.imwrite(str(p), np.zeros((100, 120, 3), np.uint8))
    code, _, err = run(["identify", "camera", str(p)], capsys)
    assert code == 2 and "120x100" in err


def test_bad_camera_yaml_exit_2(tmp_path, capsys):
    import cv2
    img = tmp_path / "img.png"
    cv2.imwrite(str(img), np.zeros((768, 1024, 3), np.uint8))
    cam = tmp_path / "cam.yaml"
    cam.write_text("image_width: 1024\nimage_height: 768\n")
    code, _, err = run(["identify", "camera", str(img), "--camera", str(cam)], capsys)
    assert code == 2 and "cam.yaml" in err
    from services.camera.cli import DEFAULT_CAMERA_YAML
    text = DEFAULT_CAMERA_YAML.read_text().replace("max_shift: 0.2", "max_shfit: 0.2")
    cam.write_text(text)
    code, _, err = run(["identify", "camera", str(img), "--camera", str(cam)], capsys)
    assert code == 2 and "max_shfit" in err


def test_eval_refuses_training_seeds(capsys):
    code, _, err = run(["eval", "camera", "--seed", "150000", "--positives", "1",
                        "--negatives", "0"], capsys)
    assert code == 2 and "500000" in err


def test_burst_options_bad_input_exit_2(tmp_path, capsys):
    code, _, err = run(["eval", "camera", "--seed", "1000000", "--burst", "0"], capsys)
    assert code == 2 and "--burst" in err
    code, _, err = run(["train", "camera-burst", str(tmp_path / "none.npz")], capsys)
    assert code == 2 and "none.npz" in err
    code, _, err = run(["train", "camera-burst", str(tmp_path / "none.npz"), "--burst", "1"],
                       capsys)
    assert code == 2 and "--burst" in err


def test_verifier_training_bad_input_exit_2(tmp_path, capsys):
    code, _, err = run(["train", "camera-verifier", "--pos", "5"], capsys)
    assert code == 2 and "--pos" in err
    code, _, err = run(["train", "camera-verifier", "--cal-dark", "-1"], capsys)
    assert code == 2 and "--cal-*" in err
    code, _, err = run(["train", "camera-verifier", "--out", str(tmp_path / "no" / "v.npz")],
                       capsys)
    assert code == 2 and "no such directory" in err
    import cv2
    import numpy as np

    from services.camera.cli import DEFAULT_CAMERA_YAML

    bad = tmp_path / "cam.yaml"
    models = DEFAULT_CAMERA_YAML.parent / "models"
    text = DEFAULT_CAMERA_YAML.read_text().replace(" models/", f" {models}/")
    text = "\n".join(ln for ln in text.splitlines() if "verifier_model" not in ln)
    bad.write_text(text.replace("pallet_detector:\n",
                                "pallet_detector:\n  verifier_model: missing.npz\n"))
    img = tmp_path / "x.png"
    cv2.imwrite(str(img), np.zeros((768, 1024, 3), np.uint8))
    code, _, err = run(["identify", "camera", str(img), "--camera", str(bad)], capsys)
    assert code == 2 and "missing.npz: no such camera verifier file" in err


def test_covariance_fit_cli_bad_input_and_a_fit_from_kept_rows(tmp_path, capsys):
    import json

    import numpy as np

    code, _, err = run(["train", "camera-covariance", "--scenes", "-1"], capsys)
    assert code == 2 and "--scenes" in err
    code, _, err = run(["train", "camera-covariance", "--workers", "0"], capsys)
    assert code == 2 and "--workers" in err
    code, _, err = run(["train", "camera-covariance", "--scenes", "20000"], capsys)
    assert code == 2 and "scene block" in err
    code, _, err = run(["train", "camera-covariance", "--out", str(tmp_path / "no" / "c.json")],
                       capsys)
    assert code == 2 and "no such directory" in err
    # kept rows (--rows) are re-used: no scene is rendered
    rng = np.random.default_rng(3)
    std = rng.uniform(3.0, 20.0, size=(300, 2))
    err_px = rng.standard_normal((300, 2)) * np.sqrt((0.3 * std) ** 2 + 0.25)
    # the deployed ground check (ground.py) keeps a box the floor predicts at 3 m, and
    # leaves out the same box half as tall: kept rows count as the pipeline would accept them
    from services.camera.cli import DEFAULT_CAMERA_YAML
    from services.camera.ground import load as load_ground

    chk = load_ground(DEFAULT_CAMERA_YAML.parent / "models" / "camera_ground.json")
    g, below = chk.geometry, chk.geometry.camera_height_m - chk.box_center_m
    top, bot = (float(g.row(3.0, below + k * chk.box_height_m / 2)) for k in (-1, 1))
    c, h = 0.5 * (top + bot), 0.5 * (bot - top) * np.exp(chk.center)
    boxes = [[300.0, c - h, 600.0, c + h], [300.0, c - h / 2, 600.0, c + h / 2]]
    rows = [{"kind": "env", "seed": 250_000 + i, "cls": "normal", "err": list(e),
             "std": list(s), "size": [300.0, 55.0], "bbox": boxes[i % 5 == 0],
             "score": 1.0, "good": True, "distance": 3.0}
            for i, (e, s) in enumerate(zip(err_px, std, strict=True))]
    kept = tmp_path / "rows.json"
    kept.write_text(json.dumps(rows))
    out = tmp_path / "cov.json"
    code, stdout, err = run(["train", "camera-covariance", "--rows", str(kept), "--out",
                             str(out)], capsys)
    assert code == 0
    assert "60 of 300 faces not on the floor" in " ".join(err.split())
    model = json.loads(out.read_text())
    assert model["classes"]["normal"]["faces"] == 240
    assert set(model["classes"]) == {"normal"}  # the other classes keep their file scales
    assert abs(model["classes"]["normal"]["scale"][0] - 0.3) < 0.04
    rep = model["fit"]["report"]["normal"]
    assert rep["faces"] == 240 and rep["odd_scenes"] == 120
    lo, hi = rep["odd_nees_band_95"]
    assert lo <= rep["odd_nees_fitted_on_even"] <= hi
    assert json.loads(stdout)["classes"] == model["classes"]


def test_offset_fit_cli_bad_input_exit_2(tmp_path, capsys):
    code, _, err = run(["train", "camera-offset", "--groups", "some"], capsys)
    assert code == 2 and "--groups" in err
    code, _, err = run(["train", "camera-offset", "--descriptor", "rows"], capsys)
    assert code == 2 and "--descriptor" in err
    code, _, err = run(["train", "camera-offset", "--dark", "-1"], capsys)
    assert code == 2 and "--dark" in err
    code, _, err = run(["train", "camera-offset", "--scenes", "20000"], capsys)
    assert code == 2 and "scene block" in err
    code, _, err = run(["train", "camera-offset", "--out", str(tmp_path / "no" / "o.npz")],
                       capsys)
    assert code == 2 and "no such directory" in err
