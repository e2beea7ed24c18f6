"""Scenarios: a scene plus where the AGV stands, how it moves and which sensors it carries.

Two sources: YAML files under ``deploy/scenarios/`` (format in docs/scenarios.md, strictly
validated so a typo names its field instead of silently becoming a default), and
``random_scenario(seed, …)`` which draws pallets and hard-negative distractors for
training and evaluation campaigns. Everything is seeded: the same seed gives the same scene.
"""

from __future__ import annotations

import inspect
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from forksight.errors import InputError
from forksight.geometry import Pose2, Pose3
from forksight.profiles import pallet_profile, pallet_profiles
from forksight.sim.builders import DISTRACTORS, SceneObject, add_plate, add_warehouse
from forksight.sim.laser import LaserModel, laser_model
from forksight.sim.rig import Rig
from forksight.sim.scene import PalletInstance, Scene


def _scenario_dir() -> Path:
    """$FORKSIGHT_SCENARIO_DIR, else the source checkout's deploy/scenarios, else the working
    directory's (a non-editable install, e.g. the container image with WORKDIR /app)."""
    env = os.environ.get("FORKSIGHT_SCENARIO_DIR")
    if env:
        return Path(env)
    repo = Path(__file__).resolve().parents[2] / "deploy" / "scenarios"
    return repo if repo.is_dir() else Path.cwd() / "deploy" / "scenarios"


SCENARIO_DIR = _scenario_dir()
DEFAULT_T0_NS = 1_767_225_600 * 1_000_000_000  # 2026-01-01T00:00:00Z: fixed, so output is seeded
RANDOM_NAMES = ("random", "random_empty")


@dataclass
class Scenario:
    """Everything the simulated sensors need; ``spec`` is the description it was built from."""

    name: str
    scene: Scene
    vehicle: Pose2 = field(default_factory=Pose2)  # world_T_vehicle at the first scan
    laser: str = "sick_s3000"
    rig: Rig = field(default_factory=Rig)
    conditions: dict[str, Any] = field(default_factory=dict)  # passed to the camera renderer
    seed: int = 0
    asynchrony_s: float = 0.0  # camera time − laser time
    velocity: tuple[float, float] = (0.0, 0.0)  # vehicle (v m/s, ω rad/s)
    t0_ns: int = DEFAULT_T0_NS
    objects: list[SceneObject] = field(default_factory=list)
    description: str = ""
    spec: dict[str, Any] = field(default_factory=dict)

    @property
    def laser_model(self) -> LaserModel:
        return laser_model(self.laser)

    def vehicle_at(self, dt: float) -> Pose2:
        """Vehicle pose ``dt`` seconds after the first scan (constant v, ω: exact arc)."""
        v, w = self.velocity
        p = self.vehicle
        if abs(w) < 1e-9:
            return Pose2(
                p.x + v * dt * math.cos(p.theta), p.y + v * dt * math.sin(p.theta), p.theta
            )
        th = p.theta + w * dt
        r = v / w
        return Pose2.from_array(
            [
                p.x + r * (math.sin(th) - math.sin(p.theta)),
                p.y - r * (math.cos(th) - math.cos(p.theta)),
                th,
            ]
        )

    def laser_velocity(self, vehicle: Pose2) -> tuple[float, float, float]:
        """World velocity (vx, vy, ω) of the laser origin, lever arm included."""
        v, w = self.velocity
        lx, ly = self.rig.vehicle_T_laser.t[:2]
        c, s = math.cos(vehicle.theta), math.sin(vehicle.theta)
        bx, by = v - w * ly, w * lx
        return (c * bx - s * by, s * bx + c * by, w)

    def world_T_laser(self, dt: float = 0.0) -> Pose3:
        return self.rig.world_T_laser(self.vehicle_at(dt))

    def world_T_camera(self, dt: float | None = None) -> Pose3:
        return self.rig.world_T_camera(self.vehicle_at(self.asynchrony_s if dt is None else dt))


