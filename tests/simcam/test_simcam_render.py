"""Simulated camera: determinism, ground truth against the image, visibility, distortion."""

from __future__ import annotations

import numpy as np
import pytest

from forksight.errors import InputError
from forksight.formats import CameraIntrinsics
from forksight.geometry import BODY_R_OPTICAL, Pose2, Pose3, rpy_to_matrix
from forksight.profiles import pallet_profile
from forksight.sim.camera import (
    ImageConditions,
    demo_scene,
    pallet_truth,
    project_points,
    render_image,
)
from forksight.sim.rig import Rig, default_intrinsics
from forksight.sim.scene import PalletInstance, Scene

CLEAN = dict(
    noise_sigma=0.0, exposure_jitter=0.0, vignetting=0.0, shadows=False,
    light_elevation_deg=60.0, light_azimuth_deg=30.0,
)


def half_res() -> CameraIntrinsics:
    """The default camera at half resolution (same field of view and distortion): the
    tests that do not measure pixels render at this size to stay fast."""
    k = default_intrinsics()
    K = k.K.copy()
    K[:2, :2] *= 0.5
    K[:2, 2] = (K[:2, 2] + 0.5) * 0.5 - 0.5
    return CameraIntrinsics(k.width // 2, k.height // 2, K, k.D.copy())


def render_demo_small(seed: int, cond: ImageConditions | None = None):
    sc = demo_scene(seed)
    wtc = Rig().world_T_camera(Pose2(0, 0, 0))
    return render_image(sc, wtc, half_res(), np.random.default_rng(seed + 1000), cond)


def camera(x: float, y: float, z: float, yaw: float = 0.0, pitch: float = 0.0) -> Pose3:
    """world_T_camera (optical frame) of a camera at (x, y, z) looking along yaw."""
    return Pose3(rpy_to_matrix(0.0, pitch, yaw) @ BODY_R_OPTICAL, np.array([x, y, z]))


def pallet_scene(pose: Pose2 | None = None, loaded: bool = False) -> Scene:
    sc = Scene(bounds=(-3.0, -6.0, 15.0, 6.0))
    if pose is not None:
        sc.add_pallet(PalletInstance("P", pose, loaded=loaded), np.random.default_rng(0))
    return sc


def face_corners(pose: Pose2) -> np.ndarray:
    prof = pallet_profile("epal")
    w, h = prof.width, prof.height
    loc = np.array([[0, -w / 2, 0], [0, w / 2, 0], [0, w / 2, h], [0, -w / 2, h]], float)
    return Pose3.from_pose2(pose).transform_points(loc)


def test_same_seed_same_image_and_different_seed_differs():
    rig = Rig()
    sc = demo_scene(3)
    wtc = rig.world_T_camera(Pose2(0, 0, 0))
    a = render_image(sc, wtc, half_res(), np.random.default_rng(7))
    b = render_image(sc, wtc, half_res(), np.random.default_rng(7))
    c = render_image(sc, wtc, half_res(), np.random.default_rng(8))
    assert a.image.shape == (384, 512, 3) and a.image.dtype == np.uint8
    assert np.array_equal(a.image, b.image)
    assert np.array_equal(a.depth, b.depth)
    assert a.pallets == b.pallets
    assert np.mean(np.abs(a.image.astype(int) - c.image.astype(int))) > 1.0


@pytest.mark.parametrize("xy", [(2.0, 0.0), (2.6, 0.45), (3.2, -0.6)])
def test_bbox_is_projection_of_face_and_where_the_wood_is(xy):
    """Camera at the face's mid-height looking level, pallet turned to face it: nothing of
    the pallet rises above or sticks out beside the fork face (its sides recede behind it),
    so the pixels the pallet adds to the image are exactly the face."""
    pose = Pose2(xy[0], xy[1], float(np.arctan2(xy[1], xy[0])))
    intr = default_intrinsics()
    h = pallet_profile("epal").height
    wtc = camera(0.0, 0.0, h / 2)
    cond = ImageConditions(**CLEAN)
    empty = render_image(pallet_scene(), wtc, intr, np.random.default_rng(5), cond)
    full = render_image(pallet_scene(pose), wtc, intr, np.random.default_rng(5), cond)
    truth = full.pallets[0]
    # the box against the corner projection (the face edges bow by < 1 px this close in)
    uv, front = project_points(wtc, intr, face_corners(pose))
    assert front.all()
    u0, v0, u1, v1 = truth.bbox
    assert abs(u0 - uv[:, 0].min()) <= 1.0 and abs(u1 - uv[:, 0].max()) <= 1.0
    assert abs(v0 - uv[:, 1].min()) <= 1.0 and abs(v1 - uv[:, 1].max()) <= 1.0
    # the box against the image: pixels that changed when the pallet was added
    diff = np.abs(full.image.astype(int) - empty.image.astype(int)).max(axis=2) > 12
    vs, us = np.nonzero(diff)
    assert len(us) > 500
    assert abs(us.min() - u0) <= 1.5 and abs(us.max() - u1) <= 1.5
    assert abs(vs.min() - v0) <= 1.5 and abs(vs.max() - v1) <= 1.5
    # … and what changed is wood: red ≫ blue (BGR) on most of it
    px = full.image[diff].astype(int)
    assert np.mean(px[:, 2] - px[:, 0] > 10) > 0.8
    assert truth.visible


def test_face_center_inside_bbox_and_distance_yaw():
    rig = Rig()
    wtc = rig.world_T_camera(Pose2(0, 0, 0))
    pose = Pose2(2.4, 0.2, np.deg2rad(10.0))
    res = render_image(pallet_scene(pose), wtc, rig.intrinsics, np.random.default_rng(1))
    assert res.image.shape == (768, 1024, 3) and res.image.dtype == np.uint8
    assert res.depth.shape == (768, 1024) and res.labels.shape == (768, 1024)
    t = res.pallets[0]
    u0, v0, u1, v1 = t.bbox
    assert u0 < t.face_center_px[0] < u1 and v0 < t.face_center_px[1] < v1
    assert u0 < t.scanplane_center_px[0] < u1 and v0 < t.scanplane_center_px[1] < v1
    # scan plane (6 cm) is below the face centre (7.2 cm): lower in the image
    assert t.scanplane_center_px[1] > t.face_center_px[1]
    ctr = np.array([pose.x, pose.y, pallet_profile("epal").height / 2])
    assert t.distance == pytest.approx(np.linalg.norm(wtc.t - ctr), abs=1e-9)
    assert t.yaw == pytest.approx(np.deg2rad(10.0), abs=1e-6)
    # the depth map at the face centre pixel is the face's depth along the optical axis
    u, v = np.rint(t.face_center_px).astype(int)
    z = wtc.inverse().transform_points(ctr[None])[0, 2]
    assert res.depth[v, u] == pytest.approx(z, rel=0.02)


def test_visibility_behind_outside_occluded():
    rig = Rig()
    wtc = rig.world_T_camera(Pose2(0, 0, 0))
    intr = half_res()
    cases = {
        "front": (Pose2(2.5, 0.0, 0.0), True),
        "behind": (Pose2(-2.5, 0.0, 0.0), False),
        "outside_fov": (Pose2(2.0, 3.0, 0.0), False),
        "half_out": (Pose2(2.0, 0.95, 0.0), False),
        "seen_from_behind": (Pose2(3.5, 0.0, np.pi), False),
    }
    for name, (pose, expect) in cases.items():
        res = render_image(pallet_scene(pose), wtc, intr, np.random.default_rng(2))
        assert res.pallets[0].visible is expect, name
        if name == "half_out":  # the box is clipped at the left border of the image
            t = res.pallets[0]
            assert t.bbox[0] == 0.0 and 0.3 < t.inside_fraction < 0.7
            assert t.bbox[2] > 0.0
    # occluded by a carton standing between camera and pallet
    sc = pallet_scene(Pose2(3.0, 0.0, 0.0))
    sc.add_box((1.5, 0.0, 0.3), (0.4, 0.6, 0.6), 0.0, "box", "carton")
    res = render_image(sc, wtc, intr, np.random.default_rng(2))
    assert not res.pallets[0].visible and res.pallets[0].occluded_fraction > 0.3
    # a small post hides a little: still visible
    sc = pallet_scene(Pose2(3.0, 0.0, 0.0))
    sc.add_box((1.5, 0.1, 0.5), (0.05, 0.05, 1.0), 0.0, "post", "post")
    res = render_image(sc, wtc, intr, np.random.default_rng(2))
    t = res.pallets[0]
    assert t.visible and 0.0 < t.occluded_fraction < 0.3


def test_truth_without_render_matches():
    rig = Rig()
    wtc = rig.world_T_camera(Pose2(0, 0, 0))
    p = PalletInstance("P", Pose2(2.5, 0.1, 0.05))
    res = render_image(pallet_scene(p.pose), wtc, rig.intrinsics, np.random.default_rng(4))
    t = pallet_truth(p, wtc, rig.intrinsics)
    assert t.bbox == pytest.approx(res.pallets[0].bbox)
    assert t.visible == res.pallets[0].visible


def test_straight_line_renders_curved_as_projectpoints():
    """A long horizontal bar near the top of the image: barrel distortion bends it; the
    rendered bar follows cv2.projectPoints of its centre line within a pixel."""
    intr = default_intrinsics()
    wtc = camera(0.0, 0.0, 0.0)
    dist, y_up = 3.0, 0.75  # bar 3 m ahead, 0.75 m above the optical axis
    sc = Scene(bounds=(-1.0, -1.0, 1.0, 1.0))  # floor far below, out of view
    sc.add_box((dist, 0.0, y_up), (0.002, 6.0, 0.03), 0.0, "rack_beam", "bar")  # a thin sheet
    wtc = Pose3(wtc.R, np.array([0.0, 0.0, 0.0]))
    res = render_image(sc, wtc, intr, np.random.default_rng(0), ImageConditions(**CLEAN))
    mask = res.labels == 0
    cols = np.flatnonzero(mask.sum(axis=0) >= 3)
    assert len(cols) > 900  # spans the image width
    rows = np.arange(intr.height)[:, None]
    centre = (mask * rows).sum(axis=0)[cols] / mask.sum(axis=0)[cols]
    ys = np.linspace(-3.0, 3.0, 4001)
    line = np.stack([np.full_like(ys, dist - 0.001), ys, np.full_like(ys, y_up)], 1)
    uv, _ = project_points(wtc, intr, line)
    expect = np.interp(cols, uv[::-1, 0], uv[::-1, 1])
    assert np.max(np.abs(centre - expect)) < 1.0
    # it is really curved: the middle sags off the chord by several pixels (≈ 4 px here)
    chord = np.interp(cols, [cols[0], cols[-1]], [centre[0], centre[-1]])
    assert np.max(np.abs(centre - chord)) > 3.0
    # the image (not just the labels) shows the orange bar there
    img = res.image[np.rint(centre).astype(int), cols].astype(int)
    assert np.mean(img[:, 2] - img[:, 0] > 60) > 0.95


def test_project_points_pinhole_and_in_front():
    intr = CameraIntrinsics(640, 480, np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]),
                            np.zeros(5))
    wtc = camera(0.0, 0.0, 1.0)
    pts = np.array([[2.0, 0.0, 1.0], [2.0, -0.4, 1.2], [-2.0, 0.0, 1.0]])
    uv, front = project_points(wtc, intr, pts)
    assert front.tolist() == [True, True, False]
    assert uv[0] == pytest.approx([320.0, 240.0])
    # 0.4 m to the right (−y world = +x optical), 0.2 m up (−y optical) at 2 m
    assert uv[1] == pytest.approx([320 + 500 * 0.2, 240 - 500 * 0.1])


