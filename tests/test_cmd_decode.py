"""``rlff-capture decode``: a simulated session and single LFR files through the real CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from acquisition.cli import main
from acquisition.config import parse_config
from acquisition.session import SessionRuntime, run_session
from drivers.clock import ManualClock
from rlff import session as sf
from rlff.lfio import read_eslf
from rlff.lightfield import LightField
from rlff.lytro.container import read_lfr
from rlff.lytro.container_write import write_lfr
from sim.fakes.camera import FakeCamera
from sim.world.lenslet import LensletCamera, LensletSettings
from tests.conftest import sim_config


def _session(out_dir: Path, **sections: dict) -> Path:
    config = parse_config(sim_config(out_dir, **sections))
    return run_session(config, runtime=SessionRuntime(out_dir=out_dir, clock=ManualClock())).path


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished 4-pose simulated session (tiny 256 x 192 lenslet sensor)."""
    return _session(tmp_path_factory.mktemp("session"))


@pytest.fixture(scope="module")
def files(session: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One capture and the session's caldata tar written out as files."""
    folder = tmp_path_factory.mktemp("files")
    contents = sf.read_session(session)
    name = contents.good_captures[0].attachment
    lfr = folder / Path(name).name
    lfr.write_bytes(contents.attachment(name))
    cal = folder / "caldata.tar"
    cal.write_bytes(contents.attachment(sf.CALIBRATION_ATTACHMENT))
    return {"lfr": lfr, "cal": cal}


def test_session_decodes_every_good_capture_once(session: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "lf"
    assert main(["decode", str(session), "--out", str(out)]) == 0
    contents = sf.read_session(session)
    expected = sorted(f"{Path(c.attachment).stem}.npz" for c in contents.good_captures)
    assert len(expected) == 4 and sorted(p.name for p in out.glob("*.npz")) == expected
    lf = LightField.load_npz(out / expected[0])
    world_cam = LensletCamera(LensletSettings(width_px=256, height_px=192))
    assert lf.data.shape == (*world_cam.lf_shape(), 3) and lf.weight is not None
    assert np.allclose(lf.H, world_cam.lightfield_H(), atol=1e-4)
    centre = lf.data[7, 7]
    assert np.all(np.isfinite(lf.data)) and 0.02 < centre.mean() < 1.2 and centre.std() > 0.01
    assert all((out / f"{Path(n).stem}_preview.png").is_file() for n in expected)
    assert not list(out.glob("*.partial.npz"))
    # second run: nothing re-decoded; a deleted file is the only one redone
    mtimes = {p.name: p.stat().st_mtime_ns for p in out.glob("*.npz")}
    capsys.readouterr()
    assert main(["decode", str(session), "--out", str(out)]) == 0
    assert "decoded 0, skipped 4" in capsys.readouterr().err
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("*.npz")} == mtimes
    (out / expected[1]).unlink()
    assert main(["decode", str(session), "--out", str(out)]) == 0
    assert "decoded 1, skipped 3" in capsys.readouterr().err
    again = LightField.load_npz(out / expected[1])
    assert again.data.shape == lf.data.shape
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("*.npz")
            if p.name != expected[1]} == {k: v for k, v in mtimes.items() if k != expected[1]}