# --------------------------------------------------------------------------- strict YAML


class _Spec:
    """Typed access to one YAML mapping that remembers where it is, for error messages."""

    def __init__(self, data: Any, where: str, allowed: set[str]):
        if not isinstance(data, dict):
            raise InputError(f"{where}: must be a mapping")
        unknown = sorted(str(k) for k in data if k not in allowed)
        if unknown:
            raise InputError(
                f"{where}: unknown field '{unknown[0]}' (allowed: {', '.join(sorted(allowed))})"
            )
        self.d = data
        self.where = where

    def at(self, key: str) -> str:
        """``file: a[0].key`` — where a field lives, for error messages."""
        return f"{self.where}.{key}" if ": " in self.where else f"{self.where}: {key}"

    def _get(self, key: str, default: Any, required: bool) -> Any:
        if key not in self.d or self.d[key] is None:
            if required:
                raise InputError(f"{self.where}: missing field '{key}'")
            return default
        return self.d[key]

    def num(
        self,
        key: str,
        default: float | None = None,
        required: bool = False,
        lo: float = -math.inf,
        hi: float = math.inf,
    ) -> float:
        v = self._get(key, default, required)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise InputError(f"{self.at(key)}: must be a finite number, got {v!r}")
        if not lo <= v <= hi:
            raise InputError(f"{self.at(key)}: {v} is outside [{lo}, {hi}]")
        return float(v)

    def int_(self, key: str, default: int | None = None, lo: int = 0, hi: int = 2**31) -> int:
        v = self._get(key, default, default is None)
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise InputError(f"{self.at(key)}: must be an integer in [{lo}, {hi}], got {v!r}")
        return int(v)

    def bool_(self, key: str, default: bool) -> bool:
        v = self._get(key, default, False)
        if not isinstance(v, bool):
            raise InputError(f"{self.at(key)}: must be true or false, got {v!r}")
        return v

    def str_(self, key: str, default: str | None = None) -> str:
        v = self._get(key, default, default is None)
        if not isinstance(v, str) or not v:
            raise InputError(f"{self.at(key)}: must be a non-empty string, got {v!r}")
        return v

    def vec(self, key: str, n: int) -> np.ndarray | None:
        v = self._get(key, None, False)
        if v is None:
            return None
        ok = (
            isinstance(v, list)
            and len(v) == n
            and all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                for x in v
            )
        )
        if not ok:
            raise InputError(f"{self.at(key)}: must be a list of {n} finite numbers, got {v!r}")
        return np.asarray(v, dtype=float)

    def list_(self, key: str) -> list[Any]:
        v = self._get(key, [], False)
        if not isinstance(v, list):
            raise InputError(f"{self.at(key)}: must be a list")
        return v


_TOP = {
    "name",
    "description",
    "seed",
    "laser",
    "vehicle",
    "velocity",
    "asynchrony_s",
    "t0",
    "rig",
    "camera",
    "warehouse",
    "pallets",
    "objects",
    "random",
}
_PALLET = {"id", "x", "y", "yaw_deg", "profile", "loaded", "worn", "load_height", "base_z", "plate"}
_WAREHOUSE = set(inspect.signature(add_warehouse).parameters) - {"scene", "rng"}


