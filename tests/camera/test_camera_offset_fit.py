"""Offset regressors per frame class (services/camera/offset_fit.py), the whole-window
descriptor (offset.py), the matched-face rows they are fitted on (faces.py), and their place
in the identifier."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from forksight.errors import InputError
from services.camera import faces
from services.camera import offset_fit as OF
from services.camera.cli import DEFAULT_CAMERA_YAML, load_camera_config
from services.camera.hog import mirror_features
from services.camera.identifier import CameraIdentifier
from services.camera.offset import descriptor, fit_offset_regressor, mirror_descriptor


def _windows(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Windows whose left/right energy imbalance, in the top rows only, encodes the offset."""
    t = rng.uniform(-0.05, 0.05, n)
    w = rng.uniform(0, 0.1, (n, 6, 24, 31))
    ramp = np.linspace(-1, 1, 24)
    w[:, :2, :, 27:31] += (0.2 + 2.0 * t[:, None, None, None] * ramp[None, None, :, None])
    return w, t


def test_whole_window_descriptor_mirrors_and_fits_antisymmetrically():
    rng = np.random.default_rng(4)
    w = rng.uniform(0, 0.4, (6, 24, 31))
    np.testing.assert_allclose(mirror_descriptor(descriptor(w, "window"), 24),
                               descriptor(mirror_features(w), "window"), atol=1e-12)
    assert descriptor(w, "window").shape == (6 * 24 * 31,)
    X, t = _windows(250, rng)
    reg = fit_offset_regressor(X, t, seed=0, kind="window")
    Xt, tt = _windows(100, np.random.default_rng(5))
    pred = np.array([reg.predict(x) for x in Xt])
    assert np.corrcoef(pred, tt)[0, 1] > 0.9
    np.testing.assert_allclose([reg.predict(mirror_features(x)) for x in Xt], -pred,
                               atol=2e-3)
    with pytest.raises(ValueError, match="descriptor"):
        fit_offset_regressor(X, t, kind="rows")


def _rows(n: int, cls: str, seed0: int, rng: np.random.Generator) -> list[dict]:
    X, t = _windows(n, rng)
    w = 400.0
    raw = rng.uniform(300, 700, n)
    return [{"cls": cls, "seed": seed0 + i, "window": X[i], "raw_u": float(raw[i]),
             "center_u": float(raw[i] + t[i] * w), "size": [w, 70.0],
             "bbox": [float(raw[i]) - 200.0, 100.0, float(raw[i]) + 200.0, 170.0]}
            for i in range(n)]


def test_the_peak_shift_is_an_unpenalised_feature():
    """Targets that are −0.6 × the peak's shift plus the window's offset: the fit recovers
    the shift weight whatever the ridge strength, keeps the mirror antisymmetry, and gives a
    constant shift no weight."""
    rng = np.random.default_rng(11)
    X, t = _windows(250, rng)
    sh = rng.uniform(-0.08, 0.08, 250)
    reg = fit_offset_regressor(X, t - 0.6 * sh, seed=0, kind="window", shift=sh,
                               alphas=(300.0,))
    assert reg.shift_coef == pytest.approx(-0.6, abs=0.02)
    x = X[0]
    assert reg.predict(mirror_features(x), -sh[0]) == pytest.approx(-reg.predict(x, sh[0]),
                                                                      abs=2e-3)
    flat = fit_offset_regressor(X, t, seed=0, kind="window", shift=np.full(250, 1e-17))
    assert flat.shift_coef == 0.0


def test_fit_per_group_beats_no_offset_and_files_round_trip(tmp_path):
    rng = np.random.default_rng(6)
    rows = _rows(200, "normal", 0, rng) + _rows(200, "backlight", 1000, rng)
    rows.append({**rows[0], "center_u": rows[0]["raw_u"] + 80.0})  # gross mismatch: left out
    W, frac, sh, keep = OF.targets(rows)
    assert W.shape == (401, 6, 24, 31) and keep.sum() == 400
    np.testing.assert_allclose(sh, 0.0, atol=1e-12)  # these peaks sit at their box centres
    regs = OF.fit(rows, OF.GROUPINGS["light"], kind="window")
    assert set(regs) == {"normal", "backlight"}  # no dark windows: those classes are left out
    assert regs["normal"] is not regs["backlight"]
    pooled = OF.fit(rows, OF.GROUPINGS["pooled"], kind="window")
    assert set(pooled) == set(OF.FRAME_CLASSES) and pooled["normal"] is pooled["low_light"]
    test = _rows(100, "normal", 5000, np.random.default_rng(7))
    table = OF.error_table(test, regs, lambda c: None)["normal"]
    none = OF.error_table(test, {}, lambda c: None)["normal"]  # no regressor at all
    assert table["rms_px"] < 0.5 * none["rms_px"]
    p = tmp_path / "off.npz"
    OF.save(regs, {"groups": "light"}, p)
    back, meta = OF.load(p)
    assert meta == {"groups": "light", "descriptor": "window"}
    assert set(back) == set(regs)
    assert back["normal"].predict(test[0]["window"]) == pytest.approx(
        regs["normal"].predict(test[0]["window"]))
    with pytest.raises(ValueError, match="one descriptor"):
        OF.save({"normal": regs["normal"], "backlight": replace(regs["backlight"],
                                                                kind="columns")}, {}, p)


