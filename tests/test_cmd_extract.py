"""``rlff-capture extract``: features from a decoded .npz and from a raw LFR."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import tests.rlff_synth as rs
from acquisition.cli import main
from rlff.features import RLFFSet
from sim.world.lenslet import LensletSettings
from sim.world.scene import SceneSettings
from sim.world.simworld import SimWorld


@pytest.fixture(scope="module")
def lf_npz(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Analytic toric-lens light field (13 x 13 views, 96 x 96 px) saved like `decode` does."""
    lf = rs.standard_scene().render(rs.make_h(13, 96, 96), 13, 96, 96)
    return lf.save_npz(tmp_path_factory.mktemp("lf") / "scene.npz")


def test_extract_from_npz_writes_features_and_overlay(lf_npz: Path, tmp_path: Path,
                                                      capsys) -> None:
    out = tmp_path / "feat" / "features.npz"
    assert main(["extract", str(lf_npz), "--out", str(out)]) == 0
    feats = RLFFSet.load_npz(out)
    assert len(feats) > 20
    assert 0 < int(feats.refracted.sum()) < len(feats)  # the scene has lenses and background
    lam = ~feats.refracted
    assert abs(float(np.median(feats.pz1[lam])) - 0.5) < 0.05  # background plane at 0.5 m
    png = tmp_path / "feat" / "features_overlay.png"
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"{len(feats)} features" in capsys.readouterr().err


def test_extract_from_lfr_decodes_with_calibration(tmp_path: Path) -> None:
    settings = SceneSettings(lenslet=LensletSettings(width_px=640, height_px=448))
    world = SimWorld(settings)
    lfr = tmp_path / "IMG_0001.LFR"
    lfr.write_bytes(world.capture_lfr(settings.nominal_camera.to_pose()))
    cal = tmp_path / "caldata.tar"
    cal.write_bytes(world.calibration_archive())
    out, overlay = tmp_path / "f.npz", tmp_path / "o.png"
    assert main(["extract", str(lfr), "--calibration", str(cal), "--out", str(out),
                 "--overlay", str(overlay)]) == 0
    feats = RLFFSet.load_npz(out)
    assert overlay.is_file()
    assert np.all(np.isfinite(feats.k)) and np.all(feats.k < 47) and np.all(feats.l < 35)


def test_extract_errors(lf_npz: Path, tmp_path: Path, capsys) -> None:
    lfr = tmp_path / "x.LFR"
    lfr.write_bytes(b"\x89LFP\r\n\x1a\n" + bytes(64))
    assert main(["extract", str(lfr), "--out", str(tmp_path / "f.npz")]) == 2
    assert "--calibration" in capsys.readouterr().err
    assert main(["extract", str(tmp_path / "none.npz"), "--out", str(tmp_path / "f")]) == 4
    with pytest.raises(SystemExit) as exc:  # argparse rejects an unknown mode
        main(["extract", str(lf_npz), "--out", str(tmp_path / "f"), "--mode", "bogus"])
    assert exc.value.code == 2


def test_extract_checks_h_and_corrects_a_flipped_view_grid(lf_npz: Path, tmp_path: Path,
                                                           capsys) -> None:
    from rlff.lightfield import LightField

    lf = LightField.load_npz(lf_npz)
    flipped = LightField(np.ascontiguousarray(lf.data[::-1, ::-1]), lf.H, lf.D)
    path = flipped.save_npz(tmp_path / "flipped.npz")
    out = tmp_path / "f.npz"
    assert main(["extract", str(path), "--out", str(out), "--h-check", "warn"]) == 0
    err = capsys.readouterr().err
    assert "warning (H check)" in err and "front of the camera" in err
    assert np.median(RLFFSet.load_npz(out).pz1) < 0  # left as it was: depths behind the camera
    assert main(["extract", str(path), "--out", str(out)]) == 0
    assert "extracted again with the corrected H" in capsys.readouterr().err
    feats = RLFFSet.load_npz(out)
    assert abs(float(np.median(feats.pz1[~feats.refracted])) - 0.5) < 0.05
    assert main(["extract", str(lf_npz), "--out", str(out)]) == 0
    assert "H check" not in capsys.readouterr().err  # a right H: no warning


def test_extract_with_a_camera_calibration_file(lf_npz: Path, tmp_path: Path) -> None:
    from rlff.calib.result import CalibrationResult
    from rlff.lightfield import LightField

    lf = LightField.load_npz(lf_npz)
    cal = CalibrationResult(H=lf.H, D_m=lf.D, distortion=np.zeros(2), camera_in_flange=None,
                            rms_ray_error_mm=0.0, rms_error_px=0.0, corners_used=0)
    path = cal.write(tmp_path / "cal.json")
    out = tmp_path / "f.npz"
    assert main(["extract", str(lf_npz), "--out", str(out), "--camera-calibration",
                 str(path)]) == 0
    assert len(RLFFSet.load_npz(out)) > 20
    (tmp_path / "bad.json").write_text("{}")
    assert main(["extract", str(lf_npz), "--out", str(out), "--camera-calibration",
                 str(tmp_path / "bad.json")]) == 2