def scenario_from_dict(data: Any, where: str = "scenario", seed: int | None = None) -> Scenario:
    """Build a scenario from its YAML mapping; ``seed`` overrides the file's seed."""
    top = _Spec(data, where, _TOP)
    name = top.str_("name", Path(where).stem or "scenario")
    sd = seed if seed is not None else top.int_("seed", 0)
    rng = np.random.default_rng([sd, 0])
    laser = top.str_("laser", "sick_s3000")
    try:
        laser_model(laser)
    except InputError as exc:
        raise InputError(f"{_sub(where)}laser: {exc}") from exc
    vehicle = Pose2()
    if "vehicle" in data:
        v = _Spec(data["vehicle"], f"{_sub(where)}vehicle", {"x", "y", "theta_deg"})
        vehicle = Pose2.from_array(
            [v.num("x", 0.0), v.num("y", 0.0), math.radians(v.num("theta_deg", 0.0))]
        )
    velocity = (0.0, 0.0)
    if "velocity" in data:
        v = _Spec(data["velocity"], f"{_sub(where)}velocity", {"v", "omega"})
        velocity = (v.num("v", 0.0, lo=-5, hi=5), v.num("omega", 0.0, lo=-3, hi=3))
    rig = Rig()
    if "rig" in data:
        r = _Spec(data["rig"], f"{_sub(where)}rig", {"laser", "camera"})
        lz = r.vec("laser", 6)
        if lz is not None:
            rig.vehicle_T_laser = Pose3.from_xyzrpy(np.r_[lz[:3], np.radians(lz[3:])])
        cz = r.vec("camera", 6)
        if cz is not None:
            rig.camera_xyzrpy = np.r_[cz[:3], np.radians(cz[3:])]
    conditions = data.get("camera") or {}
    if not isinstance(conditions, dict):
        raise InputError(f"{_sub(where)}camera: must be a mapping of image conditions")
    _check_conditions(conditions, f"{_sub(where)}camera")
    scene = Scene(seed=sd)
    objects: list[SceneObject] = []
    wh = data.get("warehouse", False)
    if wh is True or isinstance(wh, dict):
        kw = _warehouse_kwargs(wh, f"{_sub(where)}warehouse") if isinstance(wh, dict) else {}
        objects += add_warehouse(scene, rng, **kw)
    elif wh is not False and wh is not None:
        raise InputError(f"{_sub(where)}warehouse: must be true, false or a mapping, got {wh!r}")
    ids: set[str] = set()
    for i, raw in enumerate(top.list_("pallets")):
        p = _pallet_from_spec(raw, f"{_sub(where)}pallets[{i}]", i)
        if p.id in ids:
            raise InputError(f"{_sub(where)}pallets[{i}].id: duplicate pallet id '{p.id}'")
        ids.add(p.id)
        scene.add_pallet(p, rng)
        add_plate(scene, p)
    names = set(ids) | {o.name for o in objects}
    for i, raw in enumerate(top.list_("objects")):
        obj = _object_from_spec(scene, rng, raw, f"{_sub(where)}objects[{i}]", i)
        if obj.name in names:
            raise InputError(f"{_sub(where)}objects[{i}].name: duplicate name '{obj.name}'")
        names.add(obj.name)
        objects.append(obj)
    scn = Scenario(
        name=name,
        scene=scene,
        vehicle=vehicle,
        laser=laser,
        rig=rig,
        conditions=dict(conditions),
        seed=sd,
        asynchrony_s=top.num("asynchrony_s", 0.0, lo=-1.0, hi=1.0),
        velocity=velocity,
        t0_ns=int(round(top.num("t0", DEFAULT_T0_NS / 1e9, lo=0) * 1e9)),
        objects=objects,
        description=str(data.get("description", "")),
        spec=dict(data),
    )
    if "random" in data:
        kw = _random_kwargs(data["random"], f"{_sub(where)}random")
        _populate_random(scn, np.random.default_rng([sd, 3]), **kw)
    return scn


def _check_conditions(conditions: dict[str, Any], where: str) -> None:
    """Validate image conditions now (file and field in the message) when the renderer is
    installed; the renderer owns the list of conditions."""
    try:
        from forksight.sim.camera import ImageConditions
    except ImportError:
        return
    ImageConditions.from_dict(conditions, where)


