"""Mixture of appearance components (Felzenszwalb et al. 2010, "Mixture models"): the joint
SVM, latent relabelling, the max-over-components score and the untouched 1-component path."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import scipy.sparse as sp
from sklearn.svm import LinearSVC

from services.camera.identifier import DEFAULT_MODEL, CameraIdentifier, DetectorConfig
from services.camera.model import RootFilter, score_planes_max
from services.camera.train import (
    TrainConfig,
    fit_mixture_svm,
    fit_svm,
    mixture_component,
    relabel_components,
    train_filter,
)


def _planted(rng: np.random.Generator, w: np.ndarray, n: int = 3000
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Data of two planted linear filters w (2, d): positives score > 1 under at least one
    filter (component = the higher one), negatives < −1 under both — a union of two
    half-spaces 140° apart, which no single linear filter separates."""
    X = rng.standard_normal((n, w.shape[1])) * 2.0
    s = X @ w.T
    keep = s.max(axis=1) > 1
    Xn = rng.standard_normal((8 * n, w.shape[1])) * 2.0  # more draws: the wedge is narrow
    return X[keep], np.argmax(s[keep], axis=1), Xn[(Xn @ w.T < -1).all(axis=1)]


def _filters(seed: int, d: int = 40) -> np.ndarray:
    q, _ = np.linalg.qr(np.random.default_rng(seed).standard_normal((d, 2)))
    a = np.radians(140.0)
    return np.stack([q[:, 0], np.cos(a) * q[:, 0] + np.sin(a) * q[:, 1]])


def _cos(a: np.ndarray, b: np.ndarray) -> float:
    return float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))


def test_joint_svm_recovers_two_planted_filters():
    w = _filters(0)
    Xp, zp, neg = _planted(np.random.default_rng(1), w)
    assert len(neg) > 100 and min(np.bincount(zp)) > 300
    W, b = fit_mixture_svm(Xp, zp, neg, 2, C=1.0, pos_weight=1.0, seed=0)
    assert W.shape == (2, 40) and b.shape == (2,)
    assert _cos(W[0], w[0]) > 0.9 and _cos(W[1], w[1]) > 0.9
    # held-out draw: the mixture max separates it, one linear filter cannot
    Pt, _, neg_t = _planted(np.random.default_rng(2), w)
    acc_mix = 0.5 * (np.mean((Pt @ W.T + b).max(1) > 0) + np.mean((neg_t @ W.T + b).max(1) < 0))
    y = np.r_[np.ones(len(Xp), int), np.zeros(len(neg), int)]
    w1, b1 = fit_svm(np.vstack([Xp, neg]), y, 1.0, 1.0, 0)
    acc_one = 0.5 * (np.mean(Pt @ w1 + b1 > 0) + np.mean(neg_t @ w1 + b1 < 0))  # balanced
    assert acc_mix > 0.98 and acc_one < acc_mix - 0.03, (acc_mix, acc_one)


def test_joint_svm_is_the_literal_block_problem():
    """One liblinear problem on one-hot ⊗ [x, 1] (positives in their block, every negative in
    every block) has the optimum of the K separate fits (blocks share no coordinate)."""
    w = _filters(3, d=12)
    Xp, zp, neg = _planted(np.random.default_rng(4), w, n=600)
    W, b = fit_mixture_svm(Xp, zp, neg, 2, C=0.5, pos_weight=2.0, seed=0)
    d = Xp.shape[1]

    def block(X: np.ndarray, k: int) -> sp.csr_matrix:
        out = np.zeros((len(X), 2 * (d + 1)))
        out[:, k * (d + 1):k * (d + 1) + d] = X
        out[:, k * (d + 1) + d] = 1.0  # the component's bias feature (liblinear: scaling 1)
        return sp.csr_matrix(out)

    rows = [block(Xp[zp == 0], 0), block(Xp[zp == 1], 1), block(neg, 0), block(neg, 1)]
    y = np.r_[np.ones(len(Xp), int), np.zeros(2 * len(neg), int)]
    clf = LinearSVC(C=0.5, class_weight={1: 2.0, 0: 1.0}, fit_intercept=False, dual=True,
                    tol=1e-8, max_iter=200_000, random_state=0).fit(sp.vstack(rows), y)
    v = clf.coef_.ravel().reshape(2, d + 1)
    scale = np.abs(v).max()
    np.testing.assert_allclose(W, v[:, :d], atol=0.02 * scale)
    np.testing.assert_allclose(b, v[:, d], atol=0.02 * scale)


