"""CLI: `forksight identify camera`, `forksight train camera`, `forksight eval camera`."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import typer
import yaml

from forksight.errors import InputError

DEFAULT_CAMERA_YAML = Path(__file__).resolve().parent / "camera.yaml"
GROUND_SEED_BASE = 264_000  # ground-check calibration scenes 264000 + i (1–6 m, ±30°)
OPENINGS_BACKLIT_BASE = 268_000  # openings calibration: backlit pallet scenes 268000 + i


def load_camera_config(path: str | Path) -> tuple[Any, Any]:
    """Camera YAML = ROS camera_info + optional ``pallet_detector`` section."""
    from forksight.formats import intrinsics_from_dict
    from services.camera.identifier import DetectorConfig

    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise InputError(f"{p}: cannot read ({exc.strerror})") from exc
    except yaml.YAMLError as exc:
        raise InputError(f"{p}: invalid YAML ({exc})") from exc
    if not isinstance(data, dict):
        raise InputError(f"{p}: camera file must be a YAML mapping")
    det = data.pop("pallet_detector", None)
    if det is not None and not isinstance(det, dict):
        raise InputError(f"{p}: pallet_detector must be a mapping")
    intr = intrinsics_from_dict(data, str(p))
    cfg = DetectorConfig.from_dict(det, f"{p}: pallet_detector")
    if det and "model" in det and not Path(cfg.model).is_absolute():
        cfg.model = str((p.parent / cfg.model).resolve())
    # file paths relative to the YAML
    for k in ("backlight_model", "low_light_model", "verifier_model", "covariance_model",
              "offset_model", "ground_model", "openings_model"):
        v = getattr(cfg, k)
        if v is not None and not Path(v).is_absolute():
            setattr(cfg, k, str((p.parent / v).resolve()))
    if cfg.ground_model is not None:  # its rows must be this camera's
        from services.camera.ground import load as load_ground

        g = load_ground(cfg.ground_model).geometry
        if abs(g.fy - intr.K[1, 1]) > 0.5 or abs(g.cy - intr.K[1, 2]) > 0.5:
            raise InputError(f"{p}: ground_model {Path(cfg.ground_model).name} was fitted for "
                             f"f_y {g.fy:.2f}, c_y {g.cy:.2f}; this camera has "
                             f"{intr.K[1, 1]:.2f}, {intr.K[1, 2]:.2f}")
    return intr, cfg


def identify_camera(
    image: Path = typer.Argument(..., help="PNG/JPEG image (BGR)."),
    camera: Path = typer.Option(DEFAULT_CAMERA_YAML, "--camera", help="Camera YAML."),
    draw: Path | None = typer.Option(None, "--draw", help="Write boxes and 95 % ellipses."),
    model: Path | None = typer.Option(None, "--model", help="Override the model file."),
) -> None:
    """Find pallets in one image: bbox, peak, 2×2 covariance (px²), score, accepted."""
    from forksight.formats import read_image, write_image
    from services.camera.identifier import CameraIdentifier, draw_identifications

    intr, cfg = load_camera_config(camera)
    img = read_image(image, expect=(intr.width, intr.height))
    idf = CameraIdentifier.load(model, cfg)
    idents = idf.identify(img, image_id=image.name)
    if draw is not None:
        write_image(draw_identifications(img, idents), draw)
    keys = ("bbox", "peak", "covariance", "score", "accepted", "reason")
    out = {"image": str(image),
           "identifications": [{k: getattr(d, k) for k in keys} for d in idents]}
    sys.stdout.write(json.dumps(out, indent=2) + "\n")


def train_camera(
    seed: int = typer.Option(0, "--seed", help="Training seed (selects the seed block)."),
    out: Path = typer.Option(Path(__file__).resolve().parent / "models" / "pallet_hog.npz",
                             "--out", help="Model file to write."),
    report: Path | None = typer.Option(None, "--report", help="Write the training report (md)."),
    pos_images: int = typer.Option(300, "--pos-images"),
    neg_images: int = typer.Option(150, "--neg-images"),
    control_images: int = typer.Option(120, "--control-images"),
    control_neg_images: int = typer.Option(60, "--control-neg-images"),
    rounds: int = typer.Option(2, "--rounds", help="Hard-negative mining rounds."),
    cache: Path | None = typer.Option(None, "--cache", help="Cache rendered images here."),
    C: float = typer.Option(0.01, "--C", help="Linear SVM regularisation."),
    latent_rounds: int = typer.Option(0, "--latent-rounds",
                                      help="Rounds with latent positive placement."),
    neg_max_iou: float = typer.Option(0.5, "--neg-max-iou",
                                      help="Windows below this IoU with a face are negatives."),
    loc_du: float = typer.Option(0.12, "--loc-du", help="Localisation negatives: centre off "
                                 "by this share of the face width (0 = off)."),
    loc_dv: float = typer.Option(0.2, "--loc-dv", help="… or of its height."),
    loc_scale: float = typer.Option(10.0, "--loc-scale", help="… or its width by this factor."),
    pos_levels: int = typer.Option(3, "--pos-levels", help="Pyramid levels per positive."),
    latent_per_level: bool = typer.Option(False, "--latent-per-level/--latent-best",
                                          help="Latent re-placement at every positive level."),
    mirror_pair: bool = typer.Option(False, "--mirror-pair/--single",
                                     help="Root filter plus its mirrored twin (mixture)."),
    mixture: int = typer.Option(1, "--mixture", help="Mixture components K (1 = one root "
                                "filter; 2 = normal / hard; 3 = normal / low light / backlight)."),
    mixture_relabel: int = typer.Option(0, "--mixture-relabel",
                                        help="Latent component relabelling rounds."),
    mixture_hard: str = typer.Option("both", "--mixture-hard", help="K = 2: conditions of "
                                     "component 1 (both, low_light, backlight)."),
    calibrate_only: Path | None = typer.Option(
        None, "--calibrate-only", help="Keep this model's filter (and its training record), "
        "re-run only the calibration on control images (threshold, offset regressor, eq. 5.10, "
        "σ scale)."),
    offset_regressor: bool = typer.Option(True, "--offset-regressor/--no-offset-regressor",
                                          help="Fit the appearance (yaw) peak offset."),
    p_low_light: float = typer.Option(0.15, "--p-low-light",
                                      help="Share of low-light training images."),
    p_backlight: float = typer.Option(0.15, "--p-backlight",
                                      help="Share of backlit training images."),
    camera: Path = typer.Option(DEFAULT_CAMERA_YAML, "--camera",
                                help="Camera YAML whose pallet_detector settings (denoising, "
                                "fusion, rejection) the model is trained and calibrated for."),
    specialist: str | None = typer.Option(
        None, "--specialist", help="backlight | low_light: train that frame class's gated "
        "filter (positives from its images only; calibrated on its control frames)."),
    frames: str | None = typer.Option(
        None, "--frames", help="Calibrate on these frame classes only, comma-separated "
        "(normal, low_light, backlight; default all, or the --specialist's class): the "
        "frames the gate gives this filter."),
) -> None:
    """Train the HOG root filter on simulated images and fit its calibration."""
    import time

    from rich.console import Console

    from services.camera import train as T

    if mixture not in (1, 2, 3) or mixture_relabel < 0:
        raise InputError("--mixture: 1, 2 or 3; --mixture-relabel ≥ 0")
    from services.camera.gate import FRAME_CLASSES

    if specialist not in (None, "backlight", "low_light"):
        raise InputError("--specialist: backlight or low_light")
    classes = tuple(frames.split(",")) if frames else ((specialist,) if specialist else None)
    if classes is not None and (set(classes) - set(FRAME_CLASSES)
                                or (specialist and classes != (specialist,))):
        raise InputError(f"--frames: comma-separated classes of {', '.join(FRAME_CLASSES)} "
                         "(only the --specialist's own class with --specialist)")
    if mixture_hard not in ("both", "low_light", "backlight"):
        raise InputError("--mixture-hard: both, low_light or backlight")
    if mixture > 1 and (mirror_pair or latent_rounds):
        raise InputError("--mixture > 1 is not combined with --mirror-pair / --latent-rounds")
    if min(pos_images, neg_images, control_images, control_neg_images) < 1 or rounds < 0:
        raise InputError("image counts must be ≥ 1 and --rounds ≥ 0")
    if not 0 <= seed < 9:
        raise InputError(f"--seed {seed}: training seeds are 0–8 (each selects a seed block)")
    con = Console(stderr=True)
    cfg = T.TrainConfig(seed=seed, n_pos_images=pos_images, n_neg_images=neg_images,
                        n_control_images=control_images, n_control_neg_images=control_neg_images,
                        mining_rounds=rounds, C=C, latent_rounds=latent_rounds,
                        neg_max_iou=neg_max_iou, loc_du=loc_du or None,
                        loc_dv=loc_dv or None, loc_scale=loc_scale, mirror_pair=mirror_pair,
                        pos_levels=pos_levels, latent_per_level=latent_per_level,
                        offset_regressor=offset_regressor, p_low_light=p_low_light,
                        p_backlight=p_backlight, mixture=mixture,
                        mixture_relabel=mixture_relabel, mixture_hard=mixture_hard,
                        specialist=specialist, frames=classes)
    if not (0 <= p_low_light and 0 <= p_backlight and p_low_light + p_backlight <= 1):
        raise InputError("--p-low-light/--p-backlight: shares in [0, 1] with sum ≤ 1")
    # The detector settings of the camera YAML (low-light denoising, fusion, rejection) are
    # used in training and calibration too, so the fitted values belong to that pipeline.
    _, det = load_camera_config(camera)
    keep = ("low_light_mean", "low_light_blur", "noise_blur_k", "noise_blur_min",
            "noise_blur_max", "fusion_octaves", "level_margin", "max_shift",
            "max_ellipse", "ellipse_p", "nms_overlap", "per_octave", "min_scale", "image_scale",
            "hog_noise_eps", "hog_noise_floor", "hog_gamma", "backlight_level",
            "backlight_min_fraction")
    base = {k: getattr(det, k) for k in keep}
    cfg.low_light_mean, cfg.low_light_blur = det.low_light_mean, det.low_light_blur
    cfg.noise_blur_k, cfg.noise_blur_min = det.noise_blur_k, det.noise_blur_min
    cfg.noise_blur_max = det.noise_blur_max
    cfg.hog_noise_eps, cfg.hog_noise_floor = det.hog_noise_eps, det.hog_noise_floor
    cfg.hog_gamma = det.hog_gamma
    t0 = time.perf_counter()
    c0 = time.process_time()
    renderer = T.cached(T.sim_renderer(cfg.distance, cfg.yaw_deg, p_low_light=cfg.p_low_light,
                                       p_backlight=cfg.p_backlight),
                        str(cache) if cache is not None else None)
    if calibrate_only is not None:
        from services.camera.model import RootFilter

        if not calibrate_only.is_file():
            raise InputError(f"{calibrate_only}: no such camera model file")
        filt = RootFilter.load(calibrate_only)
        training = filt.meta.get("training", {})
        old_cfg = training.get("config", {})
        for k in ("seed", "n_pos_images", "distance", "yaw_deg", "p_low_light",
                  "p_backlight"):  # the filter's own training images
            if k in old_cfg:
                setattr(cfg, k, tuple(old_cfg[k]) if isinstance(old_cfg[k], list) else old_cfg[k])
        renderer = T.cached(T.sim_renderer(cfg.distance, cfg.yaw_deg,
                                           p_low_light=cfg.p_low_light,
                                           p_backlight=cfg.p_backlight),
                            str(cache) if cache is not None else None)
        filt.meta = {k: v for k, v in filt.meta.items() if k == "training"
                     or k == "mirror_pair" or k.startswith("mixture")}
    else:
        filt, info = T.train_filter(renderer, cfg, log=con.print)
    # Calibration on control images drawn like the evaluation's (thesis envelope).
    # (a specialist: the same control scenes, all in its condition, then gated)
    shares, sub = {"backlight": ((0.0, 1.0), "control_env_backlight"),
                   "low_light": ((1.0, 0.0), "control_env_low_light")}.get(
                       specialist or "", ((0.15, 0.15), "control_env"))
    control = T.cached(T.envelope_renderer(shares=shares),
                       str(cache / sub) if cache is not None else None)
    c1 = time.perf_counter()
    dark = None  # the main filter serving dark frames: their threshold from dark clutter
    if not specialist and (classes is None or "low_light" in classes):
        dark = T.cached(T.envelope_renderer(shares=(1.0, 0.0)),
                        str(cache / "control_env_low_light") if cache is not None else None)
    # a standing camera averages dark frames (burst.py): the dark-frame threshold also sees
    # the calibration clutter scenes as bursts, and the bursts get their own σ scale below
    burst = int(det.burst_frames) if dark is not None else 1
    dark_windows = None
    if burst > 1:
        dark_windows = T.dark_window_renderer(
            burst, str(cache / f"control_burst{burst}_low_light_neg") if cache is not None
            else None)
    cal = T.calibrate(filt, control, cfg, log=con.print, base=base, offset_renderer=renderer,
                      low_light_renderer=dark, dark_windows=dark_windows, burst=burst)
    if burst > 1:
        from dataclasses import replace

        from services.camera.identifier import CameraIdentifier, DetectorConfig

        fitted = replace(filt, meta={**filt.meta, **cal})
        det_b = DetectorConfig(**{**det.to_dict(), "roi": None, "backlight_model": None,
                                  "low_light_model": None})
        cal = {**cal, **T.calibrate_burst(CameraIdentifier(fitted, det_b), cfg, burst,
                                          cfg.n_control_images, log=con.print,
                                          cache_dir=str(cache) if cache is not None else None)}
    if calibrate_only is not None:
        training = {**training, "calibration_only_seconds": time.perf_counter() - c1,
                    "calibration_config": {"n_control_images": cfg.n_control_images,
                                           "n_control_neg_images": cfg.n_control_neg_images,
                                           "offset_regressor": cfg.offset_regressor,
                                           "frames": list(classes) if classes else None,
                                           "control_shares": list(shares)}}
    else:
        training = {**info, "seconds_total": time.perf_counter() - t0,
                    "cpu_seconds_total": time.process_time() - c0,
                    "config": {k: (list(v) if isinstance(v, tuple) else v)
                               for k, v in cfg.__dict__.items()}}
    hog = {k: getattr(cfg, k) for k in ("hog_noise_eps", "hog_noise_floor", "hog_gamma")
           if getattr(cfg, k) is not None}  # feature settings the filter expects
    filt.meta = {**filt.meta, **hog, **cal, "training": training}
    out.parent.mkdir(parents=True, exist_ok=True)
    filt.save(out)
    if report is not None:
        report.write_text(T.training_report(filt.meta))
    sys.stdout.write(json.dumps(filt.meta, indent=2) + "\n")


def eval_camera(
    seed: int = typer.Option(900_000, "--seed", help="Held-out seed (≥ 500000)."),
    json_out: Path | None = typer.Option(None, "--json", help="Write the results JSON."),
    markdown: Path | None = typer.Option(None, "--markdown", help="Write the results table."),
    positives: int = typer.Option(300, "--positives", help="Pallet images."),
    negatives: int = typer.Option(1000, "--negatives", help="Clutter images without pallets."),
    draw_dir: Path | None = typer.Option(None, "--draw-dir", help="Write example drawings."),
    camera: Path = typer.Option(DEFAULT_CAMERA_YAML, "--camera", help="Camera YAML."),
    model: Path | None = typer.Option(None, "--model"),
    burst: int | None = typer.Option(
        None, "--burst", help="Frames a standing camera averages in low light (burst.py); "
        "default: the camera YAML's burst_frames; 1 = single frames only."),
) -> None:
    """Evaluate on fresh held-out simulated images and time against OpenCV's HOG."""
    from rich.console import Console

    from services.camera.evaluate import EvalConfig, evaluate, markdown_table
    from services.camera.identifier import CameraIdentifier
    from services.camera.train import EVAL_SEED_MIN

    if positives < 1 or negatives < 0:
        raise InputError("--positives must be ≥ 1 and --negatives ≥ 0")
    if seed < EVAL_SEED_MIN:
        raise InputError(f"--seed {seed}: evaluation seeds must be ≥ {EVAL_SEED_MIN} "
                         "(lower seeds are used for training and control images)")
    con = Console(stderr=True)
    if burst is not None and not 1 <= burst <= 30:
        raise InputError(f"--burst {burst}: must be 1–30")
    _, cfg = load_camera_config(camera)
    cfg.roi = None  # evaluation runs on full frames; the ROI is timed separately
    if burst is not None:
        cfg.burst_frames = burst
    idf = CameraIdentifier.load(model, cfg)
    def checkpoint(partial: dict[str, Any]) -> None:  # long runs: keep partial results
        if json_out is not None:
            json_out.write_text(json.dumps({**partial, "partial": True}, indent=2) + "\n")

    res = evaluate(idf, EvalConfig(seed=seed, positives=positives, negatives=negatives),
                   log=con.print, draw_dir=draw_dir, checkpoint=checkpoint)
    table = markdown_table(res)
    con.print(table)
    if json_out is not None:
        json_out.write_text(json.dumps(res, indent=2) + "\n")
    if markdown is not None:
        markdown.write_text(table)
    sys.stdout.write(json.dumps({k: v for k, v in res.items() if k != "misses"}, indent=2) + "\n")


