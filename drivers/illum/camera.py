"""Lytro Illum driver: ADB shell commands over USB (adb-shell + our pyusb transport,
:mod:`drivers.illum.usb_adb_transport`).

The Illum runs Android. With ADB enabled (hold AEL and half-press the Lytro button while
switching on) it is remote-controlled by shell commands: ``lyt captureBlocking 0`` exposes and
returns when the picture buffer is written, ``model set iso 100`` / ``shutterSpeed 0.01`` /
``exposureMode EXPOSURE_MANUAL`` / ``focusPos`` / ``zoomPos`` / ``InactivityTimeoutSeconds 0``
change settings, ``state get shotsremaining`` and ``batgauge`` report the card and battery.
Pictures land on the SD card as ``/storage/sdcard1/DCIM/100PHOTO/IMG_NNNN.LFR`` (later folders
``200PHOTO``...). A capture lists the DCIM folders before and after the command, pulls the new
file through the ADB sync service, checks its LFR container SHA-1s and optionally deletes it.

ADB key: adb-shell signs the camera's auth token with an RSA key; the default
``~/.android/adbkey`` is the one the platform-tools ``adb`` uses, so a computer already allowed
by ``adb`` is allowed here too. If the file is missing it is generated (2048-bit RSA, PEM) and
the camera asks once, on its screen, to allow it.

Every adb-shell / pyusb call goes through :meth:`IllumCamera._seam`, which converts library
errors into :mod:`drivers.errors` types; the transport converts pyusb errors itself.

Hostile input: every shell argument is quoted (:func:`shell_command`), config paths are
plain absolute paths (:data:`CAMERA_PATH_RE`), device file names must match exactly
(``fullmatch``: ``"100PHOTO\\n"`` is not a photo folder), a download may not grow past the
size the camera announced nor run longer than its time cap (:class:`CappedBuffer`), and the
calibration walk is bounded in depth and folder count (a directory loop ends in CameraError).
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import re
import shlex
import stat
import tarfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from pydantic import Field, field_validator

from drivers.base import CameraInfo, CapturedFile, LightFieldCamera
from drivers.clock import Clock
from drivers.errors import (
    CameraAuthRejected,
    CameraDisconnected,
    CameraError,
    CameraNotFound,
    CaptureTimeout,
    CardFull,
    CorruptCapture,
    DownloadInterrupted,
    DriverError,
)
from drivers.registry import CAMERAS, BuildContext
from drivers.settings import CameraSettings, ExposureSettings

_LOG = logging.getLogger(__name__)
T = TypeVar("T")

EXPOSURE_MODES = {"manual": "EXPOSURE_MANUAL", "auto": "EXPOSURE_PROGRAM",
                  "iso_priority": "EXPOSURE_ISO_PRIORITY",
                  "shutter_priority": "EXPOSURE_SHUTTER_PRIORITY"}
MAX_FOCUS_STEP, MAX_ZOOM_STEP = 1645, 1522  # user step ranges; model values are step / max
PHOTO_DIR_RE = re.compile(r"\d{3}PHOTO")  # use with fullmatch (``$`` matches before "\n")
PICTURE_RE = re.compile(r"IMG_\d{4}\.LFR", re.IGNORECASE)  # fullmatch too
#: An absolute camera path of plain components (no spaces, quotes, ``$``, ``;``, ``..``).
CAMERA_PATH_RE = re.compile(r"(/[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}){1,16}")
MAX_CALIBRATION_DEPTH, MAX_CALIBRATION_DIRS, MAX_CALIBRATION_FILES = 8, 500, 10_000
ProgressCallback = Callable[[str, int, int], None]


class IllumSettings(CameraSettings):
    """Illum over USB/ADB. Times in seconds."""

    serial: str | None = Field(None, pattern=r"^[A-Za-z0-9_-]{1,64}$",
                               description="USB serial (e.g. B5151500123); None = first")
    usb_product_id: int | None = Field(None, ge=0, le=0xFFFF,
                                       description="restrict to this USB product id")
    adb_key_path: str = Field("~/.android/adbkey", min_length=1, max_length=4096,
                              description="RSA private key; '.pub' beside it; made if absent")
    delete_after_download: bool = False
    download_retries: int = Field(2, ge=0, le=10,
                                  description="extra attempts after a failed pull")
    dcim_root: str = "/storage/sdcard1/DCIM"
    calibration_dirs: tuple[str, ...] = Field(("/unitdata",), max_length=8)
    usb_timeout_s: float = Field(1.0, gt=0, le=60, description="one USB bulk transfer")
    command_timeout_s: float = Field(10.0, gt=0, le=600,
                                     description="an ordinary shell command")
    auth_timeout_s: float = Field(30.0, gt=0, le=600,
                                  description="time to press 'allow' on the camera")
    download_stall_timeout_s: float = Field(10.0, gt=0, le=600,
                                            description="no data this long = stall")
    download_min_rate_mb_s: float = Field(
        0.5, gt=0, le=1000, description="a download slower than this on average is cut "
        "(time cap = stall timeout + announced size / this rate)")
    max_picture_mb: float = Field(200.0, gt=0, le=4096,
                                  description="refuse a picture announced larger than this")
    disable_inactivity_timeout: bool = True
    verify_download: bool = Field(True, description="check the LFR SHA-1s of each download")

    @field_validator("dcim_root")
    @classmethod
    def _plain_path(cls, value: str) -> str:
        return _camera_path(value)

    @field_validator("calibration_dirs")
    @classmethod
    def _plain_paths(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        return tuple(_camera_path(v) for v in value)


def _camera_path(value: str) -> str:
    """A plain absolute camera path (it ends up in shell commands); ValueError otherwise."""
    trimmed = value.rstrip("/") if value != "/" else value
    if not CAMERA_PATH_RE.fullmatch(trimmed) or any(
            part in (".", "..") for part in trimmed.split("/")):
        raise ValueError(f"{value!r} is not a plain absolute camera path (letters, digits, "
                         "'_', '.', '-' between slashes; no '..', spaces or shell characters)")
    return trimmed


def shell_command(*args: object) -> str:
    """One shell command line with every argument quoted (``shlex.quote``)."""
    return " ".join(shlex.quote(str(a)) for a in args)


class CappedBuffer(io.BytesIO):
    """The download target: raises DownloadInterrupted as soon as more than ``size`` bytes
    arrive or ``deadline_s`` (from creation, read with ``clock``) has passed, so an endless
    or inflated transfer is cut without buffering it."""

    def __init__(self, path: str, size: int, deadline_s: float,
                 clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__()
        self.path, self.size, self.clock = path, size, clock
        self.deadline_s = deadline_s
        self._end = clock() + deadline_s

    def write(self, data: Any) -> int:
        if self.tell() + len(data) > self.size:
            raise DownloadInterrupted(f"{self.path}: the camera sent more than the {self.size} "
                                      "bytes it announced; download cut")
        if self.clock() > self._end:
            raise DownloadInterrupted(f"{self.path}: the download did not finish within "
                                      f"{self.deadline_s:.0f} s (its time cap)")
        return super().write(data)


@dataclass(frozen=True)
class UsbBusOverride:
    """A pyusb backend to open the camera on instead of the system's USB (an emulated bus)."""

    backend: Any


