"""Lytro frame metadata (Illum white-image ``.TXT``, LFR frame JSON, F01 ``frame.json``).

:func:`parse_frame_metadata` turns any of them into a :class:`FrameInfo` with the fields the
decoder needs; :class:`MetadataError` names a missing or unsupported field.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rlff.lytro.container import read_lfr


class MetadataError(ValueError):
    """Lytro metadata lacks a field the decoder needs, or has an unsupported value."""


_MOSAIC_KEYS = ("gr", "r", "b", "gb")


@dataclass(frozen=True)
class FrameInfo:
    """Decoder-relevant fields of one Lytro frame (units in the names)."""

    width_px: int
    height_px: int
    bits_per_pixel: int
    endianness: str  # "little" | "big"
    black: dict[str, float]  # per CFA channel r, gr, gb, b (DN)
    white: dict[str, float]
    upper_left_pixel: str  # CFA colour of pixel (0, 0): "gr", "r", "b", "gb"
    pixel_pitch_m: float
    lens_pitch_m: float | None = None
    mla_rotation_rad: float | None = None
    mla_sensor_offset_m: tuple[float, float, float] | None = None
    mla_scale_y: float = 1.0
    optical_center_offset_m: tuple[float, float] = (0.0, 0.0)
    focal_length_m: float | None = None
    zoom_step: int | None = None
    focus_step: int | None = None
    serial: str | None = None
    model: str | None = None
    ccm: tuple[float, ...] | None = None  # 3x3 row-major camera RGB -> sRGB
    gamma: float | None = None
    white_balance: dict[str, float] = field(default_factory=dict)

    @property
    def black_level(self) -> float:
        return float(np.mean([self.black[k] for k in _MOSAIC_KEYS]))

    @property
    def white_level(self) -> float:
        return float(np.mean([self.white[k] for k in _MOSAIC_KEYS]))


def _find_frame(obj: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Locate (metadata, privateMetadata) dicts in any of the known Lytro layouts."""
    if "master" in obj:
        obj = obj["master"]
    if "picture" in obj and "frameArray" in obj["picture"]:
        frame = obj["picture"]["frameArray"][0]["frame"]
        return frame.get("metadata", {}), frame.get("privateMetadata", {})
    if "frames" in obj and obj["frames"]:
        frame = obj["frames"][0].get("frame", obj["frames"][0])
        return frame.get("metadata", {}), frame.get("privateMetadata", {})
    if "frame" in obj:
        return obj["frame"].get("metadata", {}), obj["frame"].get("privateMetadata", {})
    if "metadata" in obj and isinstance(obj["metadata"], dict) and "image" in obj["metadata"]:
        return obj["metadata"], obj.get("privateMetadata", {})
    if "image" in obj:
        return obj, obj.get("privateMetadata", {})
    raise MetadataError(f"no Lytro frame metadata found (top-level keys: {sorted(obj)})")


def _need(d: dict[str, Any], *path: str) -> Any:
    cur: Any = d
    for p in path:
        if not isinstance(cur, dict) or p not in cur:
            raise MetadataError(f"frame metadata lacks '{'.'.join(path)}'")
        cur = cur[p]
    return cur


def _get(d: dict[str, Any], *path: str) -> Any:
    try:
        return _need(d, *path)
    except MetadataError:
        return None


def parse_frame_metadata(obj: dict[str, Any] | str | bytes | Path) -> FrameInfo:
    """Parse Lytro frame metadata (dict, JSON text/bytes, or a file path) into a FrameInfo.

    Raises MetadataError naming the missing field.
    """
    if isinstance(obj, Path) or (isinstance(obj, str) and not obj.lstrip().startswith("{")):
        obj = Path(obj).read_text(encoding="utf-8")
    if isinstance(obj, bytes | str):
        obj = json.loads(obj)
    md, private = _find_frame(obj)
    image = _need(md, "image")
    raw = image.get("rawDetails", image)  # old schema nests under rawDetails
    packing = _need(raw, "pixelPacking")
    pfmt = _need(raw, "pixelFormat")
    mosaic = raw.get("mosaic") or _get(md, "devices", "sensor", "mosaic")
    if mosaic is None:
        raise MetadataError("frame metadata lacks 'image.rawDetails.mosaic'")
    color = image.get("color", {})
    ccm = color.get("ccmRgbToSrgbArray") or color.get("ccm")
    mla = _get(md, "devices", "mla") or {}
    lens = _get(md, "devices", "lens") or {}
    off = mla.get("sensorOffset")
    serial = (_get(private, "camera", "serialNumber") or _get(md, "camera", "serialNumber")
              or _get(private, "devices", "sensor", "sensorSerial"))
    return FrameInfo(
        width_px=int(_need(image, "width")), height_px=int(_need(image, "height")),
        bits_per_pixel=int(_need(packing, "bitsPerPixel")),
        endianness=str(_need(packing, "endianness")),
        black={k: float(_need(pfmt, "black", k)) for k in _MOSAIC_KEYS},
        white={k: float(_need(pfmt, "white", k)) for k in _MOSAIC_KEYS},
        upper_left_pixel=str(_need(mosaic, "upperLeftPixel")),
        pixel_pitch_m=float(_need(md, "devices", "sensor", "pixelPitch")),
        lens_pitch_m=float(mla["lensPitch"]) if "lensPitch" in mla else None,
        mla_rotation_rad=float(mla["rotation"]) if "rotation" in mla else None,
        mla_sensor_offset_m=(float(off["x"]), float(off["y"]), float(off["z"])) if off else None,
        mla_scale_y=float(mla.get("scaleFactor", {}).get("y", 1.0)),
        optical_center_offset_m=(float(lens.get("opticalCenterOffset", {}).get("x", 0.0)),
                                 float(lens.get("opticalCenterOffset", {}).get("y", 0.0))),
        focal_length_m=float(lens["focalLength"]) if "focalLength" in lens else None,
        zoom_step=int(lens["zoomStep"]) if "zoomStep" in lens else None,
        focus_step=int(lens["focusStep"]) if "focusStep" in lens else None,
        serial=str(serial) if serial is not None else None,
        model=_get(md, "camera", "model"),
        ccm=tuple(float(v) for v in ccm) if ccm else None,
        gamma=float(color["gamma"]) if "gamma" in color else None,
        white_balance={k: float(v) for k, v in color.get("whiteBalanceGain", {}).items()},
    )


def read_lfp_metadata(path_or_bytes: str | Path | bytes) -> FrameInfo:
    """Frame metadata of an LFP/LFR container via :func:`rlff.lytro.container.read_lfr`."""
    return parse_frame_metadata(read_lfr(path_or_bytes).frame_metadata())