def train_camera_burst(
    model: Path = typer.Argument(..., help="Camera model file to add the burst σ scale to."),
    out: Path | None = typer.Option(None, "--out", help="Write here (default: in place)."),
    burst: int = typer.Option(3, "--burst", help="Still frames a dark burst averages."),
    images: int = typer.Option(400, "--images", help="Calibration pallet scenes (drawn all "
                               "low-light; those without motion blur are averaged)."),
    camera: Path = typer.Option(DEFAULT_CAMERA_YAML, "--camera", help="Camera YAML."),
    cache: Path | None = typer.Option(None, "--cache", help="Cache the rendered windows here."),
) -> None:
    """Fit the σ scale of dark bursts (services/camera/burst.py) on calibration scenes."""
    import time

    from rich.console import Console

    from services.camera import train as T
    from services.camera.identifier import CameraIdentifier
    from services.camera.model import RootFilter

    if not 2 <= burst <= 30 or images < 10:
        raise InputError("--burst: 2–30; --images ≥ 10")
    if not model.is_file():
        raise InputError(f"{model}: no such camera model file")
    con = Console(stderr=True)
    _, det = load_camera_config(camera)
    det.model, det.burst_frames, det.roi = str(model), burst, None
    det.backlight_model = det.low_light_model = None  # bursts are dark frames: main filter
    idf = CameraIdentifier.load(model, det)
    cfg = T.TrainConfig(seed=int(idf.filt.meta.get("training", {}).get("config", {})
                                 .get("seed", 0)))
    t0 = time.perf_counter()
    try:
        add = T.calibrate_burst(idf, cfg, burst, images, log=con.print,
                                cache_dir=str(cache) if cache is not None else None)
    except ValueError as exc:
        raise InputError(str(exc)) from exc
    add["burst_calibration"]["seconds"] = round(time.perf_counter() - t0, 1)
    filt = RootFilter.load(model)
    filt.meta = {**filt.meta, **add}
    filt.save(out or model)
    sys.stdout.write(json.dumps(add, indent=2) + "\n")


