"""Admissible region (eq. 6.1–6.2) against brute-force exact geometry (Fig. 6.10)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from forksight.profiles import fork_profile, pallet_profile
from services.safety.montecarlo import entry_collides, start_from_errors
from services.safety.region import AdmissibleRegion, polygon_area

PAL, FORK = pallet_profile("epal"), fork_profile("default")


@pytest.fixture(scope="module")
def region():
    return AdmissibleRegion(PAL, FORK, 1.25)


def test_zero_angle_margins_come_from_the_profiles(region):
    """At θ = 0 the y interval is the smallest tine-to-block gap on each side."""
    gaps_up, gaps_lo = [], []
    for c in FORK.tine_centers_y():
        lo, hi = min(PAL.openings(), key=lambda o, c=c: abs(0.5 * (o[0] + o[1]) - c))
        gaps_up.append(hi - (c + FORK.tine_width / 2))
        gaps_lo.append(lo - (c - FORK.tine_width / 2))
    lo, up = region.y_bounds(np.array([0.0]))
    assert up[0] == pytest.approx(min(gaps_up), abs=1e-12)
    assert lo[0] == pytest.approx(max(gaps_lo), abs=1e-12)


def test_exact_region_never_admits_a_colliding_entry(region):
    rng = np.random.default_rng(0)
    n = 30000
    e = np.column_stack(
        [rng.uniform(-0.1, 0.06, n), rng.uniform(-0.2, 0.2, n), rng.uniform(-0.1, 0.1, n)]
    )
    hit = entry_collides(start_from_errors(e, 1.25), PAL, FORK, 1.25)
    ok = region.contains(e[:, 0], e[:, 1], e[:, 2])
    assert not np.any(ok & hit), e[ok & hit][:3]
    assert np.mean(ok == ~hit) > 0.98  # and it is not trivially conservative
    assert 0.05 < ok.mean() < 0.5


def test_polygon_lies_inside_region_and_area_error_small(region):
    P = region.polygon()
    assert len(P) >= 4
    # vertices and edge points are admissible (up to 1e-9 of the boundary)
    t = np.linspace(0, 1, 25)[:, None]
    pts = np.vstack([P[i] + t * (P[(i + 1) % len(P)] - P[i]) for i in range(len(P))])
    shrunk = pts * (1 - 1e-9)
    assert region.contains(0.0, shrunk[:, 0], shrunk[:, 1]).all()
    err = region.area_error()  # eq. 6.2
    assert -0.01 < err <= 0.0
    assert polygon_area(P) == pytest.approx(region.exact_area(), rel=0.01)


def test_wider_tines_shrink_the_region_and_too_wide_is_infeasible():
    a = AdmissibleRegion(PAL, FORK, 1.25).exact_area()
    b = AdmissibleRegion(PAL, replace(FORK, tine_width=0.16), 1.25).exact_area()
    assert 0 < b < a
    r = AdmissibleRegion(PAL, replace(FORK, tine_width=0.25), 1.25)
    assert not r.feasible and len(r.polygon()) == 0


def test_longitudinal_error_changes_the_region_little(region):
    """Thesis Fig. 6.9: ±5 cm of x error barely changes the (y, θ) area."""
    a0 = region.exact_area([0.0])
    a_band = region.exact_area([-0.04, 0.0, 0.04])
    assert 0.85 * a0 < a_band <= a0
    assert region.volume() > 0
