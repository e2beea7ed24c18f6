"""The second-stage candidate verifier (services/camera/verifier.py): its features, file,
threshold rule and its place in the identifier (proposal threshold, decision, reason)."""

from __future__ import annotations

import numpy as np
import pytest

from forksight.errors import InputError
from services.camera.identifier import CameraIdentifier, DetectorConfig
from services.camera.verifier import (
    FRAME_CLASSES,
    LIGHT_GROUPS,
    POOLED,
    SHAPE_NAMES,
    Verifier,
    candidate_labels,
    features,
    fit_thresholds,
    frame_class,
    shape_bounds,
    shape_features,
)
from services.camera.verifier_fit import Candidates, fit, recall_at
from services.camera.verifier_fit import scores as scores_of


def test_frame_class_follows_filter_light_and_burst():
    assert frame_class("main", False, 1) == "normal"
    assert frame_class("main", False, 3) == "normal"  # bright frames are never averaged
    assert frame_class("main", True, 1) == "low_light"
    assert frame_class("main", True, 3) == "low_light_burst"
    assert frame_class("backlight", False, 1) == "backlight"


def test_shape_features_are_in_box_units():
    f = shape_features(0.7, (100.0, 50.0, 300.0, 90.0), (220.0, 74.0), (20.0, 4.0), 10, 25,
                       "low_light_burst")
    assert f.shape == (len(SHAPE_NAMES),)
    np.testing.assert_allclose(f, [0.7, 0.1, 0.1, 0.1, 0.1, 0.4, 1.0, 1.0, 0.0], rtol=1e-6)
    # scale-free: the same map on a box twice the size gives the same features
    g = shape_features(0.7, (200.0, 100.0, 600.0, 180.0), (440.0, 148.0), (40.0, 8.0), 10, 25,
                       "low_light_burst")
    np.testing.assert_allclose(f, g, rtol=1e-6)


def _verifier(w: float = 0.0, b: float = 0.0, thr: float = 0.0, shape=(6, 24),
              proposal: float = -1.0) -> Verifier:
    d = shape[0] * shape[1] * 31 + len(SHAPE_NAMES)
    groups = sorted(set(LIGHT_GROUPS.values()))
    return Verifier({g: np.full(d, w, np.float32) for g in groups}, dict.fromkeys(groups, b),
                    shape, proposal, dict.fromkeys(FRAME_CLASSES, thr), {"note": "test"},
                    LIGHT_GROUPS)


def test_verifier_file_round_trip_and_checks(tmp_path):
    v = _verifier(0.01, 0.2, 0.5)
    v.weights["dark"][-9] = 1.0  # the root score's weight, dark frames only
    v.bias["backlight"] = -0.4
    p = tmp_path / "v.npz"
    v.save(p)
    u = Verifier.load(p)
    assert u.window_shape == (6, 24) and u.proposal == -1.0 and u.meta["note"] == "test"
    assert u.thresholds == v.thresholds and u.bias == v.bias
    win = np.ones((6, 24, 31), np.float32)
    shape = np.arange(1, len(SHAPE_NAMES) + 1, dtype=np.float32)
    for cls in FRAME_CLASSES:
        w, b = v.weights[LIGHT_GROUPS[cls]], v.bias[LIGHT_GROUPS[cls]]
        assert u.score(win, shape, cls) == pytest.approx(float(features(win, shape) @ w) + b,
                                                         rel=1e-5)
    assert u.score(win, shape, "low_light") == u.score(win, shape, "low_light_burst")
    assert u.score(win, shape, "low_light") != u.score(win, shape, "normal")
    with pytest.raises(ValueError, match="window"):
        u.score(np.ones((5, 24, 31), np.float32), shape, "normal")
    with pytest.raises(ValueError, match="frame class"):
        Verifier(u.weights, u.bias, (6, 24), -1.0, {"normal": 0.0}).threshold_for("backlight")
    with pytest.raises(ValueError, match="no weights"):
        Verifier({"normal": u.weights["normal"]}, {"normal": 0.0}, (6, 24), -1.0,
                 class_groups=LIGHT_GROUPS).score(win, shape, "backlight")
    assert u.class_groups == LIGHT_GROUPS


