"""``rlff-capture decode``: raw Lytro captures -> calibrated light fields (``.npz`` + PNGs).

Two inputs:

* ``rlff-capture decode FILE.LFR --calibration CALDATA --out DIR`` decodes one capture with a
  caldata archive (tar or folder of ``MOD_NNNN.RAW`` / ``.TXT``) into ``DIR/<stem>.npz``
  (:meth:`rlff.lightfield.LightField.save_npz`: arrays ``data`` (J, I, L, K, 3) float32,
  ``H`` 5x5, ``D``, ``weight`` (J, I, L, K)) and ``DIR/<stem>_preview.png`` (central view,
  colour corrected). ``--views`` adds ``DIR/<stem>_views/view_RR_CC.png``, ``--eslf`` an ESLF
  mosaic ``DIR/<stem>.eslf.png`` (16-bit).
* ``rlff-capture decode SESSION.mcap --out DIR`` decodes every good capture of a session with
  the calibration recorded in it (``--calibration`` overrides it) into
  ``DIR/pose_NNNN_attempt_M.npz`` (+ previews). Captures whose ``.npz`` exists are skipped
  (``--overwrite`` re-decodes); files are written under a temporary name and renamed, so an
  interrupted run never leaves a truncated ``.npz`` behind.

Lenslet grids are cached in ``DIR`` (``lenslet-grids-<sha256>.json``), so re-runs skip the
grid estimate. Errors: ValueError subclasses (no matching white image, wrong image size,
unsupported packing, session without calibration) -> exit 2; missing / unreadable files -> 4.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

COMMAND = "decode"
MCAP_MAGIC = b"\x89MCAP0\r\n"

console = Console(stderr=True, soft_wrap=True)


class DecodeCommandError(ValueError):
    """The decode command cannot run with these inputs (message says what to do)."""


class MissingCalibration(DecodeCommandError):
    """A session holds no calibration archive and none was given with --calibration."""


@dataclass
class DecodeSummary:
    """What a decode run did (paths written, captures skipped or missing)."""

    written: list[Path] = field(default_factory=list)
    skipped: list[Path] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    h_warnings: list[str] = field(default_factory=list)  # H checked against the data
    h_checked_keys: set[bytes] = field(default_factory=set, repr=False)

    def check_h_once(self, lf) -> None:  # lf: LightField
        """Check the first light field decoded with each H against its own features
        (:func:`rlff.calib.check_h`, ~0.5 s full size); keeps the warning text."""
        from rlff.calib import check_h

        key = np.asarray(lf.H).tobytes()
        if key in self.h_checked_keys:
            return
        self.h_checked_keys.add(key)
        check = check_h(lf)
        if not check.fits:
            self.h_warnings.append(check.message())


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``decode`` subparser to the CLI's subparsers object."""
    p = sub.add_parser("decode", help="decode LFR captures (a file or a whole session) into "
                       "light fields (.npz + preview PNG)",
                       description="Decode raw Lytro captures (one LFR, or every good capture "
                       "of a session MCAP) into light fields: .npz + preview PNG.")
    p.add_argument("input", type=Path, help="FILE.LFR or SESSION.mcap")
    p.add_argument("--out", type=Path, required=True, help="output folder (created)")
    p.add_argument("--calibration", type=Path,
                   help="caldata archive (tar or folder); needed for an LFR, overrides the "
                   "one recorded in a session")
    p.add_argument("--views", action="store_true", help="also write every view as a PNG")
    p.add_argument("--eslf", action="store_true", help="also write an ESLF mosaic PNG")
    p.add_argument("--overwrite", action="store_true",
                   help="re-decode captures whose .npz already exists")
    p.add_argument("--compress", action="store_true",
                   help="zip-compress the .npz (about 2x smaller, much slower)")
    p.add_argument("--camera-calibration", type=Path,
                   help="calibration.json from `rlff-capture calibrate`: write light fields "
                   "with its H and its distortion removed")
    p.add_argument("--metadata-h", action="store_true",
                   help="ignore the camera calibration a session recorded: keep the H of "
                   "the frame metadata, no undistortion")
    p.add_argument("--no-h-check", action="store_true",
                   help="do not check H against the first decoded light field's features")
    return p


