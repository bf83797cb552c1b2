"""A fake pyusb backend (``usb.backend.IBackend``) so real pyusb code runs without hardware.

:class:`FakeUsbBackend` enumerates :class:`FakeUsbDevice` entries. A device has one
configuration with one vendor interface and two bulk endpoints whose traffic goes to a
*function* object (for the Illum: :class:`sim.emulators.adb_emulator.AdbDeviceEmulator`) with::

    host_write(data: bytes) -> None             # bytes the host sent on the OUT endpoint
    host_read(size: int, timeout_s: float) -> bytes | None   # None = nothing within timeout

Errors are raised the way pyusb's libusb1 backend raises them (``usb.core.USBError`` with
the libusb error code and its errno), so drivers see exactly what real hardware would give:
``permission_denied`` makes ``open_device`` fail with errno 13; :meth:`FakeUsbDevice.unplug`
makes every transfer fail with errno 19 (ENODEV) and hides the device from enumeration.
"""

from __future__ import annotations

import errno
import threading
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any, Protocol

import usb.backend
import usb.core

LIBUSB_ERROR_ACCESS, LIBUSB_ERROR_NO_DEVICE, LIBUSB_ERROR_TIMEOUT = -3, -4, -7


class UsbFunction(Protocol):
    def host_write(self, data: bytes) -> None: ...

    def host_read(self, size: int, timeout_s: float) -> bytes | None: ...


def _gone() -> usb.core.USBError:
    return usb.core.USBError("No such device (it may have been disconnected)",
                             LIBUSB_ERROR_NO_DEVICE, errno.ENODEV)


@dataclass
class FakeUsbDevice:
    """One USB device on the fake bus; ``function`` is None for devices nobody talks to."""

    id_vendor: int
    id_product: int
    manufacturer: str = ""
    product: str = ""
    serial: str = ""
    function: UsbFunction | None = None
    interface_class: tuple[int, int, int] = (0xFF, 0x42, 0x01)
    bus: int = 1
    address: int = 2
    permission_denied: bool = False
    plugged: bool = True
    max_packet_size: int = 512
    claimed: set[int] = field(default_factory=set)
    opened: int = 0

    def unplug(self) -> None:
        """Pull the cable: transfers fail with ENODEV and the device disappears."""
        self.plugged = False

    def replug(self) -> None:
        """Plug it back in (re-enumerates at a new address, like real USB)."""
        self.plugged = True
        self.address += 1
        self.claimed.clear()
        reset = getattr(self.function, "reset_connection", None)
        if reset is not None:
            reset()

    def strings(self) -> list[str]:
        return [self.manufacturer, self.product, self.serial]


