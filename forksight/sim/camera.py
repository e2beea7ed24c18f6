"""Simulated camera: pinhole + OpenCV distortion rendering of the cuboid ``Scene``.

The laser and the camera read the same scene, so what one sensor sees the other sees too.
Rendering is done in two steps so the distortion model stays exact:

1. an ideal pinhole image (a "virtual" camera wide enough to cover the distorted field of
   view) is rasterised with a z-buffer of face ids (``camera_raster``): every front-facing
   cuboid face is clipped against the near plane, filled with ``cv2.fillConvexPoly`` and
   depth-tested with its exact 1/z plane (affine in pixel coordinates for a planar face);
2. each sensor pixel takes the face id at its own undistorted ray (``cv2.undistortPointsIter``,
   cached per camera, looked up with ``cv2.remap``) and is shaded at the exact point where
   that ray meets the face plane (or the floor z = 0) — so a straight 3D edge bends exactly
   as ``cv2.projectPoints`` says it should, and depth is exact.

Materials are procedural (``camera_materials``), lit by an ambient + directional
(Lambertian) light, with contact shadows on the floor, darkness inside pallets, then the
sensor: exposure, backlight glare (thesis Fig. 3.37), vignetting, blur, motion blur, noise.
Ground truth per pallet (:class:`PalletTruth`) is computed from the geometry, with
visibility judged against the rendered depth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import lru_cache
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from forksight.errors import InputError
from forksight.formats import CameraIntrinsics
from forksight.geometry import Pose2, Pose3, wrap_angle
from forksight.profiles import pallet_profile
from forksight.sim import camera_materials as mat
from forksight.sim.camera_raster import (
    Faces,
    append_face,
    dist_coeffs,
    in_image,
    project_clamped,
    rasterise,
    scene_faces,
    virtual_camera,
)
from forksight.sim.scene import PALLET_KINDS, PalletInstance, Scene

_FLOOR_ID = -1
_BG_ID = -2


@dataclass
class ImageConditions:
    """Lighting and sensor conditions of one frame (all randomness still comes from rng)."""

    brightness: float = 1.0
    low_light: bool = False
    backlight: bool = False
    noise_sigma: float = 2.0  # grey levels, read noise; shot noise is added on top
    blur_sigma: float = 0.0  # px, extra Gaussian (defocus) blur
    motion_blur_px: float = 0.0  # px, length of a linear motion-blur kernel
    exposure_jitter: float = 0.1  # σ of log exposure
    vignetting: float = 0.25  # relative darkening in the image corners
    shadows: bool = True  # contact shadows on the floor, darkness inside pallets
    light_elevation_deg: float | None = None  # None = random 50–80°
    light_azimuth_deg: float | None = None  # None = random
    ambient: float = 0.6
    optics_blur_sigma: float = 0.5  # px, the lens's own point spread
    frames: int = 1  # frames a standing camera averages (same exposure, independent noise)

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None, source: str = "conditions") -> ImageConditions:
        """Build from a mapping (scenario YAML/JSON); unknown keys and bad values are errors."""
        if d is None:
            return cls()
        if not isinstance(d, dict):
            raise InputError(f"{source}: image conditions must be a mapping")
        known = {f.name: f for f in fields(cls)}
        kw: dict[str, Any] = {}
        for k, v in d.items():
            if k not in known:
                raise InputError(f"{source}: unknown image condition {k!r}")
            default = getattr(cls(), k)
            if isinstance(default, bool):
                if not isinstance(v, bool):
                    raise InputError(f"{source}: {k} must be true/false, got {v!r}")
                kw[k] = v
            elif v is None and default is None:
                kw[k] = None
            elif k == "frames":
                if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                    raise InputError(f"{source}: frames must be an integer ≥ 1, got {v!r}")
                kw[k] = v
            else:
                if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                    raise InputError(f"{source}: {k} must be a finite number, got {v!r}")
                if v < 0 and k not in ("light_azimuth_deg",):
                    raise InputError(f"{source}: {k} must be ≥ 0, got {v!r}")
                kw[k] = float(v)
        return cls(**kw)


@dataclass
class PalletTruth:
    """Ground truth of one pallet in one image (pixels in the distorted sensor image)."""

    id: str
    bbox: tuple[float, float, float, float]  # u0 v0 u1 v1 of the fork face, clipped to image
    face_center_px: tuple[float, float]  # projection of the face centre (x=0, y=0, z=h/2)
    scanplane_center_px: tuple[float, float]  # face centre at the laser scan height
    visible: bool
    distance: float  # m, camera centre to face centre
    yaw: float  # rad, pallet entry axis relative to the camera viewing direction
    inside_fraction: float = 0.0  # share of the face inside the image
    occluded_fraction: float = 0.0  # share of the in-image face hidden by other objects


@dataclass
class RenderResult:
    image: np.ndarray  # H×W×3 uint8 BGR
    pallets: list[PalletTruth]
    depth: np.ndarray | None  # H×W float32, optical-axis depth (m), inf = nothing
    labels: np.ndarray | None = None  # H×W int32 scene cuboid index, -1 floor, -2 nothing
    # conditions.frames > 1: the standing camera's burst, K×H×W×3 uint8 frames of the same
    # exposure with independent noise; ``image`` is its first frame (= the frames=1 render)
    burst: np.ndarray | None = None


# --------------------------------------------------------------------------- projection


def project_points(
    world_T_camera: Pose3, intrinsics: CameraIntrinsics, pts_world: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N, 2) of world points through ``cv2.projectPoints`` (with the
    distortion), and whether each point is in front of the camera (z > 0).

    This is the thesis's pin-hole model, eq. 5.2–5.5 (a = x/z, b = y/z, radial k1 k2 k5,
    tangential k3 k4 — OpenCV's plumb_bob order k1 k2 p1 p2 k3, zero skew)."""
    p = np.asarray(pts_world, dtype=float).reshape(-1, 3)
    pc = world_T_camera.inverse().transform_points(p)
    in_front = pc[:, 2] > 1e-9
    if len(p) == 0:
        return np.zeros((0, 2)), in_front
    uv, _ = cv2.projectPoints(
        pc.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), intrinsics.K, dist_coeffs(intrinsics)
    )
    return uv.reshape(-1, 2), in_front


