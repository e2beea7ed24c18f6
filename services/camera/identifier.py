"""Camera pallet identifier: HOG pyramid → root-filter scores → NMS → per-detection score
map fusion (eq. 3.1–3.3) → false-positive test → pre-fusion correction (eq. 5.10).

Output per detection: bbox, peak pixel, 2×2 covariance (pixels²), score, accepted, reason.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from forksight.errors import InputError
from forksight.messages import CameraIdentification
from services.camera.correction import PeakCorrection
from services.camera.covariance_fit import load as load_covariance
from services.camera.gate import BacklightGate, FrameGate
from services.camera.ground import GroundCheck
from services.camera.ground import load as load_ground
from services.camera.hog import (
    denoise_by_noise,
    denoise_low_light,
    gamma_compress,
    mirror_features,
    plane_pyramid,
    pyramid_scales,
    takes_low_light_blur,
    to_gray,
)
from services.camera.model import RootFilter, score_planes_max
from services.camera.offset import OffsetRegressor, peak_shift
from services.camera.offset_fit import load as load_offsets
from services.camera.openings import OpeningsCheck, opening_contrast
from services.camera.openings import load as load_openings
from services.camera.scoremap import (
    Detection,
    check_detection,
    ellipse_extent,
    fuse_maps,
    level_submap,
    map_gaussian,
    nms,
    overlaps_min,
)
from services.camera.verifier import Verifier, frame_class, shape_bounds, shape_features

DEFAULT_MODEL = Path(__file__).resolve().parent / "models" / "pallet_hog.npz"


@dataclass
class DetectorConfig:
    """Camera-specific settings (the ``pallet_detector`` section of the camera YAML).
    None means "use the value fitted with the model"."""

    model: str = str(DEFAULT_MODEL)
    roi: tuple[int, int] | None = None  # image rows [v0, v1) where floor pallets appear
    image_scale: float = 1.0  # thesis: 0.5–1.0; the top pyramid level
    min_scale: float = 0.15
    # 15 levels per octave (Felzenszwalb: 10) and the eq. 3.2 product over ±0.8 octave: more
    # multiplied level maps give the sharp eq. 3.3 map the thesis's 50 % ellipse test needs
    # (chosen on the control set, docs/qualification/camera_training.md).
    per_octave: int = 15
    threshold: float | None = None
    nms_overlap: float = 0.5
    max_shift: float = 0.2  # thesis: peak within 20 % of the box from its centre
    max_ellipse: float = 0.5  # thesis: ellipse within 50 % of the box
    ellipse_p: float = 0.95
    fusion_octaves: float = 0.8  # levels within ± this many octaves of the detection
    level_margin: float = 1.0  # a level "identifies" the object when its score in the box
    # reaches threshold − margin (the SVM margin: Felzenszwalb's detections are kept down
    # to score −1 on the margin scale)
    # Absolute level-inclusion score (None = the model's fitted value, else threshold −
    # level_margin): decoupled from the detection threshold, so raising the threshold against
    # clutter does not also thin out the eq. 3.2 product (and broaden every accepted map).
    level_threshold: float | None = None
    # Optional relative inclusion (None = off): a level enters the product only when its
    # in-box maximum also reaches the detection's own score − level_relative.
    level_relative: float | None = None
    max_detections: int = 10
    correction: dict[str, float] | None = None  # eq. 5.10 {k_w, k_h}
    cov_scale: tuple[float, float] | None = None  # eq. 3.3 σ → honest σ (fitted)
    cov_floor_px: float | None = None
    # Low light: HOG is gain-invariant, so a dark frame fails on sensor noise, not on contrast;
    # frames whose mean grey level is below ``low_light_mean`` are denoised with a Gaussian of
    # ``low_light_blur`` px before the pyramid (None = off). Training images: low light has
    # mean 9–31, all others ≥ 41 (docs/qualification/camera_training.md). The model is
    # trained with the same step, so it is on by default.
    low_light_mean: float | None = 36.0
    low_light_blur: float = 2.0
    # Noise-driven denoising (hog.denoise_by_noise), replaces the mean-grey rule when set:
    # frames whose measured noise σ̂ ≥ noise_blur_min are smoothed with min(k·σ̂, max) px.
    noise_blur_k: float | None = None
    noise_blur_min: float = 5.0
    noise_blur_max: float = 5.0
    # Appearance-based horizontal offset of the peak (services/camera/offset.py), applied
    # before eq. 5.10 when the model carries a fitted regressor; False = eq. 5.10 only.
    offset_regressor: bool = True
    # Noise floor inside the HOG (hog.noise_energy / hog._histograms; None = off): at every
    # exact pyramid level the gradient floor g (median |∇I|, an observable of the frame) sets
    # an ε = β²·4·(64·g)²/9 in the block normalisation (hog_noise_eps = β) and/or a soft
    # threshold k·g of the gradient magnitudes (hog_noise_floor = k), so pure-noise cells
    # are not normalised up to full contrast. The model must be trained with the same values.
    hog_noise_eps: float | None = None
    hog_noise_floor: float | None = None
    # Photometric compression 255·(I/255)^γ after denoising (hog.gamma_compress; None = off).
    hog_gamma: float | None = None
    # Frame classes with their own model (gate.py; each with its own fitted threshold and
    # calibration; None = the class uses ``model``): backlit frames (≥ backlight_min_fraction
    # of the frame at grey ≥ backlight_level) and low-light frames (mean < low_light_mean).
    backlight_model: str | None = None
    low_light_model: str | None = None
    backlight_level: float = 250.0
    backlight_min_fraction: float = 1e-3
    # Stationary low-light burst (burst.py): a dark frame is identified on the mean of the
    # last ``burst_frames`` frames taken while the vehicle stood still (1 = off).
    burst_frames: int = 1
    # Second-stage verifier (verifier.py; None = off): the root filter proposes candidates
    # down to the verifier's proposal score, and a candidate that passes the shape tests is
    # accepted only when the verifier's score reaches its frame class's threshold.
    verifier_model: str | None = None
    # Skip eq. 3.1–3.3 for a proposal whose best possible verifier score (over every map
    # shape the thesis's tests let through) is below the threshold: the same decisions,
    # without the map fusion cost of the many low proposals (False = always describe).
    verifier_skip: bool = True
    # Root score a candidate must reach before the verifier sees it (None = the verifier
    # file's proposal score, −1.0): the verifier then only raises the bar above it.
    verifier_floor: float | None = None
    # Peak covariance fitted on the deployed pipeline per frame class (covariance_fit.py;
    # None = the σ scales the filter files carry). An explicit cov_scale overrides both.
    covariance_model: str | None = None
    # Appearance offset regressors fitted per frame class on the deployed pipeline
    # (offset_fit.py; None = the filter files' own, offset.py). Needs offset_regressor.
    offset_model: str | None = None
    # Ground-plane consistency (ground.py; None = off): a detection whose box size does not
    # match the size its floor row implies for a pallet standing on the floor is rejected
    # before eq. 3.1–3.3. The file carries the camera's height, pitch, f_y and c_y.
    ground_model: str | None = None
    # Fork-pocket openings (openings.py; None = off): a detection whose pocket band shows no
    # contrast between blocks and openings (a solid face: a plank stack's sleeper) is
    # rejected before eq. 3.1–3.3. The file carries a minimum contrast per frame class.
    openings_model: str | None = None

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None, where: str = "pallet_detector") -> DetectorConfig:
        d = dict(d or {})
        names = {f.name for f in fields(cls)}
        bad = sorted(set(d) - names)
        if bad:
            raise InputError(f"{where}: unknown key(s) {', '.join(bad)}; "
                             f"allowed: {', '.join(sorted(names))}")
        cfg = cls(**d)
        if cfg.roi is not None:
            r = cfg.roi
            if (not isinstance(r, list | tuple) or len(r) != 2
                    or not all(isinstance(v, int) for v in r) or r[0] < 0 or r[1] <= r[0]):
                raise InputError(f"{where}.roi: must be [v0, v1] integer rows with v0 < v1")
            cfg.roi = (int(r[0]), int(r[1]))
        if not 0.1 <= float(cfg.image_scale) <= 2.0:
            raise InputError(f"{where}.image_scale: {cfg.image_scale} outside 0.1–2.0")
        if cfg.cov_scale is not None:
            cfg.cov_scale = (float(cfg.cov_scale[0]), float(cfg.cov_scale[1]))
        if isinstance(cfg.burst_frames, bool) or not isinstance(cfg.burst_frames, int) \
                or not 1 <= cfg.burst_frames <= 30:
            raise InputError(f"{where}.burst_frames: must be an integer 1–30, "
                             f"got {cfg.burst_frames!r}")
        return cfg

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# Model-fitted values a config may override: a frame class's own model keeps its own.
_FITTED = ("threshold", "level_threshold", "correction", "cov_scale", "cov_floor_px")


@dataclass
class CameraIdentifier:
    filt: RootFilter
    config: DetectorConfig = field(default_factory=DetectorConfig)
    # frame class → its own identifier (gate.py); empty = every frame uses ``filt``
    specialists: dict[str, CameraIdentifier] = field(default_factory=dict, init=False,
                                                     repr=False)
    gate: FrameGate | None = field(default=None, init=False, repr=False)
    frame_filter: str = field(default="main", init=False)  # "backlight" for that specialist
    verifier: Verifier | None = field(default=None, init=False, repr=False)
    covariance: dict[str, Any] | None = field(default=None, init=False, repr=False)
    offsets: dict[str, OffsetRegressor] = field(default_factory=dict, init=False, repr=False)
    ground: GroundCheck | None = field(default=None, init=False, repr=False)
    openings: OpeningsCheck | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        c = self.config
        if c.openings_model is not None:
            self.openings = load_openings(c.openings_model)
        if c.ground_model is not None:
            self.ground = load_ground(c.ground_model)
        if c.covariance_model is not None:
            self.covariance = load_covariance(c.covariance_model)
        if c.offset_model is not None:
            self.offsets = load_offsets(c.offset_model)[0]
            fh, fw = self.filt.shape
            if any(r.fw != fw or r.coef.size != (fh if r.kind == "window" else 1) * fw * 31
                   for r in self.offsets.values()):
                raise InputError(f"{c.offset_model}: offset regressors do not match the "
                                 f"root filter's {fw} columns")
        if c.verifier_model is not None:
            p = Path(c.verifier_model)
            if not p.is_file():
                raise InputError(f"{p}: no such camera verifier file")
            try:
                self.verifier = Verifier.load(p)
            except (OSError, KeyError, ValueError) as exc:
                raise InputError(f"{p}: not a camera verifier ({exc})") from exc
            if self.verifier.window_shape != self.filt.shape:
                raise InputError(f"{p}: verifier window {self.verifier.window_shape} does "
                                 f"not match the root filter {self.filt.shape}")
        for cls, path in (("backlight", c.backlight_model), ("low_light", c.low_light_model)):
            if path is not None:  # a gated filter (gate.py), same detector settings
                cfg = DetectorConfig(**{**c.to_dict(), "model": str(path), "backlight_model": None,
                                        "low_light_model": None, **dict.fromkeys(_FITTED)})
                self.specialists[cls] = CameraIdentifier.load(path, cfg)
                self.specialists[cls].frame_filter = cls
        if self.specialists:
            self.gate = FrameGate(BacklightGate(c.backlight_level, c.backlight_min_fraction),
                                  c.low_light_mean)

    @classmethod
    def load(cls, path: str | Path | None = None, config: DetectorConfig | None = None
             ) -> CameraIdentifier:
        cfg = config or DetectorConfig()
        p = Path(path) if path is not None else Path(cfg.model)
        if not p.is_file():
            raise InputError(f"{p}: no such camera model file")
        try:
            filt = RootFilter.load(p)
        except (OSError, KeyError, ValueError) as exc:
            raise InputError(f"{p}: not a camera model ({exc})") from exc
        return cls(filt, cfg)

    # -- fitted parameters (config overrides model meta) --------------------------------
    @property
    def threshold(self) -> float:
        t = self.config.threshold
        return float(t if t is not None else self.filt.meta.get("threshold", 0.0))

    def threshold_for(self, low_light: bool, frames: int = 1) -> float:
        """Detection threshold of a frame: denoised low-light frames have their own fitted
        one when the model carries it (dark clutter scores higher, train.calibrate), and a
        dark burst (burst.py) its own again (averaged clutter scores higher still)."""
        meta = self.filt.meta
        t = meta.get("threshold_low_light")
        if low_light and frames > 1 and meta.get("threshold_low_light_burst") is not None:
            t = meta["threshold_low_light_burst"]
        if low_light and t is not None and self.config.threshold is None:
            return float(t)
        return self.threshold

    def root_thresholds(self) -> dict[str, float]:
        """The root-score threshold of every verifier frame class (verifier.FRAME_CLASSES),
        as the model alone decides them: lit, single dark, dark burst, and backlit frames
        (the backlight filter's own; this filter's when there is none)."""
        bl = self.specialists.get("backlight")
        return {"normal": self.threshold_for(False), "low_light": self.threshold_for(True),
                "low_light_burst": self.threshold_for(True, 2),
                "backlight": bl.threshold if bl is not None else self.threshold}

    @property
    def level_threshold(self) -> float:
        t = self.config.level_threshold
        if t is None:
            t = self.filt.meta.get("level_threshold")
        return float(t if t is not None else self.threshold - self.config.level_margin)

    @property
    def correction(self) -> PeakCorrection:
        c = self.config.correction or self.filt.meta.get("correction") or {}
        return PeakCorrection(float(c.get("k_w", 0.0)), float(c.get("k_h", 0.0)))

    @property
    def cov_scale(self) -> tuple[float, float]:
        c = self.config.cov_scale or self.filt.meta.get("cov_scale") or (1.0, 1.0)
        return float(c[0]), float(c[1])

    def cov_scale_for(self, low_light: bool, frames: int = 1) -> tuple[float, float]:
        """σ scale of a frame: denoised low-light frames have their own fitted scale when the
        model carries one (their peaks scatter ~2× wider than the eq. 3.3 spread says), and
        a dark burst of several still frames (burst.py) its own again (less noise)."""
        if self.covariance is not None and self.config.cov_scale is None:
            fitted = self.covariance["classes"].get(frame_class(self.frame_filter, low_light,
                                                                frames))
            if fitted is not None:  # the deployed pipeline's own fit (covariance_fit.py)
                return float(fitted["scale"][0]), float(fitted["scale"][1])
        meta = self.filt.meta
        c = meta.get("cov_scale_low_light")
        if low_light and frames > 1 and meta.get("cov_scale_low_light_burst") is not None:
            c = meta["cov_scale_low_light_burst"]
        if low_light and c is not None and self.config.cov_scale is None:
            return float(c[0]), float(c[1])
        return self.cov_scale

    def low_light(self, gray: np.ndarray) -> bool:
        """The frame takes the low-light denoising (the mean-grey rule of preprocess)."""
        c = self.config
        return c.noise_blur_k is None and takes_low_light_blur(gray, c.low_light_mean,
                                                               c.low_light_blur)

    @property
    def cov_floor(self) -> float:
        f = self.config.cov_floor_px
        if f is None and self.covariance is not None:
            f = self.covariance["floor_px"]
        return float(f if f is not None else self.filt.meta.get("cov_floor_px", 0.0))

    def hog_setting(self, name: str) -> float | None:
        """A feature setting the filter was trained with (``hog_noise_eps``,
        ``hog_noise_floor``, ``hog_gamma``): the config's value, else the model's (so
        ``load(None, DetectorConfig())`` computes the features its filter expects)."""
        v = getattr(self.config, name)
        if v is None:
            v = self.filt.meta.get(name)
        return None if v is None else float(v)

    # -- pipeline ------------------------------------------------------------------------
    def score_pyramid(self, gray: np.ndarray) -> tuple[list[float], list[np.ndarray]]:
        scales, _, maps = self.score_pyramid_planes(gray)
        return scales, maps

    def score_pyramid_planes(self, gray: np.ndarray
                             ) -> tuple[list[float], list[np.ndarray], list[np.ndarray]]:
        """Scales, channel-first feature planes and score maps of every level."""
        cfg = self.config
        fh, fw = self.filt.shape
        scales = pyramid_scales(gray.shape[:2], cfg.min_scale, cfg.image_scale, cfg.per_octave,
                                (fh, fw), self.filt.cell)
        # Zero-feature padding (Felzenszwalb pads the pyramid too): every object centre
        # inside the image gets a score, so a box near the border is not fused with
        # made-up values; zero HOG features = a flat, gradient-free surround. The padding is
        # implicit in score_planes_max (no per-level np.pad / transpose copies).
        planes = plane_pyramid(gray, scales, self.filt.cell, cfg.per_octave,
                               noise_eps=self.hog_setting("hog_noise_eps"),
                               noise_floor=self.hog_setting("hog_noise_floor"))
        ws, bs = self.filt.components()  # one root filter, or a mixture (model.py)
        if self.filt.meta.get("mirror_pair"):  # the mirrored twin of every component
            ws, bs = ws + [mirror_features(w) for w in ws], bs + bs
        # per-component biases only for a mixture: a single filter keeps HEAD's exact path
        biases = bs if self.filt.n_components > 1 else None
        maps = [score_planes_max(p, ws, self.filt.bias, self.pad, biases) for p in planes]
        return scales, planes, maps

    def window(self, planes: np.ndarray, det: Detection) -> np.ndarray:
        """The detection's (fh, fw, 31) feature window (zero features outside the level,
        as the implicit padding of the scoring)."""
        fh, fw = self.filt.shape
        d, h, w = planes.shape
        y, x = det.cell
        out = np.zeros((d, fh, fw), np.float32)
        y0, y1, x0, x1 = max(y, 0), min(y + fh, h), max(x, 0), min(x + fw, w)
        if y1 > y0 and x1 > x0:
            out[:, y0 - y:y1 - y, x0 - x:x1 - x] = planes[:, y0:y1, x0:x1]
        return out.transpose(1, 2, 0)

    @property
    def offset_regressor(self) -> OffsetRegressor | None:
        if not self.config.offset_regressor:
            return None
        d = self.filt.meta.get("offset_regressor")
        return OffsetRegressor.from_dict(d) if d else None

    def offset_regressor_for(self, cls: str) -> OffsetRegressor | None:
        """The appearance offset of a frame class: the offset file's (offset_fit.py) when it
        has one for the class, else the filter file's."""
        if self.config.offset_regressor and cls in self.offsets:
            return self.offsets[cls]
        return self.offset_regressor

    @property
    def max_levels(self) -> int:
        """Levels within ± fusion_octaves of a detection: the most eq. 3.2 can multiply."""
        return int(2 * np.floor(self.config.fusion_octaves * self.config.per_octave + 1e-9)) + 1

    @property
    def pad(self) -> tuple[int, int]:
        fh, fw = self.filt.shape
        return fh // 2 + 1, fw // 2 + 1

    def raw_detections(self, scales: list[float], maps: list[np.ndarray],
                       threshold: float | None = None) -> list[Detection]:
        """Local maxima (3×3) above threshold at every level, as image-pixel boxes."""
        thr = self.threshold if threshold is None else threshold
        top, left, bottom, right = self.filt.object_cells
        c = self.filt.cell
        py, px = self.pad
        dets: list[Detection] = []
        kernel = np.ones((3, 3), np.uint8)
        for li, (s, m) in enumerate(zip(scales, maps, strict=True)):
            if m.size == 0:
                continue
            peak = (m >= cv2.dilate(m, kernel)) & (m > thr)
            ys, xs = np.nonzero(peak)
            for yp, xp in zip(ys.tolist(), xs.tolist(), strict=True):
                y, x = yp - py, xp - px
                u0 = c * (x + 1 + left) / s - 0.5
                v0 = c * (y + 1 + top) / s - 0.5
                u1 = c * (x + 1 + right) / s - 0.5
                v1 = c * (y + 1 + bottom) / s - 0.5
                dets.append(Detection((u0, v0, u1, v1), float(m[yp, xp]), li, s, (y, x)))
        return dets

    def describe(self, det: Detection, scales: list[float], maps: list[np.ndarray],
                 shape: tuple[int, int]) -> tuple[tuple[float, float], tuple[float, float], int]:
        """Eq. 3.1–3.3 on the detection's bbox sub-window: peak and σ (image pixels)."""
        h, w = shape
        u0, v0, u1, v1 = det.bbox
        us = np.arange(max(int(np.ceil(u0)), 0), min(int(np.floor(u1)), w - 1) + 1, dtype=float)
        vs = np.arange(max(int(np.ceil(v0)), 0), min(int(np.floor(v1)), h - 1) + 1, dtype=float)
        if us.size < 2 or vs.size < 2:
            return ((0.5 * (u0 + u1), 0.5 * (v0 + v1)), (float(u1 - u0), float(v1 - v0)), 0)
        top, left, bottom, right = self.filt.object_cells
        occ = (0.5 * (top + bottom), 0.5 * (left + right))
        subs = []
        thr = self.level_threshold
        if self.config.level_relative is not None:
            thr = max(thr, det.score - self.config.level_relative)
        for s, m in zip(scales, maps, strict=True):
            if m.size == 0 or abs(np.log2(s / det.scale)) > self.config.fusion_octaves + 1e-9:
                continue
            sub = level_submap(m, s, self.filt.cell, occ, us, vs, self.pad)
            if float(sub.max()) >= thr:  # the object is identified at this level
                subs.append(sub)
        fused = fuse_maps(subs)  # eq. 3.2
        if fused is None:
            return ((0.5 * (u0 + u1), 0.5 * (v0 + v1)), (float(u1 - u0), float(v1 - v0)), 0)
        peak, std = map_gaussian(fused, (float(us[0]), float(vs[0])))  # eq. 3.3
        return peak, std, len(subs)

    def identify(self, image_bgr: np.ndarray, image_id: str | None = None,
                 frames: int = 1, **envelope: Any) -> list[CameraIdentification]:
        return [d for d, _ in self.identify_debug(image_bgr, image_id, frames=frames,
                                                  **envelope)]

    def identify_debug(self, image_bgr: np.ndarray, image_id: str | None = None,
                       debug: bool = False, frames: int = 1, **envelope: Any
                       ) -> list[tuple[CameraIdentification, dict[str, Any]]]:
        """Identifications plus the raw eq. 3.3 values (σ before calibration, levels);
        ``debug`` adds each detection's feature window (offset-regressor training);
        ``frames``: how many still frames the image averages (burst.py; it selects the
        σ scale of a dark burst)."""
        if not isinstance(image_bgr, np.ndarray) or image_bgr.ndim not in (2, 3):
            raise InputError("image: expected an HxW or HxWx3 uint8 array")
        gray = to_gray(image_bgr)
        if self.gate is not None:
            cls = self.gate(gray)
            if cls in self.specialists:  # the frame class's own filter, on the same grey
                out = self.specialists[cls]._identify_gray(gray, image_id, debug, envelope,
                                                           frames)
                for _, dbg in out:
                    dbg["filter"] = cls
                return out
        return self._identify_gray(gray, image_id, debug, envelope, frames)

    def _identify_gray(self, gray: np.ndarray, image_id: str | None, debug: bool,
                       envelope: dict[str, Any], frames: int = 1
                       ) -> list[tuple[CameraIdentification, dict[str, Any]]]:
        """identify_debug on the frame's grey image with this identifier's own filter."""
        v_off = 0
        rows = None
        if self.config.roi is not None:
            v0, v1 = self.config.roi
            v1 = min(v1, gray.shape[0])
            if v0 >= v1:
                raise InputError(f"roi {self.config.roi} outside the {gray.shape[0]}-row image")
            rows = (v0, v1)
            v_off = v0
        low = self.low_light(gray)  # decided on the whole frame, like the denoising
        # Denoising decided on the whole frame, computed on the ROI rows only (same values).
        gray = preprocess(gray, self.config, gamma=self.hog_setting("hog_gamma"), rows=rows)
        scales, planes, maps = self.score_pyramid_planes(gray)
        vcls = frame_class(self.frame_filter, low, frames)
        ver = self.verifier
        if ver is not None and vcls not in ver.decides:
            ver = None  # this frame class keeps the root threshold alone
        thr = self.threshold_for(low, frames)
        if ver is not None and self.config.threshold is None:
            thr = ver.proposal  # the verifier decides above its proposal score
            if self.config.verifier_floor is not None:  # … and above this root score
                thr = max(thr, float(self.config.verifier_floor))
        dets = nms(self.raw_detections(scales, maps, thr), self.config.nms_overlap)
        dets = dets[: self.config.max_detections]
        out = []
        corr = self.correction
        a_u, a_v = self.cov_scale_for(low, frames)
        floor = self.cov_floor
        reg = self.offset_regressor_for(vcls)
        t_v = ver.threshold_for(vcls) if ver is not None else 0.0
        max_std = self.config.max_ellipse / ellipse_extent((1.0, 1.0), self.config.ellipse_p)[0]
        kept: list[tuple[float, float, float, float]] = []  # accepted boxes (verifier on)
        for det in dets:
            win = self.window(planes[det.level], det) if (
                reg is not None or debug or ver is not None) else None
            reason = None  # rejected before eq. 3.1–3.3 run (ground, openings, verifier)
            if self.ground is not None:  # ground.py: the size its floor row implies
                u0, v0, u1, v1 = det.bbox
                reason = self.ground.reason((u0, v0 + v_off, u1, v1 + v_off))
            opening = (self.openings.value(gray, det.bbox) if self.openings is not None
                       else opening_contrast(gray, det.bbox))
            if reason is None and self.openings is not None:  # openings.py: fork pockets
                reason = self.openings.reason(opening, vcls)
            if reason is None and ver is not None:
                if overlaps_min(det.bbox, kept, self.config.nms_overlap):
                    reason = "inside or around a higher-scoring accepted detection"
                elif self.config.verifier_skip:
                    lo, hi = shape_bounds(det.score, self.config.max_shift, max_std,
                                          self.max_levels, vcls)
                    bound = ver.upper_bound(win, lo, hi, vcls)
                    if bound < t_v:  # rejected whatever its map
                        reason = f"verifier score ≤ {bound:.2f} < {t_v:.2f} ({vcls})"
            if reason is not None:
                u0, v0, u1, v1 = det.bbox
                peak, std, n_lev = (0.5 * (u0 + u1), 0.5 * (v0 + v1)), (u1 - u0, v1 - v0), 0
            else:
                peak, std, n_lev = self.describe(det, scales, maps, gray.shape[:2])
                reason = None if n_lev else "score maps have no common support"
                if reason is None:
                    reason = check_detection(det.bbox, peak, std, self.config.max_shift,
                                             self.config.max_ellipse, self.config.ellipse_p)
            v_score = None
            if ver is not None and reason is None:  # second stage (verifier.py)
                v_score = ver.score(win, shape_features(
                    det.score, det.bbox, peak, std, n_lev, self.max_levels, vcls), vcls)
                if v_score < t_v:
                    reason = f"verifier score {v_score:.2f} < {t_v:.2f} ({vcls})"
            accepted = reason is None
            if accepted and ver is not None:
                kept.append(det.bbox)
            bbox = (det.bbox[0], det.bbox[1] + v_off, det.bbox[2], det.bbox[3] + v_off)
            raw_peak = (peak[0], peak[1] + v_off)
            du = 0.0
            if accepted and reg is not None:  # appearance (yaw) offset, see offset.py
                du = reg.predict(win, peak_shift(raw_peak[0], bbox)) * (bbox[2] - bbox[0])
            final = (corr.apply((raw_peak[0] + du, raw_peak[1]), bbox) if accepted
                     else raw_peak)  # eq. 5.10
            cov = [[(a_u * std[0]) ** 2 + floor**2, 0.0], [0.0, (a_v * std[1]) ** 2 + floor**2]]
            ident = CameraIdentification(
                bbox=tuple(float(v) for v in bbox), peak=(float(final[0]), float(final[1])),
                covariance=cov, score=det.score, accepted=accepted, reason=reason,
                image_id=image_id, **envelope,
            )
            dbg = {"raw_peak": raw_peak, "std": std, "levels": n_lev, "scale": det.scale,
                   "offset_px": du, "filter": "main", "low_light": low, "frames": frames,
                   "verifier": v_score, "frame_class": vcls, "openings": opening}
            if debug:
                dbg["window"] = win
            out.append((ident, dbg))
        return out