@CAMERAS.register("illum", IllumSettings)
class IllumCamera(LightFieldCamera):
    """A Lytro Illum on USB. ``usb_backend`` (a pyusb backend) is for tests and simulation;
    a :class:`BuildContext` may carry one as a :class:`UsbBusOverride`."""

    settings: IllumSettings

    def __init__(self, settings: IllumSettings, context: BuildContext | Clock, *,
                 usb_backend: Any = None, progress: ProgressCallback | None = None) -> None:
        clock = context.clock if isinstance(context, BuildContext) else context
        super().__init__(settings, clock)
        if usb_backend is None and isinstance(context, BuildContext):
            override = context.get(UsbBusOverride)
            usb_backend = override.backend if override else None
        self.usb_backend = usb_backend
        self.progress = progress
        self._adb: Any = None
        self._transport: Any = None

    # ---- the one library seam -------------------------------------------------------------
    def _seam(self, what: str, fn: Callable[..., T], *args: Any,
              on_timeout: type[CameraError] = CameraDisconnected,
              on_protocol: type[CameraError] = CameraDisconnected, **kwargs: Any) -> T:
        """Call an adb-shell function, converting its exceptions to drivers.errors types."""
        from adb_shell import exceptions as ax

        try:
            return fn(*args, **kwargs)
        except DriverError:
            raise
        except ax.AdbTimeoutError as exc:
            raise on_timeout(f"{what}: the camera did not answer in time ({exc})") from exc
        except ax.DeviceAuthError as exc:
            raise CameraAuthRejected(f"{what}: {exc}") from exc
        except (ax.InvalidChecksumError, ax.InvalidCommandError, ax.InvalidResponseError,
                ax.AdbCommandFailureException) as exc:
            raise on_protocol(f"{what}: broken ADB exchange ({type(exc).__name__}: {exc})") \
                from exc
        except ax.AdbConnectionError as exc:
            raise CameraDisconnected(f"{what}: no ADB connection ({exc}); reconnect") from exc
        except (OSError, ValueError) as exc:
            raise CameraError(f"{what}: {type(exc).__name__}: {exc}") from exc

    # ---- connection -----------------------------------------------------------------------
    def _load_signer(self) -> Any:
        from adb_shell.auth.keygen import keygen
        from adb_shell.auth.sign_pythonrsa import PythonRSASigner

        key = Path(os.path.expanduser(self.settings.adb_key_path))
        pub = key.with_name(key.name + ".pub")
        try:
            if not key.exists():
                key.parent.mkdir(parents=True, exist_ok=True)
                keygen(str(key))
                key.chmod(0o600)
                _LOG.warning("generated a new ADB key %s; the camera will ask once on its "
                             "screen to allow this computer", key)
            return PythonRSASigner(pub.read_text(), key.read_text())
        except (OSError, ValueError) as exc:
            raise CameraError(f"cannot load or create the ADB key {key} (and {pub}): {exc}; "
                              f"fix adb_key_path or the file permissions") from exc

    def _open_adb(self) -> None:
        """USB + ADB handshake (CNXN/AUTH). Raises CameraNotFound, CameraPermissionDenied,
        CameraAuthRejected, CameraDisconnected."""
        from adb_shell.adb_device import AdbDevice

        from drivers.illum.usb_adb_transport import UsbAdbTransport

        s = self.settings
        self._close_adb()
        signer = self._load_signer()
        transport = UsbAdbTransport(serial=s.serial, product_id=s.usb_product_id,
                                    backend=self.usb_backend, default_timeout_s=s.usb_timeout_s)
        adb = AdbDevice(transport, default_transport_timeout_s=s.usb_timeout_s,
                        banner="rlff-capture")
        prompted: list[bool] = []

        def on_prompt(_device: Any) -> None:
            prompted.append(True)
            _LOG.warning("the camera does not know this ADB key yet: confirm 'Allow USB "
                         "debugging' on its screen within %g s", s.auth_timeout_s)

        try:
            self._seam("ADB handshake", adb.connect, rsa_keys=[signer],
                       transport_timeout_s=s.usb_timeout_s, auth_timeout_s=s.auth_timeout_s,
                       read_timeout_s=s.command_timeout_s, auth_callback=on_prompt)
        except CameraDisconnected as exc:
            transport.close()
            if prompted:
                raise CameraAuthRejected(
                    f"the camera did not accept the ADB key {s.adb_key_path} within "
                    f"{s.auth_timeout_s:.0f} s: confirm 'Allow USB debugging' on the camera "
                    f"screen (tick 'always allow'), or power-cycle it with ADB enabled") from exc
            raise
        except DriverError:
            transport.close()
            raise
        self._adb, self._transport = adb, transport

    def _close_adb(self) -> None:
        adb, self._adb, self._transport = self._adb, None, None
        if adb is not None:
            with contextlib.suppress(Exception):  # closing a dead device must not raise
                adb.close()

    def connect(self) -> None:
        """Open USB, authenticate, disable auto power-off, apply :attr:`exposure`."""
        self._open_adb()
        self._connected = True
        try:
            if self.settings.disable_inactivity_timeout:
                self._shell(shell_command("model", "set", "InactivityTimeoutSeconds", 0))
            self._send_exposure(self.exposure)
        except DriverError:
            self.disconnect()
            raise

    def disconnect(self) -> None:
        self._connected = False
        self._close_adb()

    def _reconnect(self, why: str) -> None:
        _LOG.warning("reconnecting to the Illum: %s", why)
        try:
            self._open_adb()
        except CameraNotFound as exc:
            self._connected = False
            raise CameraDisconnected(f"the camera went away ({why}) and is no longer on USB: "
                                     f"check the cable and power") from exc

    # ---- commands -------------------------------------------------------------------------
    def _shell(self, command: str, timeout_s: float | None = None,
               on_timeout: type[CameraError] = CameraDisconnected) -> str:
        """Run a shell command; output with CRLF normalised. Blocks up to ``timeout_s``."""
        self._require_connected()
        if self._adb is None:
            raise CameraDisconnected("the ADB connection was lost; call connect() again")
        t = timeout_s or self.settings.command_timeout_s
        out = self._seam(f"shell `{command}`", self._adb.shell, command, read_timeout_s=t,
                         timeout_s=t, on_timeout=on_timeout)
        text = str(out).replace("\r\n", "\n")
        if re.search(r"^\S*sh: .*not found", text, re.MULTILINE):
            raise CameraError(f"`{command}` is not available on this device ({text.strip()}); "
                              f"is it a Lytro Illum?")
        return text

    def _send_exposure(self, exposure: ExposureSettings) -> None:
        """Send exposure mode, ISO, shutter (s), EV bias, zoom and focus steps."""
        cmds = [("exposureMode", EXPOSURE_MODES[exposure.mode])]
        if exposure.mode in ("manual", "iso_priority"):
            cmds.append(("iso", f"{exposure.iso}"))
        if exposure.mode in ("manual", "shutter_priority"):
            cmds.append(("shutterSpeed", f"{exposure.shutter_s:.6g}"))
        if exposure.mode != "manual":
            cmds.append(("ExposureCompensation", f"{exposure.ev_bias:g}"))
        for step, top, key in ((exposure.zoom_step, MAX_ZOOM_STEP, "zoomPos"),
                               (exposure.focus_step, MAX_FOCUS_STEP, "focusPos")):
            if step is None:
                continue
            if not 1 <= step <= top:
                raise CameraError(f"{key} step {step} is outside the Illum's range 1..{top}")
            cmds.append((key, f"{step / top:.6f}"))
        for key, value in cmds:
            self._shell(shell_command("model", "set", key, value))

    def _shots_remaining(self) -> int | None:
        """The camera's count, sign included (a negative count means no room); None when the
        reply holds no integer."""
        m = re.search(r"(?<![\w.])([-+]?\d{1,12})(?![\w.])",
                      self._shell(shell_command("state", "get", "shotsremaining")))
        return int(m.group(1)) if m else None

    def _list(self, path: str) -> list[tuple[str, int, int]]:
        """``(name, mode, size)`` of a camera directory via sync LIST ([] if absent)."""
        self._require_connected()
        entries = self._seam(f"listing {path}", self._adb.list, path,
                             read_timeout_s=self.settings.command_timeout_s)
        out = []
        for e in entries:
            raw = e.filename
            name = bytes(raw).decode("utf-8", "replace") if isinstance(raw, bytes | bytearray) \
                else str(raw)
            if name in (".", "..") or not name or "/" in name or "\0" in name:
                continue
            out.append((name, int(e.mode), int(e.size)))
        return out

    def list_pictures(self) -> dict[str, int]:
        """Every ``IMG_NNNN.LFR`` under the DCIM root: camera path -> size in bytes."""
        root = self.settings.dcim_root.rstrip("/")
        found: dict[str, int] = {}
        for name, mode, _ in self._list(root):
            if stat.S_ISDIR(mode) and PHOTO_DIR_RE.fullmatch(name):
                for fname, fmode, size in self._list(f"{root}/{name}"):
                    if stat.S_ISREG(fmode) and PICTURE_RE.fullmatch(fname):
                        found[f"{root}/{name}/{fname}"] = size
        return found

    def capture(self, timeout_s: float | None = None) -> CapturedFile:
        """Expose with ``lyt captureBlocking 0``, download and verify the new LFR.

        ``exposure_host_*_ns`` is when the capture command was sent (ADB latency makes this
        good to tens of ms; use a sync box for better). Raises CardFull, CaptureTimeout,
        DownloadInterrupted, CorruptCapture, CameraDisconnected."""
        timeout = timeout_s or self.settings.capture_timeout_s
        shots = self._shots_remaining()
        if shots is not None and shots <= 0:
            raise CardFull(f"the camera's SD card is full ({shots} shots remaining): download "
                           "and delete pictures or insert an empty card")
        before = self.list_pictures()
        t_mono, t_wall = self.clock.monotonic_ns(), self.clock.wall_ns()
        out = self._shell(shell_command("lyt", "captureBlocking", 0), timeout_s=timeout,
                          on_timeout=CaptureTimeout)
        t_done = self.clock.monotonic_ns()
        after = self.list_pictures()
        new = sorted(set(after) - set(before))
        if not new:
            shots = self._shots_remaining()
            if "full" in out.lower() or (shots is not None and shots <= 0):
                raise CardFull(f"the camera's SD card is full, no picture was saved "
                               f"({out.strip() or 'no output'})")
            raise CaptureTimeout(f"the capture command returned but no new LFR appeared under "
                                 f"{self.settings.dcim_root} ({out.strip() or 'no output'})")
        path = new[-1]
        data, attempts = self._download(path, after[path])
        if self.settings.delete_after_download:
            self._shell(shell_command("rm", path))
        return CapturedFile(
            filename=path.rsplit("/", 1)[-1], data=data, exposure_host_monotonic_ns=t_mono,
            exposure_host_wall_ns=t_wall, camera_path=path,
            info={"capture_returned_host_monotonic_ns": t_done, "download_attempts": attempts,
                  "deleted_from_card": self.settings.delete_after_download,
                  "exposure_time_source": "capture_command_sent"})

    def _download(self, path: str, size: int) -> tuple[bytes, int]:
        """Pull ``path`` (``size`` bytes) with retries; returns (data, attempts used)."""
        attempts = self.settings.download_retries + 1
        last: CameraError | None = None
        for attempt in range(1, attempts + 1):
            try:
                data = self._pull(path, size)
                if self.settings.verify_download:
                    self._verify(path, data)
                return data, attempt
            except (DownloadInterrupted, CorruptCapture, CameraDisconnected) as exc:
                last = exc
                _LOG.warning("download of %s failed (attempt %d/%d): %s", path, attempt,
                             attempts, exc)
                if attempt < attempts:
                    self._reconnect(f"retrying the download of {path}")
        assert last is not None
        raise type(last)(f"{path} could not be downloaded intact in {attempts} attempt(s): "
                         f"{last}; the file is still on the card") from last

    def _pull(self, path: str, size: int) -> bytes:
        """Download ``path`` of announced ``size`` bytes. Raises DownloadInterrupted (also
        when the camera sends more than ``size`` or takes longer than the time cap),
        CorruptCapture for an announced size above ``max_picture_mb``."""
        if self._adb is None:
            raise CameraDisconnected("the ADB connection was lost")
        s = self.settings
        if not 0 <= size <= s.max_picture_mb * 1e6:
            raise CorruptCapture(f"{path}: the camera announces {size} bytes, more than "
                                 f"max_picture_mb={s.max_picture_mb:g}; not downloaded")
        done = [0]

        def on_chunk(_path: str, nbytes: int, total: int) -> None:
            done[0] += nbytes
            if self.progress is not None:
                self.progress(path, done[0], total)

        buf = CappedBuffer(path, size, s.download_stall_timeout_s
                           + size / (s.download_min_rate_mb_s * 1e6))
        self._seam(f"downloading {path}", self._adb.pull, path, buf, progress_callback=on_chunk,
                   read_timeout_s=self.settings.download_stall_timeout_s,
                   on_timeout=DownloadInterrupted, on_protocol=DownloadInterrupted)
        data = buf.getvalue()
        if len(data) != size:
            raise DownloadInterrupted(f"received {len(data)} of {size} bytes of {path}")
        return data

    @staticmethod
    def _verify(path: str, data: bytes) -> None:
        from rlff.lytro.container import LfrFormatError, read_lfr

        try:
            read_lfr(data, verify=True)
        except LfrFormatError as exc:
            raise CorruptCapture(f"{path} failed its LFR integrity check: {exc}") from exc

    def pull_file(self, path: str) -> bytes:
        """Download any camera file (no LFR check), with the configured retries."""
        entries = {n: s for n, _, s in self._list(path.rsplit("/", 1)[0] or "/")}
        name = path.rsplit("/", 1)[-1]
        if name not in entries:
            raise CameraError(f"{path} does not exist on the camera")
        attempts = self.settings.download_retries + 1
        for attempt in range(1, attempts + 1):
            try:
                return self._pull(path, entries[name])
            except (DownloadInterrupted, CameraDisconnected):
                if attempt == attempts:
                    raise
                self._reconnect(f"retrying the download of {path}")
        raise AssertionError("unreachable")

    # ---- information ----------------------------------------------------------------------
    def info(self) -> CameraInfo:
        """Model, USB serial, firmware, battery (%) and shots remaining."""
        battery = re.search(r"(?<![\d.])(\d{1,3}(?:\.\d{1,3})?)\s*percent charged",
                            self._shell(shell_command("batgauge")))
        level = float(battery.group(1)) if battery else None
        firmware = self._shell(shell_command("getprop", "ro.build.display.id")).strip()[:200]
        serial = (self._transport.device_serial if self._transport else None) or ""
        return CameraInfo(model="Lytro ILLUM", serial=serial, firmware=firmware,
                          battery_percent=level if level is not None and level <= 100
                          else None,
                          shots_remaining=self._shots_remaining())

    def calibration_archive(self) -> bytes | None:
        """The first ``calibration_dirs`` entry that exists and holds files, as a tar (paths
        relative to it); None when none does. Blocks while downloading. Raises CameraError
        when the folder tree is deeper than 8 levels or has more than 500 folders or 10,000
        files (a directory loop on the card): a partial calibration is never returned."""
        for root in self.settings.calibration_dirs:
            files = self._walk_calibration(root.rstrip("/"))
            if not files:
                continue
            out = io.BytesIO()
            with tarfile.open(fileobj=out, mode="w") as tar:
                for path, mode in sorted(files):
                    data = self.pull_file(path)
                    member = tarfile.TarInfo(path[len(root.rstrip("/")) + 1:])
                    member.size, member.mode = len(data), stat.S_IMODE(mode)
                    tar.addfile(member, io.BytesIO(data))
            return out.getvalue()
        return None

    def _walk_calibration(self, root: str) -> list[tuple[str, int]]:
        files: list[tuple[str, int]] = []
        stack, folders = [(root, 0)], 0
        while stack:
            d, depth = stack.pop()
            folders += 1
            if depth > MAX_CALIBRATION_DEPTH or folders > MAX_CALIBRATION_DIRS:
                raise CameraError(f"the calibration folder {root} is deeper than "
                                  f"{MAX_CALIBRATION_DEPTH} levels or has more than "
                                  f"{MAX_CALIBRATION_DIRS} folders (a directory loop at {d}?); "
                                  "not downloaded")
            for name, mode, _ in self._list(d):
                if stat.S_ISDIR(mode):
                    stack.append((f"{d}/{name}", depth + 1))
                elif stat.S_ISREG(mode):
                    files.append((f"{d}/{name}", mode))
            if len(files) > MAX_CALIBRATION_FILES:
                raise CameraError(f"the calibration folder {root} holds more than "
                                  f"{MAX_CALIBRATION_FILES} files; not downloaded")
        return files
