"""Training pipeline on a tiny synthetic set: deterministic with its seed, and it learns."""

from __future__ import annotations

import numpy as np

from services.camera.identifier import CameraIdentifier, DetectorConfig
from services.camera.train import TrainConfig, train_filter

TINY = dict(n_pos_images=8, n_neg_images=4, random_per_image=30, mining_rounds=1,
            mining_per_image=10, near_per_image=10, min_scale=0.3, per_octave=5)


def test_training_is_deterministic_and_seed_dependent(synth):
    f1, i1 = train_filter(synth, TrainConfig(seed=0, **TINY))
    f2, i2 = train_filter(synth, TrainConfig(seed=0, **TINY))
    np.testing.assert_array_equal(f1.weights, f2.weights)
    assert f1.bias == f2.bias
    assert i1["positive_windows"] == i2["positive_windows"] > 0
    assert i1["final_negative_windows"] > i1["random_negative_windows"]  # mining added some
    f3, _ = train_filter(synth, TrainConfig(seed=1, **TINY))
    assert not np.array_equal(f1.weights, f3.weights)


def test_tiny_model_finds_synthetic_face(synth):
    filt, _ = train_filter(synth, TrainConfig(seed=0, **TINY))
    s = synth(123_456, False, np.random.default_rng(99))  # unseen image
    idf = CameraIdentifier(filt, DetectorConfig(threshold=-0.3, min_scale=0.3, per_octave=5,
                                                max_ellipse=10.0, max_shift=1.0))
    dets = idf.identify(s.gray)
    assert dets, "no detection at all"
    best = max(dets, key=lambda d: d.score)
    gt = s.boxes[0]
    iw = min(best.bbox[2], gt[2]) - max(best.bbox[0], gt[0])
    ih = min(best.bbox[3], gt[3]) - max(best.bbox[1], gt[1])
    assert iw > 0.5 * (gt[2] - gt[0]) and ih > 0.3 * (gt[3] - gt[1])


def test_calibration_runs_and_is_deterministic(synth):
    """calibrate() on a tiny synthetic control set: same numbers twice, the threshold rule
    min(best clutter score + margin, pallet-score quantile), and the offset regressor fitted
    once enough matched windows exist."""
    from services.camera.train import calibrate

    filt, _ = train_filter(synth, TrainConfig(seed=0, **TINY))
    cfg = TrainConfig(seed=0, n_control_images=64, n_control_neg_images=4,
                      **{k: v for k, v in TINY.items() if k in ("min_scale", "per_octave")})
    base = dict(max_ellipse=10.0, max_shift=1.0, low_light_mean=None)
    a = calibrate(filt, synth, cfg, base=base)
    b = calibrate(filt, synth, cfg, base=base)
    assert a == b
    c = a["control"]
    assert a["threshold"] == min(c["clutter_max_accepted_score_probe"] + cfg.thr_margin,
                                 c["score_q02"])
    # control statistics are the evaluation's counting (evaluate.score_image), per split
    assert c["pallets"] == 64 == c["split_A"]["pallets"] + c["split_B"]["pallets"]
    assert c["matched"] >= 20, c
    assert c["accepted"] <= c["matched"]
    assert c["accepted"] == c["split_A"]["accepted"] + c["split_B"]["accepted"]
    assert c["calibration_fit_rows"]["cov_scale_B"] > 0
    assert "offset_regressor" in a and a["offset_regressor"]["windows"] >= 20