def train_camera_verifier(
    out: Path = typer.Option(Path("services/camera/models/pallet_verifier.npz"), "--out",
                             help="Verifier file to write."),
    camera: Path = typer.Option(DEFAULT_CAMERA_YAML, "--camera",
                                help="Camera YAML (its detector: filters, gate, bursts)."),
    pos: int = typer.Option(2000, "--pos", help="Training pallet scenes."),
    neg: int = typer.Option(4000, "--neg", help="Training clutter scenes."),
    dark_pos: int = typer.Option(600, "--dark-pos", help="Training pallet scenes drawn all "
                                 "low-light (dark frames' own hard candidates)."),
    dark_neg: int = typer.Option(2000, "--dark-neg", help="Training clutter scenes, all dark."),
    backlit_pos: int = typer.Option(400, "--backlit-pos", help="… pallet scenes, all backlit."),
    backlit_neg: int = typer.Option(1000, "--backlit-neg", help="… clutter scenes, all backlit."),
    proposal: float = typer.Option(-1.0, "--proposal", help="Root-score proposal threshold."),
    C: float = typer.Option(0.03, "--C", help="Linear SVM C."),
    pos_weight: float = typer.Option(2.0, "--pos-weight", help="Class weight of faces."),
    margin: float = typer.Option(0.15, "--margin", help="Threshold margin over the best "
                                 "calibration clutter candidate of each frame class."),
    cal_env: int = typer.Option(3000, "--cal-env", help="Calibration clutter scenes "
                                "(evaluation mix of light)."),
    cal_dark: int = typer.Option(1000, "--cal-dark", help="… drawn all low-light."),
    cal_burst: int = typer.Option(3000, "--cal-burst", help="… as dark still windows."),
    cal_backlight: int = typer.Option(1000, "--cal-backlight", help="… drawn all backlit."),
    cache: Path | None = typer.Option(None, "--cache", help="Calibration scene cache "
                                      "(the one `forksight train camera --cache` filled)."),
    workers: int = typer.Option(2, "--workers", help="Processes rendering and detecting."),
    decides_opt: str = typer.Option(
        "normal,low_light_burst,backlight", "--decides", help="Frame classes the verifier "
        "decides (the others keep the root threshold): single dark frames stay with the root "
        "filter, which found more of them on the held-out training scenes and on control."),
    groups: str = typer.Option("pooled", "--groups", help="pooled: one SVM for every frame "
                               "class; light: one each for lit, dark and backlit frames."),
    candidates: Path | None = typer.Option(None, "--candidates", help="Keep the collected "
                                           "candidates here (a re-fit with other --C / "
                                           "--margin then takes seconds)."),
) -> None:
    """Train the second-stage candidate verifier (services/camera/verifier.py) on the
    deployed detector's own candidates and fit its per-frame-class thresholds."""
    import time

    from rich.console import Console

    from services.camera import verifier_fit as VF
    from services.camera.identifier import CameraIdentifier
    from services.camera.verifier import GROUPINGS, Verifier

    if groups not in GROUPINGS:
        raise InputError(f"--groups: one of {', '.join(GROUPINGS)}, got {groups!r}")
    grouping = GROUPINGS[groups]
    from services.camera.verifier import FRAME_CLASSES

    decides = tuple(c.strip() for c in decides_opt.split(",") if c.strip())
    if not decides or set(decides) - set(FRAME_CLASSES):
        raise InputError(f"--decides: frame classes from {', '.join(FRAME_CLASSES)}")
    if pos < 10 or neg < 10 or workers < 1 or C <= 0 or pos_weight <= 0 or margin < 0:
        raise InputError("--pos/--neg ≥ 10, --workers ≥ 1, --C/--pos-weight > 0, --margin ≥ 0")
    if min(cal_env, cal_dark, cal_burst, cal_backlight, dark_pos, dark_neg, backlit_pos,
           backlit_neg) < 0:
        raise InputError("--cal-*: scene counts ≥ 0")
    if not out.parent.is_dir():
        raise InputError(f"--out: no such directory {out.parent}")
    con = Console(stderr=True)
    _, det = load_camera_config(camera)
    det.roi, det.verifier_model = None, None
    idf = CameraIdentifier.load(None, det)  # fails early on a bad model path
    dim = idf.filt.shape[0] * idf.filt.shape[1] * 31 + 9
    d = det.to_dict()
    burst = max(2, int(det.burst_frames))
    import hashlib

    key = hashlib.sha1(json.dumps([d, proposal, burst], sort_keys=True).encode()).hexdigest()[:8]
    store = str(candidates) if candidates is not None else None
    kw = {"cache": str(cache) if cache is not None else None, "burst": burst,
          "workers": workers, "log": con.print, "dim": dim}
    t0 = time.perf_counter()
    con.print(f"calibration clutter: {cal_env} + {cal_dark} dark + {cal_burst} dark windows "
              f"+ {cal_backlight} backlit scenes (seeds {VF.CALIBRATION_CLUTTER_BASE}+)")
    cal = VF.collect_cached(d, f"cal_{cal_env}_{cal_dark}_{cal_burst}_{cal_backlight}_{key}",
                            VF.calibration_jobs(cal_env, cal_dark, cal_burst, cal_backlight),
                            proposal, store, **kw)
    t1 = time.perf_counter()
    parts = []
    for kind, n_p, n_n in (("train_low_light", dark_pos, dark_neg),
                           ("train_backlight", backlit_pos, backlit_neg),
                           ("train", pos, neg)):
        if n_p + n_n == 0:
            continue
        con.print(f"[bold]verifier[/]: candidates on {n_p} + {n_n} {kind} scenes (seeds "
                  f"{VF.TRAIN_BASES[kind]}+), proposal {proposal}, {workers} workers")
        parts.append(VF.collect_cached(d, f"{kind}_{n_p}_{n_n}_{key}",
                                       VF.train_jobs(n_p, n_n, kind), proposal, store, **kw))
    train = VF.concat(*parts)
    t2 = time.perf_counter()
    try:
        # held-out check: fit on the even training scenes, report on the odd ones
        seeds = train.column("seed")
        even = VF.Candidates(train.X[seeds % 2 == 0],
                             [r for r in train.rows if r["seed"] % 2 == 0])
        odd = VF.Candidates(train.X[seeds % 2 == 1],
                            [r for r in train.rows if r["seed"] % 2 == 1])
        W, B = VF.fit(even, C, pos_weight, grouping)
        thr_e, _ = VF.calibrate(W, B, cal, margin, grouping)
        held = VF.recall_at(odd, VF.scores(W, B, odd, grouping), thr_e)
        root_thr = idf.root_thresholds()
        # the same odd scenes with the root thresholds alone (no verifier), for comparison
        held_root = VF.recall_at(odd, odd.column("score"), root_thr)
        W, B = VF.fit(train, C, pos_weight, grouping)
        thr, info = VF.calibrate(W, B, cal, margin, grouping)
    except ValueError as exc:
        raise InputError(str(exc)) from exc
    y = VF.candidate_labels(train.column("iou"), ~train.column("neg").astype(bool))
    meta = {"training": {"proposal": proposal,
                         "scenes": {"train": [pos, neg], "train_low_light": [dark_pos, dark_neg],
                                    "train_backlight": [backlit_pos, backlit_neg]},
                         "seed_bases": VF.TRAIN_BASES,
                         "candidates": len(train.rows), "face_candidates": int((y == 1).sum()),
                         "clutter_candidates": int((y == 0).sum()), "C": C,
                         "pos_weight": pos_weight, "burst_frames": burst,
                         "held_out_odd_scenes": held,
                         "held_out_odd_scenes_root_thresholds": held_root,
                         "root_thresholds": root_thr,
                         "in_sample": VF.recall_at(train, VF.scores(W, B, train, grouping),
                                                   thr), "groups": groups,
                         "seconds_candidates": round(t2 - t1, 1)},
            "calibration": {**info, "margin": margin, "scenes": {
                "env": cal_env, "low_light": cal_dark, "burst": cal_burst,
                "backlight": cal_backlight}, "seconds": round(t1 - t0, 1)},
            "models": _model_names(det, verifier=False)}
    meta["training"]["decides"] = list(decides)
    Verifier(W, B, idf.filt.shape, proposal, thr, meta, grouping, decides).save(out)
    con.print(f"wrote {out}: thresholds " + ", ".join(f"{k} {v:.3f}" for k, v in thr.items())
              + f"; decides {', '.join(decides) or 'no frame class'}")
    sys.stdout.write(json.dumps({"thresholds": thr, **meta}, indent=2) + "\n")


