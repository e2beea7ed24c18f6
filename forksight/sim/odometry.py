"""Differential-drive odometry from wheel encoders, with the covariance of thesis eq. 4.1–4.4.

Why: the vehicle–laser calibration (thesis §4.3) weights each stop of the vehicle by how
uncertain its odometric pose is, and the uncertainty grows along the path (drift). The
kinematic parameters w = [R_R, R_L, b] are *constant* unknown biases, so their effect on
successive poses is correlated; we propagate the augmented state [x, y, δ, R_R, R_L, b],
which is eq. 4.4 with its cross terms (J_Φ S_w I_kᵀ) carried exactly: the off-diagonal block
of the augmented covariance is the accumulated sensitivity I_k = ∂X_k/∂w times C_w.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from forksight.geometry import Pose2, wrap_angle

STATE = 3  # x, y, δ
PARAMS = 3  # R_R, R_L, b


@dataclass(frozen=True)
class OdometryModel:
    """Nominal kinematic parameters (thesis Table 4.4) and their uncertainty.

    ``sigma_eps`` = σ of the model noise ε_k of eq. 4.2, relative to the increment modulus,
    per odometry sample: [along-track, cross-track, heading] in the vehicle frame.
    """

    R_R: float = 0.0977
    R_L: float = 0.0977
    b: float = 0.333
    ticks_per_rev: int = 76600
    # after the kinematic-parameter fit of Table 4.4 (the raw ±5 mm would drift metres)
    sigma_R: float = 0.00005
    sigma_b: float = 0.0005
    sigma_eps: tuple[float, float, float] = (0.02, 0.02, 0.02)
    sigma_heading0: float = 0.0  # eq. 4.3 lists δ among the uncertain variables
    rate_hz: float = 50.0

    @property
    def params(self) -> np.ndarray:
        return np.array([self.R_R, self.R_L, self.b])

    @property
    def params_cov(self) -> np.ndarray:
        return np.diag([self.sigma_R**2, self.sigma_R**2, self.sigma_b**2])

    def increment(
        self, n_r: np.ndarray, n_l: np.ndarray, delta: np.ndarray, w: np.ndarray | None = None
    ) -> np.ndarray:
        """Φ of eq. 4.1: pose increments (…, 3) for tick increments at heading δ_k."""
        rr, rl, b = self.params if w is None else np.asarray(w, dtype=float)
        n0 = float(self.ticks_per_rev)
        ds = np.pi * (n_r * rr + n_l * rl) / n0  # eq. 4.1
        dd = 2.0 * np.pi * (n_r * rr - n_l * rl) / (n0 * b)  # eq. 4.1
        return np.stack([ds * np.cos(delta), ds * np.sin(delta), dd], axis=-1)

    def increment_jacobians(
        self, n_r: float, n_l: float, delta: float, w: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """∂Φ/∂X (3×3, only the δ column is non-zero) and ∂Φ/∂w (3×3) of eq. 4.1."""
        rr, rl, b = self.params if w is None else np.asarray(w, dtype=float)
        n0 = float(self.ticks_per_rev)
        ds = np.pi * (n_r * rr + n_l * rl) / n0
        c, s = np.cos(delta), np.sin(delta)
        jx = np.zeros((3, 3))
        jx[0, 2] = -ds * s
        jx[1, 2] = ds * c
        k = np.pi / n0
        dd = 2.0 * k * (n_r * rr - n_l * rl) / b
        jw = np.array(
            [
                [k * n_r * c, k * n_l * c, 0.0],
                [k * n_r * s, k * n_l * s, 0.0],
                [2 * k * n_r / b, -2 * k * n_l / b, -dd / b],
            ]
        )
        return jx, jw

    def noise_cov(self, phi: np.ndarray, delta: float) -> np.ndarray:
        """|Φ_k|² C_ε of eq. 4.4, with ε expressed in the vehicle frame and rotated to the world."""
        ds = float(np.hypot(phi[0], phi[1]))
        sl, sc, sh = self.sigma_eps
        c, s = np.cos(delta), np.sin(delta)
        rot = np.array([[c, -s], [s, c]])
        q = np.zeros((3, 3))
        q[:2, :2] = rot @ np.diag([(sl * ds) ** 2, (sc * ds) ** 2]) @ rot.T
        q[2, 2] = (sh * abs(phi[2])) ** 2
        return q

    def tick_cov(self, delta: float) -> np.ndarray:
        """Encoder quantisation: each increment is off by the difference of two uniform
        rounding errors (variance 1/6 tick² per wheel), mapped through ∂Φ/∂(n_R, n_L)."""
        rr, rl, b = self.params
        k = np.pi / float(self.ticks_per_rev)
        c, s = np.cos(delta), np.sin(delta)
        jn = np.array(
            [[k * rr * c, k * rl * c], [k * rr * s, k * rl * s], [2 * k * rr / b, -2 * k * rl / b]]
        )
        return jn @ jn.T / 6.0

    def integrate(
        self,
        ticks_r: np.ndarray,
        ticks_l: np.ndarray,
        start: Pose2 | None = None,
        keep: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Odometric poses (T+1, 3) and their 3×3 covariances (T+1, 3, 3) from tick increments.

        ``keep`` (indices into 0..T): also return the joint covariance of those poses as a
        third value, (m·3, m·3), needed because drift correlates the stops.
        """
        out = self.integrate_joint(ticks_r, ticks_l, start, keep)
        return (out[0], out[1]) if keep is None else out  # type: ignore[return-value]

    def integrate_joint(
        self,
        ticks_r: np.ndarray,
        ticks_l: np.ndarray,
        start: Pose2 | None = None,
        keep: np.ndarray | None = None,
    ) -> tuple[np.ndarray, ...]:
        """:meth:`integrate`, always returning the joint covariance when ``keep`` is given."""
        tr = np.asarray(ticks_r, dtype=float).ravel()
        tl = np.asarray(ticks_l, dtype=float).ravel()
        if tr.shape != tl.shape:
            raise ValueError("ticks_r and ticks_l must have the same length")
        n = tr.size
        x = (start or Pose2()).as_array().astype(float)
        poses = np.empty((n + 1, 3))
        covs = np.empty((n + 1, 3, 3))
        poses[0] = x
        P = np.zeros((6, 6))
        P[2, 2] = self.sigma_heading0**2
        P[3:, 3:] = self.params_cov
        covs[0] = P[:3, :3]
        keep_idx = [] if keep is None else [int(k) for k in keep]
        targets = set(keep_idx)
        snap_P: dict[int, np.ndarray] = {}
        snap_T: dict[int, np.ndarray] = {}  # T_k = F_{k-1} … F_0, transition from the start
        T = np.eye(6)
        if 0 in targets:
            snap_P[0], snap_T[0] = P.copy(), T.copy()
        F = np.eye(6)
        Q = np.zeros((6, 6))
        for k in range(n):
            phi = self.increment(tr[k], tl[k], x[2])
            jx, jw = self.increment_jacobians(tr[k], tl[k], x[2])
            F[:3, :3] = np.eye(3) + jx
            F[:3, 3:] = jw
            Q[:3, :3] = self.noise_cov(phi, x[2]) + self.tick_cov(x[2])
            P = F @ P @ F.T + Q  # eq. 4.4 on the augmented state
            x = x + phi  # eq. 4.1 / 4.2 (mean)
            x[2] = wrap_angle(x[2])
            poses[k + 1] = x
            covs[k + 1] = 0.5 * (P[:3, :3] + P[:3, :3].T)
            if keep is not None:
                T = F @ T
                if (k + 1) in targets:
                    snap_P[k + 1], snap_T[k + 1] = P.copy(), T.copy()
        if keep is None:
            return poses, covs
        m = len(keep_idx)
        joint = np.zeros((3 * m, 3 * m))
        for a, ka in enumerate(keep_idx):
            for c, kc in enumerate(keep_idx):
                i, j = min(ka, kc), max(ka, kc)
                # Cov(aug_j, aug_i) = F_{j←i} P_i with F_{j←i} = T_j T_i⁻¹
                cji = snap_T[j] @ np.linalg.solve(snap_T[i], snap_P[i])
                blk = cji[:3, :3] if kc >= ka else cji[:3, :3].T
                joint[3 * c : 3 * c + 3, 3 * a : 3 * a + 3] = blk
        return poses, covs, 0.5 * (joint + joint.T)