def test_candidate_labels_leave_ambiguous_overlaps_out():
    y = candidate_labels(np.array([0.7, 0.7, 0.3, 0.1, 0.0]),
                         np.array([True, False, True, True, False]))
    assert y.tolist() == [1, -1, -1, 0, 0]


def test_thresholds_are_best_clutter_plus_margin_and_never_unmeasured():
    t = fit_thresholds({"normal": np.array([0.1, 0.4]), "low_light": np.array([-0.5]),
                        "low_light_burst": np.zeros(0), "backlight": np.array([-0.2])}, 0.15)
    assert t["normal"] == pytest.approx(0.55) and t["low_light"] == pytest.approx(-0.35)
    assert t["backlight"] == pytest.approx(-0.05)
    assert t["low_light_burst"] == pytest.approx(0.55)  # no clutter seen: the strictest
    with pytest.raises(ValueError):
        fit_thresholds({c: np.zeros(0) for c in FRAME_CLASSES}, 0.15)


def test_fit_separates_candidates_and_recall_counts_good_faces_only():
    rng = np.random.default_rng(0)
    n = 200
    X = rng.normal(size=(2 * n, 5)).astype(np.float32)
    X[:n, 0] += 3.0  # faces
    rows = ([{"seed": i, "neg": False, "iou": 0.8, "cls": "normal", "shape_ok": True,
              "err": 2.0} for i in range(n)]
            + [{"seed": i, "neg": True, "iou": 0.0, "cls": "normal", "shape_ok": True,
                "err": None} for i in range(n)])
    # the same data in every light group: one fit per group
    for k, cls in enumerate(["low_light", "backlight"]):
        rows += [{**r, "cls": cls, "seed": r["seed"] + 1000 * (k + 1)} for r in rows[:2 * n]]
    X = np.concatenate([X, X, X])
    c = Candidates(X, rows)
    W, B = fit(c, 1.0, 1.0, LIGHT_GROUPS)
    assert sorted(W) == ["backlight", "dark", "normal"]
    np.testing.assert_allclose(W["dark"], W["normal"], atol=1e-3)
    v = scores_of(W, B, c, LIGHT_GROUPS)[:2 * n]
    Wp, _ = fit(c, 1.0, 1.0, POOLED)
    assert list(Wp) == ["all"]
    c = Candidates(X[:2 * n], rows[:2 * n])
    assert (v[:n] > 0).mean() > 0.9 and (v[n:] < 0).mean() > 0.9
    c.rows[0]["err"] = 30.0  # a face candidate whose peak is off does not count as a face
    r = recall_at(c, v, dict.fromkeys(FRAME_CLASSES, 0.0))["normal"]
    assert r["faces"] == n - 1
    assert r["accepted"] == int((v[1:n] >= 0).sum())
    assert r["clutter_accepted"] == int((v[n:] >= 0).sum())
    with pytest.raises(ValueError, match="need"):
        fit(Candidates(X[:2 * n], rows[:2 * n]), 1.0, 1.0, LIGHT_GROUPS)  # no dark ones


@pytest.fixture(scope="module")
def scene_image() -> np.ndarray:
    from forksight.geometry import Pose2
    from forksight.sim.camera import render_image
    from forksight.sim.rig import Rig
    from forksight.sim.scene import PalletInstance, Scene

    scene = Scene(seed=1)
    rig = Rig()
    laser = rig.world_T_laser(Pose2())
    scene.add_pallet(PalletInstance("p1", Pose2(laser.t[0] + 2.6, 0.1, np.radians(5.0))))
    return render_image(scene, rig.world_T_camera(Pose2()), rig.intrinsics,
                        np.random.default_rng(5)).image


