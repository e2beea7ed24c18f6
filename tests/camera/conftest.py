"""Shared helpers: a tiny synthetic "pallet face" drawer (for unit tests of training code
only — the committed model is trained on the project simulator)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from services.camera.train import Sample


def draw_face(img: np.ndarray, u0: int, v0: int, w: int, h: int, shade: int = 200) -> None:
    """Deck board on top, three blocks, two dark openings: the silhouette of a fork face."""
    cv2.rectangle(img, (u0, v0), (u0 + w, v0 + h), shade, -1)
    bw = int(0.16 * w)
    top = v0 + int(0.2 * h)
    for k in range(2):
        x0 = u0 + bw + k * (w - bw) // 2
        cv2.rectangle(img, (x0, top), (x0 + (w - 3 * bw) // 2, v0 + int(0.85 * h)), 25, -1)


def synthetic_renderer(width: int = 320, height: int = 240):
    def render(seed: int, no_pallets: bool, rng: np.random.Generator) -> Sample:
        img = np.full((height, width), 90, np.uint8)
        img = np.clip(img + rng.normal(0, 6, img.shape), 0, 255).astype(np.uint8)
        for _ in range(3):  # clutter: plain boxes
            x, y = int(rng.integers(0, width - 60)), int(rng.integers(0, height - 40))
            x1, y1 = x + int(rng.integers(20, 60)), y + int(rng.integers(10, 40))
            cv2.rectangle(img, (x, y), (x1, y1),
                          int(rng.integers(120, 255)), -1)
        boxes, centers = [], []
        if not no_pallets:
            w = int(rng.integers(120, 200))
            h = int(round(w / 5.5))
            u0, v0 = int(rng.integers(5, width - w - 5)), int(rng.integers(20, height - h - 20))
            draw_face(img, u0, v0, w, h)
            boxes.append((u0, v0, u0 + w, v0 + h))
            centers.append((u0 + w / 2, v0 + h / 2))
        c = np.array(centers, float).reshape(-1, 2)
        return Sample(img, np.array(boxes, float).reshape(-1, 4), c,
                      np.array(centers, float).reshape(-1, 2), np.full(len(boxes), 3.0),
                      np.zeros(len(boxes)), seed, {"_ignore_boxes": []})

    return render


@pytest.fixture
def synth():
    return synthetic_renderer()


def _simulated_pallet(seed: int, yaw_deg: float = 0.0, distance: float = 2.5) -> np.ndarray:
    """One pallet alone in the simulated warehouse, rendered by the project simulator."""
    from forksight.sim.camera import render_image
    from forksight.sim.scenarios import random_scenario

    scn = random_scenario(seed, n_pallets=1, distance=(distance, distance),
                          yaw_deg=(yaw_deg, yaw_deg), distractors=False)
    return render_image(scn.scene, scn.world_T_camera(), scn.rig.intrinsics,
                        np.random.default_rng(0)).image


@pytest.fixture
def simulated_pallet():
    """``simulated_pallet(seed, yaw_deg=0, distance=2.5)`` → the rendered BGR image."""
    return _simulated_pallet


@pytest.fixture
def cli(capsys):
    """``cli(argv)`` → (exit code, stdout, stderr) of the forksight CLI."""
    from forksight.cli.main import main

    def run(argv: list[str]) -> tuple[int, str, str]:
        with pytest.raises(SystemExit) as ex:
            main(argv)
        out, err = capsys.readouterr()
        return int(ex.value.code or 0), out, err

    return run