def test_low_light_darker_and_backlight_bright_background():
    normal = render_demo_small(1)
    low = render_demo_small(1, ImageConditions(low_light=True))
    back = render_demo_small(1, ImageConditions(backlight=True))
    assert low.image.mean() < 0.4 * normal.image.mean()
    # backlight: a saturated region behind, the pallet face itself darker than normally
    assert np.mean(back.image.min(axis=2) >= 250) > 0.03
    assert np.mean(normal.image.min(axis=2) >= 250) < 0.001
    u0, v0, u1, v1 = (int(round(x)) for x in normal.pallets[0].bbox)
    face_n = normal.image[v0:v1, u0:u1].mean()
    face_b = back.image[v0:v1, u0:u1].mean()
    assert face_b < 0.8 * face_n
    assert back.pallets[0].visible


def test_blur_and_noise_change_the_image_as_asked():
    base = dict(CLEAN)
    sharp = render_demo_small(2, ImageConditions(**base))
    blurred = render_demo_small(2, ImageConditions(**base, blur_sigma=3.0))
    noisy = render_demo_small(2, ImageConditions(**{**base, "noise_sigma": 8.0}))

    def hf(img):  # high-frequency energy
        g = img.astype(float).mean(axis=2)
        return np.mean(np.abs(np.diff(g, axis=1)))

    assert hf(blurred.image) < 0.7 * hf(sharp.image)
    assert hf(noisy.image) > 1.5 * hf(sharp.image)
    moving = render_demo_small(2, ImageConditions(**base, motion_blur_px=8.0))
    assert hf(moving.image) < 0.8 * hf(sharp.image)