def _model_names(det: Any, verifier: bool = True) -> dict[str, str | None]:
    """The file names of the detector's models, for a fit's record."""
    names = {"main": Path(det.model).name,
             "backlight": Path(det.backlight_model).name if det.backlight_model else None}
    if verifier:
        names["verifier"] = Path(det.verifier_model).name if det.verifier_model else None
    return names


def _face_rows(rows_path: Path | None, det: Any, blocks: list[tuple[str, int, int]],
               workers: int, con: Any, what: str, windows: bool = False) -> list[dict[str, Any]]:
    """The deployed detector's matched-face rows (faces.py) of the scene ``blocks``, or the
    ones kept in ``rows_path`` (JSON; .npz with ``windows``), which a fresh collection
    writes when given."""
    from services.camera import faces

    if rows_path is not None and rows_path.is_file():
        rows = faces.load_rows(rows_path) if windows else json.loads(rows_path.read_text())
        con.print(f"{len(rows)} matched faces from {rows_path}")
        return rows
    try:
        job_list = faces.jobs(blocks)
    except ValueError as exc:
        raise InputError(str(exc)) from exc
    con.print(f"[bold]{what}[/]: " + ", ".join(f"{n} {k} pallet scenes (seeds {b}+)"
                                                for k, b, n in blocks) + f", {workers} workers")
    rows = faces.collect(det.to_dict(), job_list, workers, con.print, windows=windows)
    if rows_path is not None:
        if windows:
            faces.save_rows(rows, rows_path)
        else:
            rows_path.write_text(json.dumps(rows))
    return rows


