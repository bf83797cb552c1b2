"""Lytro frame metadata (Illum white-image ``.TXT``, LFR frame JSON, F01 ``frame.json``).

:func:`parse_frame_metadata` turns any of them into a :class:`FrameInfo` with the fields the
decoder needs; :class:`MetadataError` names a missing or unsupported field.
"""

from __future__ import annotations

import json
import math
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


def _find_frame(obj: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    """Locate (metadata, privateMetadata) dicts in any of the known Lytro layouts.

    Raises MetadataError when ``obj`` is none of them or a layer has the wrong JSON type."""
    if not isinstance(obj, dict):
        raise MetadataError(f"frame metadata must be a JSON object, got {type(obj).__name__}")
    try:
        if "master" in obj:
            obj = obj["master"]
        if "picture" in obj and "frameArray" in obj["picture"]:
            frame = obj["picture"]["frameArray"][0]["frame"]
        elif "frames" in obj and obj["frames"]:
            first = obj["frames"][0]
            frame = first.get("frame", first)
        elif "frame" in obj:
            frame = obj["frame"]
        elif "metadata" in obj and isinstance(obj["metadata"], dict) \
                and "image" in obj["metadata"]:
            return obj["metadata"], _as_obj(obj.get("privateMetadata"), "privateMetadata")
        elif "image" in obj:
            return obj, _as_obj(obj.get("privateMetadata"), "privateMetadata")
        else:
            raise MetadataError("no Lytro frame metadata found (top-level keys: "
                                f"{sorted(map(str, obj))[:20]})")
        return (_as_obj(frame.get("metadata"), "frame.metadata"),
                _as_obj(frame.get("privateMetadata"), "frame.privateMetadata"))
    except (KeyError, IndexError, TypeError, AttributeError) as exc:
        raise MetadataError(f"no Lytro frame metadata found: the frame layout is malformed "
                            f"({type(exc).__name__}: {exc})") from None


def _as_obj(value: Any, where: str) -> dict[str, Any]:
    """``value`` as a JSON object: absent/None is {}, anything else but a dict is an error."""
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise MetadataError(f"frame metadata '{where}' must be an object, got "
                            f"{type(value).__name__}")
    return value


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


def _num(value: Any, where: str, lo: float, hi: float, integer: bool = False) -> float:
    """A finite number in [lo, hi] (an integer if ``integer``); MetadataError otherwise."""
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        raise MetadataError(f"frame metadata '{where}' = {value!r:.40} is not a number")
    try:
        x = float(value)
    except (ValueError, OverflowError):
        raise MetadataError(f"frame metadata '{where}' = {value!r:.40} is not a number") \
            from None
    if not math.isfinite(x) or not lo <= x <= hi:
        raise MetadataError(f"frame metadata '{where}' = {value!r:.40} is outside "
                            f"{lo:g}..{hi:g}")
    if integer and x != int(x):
        raise MetadataError(f"frame metadata '{where}' = {value!r:.40} is not an integer")
    return int(x) if integer else x


def _opt_num(d: dict[str, Any], key: str, where: str, lo: float, hi: float,
             integer: bool = False) -> Any:
    return _num(d[key], f"{where}.{key}", lo, hi, integer) if key in d else None


def parse_frame_metadata(obj: dict[str, Any] | str | bytes | Path) -> FrameInfo:
    """Parse Lytro frame metadata (dict, JSON text/bytes, or a file path) into a FrameInfo.

    Every field the decoder uses is checked for its JSON type and a physical range. Raises
    MetadataError naming the missing or bad field (never TypeError, KeyError, ...);
    OSError when a path cannot be read.
    """
    if isinstance(obj, Path) or (isinstance(obj, str) and obj.lstrip()[:1] not in ("{", "[")):
        obj = Path(obj).read_text(encoding="utf-8")
    if isinstance(obj, bytes | str):
        try:
            obj = json.loads(obj)
        except (ValueError, RecursionError) as exc:  # JSONDecodeError, UnicodeDecodeError
            raise MetadataError(f"frame metadata is not JSON: {str(exc)[:120]}") from None
    md, private = _find_frame(obj)
    image = _as_obj(_need(md, "image"), "image")
    raw = _as_obj(image.get("rawDetails", image), "image.rawDetails")  # old schema
    packing = _as_obj(_need(raw, "pixelPacking"), "image.pixelPacking")
    pfmt = _as_obj(_need(raw, "pixelFormat"), "image.pixelFormat")
    mosaic = _as_obj(raw.get("mosaic") or _get(md, "devices", "sensor", "mosaic"),
                     "image.mosaic")
    if not mosaic:
        raise MetadataError("frame metadata lacks 'image.rawDetails.mosaic'")
    color = _as_obj(image.get("color"), "image.color")
    devices = _as_obj(md.get("devices"), "devices")
    sensor = _as_obj(devices.get("sensor"), "devices.sensor")
    mla = _as_obj(devices.get("mla"), "devices.mla")
    lens = _as_obj(devices.get("lens"), "devices.lens")
    camera = _as_obj(md.get("camera"), "camera")
    black = _as_obj(_need(pfmt, "black"), "image.pixelFormat.black")
    white = _as_obj(_need(pfmt, "white"), "image.pixelFormat.white")
    levels = {}
    for name, table in (("black", black), ("white", white)):
        levels[name] = {k: _num(_need(table, k), f"image.pixelFormat.{name}.{k}", 0, 2.0**32)
                        for k in _MOSAIC_KEYS}
    bits = int(_num(_need(packing, "bitsPerPixel"), "image.pixelPacking.bitsPerPixel", 8, 16,
                    True))
    for k in _MOSAIC_KEYS:
        if levels["white"][k] <= levels["black"][k]:
            raise MetadataError(f"frame metadata white level {levels['white'][k]:g} of {k} is "
                                f"not above its black level {levels['black'][k]:g}")
    endianness = _need(packing, "endianness")
    if endianness not in ("little", "big"):
        raise MetadataError(f"frame metadata 'image.pixelPacking.endianness' = "
                            f"{endianness!r:.40} is not 'little' or 'big'")
    upper_left = _need(mosaic, "upperLeftPixel")
    if upper_left not in _MOSAIC_KEYS:
        raise MetadataError(f"frame metadata 'mosaic.upperLeftPixel' = {upper_left!r:.40} is "
                            f"not one of {_MOSAIC_KEYS}")
    off = _as_obj(mla.get("sensorOffset"), "devices.mla.sensorOffset")
    centre = _as_obj(lens.get("opticalCenterOffset"), "devices.lens.opticalCenterOffset")
    ccm = color.get("ccmRgbToSrgbArray") or color.get("ccm")
    if ccm is not None and (not isinstance(ccm, list) or len(ccm) != 9):
        raise MetadataError("frame metadata 'image.color.ccm' must be a list of 9 numbers")
    gains = _as_obj(color.get("whiteBalanceGain"), "image.color.whiteBalanceGain")
    serial = (_get(private, "camera", "serialNumber") or _get(md, "camera", "serialNumber")
              or _get(private, "devices", "sensor", "sensorSerial"))
    if serial is not None and (isinstance(serial, bool) or not isinstance(serial, str | int)):
        raise MetadataError(f"frame metadata camera serial {serial!r:.40} is not a string")
    model = camera.get("model")
    if model is not None and not isinstance(model, str):
        raise MetadataError(f"frame metadata 'camera.model' = {model!r:.40} is not a string")
    scale = _as_obj(mla.get("scaleFactor"), "devices.mla.scaleFactor")
    return FrameInfo(
        width_px=int(_num(_need(image, "width"), "image.width", 1, 100_000, True)),
        height_px=int(_num(_need(image, "height"), "image.height", 1, 100_000, True)),
        bits_per_pixel=bits,
        endianness=endianness, black=levels["black"], white=levels["white"],
        upper_left_pixel=upper_left,
        pixel_pitch_m=_num(_need(sensor, "pixelPitch"), "devices.sensor.pixelPitch",
                           1e-8, 1e-3),
        lens_pitch_m=_opt_num(mla, "lensPitch", "devices.mla", 1e-7, 1e-2),
        mla_rotation_rad=_opt_num(mla, "rotation", "devices.mla", -7.0, 7.0),
        mla_sensor_offset_m=tuple(_num(_need(off, a), f"devices.mla.sensorOffset.{a}",
                                       -0.01, 0.01) for a in "xyz") if off else None,
        mla_scale_y=_num(scale.get("y", 1.0), "devices.mla.scaleFactor.y", 0.5, 2.0),
        optical_center_offset_m=tuple(  # type: ignore[arg-type]
            _num(centre.get(a, 0.0), f"devices.lens.opticalCenterOffset.{a}", -0.01, 0.01)
            for a in "xy"),
        focal_length_m=_opt_num(lens, "focalLength", "devices.lens", 1e-4, 10.0),
        zoom_step=_opt_num(lens, "zoomStep", "devices.lens", -1e6, 1e6, True),
        focus_step=_opt_num(lens, "focusStep", "devices.lens", -1e6, 1e6, True),
        serial=str(serial) if serial is not None else None,
        model=model,
        ccm=tuple(_num(v, "image.color.ccm", -100, 100) for v in ccm) if ccm else None,
        gamma=_opt_num(color, "gamma", "image.color", 0.01, 10.0),
        white_balance={str(k): _num(v, f"image.color.whiteBalanceGain.{k}", 0, 100)
                       for k, v in gains.items()},
    )


def read_lfp_metadata(path_or_bytes: str | Path | bytes) -> FrameInfo:
    """Frame metadata of an LFP/LFR container via :func:`rlff.lytro.container.read_lfr`."""
    return parse_frame_metadata(read_lfr(path_or_bytes).frame_metadata())