def _warehouse_kwargs(d: dict, where: str) -> dict[str, Any]:
    s = _Spec(d, where, _WAREHOUSE)
    out: dict[str, Any] = {}
    defaults = inspect.signature(add_warehouse).parameters
    for k in d:
        dv = defaults[k].default
        if isinstance(dv, bool):
            out[k] = s.bool_(k, dv)
        elif isinstance(dv, tuple):
            vals = s.list_(k)
            if not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and x > 0 for x in vals
            ):
                raise InputError(f"{_sub(where)}{k}: must be a list of positive heights")
            out[k] = tuple(float(x) for x in vals)
        else:
            out[k] = s.num(k)
    if out.get("x_max", 22.0) <= out.get("x_min", -4.0) + 3.0:
        raise InputError(f"{where}: x_max must exceed x_min by more than 3 m")
    return out


def _pallet_from_spec(raw: Any, where: str, i: int) -> PalletInstance:
    s = _Spec(raw, where, _PALLET)
    profile = s.str_("profile", "epal")
    if profile not in pallet_profiles():
        raise InputError(
            f"{_sub(where)}profile: unknown pallet profile '{profile}' "
            f"(known: {', '.join(sorted(pallet_profiles()))})"
        )
    base_z = s.num("base_z", 0.0, lo=-0.2, hi=1.0)
    if "plate" in raw:
        if "base_z" in raw:
            raise InputError(f"{where}: give either 'plate' or 'base_z', not both")
        base_z = s.num("plate", 0.0, lo=0.0, hi=1.0)
    return PalletInstance(
        id=s.str_("id", f"p{i + 1}"),
        pose=Pose2.from_array(
            [
                s.num("x", required=True),
                s.num("y", required=True),
                math.radians(s.num("yaw_deg", 0.0)),
            ]
        ),
        profile=profile,
        loaded=s.bool_("loaded", False),
        worn=s.num("worn", 0.0, lo=0.0, hi=1.0),
        load_height=s.num("load_height", 0.9, lo=0.05, hi=3.0),
        base_z=base_z,
    )


def _object_from_spec(
    scene: Scene, rng: np.random.Generator, raw: Any, where: str, i: int
) -> SceneObject:
    if not isinstance(raw, dict):
        raise InputError(f"{where}: must be a mapping")
    typ = raw.get("type")
    if typ not in DISTRACTORS:
        known = ", ".join(sorted(DISTRACTORS))
        raise InputError(f"{_sub(where)}type: unknown object type {typ!r} (known: {known})")
    builder = DISTRACTORS[typ]
    params = inspect.signature(builder).parameters
    extra = {k for k in params if k not in ("scene", "rng", "pose", "name")}
    s = _Spec(raw, where, {"type", "name", "x", "y", "yaw_deg"} | extra)
    pose = Pose2.from_array(
        [s.num("x", required=True), s.num("y", required=True), math.radians(s.num("yaw_deg", 0.0))]
    )
    kw: dict[str, Any] = {}
    for k in extra & set(raw):
        dv = params[k].default
        if isinstance(dv, bool):
            kw[k] = s.bool_(k, dv)
        elif isinstance(dv, int):
            kw[k] = s.int_(k, dv, lo=1, hi=50)
        else:
            kw[k] = s.num(k, lo=0.0, hi=20.0)
    return builder(scene, rng, pose, name=s.str_("name", f"{typ}{i + 1}"), **kw)


# --------------------------------------------------------------------------- loading


def scenario_names() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


def load_scenario(path_or_name: str | Path, seed: int | None = None) -> Scenario:
    """A scenario from a YAML path, a name in deploy/scenarios/, or "random"/"random_empty"
    (``random_scenario`` with the given seed)."""
    key = str(path_or_name)
    if key in RANDOM_NAMES:
        return random_scenario(0 if seed is None else seed, no_pallets=key == "random_empty")
    p = Path(key)
    if not p.is_file():
        cand = SCENARIO_DIR / f"{key}.yaml"
        if p.suffix or not cand.is_file():
            known = ", ".join([*scenario_names(), *RANDOM_NAMES])
            raise InputError(f"{key}: no such scenario file or name (known: {known})")
        p = cand
    try:
        data = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise InputError(f"{p}: cannot read ({exc.strerror})") from exc
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f":{mark.line + 1}" if mark is not None else ""
        raise InputError(f"{p}{line}: invalid YAML ({getattr(exc, 'problem', exc)})") from exc
    return scenario_from_dict(data, str(p), seed)