def train_camera_covariance(
    out: Path = typer.Option(Path("services/camera/models/camera_covariance.json"), "--out",
                             help="Covariance file to write."),
    camera: Path = typer.Option(DEFAULT_CAMERA_YAML, "--camera",
                                help="Camera YAML (its detector: filters, gate, bursts, "
                                "verifier)."),
    scenes: int = typer.Option(3000, "--scenes", help="Pallet scenes in the evaluation's mix "
                               "of light (seeds 250000+)."),
    dark: int = typer.Option(1000, "--dark", help="Pallet scenes drawn all dark (seeds "
                             "260000+): the single dark frames' own faces."),
    min_faces: int = typer.Option(30, "--min-faces", help="A frame class with fewer matched "
                                  "faces keeps its filter file's σ scale."),
    workers: int = typer.Option(2, "--workers", help="Processes rendering and detecting."),
    rows_path: Path | None = typer.Option(None, "--rows", help="Keep the matched-face rows "
                                          "here (re-used when present)."),
) -> None:
    """Fit the peak covariance's σ scale per frame class on the deployed pipeline
    (services/camera/covariance_fit.py)."""
    import time

    import numpy as np
    from rich.console import Console

    from forksight.uncertainty import nees_band
    from services.camera import covariance_fit as CF
    from services.camera.identifier import CameraIdentifier

    if scenes < 0 or dark < 0 or scenes + dark < 10 or workers < 1 or min_faces < 2:
        raise InputError("--scenes/--dark ≥ 0 (together ≥ 10), --workers ≥ 1, --min-faces ≥ 2")
    if not out.parent.is_dir():
        raise InputError(f"--out: no such directory {out.parent}")
    con = Console(stderr=True)
    _, det = load_camera_config(camera)
    det.roi, det.covariance_model = None, None
    idf = CameraIdentifier.load(None, det)  # fails early on a bad model path
    t0 = time.perf_counter()
    rows = _face_rows(rows_path, det, CF.blocks(scenes, dark), workers, con, "covariance")
    if idf.ground is not None:  # kept rows of a pipeline without it: what it would accept
        n = len(rows)
        rows = [r for r, ok in zip(rows, idf.ground.consistent(
            np.array([r["bbox"] for r in rows])), strict=True) if ok]
        con.print(f"ground check: {n - len(rows)} of {n} faces not on the floor, left out")
    if idf.openings is not None and all("openings" in r for r in rows):  # … and openings.py
        n = len(rows)
        rows = [r for r in rows if idf.openings.reason(r["openings"], r["cls"]) is None]
        con.print(f"openings check: {n - len(rows)} of {n} faces without pockets, left out")
    try:
        model = CF.fit(rows, idf.cov_floor, min_faces)
        even = CF.fit([r for r in rows if r["seed"] % 2 == 0], idf.cov_floor, min_faces)
    except ValueError as exc:
        raise InputError(str(exc)) from exc
    old, base = CF.file_scales(idf), CF.no_fit(idf.cov_floor)
    odd = [r for r in rows if r["seed"] % 2 == 1]
    report = {}
    for c in [*CF.FRAME_CLASSES, "all"]:
        rs = [r for r in rows if c in ("all", r["cls"])]
        ro = [r for r in odd if c in ("all", r["cls"])]
        if not rs:
            continue
        report[c] = {
            "faces": len(rs), "nees_file_scales": float(CF.nees_of(rs, base, old).mean()),
            "nees_fitted_in_sample": float(CF.nees_of(rs, model, old).mean()),
            "nees_band_95": list(nees_band(len(rs), 2)),
            "odd_scenes": len(ro),
            "odd_nees_fitted_on_even": float(CF.nees_of(ro, even, old).mean()) if ro else None,
            "odd_nees_file_scales": float(CF.nees_of(ro, base, old).mean()) if ro else None,
            "odd_nees_band_95": list(nees_band(len(ro), 2)) if ro else None}
    model["fit"] = {"scenes": {"env": scenes, "dark": dark},
                    "seed_bases": [CF.COVARIANCE_SEED_BASE, CF.COVARIANCE_DARK_BASE],
                    "file_scales": {c: list(old(c)) for c in CF.FRAME_CLASSES},
                    "min_faces": min_faces, "report": report,
                    "models": _model_names(det),
                    "seconds": round(time.perf_counter() - t0, 1)}
    CF.save(model, out)
    con.print(f"wrote {out}: " + ", ".join(
        f"{c} {v['scale'][0]:.3f} / {v['scale'][1]:.3f} ({v['faces']} faces)"
        for c, v in model["classes"].items()))
    sys.stdout.write(json.dumps(model, indent=2) + "\n")


