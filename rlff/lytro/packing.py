"""Raw sensor bit packings used by Lytro cameras, vectorised with numpy.

Two packings exist in real files (``image.pixelPacking`` or ``image.rawDetails.pixelPacking`` in
the frame metadata):

* Lytro Illum (B01): ``bitsPerPixel`` 10, ``endianness`` "little". Every 4 pixels occupy 5
  bytes: bytes 0..3 hold the 8 most significant bits of pixels 0..3, byte 4 holds the 2 least
  significant bits of each pixel, pixel 0 in bits 0-1, pixel 1 in bits 2-3, pixel 2 in bits 4-5
  and pixel 3 in bits 6-7.
* first-generation Lytro (F01): ``bitsPerPixel`` 12, ``endianness`` "big". Every 2 pixels
  occupy 3 bytes: ``p0 = b0 << 4 | b1 >> 4`` and ``p1 = (b1 & 0x0F) << 8 | b2``.

Pixels are stored row-major as one continuous stream (groups may straddle rows when the width
is not a multiple of the group size); the pixel count must be a multiple of the group size
(4 for 10-bit, 2 for 12-bit), otherwise a ``ValueError`` is raised. Values are raw sensor
counts (digital numbers, DN), returned as ``uint16`` arrays of shape ``(height, width)``.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "UnsupportedPacking",
    "pack",
    "pack_10bit_le",
    "pack_12bit_be",
    "packed_size",
    "unpack",
    "unpack_10bit_le",
    "unpack_12bit_be",
]


class UnsupportedPacking(ValueError):
    """The (bitsPerPixel, endianness) pair is not one of the packings this module implements."""


# bits per pixel -> (pixels per group, bytes per group)
_GROUPS: dict[int, tuple[int, int]] = {10: (4, 5), 12: (2, 3)}
# 10-bit: the 5th byte of a group -> the 2 low bits of its 4 pixels (lookup is faster than
# four strided shift-and-mask passes)
_LOW_BITS_10 = ((np.arange(256, dtype=np.uint16)[:, None] >> np.array([0, 2, 4, 6], np.uint16))
                & 3).astype(np.uint16)


def _normalise_endianness(endianness: str) -> str:
    """Map "little", "littleEndian", "LE", "big", "bigEndian", "BE" to "little" / "big"."""
    e = str(endianness).strip().lower().replace("_", "").replace("-", "")
    e = e.removesuffix("endian")
    return {"little": "little", "le": "little", "big": "big", "be": "big"}.get(e, e)


def _check_size(width: int, height: int, bits: int) -> int:
    """Validate the image size and return the expected packed byte count."""
    for label, value in (("width", width), ("height", height)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value <= 0:
            raise ValueError(f"{label} must be a positive integer number of pixels, got {value!r}")
    px_per_group, bytes_per_group = _GROUPS[bits]
    n = int(width) * int(height)
    if n % px_per_group:
        raise ValueError(
            f"{bits}-bit packing stores pixels in groups of {px_per_group}; "
            f"{width}x{height} = {n} pixels is not a multiple of {px_per_group}")
    return n // px_per_group * bytes_per_group


def packed_size(width: int, height: int, bits_per_pixel: int) -> int:
    """Number of bytes a ``width`` x ``height`` image takes at ``bits_per_pixel`` (10 or 12).

    Raises ``UnsupportedPacking`` for other bit depths and ``ValueError`` for bad sizes.
    """
    if bits_per_pixel not in _GROUPS:
        raise UnsupportedPacking(f"no packing implemented for {bits_per_pixel} bits per pixel")
    return _check_size(width, height, bits_per_pixel)


def _as_bytes_array(data: bytes | bytearray | memoryview | np.ndarray, expected: int,
                    what: str) -> np.ndarray:
    """View ``data`` as a flat uint8 array, checking its length against ``expected`` bytes."""
    if isinstance(data, np.ndarray):
        if data.dtype != np.uint8:
            raise ValueError(f"{what}: packed data array must be uint8, got dtype {data.dtype}")
        arr = data.reshape(-1)
    elif isinstance(data, bytes | bytearray | memoryview):
        arr = np.frombuffer(data, dtype=np.uint8)
    else:
        raise TypeError(f"{what}: packed data must be bytes or a uint8 numpy array, "
                        f"got {type(data).__name__}")
    if arr.size != expected:
        raise ValueError(f"{what}: expected {expected} bytes, got {arr.size} bytes")
    return arr


def _as_pixels(image: np.ndarray, bits: int) -> np.ndarray:
    """Flatten an integer image to uint16 after checking every value fits in ``bits`` bits."""
    arr = np.asarray(image)
    if arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"{bits}-bit packing needs an integer image, got dtype {arr.dtype}")
    if arr.ndim != 2:
        raise ValueError(f"{bits}-bit packing needs a 2-D (height, width) image, "
                         f"got shape {arr.shape}")
    _check_size(arr.shape[1], arr.shape[0], bits)
    limit = (1 << bits) - 1
    lo, hi = int(arr.min()), int(arr.max())
    if lo < 0 or hi > limit:
        raise ValueError(f"{bits}-bit packing holds values 0..{limit}; image has values in "
                         f"{lo}..{hi}")
    return arr.astype(np.uint16, copy=False).reshape(-1)


def unpack_10bit_le(data: bytes | np.ndarray, width: int, height: int) -> np.ndarray:
    """Decode Lytro Illum 10-bit little-endian packed raw data to ``uint16`` (height, width) DN.

    Raises ``ValueError`` if ``len(data)`` is not ``width * height * 5 / 4`` bytes or the pixel
    count is not a multiple of 4.
    """
    expected = _check_size(width, height, 10)
    groups = _as_bytes_array(data, expected, "10-bit little-endian unpack").reshape(-1, 5)
    out = np.take(_LOW_BITS_10, groups[:, 4], axis=0)  # (G, 4) low 2 bits of each pixel
    out |= np.left_shift(groups[:, :4], 2, dtype=np.uint16)
    return out.reshape(height, width)


def pack_10bit_le(image: np.ndarray) -> bytes:
    """Encode a (height, width) integer image with values 0..1023 in the Illum 10-bit packing.

    Raises ``ValueError`` for values outside 0..1023, non-integer dtypes, non-2-D arrays or a
    pixel count that is not a multiple of 4.
    """
    px = _as_pixels(image, 10).reshape(-1, 4)
    out = np.empty((px.shape[0], 5), dtype=np.uint8)
    np.right_shift(px, 2, out=out[:, :4], casting="unsafe")  # values < 256 after the shift
    lsb = px[:, 0] & 3
    for k in (1, 2, 3):
        lsb |= (px[:, k] & 3) << (2 * k)
    out[:, 4] = lsb
    return out.tobytes()


def unpack_12bit_be(data: bytes | np.ndarray, width: int, height: int) -> np.ndarray:
    """Decode Lytro F01 12-bit big-endian packed raw data to ``uint16`` (height, width) DN.

    Raises ``ValueError`` if ``len(data)`` is not ``width * height * 3 / 2`` bytes or the pixel
    count is odd.
    """
    expected = _check_size(width, height, 12)
    groups = _as_bytes_array(data, expected, "12-bit big-endian unpack").reshape(-1, 3)
    out = np.empty((groups.shape[0], 2), dtype=np.uint16)
    b1 = groups[:, 1].astype(np.uint16)
    out[:, 0] = (groups[:, 0].astype(np.uint16) << 4) | (b1 >> 4)
    out[:, 1] = ((b1 & 0x0F) << 8) | groups[:, 2]
    return out.reshape(height, width)


def pack_12bit_be(image: np.ndarray) -> bytes:
    """Encode a (height, width) integer image with values 0..4095 in the F01 12-bit packing.

    Raises ``ValueError`` for values outside 0..4095, non-integer dtypes, non-2-D arrays or an
    odd pixel count.
    """
    px = _as_pixels(image, 12).reshape(-1, 2)
    out = np.empty((px.shape[0], 3), dtype=np.uint8)
    out[:, 0] = px[:, 0] >> 4
    out[:, 1] = ((px[:, 0] & 0x0F) << 4) | (px[:, 1] >> 8)
    out[:, 2] = px[:, 1] & 0xFF
    return out.tobytes()


def _select(bits_per_pixel: int, endianness: str) -> int:
    """Return 10 or 12 for a supported packing, else raise ``UnsupportedPacking``."""
    e = _normalise_endianness(endianness)
    if bits_per_pixel == 10 and e == "little":
        return 10
    if bits_per_pixel == 12 and e == "big":
        return 12
    raise UnsupportedPacking(
        f"unsupported raw packing: {bits_per_pixel} bits per pixel, {endianness!r} endian "
        "(supported: 10-bit little-endian (Lytro Illum), 12-bit big-endian (Lytro F01))")


def unpack(data: bytes | np.ndarray, width: int, height: int, bits_per_pixel: int,
           endianness: str) -> np.ndarray:
    """Decode packed raw data by its metadata ``bitsPerPixel`` and ``endianness``.

    Returns ``uint16`` (height, width) DN. Raises ``UnsupportedPacking`` for any packing other
    than 10-bit little-endian or 12-bit big-endian, ``ValueError`` on a size mismatch.
    """
    if _select(bits_per_pixel, endianness) == 10:
        return unpack_10bit_le(data, width, height)
    return unpack_12bit_be(data, width, height)


def pack(image: np.ndarray, bits_per_pixel: int, endianness: str) -> bytes:
    """Encode ``image`` in the packing named by ``bits_per_pixel`` and ``endianness``.

    Raises ``UnsupportedPacking`` like ``unpack`` and ``ValueError`` for out-of-range values.
    """
    if _select(bits_per_pixel, endianness) == 10:
        return pack_10bit_le(image)
    return pack_12bit_be(image)