def test_relabelling_moves_positives_to_their_best_component():
    w = _filters(5)
    Xp, truth, neg = _planted(np.random.default_rng(6), w)
    z = truth.copy()
    flip = np.random.default_rng(7).random(len(z)) < 0.25  # a quarter start wrong
    z[flip] = 1 - z[flip]
    # under the planted filters every positive goes back to its own component
    z1, rec = relabel_components(Xp, w, np.zeros(2), z, min_positives=10)
    assert rec["applied"] and rec["moved"] == int(flip.sum()) and np.array_equal(z1, truth)
    assert rec["counts"] == np.bincount(truth).tolist()
    # a bias shifts the assignment towards the favoured component
    z2, _ = relabel_components(Xp, w, np.array([0.0, 2.0]), truth, min_positives=10)
    assert np.sum(z2 == 1) > np.sum(truth == 1)
    # with the fitted mixture, the labels are stable (a fixed point of relabelling)
    W, b = fit_mixture_svm(Xp, truth, neg, 2, C=1.0, pos_weight=1.0, seed=0)
    z3, rec = relabel_components(Xp, W, b, truth, min_positives=10)
    assert np.mean(z3 == truth) > 0.97, rec
    # a relabelling that would empty a component is not applied
    z4, rec = relabel_components(Xp, np.vstack([W[0], W[0]]), np.array([0.0, -1e3]),
                                 truth, min_positives=10)
    assert not rec["applied"] and rec["counts"][1] == 0 and np.array_equal(z4, truth)


def test_mixture_component_from_training_condition():
    assert mixture_component({"low_light": True}, 1) == 0
    assert [mixture_component(c, 2) for c in ({}, {"low_light": True}, {"backlight": True})] \
        == [0, 1, 1]
    assert [mixture_component(c, 3) for c in ({}, {"low_light": True}, {"backlight": True})] \
        == [0, 1, 2]
    # K = 2 with only one hard condition in component 1 (the other stays with the normal)
    assert [mixture_component(c, 2, "backlight")
            for c in ({}, {"low_light": True}, {"backlight": True})] == [0, 0, 1]
    assert [mixture_component(c, 2, "low_light")
            for c in ({}, {"low_light": True}, {"backlight": True})] == [0, 1, 0]
    with pytest.raises(ValueError):
        mixture_component({}, 4)
    with pytest.raises(ValueError):
        mixture_component({}, 2, "fog")


def _planes(seed: int, shape: tuple[int, int] = (14, 40)) -> np.ndarray:
    return np.random.default_rng(seed).random((31, *shape)).astype(np.float32)


def test_identifier_scores_max_over_components():
    rng = np.random.default_rng(8)
    ws = [rng.standard_normal((6, 24, 31)).astype(np.float32) for _ in range(3)]
    bs = [0.3, -0.5, 1.2]
    f = RootFilter(ws[0], bs[0], (1, 1, 5, 23), 8, {}, np.stack(ws[1:]), np.array(bs[1:]))
    assert f.n_components == 3
    p = _planes(9)
    got = score_planes_max(p, *f.components()[:1], 0.0, (4, 13), f.components()[1])
    singles = [score_planes_max(p, [w], b, (4, 13)) for w, b in zip(ws, bs, strict=True)]
    np.testing.assert_allclose(got, np.maximum.reduce(singles), atol=1e-5)
    assert not np.allclose(got, singles[0], atol=1e-3)  # the other components do win
    # the identifier's per-level maps are the mixture maps
    idf = CameraIdentifier(f, DetectorConfig(low_light_mean=None, per_octave=3, min_scale=0.5))
    img = np.random.default_rng(10).integers(0, 255, (120, 260)).astype(np.float32)
    scales, planes, maps = idf.score_pyramid_planes(img)
    for pl, m in zip(planes, maps, strict=True):
        ref = np.maximum.reduce([score_planes_max(pl, [w], b, idf.pad)
                                 for w, b in zip(ws, bs, strict=True)])
        np.testing.assert_allclose(m, ref, atol=1e-5)


def test_mixture_save_load_roundtrip(tmp_path):
    rng = np.random.default_rng(11)
    w = rng.standard_normal((6, 24, 31)).astype(np.float32)
    f = RootFilter(w, 0.5, (1, 1, 5, 23), 8, {"mixture": 2}, w[None] * 2, np.array([-0.25]))
    f.save(tmp_path / "m.npz")
    g = RootFilter.load(tmp_path / "m.npz")
    assert g.n_components == 2 and g.meta == {"mixture": 2}
    np.testing.assert_array_equal(g.extra_weights, f.extra_weights)
    assert g.components()[1] == [0.5, -0.25]
    bad = tmp_path / "bad.npz"
    np.savez(bad, weights=w, bias=0.0, object_cells=np.ones(4), cell=8,
             meta=np.array("{}"), extra_weights=w[None, :3], extra_bias=np.zeros(1))
    with pytest.raises(ValueError, match="mixture components"):
        RootFilter.load(bad)