# --------------------------------------------------------------------------- random scenes

_RANDOM = {
    "n_pallets",
    "distance",
    "yaw_deg",
    "bearing_deg",
    "distractors",
    "n_distractors",
    "no_pallets",
    "loaded",
    "worn",
    "behind",
    "plate",
    "profiles",
    "distractor_types",
}


def _random_kwargs(raw: Any, where: str) -> dict[str, Any]:
    s = _Spec(raw, where, _RANDOM)
    out: dict[str, Any] = {}
    for k, v in raw.items():
        if k in ("distance", "yaw_deg", "bearing_deg", "n_distractors", "n_pallets") and isinstance(
            v, list
        ):
            vec = s.vec(k, 2)
            assert vec is not None
            out[k] = (
                (int(vec[0]), int(vec[1])) if k.startswith("n_") else (float(vec[0]), float(vec[1]))
            )
        elif k in ("n_pallets", "n_distractors"):
            out[k] = s.int_(k, 0, lo=0, hi=20)
        elif k in ("distractors", "no_pallets"):
            out[k] = s.bool_(k, False)
        elif k in ("profiles", "distractor_types"):
            vals = s.list_(k)
            known = pallet_profiles() if k == "profiles" else DISTRACTORS
            bad = [x for x in vals if x not in known]
            if bad or not vals:
                raise InputError(
                    f"{_sub(where)}{k}: unknown entries {bad} (known: {', '.join(sorted(known))})"
                )
            out[k] = tuple(vals)
        else:
            out[k] = s.num(k, lo=0.0, hi=1.0)
    return out


def random_scenario(
    seed: int,
    n_pallets: int | tuple[int, int] = 1,
    distance: tuple[float, float] = (1.0, 6.0),
    yaw_deg: tuple[float, float] = (-30.0, 30.0),
    distractors: bool = True,
    no_pallets: bool = False,
    *,
    bearing_deg: tuple[float, float] = (-15.0, 15.0),
    n_distractors: int | tuple[int, int] = (2, 5),
    loaded: float = 0.3,
    worn: float = 0.3,
    behind: float = 0.1,
    plate: float = 0.0,
    profiles: tuple[str, ...] = ("epal",),
    distractor_types: tuple[str, ...] | None = None,
    warehouse: bool = True,
    laser: str = "sick_s3000",
    conditions: dict[str, Any] | None = None,
    velocity: tuple[float, float] = (0.0, 0.0),
    asynchrony_s: float = 0.0,
) -> Scenario:
    """A seeded random scene: pallets at ``distance`` (m, fork-face centre from the laser)
    within ``bearing_deg`` of the heading, yawed by ``yaw_deg``; optional hard negatives.

    ``loaded``/``worn``/``behind``/``plate`` are probabilities per pallet of a load on top,
    worn parts, a second pallet right behind it (extra block rows seen through the
    openings) and a raised floor plate that lifts the blocks above the scan plane.
    """
    rng = np.random.default_rng([seed, 0])
    laser_model(laser)
    _check_conditions(dict(conditions or {}), "random_scenario: conditions")
    scene = Scene(seed=seed)
    objects = add_warehouse(scene, rng) if warehouse else []
    spec = {
        "random": {
            "seed": seed,
            "n_pallets": n_pallets,
            "distance": list(distance),
            "yaw_deg": list(yaw_deg),
            "bearing_deg": list(bearing_deg),
            "distractors": distractors,
            "no_pallets": no_pallets,
        }
    }
    scn = Scenario(
        name="random_empty" if no_pallets else "random",
        scene=scene,
        laser=laser,
        conditions=dict(conditions or {}),
        seed=seed,
        asynchrony_s=asynchrony_s,
        velocity=velocity,
        objects=objects,
        spec=spec,
        description=f"random scene, seed {seed}",
    )
    _populate_random(
        scn,
        np.random.default_rng([seed, 3]),
        n_pallets=n_pallets,
        distance=distance,
        yaw_deg=yaw_deg,
        bearing_deg=bearing_deg,
        distractors=distractors or no_pallets,
        n_distractors=n_distractors,
        no_pallets=no_pallets,
        loaded=loaded,
        worn=worn,
        behind=behind,
        plate=plate,
        profiles=profiles,
        distractor_types=distractor_types,
    )
    return scn


