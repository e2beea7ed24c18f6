"""The angular culling in ray_cast must not change a single hit: compare with all pairs."""

import numpy as np

from forksight.sim.laser import laser_model, ray_cast
from forksight.sim.scenarios import random_scenario


def brute_force(scene, origins, dirs, max_range):
    c, s = np.cos(scene.yaws), np.sin(scene.yaws)
    rel = origins[:, None, :] - scene.centers[None]
    o = np.stack(
        [c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1], rel[..., 2]], -1
    )
    d = np.stack(
        [
            c[None] * dirs[:, None, 0] + s[None] * dirs[:, None, 1],
            -s[None] * dirs[:, None, 0] + c[None] * dirs[:, None, 1],
            np.broadcast_to(dirs[:, None, 2], rel.shape[:2]),
        ],
        -1,
    )
    h = scene.sizes[None] / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-h - o) / d, (h - o) / d
    tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
    t = np.where((tmax >= tmin) & (tmax > 1e-6) & (tmin > 1e-6), tmin, np.inf).min(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        tf = np.where(dirs[:, 2] < -1e-9, -origins[:, 2] / dirs[:, 2], np.inf)
    t = np.minimum(t, tf)
    t[t > max_range] = np.inf
    return np.where(np.isfinite(t), t, np.nan)


def test_culled_ray_cast_equals_all_pairs():
    rng = np.random.default_rng(7)
    model = laser_model("sick_s3000")
    for seed in range(4):
        scn = random_scenario(seed)
        wTl = scn.world_T_laser(0.0)
        n = 400
        az = rng.uniform(-1.6, 1.6, n)
        el = rng.normal(0.0, 0.01, n)
        local = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], 1)
        dirs = local @ wTl.R.T
        # origins spread as on a moving vehicle
        origins = wTl.t + np.c_[rng.uniform(-0.05, 0.05, (n, 2)), np.zeros(n)]
        got, _ = ray_cast(scn.scene, origins, dirs, model.max_range)
        ref = brute_force(scn.scene, origins, dirs, model.max_range)
        assert np.isfinite(got).sum() > n // 2
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9, equal_nan=True)