class FakeUsbBackend(usb.backend.IBackend):
    """pyusb backend whose bus holds the given fake devices. Thread-safe enough for tests."""

    EP_IN, EP_OUT = 0x81, 0x01

    def __init__(self, devices: list[FakeUsbDevice] | None = None) -> None:
        self.devices: list[FakeUsbDevice] = list(devices or [])
        self._lock = threading.Lock()

    # ---- descriptors ----------------------------------------------------------------------
    def enumerate_devices(self) -> list[FakeUsbDevice]:
        return [d for d in self.devices if d.plugged]

    def get_device_descriptor(self, dev: FakeUsbDevice) -> SimpleNamespace:
        return SimpleNamespace(
            bLength=18, bDescriptorType=1, bcdUSB=0x0200, bDeviceClass=0, bDeviceSubClass=0,
            bDeviceProtocol=0, bMaxPacketSize0=64, idVendor=dev.id_vendor,
            idProduct=dev.id_product, bcdDevice=0x0100, iManufacturer=1 if dev.manufacturer
            else 0, iProduct=2 if dev.product else 0, iSerialNumber=3 if dev.serial else 0,
            bNumConfigurations=1, address=dev.address, bus=dev.bus, port_number=1,
            port_numbers=(1,), speed=3)

    def get_configuration_descriptor(self, dev: FakeUsbDevice, config: int) -> SimpleNamespace:
        return SimpleNamespace(bLength=9, bDescriptorType=2, wTotalLength=32, bNumInterfaces=1,
                               bConfigurationValue=1, iConfiguration=0, bmAttributes=0xC0,
                               bMaxPower=250, extra_descriptors=[])

    def get_interface_descriptor(self, dev: FakeUsbDevice, intf: int, alt: int,
                                 config: int) -> SimpleNamespace:
        if intf != 0 or alt != 0:
            raise IndexError("fake devices have one interface")
        cls, sub, proto = dev.interface_class
        return SimpleNamespace(bLength=9, bDescriptorType=4, bInterfaceNumber=0,
                               bAlternateSetting=0, bNumEndpoints=2, bInterfaceClass=cls,
                               bInterfaceSubClass=sub, bInterfaceProtocol=proto, iInterface=0,
                               extra_descriptors=[])

    def get_endpoint_descriptor(self, dev: FakeUsbDevice, ep: int, intf: int, alt: int,
                                config: int) -> SimpleNamespace:
        if ep not in (0, 1):
            raise IndexError("fake interfaces have two endpoints")
        return SimpleNamespace(bLength=7, bDescriptorType=5,
                               bEndpointAddress=self.EP_IN if ep == 0 else self.EP_OUT,
                               bmAttributes=0x02, wMaxPacketSize=dev.max_packet_size,
                               bInterval=0, bRefresh=0, bSynchAddress=0, extra_descriptors=[])

    # ---- handles --------------------------------------------------------------------------
    def open_device(self, dev: FakeUsbDevice) -> FakeUsbDevice:
        if not dev.plugged:
            raise _gone()
        if dev.permission_denied:
            raise usb.core.USBError("Access denied (insufficient permissions)",
                                    LIBUSB_ERROR_ACCESS, errno.EACCES)
        dev.opened += 1
        return dev

    def close_device(self, dev_handle: FakeUsbDevice) -> None:
        dev_handle.opened = max(0, dev_handle.opened - 1)

    def set_configuration(self, dev_handle: FakeUsbDevice, config_value: int) -> None:
        if not dev_handle.plugged:
            raise _gone()

    def get_configuration(self, dev_handle: FakeUsbDevice) -> int:
        if not dev_handle.plugged:
            raise _gone()
        return 1

    def set_interface_altsetting(self, dev_handle: FakeUsbDevice, intf: int, alt: int) -> None:
        return None

    def claim_interface(self, dev_handle: FakeUsbDevice, intf: int) -> None:
        if not dev_handle.plugged:
            raise _gone()
        dev_handle.claimed.add(intf)

    def release_interface(self, dev_handle: FakeUsbDevice, intf: int) -> None:
        dev_handle.claimed.discard(intf)

    def is_kernel_driver_active(self, dev_handle: FakeUsbDevice, intf: int) -> bool:
        return False

    def clear_halt(self, dev_handle: FakeUsbDevice, ep: int) -> None:
        return None

    def reset_device(self, dev_handle: FakeUsbDevice) -> None:
        return None

    def ctrl_transfer(self, dev_handle: FakeUsbDevice, bmRequestType: int, bRequest: int,
                      wValue: int, wIndex: int, data: Any, timeout: int) -> int:
        """Only GET_DESCRIPTOR(STRING) is supported: language ids and the three strings."""
        if not dev_handle.plugged:
            raise _gone()
        if bmRequestType != 0x80 or bRequest != 6 or (wValue >> 8) != 3:
            raise usb.core.USBError("Pipe error", -9, errno.EPIPE)
        index = wValue & 0xFF
        if index == 0:
            payload = bytes([4, 3, 0x09, 0x04])
        else:
            text = dev_handle.strings()[index - 1].encode("utf-16-le")
            payload = bytes([2 + len(text), 3]) + text
        n = min(len(payload), len(data))
        data[:n] = type(data)(data.typecode, payload[:n])
        return n

    # ---- bulk -----------------------------------------------------------------------------
    def _function(self, dev_handle: FakeUsbDevice, intf: int) -> UsbFunction:
        if not dev_handle.plugged:
            raise _gone()
        if intf not in dev_handle.claimed:
            raise usb.core.USBError("Resource busy (interface not claimed)", -6, errno.EBUSY)
        if dev_handle.function is None:
            raise usb.core.USBError("Pipe error", -9, errno.EPIPE)
        return dev_handle.function

    def bulk_write(self, dev_handle: FakeUsbDevice, ep: int, intf: int, data: Any,
                   timeout: int) -> int:
        self._function(dev_handle, intf).host_write(bytes(data))
        if not dev_handle.plugged:  # unplugged by the function while handling the write
            raise _gone()
        return len(data)

    def bulk_read(self, dev_handle: FakeUsbDevice, ep: int, intf: int, buff: Any,
                  timeout: int) -> int:
        chunk = self._function(dev_handle, intf).host_read(len(buff), timeout / 1000.0)
        if not dev_handle.plugged:
            raise _gone()
        if chunk is None:
            raise usb.core.USBTimeoutError("Operation timed out", LIBUSB_ERROR_TIMEOUT,
                                           errno.ETIMEDOUT)
        buff[:len(chunk)] = type(buff)(buff.typecode, chunk)
        return len(chunk)
