"""Metric qualification campaign of the laser identifier (thesis §3.3.2–3.3.3, Appendix A),
reproduced in the simulator.

Setup (thesis Fig. 3.53): a pallet fixed at the origin of the "pallet" frame, the scanner
moved in three configurations (frontal, transversal, diagonal) × 6 positions 30 cm apart ×
5 orientations (−30…+30° around the pallet axis) × 1/3/5 averaged scans. Each
configuration runs until ``reps`` identifications (correct or not) are reached. Every
request draws a fresh worn pallet (blocks perturbed over their full tolerance), fixed
warehouse clutter and fresh sensor noise. Counts follow the thesis's definitions
(Tables 3.3–3.5): requests, true, false, no identification, null identification.

Besides the tables: stationary repeatability (Fig. 3.51), NEES of the reported covariance
against ground truth, scans without any pallet (hard negatives only), and random scenes
from ``forksight.sim.scenarios`` (loaded, worn, second pallet behind, raised plates).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from forksight.geometry import Pose2, wrap_angle
from forksight.profiles import pallet_profile
from forksight.sim import builders
from forksight.sim.laser import LaserModel, laser_model, simulate_scan
from forksight.sim.rig import Rig
from forksight.sim.scene import PalletInstance, Scene
from forksight.uncertainty import nees_band

from .config import LaserConfig
from .identifier import identify_prepared
from .preprocess import prepare

MOVEMENTS = ("frontal", "transversal", "diagonal")
ORIENTATIONS_DEG = (-30.0, -15.0, 0.0, 15.0, 30.0)
SCAN_COUNTS = (1, 3, 5)
PART_STREAM = 1_000_000  # stream key of the non-grid parts (configurations use 0..269)


@dataclass(frozen=True)
class CampaignConfig:
    reps: int = 100  # identifications per configuration (thesis: 100)
    max_request_factor: float = 3.0  # give up a configuration after reps × this requests
    positions: int = 6
    step: float = 0.30
    worn: float = 1.0
    laser: str = "sick_s3000"
    repeat_n: int = 900  # thesis Fig. 3.51
    repeat_scans: int = 1
    nees_samples: int = 300
    negative_scenes: int = 60
    random_scenes: int = 60
    max_range_sim: float = 10.0  # beyond the identifier's 7 m working range
    correct_distance: float = 0.05  # thesis: ±5 cm
    correct_angle_deg: float = 3.0  # thesis: ±3°


QUICK = CampaignConfig(reps=3, positions=1, repeat_n=20, nees_samples=24, negative_scenes=8,
                       random_scenes=4)


# --------------------------------------------------------------------------- the setup


def laser_positions(movement: str, n: int, step: float) -> list[tuple[float, float]]:
    """Laser (x, y) in the pallet frame (face centre at the origin, x into the pallet)."""
    k = np.arange(n)
    if movement == "frontal":
        return [(-(1.5 + step * i), 0.0) for i in k]
    if movement == "transversal":
        ys = (k - (n - 1) / 2) * step
        return [(-2.5, float(y)) for y in ys]
    if movement == "diagonal":
        s = step / math.sqrt(2.0)
        return [(-(2.0 + s * i), s * i) for i in k]
    raise ValueError(movement)


def add_clutter(scene: Scene, rng: np.random.Generator) -> None:
    """Fixed lab clutter around the pallet: a wall behind, shelf legs and boxes at the
    sides, fence posts far left — the scan is never just one pallet in free space."""
    scene.add_box((4.0, 0.0, 1.0), (0.2, 8.0, 2.0), 0.0, "wall", "wall")
    builders.add_shelf(scene, rng, Pose2(0.3, -1.6, 0.0), name="shelf", legs=3, spacing=0.38)
    builders.add_box_row(scene, rng, Pose2(0.2, 1.8, 0.0), name="boxes", count=3)
    builders.add_fence(scene, rng, Pose2(2.5, 2.6, -0.3), name="fence", posts=4, spacing=0.6)


def visible_boxes(scene: Scene, z: float, model: LaserModel, max_range: float,
                  origin: np.ndarray) -> Scene:
    """The boxes the scan plane can touch within ``max_range`` (beam cone included):
    ray casting only those gives the same ranges, several times faster."""
    h = max_range * math.tan(math.radians(model.divergence_deg) / 2) + 0.005
    lo = scene.centers[:, 2] - scene.sizes[:, 2] / 2
    hi = scene.centers[:, 2] + scene.sizes[:, 2] / 2
    reach = np.hypot(*(scene.centers[:, :2] - origin[:2]).T) - 0.5 * np.hypot(
        scene.sizes[:, 0], scene.sizes[:, 1])
    keep = (hi >= z - h) & (lo <= z + h) & (reach <= max_range)
    out = Scene(scene.centers[keep], scene.sizes[keep], scene.yaws[keep],
                [k for k, m in zip(scene.kinds, keep, strict=True) if m],
                [o for o, m in zip(scene.owners, keep, strict=True) if m], list(scene.pallets))
    return out


@dataclass
class Simulator:
    """Scans of a scene from a laser pose given in the pallet frame."""

    cc: CampaignConfig
    rig: Rig = field(default_factory=Rig)

    def __post_init__(self) -> None:
        self.model = laser_model(self.cc.laser).with_(max_range=self.cc.max_range_sim)

    def vehicle_for(self, laser_pose: Pose2) -> Pose2:
        return laser_pose.compose(self.rig.vehicle_T_laser.to_pose2().inverse())

    def scans(self, scene: Scene, laser_pose: Pose2, n: int, rng: np.random.Generator,
              t0: int = 0) -> tuple[list, np.ndarray]:
        """n scans and the ground truth of the first pallet in the laser frame."""
        wtl = self.rig.world_T_laser(self.vehicle_for(laser_pose))
        sc = visible_boxes(scene, float(wtl.t[2]), self.model, self.cc.max_range_sim, wtl.t)
        period = int(self.model.period_s * 1e9)
        out = [simulate_scan(sc, wtl, self.model, rng, t_ns=t0 + i * period) for i in range(n)]
        truth = np.array([wtl.to_pose2().inverse().compose(p.pose).as_array()
                          for p in scene.pallets]).reshape(-1, 3)
        return out, truth


def pallet_scene(rng: np.random.Generator, worn: float, clutter: bool = True) -> Scene:
    sc = Scene()
    sc.add_pallet(PalletInstance("pallet", Pose2(0.0, 0.0, 0.0), worn=worn), rng)
    if clutter:
        add_clutter(sc, rng)
    return sc


def is_correct(pose: np.ndarray, truth: np.ndarray, cc: CampaignConfig) -> bool:
    return bool(np.hypot(*(pose[:2] - truth[:2])) <= cc.correct_distance
                and abs(wrap_angle(pose[2] - truth[2])) <= math.radians(cc.correct_angle_deg))


# --------------------------------------------------------------------------- campaign parts


@dataclass
class Counts:
    theoretical: int = 0
    requests: int = 0
    true: int = 0
    false: int = 0
    no_id: int = 0
    zero: int = 0

    def add(self, o: Counts) -> None:
        for k in asdict(self):
            setattr(self, k, getattr(self, k) + getattr(o, k))

    def table(self) -> dict[str, float]:
        t = max(self.theoretical, 1)
        return {**asdict(self),
                "identification_ratio": self.true / t,
                "false_detection_ratio": self.false / t,
                "unsuccessful_elaboration": self.no_id / t,
                "efficiency": self.true / max(self.requests, 1)}


def run_configuration(sim: Simulator, lcfg: LaserConfig, laser_pose: Pose2, n_scans: int,
                      rng: np.random.Generator, timings: list[float]) -> tuple[Counts, list]:
    """Requests until ``reps`` identifications; each request is a fresh worn pallet."""
    cc = sim.cc
    prof = pallet_profile("epal")
    c = Counts(theoretical=cc.reps)
    ids: list[dict[str, Any]] = []
    while c.true + c.false + c.zero < cc.reps and c.requests < cc.max_request_factor * cc.reps:
        scene = pallet_scene(rng, cc.worn)
        scans, truth = sim.scans(scene, laser_pose, n_scans, rng)
        t = time.perf_counter()
        dets = [d for d in identify_prepared(prepare(scans, lcfg), prof, lcfg) if d.accepted]
        timings.append(time.perf_counter() - t)
        c.requests += 1
        if not dets:
            c.no_id += 1
            continue
        if any(np.allclose(d.pose, 0.0) for d in dets):
            c.zero += 1  # thesis "Null" identification
            continue
        ok = [is_correct(d.pose, truth[0], cc) for d in dets]
        worst = dets[ok.index(False)] if not all(ok) else dets[0]  # thesis: keep the worst
        if all(ok):
            c.true += 1
        else:
            c.false += 1
        ids.append({"pose": worst.pose.tolist(), "cov": worst.covariance.tolist(),
                    "truth": truth[0].tolist(), "correct": all(ok)})
    c.theoretical = cc.reps
    return c, ids


def repeatability(sim: Simulator, lcfg: LaserConfig, rng: np.random.Generator) -> dict:
    """Fig. 3.51: ``repeat_n`` identifications of one fixed pallet from one fixed pose."""
    cc = sim.cc
    prof = pallet_profile("epal")
    scene = pallet_scene(rng, cc.worn)
    laser_pose = Pose2(-2.0, -0.45, math.radians(7.0))
    poses, covs, req = [], [], 0
    truth = None
    while len(poses) < cc.repeat_n and req < 3 * cc.repeat_n:
        scans, truth = sim.scans(scene, laser_pose, cc.repeat_scans, rng)
        req += 1
        dets = [d for d in identify_prepared(prepare(scans, lcfg), prof, lcfg) if d.accepted]
        if dets:
            poses.append(dets[0].pose)
            covs.append(dets[0].covariance)
    P = np.array(poses).reshape(-1, 3)
    mean_cov = np.mean(covs, axis=0) if covs else np.full((3, 3), np.nan)
    return {"n": len(poses), "requests": req, "truth": truth[0].tolist(),
            "mean": P.mean(axis=0).tolist() if len(P) else None,
            "sigma": P.std(axis=0, ddof=1).tolist() if len(P) > 1 else None,
            "spread_cov": np.cov(P.T).tolist() if len(P) > 2 else None,
            "mean_reported_cov": mean_cov.tolist(), "poses": P.tolist()}


def nees_test(sim: Simulator, lcfg: LaserConfig, rng: np.random.Generator) -> dict:
    """Independent random poses, fresh pallets: NEES of reported covariance vs truth."""
    cc = sim.cc
    prof = pallet_profile("epal")
    errs, covs, scans_used = [], [], []
    for i in range(cc.nees_samples):
        n = SCAN_COUNTS[i % 3]
        d = rng.uniform(1.5, 4.5)
        lat = rng.uniform(-0.6, 0.6)
        yaw = math.radians(rng.uniform(-30.0, 30.0))
        scene = pallet_scene(rng, cc.worn)
        scans, truth = sim.scans(scene, Pose2(-d, lat, yaw), n, rng)
        dets = [x for x in identify_prepared(prepare(scans, lcfg), prof, lcfg) if x.accepted]
        if dets:
            e = dets[0].pose - truth[0]
            e[2] = wrap_angle(e[2])
            errs.append(e)
            covs.append(dets[0].covariance)
            scans_used.append(n)
    return nees_summary(np.array(errs).reshape(-1, 3), np.array(covs).reshape(-1, 3, 3),
                        np.array(scans_used))


def nees_summary(E: np.ndarray, C: np.ndarray, scans: np.ndarray | None = None) -> dict:
    if len(E) == 0:
        return {"n": 0}
    vals = np.einsum("ni,ni->n", E, np.linalg.solve(C, E[..., None])[..., 0])
    lo, hi = nees_band(len(E), 3)
    out = {"n": int(len(E)), "nees_mean": float(vals.mean()), "band95": [lo, hi],
           "consistent": bool(lo <= vals.mean() <= hi), "nees": vals.tolist(),
           "per_axis_z2": (E**2 / np.einsum("nii->ni", C)).mean(axis=0).tolist()}
    if scans is not None:
        out["by_scans"] = {int(k): float(vals[scans == k].mean()) for k in np.unique(scans)}
    return out


def negative_scenes(cc: CampaignConfig, seed: int) -> list[tuple[str, Scene, Pose2]]:
    """Scenes without any pallet: random warehouse scenes full of hard negatives from the
    scenarios module, and hand-placed pallet-like distractors straight in front."""
    from forksight.sim.scenarios import random_scenario

    out: list[tuple[str, Scene, Pose2]] = []
    rng = np.random.default_rng([seed, 7])
    rig = Rig()
    n_rand = cc.negative_scenes // 2
    for i in range(n_rand):
        s = random_scenario(seed * 1000 + i, no_pallets=True, n_distractors=(4, 8))
        out.append(("random_empty", s.scene, rig.world_T_laser(s.vehicle).to_pose2()))
    kinds = ("loose_blocks", "box_row", "shelf", "fence", "second_row")
    for i in range(cc.negative_scenes - n_rand):
        kind = kinds[i % len(kinds)]
        sc = Scene()
        d = rng.uniform(1.5, 4.0)
        yaw = math.radians(rng.uniform(-25, 25))
        pose = Pose2(d, rng.uniform(-0.5, 0.5), yaw)
        if kind == "loose_blocks":
            builders.add_loose_blocks(sc, rng, pose, count=3, spacing=0.35,
                                      aligned=bool(rng.random() < 0.5))
        elif kind == "box_row":
            builders.add_box_row(sc, rng, pose, count=3, spacing=float(rng.uniform(0.33, 0.37)))
        elif kind == "shelf":
            builders.add_shelf(sc, rng, pose, legs=3, spacing=float(rng.uniform(0.33, 0.37)),
                               leg_width=float(rng.uniform(0.08, 0.15)))
        elif kind == "fence":
            builders.add_fence(sc, rng, pose, posts=4, spacing=float(rng.uniform(0.33, 0.37)),
                               post_width=float(rng.uniform(0.10, 0.15)))
        else:  # the two rear rows of a pallet without its front row: blocks behind blocks
            prof = pallet_profile("epal")
            for r in (1, 2):
                for yc, w in zip(prof.column_centers_y, prof.column_widths, strict=True):
                    c = pose.transform_points([prof.row_centers_x[r], yc])[0]
                    sc.add_box((c[0], c[1], 0.061), (0.145, w, 0.078), yaw, "loose_block", kind)
        sc.add_box((d + 3.0, 0.0, 1.0), (0.2, 8.0, 2.0), 0.0, "wall", "wall")
        out.append((kind, sc, Pose2(0.0, 0.0, 0.0)))
    return out


def run_negatives(sim: Simulator, lcfg: LaserConfig, seed: int,
                  rng: np.random.Generator) -> dict:
    prof = pallet_profile("epal")
    per: dict[str, dict[str, int]] = {}
    for kind, scene, lp in negative_scenes(sim.cc, seed):
        for n in SCAN_COUNTS:
            scans, _ = sim.scans(scene, lp, n, rng)
            k = sum(d.accepted for d in identify_prepared(prepare(scans, lcfg), prof, lcfg))
            e = per.setdefault(kind, {"requests": 0, "identifications": 0})
            e["requests"] += 1
            e["identifications"] += int(k)
    total = sum(v["identifications"] for v in per.values())
    return {"requests": sum(v["requests"] for v in per.values()), "identifications": total,
            "by_kind": per}


def run_random_scenes(sim: Simulator, lcfg: LaserConfig, seed: int,
                      rng: np.random.Generator) -> dict:
    """Pallets in random warehouse scenes (loaded, worn, a pallet behind, raised plates,
    distractors): a false identification is any accepted pose not within the correctness
    thresholds of some pallet's truth; a plate-raised pallet may be missed, not mistaken."""
    from forksight.sim.scenarios import random_scenario

    prof = pallet_profile("epal")
    c = {"requests": 0, "true": 0, "false": 0, "no_id": 0, "pallets": 0}
    rig = Rig()
    for i in range(sim.cc.random_scenes):
        s = random_scenario(seed * 1000 + 500 + i, n_pallets=(1, 2), distance=(1.5, 5.0),
                            worn=0.7, behind=0.4, plate=0.1, n_distractors=(2, 5))
        lp = rig.world_T_laser(s.vehicle).to_pose2()
        for n in SCAN_COUNTS:
            scans, truth = sim.scans(s.scene, lp, n, rng)
            dets = [d for d in identify_prepared(prepare(scans, lcfg), prof, lcfg) if d.accepted]
            c["requests"] += 1
            c["pallets"] += len(truth)
            if not dets:
                c["no_id"] += 1
            for d in dets:
                if any(is_correct(d.pose, t, sim.cc) for t in truth):
                    c["true"] += 1
                else:
                    c["false"] += 1
    return c