# --------------------------------------------------------------------------- appearance


def _lookup(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear lookup of a single-channel float32 image at (x, y) pixel coordinates."""
    m = x.size
    if m == 0:
        return np.zeros(0, np.float32)
    cols = 1024
    rows = -(-m // cols)
    pad = rows * cols - m
    mx = np.pad(x.astype(np.float32), (0, pad)).reshape(rows, cols)
    my = np.pad(y.astype(np.float32), (0, pad)).reshape(rows, cols)
    return cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).ravel()[:m]


def _floor_occlusion(
    scene: Scene, light: np.ndarray
) -> tuple[np.ndarray, np.ndarray, tuple[float, float, float]]:
    """Floor maps seen from above: ambient occlusion (soft contact shadows around everything
    standing on the floor, near-darkness under pallets) and the soft cast shadow of the
    directional light for objects up to 2.5 m tall (ceiling lamps are many: higher objects'
    shadows wash out)."""
    x0, y0, x1, y1 = scene.bounds
    res = max(0.04, (x1 - x0) / 1500, (y1 - y0) / 1500)  # 4 cm, bounded map size
    w = int(math.ceil((x1 - x0) / res)) + 1
    h = int(math.ceil((y1 - y0) / res)) + 1
    cov = np.zeros((h, w), np.float32)
    shadow = np.zeros((h, w), np.float32)
    n = len(scene)
    if n:
        c = np.asarray(scene.centers, float)
        s = np.asarray(scene.sizes, float)
        bottom = c[:, 2] - s[:, 2] / 2
        top = c[:, 2] + s[:, 2] / 2
        cy, sy = np.cos(scene.yaws), np.sin(scene.yaws)
        lz = max(float(light[2]), 0.2)
        drift = -light[:2] / lz  # floor offset of a point per metre of height
        corner = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float)
        for i in np.flatnonzero((bottom < 0.25) | (top < 2.5)):
            loc = corner * (s[i, :2] / 2)
            xy = loc @ np.array([[cy[i], sy[i]], [-sy[i], cy[i]]]) + c[i, :2]
            if bottom[i] < 0.25:
                pix = np.round(((xy - (x0, y0)) / res) * 16).astype(np.int32)
                cv2.fillConvexPoly(cov, pix, 1.0, cv2.LINE_AA, 4)
            if top[i] < 2.5:
                pts = np.vstack([xy + bottom[i] * drift, xy + top[i] * drift])
                hull = cv2.convexHull(np.round(((pts - (x0, y0)) / res) * 16).astype(np.int32))
                cv2.fillConvexPoly(shadow, hull, 1.0, cv2.LINE_AA, 4)
    near = cv2.GaussianBlur(cov, (0, 0), 0.06 / res)
    far = cv2.GaussianBlur(cov, (0, 0), 0.35 / res)
    ao = 1.0 - 0.55 * np.maximum(near, cov) - 0.25 * far
    shadow = cv2.GaussianBlur(shadow, (0, 0), 0.05 / res)  # penumbra
    return np.clip(ao, 0.15, 1.0).astype(np.float32), shadow, (x0, y0, res)


def _light(cond: ImageConditions, rng: np.random.Generator) -> np.ndarray:
    el = cond.light_elevation_deg
    az = cond.light_azimuth_deg
    el = rng.uniform(50.0, 80.0) if el is None else el
    az = rng.uniform(-180.0, 180.0) if az is None else az
    e, a = np.deg2rad(el), np.deg2rad(az)
    return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


def _face_appearance(scene: Scene, faces: Faces, rng: np.random.Generator):
    """Per-face material id, tint, texture offset and pith; per-owner random variations."""
    nf = len(faces.box)
    kinds = scene.kinds
    owners = scene.owners
    box = faces.box
    material = np.full(nf, mat.GREY, np.int32)
    tint = np.zeros((nf, 3))
    # one random draw per owner (pallet tint, load variant) and one per box
    uniq = sorted(set(owners))
    owner_idx = {o: i for i, o in enumerate(uniq)}
    n_own = len(uniq)
    own_wood = rng.dirichlet(np.full(len(mat.WOOD_PALETTE), 0.6), n_own) @ mat.WOOD_PALETTE
    own_gain = rng.uniform(0.85, 1.1, n_own)
    own_var = rng.random(n_own)
    box_gain = rng.uniform(0.92, 1.08, max(len(scene), 1))
    box_kind_mat = np.array([mat.KIND_MATERIAL.get(k, mat.GREY) for k in kinds], np.int32)
    box_owner = np.array([owner_idx[o] for o in owners], np.int64)
    real = box >= 0
    bi = box[real]
    material[real] = box_kind_mat[bi]
    base = np.array([mat.BASE_BGR.get(int(m), mat.BASE_BGR[mat.GREY]) for m in range(17)])
    tint[real] = base[material[real]] * box_gain[bi, None]
    wood = real.copy()
    wood[real] = material[real] == mat.WOOD
    tint[wood] = own_wood[box_owner[box[wood]]] * (own_gain * 1.0)[box_owner[box[wood]], None]
    tint[wood] *= box_gain[box[wood], None]
    cardboard = real & np.isin(material, [mat.CARDBOARD, mat.LOAD])
    tint[cardboard] *= own_gain[box_owner[box[cardboard]], None]
    variant = np.zeros(nf)
    variant[real] = own_var[box_owner[bi]]
    material[box == -3] = mat.DOOR
    off = rng.uniform(0.0, 50.0, (nf, 2))
    ang = rng.uniform(0, 2 * np.pi, nf)
    rad = rng.uniform(0.6, 1.4, nf) * np.maximum(faces.wu, faces.wv)
    pith = np.stack(
        [faces.wu / 2 + rad * np.cos(ang), faces.wv / 2 + rad * np.sin(ang)], axis=1
    )
    return material, tint, off, pith, variant


def _pallet_interior(
    scene: Scene, faces: Faces, f_px: np.ndarray,
    pw: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> np.ndarray:
    """Light reaching the inside of a pallet (under the deck) falls off with depth inside."""
    ao = np.ones(len(f_px), np.float32)
    if not scene.pallets:
        return ao
    pid = {p.id: i for i, p in enumerate(scene.pallets)}
    box_pal = np.array(
        [pid.get(o, -1) if k in PALLET_KINDS else -1 for o, k in zip(scene.owners, scene.kinds,
                                                                      strict=True)]
    )
    pal_of_face = np.where(faces.box >= 0, box_pal[np.maximum(faces.box, 0)], -1)
    pp = pal_of_face[f_px]
    for i, p in enumerate(scene.pallets):
        sel = pp == i
        if not sel.any():
            continue
        prof = pallet_profile(p.profile)
        local = p.pose.inverse().transform_points(np.stack([pw[0][sel], pw[1][sel]], 1))
        d_in = np.minimum.reduce(
            [local[:, 0], prof.depth - local[:, 0], prof.width / 2 - np.abs(local[:, 1])]
        )
        top = float(getattr(p, "base_z", 0.0)) + prof.height - prof.top_deck_height
        under = pw[2][sel] < top - 1e-3
        dark = 0.7 * (1.0 - np.exp(-np.clip(d_in, 0, None) / 0.10))
        ao[sel] = np.where(under, 1.0 - dark, 1.0)
    return ao


def _door_face(
    scene: Scene, world_T_camera: Pose3, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """An open dock door with daylight behind the scene along the viewing direction: placed
    in front of whatever the horizontal view ray hits first, beyond the farthest pallet."""
    from forksight.sim.laser import ray_cast

    fwd = world_T_camera.R[:, 2].copy()
    fwd[2] = 0.0
    fwd /= max(np.linalg.norm(fwd), 1e-9)
    left = np.array([-fwd[1], fwd[0], 0.0])
    cam = world_T_camera.t
    far = 3.0
    for p in scene.pallets:
        far = max(far, float((np.array([p.pose.x, p.pose.y, 0.0]) - cam) @ fwd) + 2.5)
    org = np.array([cam[0], cam[1], 1.5])
    hit, _ = ray_cast(scene, org[None], fwd[None], 60.0)
    dist = float(hit[0]) - 0.05 if np.isfinite(hit[0]) else far + rng.uniform(2.0, 6.0)
    dist = max(min(dist, far + rng.uniform(2.0, 8.0)), 1.0)
    ctr = cam + dist * fwd + rng.uniform(-0.6, 0.6) * left
    ctr[2] = 0.0
    w = rng.uniform(3.0, 4.5) / 2
    h = rng.uniform(3.5, 4.5)
    corners = np.array([ctr + w * left, ctr - w * left, ctr - w * left, ctr + w * left])
    corners[2:, 2] = h
    return corners, -fwd


def _door_floor_light(
    faces: Faces, door: int, x: np.ndarray, y: np.ndarray,
    dx: np.ndarray, dy: np.ndarray, dz: np.ndarray,
) -> np.ndarray:
    """Emission seen on floor points (x, y, 0) viewed along (dx, dy, dz): a diffuse glow
    falling off with the distance to the door plus the door's mirror image."""
    n = faces.normal[door].astype(np.float32)
    o = faces.origin[door].astype(np.float32)
    U = faces.U[door].astype(np.float32)
    wu, wv = float(faces.wu[door]), float(faces.wv[door])
    dist = (x - o[0]) * n[0] + (y - o[1]) * n[1]  # in front of the door plane, m
    glow = 0.9 * np.exp(-np.clip(dist, 0.0, None) / 5.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -dist / (dx * n[0] + dy * n[1])  # mirrored ray (dx, dy, -dz) to the door plane
    hz = -dz * t
    lat = (x + t * dx - o[0]) * U[0] + (y + t * dy - o[1]) * U[1]
    mirror = (t > 0) & (hz >= 0) & (hz <= wv) & (lat >= 0) & (lat <= wu)
    # Schlick-like reflectance of a rough sealed floor: only grazing views mirror much
    cos_i = -dz / np.sqrt(dx * dx + dy * dy + dz * dz)
    refl = 0.9 * (1.0 - np.clip(cos_i, 0.0, 1.0)) ** 12
    return (glow + np.where(mirror, refl, 0.0)).astype(np.float32)


def render_image(
    scene: Scene,
    world_T_camera: Pose3,
    intrinsics: CameraIntrinsics,
    rng: np.random.Generator,
    conditions: ImageConditions | dict[str, Any] | None = None,
    scan_height: float = 0.06,
) -> RenderResult:
    """Render ``scene`` seen by a camera whose OPTICAL frame (z forward, x right, y down)
    is ``world_T_camera``; returns the BGR image, per-pallet truth and the depth map."""
    if isinstance(conditions, dict):
        conditions = ImageConditions.from_dict(conditions)
    cond = conditions or ImageConditions()
    vc = virtual_camera(intrinsics)
    cam_T_world = world_T_camera.inverse()
    # draws that do not depend on the scene's content first, so adding an object changes
    # nothing else in the picture (the truth tests rely on it)
    tex = mat.TextureBank.create(rng)
    floor_gain = np.float32(rng.uniform(0.9, 1.1))
    light = _light(cond, rng)
    faces = scene_faces(scene)
    if cond.backlight:
        corners, normal = _door_face(scene, world_T_camera, rng)
        faces = append_face(faces, corners, normal, -3)
    material, tint, off, pith, variant = _face_appearance(scene, faces, rng)

    # ---- visibility: z-buffer of the faces in the virtual pinhole image, then every sensor
    # pixel takes the face its own (undistorted) ray hits — the distortion is exact.
    zbuf = np.zeros((vc.height, vc.width), np.float32)
    fid_v = np.full((vc.height, vc.width), -1, np.int32)
    rasterise(faces, cam_T_world, vc, zbuf, fid_v)
    fid = cv2.remap(fid_v.astype(np.float32), vc.map_x, vc.map_y, cv2.INTER_NEAREST)
    fid = fid.astype(np.int32).ravel()
    H, W = intrinsics.height, intrinsics.width
    x = vc.xs.ravel()
    y = vc.ys.ravel()
    Rw = world_T_camera.R.astype(np.float32)
    C = world_T_camera.t.astype(np.float32)
    dwx = Rw[0, 0] * x + Rw[0, 1] * y + Rw[0, 2]  # world ray direction with z_cam = 1
    dwy = Rw[1, 0] * x + Rw[1, 1] * y + Rw[1, 2]
    dwz = Rw[2, 0] * x + Rw[2, 1] * y + Rw[2, 2]
    # 1/z of the plane n·X = d along the ray (x, y, 1): (n_x x + n_y y + n_z) / d
    nc = faces.normal @ cam_T_world.R.T
    dpl = np.einsum("fi,fi->f", nc, faces.corners[:, 0] @ cam_T_world.R.T + cam_T_world.t)
    with np.errstate(divide="ignore", invalid="ignore"):
        coef = (nc / dpl[:, None]).astype(np.float32)
    hit = np.flatnonzero(fid >= 0)
    fh = fid[hit]
    iz = np.zeros(H * W, np.float32)
    iz[hit] = coef[fh, 0] * x[hit] + coef[fh, 1] * y[hit] + coef[fh, 2]
    # nothing hit: the floor z = 0 within the scene bounds, else the roof/background
    none = np.flatnonzero(fid < 0)
    if C[2] > 0 and len(none):
        izf = -dwz[none] / C[2]
        with np.errstate(divide="ignore"):
            zf = 1.0 / izf
        fx_ = C[0] + zf * dwx[none]
        fy_ = C[1] + zf * dwy[none]
        bx0, by0, bx1, by1 = scene.bounds
        onf = (izf > 1e-4) & (fx_ >= bx0) & (fx_ <= bx1) & (fy_ >= by0) & (fy_ <= by1)
        fid[none[onf]] = _FLOOR_ID
        iz[none[onf]] = izf[onf]
    fid[(fid == -1) & (iz == 0)] = _BG_ID
    valid = np.flatnonzero(fid != _BG_ID)
    zz = 1.0 / iz[valid]
    pwx = C[0] + zz * dwx[valid]
    pwy = C[1] + zz * dwy[valid]
    pwz = C[2] + zz * dwz[valid]
    fp = zz / np.float32(intrinsics.fx)  # metres per pixel
    f_all = fid[valid]

    # ---- shade
    img = np.empty((H * W, 3), np.float32)
    roof = 0.8 + 0.3 * np.clip(dwz * 4.0, 0.0, 1.0)  # a dim roof, brighter looking up
    img[:] = np.array(mat.BASE_BGR[mat.BACKGROUND], np.float32)
    img *= roof[:, None]
    emissive = np.zeros(H * W, np.float32)
    reflect = np.zeros(H * W, np.float32) if cond.backlight else None

    is_floor = f_all == _FLOOR_ID
    if is_floor.any():
        ftint = np.array(mat.BASE_BGR[mat.FLOOR], np.float32) * floor_gain
        qx, qy = pwx[is_floor], pwy[is_floor]
        v = mat.floor_value(qx, qy, fp[is_floor], tex)
        direct = (1.0 - cond.ambient) * max(light[2], 0.0)
        ao = np.ones_like(v)
        if cond.shadows:
            ao_map, sh_map, (ox, oy, res) = _floor_occlusion(scene, light)
            gx, gy = (qx - ox) / res, (qy - oy) / res
            ao = _lookup(ao_map, gx, gy)
            lit = 1.0 - 0.8 * _lookup(sh_map, gx, gy)
            v *= ao * (np.float32(cond.ambient) + np.float32(direct) * lit)
        else:
            v *= np.float32(cond.ambient + direct)
        img[valid[is_floor]] = v[:, None] * ftint
        if cond.backlight:
            # the open door behind lights the floor and mirrors in its sealed surface; the
            # reflection is not occlusion-tested, which gives the thesis's "bright gaps"
            # under a pallet lit from behind (Fig. 3.37b)
            door = len(faces.box) - 1
            sel_f = valid[is_floor]
            reflect[sel_f] = _door_floor_light(
                faces, door, qx, qy, dwx[sel_f], dwy[sel_f], dwz[sel_f]
            ) * np.sqrt(ao)

    fsel = np.flatnonzero(~is_floor)
    fi = f_all[fsel]
    pwf = (pwx[fsel], pwy[fsel], pwz[fsel])
    fpf = fp[fsel]
    lam_face = cond.ambient + (1.0 - cond.ambient) * np.clip(faces.normal @ light, 0.0, None)
    gain = lam_face.astype(np.float32)[fi]
    if cond.shadows:
        gain *= _pallet_interior(scene, faces, fi, pwf)
    m_px = material[fi]
    o32 = [np.ascontiguousarray(faces.origin[:, k], np.float32) for k in range(3)]
    U32 = [np.ascontiguousarray(faces.U[:, k], np.float32) for k in range(3)]
    V32 = [np.ascontiguousarray(faces.V[:, k], np.float32) for k in range(3)]
    rx, ry, rz = pwf[0] - o32[0][fi], pwf[1] - o32[1][fi], pwf[2] - o32[2][fi]
    s_px = rx * U32[0][fi] + ry * U32[1][fi] + rz * U32[2][fi]
    t_px = rx * V32[0][fi] + ry * V32[1][fi] + rz * V32[2][fi]
    tint32 = tint.astype(np.float32)
    off32 = off.astype(np.float32)
    pith32 = pith.astype(np.float32)
    wu32 = faces.wu.astype(np.float32)
    wv32 = faces.wv.astype(np.float32)
    dst = valid[fsel]
    for m in np.unique(m_px):
        sel = np.flatnonzero(m_px == m)
        if m == mat.DOOR:
            gy = np.clip(1.0 - pwf[2][sel] / 4.5, 0.0, 1.0)
            emissive[dst[sel]] = 1.6 + 0.6 * gy  # sky above, bright yard below
            img[dst[sel]] = 0.0
            continue
        ff = fi[sel]
        p = mat.PixelSet(
            s=s_px[sel], t=t_px[sel], z=pwf[2][sel], fp=fpf[sel], tint=tint32[ff],
            off=off32[ff], pith=pith32[ff], end=faces.end[ff], variant=variant[ff],
            wu=wu32[ff], wv=wv32[ff], vertical=faces.vertical[ff],
        )
        img[dst[sel]] = mat.shade(int(m), p, tex) * gain[sel, None]

    depth = np.full(H * W, np.inf, np.float32)
    depth[valid] = zz
    depth = depth.reshape(H, W)
    box_of = np.append(faces.box, _BG_ID).astype(np.int32)  # fid -1 → last (unused)
    labels = np.where(fid >= 0, box_of[np.where(fid >= 0, fid, -1)], fid).astype(np.int32)
    labels[labels == -3] = _BG_ID  # the virtual door is not a scene object
    labels = labels.reshape(H, W)
    img = img.reshape(H, W, 3)
    emis = emissive.reshape(H, W)
    if reflect is not None:  # a rough floor spreads the mirror image of the door vertically
        spread = _wide_blur(reflect.reshape(H, W), 8.0 * W / 1024, 20.0 * W / 1024)
        emis = emis + spread * (labels == _FLOOR_ID)

    frames = _sensor(img, emis, cond, rng, intrinsics)
    truths = [
        pallet_truth(p, world_T_camera, intrinsics, depth, scan_height) for p in scene.pallets
    ]
    return RenderResult(frames[0], truths, depth, labels, frames if len(frames) > 1 else None)


def _wide_blur(img: np.ndarray, sx: float, sy: float, k: int = 4) -> np.ndarray:
    """Gaussian blur with a large σ done at 1/k resolution (glare and rough reflections are
    smooth, so nothing is lost and it is ~k² times cheaper)."""
    h, w = img.shape[:2]
    small = cv2.resize(img, (max(w // k, 1), max(h // k, 1)), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), max(sx / k, 0.3), None, max(sy / k, 0.3))
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


@lru_cache(maxsize=4)
def _radius2(w: int, h: int, cx: float, cy: float) -> np.ndarray:
    """Squared radius from the principal point, 1 in the image corners (vignetting)."""
    u = (np.arange(w, dtype=np.float32) - cx) / (w / 2)
    v = (np.arange(h, dtype=np.float32) - cy) / (h / 2)
    return ((u[None, :] ** 2 + v[:, None] ** 2) / 2.0).astype(np.float32)


def _sensor(
    img: np.ndarray, emis: np.ndarray, cond: ImageConditions, rng: np.random.Generator,
    intr: CameraIntrinsics,
) -> np.ndarray:
    """Exposure, glare, vignetting, blur, motion blur, noise, quantisation: the
    ``cond.frames`` frames (K×H×W×3 uint8) of one exposure."""
    H, W = img.shape[:2]
    exposure = cond.brightness * math.exp(rng.normal(0.0, cond.exposure_jitter))
    if cond.low_light:
        exposure *= rng.uniform(0.12, 0.22)
    if cond.backlight:
        exposure *= rng.uniform(0.30, 0.45)  # auto-exposure metered on the bright door
    img = img * exposure
    if cond.vignetting > 0:
        img *= (1.0 - cond.vignetting * _radius2(W, H, intr.cx, intr.cy))[..., None]
    if emis.any():
        sky = np.array([255.0, 248.0, 240.0], np.float32)
        img += emis[..., None] * sky
        glare = _wide_blur(emis, 0.03 * W, 0.03 * W)
        img += (0.55 * glare)[..., None] * sky  # veiling glare washes out the foreground
    sigma = math.hypot(cond.optics_blur_sigma, cond.blur_sigma)
    if sigma > 0.05:
        img = cv2.GaussianBlur(img, (0, 0), sigma)
    if cond.motion_blur_px >= 1.0:
        n = int(math.ceil(cond.motion_blur_px)) | 1
        k = np.zeros((n, n), np.float32)
        ang = rng.uniform(-0.35, 0.35) + (np.pi if rng.random() < 0.5 else 0.0)
        c = n // 2
        r = cond.motion_blur_px / 2
        cv2.line(k, (round(c - r * np.cos(ang)), round(c - r * np.sin(ang))),
                 (round(c + r * np.cos(ang)), round(c + r * np.sin(ang))), 1.0, 1, cv2.LINE_AA)
        img = cv2.filter2D(img, -1, k / k.sum())
    read = cond.noise_sigma * (3.0 if cond.low_light else 1.0)
    if cond.low_light:
        read = max(read, 8.0)
    # a standing camera's burst: the same exposure, independent read + shot noise per frame;
    # the first frame draws exactly what a single frame draws
    return np.stack([_noisy_frame(img, read, cond, rng) for _ in range(max(1, cond.frames))])


def _noisy_frame(img: np.ndarray, read: float, cond: ImageConditions,
                 rng: np.random.Generator) -> np.ndarray:
    """One exposure of the (noise-free) sensor irradiance ``img``: read + shot noise,
    quantisation."""
    H, W = img.shape[:2]
    if read > 0:
        # read + shot noise on luminance at full resolution, colour noise at half (demosaicing
        # spreads chroma noise over neighbouring pixels)
        lum = cv2.cvtColor(np.clip(img, 0, 255), cv2.COLOR_BGR2GRAY)
        sig = np.sqrt(read * read + lum * (0.25 if cond.low_light else 0.08))
        n_l = rng.standard_normal((H, W), dtype=np.float32)
        n_c = rng.standard_normal(((H + 1) // 2, (W + 1) // 2, 3), dtype=np.float32)
        n_c = cv2.resize(n_c, (W, H), interpolation=cv2.INTER_LINEAR)
        img = img + (n_c * 0.6 + (n_l * 0.8)[..., None]) * sig[..., None]
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


# --------------------------------------------------------------------------- truth


def pallet_truth(
    pallet: PalletInstance,
    world_T_camera: Pose3,
    intrinsics: CameraIntrinsics,
    depth: np.ndarray | None = None,
    scan_height: float = 0.06,
) -> PalletTruth:
    """Ground truth of a pallet's fork face in the (distorted) image; ``depth`` is the
    rendered depth map used to judge occlusion (None = assume unoccluded)."""
    prof = pallet_profile(pallet.profile)
    pose3 = Pose3.from_pose2(pallet.pose, float(getattr(pallet, "base_z", 0.0)))
    w, h = prof.width, prof.height
    ctr = pose3.transform_points([[0.0, 0.0, h / 2]])
    scan = pose3.transform_points([[0.0, 0.0, 0.0]])
    scan[0, 2] = scan_height  # the scan plane is at a height above the floor, not the plate
    uv_c, front_c = project_points(world_T_camera, intrinsics, np.vstack([ctr, scan]))
    # dense outline so the box follows edges bent by the distortion
    k = 33
    ys = np.linspace(-w / 2, w / 2, k)
    zs = np.linspace(0.0, h, 9)
    outline = np.concatenate([
        np.stack([np.zeros(k), ys, np.zeros(k)], 1),
        np.stack([np.zeros(k), ys, np.full(k, h)], 1),
        np.stack([np.zeros(9), np.full(9, -w / 2), zs], 1),
        np.stack([np.zeros(9), np.full(9, w / 2), zs], 1),
    ])
    ow = pose3.transform_points(outline)
    uv_o, good = project_clamped(world_T_camera, intrinsics, ow)
    W, H = intrinsics.width, intrinsics.height
    if good.any():
        lo = np.clip(uv_o[good].min(axis=0), 0, (W - 1, H - 1))
        hi = np.clip(uv_o[good].max(axis=0), 0, (W - 1, H - 1))
        bbox = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
    else:
        bbox = (0.0, 0.0, 0.0, 0.0)
    # visibility: face towards the camera, ≥ 70 % in the image, ≤ 30 % occluded
    cam_in_pallet = pose3.inverse().transform_points(world_T_camera.t[None])[0]
    facing = cam_in_pallet[0] < 0.0
    gy, gz = np.meshgrid(np.linspace(-w / 2, w / 2, 41), np.linspace(0.0, h, 9))
    grid = pose3.transform_points(np.stack([np.zeros(gy.size), gy.ravel(), gz.ravel()], 1))
    uv_g, fr_g = project_points(world_T_camera, intrinsics, grid)
    inside = in_image(uv_g, fr_g, world_T_camera, intrinsics, grid)
    inside_frac = float(inside.mean())
    occl = 0.0
    if depth is not None and inside.any():
        # inset samples so a neighbouring surface at the face's edge is not an occluder
        gy2, gz2 = np.meshgrid(
            np.linspace(-0.45 * w, 0.45 * w, 37), np.linspace(0.1 * h, 0.9 * h, 7)
        )
        g2 = pose3.transform_points(np.stack([np.zeros(gy2.size), gy2.ravel(), gz2.ravel()], 1))
        uv2, fr2 = project_points(world_T_camera, intrinsics, g2)
        in2 = in_image(uv2, fr2, world_T_camera, intrinsics, g2)
        if in2.any():
            ui = np.clip(np.rint(uv2[in2, 0]).astype(int), 0, W - 1)
            vi = np.clip(np.rint(uv2[in2, 1]).astype(int), 0, H - 1)
            zs_exp = world_T_camera.inverse().transform_points(g2[in2])[:, 2]
            seen = depth[vi, ui]
            occl = float(np.mean(seen < zs_exp - np.maximum(0.03, 0.01 * zs_exp)))
    all_front = bool(fr_g.all())
    visible = bool(facing and all_front and inside_frac >= 0.7 and occl <= 0.3)
    cam_dir = world_T_camera.R[:, 2]
    yaw = float(wrap_angle(pallet.pose.theta - math.atan2(cam_dir[1], cam_dir[0])))
    dist = float(np.linalg.norm(world_T_camera.t - ctr[0]))
    return PalletTruth(
        id=pallet.id,
        bbox=bbox,
        face_center_px=(float(uv_c[0, 0]), float(uv_c[0, 1])),
        scanplane_center_px=(float(uv_c[1, 0]), float(uv_c[1, 1])),
        visible=visible,
        distance=dist,
        yaw=yaw,
        inside_fraction=inside_frac,
        occluded_fraction=occl,
    )


# --------------------------------------------------------------------------- demo scene


DEMO_VEHICLE = Pose2(0.0, 0.0, 0.0)


def demo_scene(seed: int = 1, pallet_distance: float = 2.5) -> Scene:
    """A warehouse aisle for docs and smoke tests: racks with stored goods on both sides,
    walls, columns, floor markings, a person, wooden distractors and one pallet on the floor
    ``pallet_distance`` m in front of the camera of a vehicle at :data:`DEMO_VEHICLE`."""
    rng = np.random.default_rng(seed)
    sc = Scene(bounds=(-4.0, -8.0, 24.0, 8.0), seed=seed)
    half_aisle = 1.8
    bay = 2.7
    depth = 1.1
    # walls
    sc.add_box((22.0, 0.0, 3.5), (0.3, 16.0, 7.0), 0.0, "wall", "wall_end")
    sc.add_box((9.0, 7.5, 3.5), (30.0, 0.3, 7.0), 0.0, "wall", "wall_left")
    sc.add_box((9.0, -7.5, 3.5), (30.0, 0.3, 7.0), 0.0, "wall", "wall_right")
    sc.add_box((-3.5, 0.0, 3.5), (0.3, 16.0, 7.0), 0.0, "wall", "wall_back")
    levels = (0.0, 1.6, 3.2, 4.8)
    for side in (1.0, -1.0):
        y_front = side * half_aisle
        y_back = side * (half_aisle + depth)
        xs = np.arange(-1.0, 20.0, bay)
        for x in xs:
            for y in (y_front, y_back):
                sc.add_box((x, y, 3.0), (0.1, 0.08, 6.0), 0.0, "rack_upright", "rack")
        for x in xs[:-1]:
            xm = x + bay / 2
            for zl in levels[1:]:
                for y in (y_front, y_back):
                    sc.add_box(
                        (xm, y, zl - 0.06), (bay - 0.1, 0.05, 0.12), 0.0, "rack_beam", "rack"
                    )
            for li, zl in enumerate(levels):
                for k in range(2):
                    if rng.random() < 0.2:
                        continue  # an empty slot
                    cx = xm + (k - 0.5) * 1.25
                    cy = side * (half_aisle + depth / 2)
                    base = zl + (0.0 if li == 0 else 0.0)
                    own = f"stock_{side:+.0f}_{x:.1f}_{li}_{k}"
                    # goods stand on a wooden slab seen side-on from the aisle (not a pallet)
                    sc.add_box((cx, cy, base + 0.07), (1.15, 0.8, 0.14), 0.0, "planks", own)
                    hgt = rng.uniform(0.6, 1.3)
                    sc.add_box((cx, cy, base + 0.14 + hgt / 2), (1.1, 0.78, hgt), 0.0, "load", own)
    for x in (5.0, 14.0):
        for side in (1.0, -1.0):
            sc.add_box((x, side * 4.6, 3.5), (0.5, 0.5, 7.0), 0.0, "column", "column")
    for side in (1.0, -1.0):  # yellow aisle lines
        sc.add_box((10.0, side * (half_aisle - 0.25), 0.001), (28.0, 0.08, 0.002), 0.0,
                   "floor_marking", "marking")
    # the pallet to pick, roughly square to the vehicle
    yaw = rng.normal(0.0, np.deg2rad(4.0))
    y = rng.uniform(-0.15, 0.15)
    camera_x = -0.10
    pal = PalletInstance("P1", Pose2(camera_x + pallet_distance, y, float(yaw)),
                         loaded=bool(rng.random() < 0.5), load_height=rng.uniform(0.5, 1.1))
    sc.add_pallet(pal, rng)
    # distractors: a stack of loose planks, a loose block, a carton, a person standing by
    px = camera_x + pallet_distance + rng.uniform(2.5, 4.0)
    for i in range(4):
        sc.add_box((px, -1.05, 0.011 + 0.022 * i), (1.2, 0.1, 0.022), rng.normal(0, 0.03),
                   "planks", "planks")
    sc.add_box((px - 0.9, 0.9, 0.039), (0.145, 0.1, 0.078), rng.uniform(0, 3), "loose_block",
               "loose")
    sc.add_box((px + 1.5, 1.25, 0.25), (0.6, 0.4, 0.5), rng.uniform(-0.3, 0.3), "box", "carton")
    lx, ly = px + 7.0, rng.uniform(0.7, 1.1)
    for dy in (-0.11, 0.11):
        sc.add_box((lx, ly + dy, 0.43), (0.14, 0.13, 0.86), 0.2, "person_leg", "person")
    sc.add_box((lx, ly, 1.16), (0.24, 0.42, 0.60), 0.2, "person", "person")
    sc.add_box((lx, ly, 1.58), (0.20, 0.18, 0.24), 0.2, "person", "person")
    # a loaded pallet waiting further down the aisle
    far = PalletInstance("P2", Pose2(px + 4.0, -0.9, float(rng.normal(0.0, 0.1))),
                         loaded=True, load_height=rng.uniform(0.9, 1.3))
    sc.add_pallet(far, rng)
    # a roller shutter in the end wall
    sc.add_box((21.8, rng.uniform(-1.0, 1.0), 2.0), (0.1, 3.6, 4.0), 0.0, "shutter", "shutter")
    return sc


def render_demo(seed: int = 1, conditions: ImageConditions | None = None) -> RenderResult:
    """The docs picture: :func:`demo_scene` seen from the default rig."""
    from forksight.sim.rig import Rig

    rig = Rig()
    scene = demo_scene(seed)
    rng = np.random.default_rng(seed + 1000)
    return render_image(scene, rig.world_T_camera(DEMO_VEHICLE), rig.intrinsics, rng, conditions)


def write_doc_images(out_dir: str | Path = "docs/images", seed: int = 1) -> list[Path]:
    """Write the normal, low-light and backlight example images used by the docs."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    shots = {
        f"sim_image_seed{seed}.png": ImageConditions(),
        "sim_lowlight.png": ImageConditions(low_light=True),
        "sim_backlight.png": ImageConditions(backlight=True),
    }
    paths = []
    for name, cond in shots.items():
        res = render_demo(seed, cond)
        if not cv2.imwrite(str(out / name), res.image, [cv2.IMWRITE_PNG_COMPRESSION, 9]):
            raise InputError(f"{out / name}: cannot write image")
        paths.append(out / name)
    return paths


__all__ = [
    "ImageConditions", "PalletTruth", "RenderResult", "render_image", "project_points",
    "pallet_truth", "demo_scene", "render_demo", "write_doc_images", "in_image",
]


if __name__ == "__main__":  # python -m forksight.sim.camera [out_dir]
    import sys

    for path in write_doc_images(sys.argv[1] if len(sys.argv) > 1 else "docs/images"):
        print(path)
