"""A demo session that uses a camera calibration (``camera.calibration``), end to end.

Takes a ``calibration.json`` fitted by ``rlff-capture calibrate`` on the simulated board session
(``configs/sim_calibration.yaml``; ``benchmarks/bench_calibration.py --out DIR`` writes one),
then records a held-out session over the table with the same simulated camera (whose true
optics depart from the metadata model) and ``camera.calibration`` set, and prints:

* RLFF depth error of the table (median |Pz - truth| of the Lambertian RLFFs, per capture and
  overall) decoded with the session's recorded calibration (``rlff-capture decode``) and with
  the metadata H (``--metadata-h``), and their ratio (issue 12 target: at least 5x lower);
* the arm's camera pose as ``check`` and the quality check compare it with SfM: through the
  calibrated camera-in-flange vs the nominal ``arm.tool_offset`` (mm, deg from the true pose).

Run: ``python benchmarks/bench_calibrated_session.py --calibration calibration.json
[--poses 3] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from acquisition.camera_calibration import recorded_camera_pose, session_calibration  # noqa: E402
from acquisition.commands.decode import decode_session  # noqa: E402
from acquisition.config import parse_config  # noqa: E402
from acquisition.session import SessionRuntime, run_session  # noqa: E402
from rlff import extract_rlff  # noqa: E402
from rlff import session as sf  # noqa: E402
from rlff.lightfield import LightField  # noqa: E402
from sim.world.simworld import SimWorld  # noqa: E402

CONFIG = ROOT / "configs" / "sim_calibration.yaml"


def depth_error_m(npz: Path, truth_m: float) -> tuple[float, int]:
    r = extract_rlff(LightField.load_npz(npz))
    r = r[r.lambertian]
    return float(np.median(np.abs(r.pz1 - truth_m))), len(r)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calibration", type=Path, required=True)
    ap.add_argument("--poses", type=int, default=3)
    ap.add_argument("--height-m", type=float, default=0.33, help="camera height over the table")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="bench_calsession_"))
    raw = yaml.safe_load(CONFIG.read_text())
    raw["session"] = {"name": "sim_calibrated_demo", "output_dir": str(out)}
    raw["camera"]["calibration"] = str(args.calibration.resolve())
    raw["trajectory"] = {"type": "linear", "start_m": [0.33, -0.06, args.height_m],
                         "length_m": 0.12, "n_poses": args.poses}
    config = parse_config(raw)
    path = run_session(config, runtime=SessionRuntime(out_dir=out)).path
    contents = sf.read_session(path)
    cal = session_calibration(contents)
    assert cal is not None, "the session did not record camera.calibration"
    decode_session(path, out / "calibrated")
    decode_session(path, out / "metadata", recorded_calibration=False)
    to = SimWorld(config.scene).settings.true_optics
    errs: dict[str, list[float]] = {"calibrated": [], "metadata": []}
    pose_err: dict[str, list[tuple[float, float]]] = {"calibrated": [], "nominal": []}
    print(f"session {path.name}, calibration {cal.session} (RMS {cal.rms_error_px:.3f} px)")
    for rec in contents.good_captures:
        true_pose = to.camera_pose(rec.measured_pose)
        truth = float(true_pose.translation_m[2])  # the table is z = 0, the camera looks down
        row = []
        for kind in errs:
            e, n = depth_error_m(out / kind / f"{Path(rec.attachment).stem}.npz", truth)
            errs[kind].append(e)
            row.append(f"{kind} {1e3 * e:7.1f} mm ({n} RLFF)")
        for kind, pose in (("calibrated", recorded_camera_pose(rec, cal)),
                           ("nominal", rec.measured_pose)):
            dt, dr = pose.distance_to(true_pose)
            pose_err[kind].append((1e3 * dt, float(np.degrees(dr))))
        print(f"  pose {rec.pose_index}: depth {truth:.3f} m; " + ", ".join(row))
    m_cal, m_meta = np.median(errs["calibrated"]), np.median(errs["metadata"])
    print(f"RLFF depth error of the table (median over {len(errs['metadata'])} captures): "
          f"metadata H {1e3 * m_meta:.1f} mm, recorded calibration {1e3 * m_cal:.1f} mm -> "
          f"{m_meta / m_cal:.1f}x lower (target >= 5x)")
    for kind, v in pose_err.items():
        a = np.asarray(v)
        print(f"arm camera pose via the {kind} camera-in-flange: {a[:, 0].mean():.2f} mm, "
              f"{a[:, 1].mean():.3f} deg from the true camera pose")


if __name__ == "__main__":
    main()