@dataclass
class Drive:
    """Result of :func:`simulate_drive` (all poses world_T_vehicle, one row per odometry sample)."""

    true_poses: np.ndarray  # (T+1, 3)
    odom_poses: np.ndarray  # (T+1, 3)
    covs: np.ndarray  # (T+1, 3, 3)
    ticks: np.ndarray  # (T, 2) integer tick increments [right, left]
    stop_index: np.ndarray  # sample index of each stop
    true_params: np.ndarray  # [R_R, R_L, b] of the real vehicle
    model: OdometryModel = field(default_factory=OdometryModel)


def _plan_wheel_angles(
    model: OdometryModel, path: list[Pose2], v: float, w: float, dwell: int
) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Wheel-angle increments (rad) per sample that drive the nominal vehicle through ``path``:
    turn on the spot towards the next stop, drive straight, turn to its heading, dwell."""
    dt = 1.0 / model.rate_hz
    rr, rl, b = model.params
    seg_r: list[np.ndarray] = []
    seg_l: list[np.ndarray] = []
    stops = [0]
    count = 0
    cur = path[0]
    for tgt in path[1:]:
        dx, dy = tgt.x - cur.x, tgt.y - cur.y
        dist = float(np.hypot(dx, dy))
        moves: list[tuple[str, float]] = []
        head = cur.theta
        if dist > 1e-6:
            h = float(np.arctan2(dy, dx))
            moves.append(("turn", float(wrap_angle(h - head))))
            moves.append(("line", dist))
            head = h
        moves.append(("turn", float(wrap_angle(tgt.theta - head))))
        for kind, amount in moves:
            if abs(amount) < 1e-9:
                continue
            rate = v if kind == "line" else w
            steps = max(1, int(np.ceil(abs(amount) / (rate * dt))))
            per = amount / steps
            if kind == "line":
                ar = np.full(steps, per / rr)
                al = np.full(steps, per / rl)
            else:
                ar = np.full(steps, per * b / 2 / rr)
                al = np.full(steps, -per * b / 2 / rl)
            seg_r.append(ar)
            seg_l.append(al)
            count += steps
        seg_r.append(np.zeros(dwell))
        seg_l.append(np.zeros(dwell))
        count += dwell
        stops.append(count)
        cur = tgt
    return np.concatenate(seg_r), np.concatenate(seg_l), stops


def simulate_drive(
    path: list[Pose2],
    rng: np.random.Generator,
    model: OdometryModel | None = None,
    v: float = 0.4,
    w: float = 0.5,
    dwell: int = 5,
) -> Drive:
    """Drive a vehicle through the stops of ``path`` (first = start).

    The real vehicle's wheel radii and baseline are drawn from the model's uncertainty; the
    wheels slip by ε_k (eq. 4.2); the encoders count integer ticks. Odometry integrates the
    ticks with the *nominal* parameters, so its error is what eq. 4.4 predicts.
    """
    model = model or OdometryModel()
    true_w = model.params + rng.normal(0.0, 1.0, 3) * np.sqrt(np.diag(model.params_cov))
    ang_r, ang_l, stops = _plan_wheel_angles(model, path, v, w, dwell)
    n0 = model.ticks_per_rev
    cum_r = np.concatenate([[0.0], np.cumsum(ang_r)]) * n0 / (2 * np.pi)
    cum_l = np.concatenate([[0.0], np.cumsum(ang_l)]) * n0 / (2 * np.pi)
    ticks = np.stack([np.diff(np.floor(cum_r)), np.diff(np.floor(cum_l))], axis=1).astype(np.int64)
    # truth: continuous wheel rotation with the true parameters plus slip (eq. 4.1–4.2)
    n = ang_r.size
    true = np.empty((n + 1, 3))
    x = path[0].as_array().astype(float)
    true[0] = x
    real_r = ang_r * n0 / (2 * np.pi)
    real_l = ang_l * n0 / (2 * np.pi)
    eps = rng.normal(0.0, 1.0, (n, 3)) * np.asarray(model.sigma_eps)
    for k in range(n):
        phi = model.increment(real_r[k], real_l[k], x[2], true_w)
        ds = np.hypot(phi[0], phi[1])
        c, s = np.cos(x[2]), np.sin(x[2])
        el, ec = eps[k, 0] * ds, eps[k, 1] * ds  # slip in the vehicle frame (eq. 4.2)
        x = x + phi + np.array([c * el - s * ec, s * el + c * ec, eps[k, 2] * abs(phi[2])])
        x[2] = wrap_angle(x[2])
        true[k + 1] = x
    odom, covs = model.integrate(ticks[:, 0], ticks[:, 1], start=path[0])
    return Drive(true, odom, covs, ticks, np.asarray(stops), true_w, model)
