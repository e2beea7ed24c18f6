"""Simulator: determinism, ranges on the pallet blocks vs geometric truth, scan plane
missing the blocks, culling equivalence, and that distractors fool only their sensor."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from forksight.geometry import Pose2, Pose3
from forksight.profiles import pallet_profile
from forksight.sim.capture import Capture, ground_truth, laser_subscene, scan_scenario
from forksight.sim.laser import simulate_scan
from forksight.sim.rig import Rig
from forksight.sim.scenarios import Scenario, load_scenario, random_scenario
from forksight.sim.scene import PalletInstance, Scene

PROF = pallet_profile("epal")


def pallet_scenario(rel: Pose2, laser_z: float | None = None, seed: int = 0) -> Scenario:
    """One EPAL whose fork face sits at ``rel`` in the laser frame."""
    rig = Rig()
    if laser_z is not None:
        xyz = rig.vehicle_T_laser.as_xyzrpy()
        xyz[2] = laser_z
        rig.vehicle_T_laser = Pose3.from_xyzrpy(xyz)
    scene = Scene()
    laser2 = rig.world_T_laser(Pose2()).to_pose2()
    scene.add_pallet(PalletInstance("p", laser2.compose(rel)))
    return Scenario("test", scene, rig=rig, seed=seed)


def face_truth(scan, rel: Pose2):
    """Nominal bearing → (range to the face line, pallet-local y of the hit)."""
    phi = scan.angles
    u = np.stack([np.cos(phi), np.sin(phi)], 1)
    a = np.array([math.cos(rel.theta), math.sin(rel.theta)])
    F = np.array([rel.x, rel.y])
    with np.errstate(divide="ignore"):
        r = (F @ a) / (u @ a)
    hit = r[:, None] * u
    s = (hit - F) @ np.array([-math.sin(rel.theta), math.cos(rel.theta)])
    return r, s


@pytest.mark.parametrize(
    "rel",
    [Pose2(1.5, 0.0, 0.0), Pose2(3.0, 0.3, math.radians(15)), Pose2(5.0, -0.4, math.radians(-25))],
)
def test_ranges_hit_blocks_at_the_right_distance(rel):
    scn = pallet_scenario(rel)
    scans, hits = scan_scenario(scn, 1)
    scan, hit = scans[0], hits[0]
    r_true, s = face_truth(scan, rel)
    margin = 0.015
    on_block = np.zeros(s.size, bool)
    in_opening = np.zeros(s.size, bool)
    for yc, w in zip(PROF.column_centers_y, PROF.column_widths, strict=True):
        on_block |= np.abs(s - yc) < w / 2 - margin
    for lo, hi in PROF.openings():
        in_opening |= (s > lo + 0.02) & (s < hi - 0.02)
    on_block &= r_true > 0
    assert on_block.sum() >= 8
    ok = on_block & scan.valid
    assert ok.sum() >= on_block.sum() - 2  # only drop-outs may be missing
    kinds = np.array(scn.scene.kinds)
    assert set(kinds[hit[ok]]) == {"block"}
    err = scan.ranges[ok] - r_true[ok]
    sigma = scn.laser_model.range_sigma
    assert abs(err.mean()) < 4 * sigma / math.sqrt(err.size) + 0.002
    assert 0.4 * sigma < err.std() < 1.8 * sigma
    assert np.abs(err).max() < 6 * sigma
    # through the fork openings the beams pass the face: no return at the face distance
    through = in_opening & (r_true > 0)
    assert through.sum() >= 4
    near_face = np.abs(scan.ranges[through] - r_true[through]) < 0.05
    assert not near_face.any()


def test_scan_plane_above_blocks_sees_no_blocks():
    """Thesis §3.3/§7.3: a scan plane grazing above the blocks hits the cross boards — a
    flat face with no openings — so the pallet's block pattern is gone."""
    rel = Pose2(3.0, 0.0, 0.0)
    top = PROF.block_z[1]
    scn = pallet_scenario(rel, laser_z=top + 0.005)
    scans, hits = scan_scenario(scn, 1)
    kinds = np.array(scn.scene.kinds + ["none"])
    k = kinds[np.where(hits[0] >= 0, hits[0], -1)]
    assert "block" not in set(k)
    assert (k == "cross_board").sum() > 20
    truth = ground_truth(scn, Capture(scans, hits))
    assert truth["pallets"][0]["laser_block_beams"] == 0
    assert truth["pallets"][0]["scan_plane_in_blocks"] is False
    # control: the same pallet at the nominal scan height shows its blocks
    ctrl = pallet_scenario(rel)
    cs, ch = scan_scenario(ctrl, 1)
    assert ground_truth(ctrl, Capture(cs, ch))["pallets"][0]["laser_block_beams"] > 20

    def face_share(scan) -> float:
        # share of the beams across the face that return at the face distance
        r_true, s = face_truth(scan, rel)
        span = np.abs(s) < PROF.width / 2 - 0.02
        return float(np.mean(np.abs(scan.ranges[span] - r_true[span]) < 0.05))

    # grazing: the face reads as one flat segment (only vertical mixed pixels break it);
    # nominal: only the blocks (~40 % of the width) return at the face distance
    assert face_share(scans[0]) > 0.85
    assert face_share(cs[0]) < 0.55


def test_raised_plate_hides_blocks_from_the_laser():
    plated = load_scenario("raised_plate")
    scans, hits = scan_scenario(plated, 1)
    t = ground_truth(plated, Capture(scans, hits))["pallets"][0]
    assert t["laser_block_beams"] == 0 and t["laser_beams"] == 0
    kinds = {plated.scene.kinds[i] for i in hits[0] if i >= 0}
    assert "plate" in kinds


