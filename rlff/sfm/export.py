"""COLMAP export of an SfM reconstruction: ``sparse/0`` model plus the views as image files.

:func:`export_colmap` writes a project folder that ``pycolmap.Reconstruction(out / "sparse" /
"0")`` and the COLMAP GUI (File > Import model, with ``images/`` as the image folder) open::

    out/
      images/<name>.png       the view each COLMAP image was taken from (central view for
                              mono methods, the left/right views for stereo), 8-bit RGB
      sparse/0/cameras.bin    PINHOLE cameras (known intrinsics)
      sparse/0/images.bin     registered images (poses, 2-D points), named as in images/
      sparse/0/points3D.bin   triangulated points and their tracks
      sparse/0/rigs.bin, frames.bin   the light-field rig (one frame per capture)

Image names in the model are replaced by ``<label>_<view>.png`` (``label`` per capture, e.g.
``pose_0003_attempt_1``; ``view`` is ``central``, ``left`` or ``right``), so they match the
files in ``images/``. The input reconstruction is not changed.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np
import pycolmap

from rlff.sfm.database import FrameRecord


class ExportError(ValueError):
    """The reconstruction and the capture labels / images given do not fit together."""


def view_tag(frame: FrameRecord, sensor: int) -> str:
    """``central`` for a mono capture's image; ``left`` / ``right`` for a stereo pair."""
    if len(frame.image_ids) == 1:
        return "central"
    return ("left", "right")[sensor] if len(frame.image_ids) == 2 else f"view{sensor}"


def image_names(frames: Sequence[FrameRecord], labels: Sequence[str]) -> dict[int, str]:
    """COLMAP image id -> exported file name, ``<label>_<view>.png`` (raises ExportError)."""
    if len(labels) != len(frames):
        raise ExportError(f"{len(labels)} labels for {len(frames)} captures")
    if len(set(labels)) != len(labels):
        raise ExportError("capture labels must be unique")
    return {iid: f"{label}_{view_tag(f, s)}.png"
            for f, label in zip(frames, labels, strict=True)
            for s, iid in enumerate(f.image_ids)}


def to_uint8_rgb(image: np.ndarray) -> np.ndarray:
    """A view (float in [0, 1] or uint8, grey or RGB) as an (H, W, 3) uint8 RGB image."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        img = np.clip(np.round(np.nan_to_num(img.astype(np.float64)) * 255.0), 0, 255)
        img = img.astype(np.uint8)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    return np.ascontiguousarray(img[..., :3])


def _write_png(path: Path, rgb: np.ndarray) -> None:
    tmp = path.with_name(path.name + ".tmp.png")
    if not cv2.imwrite(str(tmp), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"cannot write {path}")
    os.replace(tmp, path)


def export_colmap(reconstruction: pycolmap.Reconstruction, frames: Sequence[FrameRecord],
                  labels: Sequence[str], out_dir: str | Path,
                  views: Mapping[int, np.ndarray] | None = None, text: bool = False) -> Path:
    """Write ``reconstruction`` as a COLMAP project in ``out_dir``; returns ``sparse/0``.

    ``frames`` are the captures of the SfM run (:attr:`rlff.sfm.SfmResult.frames`), ``labels``
    one name per capture, ``views`` the pixels per COLMAP image id (e.g. from
    :func:`view_images`; images without pixels are left out of ``images/``). ``text`` writes
    ``.txt`` instead of ``.bin``. Replaces an earlier export in ``out_dir``. Raises ExportError
    when labels do not fit and OSError when the folder cannot be written.
    """
    names = image_names(frames, labels)
    rec = pycolmap.Reconstruction(reconstruction)  # a copy: the caller's names stay
    for iid in list(rec.images.keys()):
        if iid not in names:
            raise ExportError(f"image {iid} of the model is not one of the captures")
        rec.image(iid).name = names[iid]
    out = Path(out_dir)
    sparse = out / "sparse" / "0"
    if sparse.exists():
        shutil.rmtree(sparse)
    sparse.mkdir(parents=True)
    (rec.write_text if text else rec.write)(str(sparse))
    if views:
        (out / "images").mkdir(exist_ok=True)
        for iid, pixels in views.items():
            if iid in names:
                _write_png(out / "images" / names[iid], to_uint8_rgb(pixels))
    return sparse