def train_camera_offset(
    out: Path = typer.Option(Path("services/camera/models/camera_offset.npz"), "--out",
                             help="Offset file to write."),
    camera: Path = typer.Option(DEFAULT_CAMERA_YAML, "--camera",
                                help="Camera YAML (its detector: filters, gate, bursts, "
                                "verifier)."),
    scenes: int = typer.Option(4000, "--scenes", help="Training pallet scenes in the "
                               "evaluation's mix of light (seeds 140000+)."),
    dark: int = typer.Option(1500, "--dark", help="… drawn all dark (seeds 144000+)."),
    backlit: int = typer.Option(1500, "--backlit", help="… drawn all backlit (146000+)."),
    groups: str = typer.Option("light", "--groups", help="light: one regressor each for lit, "
                               "dark and backlit frames; pooled: one for every frame class; "
                               "class: one per frame class."),
    descriptor: str = typer.Option("window", "--descriptor", help="window: the whole root "
                                   "window; columns: its per-column sums (offset.py)."),
    workers: int = typer.Option(2, "--workers", help="Processes rendering and detecting."),
    rows_path: Path | None = typer.Option(None, "--rows", help="Keep the matched-face windows "
                                          "here (.npz; re-used when present)."),
) -> None:
    """Fit the appearance offset regressors per frame class on the deployed pipeline's own
    accepted windows (services/camera/offset_fit.py)."""
    import time

    from rich.console import Console

    from services.camera import faces
    from services.camera import offset_fit as OF
    from services.camera.identifier import CameraIdentifier
    from services.camera.offset import DESCRIPTORS

    grouping = OF.GROUPINGS.get(groups)
    if grouping is None:
        raise InputError(f"--groups: one of {', '.join(OF.GROUPINGS)}, got {groups!r}")
    if descriptor not in DESCRIPTORS:
        raise InputError(f"--descriptor: one of {', '.join(DESCRIPTORS)}, got {descriptor!r}")
    if min(scenes, dark, backlit) < 0 or scenes + dark + backlit < 10 or workers < 1:
        raise InputError("--scenes/--dark/--backlit ≥ 0 (together ≥ 10), --workers ≥ 1")
    if not out.parent.is_dir():
        raise InputError(f"--out: no such directory {out.parent}")
    con = Console(stderr=True)
    _, det = load_camera_config(camera)
    det.roi, det.offset_model = None, None
    idf = CameraIdentifier.load(None, det)  # fails early on a bad model path
    b = OF.OFFSET_SEED_BASES
    blocks = [("env", b["env"], scenes), ("dark", b["dark"], dark),
              ("backlit", b["backlit"], backlit)]
    try:
        faces.jobs(blocks)  # bad blocks exit 2 even when the rows are kept
    except ValueError as exc:
        raise InputError(str(exc)) from exc
    t0 = time.perf_counter()
    rows = _face_rows(rows_path, det, blocks, workers, con, "offset", windows=True)
    t1 = time.perf_counter()
    try:
        even = OF.fit([r for r in rows if r["seed"] % 2 == 0], grouping, kind=descriptor)
        regs = OF.fit(rows, grouping, kind=descriptor)
    except ValueError as exc:
        raise InputError(str(exc)) from exc
    odd = [r for r in rows if r["seed"] % 2 == 1]
    report = {"odd_scenes_fitted_on_even": OF.error_table(odd, even, OF.file_offsets(idf)),
              "odd_scenes_file_regressors": OF.error_table(odd, {}, OF.file_offsets(idf))}
    meta = {"groups": groups, "faces": len(rows),
            "windows_by_class": {c: sum(r["cls"] == c for r in rows) for c in OF.FRAME_CLASSES},
            "scenes": {"env": scenes, "dark": dark, "backlit": backlit}, "seed_bases": b,
            "alphas": {c: r.alpha for c, r in regs.items()}, "held_out": report,
            "models": _model_names(det, verifier=False),
            "seconds_collect": round(t1 - t0, 1),
            "seconds_fit": round(time.perf_counter() - t1, 1)}
    OF.save(regs, meta, out)
    was = report["odd_scenes_file_regressors"]
    con.print(f"wrote {out} — held-out u error: " + "; ".join(
        f"{c} rms {v['rms_px']:.2f} px (file {was[c]['rms_px']:.2f}), > 9 px "
        f"{100 * v['over_9px']:.1f} % ({100 * was[c]['over_9px']:.1f} %)"
        for c, v in report["odd_scenes_fitted_on_even"].items()))
    sys.stdout.write(json.dumps(meta, indent=2) + "\n")