def test_same_seed_same_output_different_seed_different():
    a = scan_scenario(load_scenario("cluttered_aisle", seed=11), 2)[0]
    b = scan_scenario(load_scenario("cluttered_aisle", seed=11), 2)[0]
    c = scan_scenario(load_scenario("cluttered_aisle", seed=12), 2)[0]
    for x, y in zip(a, b, strict=True):
        assert x.to_dict() == y.to_dict()
    assert a[0].to_dict()["ranges"] != c[0].to_dict()["ranges"]
    assert a[1].t_ns - a[0].t_ns == round(0.120 * 1e9)
    r1, r2 = random_scenario(5), random_scenario(5)
    np.testing.assert_array_equal(r1.scene.centers, r2.scene.centers)
    assert r1.scene.kinds == r2.scene.kinds
    assert [p.pose for p in r1.scene.pallets] == [p.pose for p in r2.scene.pallets]
    r3 = random_scenario(6)
    assert r3.scene.centers.shape != r1.scene.centers.shape or not np.array_equal(
        r3.scene.centers, r1.scene.centers
    )


def test_culled_scene_gives_the_same_scan():
    scn = load_scenario("cluttered_aisle")
    wtl = scn.world_T_laser()
    model = scn.laser_model
    sub, keep = laser_subscene(scn.scene, wtl, model.max_range)
    assert 0 < len(sub) < len(scn.scene)
    full, fi = simulate_scan(scn.scene, wtl, model, np.random.default_rng(3), return_truth=True)
    part, pi = simulate_scan(sub, wtl, model, np.random.default_rng(3), return_truth=True)
    np.testing.assert_array_equal(full.ranges, part.ranges)
    np.testing.assert_array_equal(fi, np.where(pi >= 0, keep[np.clip(pi, 0, None)], -1))


def test_motion_skews_the_scan():
    still = pallet_scenario(Pose2(3.0, 0.0, 0.0))
    moving = pallet_scenario(Pose2(3.0, 0.0, 0.0))
    moving.velocity = (1.0, 0.5)
    s0, _ = scan_scenario(still, 1)
    s1, _ = scan_scenario(moving, 1)
    both = s0[0].valid & s1[0].valid
    assert both.sum() > 10
    # beams later in the sweep see the pallet from further along the path
    assert np.nanmax(np.abs(s0[0].ranges[both] - s1[0].ranges[both])) > 0.02


def test_box_row_is_pallet_like_to_the_laser_and_crate_is_not():
    scn = load_scenario("no_pallet_distractors")
    scans, hits = scan_scenario(scn, 1)
    owners = np.array(scn.scene.owners + [""], dtype=object)
    own = owners[np.where(hits[0] >= 0, hits[0], -1)]
    # box row at 35 cm: three separate faces ~35 cm apart
    pts = scans[0].points()[own[scans[0].valid] == "box_row1"]
    ys = np.sort(pts[:, 1])
    groups = np.split(ys, np.flatnonzero(np.diff(ys) > 0.05) + 1)
    groups = [g for g in groups if g.size >= 3]  # drop lone mixed-pixel returns at edges
    assert len(groups) == 3
    centres = np.array([g.mean() for g in groups])
    np.testing.assert_allclose(np.diff(centres), 0.35, atol=0.04)
    # camera-only distractors: one contiguous face for the laser, no gaps
    for name in ("planks3", "crate4"):
        idx = np.flatnonzero(own == name)
        assert idx.size >= 10, name
        assert np.diff(idx).max() <= 2, name  # contiguous (a drop-out at most)


def test_scene_files_are_bit_identical_for_the_same_seed(tmp_path):
    from forksight.sim.capture import write_scene

    a = write_scene(load_scenario("cluttered_aisle", seed=8), tmp_path / "a")["files"]
    b = write_scene(load_scenario("cluttered_aisle", seed=8), tmp_path / "b")["files"]
    assert a.keys() == b.keys()
    for key in a:
        assert Path(a[key]).read_bytes() == Path(b[key]).read_bytes(), key


def test_laser_face_occlusion_counts_what_hides_the_face() -> None:
    """Ray-cast truth: 0 for a free face, about the covered share behind a box, 1 when the
    scan plane misses the blocks."""
    from forksight.sim.capture import laser_face_occlusion

    wtl = Pose3.from_xyzrpy([0.0, 0.0, 0.06, 0.0, 0.0, 0.0])
    pal = PalletInstance("p", Pose2(3.0, 0.0, 0.0))
    sc = Scene()
    sc.add_pallet(pal)
    assert laser_face_occlusion(sc, wtl, pal) == 0.0
    # a box at 1.5 m covering y ∈ [0, 0.3] as seen from the laser: at 3 m that is y ∈
    # [0, 0.6], i.e. the centre block's left half and the whole left outer block
    sc.add_box((1.5, 0.15, 0.2), (0.1, 0.3, 0.4))
    w = np.asarray(pallet_profile("epal").column_widths)  # columns at y = −0.35, 0, 0.35
    covered = (w[2] + w[1] / 2) / w.sum()
    assert laser_face_occlusion(sc, wtl, pal) == pytest.approx(covered, abs=0.03)
    high = Pose3.from_xyzrpy([0.0, 0.0, 0.5, 0.0, 0.0, 0.0])
    assert laser_face_occlusion(sc, high, pal) == 1.0
