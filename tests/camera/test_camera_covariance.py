"""The peak covariance fitted on the deployed pipeline (services/camera/covariance_fit.py):
the σ-scale rule, its honesty on errors drawn from a known law, the file and its checks,
and its place in the identifier (per frame class, fallbacks, overrides)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from scipy import stats

from forksight.errors import InputError
from forksight.uncertainty import nees_band
from services.camera import covariance_fit as CF
from services.camera.cli import DEFAULT_CAMERA_YAML, load_camera_config
from services.camera.identifier import CameraIdentifier
from services.camera.pool import parallel_map


def _rows(rng: np.random.Generator, n: int, cls: str, a: tuple[float, float], floor: float
          ) -> list[dict]:
    """Matched-face rows whose errors follow σ² = (a σ_map)² + floor² exactly."""
    std = rng.uniform([4.0, 2.0], [25.0, 7.0], size=(n, 2))
    sig = np.sqrt((np.array(a) * std) ** 2 + floor**2)
    err = rng.standard_normal((n, 2)) * sig
    return [{"cls": cls, "seed": i, "err": list(e), "std": list(s)} for i, (e, s) in
            enumerate(zip(err, std, strict=True))]


def test_sigma_scale_recovers_the_law_and_its_nees_is_chi2_honest():
    rng = np.random.default_rng(7)
    rows = _rows(rng, 4000, "normal", (0.22, 0.38), 0.5)
    model = CF.fit(rows, floor=0.5)
    np.testing.assert_allclose(model["classes"]["normal"]["scale"], [0.22, 0.38], rtol=0.05)
    # the rule: each axis's mean normalised squared error is exactly 1 in sample
    a = np.array(model["classes"]["normal"]["scale"])
    e, s = np.array([r["err"] for r in rows]), np.array([r["std"] for r in rows])
    np.testing.assert_allclose(np.mean(e**2 / ((a * s) ** 2 + 0.25), axis=0), 1.0, atol=1e-7)
    # honest on fresh errors of the same law: mean NEES inside the χ² 95 % band
    fresh = _rows(np.random.default_rng(8), 500, "normal", (0.22, 0.38), 0.5)
    v = CF.nees_of(fresh, model, lambda c: (1.0, 1.0))
    lo, hi = nees_band(len(v), 2)
    assert lo <= v.mean() <= hi
    assert stats.kstest(v, stats.chi2(2).cdf).pvalue > 0.01
    # a scale half as large is caught by the same test
    wrong = {**model, "classes": {"normal": {"scale": [0.11, 0.19], "faces": 1}}}
    assert CF.nees_of(fresh, wrong, lambda c: (1.0, 1.0)).mean() > hi


def test_classes_with_too_few_faces_keep_the_file_scale():
    rng = np.random.default_rng(1)
    rows = (_rows(rng, 200, "normal", (0.2, 0.4), 0.5)
            + _rows(rng, 5, "low_light", (0.5, 0.5), 0.5))
    model = CF.fit(rows, floor=0.5, min_faces=30)
    assert set(model["classes"]) == {"normal"}
    assert model["classes"]["normal"]["faces"] == 200
    v = CF.nees_of(rows[-5:], model, lambda c: (123.0, 123.0))
    assert np.all(v < 1e-3)  # the fallback's huge scale was used for the dark rows
    with pytest.raises(ValueError):
        CF.sigma_scale(np.zeros((0, 2)), np.zeros((0, 2)), 0.5)


def test_file_round_trip_and_bad_files(tmp_path):
    model = CF.fit(_rows(np.random.default_rng(2), 100, "backlight", (0.3, 0.4), 0.5))
    p = tmp_path / "cov.json"
    CF.save(model, p)
    assert CF.load(p) == json.loads(json.dumps(model))
    with pytest.raises(InputError, match="no such camera covariance file"):
        CF.load(tmp_path / "missing.json")
    for bad in ({**model, "format": "other/1"},
                {**model, "classes": {"dusk": {"scale": [0.1, 0.1]}}},
                {**model, "classes": {"normal": {"scale": [0.1, -0.1]}}},
                {**model, "floor_px": -1.0}):
        p.write_text(json.dumps(bad))
        with pytest.raises(InputError, match="not a camera covariance file"):
            CF.load(p)
    p.write_text("{not json")
    with pytest.raises(InputError, match="not a camera covariance file"):
        CF.load(p)


def test_identifier_takes_each_frame_class_scale_from_the_file(tmp_path, simulated_pallet):
    _, cfg = load_camera_config(DEFAULT_CAMERA_YAML)
    cfg = replace(cfg, covariance_model=None)
    base = CameraIdentifier.load(None, cfg)
    scales = {"normal": [0.11, 0.12], "low_light_burst": [0.31, 0.32],
              "backlight": [0.41, 0.42]}  # no single dark frames: they keep the file's
    p = tmp_path / "cov.json"
    CF.save({"format": CF.FORMAT, "floor_px": 0.7,
             "classes": {c: {"scale": a, "faces": 50} for c, a in scales.items()}}, p)
    idf = CameraIdentifier.load(None, replace(cfg, covariance_model=str(p)))
    assert idf.cov_scale_for(False, 1) == (0.11, 0.12)
    assert idf.cov_scale_for(True, 3) == (0.31, 0.32)
    assert idf.cov_scale_for(True, 1) == base.cov_scale_for(True, 1)
    assert idf.specialists["backlight"].cov_scale_for(False, 1) == (0.41, 0.42)
    assert idf.cov_floor == 0.7
    assert CF.file_scales(base)("backlight") == base.specialists["backlight"].cov_scale_for(
        False, 1)
    # an explicit cov_scale in the YAML overrides both
    over = CameraIdentifier.load(None, replace(cfg, covariance_model=str(p),
                                               cov_scale=(0.9, 0.8)))
    assert over.cov_scale_for(False, 1) == (0.9, 0.8)
    # the identification's covariance is the scaled eq. 3.3 spread plus the floor
    out = [(d, g) for d, g in idf.identify_debug(simulated_pallet(300_000)) if d.accepted]
    assert out, "the rendered pallet should be found"
    for d, g in out:
        a = idf.cov_scale_for(g["low_light"], g["frames"])
        assert d.covariance[0][0] == pytest.approx((a[0] * g["std"][0]) ** 2 + 0.49)
        assert d.covariance[1][1] == pytest.approx((a[1] * g["std"][1]) ** 2 + 0.49)


def test_a_bad_covariance_path_is_one_clear_error(tmp_path):
    _, cfg = load_camera_config(DEFAULT_CAMERA_YAML)
    with pytest.raises(InputError, match="no such camera covariance file"):
        CameraIdentifier.load(None, replace(cfg, covariance_model=str(tmp_path / "x.json")))


def test_parallel_map_keeps_job_order_whatever_the_workers():
    jobs = list(range(-40, 40))
    seen: list[str] = []
    one = list(parallel_map(abs, jobs, int, (), 1, seen.append, "n"))
    two = list(parallel_map(abs, jobs, int, (), 2))
    assert one == two == [abs(j) for j in jobs]
    assert seen[-1] == "  80/80 n"
