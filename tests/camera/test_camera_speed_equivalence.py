"""Speed work must not change any camera output (issue #4): the current pipeline reproduces
the identifications recorded with the pre-optimisation code (fd50563) on control renders
(seeds ≥ 300000: low-light clutter, low light, backlight, rejected detections) — full frame,
floor-band ROI and a low threshold. The 48-image version is
``benchmarks/camera_speed_equivalence.py check``; the byte-for-byte old/new comparison is
``benchmarks/camera_speed_dump.py``. Below: round 7's fast paths, each against the code it
replaced, on small synthetic inputs."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
GOLDEN = Path(__file__).resolve().parent / "data" / "speed_golden.json"


@pytest.fixture(scope="module")
def equivalence():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import camera_speed_equivalence as eq
    finally:
        sys.path.pop(0)
    return eq


# The recording's model (HEAD of fd50563…ab0c891) and detector settings: the check pins the
# pipeline code, not the deployed model (retraining changes outputs on purpose).
GOLDEN_MODEL = Path(__file__).resolve().parent / "data" / "speed_golden_model.npz"
GOLDEN_SETTINGS = {"low_light_blur": 2.0, "low_light_mean": 36.0, "per_octave": 15,
                   "fusion_octaves": 0.8, "roi": None, "image_scale": 1.0, "max_shift": 0.2,
                   "max_ellipse": 0.5, "nms_overlap": 0.5, "offset_regressor": False,
                   "backlight_model": None, "low_light_model": None,
                   "verifier_model": None, "verifier_floor": None, "offset_model": None,
                   "covariance_model": None, "ground_model": None,
                   "openings_model": None}  # one filter, as recorded


@pytest.fixture(scope="module")
def idfs(equivalence):
    return equivalence.identifiers(str(GOLDEN_MODEL), GOLDEN_SETTINGS)


RECORDS = json.loads(GOLDEN.read_text())["records"]


@pytest.mark.parametrize("rec", RECORDS, ids=[str(r["seed"]) for r in RECORDS])
def test_outputs_equal_pre_optimisation_recording(rec, equivalence, idfs):
    img, cond = equivalence.render(rec["seed"])
    assert cond == rec["conditions"]  # the render itself is the recorded one
    worst, bad = equivalence.compare(rec["outputs"], equivalence.outputs(img, idfs), 1e-6)
    assert not bad, bad
    assert worst <= 1e-6


def test_comparison_detects_a_changed_output(equivalence):
    rec = next(r for r in RECORDS if r["outputs"]["low_threshold"])
    changed = json.loads(json.dumps(rec["outputs"]))
    changed["low_threshold"][0]["peak"][0] *= 1 + 1e-5
    changed["low_threshold"][-1]["accepted"] = not changed["low_threshold"][-1]["accepted"]
    worst, bad = equivalence.compare(rec["outputs"], changed, 1e-6)
    assert worst > 1e-6 and len(bad) == 2
    assert sum(len(v) for r in RECORDS for v in r["outputs"].values()) >= 20


# --- Round 7 fast paths, each against the code it replaced (small synthetic inputs) --------
# Comparisons are on the raw bytes (tobytes), so even a sign-of-zero change would fail —
# except the BLAS scoring, which is compared to its float32 rounding (SCORE_ATOL).

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from services.camera import hog, scoremap  # noqa: E402
from services.camera.model import _max_shifted, score_planes_max  # noqa: E402

SCORE_ATOL = 5e-5  # float32 rounding of a 4,464-term score (see the scoring test)


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def _hist(seed: int, shape: tuple[int, int] = (23, 37)) -> np.ndarray:
    """(Hc, Wc, 18) float32 cell histograms with empty cells, tiny and large values."""
    rng = np.random.default_rng(seed)
    h = (rng.gamma(0.6, 40.0, (*shape, 18)) * (rng.random((*shape, 18)) < 0.7)).astype(np.float32)
    h[2:5, 3:9] = 0.0  # a flat (gradient-free) patch
    h[-1, -1] *= np.float32(1e-6)
    return h


def _head_score_planes_max(planes, weights, bias=0.0, pad=(0, 0), biases=None):
    """HEAD's (round 6) score_planes_max: a zeroed 2·px-padded buffer, one product per row."""
    d, h0, w0 = planes.shape
    py, px = pad
    h, w = h0 + 2 * py, w0 + 2 * px
    fh, fw, _ = weights[0].shape
    oh, ow = h - fh + 1, w - fw + 1
    if oh <= 0 or ow <= 0:
        return np.zeros((max(oh, 0), max(ow, 0)), np.float32)
    k = fh * fw
    taps = np.concatenate([np.asarray(wk, np.float32).reshape(k, d) for wk in weights])
    g = np.zeros((taps.shape[0], h, w), np.float32)
    for r in range(h0):
        np.matmul(taps, planes[:, r, :], out=g[:, py + r, px:px + w0])
    return _max_shifted(g.reshape(taps.shape[0], h * w), len(weights), h, w, fh, fw, bias,
                        biases)