def test_identifier_proposes_at_the_verifier_score_and_lets_it_decide(tmp_path, scene_image):
    """A verifier that always answers b: with b below every class threshold it rejects
    every candidate that passed the shape tests (and says so); above, the decisions are
    exactly the root filter's at the proposal threshold."""
    base = CameraIdentifier.load(None, DetectorConfig(threshold=-1.0))
    ref = base.identify(scene_image)
    assert any(d.accepted for d in ref)
    p = tmp_path / "v.npz"
    _verifier(0.0, 0.0, 0.5).save(p)
    strict = CameraIdentifier.load(None, DetectorConfig(verifier_model=str(p),
                                                        verifier_skip=False))
    out = strict.identify_debug(scene_image)
    assert [d.bbox for d, _ in out] == [d.bbox for d in ref]
    assert not any(d.accepted for d, _ in out)
    for (d, g), r in zip(out, ref, strict=True):
        if r.accepted:
            assert d.reason.startswith("verifier score 0.00 < 0.50 (normal)")
            assert g["verifier"] == 0.0 and g["frame_class"] == "normal"
        else:
            assert d.reason == r.reason and g["verifier"] is None
    # its bound is 0 < 0.5 too: every proposal is rejected before eq. 3.3 runs
    skip = CameraIdentifier.load(None, DetectorConfig(verifier_model=str(p)))
    got = skip.identify_debug(scene_image)
    assert [d.bbox for d, _ in got] == [d.bbox for d in ref]
    assert all(d.reason.startswith("verifier score ≤ 0.00 < 0.50") and g["levels"] == 0
               for d, g in got)
    _verifier(0.0, 0.6, 0.5).save(p)
    lax = CameraIdentifier.load(None, DetectorConfig(verifier_model=str(p)))
    got = lax.identify(scene_image)
    assert [(d.bbox, d.accepted, d.peak) for d in got] == \
        [(d.bbox, d.accepted, d.peak) for d in ref]


def test_a_frame_class_the_verifier_does_not_decide_keeps_the_root_threshold(tmp_path,
                                                                           scene_image):
    ref = CameraIdentifier.load(None, DetectorConfig()).identify(scene_image)
    v = _verifier(0.0, 0.0, 0.5)  # would reject everything it decides
    v.decides = ("backlight",)
    p = tmp_path / "v.npz"
    v.save(p)
    assert Verifier.load(p).decides == ("backlight",)
    got = CameraIdentifier.load(None, DetectorConfig(verifier_model=str(p))).identify(
        scene_image)  # a normal-light frame
    assert [(d.bbox, d.accepted, d.reason, d.peak) for d in got] == \
        [(d.bbox, d.accepted, d.reason, d.peak) for d in ref]


def test_upper_bound_is_the_best_score_over_the_shape_box():
    rng = np.random.default_rng(1)
    v = _verifier()
    v.weights["dark"][:] = rng.normal(size=v.weights["dark"].shape).astype(np.float32)
    v.bias["dark"] = 0.3
    win = rng.normal(size=(6, 24, 31)).astype(np.float32)
    lo, hi = shape_bounds(0.4, 0.2, 0.1, 25, "low_light")
    assert np.all(lo <= hi) and lo[0] == hi[0] == np.float32(0.4)
    ub = v.upper_bound(win, lo, hi, "low_light")
    corners = rng.uniform(lo, hi, size=(2000, len(SHAPE_NAMES))).astype(np.float32)
    scores = [v.score(win, c, "low_light") for c in corners]
    assert max(scores) <= ub + 1e-4
    best = np.where(v.weights["dark"][-len(SHAPE_NAMES):] > 0, hi, lo)  # maximising corner
    assert v.score(win, best, "low_light") == pytest.approx(ub, abs=1e-4)