# --------------------------------------------------------------------------- driver


def run_campaign(cc: CampaignConfig, seed: int = 0, lcfg: LaserConfig | None = None,
                 progress: Callable[[str, int, int], None] | None = None) -> dict:
    lcfg = lcfg or LaserConfig()
    sim = Simulator(cc)
    t0 = time.perf_counter()
    c0 = time.process_time()
    configs = [(mv, i, o, n) for mv in MOVEMENTS for i in range(cc.positions)
               for o in ORIENTATIONS_DEG for n in SCAN_COUNTS]
    per_cfg = []
    totals = {n: Counts() for n in SCAN_COUNTS}
    per_move = {(mv, n): Counts() for mv in MOVEMENTS for n in SCAN_COUNTS}
    all_ids: list[dict] = []
    timings: dict[int, list[float]] = {n: [] for n in SCAN_COUNTS}
    for j, (mv, i, o, n) in enumerate(configs):
        x, y = laser_positions(mv, cc.positions, cc.step)[i]
        lp = Pose2(x, y, math.radians(o))
        # one random stream per configuration and per part: a change that makes one
        # request differ does not re-draw every later scene (paired before/after runs)
        c, ids = run_configuration(sim, lcfg, lp, n, np.random.default_rng([seed, j]),
                                   timings[n])
        totals[n].add(c)
        per_move[(mv, n)].add(c)
        for d in ids:
            d.update(movement=mv, position=i, orientation=o, scans=n)
        all_ids.extend(ids)
        per_cfg.append({"movement": mv, "position": i, "laser_xy": [x, y], "orientation_deg": o,
                        "scans": n, **c.table()})
        if progress:
            progress("configurations", j + 1, len(configs))
    E = np.array([wrap_err(d["pose"], d["truth"]) for d in all_ids]).reshape(-1, 3)
    C = np.array([d["cov"] for d in all_ids]).reshape(-1, 3, 3)
    S = np.array([d["scans"] for d in all_ids])
    campaign_nees = nees_summary(E, C, S)
    if progress:
        progress("repeatability", 0, 1)
    rep = repeatability(sim, lcfg, np.random.default_rng([seed, PART_STREAM, 1]))
    if progress:
        progress("nees", 0, 1)
    nt = nees_test(sim, lcfg, np.random.default_rng([seed, PART_STREAM, 2]))
    if progress:
        progress("negatives", 0, 1)
    neg = run_negatives(sim, lcfg, seed, np.random.default_rng([seed, PART_STREAM, 3]))
    if progress:
        progress("random scenes", 0, 1)
    rnd = run_random_scenes(sim, lcfg, seed, np.random.default_rng([seed, PART_STREAM, 4]))
    tm = {str(n): timing_stats(v) for n, v in timings.items()}
    result = {
        "seed": seed, "campaign": asdict(cc), "laser_config": asdict(lcfg),
        "overall": {str(n): totals[n].table() for n in SCAN_COUNTS},
        "per_movement": {mv: {str(n): per_move[(mv, n)].table() for n in SCAN_COUNTS}
                         for mv in MOVEMENTS},
        "configurations": per_cfg,
        "identifications": all_ids,
        "nees_campaign": campaign_nees,
        "nees_test": nt,
        "repeatability": rep,
        "negatives": neg,
        "random_scenes": rnd,
        "timing_ms": tm,
        "elapsed_s": time.perf_counter() - t0,
        "cpu_s": time.process_time() - c0,
    }
    for n in SCAN_COUNTS:  # the flat keys the issue asks for, per scan count
        t = totals[n].table()
        result[f"scans_{n}"] = {k: t[k] for k in ("identification_ratio", "false_detection_ratio",
                                                   "unsuccessful_elaboration", "efficiency")}
    result["nees_mean"] = nt.get("nees_mean")
    return result


def wrap_err(pose: list[float], truth: list[float]) -> np.ndarray:
    e = np.asarray(pose) - np.asarray(truth)
    e[2] = wrap_angle(e[2])
    return e


def timing_stats(v: list[float]) -> dict[str, float]:
    if not v:
        return {"n": 0}
    a = np.asarray(v) * 1e3
    return {"n": len(a), "median": float(np.median(a)), "p99": float(np.percentile(a, 99)),
            "mean": float(a.mean())}