def _head_normalise_map(m):
    m0 = m.astype(np.float64) - float(np.min(m))
    s = float(m0.sum())
    if not np.isfinite(s) or s <= 0.0:
        return np.full(m.shape, 1.0 / m.size)
    return m0 / s


def _head_fuse_maps(maps):
    if not maps:
        return None
    mr = np.full(maps[0].shape, 1.0 / maps[0].size)
    for m in maps:
        prod = mr * _head_normalise_map(m)
        s = float(prod.sum())
        if not np.isfinite(s) or s <= 0.0:
            return None
        mr = prod / s
    return mr


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("eps", [1e-4, 3.7])
def test_planes_from_chw_equal_replaced_planes(seed, eps):
    h = _hist(seed)
    want = hog.felzenszwalb_planes(h, eps)
    got = hog.planes_from_chw(np.ascontiguousarray(h.transpose(2, 0, 1)), eps)
    assert _same_bits(got, want)
    assert np.count_nonzero(want[:27] >= np.float32(0.3999)) > 0  # truncated at all four blocks
    for shape in [(2, 9), (3, 3), (9, 2)]:  # degenerate levels
        z = _hist(seed, shape)
        assert _same_bits(hog.planes_from_chw(np.ascontiguousarray(z.transpose(2, 0, 1))),
                          hog.felzenszwalb_planes(z))


def test_threshold_trunc_is_minimum():
    rng = np.random.default_rng(5)
    t = np.concatenate([rng.uniform(0, 0.5, 4000), [0.2, np.nextafter(0.2, 1), 0.0, 1e-30,
                                                    3e38]]).astype(np.float32)
    t = t.reshape(1, -1)
    got = cv2.threshold(t.copy(), 0.2, 0.2, cv2.THRESH_TRUNC)[1]
    assert _same_bits(got, np.minimum(t, np.float32(0.2)))
    t2 = t.copy()
    t2[0, 0] = np.float32(0.2000001)  # a value the two would have to agree on as well
    assert not _same_bits(np.minimum(t2, np.float32(0.2)), t2)


@pytest.mark.parametrize("size", [(29, 17), (33, 21), (12, 9), (36, 22)])
def test_resize_planes_equal_replaced_resize(size):
    h = _hist(3, (24, 40))
    w_, h_ = size
    want = hog._resize_channels(hog._split4(h), w_, h_, 1.37)
    got = hog._resize_planes(hog._split4(h), w_, h_, 1.37)
    assert _same_bits(got, np.ascontiguousarray(want.transpose(2, 0, 1)))


def test_pyramid_histograms_chw_equal_hwc():
    rng = np.random.default_rng(11)
    img = cv2.GaussianBlur(rng.uniform(0, 255, (150, 230)).astype(np.float32), (0, 0), 1.5)
    scales = hog.pyramid_scales(img.shape, 0.3, 1.0, 4, (3, 5))
    assert len(scales) > 5
    for noise in [(None, None), (1.0, 1.0)]:
        a = list(hog._pyramid_histograms(img, scales, 8, 4, True, *noise))
        b = list(hog._pyramid_histograms(img, scales, 8, 4, True, *noise, chw=True))
        for (s1, h1, e1, p1), (s2, h2, e2, p2) in zip(a, b, strict=True):
            assert (s1, e1, p1) == (s2, e2, p2)
            assert _same_bits(h2, np.ascontiguousarray(h1.transpose(2, 0, 1)))