def test_identifier_refuses_a_missing_or_mismatched_verifier(tmp_path):
    with pytest.raises(InputError, match="no such camera verifier"):
        CameraIdentifier.load(None, DetectorConfig(verifier_model=str(tmp_path / "x.npz")))
    p = tmp_path / "v.npz"
    _verifier(shape=(5, 20)).save(p)
    with pytest.raises(InputError, match="does not match the root filter"):
        CameraIdentifier.load(None, DetectorConfig(verifier_model=str(p)))
    (tmp_path / "bad.npz").write_bytes(b"not a file")
    with pytest.raises(InputError, match="not a camera verifier"):
        CameraIdentifier.load(None, DetectorConfig(verifier_model=str(tmp_path / "bad.npz")))


def test_deployed_verifier_skip_changes_no_decision():
    """The deployed pipeline (camera.yaml with its verifier): skipping eq. 3.1–3.3 for
    proposals whose verifier bound is below the threshold gives exactly the decisions and
    peaks of running it on every proposal, on rendered pallet and clutter scenes."""
    from dataclasses import replace

    from services.camera.cli import DEFAULT_CAMERA_YAML, load_camera_config
    from services.camera.evaluate import _render
    from services.camera.train import EVAL_SEED_MIN

    _, cfg = load_camera_config(DEFAULT_CAMERA_YAML)
    assert cfg.verifier_model is not None, "camera.yaml names the verifier"
    cfg = replace(cfg, verifier_floor=None)  # every proposal down to −1.0 (more to skip)
    fast = CameraIdentifier.load(None, cfg)
    full = CameraIdentifier.load(None, replace(cfg, verifier_skip=False))
    assert fast.verifier.decides and fast.verifier.meta["training"]["candidates"] > 1000
    skipped = accepted = 0
    for i in range(8):
        img, _, _ = _render(EVAL_SEED_MIN + 95_000 + i, i % 2 == 1, (1.5, 4.0), (-15.0, 15.0))
        a, b = fast.identify_debug(img), full.identify_debug(img)
        assert [(d.bbox, d.accepted) for d, _ in a] == [(d.bbox, d.accepted) for d, _ in b]
        assert [d.peak for d, _ in a if d.accepted] == [d.peak for d, _ in b if d.accepted]
        skipped += sum(g["levels"] == 0 and (d.reason or "").startswith("verifier score ≤")
                       for d, g in a)
        accepted += sum(d.accepted for d, _ in a)
    assert skipped > 0 and accepted > 0  # both paths were exercised


def test_verifier_floor_only_removes_the_candidates_below_it():
    """camera.yaml's verifier_floor 0.0: the verifier sees only candidates the root filter
    scores positive. Every other candidate, decision and peak is the one without the floor
    (NMS and the verifier go down the candidates in score order)."""
    from dataclasses import replace

    from services.camera.cli import DEFAULT_CAMERA_YAML, load_camera_config
    from services.camera.evaluate import _render
    from services.camera.train import EVAL_SEED_MIN

    _, cfg = load_camera_config(DEFAULT_CAMERA_YAML)
    assert cfg.verifier_floor == 0.0
    floored = CameraIdentifier.load(None, cfg)
    unfloored = CameraIdentifier.load(None, replace(cfg, verifier_floor=None))
    below = 0
    for i in range(8):
        img, _, _ = _render(EVAL_SEED_MIN + 96_000 + i, i % 2 == 1, (1.5, 4.0), (-15.0, 15.0))
        a = [d for d, _ in floored.identify_debug(img)]
        b = [d for d, _ in unfloored.identify_debug(img)]
        assert all(d.score >= 0.0 for d in a)
        keep = [d for d in b if d.score >= 0.0]
        assert [(d.bbox, d.accepted, d.peak) for d in a] == [
            (d.bbox, d.accepted, d.peak) for d in keep]
        below += len(b) - len(keep)
    assert below > 0  # the floor removed candidates (the comparison is not vacuous)