def train_camera_ground(
    out: Path = typer.Option(Path("services/camera/models/camera_ground.json"), "--out",
                             help="Ground-check file to write."),
    camera: Path = typer.Option(DEFAULT_CAMERA_YAML, "--camera",
                                help="Camera YAML (its intrinsics and detector)."),
    scenes: int = typer.Option(4000, "--scenes", help="Pallet scenes in the evaluation's mix "
                               "of light over the detector's operating range, 1–6 m, ±30° "
                               f"(seeds {GROUND_SEED_BASE}+)."),
    workers: int = typer.Option(2, "--workers", help="Processes rendering and detecting."),
    rows_path: Path | None = typer.Option(None, "--rows", help="Keep the matched-face rows "
                                          "here (re-used when present)."),
    pitch_std: float = typer.Option(0.2, "--pitch-std-deg", help="1σ pitch uncertainty of the "
                                    "mount, degrees (default: the simulated fleet's spread, "
                                    "services/fusion/qualify.py MOUNT_SIGMA)."),
    profile: str = typer.Option("epal", "--profile", help="Pallet profile: its face height."),
    height: float | None = typer.Option(None, "--camera-height", help="Optical centre above "
                                        "the floor, m (default: the simulator rig's)."),
    pitch: float | None = typer.Option(None, "--pitch-deg", help="Optical axis below the "
                                       "horizontal, degrees (default: the rig's)."),
    keep: float = typer.Option(0.999, "--keep", help="Central share of calibration faces "
                               "inside the limits, before the margin."),
    margin: float = typer.Option(0.05, "--margin", help="Added to each limit on ρ − ρ₀."),
) -> None:
    """Fit the ground-plane consistency check on the deployed pipeline's accepted faces
    (services/camera/ground.py)."""
    import numpy as np
    from rich.console import Console

    from forksight.profiles import pallet_profile, pallet_profiles
    from forksight.sim.rig import Rig
    from services.camera import covariance_fit as CF
    from services.camera import ground as G

    if profile not in pallet_profiles():
        raise InputError(f"--profile {profile!r}: known {', '.join(sorted(pallet_profiles()))}")
    if not 0.5 <= keep <= 1.0 or margin < 0 or workers < 1 or pitch_std < 0 or scenes < 30:
        raise InputError("--keep in 0.5–1, --margin ≥ 0, --workers ≥ 1, --pitch-std-deg ≥ 0, "
                         "--scenes ≥ 30")
    if not out.parent.is_dir():
        raise InputError(f"--out: no such directory {out.parent}")
    con = Console(stderr=True)
    intr, det = load_camera_config(camera)
    det.roi, det.ground_model = None, None
    rig = Rig()
    geo = G.FloorGeometry(float(rig.camera_xyzrpy[2] if height is None else height),
                          float(rig.camera_xyzrpy[4] if pitch is None else np.radians(pitch)),
                          float(intr.K[1, 1]), float(intr.K[1, 2]))
    rows = _face_rows(rows_path, det, [("wide", GROUND_SEED_BASE, scenes)], workers, con,
                      "ground check (wide: 1–6 m, ±30°)")
    try:
        chk, stats = G.fit(np.array([r["bbox"] for r in rows]), geo,
                           pallet_profile(profile).height, keep, margin,
                           float(np.radians(pitch_std)))
    except ValueError as exc:
        raise InputError(str(exc)) from exc
    ok = chk.consistent(np.array([r["bbox"] for r in rows]))
    stats["rejected_by_class"] = {c: [int((~ok & m).sum()), int(m.sum())] for c in
                                  CF.FRAME_CLASSES if (m := np.array(
                                      [r["cls"] == c for r in rows])).any()}
    stats.update(profile=profile, rows=len(rows), models=_model_names(det))
    G.save(chk, out, {"fit": stats})
    con.print(f"wrote {out}: ρ₀ {chk.center:+.3f}, limits {chk.low:+.3f} / {chk.high:+.3f} "
              f"+ {chk.k_pitch:g}·{pitch_std:g}° pitch (robust σ "
              f"{stats['robust_sigma']:.3f}); {stats['rejected_faces']} of {len(rows)} "
              "calibration faces outside")
    sys.stdout.write(json.dumps({**chk.to_dict(), "fit": stats}, indent=2) + "\n")