def preprocess(gray: np.ndarray, cfg: Any, gamma: float | None = None,
               rows: tuple[int, int] | None = None) -> np.ndarray:
    """The denoising step before the pyramid, identical in training and detection (``cfg``:
    a DetectorConfig or TrainConfig): by measured noise when ``noise_blur_k`` is set, else by
    the mean grey level (``low_light_mean``); then the optional gamma (``gamma``, else
    ``cfg.hog_gamma``). ``rows`` = (v0, v1): only those rows of the result (the ROI), the
    same values as cutting the whole preprocessed frame."""
    k = getattr(cfg, "noise_blur_k", None)
    if k is not None:
        out = denoise_by_noise(gray, k, cfg.noise_blur_min, cfg.noise_blur_max, rows)
    else:
        out = denoise_low_light(gray, cfg.low_light_mean, cfg.low_light_blur, rows)
    return gamma_compress(out, gamma if gamma is not None else getattr(cfg, "hog_gamma", None))


def draw_identifications(image_bgr: np.ndarray, idents: list[CameraIdentification],
                         p: float = 0.95) -> np.ndarray:
    """Thesis Fig. 3.34 style: every box in blue, the p-ellipse (green) only when valid,
    rejected boxes annotated with the reason."""
    from forksight.uncertainty import ellipse_points

    img = image_bgr.copy() if image_bgr.ndim == 3 else cv2.cvtColor(image_bgr, cv2.COLOR_GRAY2BGR)
    for d in idents:
        u0, v0, u1, v1 = (int(round(v)) for v in d.bbox)
        cv2.rectangle(img, (u0, v0), (u1, v1), (255, 0, 0), 2)
        if d.accepted:
            pts = ellipse_points(np.array(d.peak), np.array(d.covariance), p)
            cv2.polylines(img, [np.round(pts).astype(np.int32)], True, (0, 255, 0), 2)
            cv2.drawMarker(img, (int(round(d.peak[0])), int(round(d.peak[1]))), (0, 255, 0),
                           cv2.MARKER_CROSS, 10, 1)
            label = f"{d.score:.2f}"
        else:
            label = "rejected: " + " ".join((d.reason or "").split()[:2])
        cv2.putText(img, label, (u0, max(v0 - 5, 12)), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (255, 0, 0) if not d.accepted else (0, 200, 0), 1, cv2.LINE_AA)
    return img