def test_bad_offset_files_are_one_clear_error(tmp_path):
    with pytest.raises(InputError, match="no such camera offset file"):
        OF.load(tmp_path / "none.npz")
    p = tmp_path / "bad.npz"
    np.savez(p, meta=np.array('{"descriptor": "window"}'), normal__coef=np.zeros(100),
             normal__params=np.array([0.0, 24, 1.0]))
    with pytest.raises(InputError, match="not a camera offset file"):
        OF.load(p)
    np.savez(p, meta=np.array('{"descriptor": "rows"}'))
    with pytest.raises(InputError, match="not a camera offset file"):
        OF.load(p)
    p.write_text("not an npz")
    with pytest.raises(InputError, match="not a camera offset file"):
        OF.load(p)


def test_identifier_takes_each_frame_class_offset_from_the_file(tmp_path, simulated_pallet):
    _, cfg = load_camera_config(DEFAULT_CAMERA_YAML)
    cfg = replace(cfg, offset_model=None)
    base = CameraIdentifier.load(None, cfg)
    rows = _rows(200, "normal", 0, np.random.default_rng(8))
    regs = OF.fit(rows, {"normal": "lit"}, kind="window")
    p = tmp_path / "off.npz"
    OF.save(regs, {}, p)
    idf = CameraIdentifier.load(None, replace(cfg, offset_model=str(p)))
    assert idf.offset_regressor_for("normal") is idf.offsets["normal"]
    assert idf.offset_regressor_for("low_light").coef.tolist() == \
        base.offset_regressor.coef.tolist()  # not in the file: the filter file's
    off = CameraIdentifier.load(None, replace(cfg, offset_model=str(p),
                                              offset_regressor=False))
    assert off.offset_regressor_for("normal") is None
    # the accepted peak moves by the file's prediction × box width
    got = [(d, g) for d, g in idf.identify_debug(simulated_pallet(300_001, 10.0), debug=True)
           if d.accepted]
    assert got, "the rendered pallet should be found"
    for d, g in got:
        assert g["frame_class"] == "normal"
        w = d.bbox[2] - d.bbox[0]
        shift = OF.peak_shift(g["raw_peak"][0], d.bbox)
        assert g["offset_px"] == pytest.approx(
            idf.offsets["normal"].predict(g["window"], shift) * w)
    # a regressor for another window size is refused
    bad = {"normal": replace(regs["normal"], fw=12)}
    OF.save(bad, {}, p)
    with pytest.raises(InputError, match="do not match the root filter"):
        CameraIdentifier.load(None, replace(cfg, offset_model=str(p)))


def test_scene_blocks_and_row_files(tmp_path):
    assert faces.jobs([("env", 10, 2), ("dark", 12, 1)]) == [("env", 10), ("env", 11),
                                                             ("dark", 12)]
    with pytest.raises(ValueError, match="overlaps"):
        faces.jobs([("env", 10, 5), ("dark", 12, 5)])
    with pytest.raises(ValueError, match="scene block"):
        faces.jobs([("dusk", 10, 5)])
    rows = _rows(3, "normal", 0, np.random.default_rng(9))
    p = tmp_path / "rows.npz"
    faces.save_rows(rows, p)
    back = faces.load_rows(p)
    assert [r["center_u"] for r in back] == [r["center_u"] for r in rows]
    np.testing.assert_allclose(back[1]["window"], rows[1]["window"], atol=2e-4)  # float16
    with pytest.raises(ValueError):
        faces.save_rows([rows[0], {"cls": "normal"}], p)
