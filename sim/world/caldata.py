"""Write simulated white images in the Illum's own calibration layout.

An Illum ``caldata-<serial>.tar`` holds white images ``MOD_NNNN.RAW`` (packed 10-bit little-endian
sensor data, no container) each with a ``MOD_NNNN.TXT`` (frame metadata JSON, "master" schema
as in the real ``lenslet_whiteimage.TXT``), taken at several zoom / focus steps. We also write a
``manifest.json`` listing (file, zoomStep, focusStep, serial).
"""

from __future__ import annotations

import io
import json
import tarfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from rlff.lytro.packing import pack_10bit_le


class WhiteImageCamera(Protocol):
    """What writing white images needs of a camera model (the lenslet camera)."""

    def metadata(self, serial: str, zoom_step: int | None, focus_step: int | None
                 ) -> dict[str, Any]: ...

    def private_metadata(self, serial: str) -> dict[str, Any]: ...

    def white_image(self, zoom_step: int) -> np.ndarray: ...


def white_image_txt(camera: WhiteImageCamera, serial: str, zoom_step: int,
                    focus_step: int) -> dict[str, Any]:
    """Metadata of one white image in the "master" layout of a real Illum ``MOD_NNNN.TXT``."""
    md = camera.metadata(serial, zoom_step, focus_step)
    image = md["image"]
    image["rawDetails"] = {"pixelPacking": image.pop("pixelPacking"),
                           "pixelFormat": image.pop("pixelFormat"),
                           "mosaic": image.pop("mosaic")}
    image["representation"] = "rawPacked"
    md["type"] = "lightField"
    frame = {"frame": {"metadata": md, "privateMetadata": camera.private_metadata(serial),
                       "imageRef": "unknown"},
             "parameters": {"vendorContent": {"com.lytro.tags": {"darkFrame": False,
                                                                 "modulationFrame": True}}}}
    return {"master": {"version": {"major": 1, "minor": 0},
                       "picture": {"frameArray": [frame], "viewArray": [],
                                   "derivationArray": []}}}


def caldata_files(camera: WhiteImageCamera, steps: Sequence[tuple[int, int]],
                  serial: str = "SIM0000001") -> dict[str, bytes]:
    """{file name: bytes} of the archive (white images rendered once per zoom step)."""
    files: dict[str, bytes] = {}
    manifest = []
    whites: dict[int, bytes] = {}
    for n, (zoom, focus) in enumerate(steps):
        if zoom not in whites:
            whites[zoom] = pack_10bit_le(camera.white_image(zoom_step=zoom))
        name = f"MOD_{n:04d}"
        files[f"{name}.RAW"] = whites[zoom]
        files[f"{name}.TXT"] = json.dumps(white_image_txt(camera, serial, zoom, focus),
                                          indent=1).encode()
        manifest.append({"file": f"{name}.RAW", "zoomStep": zoom, "focusStep": focus,
                         "serial": serial})
    files["manifest.json"] = json.dumps({"serial": serial, "whiteImages": manifest},
                                        indent=1).encode()
    return files


def caldata_tar(camera: WhiteImageCamera, steps: Sequence[tuple[int, int]],
                serial: str = "SIM0000001") -> bytes:
    """The calibration archive as tar bytes (deterministic: fixed mtimes)."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        for name, data in caldata_files(camera, steps, serial).items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            info.mtime = 0
            tar.addfile(info, io.BytesIO(data))
    return buf.getvalue()


def write_caldata_folder(camera: WhiteImageCamera, folder: str | Path,
                         steps: Sequence[tuple[int, int]], serial: str = "SIM0000001") -> Path:
    """Write the archive's files into ``folder`` (created); returns the folder."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for name, data in caldata_files(camera, steps, serial).items():
        (folder / name).write_bytes(data)
    return folder
