"""``rlff-capture calibrate SESSION.mcap [--out calibration.json]``: camera calibration.

Reads a session recorded with ``trajectory.type: calibration`` (the board is described by
``trajectory.board``), decodes every good capture with the session's white images, finds the
ChArUco corners in every sub-aperture view (lenslet-edge views left out:
:func:`rlff.calib.corners.lightfield_corners`), fits H (the non-gauge entries), radial
distortion (k2 only when the corners reach the view's corners) and the board poses on ray
reprojection error (:func:`rlff.calib.lf_fit.fit_intrinsics`),
then the camera-in-flange from the recorded flange poses (:func:`rlff.calib.hand_eye.hand_eye`).
Writes ``calibration.json`` (:mod:`rlff.calib.result`) and ``<out stem>_residuals.png``. A
capture where the board is not found is skipped and listed.

Errors (one message, no traceback): not a calibration session, no white images, no board
found, too few captures, degenerate poses -> exit 2; unreadable session -> exit 4.
"""

from __future__ import annotations

import argparse
import datetime as dt
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml
from rich.console import Console

from acquisition.trajectory import CalibrationBoard
from rlff.calib.corners import lightfield_corners
from rlff.calib.hand_eye import hand_eye
from rlff.calib.lf_fit import (
    CalibrationFitError,
    CornerObservations,
    IntrinsicFit,
    fit_intrinsics,
    gauge_fixed_H,
    init_board_poses,
)
from rlff.calib.result import CalibrationResult
from rlff.geometry import Pose
from rlff.lytro.calibration import CalibrationStore
from rlff.lytro.container import read_lfr
from rlff.lytro.decode import decode_lfr, frame_info
from rlff.session import CALIBRATION_ATTACHMENT, read_session

COMMAND = "calibrate"
MIN_CORNERS_PER_CAPTURE = 12

console = Console(stderr=True, soft_wrap=True)


class CalibrateError(ValueError):
    """The session cannot give a calibration (the message says why and what to do)."""


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``calibrate`` subparser to the CLI's subparsers object."""
    p = sub.add_parser("calibrate", help="calibrate the light-field camera and its "
                       "camera-in-flange from a board session",
                       description="Fit H, distortion and the camera-in-flange from a session "
                       "recorded with trajectory.type: calibration.")
    p.add_argument("session", type=Path, help="SESSION.mcap")
    p.add_argument("--out", type=Path, help="calibration JSON (default "
                   "<session stem>_calibration.json beside the session)")
    p.add_argument("--min-captures", type=int, default=6,
                   help="captures showing the board needed (default 6)")
    return p


def _board(contents) -> CalibrationBoard:
    cfg = yaml.safe_load(contents.session.get("config_yaml", "") or "{}") or {}
    traj = cfg.get("trajectory", {}) or {}
    if traj.get("type") != "calibration":
        raise CalibrateError(f"{contents.path} was recorded with trajectory.type "
                             f"{traj.get('type')!r}, not a calibration session (record one "
                             "with trajectory.type: calibration)")
    return CalibrationBoard.model_validate(traj.get("board", {}))


@dataclass
class SessionCalibration:
    """What :func:`calibrate_session` found: the result, the fit, the corners, the names of
    the captures used and their recorded (TCP) poses."""

    result: CalibrationResult
    fit: IntrinsicFit
    obs: CornerObservations
    captures: list[str]
    measured_poses: list[Pose | None]


