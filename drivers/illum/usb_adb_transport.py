"""An adb-shell transport over pyusb for the Lytro Illum (or any ADB device).

adb-shell speaks the ADB protocol; this class only moves bytes: it finds the USB device,
claims its ADB interface (class 0xFF, subclass 0x42, protocol 0x01) and does bulk transfers on
its two bulk endpoints. The pyusb backend is injectable (``backend=``), so tests run this exact
code against a fake backend (``sim/fake_usb.py``) that carries an ADB device emulator.

pyusb errors are converted here, at the one USB seam, into :mod:`drivers.errors` types:

* no matching device            -> :class:`CameraNotFound` (lists every USB device seen)
* ``errno 13`` (EACCES)         -> :class:`CameraPermissionDenied` (install the udev rule)
* ``errno 16`` (EBUSY)          -> :class:`CameraError` (another ``adb`` server owns it)
* disconnect / write time-out   -> :class:`CameraDisconnected`

A *read* time-out is not an error here: :meth:`bulk_read` returns ``b""`` and adb-shell's own
``read_timeout_s`` decides when waiting has lasted too long (the camera driver turns that into
CaptureTimeout or DownloadInterrupted depending on what it was waiting for).
"""

from __future__ import annotations

import contextlib
import errno
import logging
from typing import Any

from drivers.errors import CameraDisconnected, CameraError, CameraNotFound, CameraPermissionDenied

try:  # adb-shell >= 0.4.5 renamed the sync base class
    from adb_shell.transport.base_transport import BaseTransportSync as _BaseTransport
except ImportError:  # pragma: no cover - depends on the installed adb-shell
    from adb_shell.transport.base_transport import BaseTransport as _BaseTransport

_LOG = logging.getLogger(__name__)

LYTRO_VENDOR_ID = 0x24CF
ADB_CLASS, ADB_SUBCLASS, ADB_PROTOCOL = 0xFF, 0x42, 0x01
UDEV_HINT = ('install a udev rule, e.g. /etc/udev/rules.d/51-lytro-illum.rules containing '
             'SUBSYSTEM=="usb", ATTR{idVendor}=="24cf", MODE="0660", GROUP="plugdev", '
             'TAG+="uaccess" ; then `sudo udevadm control --reload-rules && sudo udevadm '
             'trigger`, add yourself to plugdev and re-plug the camera')
_GONE_ERRNOS = {errno.ENODEV, errno.EIO, errno.EPIPE, errno.ENOENT, errno.ESHUTDOWN}


def _errno_of(exc: BaseException) -> int | None:
    return getattr(exc, "errno", None)


def describe_device(dev: Any) -> str:
    """``"24cf:00a1 bus 1 addr 5 'Lytro' 'ILLUM' serial B515..."``; strings only if readable."""
    text = f"{int(dev.idVendor):04x}:{int(dev.idProduct):04x} bus {dev.bus} addr {dev.address}"
    for attr in ("manufacturer", "product", "serial_number"):
        try:
            value = getattr(dev, attr)
        except Exception:  # strings need an open device; permissions may deny
            continue
        if value:
            text += f" {attr.replace('_number', '')}={value!r}"
    return text


