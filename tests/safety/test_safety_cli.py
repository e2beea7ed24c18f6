"""`forksight safety region` and `forksight decide`: output and bad input → exit 2."""

from __future__ import annotations

import json

import pytest

from calibration.file import default_calibration, save_calibration
from forksight.cli.main import main


@pytest.fixture
def cal_file(tmp_path):
    p = tmp_path / "cal.yaml"
    save_calibration(default_calibration(), p)
    return p


def _run(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    out = capsys.readouterr()
    return exc.value.code, out.out, out.err


def test_region_json_and_plot(cal_file, tmp_path, capsys):
    png = tmp_path / "region.png"
    code, out, err = _run(
        ["safety", "region", "--calibration", str(cal_file), "--plot", str(png), "--no-3d"], capsys
    )
    assert code in (0, None), err
    data = json.loads(out)
    assert 0.0 < data["p_safe"] < 1.0 and data["k"] > 0
    assert -0.01 < data["area_error_eq_6_2"] <= 0.0
    assert png.stat().st_size > 10_000


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--calibration", "{missing}"], "cannot read calibration"),
        (["--calibration", "{cal}", "--id-sigma", "1,2"], "id-sigma"),
        (["--calibration", "{cal}", "--distance", "-3"], "distance"),
        (["--calibration", "{cal}", "--plot", "{tmp}/no/such/dir/x.png"], "does not exist"),
    ],
)
def test_region_bad_input_exits_2(cal_file, tmp_path, capsys, args, needle):
    args = [a.format(missing=tmp_path / "nope.yaml", cal=cal_file, tmp=tmp_path) for a in args]
    code, out, err = _run(["safety", "region", *args], capsys)
    assert code == 2
    assert needle in err and "Traceback" not in err and err.count("\n") == 1


def test_decide_bad_input_exits_2(cal_file, tmp_path, capsys):
    img = tmp_path / "i.png"
    img.write_bytes(b"not a png")
    code, _, err = _run(
        [
            "decide",
            "--scan",
            str(tmp_path / "none.json"),
            "--image",
            str(img),
            "--calibration",
            str(cal_file),
        ],
        capsys,
    )
    assert code == 2 and "none.json" in err
    scan = tmp_path / "s.json"
    scan.write_text('{"ranges": [1, 2]')
    code, _, err = _run(
        ["decide", "--scan", str(scan), "--image", str(img), "--calibration", str(cal_file)], capsys
    )
    assert code == 2 and "s.json" in err
    code, _, err = _run(
        [
            "decide",
            "--scan",
            str(scan),
            "--image",
            str(img),
            "--calibration",
            str(cal_file),
            "--target",
            "a,b",
        ],
        capsys,
    )
    assert code == 2 and "target" in err


def test_decide_end_to_end_with_a_stub_camera(cal_file, tmp_path, capsys, monkeypatch):
    """The real laser identifier and fusion on a simulated scan; the camera model is replaced
    by a stub that sees nothing, so the pallet cannot be confirmed: the decision must not
    be PICK and must name its inputs."""
    import numpy as np

    from forksight.formats import write_image, write_scan
    from forksight.geometry import Pose2
    from forksight.sim.laser import laser_model, simulate_scan
    from forksight.sim.rig import Rig
    from forksight.sim.scene import PalletInstance, Scene

    camera = pytest.importorskip("services.camera.identifier")
    pytest.importorskip("services.fusion.fuse")
    pytest.importorskip("services.laser.identifier")

    class Stub:
        def identify(self, image_bgr, image_id=None, **kw):
            return []

    monkeypatch.setattr(camera.CameraIdentifier, "load", classmethod(lambda cls, *a, **k: Stub()))
    rng = np.random.default_rng(0)
    scene = Scene()
    scene.add_pallet(PalletInstance("p1", Pose2(3.05, 0.0, 0.0)), rng)
    rig = Rig()
    scans = [
        simulate_scan(
            scene,
            rig.world_T_laser(Pose2()),
            laser_model("sick_s3000"),
            rng,
            t_ns=1_000_000_000 + i,
        )
        for i in range(3)
    ]
    paths = []
    for i, s in enumerate(scans):
        paths += ["--scan", str(tmp_path / f"s{i}.json")]
        write_scan(s, tmp_path / f"s{i}.json")
    write_image(np.zeros((768, 1024, 3), np.uint8), tmp_path / "img.png")
    code, out, err = _run(
        ["decide", *paths, "--image", str(tmp_path / "img.png"), "--calibration", str(cal_file)],
        capsys,
    )
    assert code in (0, None), err
    d = json.loads(out)
    assert d["decision"] in ("REJECT", "NO_PALLET")
    kinds = {i["kind"] for i in d["inputs"]}
    assert {"pick_request", "scan", "image"} <= kinds
    if d["decision"] == "REJECT":  # laser found it, camera did not confirm
        assert d["flags"]["pallet"] and not d["flags"]["confirmed"]
