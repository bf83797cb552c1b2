"""``rlff-capture extract``: refracted light-field features (RLFF) of one light field.

``rlff-capture extract LF.npz --out features.npz`` reads a light field written by
``rlff-capture decode`` (:meth:`rlff.lightfield.LightField.save_npz`);
``rlff-capture extract FILE.LFR --calibration CALDATA --out features.npz`` decodes a raw
capture first. Writes the features (:meth:`rlff.features.RLFFSet.save_npz`: one array per
field, ``px, py, pz1, pz2`` in metres, ``theta1, theta2`` rad, ``k, l`` central-view pixel,
``refracted``, ``descriptors`` ...) and an overlay PNG of the central view (``--overlay``,
default ``<out stem>_overlay.png``; circles Lambertian, triangles refracted).

Errors: a raw capture without ``--calibration``, a bad light field or options -> exit 2;
missing files -> exit 4.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rich.console import Console

from acquisition.commands.decode import MCAP_MAGIC, DecodeCommandError

COMMAND = "extract"

console = Console(stderr=True, soft_wrap=True)


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``extract`` subparser to the CLI's subparsers object."""
    p = sub.add_parser("extract", help="extract RLFF features of a light field (.npz or LFR)",
                       description="Extract refracted light-field features (RLFF) from a "
                       "decoded light field (.npz) or a raw LFR capture.")
    p.add_argument("input", type=Path, help="LF.npz (from `decode`) or FILE.LFR")
    p.add_argument("--out", type=Path, required=True, help="features .npz to write")
    p.add_argument("--calibration", type=Path, help="caldata archive, needed for an LFR")
    p.add_argument("--mode", choices=["fast", "paper"], default="fast",
                   help="fast: track from the central view (default); paper: SIFT in every "
                   "view as in Tsai et al. 2021 (much slower)")
    p.add_argument("--overlay", type=Path, help="overlay PNG (default <out>_overlay.png)")
    p.add_argument("--camera-calibration", type=Path,
                   help="calibration.json from `rlff-capture calibrate`: use its H and remove "
                   "its distortion before extracting")
    p.add_argument("--h-check", choices=["correct", "warn", "off"], default="correct",
                   help="check H against the features (default: warn and, when the data "
                   "determine a correction, apply it and extract again)")
    return p


def load_lightfield(path: Path, calibration: Path | None):  # -> LightField
    """A light field from ``.npz`` or a raw LFR (decoded with ``calibration``).

    Raises FileNotFoundError, DecodeCommandError (LFR without calibration, session file given)
    and the decoder's typed errors."""
    from rlff.lightfield import LightField
    from rlff.lytro.calibration import CalibrationStore
    from rlff.lytro.decode import decode_lfr

    if not path.is_file():
        raise FileNotFoundError(f"input not found: {path}")
    with path.open("rb") as f:
        head = f.read(8)
    if head.startswith(b"PK"):  # .npz is a zip archive
        return LightField.load_npz(path)
    if head == MCAP_MAGIC:
        raise DecodeCommandError(f"{path} is a session file; run `rlff-capture decode {path} "
                                 "--out DIR` first and extract from one of its .npz files")
    if calibration is None:
        raise DecodeCommandError(f"{path.name} is a raw capture: pass --calibration CALDATA "
                                 "to decode it, or extract from a decoded .npz")
    if not calibration.exists():
        raise FileNotFoundError(f"calibration archive not found: {calibration}")
    return decode_lfr(path.read_bytes(), CalibrationStore(calibration))


def run(args: argparse.Namespace) -> int:
    """Run ``extract``; returns 0 (errors are raised, typed)."""
    import numpy

    from rlff.calib import apply_h_check, check_h
    from rlff.calib.apply import apply_calibration
    from rlff.calib.result import CalibrationResult
    from rlff.features import extract_rlff, render_overlay_png

    lf = load_lightfield(Path(args.input), args.calibration)
    if getattr(args, "camera_calibration", None) is not None:
        cal = CalibrationResult.read(args.camera_calibration)
        if numpy.allclose(lf.H, cal.H, rtol=1e-9, atol=0.0):  # e.g. decoded from a session
            console.print("the light field already has the calibration's H: not applied again")
        else:
            lf = apply_calibration(lf, cal)
    rlffs = extract_rlff(lf, mode=args.mode)
    mode = getattr(args, "h_check", "correct")
    if mode != "off":
        check = check_h(lf, rlffs, allow_correction=mode == "correct")
        if not check.fits:
            console.print(f"[bold yellow]warning (H check)[/]: {check.message()}")
        if check.verdict == "corrected":
            lf = apply_h_check(lf, check)
            rlffs = extract_rlff(lf, mode=args.mode)
            console.print("features extracted again with the corrected H")
    out = Path(args.out)
    if out.suffix != ".npz":
        out = out.with_name(out.name + ".npz")
    out.parent.mkdir(parents=True, exist_ok=True)
    rlffs.save_npz(out)
    overlay = args.overlay or out.with_name(f"{out.stem}_overlay.png")
    render_overlay_png(lf, rlffs, overlay)
    console.print(f"{len(rlffs)} features ({int(rlffs.refracted.sum())} refracted) -> "
                  f"[bold]{out}[/]; overlay {overlay}")
    return 0
