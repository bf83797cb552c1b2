"""Benchmark the Lytro raw packings and the LFR container at full sensor size.

Run: ``python benchmarks/bench_lfr.py [--repeats N]``. Prints the median wall time of each
operation (ms), throughput, and the ratio against imageio's own Lytro decoder on the same bytes.
Target from the design brief: a full Illum 7728 x 5368 10-bit unpack well under 500 ms.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a source checkout

from rlff.lytro.container import read_lfr  # noqa: E402
from rlff.lytro.container_write import write_lfr  # noqa: E402
from rlff.lytro.packing import (  # noqa: E402
    pack_10bit_le,
    pack_12bit_be,
    unpack_10bit_le,
    unpack_12bit_be,
)

ILLUM_H, ILLUM_W = 5368, 7728
F01_H, F01_W = 3280, 3280


def _median_ms(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of ``fn()`` over ``repeats`` runs after one warm-up run, in ms."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def _row(label: str, ms: float, n_bytes: int | None = None, note: str = "") -> None:
    rate = f"{n_bytes / ms / 1e3:8.0f} MB/s" if n_bytes else " " * 13
    print(f"{label:<44s} {ms:9.1f} ms  {rate}  {note}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=5, help="timed runs per operation")
    args = parser.parse_args()
    r = args.repeats
    rng = np.random.default_rng(0)

    img10 = rng.integers(0, 1024, (ILLUM_H, ILLUM_W), dtype=np.uint16)
    packed10 = pack_10bit_le(img10)
    img12 = rng.integers(0, 4096, (F01_H, F01_W), dtype=np.uint16)
    packed12 = pack_12bit_be(img12)
    assert np.array_equal(unpack_10bit_le(packed10, ILLUM_W, ILLUM_H), img10)
    assert np.array_equal(unpack_12bit_be(packed12, F01_W, F01_H), img12)

    print(f"Illum 10-bit: {ILLUM_W}x{ILLUM_H}, {len(packed10) / 1e6:.1f} MB packed; "
          f"F01 12-bit: {F01_W}x{F01_H}, {len(packed12) / 1e6:.1f} MB packed; "
          f"median of {r} runs")
    t_unpack10 = _median_ms(lambda: unpack_10bit_le(packed10, ILLUM_W, ILLUM_H), r)
    _row("unpack_10bit_le (Illum)", t_unpack10, len(packed10),
         "PASS (< 500 ms)" if t_unpack10 < 500 else "MISS (>= 500 ms target)")
    _row("pack_10bit_le (Illum)", _median_ms(lambda: pack_10bit_le(img10), r), len(packed10))
    t_unpack12 = _median_ms(lambda: unpack_12bit_be(packed12, F01_W, F01_H), r)
    _row("unpack_12bit_be (F01)", t_unpack12, len(packed12))
    _row("pack_12bit_be (F01)", _median_ms(lambda: pack_12bit_be(img12), r), len(packed12))

    try:
        from imageio.plugins.lytro import LytroF01RawFormat, LytroIllumRawFormat
    except ImportError:
        print("imageio not installed: skipping the comparison with its decoder")
    else:
        def imageio10() -> object:
            raw = np.frombuffer(packed10, dtype=np.uint8).astype(np.uint16)
            return LytroIllumRawFormat.rearrange_bits(raw)

        def imageio12() -> object:
            raw = np.frombuffer(packed12, dtype=np.uint8).astype(np.uint16)
            return LytroF01RawFormat.rearrange_bits(raw)

        t_ii10 = _median_ms(imageio10, max(1, r // 2))
        _row("imageio rearrange_bits (Illum, float64 out)", t_ii10, len(packed10),
             f"ours is {t_ii10 / t_unpack10:.1f}x faster")
        t_ii12 = _median_ms(imageio12, max(1, r // 2))
        _row("imageio rearrange_bits (F01, float64 out)", t_ii12, len(packed12),
             f"ours is {t_ii12 / t_unpack12:.1f}x faster")

    meta = {"image": {"width": ILLUM_W, "height": ILLUM_H,
                      "pixelPacking": {"bitsPerPixel": 10, "endianness": "little"}}}
    lfr_bytes = write_lfr(packed10, meta, {"camera": {"serialNumber": "bench"}})
    print(f"LFR container: {len(lfr_bytes) / 1e6:.1f} MB, 11 LFC + 1 LFM sections")
    _row("write_lfr (packed bytes in)", _median_ms(lambda: write_lfr(packed10, meta), r),
         len(lfr_bytes))
    _row("read_lfr verify=True (bytes in)", _median_ms(lambda: read_lfr(lfr_bytes), r),
         len(lfr_bytes))
    _row("read_lfr verify=False (bytes in)",
         _median_ms(lambda: read_lfr(lfr_bytes, verify=False), r), len(lfr_bytes))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.lfr"
        path.write_bytes(lfr_bytes)
        t_ours = _median_ms(lambda: read_lfr(path).raw_pixels(), r)
        _row("read_lfr(path).raw_pixels()", t_ours, len(lfr_bytes))
        try:
            import imageio
        except ImportError:
            return

        def imageio_read() -> object:
            reader = imageio.get_reader(path, format="lytro-lfr", include_thumbnail=False)
            try:
                return reader.get_data(0)
            finally:
                reader.close()

        t_ii = _median_ms(imageio_read, max(1, r // 2))
        _row("imageio get_reader(lytro-lfr).get_data(0)", t_ii, len(lfr_bytes),
             f"ours (with SHA-1 check) is {t_ii / t_ours:.1f}x faster")


if __name__ == "__main__":
    main()