def run(args: argparse.Namespace) -> int:
    """Run ``calibrate``; returns 0 (errors are raised, typed)."""
    path = Path(args.session)
    if not path.is_file():
        raise FileNotFoundError(f"session not found: {path}")
    cal = calibrate_session(path, args.min_captures)
    result, fit, obs = cal.result, cal.fit, cal.obs
    he_rms = result.hand_eye_rms_mm
    out = Path(args.out) if args.out else path.with_name(f"{path.stem}_calibration.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    result.write(out)
    png = _residual_png(fit, obs, out.with_name(f"{out.stem}_residuals.png"))
    if not fit.converged:
        console.print(f"[yellow]warning[/]: the fit stopped after {fit.iterations} iterations "
                      "before converging; check the residual plot")
    console.print(f"calibrated from {len(cal.captures)} captures, {result.corners_used} "
                  f"corners: RMS ray error {result.rms_ray_error_mm:.4f} mm "
                  f"({result.rms_error_px:.3f} px)"
                  + (f", hand-eye RMS {he_rms:.4f} mm" if he_rms is not None else "")
                  + ("" if fit.k2_fitted else "; k2 held at 0 (no corners near the view's "
                     "corners: tilt / aim the board there to fit it)")
                  + f" -> [bold]{out}[/], {png}")
    return 0


def calibrate_session(path: Path, min_captures: int = 6) -> SessionCalibration:
    """Decode, find corners, fit intrinsics and hand-eye for the session at ``path``.

    Blocks (decoding dominates: seconds per capture). Raises CalibrateError /
    CalibrationFitError (bad input, see the module docstring) and SessionFileError."""
    contents = read_session(path)
    board = _board(contents)
    spec = board.spec()
    if CALIBRATION_ATTACHMENT not in contents.attachment_names:
        raise CalibrateError(f"{path} holds no white images ({CALIBRATION_ATTACHMENT}); "
                             "record the session with the camera's calibration")
    store = CalibrationStore(contents.attachment(CALIBRATION_ATTACHMENT))
    events = {c.attachment: c for c in contents.good_captures if c.attachment}
    cap, ijkl, pts, flange, names, skipped = [], [], [], [], [], []
    measured: list[Pose | None] = []
    lf = camera = None
    for name, data in contents.iter_attachments("captures/"):
        record = events.get(name)
        if record is None:
            continue
        f = read_lfr(data)
        info = frame_info(f)
        camera = {"serial": info.serial, "zoom_step": info.zoom_step,
                  "focus_step": info.focus_step}
        lf = decode_lfr(f, store.for_frame(info))
        q, ids = lightfield_corners(lf, spec)
        if len(ids) < MIN_CORNERS_PER_CAPTURE:
            skipped.append({"capture": name, "reason": f"board not found ({len(ids)} corners)"})
            console.print(f"{Path(name).stem}: board not found, skipped")
            continue
        fp = record.event.get("flange_pose")
        mp = record.event.get("measured_pose")
        measured.append(Pose.from_dict(mp) if mp else None)
        cap.append(np.full(len(ids), len(names)))
        ijkl.append(q)
        pts.append(ids)
        flange.append(Pose.from_dict(fp) if fp else None)
        names.append(name)
        console.print(f"{Path(name).stem}: {len(ids)} corners in {len(set(map(tuple, q[:, :2])))}"
                      " views")
    if lf is None:
        raise CalibrateError(f"{path} has no good captures to calibrate from")
    if not names:
        raise CalibrateError(f"no board found in any of {len(skipped)} captures: check "
                             f"trajectory.board (dictionary {spec.dictionary}, squares "
                             f"{spec.squares}) against the printed board")
    if len(names) < min_captures:
        raise CalibrateError(f"only {len(names)} capture(s) show the board; need at least "
                             f"{min_captures} (skipped: {len(skipped)})")
    obs = CornerObservations(np.concatenate(cap), np.concatenate(ijkl), np.concatenate(pts),
                             spec.corners_m())
    jc, ic = lf.center
    _check_tilts(obs, lf, (ic, jc))
    fit = fit_intrinsics(obs, lf.H, lf.D, (ic, jc), n_pixels=(lf.n_pixel_rows, lf.n_pixel_cols))
    cif, he_rms = None, None
    if all(p is not None for p in flange):
        he = hand_eye(flange, fit.board_poses, obs, fit.H, fit.distortion, lf.D)
        cif, he_rms = he.camera_in_flange, he.rms_m * 1e3
    per_capture = [{"capture": n, "corners": int(np.sum(obs.capture == c)),
                    "rms_mm": float(fit.per_capture_rms_m[c] * 1e3)}
                   for c, n in enumerate(names)]
    result = CalibrationResult(
        H=fit.H, D_m=lf.D, distortion=fit.distortion, camera_in_flange=cif,
        rms_ray_error_mm=fit.rms_m * 1e3, rms_error_px=fit.rms_px,
        corners_used=int(fit.inliers.sum()), per_capture=per_capture,
        skipped_captures=skipped, camera=camera or {},
        board={"squares": list(spec.squares), "square_m": spec.square_m,
               "marker_m": spec.marker_m, "dictionary": spec.dictionary},
        session=str(path), created_utc=dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        hand_eye_rms_mm=he_rms)
    return SessionCalibration(result, fit, obs, names, measured)


def _check_tilts(obs: CornerObservations, lf, centre_ij: tuple[float, float]) -> None:
    """Raise CalibrationFitError when every board pose faces the camera (no tilt spread)."""
    poses = init_board_poses(obs, gauge_fixed_H(lf.H, centre_ij), lf.D, centre_ij)
    normals = np.array([cv2.Rodrigues(rv)[0][:, 2] for rv in poses[:, :3]])
    spread = np.degrees(np.arccos(np.clip(normals @ normals.T, -1, 1))).max()
    if spread < 10.0:
        raise CalibrationFitError(f"degenerate poses: the board normals differ by at most "
                                  f"{spread:.1f} deg; tilt the camera (>= 30 deg)")


def _residual_png(fit, obs: CornerObservations, path: Path) -> Path:
    """Residual plots: ray error per capture and the residual vectors over the views."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4), dpi=100)
    FigureCanvasAgg(fig)
    a, b = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    a.bar(np.arange(len(fit.per_capture_rms_m)), fit.per_capture_rms_m * 1e3)
    a.set_xlabel("capture")
    a.set_ylabel("RMS ray reprojection error (mm)")
    r = fit.residuals_m * 1e3
    b.scatter(r[fit.inliers, 0], r[fit.inliers, 1], s=2, alpha=0.4, label="inliers")
    b.scatter(r[~fit.inliers, 0], r[~fit.inliers, 1], s=4, c="red", label="outliers")
    b.set_xlabel("x residual (mm)")
    b.set_ylabel("y residual (mm)")
    b.set_aspect("equal", adjustable="datalim")
    b.legend()
    fig.tight_layout()
    fig.savefig(path)
    return path