def _count(rng: np.random.Generator, n: int | tuple[int, int]) -> int:
    return int(rng.integers(n[0], n[1] + 1)) if isinstance(n, tuple) else int(n)


def _populate_random(
    scn: Scenario,
    rng: np.random.Generator,
    n_pallets: int | tuple[int, int] = 1,
    distance: tuple[float, float] = (1.0, 6.0),
    yaw_deg: tuple[float, float] = (-30.0, 30.0),
    bearing_deg: tuple[float, float] = (-15.0, 15.0),
    distractors: bool = True,
    n_distractors: int | tuple[int, int] = (2, 5),
    no_pallets: bool = False,
    loaded: float = 0.3,
    worn: float = 0.3,
    behind: float = 0.1,
    plate: float = 0.0,
    profiles: tuple[str, ...] = ("epal",),
    distractor_types: tuple[str, ...] | None = None,
) -> None:
    """Add random pallets and distractors to ``scn`` without overlaps or occlusions."""
    scene = scn.scene
    laser = scn.rig.world_T_laser(scn.vehicle)
    lx, ly = laser.t[:2]
    heading = laser.to_pose2().theta
    x0, y0, x1, y1 = scene.bounds
    taken: list[tuple[float, float, float]] = [
        (o.pose.x, o.pose.y, o.radius) for o in scn.objects if o.radius
    ]
    sight: list[tuple[np.ndarray, np.ndarray]] = []  # laser → pallet face segments to keep clear
    half_w = (y1 - y0) / 2 - 2.4  # keep off the racks

    def free(x: float, y: float, r: float) -> bool:
        if not (x0 + r < x < x1 - r and abs(y - 0.5 * (y0 + y1)) < half_w - r):
            return False
        if any(math.hypot(x - a, y - b) < r + c for a, b, c in taken):
            return False
        return all(_seg_dist(np.array([x, y]), a, b) > r + 0.05 for a, b in sight)

    n = 0 if no_pallets else _count(rng, n_pallets)
    placed = 0
    for _ in range(200 * max(n, 1)):
        if placed >= n:
            break
        d = rng.uniform(*distance)
        b = heading + math.radians(rng.uniform(*bearing_deg))
        th = heading + math.radians(rng.uniform(*yaw_deg))
        fx, fy = lx + d * math.cos(b), ly + d * math.sin(b)
        prof = pallet_profile(str(rng.choice(list(profiles))))
        cx, cy = fx + prof.depth / 2 * math.cos(th), fy + prof.depth / 2 * math.sin(th)
        r = 0.5 * math.hypot(prof.depth, prof.width) + 0.05
        if not free(cx, cy, r):
            continue
        pid = f"p{len(scene.pallets) + 1}"
        p = PalletInstance(
            pid,
            Pose2(fx, fy, float(th)),
            prof.name,
            loaded=bool(rng.random() < loaded),
            worn=float(rng.uniform(0.3, 1.0)) if rng.random() < worn else 0.0,
            load_height=float(rng.uniform(0.4, 1.2)),
            base_z=float(rng.uniform(0.065, 0.10)) if rng.random() < plate else 0.0,
        )
        scene.add_pallet(p, rng)
        add_plate(scene, p)
        taken.append((cx, cy, r))
        half = prof.width / 2
        nrm = np.array([-math.sin(th), math.cos(th)])
        for e in (-half, 0.0, half):
            sight.append((np.array([lx, ly]), np.array([fx, fy]) + e * nrm))
        placed += 1
        if rng.random() < behind:
            gap = float(rng.uniform(0.05, 0.4))
            bx, by = fx + (prof.depth + gap) * math.cos(th), fy + (prof.depth + gap) * math.sin(th)
            bcx, bcy = bx + prof.depth / 2 * math.cos(th), by + prof.depth / 2 * math.sin(th)
            front = taken.pop()  # in line with its front pallet: circles overlap, boxes don't
            fits = free(bcx, bcy, r)
            taken.append(front)
            if fits:
                q = PalletInstance(
                    f"{pid}_behind",
                    Pose2(bx, by, float(th)),
                    prof.name,
                    loaded=bool(rng.random() < loaded),
                )
                scene.add_pallet(q, rng)
                taken.append((bcx, bcy, r))
    if not distractors:
        return
    types = list(distractor_types or DISTRACTORS)
    k = _count(rng, n_distractors)
    made = 0
    for _ in range(100 * max(k, 1)):
        if made >= k:
            break
        typ = str(rng.choice(types))
        d = rng.uniform(1.0, 8.0)
        b = heading + math.radians(rng.uniform(-50.0, 50.0))
        x, y = lx + d * math.cos(b), ly + d * math.sin(b)
        th = b + math.radians(rng.uniform(-35.0, 35.0))  # front roughly towards the vehicle
        params = _random_params(typ, rng)
        probe = Scene()
        obj = DISTRACTORS[typ](probe, rng, Pose2(x, y, th), name=f"{typ}{made + 1}", **params)
        if not free(x, y, obj.radius):
            continue
        scene.centers = np.vstack([scene.centers, probe.centers])
        scene.sizes = np.vstack([scene.sizes, probe.sizes])
        scene.yaws = np.concatenate([scene.yaws, probe.yaws])
        scene.kinds += probe.kinds
        scene.owners += probe.owners
        scn.objects.append(obj)
        taken.append((x, y, obj.radius))
        made += 1


