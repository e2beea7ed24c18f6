"""Speed work must not change any camera output (issue #4): the current pipeline reproduces
the identifications recorded with the pre-optimisation code (fd50563) on control renders
(seeds ≥ 300000: low-light clutter, low light, backlight, rejected detections) — full frame,
floor-band ROI and a low threshold. The 48-image version is
``benchmarks/camera_speed_equivalence.py check``."""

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
                   "max_ellipse": 0.5, "nms_overlap": 0.5, "offset_regressor": False}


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
