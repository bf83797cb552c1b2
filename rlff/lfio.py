"""Light-field file I/O (Lytro metadata parsing lives in :mod:`rlff.lytro.metadata`).

* :func:`load_subaperture_folder` reads LF Toolbox-style sub-aperture PNG folders
  (``<stem>_NNN_RR_CC.png``, RR/CC 1-based) with an optional ``CalInfo.json``.
* :func:`read_eslf` / :func:`write_eslf` read and write the ESLF lenslet-mosaic PNG layout
  (pixel ``(l * J + j, k * I + i)`` holds sample ``[j, i, l, k]``).
* :func:`write_preview` writes a preview PNG of the central view and optional per-view PNGs.

LF Toolbox H convention: its ``EstCamIntrinsicsH`` maps **1-based** ``[i, j, k, l, 1]`` of the
uncropped light field to rays. Ours is 0-based, so ``H0 = H1 @ T`` with ``T`` adding 1 to each
index; cropping views/pixels by ``(i0, j0, k0, l0)`` further composes a shift (see
:func:`toolbox_H_to_zero_based`).
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from rlff.calib.h_check import apply_h_check, check_h, warn_h_check
from rlff.lightfield import LightField


# ---- LF Toolbox conventions --------------------------------------------------------------
def toolbox_H_to_zero_based(H_one_based: np.ndarray,
                            crop_offset: tuple[int, int, int, int] = (0, 0, 0, 0)) -> np.ndarray:
    """Convert an LF Toolbox H (1-based indices of the uncropped LF) to our 0-based H.

    ``crop_offset = (i0, j0, k0, l0)`` is where our sample (0, 0, 0, 0) sits in the 0-based
    uncropped light field. Result: ``H0 @ [i, j, k, l, 1] = H1 @ [i + i0 + 1, ..., 1]``.
    """
    shift = np.eye(5)
    shift[:4, 4] = np.asarray(crop_offset, dtype=float) + 1.0
    return np.asarray(H_one_based, dtype=float) @ shift


_VIEW_RE = re.compile(r"^(?P<stem>.*)_(?P<n>\d+)_(?P<r>\d+)_(?P<c>\d+)\.png$", re.IGNORECASE)


def _second_index_is_vertical(data: np.ndarray) -> bool:
    """True when stepping the second view index shifts the picture vertically (so the file
    names are (column, row), not (row, column)), measured by phase correlation between the
    first and last view of the middle row; False when there is no clear disparity."""
    mid = data.shape[0] // 2

    def gray(img: np.ndarray) -> np.ndarray:
        g = img.mean(axis=-1) if img.ndim == 3 else img
        return np.ascontiguousarray(g, dtype=np.float32)

    (dx, dy), response = cv2.phaseCorrelate(gray(data[mid, 0]), gray(data[mid, -1]))
    return bool(response > 0.1 and abs(dy) > 2 * abs(dx) and abs(dy) > 0.5)


H_CHECK_MODES = ("correct", "warn", "off")


def load_subaperture_folder(folder: str | Path, calinfo: str | Path | None = None,
                            view_order: str = "auto", h_check: str = "correct") -> LightField:
    """Load a folder of sub-aperture PNGs ``<stem>_NNN_RR_CC.png`` (view row RR, col CC, 1-based).

    ``view_order``: ``row_col`` trusts the names; ``col_row`` swaps them; ``auto`` (default)
    measures the disparity and swaps when stepping CC moves the picture vertically, which is the
    case for the real F01 ``IMG_0001`` export (stepping RR shifts it horizontally). The choice
    made is in ``metadata["view_order"]``.

    H comes from ``CalInfo.json`` (LF Toolbox ``EstCamIntrinsicsH``, 1-based, uncropped
    ``LFSize``); the cropped views are assumed centred in the uncropped LF, so the crop offset
    is ``(uncropped - cropped) // 2`` per axis. Without a CalInfo, H is the identity.
    Values are scaled to [0, 1].

    ``h_check`` (with a CalInfo only): ``correct`` (default) checks H against the views'
    own features (:func:`rlff.calib.check_h`, one RLFF extraction, ~0.2 s for 10x10x256x256)
    and, when it does not fit, issues an :class:`rlff.calib.HCalibrationWarning` with the
    figures and applies the correction the data determine (views re-ordered when the folder
    indexes the view grid from the other end -- the real F01 export does -- or the view-pixel
    coupling refined); ``warn`` only warns; ``off`` skips the check. The result is in
    ``metadata["h_check"]``. Raises FileNotFoundError / ValueError on missing or
    inconsistent views or an unknown mode.
    """
    folder = Path(folder)
    views: dict[tuple[int, int], Path] = {}
    for p in sorted(folder.glob("*.png")):
        m = _VIEW_RE.match(p.name)
        if m:
            views[(int(m["r"]) - 1, int(m["c"]) - 1)] = p
    if not views:
        raise FileNotFoundError(f"{folder}: no sub-aperture views named <stem>_NNN_RR_CC.png")
    n_rows = max(r for r, _ in views) + 1
    n_cols = max(c for _, c in views) + 1
    missing = [(r + 1, c + 1) for r in range(n_rows) for c in range(n_cols)
               if (r, c) not in views]
    if missing:
        raise ValueError(f"{folder}: missing views (row, col 1-based) {missing[:5]}")
    first = _read_png(views[(0, 0)])
    data = np.empty((n_rows, n_cols) + first.shape, dtype=np.float32)
    for (r, c), p in views.items():
        img = _read_png(p)
        if img.shape != first.shape:
            raise ValueError(f"{p.name}: shape {img.shape} differs from {first.shape}")
        data[r, c] = img
    if h_check not in H_CHECK_MODES:
        raise ValueError(f"h_check must be one of {H_CHECK_MODES}, got {h_check!r}")
    if view_order not in ("auto", "row_col", "col_row"):
        raise ValueError(f"view_order must be auto, row_col or col_row, got {view_order!r}")
    if view_order == "auto":
        view_order = "col_row" if _second_index_is_vertical(data) else "row_col"
    if view_order == "col_row":
        data = np.ascontiguousarray(data.swapaxes(0, 1))
        n_rows, n_cols = n_cols, n_rows
    H = np.eye(5)
    meta: dict[str, Any] = {"source": str(folder), "view_order": view_order}
    cal_path = Path(calinfo) if calinfo else folder / "CalInfo.json"
    if cal_path.is_file():
        cal = json.loads(cal_path.read_text(encoding="utf-8"))
        H1 = np.asarray(cal["EstCamIntrinsicsH"], dtype=float)
        full = cal.get("CalOptions", {}).get("LFSize", [n_rows, n_cols, *first.shape[:2]])
        # LFSize is [J, I, L, K(, C)] in MATLAB order (rows first)
        j0, i0 = (full[0] - n_rows) // 2, (full[1] - n_cols) // 2
        l0, k0 = (full[2] - first.shape[0]) // 2, (full[3] - first.shape[1]) // 2
        H = toolbox_H_to_zero_based(H1, (i0, j0, k0, l0))
        meta.update(calinfo=str(cal_path), toolbox_H_one_based=H1.tolist(),
                    crop_offset_ijkl=[i0, j0, k0, l0])
        lf = LightField(data, H, 1.0, metadata=meta)
        if h_check == "off":
            return lf
        check = check_h(lf, allow_correction=h_check == "correct")
        warn_h_check(check, stacklevel=2)
        return apply_h_check(lf, check)
    return LightField(data, H, 1.0, metadata=meta)


def _read_png(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"{path}: not a readable PNG")
    scale = 65535.0 if img.dtype == np.uint16 else 255.0
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)
    return img.astype(np.float32) / scale


def _write_png(path: Path, img: np.ndarray, bits: int = 8) -> None:
    maxv = 65535 if bits == 16 else 255
    out = np.clip(np.asarray(img, dtype=np.float32) * maxv + 0.5, 0, maxv)
    out = out.astype(np.uint16 if bits == 16 else np.uint8)
    if out.ndim == 3:
        out = cv2.cvtColor(out, cv2.COLOR_RGB2BGR)
    if not cv2.imwrite(str(path), out):
        raise OSError(f"could not write {path}")


# ---- ESLF --------------------------------------------------------------------------------
def write_eslf(lf: LightField, path: str | Path, bits: int = 16) -> Path:
    """Write an ESLF mosaic PNG: pixel (l*J + j, k*I + i) = data[j, i, l, k]; values in [0, 1]."""
    J, I, L, K = lf.data.shape[:4]
    mosaic = lf.data.transpose(2, 0, 3, 1, *range(4, lf.data.ndim))
    mosaic = mosaic.reshape((L * J, K * I) + lf.data.shape[4:])
    path = Path(path)
    _write_png(path, mosaic, bits)
    return path


def read_eslf(path: str | Path, n_views: tuple[int, int] = (15, 15),
              H: np.ndarray | None = None) -> LightField:
    """Read an ESLF mosaic PNG with ``n_views = (J, I)`` views (default the Illum's 15 x 15)."""
    img = _read_png(Path(path))
    J, I = n_views
    if img.shape[0] % J or img.shape[1] % I:
        raise ValueError(f"{path}: mosaic {img.shape[:2]} is not a multiple of views {n_views}")
    L, K = img.shape[0] // J, img.shape[1] // I
    data = img.reshape((L, J, K, I) + img.shape[2:]).transpose(1, 3, 0, 2, *range(4, img.ndim + 2))
    return LightField(np.ascontiguousarray(data), np.eye(5) if H is None else H)


# ---- previews ----------------------------------------------------------------------------
def write_preview(lf: LightField, path: str | Path, views_dir: str | Path | None = None,
                  gain: float = 1.0) -> Path:
    """Write the central view (scaled by ``gain``, clipped to [0, 1]) as an 8-bit PNG.

    With ``views_dir``, also write every view as ``view_RR_CC.png`` (0-based).
    """
    path = Path(path)
    _write_png(path, lf.central_view() * gain)
    if views_dir is not None:
        vd = Path(views_dir)
        vd.mkdir(parents=True, exist_ok=True)
        for j in range(lf.n_view_rows):
            for i in range(lf.n_view_cols):
                _write_png(vd / f"view_{j:02d}_{i:02d}.png", lf.view(j, i) * gain)
    return path