@pytest.fixture(scope="module")
def committed() -> CameraIdentifier:
    return CameraIdentifier.load(None, DetectorConfig())


def test_committed_model_is_one_component_with_head_maps(committed):
    """The committed model has no mixture components, and its per-level maps are bit-identical
    to HEAD's single-filter product; a mixture of it with a component that never wins gives
    the same maps bit for bit (the max path adds nothing)."""
    f = committed.filt
    assert f.n_components == 1 and f.extra_weights is None
    img = np.random.default_rng(12).integers(0, 255, (200, 400)).astype(np.float32)
    _, planes, maps = committed.score_pyramid_planes(img)
    for pl, m in zip(planes, maps, strict=True):
        np.testing.assert_array_equal(m, score_planes_max(pl, [f.weights], f.bias,
                                                          committed.pad))
    dead = replace(f, extra_weights=f.weights[None].copy(), extra_bias=np.array([-1e6]))
    mix = CameraIdentifier(dead, committed.config)
    _, _, maps2 = mix.score_pyramid_planes(img)
    assert len(maps2) == len(maps)
    for a, b in zip(maps, maps2, strict=True):
        np.testing.assert_array_equal(a, b)


def _two_condition_renderer(synth):
    """Every other synthetic image is "low light" (darker, noisier) for the component label."""
    def render(seed, no_pallets, rng):
        s = synth(seed, no_pallets, rng)
        if seed % 2:
            g = s.gray.astype(np.float32) * 0.35 + rng.normal(0, 4, s.gray.shape)
            s.gray = np.clip(g, 0, 255).astype(np.uint8)
            s.conditions = {**s.conditions, "low_light": True}
        return s

    return render


def test_tiny_mixture_training_is_deterministic_and_finds_faces(synth):
    render = _two_condition_renderer(synth)
    tiny = dict(n_pos_images=8, n_neg_images=4, random_per_image=30, mining_rounds=2,
                mining_per_image=10, near_per_image=10, min_scale=0.3, per_octave=5,
                mixture=2, mixture_relabel=1, mixture_min_positives=2)
    f1, i1 = train_filter(render, TrainConfig(seed=0, **tiny))
    f2, _ = train_filter(render, TrainConfig(seed=0, **tiny))
    assert f1.n_components == 2 and f1.meta["mixture"] == 2
    assert min(f1.meta["mixture_positives"]) > 0
    np.testing.assert_array_equal(f1.extra_weights, f2.extra_weights)
    assert f1.components()[1] == f2.components()[1]
    assert not np.allclose(f1.weights, f1.extra_weights[0])
    assert i1["train_accuracy_pos"] > 0.8
    idf = CameraIdentifier(f1, DetectorConfig(threshold=-0.3, min_scale=0.3, per_octave=5,
                                              max_ellipse=10.0, max_shift=1.0,
                                              low_light_mean=None))
    for seed in (123_456, 123_457):  # a normal and a low-light unseen image
        s = render(seed, False, np.random.default_rng(seed))
        best = max(idf.identify(s.gray), key=lambda d: d.score)
        gt = s.boxes[0]
        iw = min(best.bbox[2], gt[2]) - max(best.bbox[0], gt[0])
        assert iw > 0.5 * (gt[2] - gt[0]), (seed, best.bbox, gt)


def test_control_statistics_scores_with_every_component(synth):
    """calibrate's control counting must run the mixture, not only component 0: a second
    component that fires everywhere (huge bias) changes the counts."""
    from services.camera.train import control_statistics

    filt, _ = train_filter(synth, TrainConfig(seed=0, n_pos_images=8, n_neg_images=4,
                                              random_per_image=30, mining_rounds=1,
                                              mining_per_image=10, near_per_image=10,
                                              min_scale=0.3, per_octave=5))
    pos = [synth(777_000 + i, False, np.random.default_rng(i)) for i in range(3)]
    info = {"threshold": -0.3, "level_threshold": -1.3, "cov_scale": [1.0, 1.0]}
    base = dict(max_ellipse=10.0, max_shift=1.0, low_light_mean=None, min_scale=0.3,
                per_octave=5)
    cfg = TrainConfig(min_scale=0.3, per_octave=5)
    one = control_statistics(filt, info, base, cfg, pos, [0, 1, 0])
    loud = replace(filt, extra_weights=np.zeros_like(filt.weights)[None],
                   extra_bias=np.array([50.0]))
    two = control_statistics(loud, info, base, cfg, pos, [0, 1, 0])
    assert one["matched"] > 0
    assert two != one


def test_default_model_path_unchanged():
    assert DEFAULT_MODEL.name == "pallet_hog.npz"