def run(args: argparse.Namespace) -> int:
    """Run ``decode``; returns 0, or 4 when a session lacks some captures' attachments."""
    src = Path(args.input)
    if not src.is_file():
        raise FileNotFoundError(f"input not found: {src}")
    if args.calibration is not None and not Path(args.calibration).exists():
        raise FileNotFoundError(f"calibration archive not found: {args.calibration}")
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    with src.open("rb") as f:
        is_session = f.read(len(MCAP_MAGIC)) == MCAP_MAGIC
    h_check = not getattr(args, "no_h_check", False)
    camcal = None
    if getattr(args, "camera_calibration", None) is not None:
        from rlff.calib.result import CalibrationResult

        camcal = CalibrationResult.read(args.camera_calibration)
    if is_session:
        summary = decode_session(src, out_dir, args.calibration, views=args.views,
                                 eslf=args.eslf, overwrite=args.overwrite,
                                 compress=args.compress, h_check=h_check,
                                 camera_calibration=camcal,
                                 recorded_calibration=not getattr(args, "metadata_h", False))
    else:
        summary = decode_file(src, out_dir, args.calibration, views=args.views, eslf=args.eslf,
                              overwrite=args.overwrite, compress=args.compress,
                              h_check=h_check, camera_calibration=camcal)
    for text in summary.h_warnings:
        console.print(f"[bold yellow]warning (H check)[/]: {text}")
    console.print(f"decoded {len(summary.written)}, skipped {len(summary.skipped)} already "
                  f"decoded, into [bold]{out_dir}[/]")
    if summary.missing:
        console.print(f"[red]{len(summary.missing)} good capture(s) have no LFR attachment[/]: "
                      f"{', '.join(summary.missing)}; run `rlff-capture info {src}`")
        return 4
    return 0


# ---- one capture -----------------------------------------------------------------------------
def _store(source: bytes | Path, cache_dir: Path):  # -> CalibrationStore
    from rlff.lytro.calibration import CalibrationStore

    return CalibrationStore(source, cache_dir=cache_dir)


def decode_file(path: Path, out_dir: Path, calibration: Path | None, *, views: bool = False,
                eslf: bool = False, overwrite: bool = False,
                compress: bool = False, h_check: bool = False,
                camera_calibration=None) -> DecodeSummary:
    """Decode one LFR file with a caldata archive into ``out_dir`` (see module docstring).
    ``h_check``: check H against the decoded light field (warnings in ``h_warnings``);
    ``camera_calibration`` (:class:`rlff.calib.result.CalibrationResult`): write the light
    field with its H and its distortion removed.

    Raises DecodeCommandError without ``calibration``, and the decoder's typed errors."""
    if calibration is None:
        raise DecodeCommandError(f"decoding {path.name} needs the camera's white images: pass "
                                 "--calibration CALDATA (the caldata tar or its folder)")
    summary = DecodeSummary()
    target = out_dir / f"{path.stem}.npz"
    if target.exists() and not overwrite:
        summary.skipped.append(target)
        return summary
    store = _store(Path(calibration), out_dir)
    lf = _decode_one(path.read_bytes(), store, target, views, eslf, compress, {},
                     camera_calibration)
    summary.written.append(target)
    if h_check:
        summary.check_h_once(lf)
    return summary


def _decode_one(lfr_bytes: bytes, store, target: Path, views: bool, eslf: bool,
                compress: bool, buffers: dict[tuple[int, ...], np.ndarray],
                camera_calibration=None):  # -> LightField
    """Decode, save ``target`` atomically and the PNGs; reuses ``buffers`` by LF shape (the
    returned light field's data is that buffer: valid until the next call). With
    ``camera_calibration`` the light field is resampled to its H first."""
    from rlff.lytro.container import read_lfr
    from rlff.lytro.decode import decode_lfr, frame_info, output_shape

    f = read_lfr(lfr_bytes)
    info = frame_info(f)
    cal = store.for_frame(info)
    shape = output_shape(cal)
    lf = decode_lfr(f, cal, out=buffers.get(shape))
    buffers.clear()  # keep one buffer only (~0.7 GB at full size)
    if camera_calibration is not None:
        from rlff.calib.apply import apply_calibration

        lf = apply_calibration(lf, camera_calibration)
    tmp = target.with_name(target.stem + ".partial.npz")
    lf.save_npz(tmp, compressed=compress)
    os.replace(tmp, target)
    stem = target.with_suffix("")
    write_pngs(lf, stem, views, eslf)
    buffers[shape] = lf.data
    return lf


