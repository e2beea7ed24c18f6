"""Procedural materials for the simulated camera: wood, cardboard, concrete, steel, fabric.

Every material is a vectorised function of the texture coordinates of the pixels it covers
(metres on the face, ``s`` along the face's U axis, ``t`` along V) and of the pixel footprint
(metres per pixel), which fades out detail finer than a pixel — a cheap mip-map that keeps
far-away grain from turning into moiré. All randomness comes from the caller's generator
through a :class:`TextureBank`, so a seed reproduces the image bit for bit.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

# Material ids (the renderer maps scene kinds to these).
BACKGROUND, FLOOR, WOOD, CARDBOARD, LOAD, CONCRETE, STEEL_BLUE, STEEL_ORANGE = range(8)
METAL, FABRIC, GREY, DOOR, PAINT_YELLOW, COLUMN, PERSON, FURNITURE, SHUTTER = range(8, 17)

KIND_MATERIAL: dict[str, int] = {
    "board": WOOD, "block": WOOD, "cross_board": WOOD, "deck": WOOD,
    "planks": WOOD, "crate": WOOD, "loose_block": WOOD,
    "load": LOAD, "box": CARDBOARD, "wall": CONCRETE,
    "rack_upright": STEEL_BLUE, "rack_beam": STEEL_ORANGE,
    "column": COLUMN, "post": PAINT_YELLOW, "leg": METAL, "person_leg": FABRIC,
    "person": PERSON, "floor_marking": PAINT_YELLOW, "furniture": FURNITURE, "plate": METAL,
    "shutter": SHUTTER,
}

# BGR albedo (0–255 display values) of the untextured materials.
BASE_BGR: dict[int, tuple[float, float, float]] = {
    BACKGROUND: (62.0, 64.0, 66.0),
    FLOOR: (128.0, 131.0, 133.0),
    CARDBOARD: (92.0, 146.0, 190.0),
    LOAD: (92.0, 146.0, 190.0),
    CONCRETE: (168.0, 170.0, 170.0),
    STEEL_BLUE: (150.0, 78.0, 22.0),
    STEEL_ORANGE: (20.0, 105.0, 225.0),
    METAL: (120.0, 122.0, 125.0),
    FABRIC: (52.0, 42.0, 38.0),
    GREY: (135.0, 135.0, 135.0),
    DOOR: (255.0, 255.0, 255.0),
    PAINT_YELLOW: (20.0, 190.0, 225.0),
    COLUMN: (165.0, 166.0, 166.0),
    PERSON: (40.0, 200.0, 235.0),
    FURNITURE: (150.0, 160.0, 168.0),
    SHUTTER: (128.0, 122.0, 112.0),
}

# Wood colours of pallets and of wooden distractors: fresh pine, aged, weathered grey.
WOOD_PALETTE = np.array(
    [[118.0, 172.0, 212.0], [96.0, 150.0, 196.0], [110.0, 140.0, 165.0], [125.0, 135.0, 142.0]]
)


def _periodic_noise(rng: np.random.Generator, n: int, sigma: float) -> np.ndarray:
    """Tileable Gaussian-filtered white noise, zero mean and unit std (FFT filter = wraps)."""
    w = rng.standard_normal((n, n))
    f = np.fft.fftfreq(n)
    g = np.exp(-2.0 * (np.pi * sigma) ** 2 * (f[:, None] ** 2 + f[None, :] ** 2))
    out = np.real(np.fft.ifft2(np.fft.fft2(w) * g))
    out = (out - out.mean()) / (out.std() + 1e-12)
    return out.astype(np.float32)


@dataclass
class TextureBank:
    """Noise tiles shared by all materials of one frame: fine, mid and low frequency noise
    plus a sparse "knot" tile of dark elliptical spots."""

    fine: np.ndarray
    mid: np.ndarray
    low: np.ndarray
    knots: np.ndarray
    n: int = 256

    @staticmethod
    def create(rng: np.random.Generator, n: int = 256) -> TextureBank:
        fine = _periodic_noise(rng, n, 0.8)
        mid = _periodic_noise(rng, n, 4.0)
        low = _periodic_noise(rng, n, 16.0)
        spots = np.zeros((n, n), np.float32)
        k = 14
        xy = rng.integers(0, n, (k, 2))
        r = rng.uniform(2.0, 5.0, k)
        for (x, y), rr in zip(xy, r, strict=True):
            for dx in (-n, 0, n):  # draw wrapped copies so the tile stays periodic
                for dy in (-n, 0, n):
                    cv2.circle(spots, (int(x + dx), int(y + dy)), int(rr), 1.0, -1, cv2.LINE_AA)
        spots = cv2.GaussianBlur(spots, (0, 0), 1.2)
        return TextureBank(fine, mid, low, np.clip(spots, 0.0, 1.0), n)

    def sample(self, tile: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Bilinear, wrapped lookup of ``tile`` at tile-pixel coordinates (x, y), any length."""
        m = x.size
        if m == 0:
            return np.zeros(0, np.float32)
        cols = 1024
        rows = -(-m // cols)
        mx = np.zeros(rows * cols, np.float32)
        my = np.zeros(rows * cols, np.float32)
        _wrap(np.asarray(x, np.float32), self.n, mx[:m])
        _wrap(np.asarray(y, np.float32), self.n, my[:m])
        out = cv2.remap(
            tile, mx.reshape(rows, cols), my.reshape(rows, cols), cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_WRAP,
        )
        return out.reshape(-1)[:m]


def _wrap(x: np.ndarray, n: int, out: np.ndarray) -> None:
    """out = x mod n for float32 (floor form: several times faster than np.mod)."""
    np.multiply(x, np.float32(1.0 / n), out=out)
    np.floor(out, out=out)
    out *= np.float32(-n)
    out += x


def _mod(x: np.ndarray, n: float | np.ndarray) -> np.ndarray:
    """x mod n (≥ 0) in the floor form, much faster than np.mod on large arrays."""
    return x - np.floor(x / n) * n


def _fade(footprint: np.ndarray, period: float) -> np.ndarray:
    """Contrast kept of a pattern of ``period`` metres seen with ``footprint`` m/px."""
    return np.exp(-((2.0 * footprint / period) ** 2)).astype(np.float32)


@dataclass
class PixelSet:
    """The pixels of one material with everything their texture needs (1-D arrays)."""

    s: np.ndarray  # metres along the face's U axis (grain direction for side-grain wood)
    t: np.ndarray  # metres along V
    z: np.ndarray  # world height of the pixel's point
    fp: np.ndarray  # pixel footprint, metres per pixel
    tint: np.ndarray  # (N, 3) per-face BGR albedo
    off: np.ndarray  # (N, 2) per-face texture offset (metres)
    pith: np.ndarray  # (N, 2) per-face pith position for end grain (metres in s, t)
    end: np.ndarray  # bool, face shows end grain
    variant: np.ndarray  # per-owner random number in [0, 1)
    wu: np.ndarray  # face extent along U (metres)
    wv: np.ndarray  # face extent along V
    vertical: np.ndarray  # bool, V is the world up axis


def wood(p: PixelSet, tex: TextureBank) -> np.ndarray:
    """Planed pine/spruce: grain stripes warped by low-frequency noise, fibres, knots; end
    grain darker with growth rings around an off-face pith."""
    s = p.s + p.off[:, 0]
    t = p.t + p.off[:, 1]
    warp = tex.sample(tex.low, s * 40.0, t * 160.0)
    fib = tex.sample(tex.fine, s * 90.0, t * 900.0)
    blotch = tex.sample(tex.mid, s * 60.0, t * 60.0)
    grain = np.sin(2 * np.pi * (t / 0.006 + 0.9 * warp))
    streak = tex.sample(tex.mid, s * 4.0, t * 150.0)  # long darker bands along the grain
    v = 1.0 + 0.10 * grain * _fade(p.fp, 0.006) + 0.05 * fib * _fade(p.fp, 0.002)
    v += 0.04 * blotch + 0.07 * streak * _fade(p.fp, 0.015)
    knot = tex.sample(tex.knots, s * 55.0, t * 260.0)
    v *= 1.0 - 0.55 * knot
    # end grain: rings around the pith, darker and a little redder (eq.: none, appearance)
    r = np.hypot(p.s - p.pith[:, 0], p.t - p.pith[:, 1])
    rings = np.sin(2 * np.pi * (r / 0.004 + 0.5 * warp))
    ve = 0.70 * (1.0 + 0.08 * rings * _fade(p.fp, 0.004) + 0.06 * fib * _fade(p.fp, 0.002))
    ve += 0.04 * blotch
    v = np.where(p.end, ve, v)
    col = p.tint * v[:, None]
    col[p.end] *= np.array([0.88, 0.93, 1.0])
    return col


def cardboard(p: PixelSet, tex: TextureBank, tape: bool = True) -> np.ndarray:
    """Corrugated board: mottled brown, faint flutes, a strip of tape across the middle."""
    s = p.s + p.off[:, 0]
    t = p.t + p.off[:, 1]
    v = 1.0 + 0.05 * tex.sample(tex.mid, s * 40, t * 40) + 0.04 * tex.sample(
        tex.fine, s * 300, t * 300
    ) * _fade(p.fp, 0.003)
    col = p.tint * v[:, None]
    if tape:
        band = np.abs(p.s - p.wu / 2) < 0.025
        col[band] = col[band] * 0.85 + np.array([25.0, 28.0, 30.0])
    return col


def load(p: PixelSet, tex: TextureBank) -> np.ndarray:
    """Palletised goods: stacked cartons (grid of seams) or cartons under stretch wrap."""
    box_w, box_h = 0.40, 0.30
    su = _mod(p.s + 0.13 * p.variant, box_w)
    per = np.where(p.vertical, box_h, box_w)  # carton height on the sides, width on top
    tv = _mod(p.t, per)
    seam = (np.minimum(su, box_w - su) < 0.006) | (np.minimum(tv, per - tv) < 0.006)
    col = cardboard(p, tex, tape=False)
    col[seam] *= 0.62
    wrapped = p.variant > 0.5
    if wrapped.any():
        w = wrapped
        streak = tex.sample(tex.low, p.s[w] * 30.0, p.t[w] * 300.0)
        gloss = 0.5 + 0.5 * np.tanh(1.5 * streak)
        grey = col[w].mean(axis=1, keepdims=True)
        col[w] = 0.55 * col[w] + 0.45 * grey + (35.0 + 45.0 * gloss)[:, None]
    return col


def concrete(p: PixelSet, tex: TextureBank, seams: bool = True) -> np.ndarray:
    """Painted concrete-block wall: large stains, fine speckle, mortar joints."""
    s = p.s + p.off[:, 0]
    v = 1.0 + 0.06 * tex.sample(tex.low, s * 8, p.z * 8) + 0.04 * tex.sample(
        tex.fine, s * 150, p.z * 150
    ) * _fade(p.fp, 0.005)
    if seams:
        row = np.floor(p.z / 0.2)
        h = _mod(s + 0.2 * _mod(row, 2), 0.4)
        zz = _mod(p.z, 0.2)
        joint = (np.minimum(zz, 0.2 - zz) < 0.005) | (np.minimum(h, 0.4 - h) < 0.005)
        v = np.where(joint & p.vertical, v * (1.0 - 0.12 * _fade(p.fp, 0.02)), v)
    return p.tint * v[:, None]


def column(p: PixelSet, tex: TextureBank) -> np.ndarray:
    """Concrete column with a yellow/black safety band at the foot."""
    col = concrete(p, tex, seams=False)
    foot = p.z < 1.0
    stripe = _mod((p.s + p.z) / 0.2, 1.0) < 0.5
    col[foot & stripe] = np.array(BASE_BGR[PAINT_YELLOW])
    col[foot & ~stripe] = np.array([30.0, 30.0, 32.0])
    return col


def steel(p: PixelSet, tex: TextureBank, holes: bool) -> np.ndarray:
    """Painted steel section; uprights carry a column of slot holes every 50 mm."""
    v = 1.0 + 0.03 * tex.sample(tex.mid, p.s * 50, p.z * 50)
    col = p.tint * v[:, None]
    if holes:
        zz = _mod(p.z, 0.05)
        slot = (zz > 0.015) & (zz < 0.035) & (np.abs(p.s - p.wu / 2) < 0.012) & p.vertical
        col[slot] *= 0.25 + 0.75 * (1.0 - _fade(p.fp, 0.02)[slot, None])
    return col


def floor_value(x: np.ndarray, y: np.ndarray, fp: np.ndarray, tex: TextureBank) -> np.ndarray:
    """Grey level factor of a sealed concrete floor: stains, tyre marks along the aisle,
    speckle and saw-cut joints every 6 m (offset so they do not line up with the origin)."""
    v = 1.0 + 0.03 * tex.sample(tex.low, x * 6, y * 6) + 0.03 * tex.sample(tex.mid, x * 25, y * 25)
    v += 0.06 * tex.sample(tex.fine, x * 400, y * 400) * _fade(fp, 0.003)
    v -= 0.07 * np.clip(tex.sample(tex.low, x * 1.5, y * 40.0), 0, None)  # tyre marks
    jx = _mod(x + 2.1, 6.0)
    jy = _mod(y + 3.3, 6.0)
    joint = (np.minimum(jx, 6.0 - jx) < 0.004) | (np.minimum(jy, 6.0 - jy) < 0.004)
    return np.where(joint, v * (1.0 - 0.2 * _fade(fp, 0.02)), v).astype(np.float32)


def fabric(p: PixelSet, tex: TextureBank) -> np.ndarray:
    v = 1.0 + 0.08 * tex.sample(tex.fine, p.s * 200, p.z * 200) * _fade(p.fp, 0.003)
    v += 0.06 * tex.sample(tex.mid, p.s * 30, p.z * 30)
    return p.tint * v[:, None]


def person(p: PixelSet, tex: TextureBank) -> np.ndarray:
    """Hi-vis vest with reflective bands on the torso, a white helmet/face above 1.45 m."""
    col = fabric(p, tex)
    band = (np.abs(p.z - 1.05) < 0.025) | (np.abs(p.z - 1.25) < 0.025)
    col[band] = np.array([185.0, 185.0, 180.0])
    col[p.z > 1.45] = np.array([120.0, 150.0, 190.0])
    return col


def shutter(p: PixelSet, tex: TextureBank) -> np.ndarray:
    """Roller shutter: horizontal steel slats every 8 cm."""
    zz = _mod(p.z, 0.08)
    v = 1.0 - 0.25 * (zz < 0.012) * _fade(p.fp, 0.02)
    v += 0.03 * tex.sample(tex.mid, p.s * 20, p.z * 20)
    return p.tint * v[:, None]


def plain(p: PixelSet, tex: TextureBank) -> np.ndarray:
    v = 1.0 + 0.03 * tex.sample(tex.mid, p.s * 40, p.t * 40)
    return p.tint * v[:, None]


def shade(material: int, p: PixelSet, tex: TextureBank) -> np.ndarray:
    """(N, 3) float BGR albedo of the pixels of one material."""
    if material == WOOD:
        return wood(p, tex)
    if material == CARDBOARD:
        return cardboard(p, tex)
    if material == LOAD:
        return load(p, tex)
    if material == CONCRETE:
        return concrete(p, tex)
    if material == COLUMN:
        return column(p, tex)
    if material in (STEEL_BLUE, STEEL_ORANGE, METAL):
        return steel(p, tex, holes=material == STEEL_BLUE)
    if material == FABRIC:
        return fabric(p, tex)
    if material == PERSON:
        return person(p, tex)
    if material == SHUTTER:
        return shutter(p, tex)
    return plain(p, tex)