@pytest.mark.parametrize("pad", [(4, 13), (0, 0), (2, 1), (1, 30), (0, 23)])
@pytest.mark.parametrize("k", [1, 2])
def test_shared_gap_scores_equal_replaced_scoring(pad, k):
    rng = np.random.default_rng(17 + k)
    planes = np.ascontiguousarray(rng.uniform(0, 0.4, (31, 15, 41)).astype(np.float32))
    planes[:, 3:6, 10:20] = 0.0  # zero features (a flat patch)
    ws = [rng.normal(size=(6, 24, 31)).astype(np.float32) for _ in range(k)]
    biases = None if k == 1 else [0.1, -0.4]
    want = _head_score_planes_max(planes, ws, -0.3, pad, biases)
    got = score_planes_max(planes, ws, -0.3, pad, biases)
    # The same dot products. The BLAS may block the two layouts' matrix products
    # differently (numpy 2.4.6's OpenBLAS on a fresh machine does), so the float32 sums
    # agree to their rounding (≤ 8e-6 on scores of ±40), not always bit for bit.
    assert want.size > 0 and got.shape == want.shape and got.dtype == want.dtype
    np.testing.assert_allclose(got, want, rtol=0, atol=SCORE_ATOL)
    bad = planes.copy()
    bad[0, 7, 20] += np.float32(0.01)  # one feature moved by 0.01 is seen
    assert np.abs(score_planes_max(bad, ws, -0.3, pad, biases) - want).max() > 10 * SCORE_ATOL


def test_in_place_map_fusion_equal_replaced_fusion():
    rng = np.random.default_rng(23)
    maps = [rng.normal(size=(40, 70)).astype(np.float32) for _ in range(6)]
    maps.append(np.full((40, 70), 0.5, np.float32))  # a flat map (uniform branch)
    for m in maps:
        assert _same_bits(scoremap.normalise_map(m), _head_normalise_map(m))
    assert _same_bits(scoremap.fuse_maps(maps), _head_fuse_maps(maps))
    disjoint = [np.pad(np.ones((5, 5), np.float32), ((0, 35), (0, 65))),
                np.pad(np.ones((5, 5), np.float32), ((35, 0), (65, 0)))]
    assert scoremap.fuse_maps(disjoint) is None and _head_fuse_maps(disjoint) is None


@pytest.mark.parametrize("sigma", [2.0, 3.0, 5.0])
def test_roi_band_blur_equals_cut_of_frame_blur(sigma):
    rng = np.random.default_rng(29)
    g = rng.uniform(0, 40, (180, 96)).astype(np.float32)
    full = cv2.GaussianBlur(g, (0, 0), sigma)
    for rows in [(60, 120), (0, 30), (170, 180), (0, 180), (90, 91)]:
        assert _same_bits(hog._blur(g, sigma, rows), full[rows[0]:rows[1]])
    assert _same_bits(hog.denoise_low_light(g, 36.0, sigma, (60, 120)), full[60:120])
    bright = g + np.float32(100)
    assert hog.denoise_low_light(bright, 36.0, sigma, (60, 120)).base is not None  # not blurred


def _head_histograms(gray: np.ndarray, cell: int = 8) -> np.ndarray:
    """HEAD's (round 6) _histograms: one bincount over the whole level."""
    h, w = (gray.shape[0] // cell) * cell, (gray.shape[1] // cell) * cell
    g = np.ascontiguousarray(gray[:h, :w], dtype=np.float32)
    mag, ang = cv2.cartToPolar(cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=1),
                               cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=1))
    b = ang.reshape(-1)
    b *= np.float32(hog.N_SIGNED / (2 * np.pi))
    npx = b.size
    idx = np.empty(2 * npx, np.intp)
    b0 = idx[:npx]
    np.copyto(b0, b, casting="unsafe")
    frac = b - b0.astype(np.float32)
    m = mag.reshape(-1)
    w1 = np.multiply(frac, m, out=frac)
    wts = np.empty(2 * npx, np.float64)
    wts[:npx] = np.subtract(m, w1, out=m)
    wts[npx:] = w1
    b0 += hog._cell_index(h, w, cell)
    np.add(b0, 1, out=idx[npx:])
    nb = hog.N_SIGNED + 1
    n = (h // cell) * (w // cell) * nb
    hist = np.bincount(idx, weights=wts, minlength=n + 1)[:n].reshape(h // cell, w // cell, nb)
    hist[:, :, 0] += hist[:, :, hog.N_SIGNED]
    return hist[:, :, :hog.N_SIGNED].astype(np.float32)


@pytest.mark.parametrize("shape", [(250, 1024), (131, 77), (8, 40), (136, 9), (128, 64)])
def test_banded_histograms_equal_one_bincount(shape):
    rng = np.random.default_rng(31)
    img = cv2.GaussianBlur(rng.uniform(0, 255, shape).astype(np.float32), (0, 0), 1.2)
    img[: shape[0] // 2, : shape[1] // 3] = 17.0  # a flat region (zero gradients)
    got, _ = hog._histograms(img, 8, None, False)
    assert _same_bits(got, _head_histograms(img))
    assert got.sum() > 0
