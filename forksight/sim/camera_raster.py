"""Geometry of the simulated camera: the undistorted "virtual" pinhole camera that is
rasterised, cuboid faces, near-plane clipping and the z-buffer.

Each face is eroded by the half-pixel square before ``cv2.fillConvexPoly`` (whose rounded
scan-line spans dilate a polygon by about half a pixel), so a pixel is painted only if its
centre lies inside the face: exact along axis-aligned edges, at most ~0.7 px short along
slanted ones (300 random quads, 3–60 px: 0.01 % of the pixels painted outside the face,
2 % of its pixels missed, all on slanted edges). Ground-truth boxes and rendered pixels
therefore agree to a pixel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from forksight.formats import CameraIntrinsics
from forksight.geometry import Pose3
from forksight.sim.scene import Scene

NEAR = 0.05  # m, near clipping plane


def dist_coeffs(intr: CameraIntrinsics) -> np.ndarray:
    return np.asarray(intr.D, dtype=float).reshape(-1)


@dataclass(frozen=True)
class VirtualCamera:
    """The undistorted pinhole camera that is rasterised, and the sensor→virtual maps."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    map_x: np.ndarray  # sensor pixel → virtual pixel column
    map_y: np.ndarray
    r_max: float  # largest normalised radius seen by the sensor (guards distortion folding)
    xs: np.ndarray  # undistorted normalised ray (x/z, y/z) of every sensor pixel
    ys: np.ndarray


@lru_cache(maxsize=8)
def _virtual_cached(w: int, h: int, kb: bytes, db: bytes) -> VirtualCamera:
    K = np.frombuffer(kb).reshape(3, 3)
    D = np.frombuffer(db)
    uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    pts = np.stack([uu.ravel(), vv.ravel()], axis=1).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    und = cv2.undistortPointsIter(pts, K, D, None, None, crit).reshape(h, w, 2)
    xn, yn = und[..., 0], und[..., 1]
    fx, fy = K[0, 0], K[1, 1]
    m = 3.0  # px margin so bilinear lookups at the border stay inside
    cx = -xn.min() * fx + m
    cy = -yn.min() * fy + m
    vw = int(math.ceil(xn.max() * fx + cx + m)) + 1
    vh = int(math.ceil(yn.max() * fy + cy + m)) + 1
    map_x = (xn * fx + cx).astype(np.float32)
    map_y = (yn * fy + cy).astype(np.float32)
    r_max = float(np.sqrt(xn**2 + yn**2).max())
    return VirtualCamera(
        fx, fy, cx, cy, vw, vh, map_x, map_y, r_max, xn.astype(np.float32), yn.astype(np.float32)
    )


def virtual_camera(intr: CameraIntrinsics) -> VirtualCamera:
    K = np.ascontiguousarray(intr.K, dtype=np.float64)
    D = np.ascontiguousarray(dist_coeffs(intr), dtype=np.float64)
    return _virtual_cached(int(intr.width), int(intr.height), K.tobytes(), D.tobytes())


def in_image(
    uv: np.ndarray, in_front: np.ndarray, world_T_camera: Pose3, intr: CameraIntrinsics,
    pts_world: np.ndarray,
) -> np.ndarray:
    """Points that really land in the image: in front, inside the frame and within the
    undistorted field of view (a polynomial distortion can fold far-off-axis points back in)."""
    pc = world_T_camera.inverse().transform_points(pts_world)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.hypot(pc[:, 0], pc[:, 1]) / pc[:, 2]
    v = virtual_camera(intr)
    return (
        in_front
        & (r <= v.r_max * 1.001)
        & (uv[:, 0] >= -0.5) & (uv[:, 0] <= intr.width - 0.5)
        & (uv[:, 1] >= -0.5) & (uv[:, 1] <= intr.height - 0.5)
    )