class UsbAdbTransport(_BaseTransport):
    """Bulk-transfer byte pipe to an ADB interface, found by vendor id (and serial).

    ``backend`` is a pyusb backend (``usb.backend.IBackend``); None lets pyusb pick libusb.
    Timeouts passed by adb-shell are in seconds; ``default_timeout_s`` is used when it passes
    None. All methods raise only :mod:`drivers.errors` types.
    """

    def __init__(self, vendor_id: int = LYTRO_VENDOR_ID, product_id: int | None = None,
                 serial: str | None = None, backend: Any = None,
                 default_timeout_s: float = 1.0) -> None:
        self.vendor_id = vendor_id
        self.product_id = product_id
        self.serial = serial
        self.backend = backend
        self.default_timeout_s = default_timeout_s
        self.device: Any = None
        self.device_serial: str | None = None
        self._interface_number: int | None = None
        self._ep_in: Any = None
        self._ep_out: Any = None
        self._rx = bytearray()
        self._read_size = 512

    # ---- discovery ------------------------------------------------------------------------
    def _find_all(self) -> list[Any]:
        import usb.core

        try:
            return list(usb.core.find(find_all=True, backend=self.backend))
        except usb.core.NoBackendError as exc:
            raise CameraError("pyusb found no libusb backend: install libusb "
                              "(`apt install libusb-1.0-0`)") from exc
        except usb.core.USBError as exc:
            raise CameraError(f"listing USB devices failed: {exc}") from exc

    def _select(self, devices: list[Any]) -> Any:
        candidates = [d for d in devices if int(d.idVendor) == self.vendor_id
                      and (self.product_id is None or int(d.idProduct) == self.product_id)]
        if self.serial is not None:
            matching = []
            for dev in candidates:
                try:
                    if dev.serial_number == self.serial:
                        matching.append(dev)
                except Exception as exc:
                    self._raise_open_error(exc, dev)
            candidates = matching
        if not candidates:
            seen = "; ".join(describe_device(d) for d in devices) or "no USB devices at all"
            want = f"vendor 0x{self.vendor_id:04x}"
            if self.product_id is not None:
                want += f" product 0x{self.product_id:04x}"
            if self.serial is not None:
                want += f" serial {self.serial!r}"
            raise CameraNotFound(
                f"no Lytro Illum ({want}) on USB. Is it plugged in, switched on and booted "
                f"with ADB enabled (hold AEL + half-press the Lytro button at power-on)? "
                f"Devices seen: {seen}")
        return candidates[0]

    def _raise_open_error(self, exc: BaseException, dev: Any) -> None:
        code = _errno_of(exc)
        where = describe_device(dev)
        if code == errno.EACCES:
            raise CameraPermissionDenied(
                f"permission denied opening the camera ({where}): {UDEV_HINT}") from exc
        if code == errno.EBUSY:
            raise CameraError(
                f"the camera's ADB interface is busy ({where}): another program (usually "
                f"an `adb` server) has claimed it; run `adb kill-server` and retry") from exc
        if code in _GONE_ERRNOS:
            raise CameraDisconnected(f"the camera went away while opening it ({where})") from exc
        raise CameraError(f"opening the camera failed ({where}): {exc}") from exc

    # ---- BaseTransport --------------------------------------------------------------------
    def connect(self, transport_timeout_s: float | None = None) -> None:
        """Find, open and claim the ADB interface. Raises CameraNotFound,
        CameraPermissionDenied, CameraDisconnected, CameraError."""
        import usb.util

        self.close()
        dev = self._select(self._find_all())
        try:
            try:
                cfg = dev.get_active_configuration()
            except usb.core.USBError as exc:
                if _errno_of(exc) in (errno.EACCES, errno.EBUSY, *_GONE_ERRNOS):
                    raise
                dev.set_configuration()
                cfg = dev.get_active_configuration()
            intf = usb.util.find_descriptor(
                cfg, custom_match=lambda i: (int(i.bInterfaceClass), int(i.bInterfaceSubClass),
                                             int(i.bInterfaceProtocol))
                == (ADB_CLASS, ADB_SUBCLASS, ADB_PROTOCOL))
            if intf is None:
                raise CameraError(
                    f"{describe_device(dev)} has no ADB interface (class 0xff/0x42/0x01): ADB is "
                    f"not enabled; power-cycle holding AEL and half-pressing the Lytro button")
            number = int(intf.bInterfaceNumber)
            try:
                if dev.is_kernel_driver_active(number):
                    dev.detach_kernel_driver(number)
            except (NotImplementedError, usb.core.USBError):
                pass
            usb.util.claim_interface(dev, number)
            self._ep_in, self._ep_out = self._endpoints(intf)
            self._read_size = max(512, int(self._ep_in.wMaxPacketSize))
            try:
                self.device_serial = dev.serial_number
            except Exception:  # a missing string descriptor is not fatal
                self.device_serial = None
        except CameraError:
            self._dispose(dev)
            raise
        except usb.core.USBError as exc:
            self._dispose(dev)
            self._raise_open_error(exc, dev)
        self.device, self._interface_number = dev, number
        self._rx.clear()
        _LOG.info("ADB transport open on %s", describe_device(dev))

    @staticmethod
    def _endpoints(intf: Any) -> tuple[Any, Any]:
        import usb.util

        def bulk(direction: int) -> Any:
            return usb.util.find_descriptor(intf, custom_match=lambda e: (
                usb.util.endpoint_direction(e.bEndpointAddress) == direction
                and usb.util.endpoint_type(e.bmAttributes) == usb.util.ENDPOINT_TYPE_BULK))

        ep_in, ep_out = bulk(usb.util.ENDPOINT_IN), bulk(usb.util.ENDPOINT_OUT)
        if ep_in is None or ep_out is None:
            raise CameraError("the ADB interface lacks a bulk IN or OUT endpoint")
        return ep_in, ep_out

    @staticmethod
    def _dispose(dev: Any) -> None:
        import usb.util

        with contextlib.suppress(Exception):  # best effort on an already broken device
            usb.util.dispose_resources(dev)

    def close(self) -> None:
        """Release the interface and the device handle; never raises."""
        import usb.util

        dev, self.device = self.device, None
        if dev is not None:
            try:
                if self._interface_number is not None:
                    usb.util.release_interface(dev, self._interface_number)
            except Exception:  # the device may already be gone
                pass
            self._dispose(dev)
        self._ep_in = self._ep_out = None
        self._interface_number = None
        self._rx.clear()

    def _timeout_ms(self, timeout_s: float | None) -> int:
        return max(1, round(1000 * (self.default_timeout_s if timeout_s is None else timeout_s)))

    def _require_open(self) -> None:
        if self.device is None:
            raise CameraDisconnected("the USB transport is not open (camera disconnected)")

    def bulk_read(self, numbytes: int, transport_timeout_s: float | None = None) -> bytes:
        """Up to ``numbytes`` bytes; ``b""`` if nothing arrived within the time-out (s).
        Raises CameraDisconnected when the device is gone."""
        import usb.core

        self._require_open()
        if not self._rx:
            try:
                chunk = self._ep_in.read(max(numbytes, self._read_size),
                                         self._timeout_ms(transport_timeout_s))
            except usb.core.USBTimeoutError:
                return b""
            except usb.core.USBError as exc:
                self.close()
                raise CameraDisconnected(f"USB read from the camera failed ({exc}); "
                                         f"was it unplugged or switched off?") from exc
            self._rx += bytes(chunk)
        out = bytes(self._rx[:numbytes])
        del self._rx[:numbytes]
        return out

    def bulk_write(self, data: bytes, transport_timeout_s: float | None = None) -> int:
        """Send ``data``; returns the byte count. Raises CameraDisconnected on a time-out
        (the camera stopped accepting data) or when the device is gone."""
        import usb.core

        self._require_open()
        try:
            return int(self._ep_out.write(bytes(data), self._timeout_ms(transport_timeout_s)))
        except usb.core.USBTimeoutError as exc:
            raise CameraDisconnected("the camera stopped accepting USB data (write timed "
                                     "out); power-cycle it with ADB enabled") from exc
        except usb.core.USBError as exc:
            self.close()
            raise CameraDisconnected(f"USB write to the camera failed ({exc}); was it "
                                     f"unplugged or switched off?") from exc