def test_conditions_from_dict():
    c = ImageConditions.from_dict({"low_light": True, "noise_sigma": 4, "blur_sigma": 1.5})
    assert c.low_light and c.noise_sigma == 4.0 and c.blur_sigma == 1.5 and not c.backlight
    assert ImageConditions.from_dict(None) == ImageConditions()
    for bad in ({"lowlight": True}, {"noise_sigma": "a"}, {"blur_sigma": -1.0},
                {"backlight": 1}, {"brightness": float("nan")}):
        with pytest.raises(InputError):
            ImageConditions.from_dict(bad, "scn.yaml: camera")


def test_faces_crossing_the_near_plane_are_clipped_not_lost():
    """A long wall running past the camera (its face reaches behind the camera) must still
    cover exactly the pixels its visible part projects to."""
    intr = half_res()
    wtc = camera(0.0, 0.0, 0.5, yaw=0.3)
    sc = Scene(bounds=(-10.0, -10.0, 30.0, 10.0))
    sc.add_box((5.0, 1.2, 1.5), (30.0, 0.2, 3.0), 0.0, "wall", "wall")  # face at y = 1.1
    res = render_image(sc, wtc, intr, np.random.default_rng(0), ImageConditions(**CLEAN))
    xs = np.linspace(0.3, 15.0, 40)
    zs = np.linspace(0.1, 2.9, 9)
    pts = np.array([[x, 1.1, z] for x in xs for z in zs])
    uv, front = project_points(wtc, intr, pts)
    ui, vi = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
    inside = front & (ui >= 2) & (ui < intr.width - 2) & (vi >= 2) & (vi < intr.height - 2)
    assert inside.sum() > 50
    assert np.all(res.labels[vi[inside], ui[inside]] == 0)
    # and the floor right of the wall is floor
    uv2, _ = project_points(wtc, intr, [[3.0, 0.5, 0.0]])
    u2, v2 = np.rint(uv2[0]).astype(int)
    assert 0 <= u2 < intr.width and 0 <= v2 < intr.height
    assert res.labels[v2, u2] == -1
    # nothing hit: no depth
    assert np.all(np.isinf(res.depth[res.labels == -2]))
    assert np.all(np.isfinite(res.depth[res.labels != -2]))