def write_pngs(lf, stem: Path, views: bool, eslf: bool) -> list[Path]:
    """Colour-corrected previews of a decoded LF: ``<stem>_preview.png`` (central view), and
    optionally ``<stem>_views/view_RR_CC.png`` and ``<stem>.eslf.png``. Returns the paths."""
    from rlff.lfio import write_eslf, write_preview
    from rlff.lightfield import LightField
    from rlff.lytro.decode import color_correct

    centre = LightField(lf.central_view()[None, None], lf.H, lf.D, metadata=lf.metadata)
    paths = [write_preview(color_correct(centre), Path(f"{stem}_preview.png"))]
    if views or eslf:
        shown = np.empty_like(lf.data)
        for j in range(lf.n_view_rows):  # one view row at a time: no full-size temporaries
            row = LightField(lf.data[j:j + 1], lf.H, lf.D, metadata=lf.metadata)
            shown[j] = color_correct(row).data[0]
        display = LightField(shown, lf.H, lf.D)
        if views:
            vd = Path(f"{stem}_views")
            vd.mkdir(parents=True, exist_ok=True)
            write_preview(display, vd / "central.png", views_dir=vd)
            paths.append(vd)
        if eslf:
            paths.append(write_eslf(display, Path(f"{stem}.eslf.png")))
    return paths


# ---- a session -------------------------------------------------------------------------------
def decode_session(path: Path, out_dir: Path, calibration: Path | None = None, *,
                   views: bool = False, eslf: bool = False, overwrite: bool = False,
                   compress: bool = False, h_check: bool = False,
                   camera_calibration=None, recorded_calibration: bool = True
                   ) -> DecodeSummary:
    """Decode every good capture of a session MCAP (one ``.npz`` per capture, see module
    docstring), streaming the attachments once; ``h_check`` checks H against the first
    capture decoded with each H (warnings in ``h_warnings``). Without ``camera_calibration``
    the session's recorded one (``camera.calibration``) is used unless
    ``recorded_calibration`` is False (metadata H). Raises MissingCalibration when
    the session has no calibration and ``calibration`` is None; SessionFileError for
    unreadable files."""
    from rlff.session import CALIBRATION_ATTACHMENT, read_session

    contents = read_session(path)
    if camera_calibration is None and recorded_calibration:
        from acquisition.camera_calibration import session_calibration

        camera_calibration = session_calibration(contents)
    wanted = {c.attachment: c for c in contents.good_captures if c.attachment}
    summary = DecodeSummary()
    summary.missing = sorted(a for a in wanted if a not in contents.attachment_names)
    todo = {a: out_dir / f"{Path(a).stem}.npz" for a in wanted
            if a in contents.attachment_names}
    if not todo:
        return summary
    pending = {a: t for a, t in todo.items() if overwrite or not t.exists()}
    summary.skipped = [t for a, t in todo.items() if a not in pending]
    if not pending:
        return summary
    if calibration is not None:
        store = _store(Path(calibration), out_dir)
    elif CALIBRATION_ATTACHMENT in contents.attachment_names:
        store = _store(contents.attachment(CALIBRATION_ATTACHMENT), out_dir)
    else:
        raise MissingCalibration(
            f"{path} has no calibration attachment ({CALIBRATION_ATTACHMENT}); pass "
            "--calibration CALDATA (the camera's caldata tar or folder)")
    buffers: dict[tuple[int, ...], np.ndarray] = {}
    with _progress() as bar:
        task = bar.add_task("decoding", total=len(todo), completed=len(summary.skipped),
                            name="")
        for name, data in _captures(contents, pending):
            bar.update(task, name=Path(name).stem)
            target = pending.pop(name)  # a duplicated attachment is decoded once
            lf = _decode_one(data, store, target, views, eslf, compress, buffers,
                             camera_calibration)
            summary.written.append(target)
            if h_check:
                summary.check_h_once(lf)
            bar.advance(task)
    return summary


def _captures(contents, pending: dict[str, Path]) -> Iterator[tuple[str, bytes]]:
    """(name, LFR bytes) of the pending capture attachments, one file pass, in file order."""
    for name, data in contents.iter_attachments("captures/"):
        if name in pending:
            yield name, data


def _progress() -> Progress:
    return Progress(TextColumn("[bold]decoding"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("captures"), TimeElapsedColumn(), TextColumn("{task.fields[name]}"),
                    console=console, transient=False)
