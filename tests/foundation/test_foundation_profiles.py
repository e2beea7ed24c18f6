"""Pallet/fork profiles: EPAL figures from the thesis (§3.3.1, §6.2) and table validation."""

from __future__ import annotations

import numpy as np
import pytest

from forksight.errors import InputError
from forksight.profiles import fork_profile, pallet_profile, pallet_profiles


def test_epal_face_figures():
    p = pallet_profile("epal")
    assert (p.width, p.depth, p.height) == pytest.approx((0.8, 1.2, 0.144))
    assert p.block_spacing == pytest.approx(0.350)
    assert p.centre_block_width == pytest.approx(0.145)
    assert p.column_widths[0] == pytest.approx(0.100) and p.column_widths[2] == pytest.approx(0.100)
    widths = [hi - lo for lo, hi in p.openings()]
    np.testing.assert_allclose(widths, [0.2275, 0.2275], atol=1e-9)
    # the face spans exactly the pallet width
    segs = p.front_face_segments()
    assert segs[0, 0, 1] == pytest.approx(-0.4) and segs[-1, 1, 1] == pytest.approx(0.4)
    np.testing.assert_allclose(segs[:, :, 0], 0.0)  # face at x = 0 in the pallet frame
    z0, z1 = p.block_z
    assert 0.0 < z0 < 0.06 < z1  # the default scan plane (6 cm) cuts the blocks
    assert p.tolerance.block_width == pytest.approx(0.01)
    assert p.tolerance.block_depth == pytest.approx(0.02)


def test_profile_boxes_consistent_with_footprints():
    p = pallet_profile("epal")
    boxes = p.boxes()
    blocks = [b for b in boxes if b.kind == "block"]
    assert len(blocks) == len(p.row_centers_x) * len(p.column_centers_y) == 9
    fp = p.block_footprints()
    for b, r in zip(blocks, fp, strict=True):
        assert b.center[0] - b.size[0] / 2 == pytest.approx(r[0])
        assert b.center[1] + b.size[1] / 2 == pytest.approx(r[3])
    top = max(b.center[2] + b.size[2] / 2 for b in boxes)
    assert top == pytest.approx(p.height)


def test_second_profile_and_forks():
    assert {"epal", "epal2"} <= set(pallet_profiles())
    e2 = pallet_profile("epal2")
    assert e2.width == pytest.approx(1.0)
    assert all(hi > lo for lo, hi in e2.openings())
    f = fork_profile("default")
    assert f.tine_length == pytest.approx(1.15) and f.interaxis == pytest.approx(0.373)
    lo, hi = f.tine_centers_y()
    assert hi - lo == pytest.approx(f.interaxis)
    # the tines fit the EPAL openings (thesis §6.2): tine edges inside the openings
    (a0, a1), (b0, b1) = pallet_profile("epal").openings()
    assert a0 < lo - f.tine_width / 2 and lo + f.tine_width / 2 < a1
    assert b0 < hi - f.tine_width / 2 and hi + f.tine_width / 2 < b1


def test_unknown_and_malformed_profiles(tmp_path):
    with pytest.raises(InputError, match="unknown pallet profile"):
        pallet_profile("nope")
    with pytest.raises(InputError, match="unknown fork profile"):
        fork_profile("nope")
    bad = tmp_path / "pallets.yaml"
    bad.write_text("x:\n  description: d\n  width: 0.8\n")
    with pytest.raises(InputError, match="misses field"):
        pallet_profiles(bad)
    bad.write_text("[1, 2")
    with pytest.raises(InputError, match="cannot read"):
        pallet_profiles(bad)