def test_project_points_is_thesis_eq_5_2_to_5_5():
    intr = default_intrinsics()
    rng = np.random.default_rng(3)
    wtc = Pose3.from_xyzrpy([0.3, -0.2, 0.5, 0.02, -0.05, 0.1]).compose(
        Pose3(BODY_R_OPTICAL, np.zeros(3))
    )
    pc = np.c_[rng.uniform(-0.8, 0.8, (50, 2)), rng.uniform(1.5, 6.0, 50)]  # optical frame
    pw = wtc.transform_points(pc)
    uv, front = project_points(wtc, intr, pw)
    assert front.all()
    k1, k2, k3, k4, k5 = intr.D  # thesis naming: k3, k4 tangential (OpenCV p1, p2)
    a, b = pc[:, 0] / pc[:, 2], pc[:, 1] / pc[:, 2]  # eq. 5.2
    r2 = a * a + b * b  # eq. 5.3
    radial = 1 + k1 * r2 + k2 * r2**2 + k5 * r2**3
    ad = a * radial + 2 * k3 * a * b + k4 * (r2 + 2 * a * a)  # eq. 5.4
    bd = b * radial + k3 * (r2 + 2 * b * b) + 2 * k4 * a * b
    expect = np.c_[intr.fx * ad + intr.cx, intr.fy * bd + intr.cy]  # eq. 5.5, α = 0
    np.testing.assert_allclose(uv, expect, atol=1e-6)