def project_clamped(
    world_T_camera: Pose3, intr: CameraIntrinsics, pts_world: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Like project_points, but points beyond the sensor's field of view are first pulled in
    to just outside it along their own direction, so the distortion polynomial (which can
    fold far-off-axis rays back into the frame) cannot put them inside the image."""
    pc = world_T_camera.inverse().transform_points(pts_world)
    front = pc[:, 2] > 1e-9
    z = np.where(front, pc[:, 2], 1.0)
    xy = pc[:, :2] / z[:, None]
    r = np.hypot(xy[:, 0], xy[:, 1])
    lim = virtual_camera(intr).r_max * 1.02
    scale = np.where(r > lim, lim / np.maximum(r, 1e-12), 1.0)
    q = np.concatenate([xy * scale[:, None], np.ones((len(xy), 1))], axis=1)
    uv, _ = cv2.projectPoints(
        q.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), intr.K, dist_coeffs(intr)
    )
    return uv.reshape(-1, 2), front


# --------------------------------------------------------------------------- geometry


@dataclass
class Faces:
    corners: np.ndarray  # (F, 4, 3) world, convex order
    normal: np.ndarray  # (F, 3)
    U: np.ndarray  # (F, 3) unit texture axes
    V: np.ndarray
    origin: np.ndarray  # (F, 3) corner where s = t = 0
    wu: np.ndarray  # (F,) extents
    wv: np.ndarray
    end: np.ndarray  # (F,) bool, end-grain face
    box: np.ndarray  # (F,) cuboid index (-3 for the virtual door)
    vertical: np.ndarray  # (F,) bool, V is world up


def scene_faces(scene: Scene) -> Faces:
    """The six faces of every cuboid, with texture axes (U along the wood grain)."""
    n = len(scene)
    c = np.asarray(scene.centers, float).reshape(n, 3)
    size = np.asarray(scene.sizes, float).reshape(n, 3)
    cy, sy = np.cos(scene.yaws), np.sin(scene.yaws)
    axes = np.zeros((n, 3, 3))  # axes[:, k] = k-th box axis in world
    axes[:, 0, :2] = np.stack([cy, sy], 1)
    axes[:, 1, :2] = np.stack([-sy, cy], 1)
    axes[:, 2, 2] = 1.0
    half = size / 2
    grain = np.argmax(size, axis=1)  # wood grain along the longest dimension
    out: dict[str, list[np.ndarray]] = {k: [] for k in Faces.__dataclass_fields__}
    idx = np.arange(n)
    for k in range(3):
        for sign in (1.0, -1.0):
            if k < 2:
                ku = np.full(n, 1 - k)
                kv = np.full(n, 2)
            else:
                ku = np.where(grain == 1, 1, 0)
                kv = 1 - ku
            U = axes[idx, ku]
            V = axes[idx, kv]
            hu = half[idx, ku]
            hv = half[idx, kv]
            ctr = c + sign * half[:, k : k + 1] * axes[:, k]
            a = U * hu[:, None]
            b = V * hv[:, None]
            corners = np.stack([ctr - a - b, ctr + a - b, ctr + a + b, ctr - a + b], axis=1)
            out["corners"].append(corners)
            out["normal"].append(sign * axes[:, k])
            out["U"].append(U)
            out["V"].append(V)
            out["origin"].append(ctr - a - b)
            out["wu"].append(2 * hu)
            out["wv"].append(2 * hv)
            out["end"].append(grain == k)
            out["box"].append(idx)
            out["vertical"].append(np.full(n, k < 2))
    return Faces(**{k: np.concatenate(v) for k, v in out.items()})


def append_face(f: Faces, corners: np.ndarray, normal: np.ndarray, box: int) -> Faces:
    U = corners[1] - corners[0]
    V = corners[3] - corners[0]
    wu, wv = np.linalg.norm(U), np.linalg.norm(V)
    return Faces(
        np.concatenate([f.corners, corners[None]]),
        np.concatenate([f.normal, normal[None]]),
        np.concatenate([f.U, (U / wu)[None]]),
        np.concatenate([f.V, (V / wv)[None]]),
        np.concatenate([f.origin, corners[0][None]]),
        np.append(f.wu, wu),
        np.append(f.wv, wv),
        np.append(f.end, False),
        np.append(f.box, box),
        np.append(f.vertical, True),
    )


def _clip_near(poly: np.ndarray, near: float) -> np.ndarray:
    """Sutherland–Hodgman clip of a camera-frame polygon to z ≥ near."""
    out = []
    m = len(poly)
    for i in range(m):
        a, b = poly[i], poly[(i + 1) % m]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
        if ina != inb:
            s = (near - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.asarray(out).reshape(-1, 3)


def _half_planes(poly: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    """Inward unit normals n and offsets c (n·p ≥ c) of a convex polygon's edges, moved
    inwards by the support of the square [-r, r]² (erosion by a pixel footprint)."""
    e = np.roll(poly, -1, axis=-2) - poly
    x, y = poly[..., 0], poly[..., 1]
    area2 = np.sum(x * np.roll(y, -1, axis=-1) - np.roll(x, -1, axis=-1) * y, axis=-1)
    sgn = np.where(area2 >= 0, 1.0, -1.0)[..., None]
    n = np.stack([-e[..., 1] * sgn, e[..., 0] * sgn], -1)
    ln = np.linalg.norm(n, axis=-1, keepdims=True)
    n = n / np.maximum(ln, 1e-12)
    c = np.sum(n * poly, -1) + r * (np.abs(n[..., 0]) + np.abs(n[..., 1]))
    return n, c


def _erode_quads(uv: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    """Erode all projected quads at once (vertex i = meet of offset edges i-1 and i) and
    flag those for which that is valid (no edge vanished or flipped)."""
    n, c = _half_planes(uv, r)
    n0, c0 = np.roll(n, 1, axis=1), np.roll(c, 1, axis=1)
    det = n0[..., 0] * n[..., 1] - n0[..., 1] * n[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        px = (c0 * n[..., 1] - c * n0[..., 1]) / det
        py = (n0[..., 0] * c - n[..., 0] * c0) / det
    q = np.stack([px, py], -1)
    e_old = np.roll(uv, -1, axis=1) - uv
    e_new = np.roll(q, -1, axis=1) - q
    ok = np.all(np.isfinite(q), axis=(1, 2)) & np.all(np.abs(det) > 1e-9, axis=1)
    ok &= np.all(np.sum(e_old * e_new, -1) > 0, axis=1)
    return q, ok


def _erode_poly(poly: np.ndarray, r: float) -> np.ndarray | None:
    """Robust erosion of one convex polygon: clip it by each offset edge (None = empty)."""
    keep = np.linalg.norm(np.roll(poly, -1, axis=0) - poly, axis=1) > 1e-9
    poly = poly[keep]
    if len(poly) < 3:
        return None
    n, c = _half_planes(poly, r)
    out = poly
    for ni, ci in zip(n, c, strict=True):
        d = out @ ni - ci
        nxt = []
        m = len(out)
        for i in range(m):
            j = (i + 1) % m
            if d[i] >= 0:
                nxt.append(out[i])
            if (d[i] >= 0) != (d[j] >= 0):
                nxt.append(out[i] + d[i] / (d[i] - d[j]) * (out[j] - out[i]))
        if len(nxt) < 3:
            return None
        out = np.asarray(nxt)
    return out


def rasterise(
    faces: Faces, cam_T_world: Pose3, vc: VirtualCamera, zbuf: np.ndarray, fid: np.ndarray
) -> None:
    """Z-buffer every front-facing face into ``zbuf`` (1/z) and ``fid`` (face index)."""
    R, t = cam_T_world.R, cam_T_world.t
    X = faces.corners @ R.T + t  # (F, 4, 3)
    nc = faces.normal @ R.T
    d = np.einsum("fi,fi->f", nc, X[:, 0])  # plane n·X = d, d < 0 when facing the camera
    z = X[..., 2]
    keep = (d < -1e-9) & (z.max(axis=1) > NEAR)
    # 1/z = (n_x (u-cx)/fx + n_y (v-cy)/fy + n_z) / d  — affine in (u, v)
    with np.errstate(divide="ignore", invalid="ignore"):
        A = nc[:, 0] / (vc.fx * d)
        B = nc[:, 1] / (vc.fy * d)
        C = (nc[:, 2] - nc[:, 0] * vc.cx / vc.fx - nc[:, 1] * vc.cy / vc.fy) / d
    all_in = z.min(axis=1) > NEAR
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([vc.fx * X[..., 0] / z + vc.cx, vc.fy * X[..., 1] / z + vc.cy], -1)
    lo = uv.min(axis=1)
    hi = uv.max(axis=1)
    onscreen = (hi[:, 0] >= 0) & (lo[:, 0] <= vc.width - 1) & (hi[:, 1] >= 0)
    onscreen &= lo[:, 1] <= vc.height - 1
    er_q, ok_q = _erode_quads(uv, 0.5)
    H, W = zbuf.shape
    # fast path (no near-plane clip, erosion valid): bounds from the eroded quads at once
    fast = keep & all_in & onscreen & ok_q
    with np.errstate(invalid="ignore"):
        qlo = np.floor(np.nan_to_num(er_q.min(axis=1), nan=0.0, posinf=0.0, neginf=0.0))
        qhi = np.ceil(np.nan_to_num(er_q.max(axis=1), nan=0.0, posinf=0.0, neginf=0.0))
    qlo = np.clip(qlo, 0, (W - 1, H - 1)).astype(np.int64)
    qhi = np.clip(qhi, 0, (W - 1, H - 1)).astype(np.int64)
    A32, B32, C32 = A.astype(np.float32), B.astype(np.float32), C.astype(np.float32)
    cols = np.arange(W, dtype=np.float32)
    rows = np.arange(H, dtype=np.float32)
    for f in np.flatnonzero(keep & (~all_in | onscreen)):
        if fast[f]:
            poly = er_q[f]
            x0, y0 = int(qlo[f, 0]), int(qlo[f, 1])
            x1, y1 = int(qhi[f, 0]), int(qhi[f, 1])
        else:
            if all_in[f]:
                poly = uv[f]
            else:
                pc = _clip_near(X[f], NEAR)
                if len(pc) < 3:
                    continue
                poly = np.stack(
                    [vc.fx * pc[:, 0] / pc[:, 2] + vc.cx, vc.fy * pc[:, 1] / pc[:, 2] + vc.cy],
                    -1,
                )
            lo_p, hi_p = poly.min(axis=0), poly.max(axis=0)
            if hi_p[0] < 0 or hi_p[1] < 0 or lo_p[0] > W - 1 or lo_p[1] > H - 1:
                continue
            poly = _erode_poly(poly, 0.5)
            if poly is None:
                continue
            x0 = max(int(math.floor(poly[:, 0].min())), 0)
            x1 = min(int(math.ceil(poly[:, 0].max())), W - 1)
            y0 = max(int(math.floor(poly[:, 1].min())), 0)
            y1 = min(int(math.ceil(poly[:, 1].max())), H - 1)
        if x1 < x0 or y1 < y0:
            continue
        pts = np.round((poly - (x0, y0)) * 16.0)
        pts = np.clip(pts, -(2**26), 2**26).astype(np.int32)  # huge off-screen vertices
        mask = np.zeros((y1 - y0 + 1, x1 - x0 + 1), np.uint8)
        cv2.fillConvexPoly(mask, pts, 1, cv2.LINE_8, 4)
        iz = (A32[f] * cols[x0 : x1 + 1])[None, :] + (B32[f] * rows[y0 : y1 + 1] + C32[f])[:, None]
        zb = zbuf[y0 : y1 + 1, x0 : x1 + 1]
        upd = iz > zb
        upd &= mask.view(bool)
        np.copyto(zb, iz, where=upd)
        np.copyto(fid[y0 : y1 + 1, x0 : x1 + 1], f, where=upd)