def _random_params(typ: str, rng: np.random.Generator) -> dict[str, Any]:
    if typ == "box_row":
        return {"count": int(rng.integers(2, 5)), "spacing": float(rng.uniform(0.32, 0.40))}
    if typ == "loose_blocks":
        return {"count": int(rng.integers(1, 4)), "aligned": bool(rng.random() < 0.6)}
    if typ == "shelf":
        return {
            "legs": int(rng.integers(2, 4)),
            "spacing": float(rng.uniform(0.30, 0.45)),
            "leg_width": float(rng.uniform(0.04, 0.10)),
        }
    if typ == "fence":
        return {
            "posts": int(rng.integers(3, 6)),
            "spacing": float(rng.uniform(0.35, 1.2)),
            "post_width": float(rng.uniform(0.06, 0.14)),
        }
    if typ == "person":
        return {"stance": float(rng.uniform(0.15, 0.4))}
    if typ == "planks":
        return {
            "layers": int(rng.integers(2, 6)),
            "boards": int(rng.integers(4, 8)),
            "length": float(rng.uniform(0.8, 1.6)),
        }
    if typ == "crate":
        return {
            "width": float(rng.uniform(0.6, 1.0)),
            "depth": float(rng.uniform(0.6, 1.2)),
            "height": float(rng.uniform(0.4, 0.9)),
        }
    if typ == "table":
        return {"width": float(rng.uniform(0.8, 1.6)), "depth": float(rng.uniform(0.5, 0.9))}
    return {}


def _seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    ab = b - a
    t = float(np.clip(np.dot(p - a, ab) / max(float(np.dot(ab, ab)), 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * ab)))


def _sub(where: str) -> str:
    """Prefix for a nested field of ``where`` (``file: `` at the top, ``file: a.`` below)."""
    return f"{where}." if ": " in where else f"{where}: "