def train_camera_openings(
    out: Path = typer.Option(Path("services/camera/models/camera_openings.json"), "--out",
                             help="Openings file to write."),
    camera: Path = typer.Option(DEFAULT_CAMERA_YAML, "--camera",
                                help="Camera YAML (its detector)."),
    wide: int = typer.Option(4000, "--wide", help="Pallet scenes in the evaluation's mix of "
                             f"light over 1–6 m, ±30° (seeds {GROUND_SEED_BASE}+)."),
    dark: int = typer.Option(3000, "--dark", help="Pallet scenes drawn all dark (seeds "
                             "260000+, the covariance's)."),
    backlit: int = typer.Option(1500, "--backlit", help="Pallet scenes drawn all backlit "
                                f"(seeds {OPENINGS_BACKLIT_BASE}+)."),
    workers: int = typer.Option(2, "--workers", help="Processes rendering and detecting."),
    rows_path: Path | None = typer.Option(None, "--rows", help="Keep the matched-face rows "
                                          "here (re-used when present)."),
    p_reject: float = typer.Option(1e-4, "--p-reject", help="Share of a class's pallet faces "
                                   "the log-normal tail may put under its limit."),
    margin: float = typer.Option(0.1, "--margin", help="A limit stays ≤ (1 − margin) × the "
                                 "class's lowest calibration face."),
) -> None:
    """Fit the fork-pocket openings check on the deployed pipeline's matched faces
    (services/camera/openings.py)."""
    import numpy as np
    from rich.console import Console

    from services.camera import covariance_fit as CF
    from services.camera import openings as O

    if not 0 < p_reject < 0.1 or not 0 <= margin < 1 or workers < 1 or min(
            wide, dark, backlit) < 0:
        raise InputError("--p-reject in (0, 0.1), --margin in [0, 1), --workers ≥ 1, scene "
                         "counts ≥ 0")
    if not out.parent.is_dir():
        raise InputError(f"--out: no such directory {out.parent}")
    con = Console(stderr=True)
    _, det = load_camera_config(camera)
    # every face the detector finds (the ground check too, whose rejections it would hide)
    det.roi, det.ground_model, det.openings_model = None, None, None
    blocks = [("wide", GROUND_SEED_BASE, wide), ("dark", CF.COVARIANCE_DARK_BASE, dark),
              ("backlit", OPENINGS_BACKLIT_BASE, backlit)]
    rows = _face_rows(rows_path, det, blocks, workers, con, "openings check")
    if (n := sum("openings" not in r for r in rows)):
        raise InputError(f"--rows {rows_path}: {n} face rows without an 'openings' value "
                         "(kept before openings.py); collect them again")
    try:
        chk, stats = O.fit(np.array([r["openings"] for r in rows], float),
                           np.array([r["cls"] for r in rows]), p_reject, margin)
    except ValueError as exc:
        raise InputError(str(exc)) from exc
    stats.update(rows=len(rows), models=_model_names(det),
                 scenes={k: n for k, _, n in blocks}, seed_bases={k: b for k, b, _ in blocks})
    O.save(chk, out, {"fit": stats})
    con.print(f"wrote {out}: limits " + ", ".join(f"{k} {v:.3f}" for k, v in chk.limits.items())
              + f"; {stats['rejected_faces']} of {len(rows)} calibration faces under them")
    sys.stdout.write(json.dumps({**chk.to_dict(), "fit": stats}, indent=2) + "\n")


def register(groups: dict[str, typer.Typer], root: typer.Typer) -> None:
    groups["identify"].command("camera")(identify_camera)
    groups["train"].command("camera")(train_camera)
    groups["train"].command("camera-burst")(train_camera_burst)
    groups["train"].command("camera-verifier")(train_camera_verifier)
    groups["train"].command("camera-covariance")(train_camera_covariance)
    groups["train"].command("camera-offset")(train_camera_offset)
    groups["train"].command("camera-ground")(train_camera_ground)
    groups["train"].command("camera-openings")(train_camera_openings)
    groups["eval"].command("camera")(eval_camera)