def test_materials_follow_the_kind():
    """Wooden kinds (pallet parts and the wooden hard negatives) render wood-coloured,
    racks blue/orange, fabric dark, unknown kinds grey."""
    sc = Scene(bounds=(-3.0, -6.0, 15.0, 6.0))
    kinds = ["block", "planks", "crate", "loose_block", "rack_upright", "rack_beam",
             "person_leg", "something_new", "box"]
    ys = np.linspace(1.6, -1.6, len(kinds))
    for y, k in zip(ys, kinds, strict=True):
        sc.add_box((4.0, y, 0.5), (0.3, 0.3, 0.6), 0.0, k, k)
    wtc = camera(0.0, 0.0, 0.5)
    res = render_image(sc, wtc, half_res(), np.random.default_rng(1), ImageConditions(**CLEAN))
    mean = {}
    for i, k in enumerate(kinds):
        px = res.image[res.labels == i].astype(float)
        assert len(px) > 100, k
        mean[k] = px.mean(axis=0)  # B, G, R
    for k in ("block", "planks", "crate", "loose_block", "box"):
        b, g, r = mean[k]
        assert r > b + 15 and r >= g, (k, mean[k])
    b, g, r = mean["rack_upright"]
    assert b > r + 30
    b, g, r = mean["rack_beam"]
    assert r > b + 60
    assert mean["person_leg"].mean() < 0.6 * mean["block"].mean()
    assert np.ptp(mean["something_new"]) < 12  # grey


def test_raised_pallet_truth_uses_its_base_height():
    rig = Rig()
    wtc = rig.world_T_camera(Pose2(0, 0, 0))
    flat = pallet_truth(PalletInstance("a", Pose2(2.5, 0.0, 0.0)), wtc, rig.intrinsics)
    raised = pallet_truth(PalletInstance("b", Pose2(2.5, 0.0, 0.0), base_z=0.05), wtc,
                          rig.intrinsics)
    h = pallet_profile("epal").height
    uv, _ = project_points(wtc, rig.intrinsics, [[2.5, 0.0, 0.05 + h / 2], [2.5, 0.0, 0.06]])
    assert raised.face_center_px == pytest.approx(tuple(uv[0]), abs=1e-9)
    assert raised.face_center_px[1] < flat.face_center_px[1] - 10  # higher in the image
    # the scan plane stays at its height above the floor
    assert raised.scanplane_center_px == pytest.approx(tuple(uv[1]), abs=1e-9)
    assert raised.scanplane_center_px == pytest.approx(flat.scanplane_center_px, abs=1e-9)