def test_single_lfr_with_views_and_eslf(files: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "one"
    code = main(["decode", str(files["lfr"]), "--calibration", str(files["cal"]),
                 "--out", str(out), "--views", "--eslf"])
    assert code == 0
    stem = files["lfr"].stem
    lf = LightField.load_npz(out / f"{stem}.npz")
    J, I = lf.data.shape[:2]
    assert (out / f"{stem}_preview.png").is_file()
    assert len(list((out / f"{stem}_views").glob("view_*.png"))) == J * I
    eslf = read_eslf(out / f"{stem}.eslf.png", n_views=(J, I))
    assert eslf.data.shape == lf.data.shape
    # the mosaic holds the colour-corrected views: same structure as the data
    corr = np.corrcoef(eslf.data[7, 7].ravel(), lf.data[7, 7].ravel())[0, 1]
    assert corr > 0.9
    assert list(out.glob("lenslet-grids-*.json")), "grid cache written next to the outputs"


def test_lfr_needs_calibration(files: dict[str, Path], tmp_path: Path, capsys) -> None:
    assert main(["decode", str(files["lfr"]), "--out", str(tmp_path)]) == 2
    assert "--calibration" in capsys.readouterr().err


def test_session_without_calibration(tmp_path: Path, monkeypatch, capsys,
                                     files: dict[str, Path]) -> None:
    monkeypatch.setattr(FakeCamera, "calibration_archive", lambda self: None)
    bare = _session(tmp_path / "bare", trajectory={"n_poses": 2})
    assert sf.CALIBRATION_ATTACHMENT not in sf.read_session(bare).attachment_names
    capsys.readouterr()
    assert main(["decode", str(bare), "--out", str(tmp_path / "lf")]) == 2
    err = capsys.readouterr().err
    assert "no calibration" in err and "--calibration" in err
    assert main(["decode", str(bare), "--out", str(tmp_path / "lf"),
                 "--calibration", str(files["cal"])]) == 0
    assert len(list((tmp_path / "lf").glob("pose_*.npz"))) == 2


def test_no_matching_white_image_names_what_is_needed(files: dict[str, Path], tmp_path: Path,
                                                      capsys) -> None:
    other = tmp_path / "other.tar"
    cam = LensletCamera(LensletSettings(width_px=256, height_px=192))
    other.write_bytes(cam.calibration_archive([(0, 0), (600, 500)], serial="CAM_B"))
    code = main(["decode", str(files["lfr"]), "--calibration", str(other),
                 "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2
    assert "SIM0000001" in err and "zoom step 0" in err and "focus step 0" in err
    assert "CAM_B" in err and "zoom 600" in err


def test_wrong_image_size_and_packing(files: dict[str, Path], tmp_path: Path, capsys) -> None:
    small = tmp_path / "small.tar"
    small.write_bytes(LensletCamera(LensletSettings(width_px=320, height_px=224))
                      .calibration_archive([(0, 0)]))
    assert main(["decode", str(files["lfr"]), "--calibration", str(small),
                 "--out", str(tmp_path / "a")]) == 2
    assert "256 x 192" in capsys.readouterr().err
    f = read_lfr(files["lfr"])
    md = json.loads(json.dumps(f.frame_metadata()))
    md["image"]["pixelPacking"]["bitsPerPixel"] = 8
    bad = tmp_path / "bad.LFR"
    bad.write_bytes(write_lfr(f.raw_image(), md, f.private_metadata()))
    assert main(["decode", str(bad), "--calibration", str(files["cal"]),
                 "--out", str(tmp_path / "b")]) == 2
    assert "8" in capsys.readouterr().err


def test_missing_files_exit_4(files: dict[str, Path], tmp_path: Path) -> None:
    assert main(["decode", str(tmp_path / "nope.LFR"), "--out", str(tmp_path)]) == 4
    assert main(["decode", str(files["lfr"]), "--calibration", str(tmp_path / "none.tar"),
                 "--out", str(tmp_path)]) == 4


def test_decode_with_a_camera_calibration_file(files: dict[str, Path], tmp_path: Path) -> None:
    from rlff.calib.result import CalibrationResult

    plain = tmp_path / "plain"
    assert main(["decode", str(files["lfr"]), "--calibration", str(files["cal"]),
                 "--out", str(plain), "--no-h-check"]) == 0
    lf = LightField.load_npz(plain / f"{files['lfr'].stem}.npz")
    H = lf.H.copy()
    H[2:4] *= 1.01  # a calibrated H differs from the metadata model's
    cal = CalibrationResult(H=H, D_m=lf.D, distortion=np.array([0.05, 0.0]),
                            camera_in_flange=None, rms_ray_error_mm=0.0, rms_error_px=0.0,
                            corners_used=0).write(tmp_path / "cal.json")
    out = tmp_path / "calibrated"
    assert main(["decode", str(files["lfr"]), "--calibration", str(files["cal"]),
                 "--out", str(out), "--camera-calibration", str(cal)]) == 0
    back = LightField.load_npz(out / f"{files['lfr'].stem}.npz")
    assert np.allclose(back.H, H) and not np.allclose(back.data, lf.data)
