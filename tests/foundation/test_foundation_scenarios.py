"""Scenario files (strict YAML), the random generator and the vehicle motion model."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from forksight.errors import InputError
from forksight.geometry import Pose2
from forksight.sim.builders import DISTRACTORS
from forksight.sim.scenarios import (
    SCENARIO_DIR,
    load_scenario,
    random_scenario,
    scenario_from_dict,
    scenario_names,
)

REQUIRED = {"single_pallet", "two_pallets", "cluttered_aisle", "no_pallet_distractors"}


def test_shipped_scenarios_load():
    names = set(scenario_names())
    assert names >= REQUIRED
    for n in names:
        scn = load_scenario(n)
        assert scn.name == n and len(scn.scene) > 0
        ids = [p.id for p in scn.scene.pallets]
        assert len(ids) == len(set(ids))
    assert not load_scenario("no_pallet_distractors").scene.pallets
    assert len(load_scenario("two_pallets").scene.pallets) == 2
    kinds = set(load_scenario("cluttered_aisle").scene.kinds)
    assert {
        "rack_upright",
        "rack_beam",
        "wall",
        "column",
        "box",
        "loose_block",
        "person_leg",
        "leg",
        "post",
        "load",
        "block",
    } <= kinds
    assert {"planks", "crate"} <= set(load_scenario("no_pallet_distractors").scene.kinds)


def test_seed_override_and_path_loading(tmp_path):
    a = load_scenario("single_pallet")
    assert a.seed == yaml.safe_load((SCENARIO_DIR / "single_pallet.yaml").read_text())["seed"]
    assert load_scenario("single_pallet", seed=99).seed == 99
    p = tmp_path / "mine.yaml"
    p.write_text("pallets:\n  - {x: 2.0, y: 0.5, yaw_deg: 10}\n")
    s = load_scenario(p)
    assert s.name == "mine" and s.scene.pallets[0].pose.theta == pytest.approx(math.radians(10))
    assert s.scene.pallets[0].id == "p1"


BAD = [
    ({"palets": []}, "unknown field 'palets'"),
    ({"laser": "sick_s9000"}, "laser"),
    ({"seed": "one"}, "seed"),
    ({"vehicle": {"x": 0, "theta": 1}}, "vehicle: unknown field 'theta'"),
    ({"velocity": {"v": 99}}, r"velocity\.v"),
    ({"pallets": [{"x": 1.0}]}, r"pallets\[0\]: missing field 'y'"),
    ({"pallets": [{"x": 1.0, "y": "a"}]}, r"pallets\[0\]\.y"),
    ({"pallets": [{"x": 1.0, "y": 0, "profile": "gma"}]}, r"pallets\[0\]\.profile"),
    ({"pallets": [{"x": 1, "y": 0, "loaded": "yes"}]}, r"pallets\[0\]\.loaded"),
    ({"pallets": [{"x": 1, "y": 0, "id": "a"}, {"x": 3, "y": 0, "id": "a"}]}, "duplicate"),
    ({"pallets": [{"x": 1, "y": 0, "plate": 0.1, "base_z": 0.1}]}, "either"),
    ({"objects": [{"type": "sofa", "x": 1, "y": 1}]}, r"objects\[0\]\.type"),
    ({"objects": [{"type": "box_row", "x": 1, "y": 1, "count": 2.5}]}, r"objects\[0\]\.count"),
    ({"objects": [{"type": "box_row", "x": 1, "y": 1, "colour": 2}]}, "unknown field 'colour'"),
    ({"rig": {"laser": [0, 0, 0.1]}}, r"rig\.laser"),
    ({"warehouse": "big"}, "warehouse"),
    ({"objects": [{"type": "crate", "x": 1, "y": 1, "name": "c"}] * 2}, r"objects\[1\]\.name"),
    ({"warehouse": {"half_width": "x"}}, r"warehouse\.half_width"),
    ({"camera": [1, 2]}, "camera"),
    ({"random": {"n_pallets": -1}}, r"random\.n_pallets"),
    ({"random": {"distractor_types": ["dragon"]}}, r"random\.distractor_types"),
    ([1, 2], "must be a mapping"),
]


@pytest.mark.parametrize(("spec", "msg"), BAD)
def test_strict_validation_names_the_field(spec, msg):
    with pytest.raises(InputError, match=msg):
        scenario_from_dict(spec, "f.yaml")


def test_camera_conditions_checked_at_load():
    pytest.importorskip("forksight.sim.camera")
    with pytest.raises(InputError, match=r"f\.yaml: camera: unknown image condition 'lowlight'"):
        scenario_from_dict({"camera": {"lowlight": True}}, "f.yaml")
    ok = scenario_from_dict({"camera": {"low_light": True}}, "f.yaml")
    assert ok.conditions == {"low_light": True}


def test_bad_files(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("pallets: [\n  {x: 1,\n")
    with pytest.raises(InputError, match=r"bad\.yaml:\d+: invalid YAML"):
        load_scenario(p)
    with pytest.raises(InputError, match="no such scenario"):
        load_scenario("no_such_scenario")
    with pytest.raises(InputError, match="no such scenario"):
        load_scenario(tmp_path / "missing.yaml")


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_random_scenario_respects_its_ranges(seed):
    scn = random_scenario(seed, n_pallets=2, distance=(1.5, 5.0), yaw_deg=(-20, 20), behind=0.0)
    laser = scn.world_T_laser().to_pose2()
    assert len(scn.scene.pallets) == 2
    centres = []
    for p in scn.scene.pallets:
        rel = laser.inverse().compose(p.pose)
        assert 1.5 - 1e-9 <= math.hypot(rel.x, rel.y) <= 5.0 + 1e-9
        assert abs(math.degrees(rel.theta)) <= 20 + 1e-9
        centres.append(p.pose.compose(Pose2(0.6, 0, 0)))
    # pallets never overlap: centres further apart than the footprints' inscribed circles
    assert math.hypot(centres[0].x - centres[1].x, centres[0].y - centres[1].y) > 0.8
    names = [o.name for o in scn.objects if o.type in DISTRACTORS]
    assert 2 <= len(names) <= 5 and len(names) == len(set(names))
    assert all(o.looks_like in ("laser", "camera") for o in scn.objects if o.type in DISTRACTORS)


def test_random_without_pallets_and_without_distractors():
    empty = random_scenario(3, no_pallets=True, n_distractors=6)
    assert not empty.scene.pallets
    assert sum(o.type in DISTRACTORS for o in empty.objects) == 6
    plain = random_scenario(3, distractors=False, warehouse=False)
    assert len(plain.scene.pallets) == 1 and not plain.objects
    assert set(plain.scene.kinds) <= {"board", "block", "cross_board", "deck", "load"}
    plated = random_scenario(4, plate=1.0, behind=0.0)
    assert all(p.base_z > 0.06 for p in plated.scene.pallets)
    assert "plate" in plated.scene.kinds
    behind = random_scenario(1, behind=1.0, distractors=False)
    ids = [p.id for p in behind.scene.pallets]
    assert "p1_behind" in ids


def test_random_block_in_yaml():
    scn = scenario_from_dict(
        {"warehouse": True, "random": {"n_pallets": 2, "distractors": False}}, "r"
    )
    assert len(scn.scene.pallets) == 2


def test_vehicle_motion_arc_matches_integration():
    scn = load_scenario("single_pallet")
    scn.vehicle = Pose2(1.0, 2.0, 0.4)
    scn.velocity = (0.8, 0.5)
    T, n = 1.3, 20000
    p = np.array([1.0, 2.0, 0.4])
    dt = T / n
    for _ in range(n):  # midpoint integration of the unicycle
        th = p[2] + 0.5 * 0.5 * dt
        p = p + dt * np.array([0.8 * math.cos(th), 0.8 * math.sin(th), 0.5])
    q = scn.vehicle_at(T)
    np.testing.assert_allclose([q.x, q.y], p[:2], atol=1e-6)
    assert q.theta == pytest.approx(p[2])
    scn.velocity = (0.8, 0.0)
    assert scn.vehicle_at(1.0).x == pytest.approx(1.0 + 0.8 * math.cos(0.4))
    # lever arm: the laser 5 cm ahead of the reference moves sideways when turning
    scn.velocity = (0.0, 1.0)
    vx, vy, w = scn.laser_velocity(Pose2())
    assert (vx, w) == pytest.approx((0.0, 1.0)) and vy == pytest.approx(0.05)
