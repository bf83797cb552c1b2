"""An ADB *device* (adbd) emulator of a Lytro Illum, written from the ADB protocol spec.

It sits behind :class:`sim.emulators.fake_usb.FakeUsbBackend`, so the host side is the real
stack: ``drivers.illum.camera`` -> adb-shell -> ``drivers.illum.usb_adb_transport`` -> pyusb
-> fake backend.
Nothing from adb-shell is used here: messages are parsed and built from the wire format

    header = <6I: command, arg0, arg1, data_length, data_checksum (byte sum), command ^ 0xFFFFFFFF>

followed by ``data_length`` bytes of payload, each sent as its own bulk transfer.

Implemented: CNXN; AUTH (token, RSA signature check against authorised keys, new public key
accepted or ignored); OPEN / OKAY / WRTE / CLSE with one outstanding WRTE per stream; the
``shell:`` service (``lyt``, ``model``, ``state``, ``batgauge``, ``cat``, ``ls``, ``rm``,
``getprop``); the ``sync:`` service (LIST, STAT, RECV, QUIT). The SD card holds
``DCIM/100PHOTO/IMG_NNNN.LFR`` files made by a ``make_lfr()`` callable.

Fault injection (attributes of :class:`AdbDeviceEmulator`; one-shot ones reset themselves):
``accept_new_keys=False`` (user never confirms the key -> auth rejected), ``hang_next_capture``
(``lyt captureBlocking`` never returns), ``stall_download_after_bytes`` (a RECV stops sending
part-way), ``unplug_during_download_after_bytes``, ``corrupt_next_capture`` (flip a byte of
the stored file), ``card.full`` (no room: no picture, 0 shots remaining), and
:meth:`FakeUsbDevice.unplug`. Hostile devices: ``shell_overrides`` (command -> raw output),
``extra_entries`` (folder -> extra ``(name, mode, size)`` LIST entries, e.g. names with a
newline or announced sizes that lie), ``loop_dirs`` (folders that contain themselves, like a
symlink loop), ``oversize_next_download_bytes`` (a RECV sends that many bytes more than the
file holds) and ``endless_next_download`` (a RECV never ends).
"""

from __future__ import annotations

import hashlib
import json
import os
import shlex
import stat
import struct
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from sim.emulators.fake_usb import FakeUsbBackend, FakeUsbDevice


def _wire(name: bytes) -> int:
    return int.from_bytes(name, "little")


CNXN, AUTH, OPEN, OKAY, WRTE, CLSE = (_wire(c) for c in (b"CNXN", b"AUTH", b"OPEN", b"OKAY",
                                                         b"WRTE", b"CLSE"))
AUTH_TOKEN, AUTH_SIGNATURE, AUTH_RSAPUBLICKEY = 1, 2, 3
ADB_VERSION = 0x01000000
HEADER = struct.Struct("<6I")
SYNC_HDR = struct.Struct("<4sI")
SHA1_DIGEST_INFO = bytes.fromhex("3021300906052b0e03021a05000414")
DEVICE_BANNER = b"device::ro.product.name=illum;ro.product.model=ILLUM;ro.product.device=illum;\0"
SYNC_DATA_MAX = 64 * 1024
PHOTO_DIR_RE_PREFIX = "PHOTO"


def pack_message(command: int, arg0: int, arg1: int, data: bytes = b"") -> tuple[bytes, bytes]:
    """Header and payload of one ADB message (two USB transfers)."""
    header = HEADER.pack(command, arg0 & 0xFFFFFFFF, arg1 & 0xFFFFFFFF, len(data),
                         sum(data) & 0xFFFFFFFF, command ^ 0xFFFFFFFF)
    return header, data


def parse_adb_public_key(text: bytes) -> tuple[int, int]:
    """(modulus, exponent) of an Android ``adbkey.pub`` (base64 RSAPublicKey struct + user)."""
    import base64

    blob = base64.b64decode(text.split(b"\0")[0].split()[0])
    words = struct.unpack_from("<I", blob)[0]
    modulus = int.from_bytes(blob[8:8 + 4 * words], "little")
    exponent = struct.unpack_from("<I", blob, 8 + 8 * words)[0]
    return modulus, exponent


def verify_adb_signature(key: tuple[int, int], token: bytes, signature: bytes) -> bool:
    """PKCS#1 v1.5 check of ``signature`` over ``token`` taken as a SHA-1 digest (ADB style)."""
    modulus, exponent = key
    size = (modulus.bit_length() + 7) // 8
    if len(signature) != size:
        return False
    em = pow(int.from_bytes(signature, "big"), exponent, modulus).to_bytes(size, "big")
    suffix = b"\0" + SHA1_DIGEST_INFO + token
    return em == b"\0\x01" + b"\xff" * (size - 3 - len(suffix) + 1) + suffix


@dataclass
class VirtualSdCard:
    """Files by absolute path; directories are implied by the paths (plus ``dirs``)."""

    capacity_bytes: int = 32 * 1024**3
    typical_picture_bytes: int = 55 * 1024**2
    full: bool = False
    files: dict[str, tuple[bytes, int]] = field(default_factory=dict)
    dirs: set[str] = field(default_factory=lambda: {"/", "/storage/sdcard1",
                                                    "/storage/sdcard1/DCIM"})

    def used(self) -> int:
        return sum(len(d) for d, _ in self.files.values())

    def shots_remaining(self) -> int:
        if self.full:
            return 0
        return max(0, (self.capacity_bytes - self.used()) // self.typical_picture_bytes)

    def put(self, path: str, data: bytes, mtime: int) -> None:
        self.files[path] = (data, mtime)
        parent = path.rsplit("/", 1)[0]
        while parent:
            self.dirs.add(parent)
            parent = parent.rsplit("/", 1)[0]

    def listdir(self, path: str) -> list[tuple[str, int, int, int]] | None:
        """``(name, mode, size, mtime)`` including ``.`` and ``..`` like adbd; None if absent."""
        path = path.rstrip("/") or "/"
        if path not in self.dirs:
            return None
        entries = [(".", stat.S_IFDIR | 0o775, 4096, 0), ("..", stat.S_IFDIR | 0o775, 4096, 0)]
        prefix = path.rstrip("/") + "/"
        for d in sorted(self.dirs):
            if d.startswith(prefix) and "/" not in d[len(prefix):] and d != path:
                entries.append((d[len(prefix):], stat.S_IFDIR | 0o775, 4096, 0))
        for p, (data, mtime) in sorted(self.files.items()):
            if p.startswith(prefix) and "/" not in p[len(prefix):]:
                entries.append((p[len(prefix):], stat.S_IFREG | 0o664, len(data), mtime))
        return entries


@dataclass
class _Stream:
    host_id: int
    service: str
    outbox: deque[bytes] = field(default_factory=deque)
    refill: Callable[[], bytes] | None = None  # more data when the outbox runs dry (endless)
    awaiting_okay: bool = False
    close_when_drained: bool = False
    closed_by_device: bool = False
    sync_in: bytearray = field(default_factory=bytearray)


class AdbDeviceEmulator:
    """adbd of a simulated Illum; attach with :func:`make_illum_usb`. Thread-safe."""

    def __init__(self, make_lfr: Callable[[], bytes], serial: str = "B5151500001",
                 authorized_keys: list[bytes] | None = None, accept_new_keys: bool = True,
                 require_auth: bool = True, maxdata: int = 4096,
                 clock_s: Callable[[], float] | None = None) -> None:
        self.make_lfr = make_lfr
        self.serial = serial
        self.authorized: list[tuple[int, int]] = [parse_adb_public_key(k)
                                                  for k in authorized_keys or []]
        self.accept_new_keys = accept_new_keys
        self.require_auth = require_auth
        self.maxdata = maxdata
        self.clock_s = clock_s or (lambda: 1_700_000_000.0)
        self.card = VirtualSdCard()
        self.model: dict[str, str] = {}
        self.battery_percent = 87
        self.firmware = "2.0.0-sim"
        self.next_number = 1
        self.photo_folder = 100
        self.files_per_folder = 9999
        self.calibration: dict[str, bytes] = {}
        # faults
        self.hang_next_capture = False
        self.stall_download_after_bytes: int | None = None
        self.unplug_during_download_after_bytes: int | None = None
        self.corrupt_next_capture = False
        self.on_unplug: Callable[[], None] = lambda: None
        # hostile device
        self.shell_overrides: dict[str, bytes] = {}
        self.extra_entries: dict[str, list[tuple[str, int, int]]] = {}
        self.loop_dirs: set[str] = set()
        self.oversize_next_download_bytes: int | None = None
        self.endless_next_download = False
        # counters for tests
        self.auth_prompts = 0
        self.captures = 0
        self.shell_log: list[str] = []
        self._lock = threading.Condition()
        self._to_host: deque[bytes] = deque()
        self._from_host = bytearray()
        self.reset_connection()
        self.card.put("/unitdata/unit_info.json", json.dumps(
            {"camera": {"serialNumber": serial, "make": "Lytro, Inc.", "model": "ILLUM"}}
        ).encode(), 0)

    # ---- USB function side ----------------------------------------------------------------
    def reset_connection(self) -> None:
        """Forget the ADB session (USB re-plug or adbd restart)."""
        self._authenticated = not self.require_auth
        self._token = b""
        self._streams: dict[int, _Stream] = {}
        self._next_id = 1
        self._peer_maxdata = self.maxdata
        if hasattr(self, "_lock"):
            with self._lock:
                self._to_host.clear()
                self._from_host.clear()

    def host_write(self, data: bytes) -> None:
        with self._lock:
            self._from_host += data
            while len(self._from_host) >= HEADER.size:
                cmd, a0, a1, length, csum, magic = HEADER.unpack_from(self._from_host)
                if magic != cmd ^ 0xFFFFFFFF:
                    head = bytes(self._from_host[:HEADER.size])
                    raise ValueError(f"ADB emulator: bad magic in header {head!r}")
                if len(self._from_host) < HEADER.size + length:
                    return
                payload = bytes(self._from_host[HEADER.size:HEADER.size + length])
                del self._from_host[:HEADER.size + length]
                if sum(payload) & 0xFFFFFFFF != csum:
                    raise ValueError("ADB emulator: payload checksum mismatch from host")
                self._handle(cmd, a0, a1, payload)
            self._lock.notify_all()

    def host_read(self, size: int, timeout_s: float) -> bytes | None:
        with self._lock:
            if not self._to_host:
                self._lock.wait(timeout_s)
            if not self._to_host:
                return None
            chunk = self._to_host.popleft()
            if len(chunk) > size:
                self._to_host.appendleft(chunk[size:])
                chunk = chunk[:size]
            return chunk

    def _send(self, command: int, arg0: int, arg1: int, data: bytes = b"") -> None:
        header, payload = pack_message(command, arg0, arg1, data)
        self._to_host.append(header)
        if payload:
            self._to_host.append(payload)

    # ---- protocol -------------------------------------------------------------------------
    def _handle(self, cmd: int, a0: int, a1: int, data: bytes) -> None:
        if cmd == CNXN:
            self.reset_connection()
            self._peer_maxdata = min(a1 or self.maxdata, self.maxdata)
            if self._authenticated:
                self._send(CNXN, ADB_VERSION, self.maxdata, DEVICE_BANNER)
            else:
                self._send_token()
        elif cmd == AUTH:
            self._handle_auth(a0, data)
        elif not self._authenticated:
            return  # adbd ignores everything else before authentication
        elif cmd == OPEN:
            self._handle_open(a0, data.rstrip(b"\0").decode("utf-8", "replace"))
        elif cmd == OKAY:
            stream = self._streams.get(a1)
            if stream is not None:
                stream.awaiting_okay = False
                self._pump(a1)
        elif cmd == WRTE:
            stream = self._streams.get(a1)
            if stream is None:
                self._send(CLSE, 0, a0)
                return
            self._send(OKAY, a1, a0)
            if stream.service == "sync":
                stream.sync_in += data
                self._sync(a1, stream)
        elif cmd == CLSE:
            stream = self._streams.pop(a1, None)
            if stream is not None and not stream.closed_by_device:
                self._send(CLSE, a1, a0)

    def _send_token(self) -> None:
        self._token = os.urandom(20)
        self._send(AUTH, AUTH_TOKEN, 0, self._token)

    def _handle_auth(self, kind: int, data: bytes) -> None:
        if kind == AUTH_SIGNATURE:
            if any(verify_adb_signature(k, self._token, data) for k in self.authorized):
                self._authenticated = True
                self._send(CNXN, ADB_VERSION, self.maxdata, DEVICE_BANNER)
            else:
                self._send_token()
        elif kind == AUTH_RSAPUBLICKEY:
            self.auth_prompts += 1  # the "Allow USB debugging?" dialog
            if self.accept_new_keys:
                self.authorized.append(parse_adb_public_key(data))
                self._authenticated = True
                self._send(CNXN, ADB_VERSION, self.maxdata, DEVICE_BANNER)
            # else: the dialog is never confirmed, the host waits and gives up

    def _handle_open(self, host_id: int, service: str) -> None:
        local = self._next_id
        self._next_id += 1
        if service.startswith("shell:"):
            stream = _Stream(host_id, "shell")
            self._streams[local] = stream
            self._send(OKAY, local, host_id)
            output, finished = self._shell(service[len("shell:"):])
            self._queue(local, output.replace(b"\n", b"\r\n"), close=finished)
        elif service == "sync:":
            self._streams[local] = _Stream(host_id, "sync")
            self._send(OKAY, local, host_id)
        else:
            self._send(CLSE, 0, host_id)

    def _queue(self, local: int, data: bytes, close: bool = False) -> None:
        stream = self._streams[local]
        step = self._peer_maxdata
        stream.outbox.extend(data[i:i + step] for i in range(0, len(data), step))
        stream.close_when_drained = stream.close_when_drained or close
        self._pump(local)

    def _pump(self, local: int) -> None:
        stream = self._streams[local]
        if stream.awaiting_okay or stream.closed_by_device:
            return
        if not stream.outbox and stream.refill is not None:
            data = stream.refill()
            stream.outbox.extend(data[i:i + self._peer_maxdata]
                                 for i in range(0, len(data), self._peer_maxdata))
        if stream.outbox:
            self._send(WRTE, local, stream.host_id, stream.outbox.popleft())
            stream.awaiting_okay = True
        elif stream.close_when_drained:
            stream.closed_by_device = True
            self._send(CLSE, local, stream.host_id)

    # ---- sync service ---------------------------------------------------------------------
    def _sync(self, local: int, stream: _Stream) -> None:
        buf = stream.sync_in
        while len(buf) >= SYNC_HDR.size:
            req, length = SYNC_HDR.unpack_from(buf)
            if len(buf) < SYNC_HDR.size + length:
                return
            path = bytes(buf[SYNC_HDR.size:SYNC_HDR.size + length]).decode("utf-8", "replace")
            del buf[:SYNC_HDR.size + length]
            if req == b"LIST":
                out = bytearray()
                for name, mode, size, mtime in self._listdir(path):
                    raw = name.encode()
                    out += struct.pack("<4s4I", b"DENT", mode, size, mtime, len(raw)) + raw
                out += struct.pack("<4s4I", b"DONE", 0, 0, 0, 0)
                self._queue(local, bytes(out))
            elif req == b"STAT":
                entry = self.card.files.get(path)
                if entry is not None:
                    self._queue(local, struct.pack("<4s3I", b"STAT", stat.S_IFREG | 0o664,
                                                   len(entry[0]), entry[1]))
                elif path.rstrip("/") in self.card.dirs:
                    self._queue(local, struct.pack("<4s3I", b"STAT", stat.S_IFDIR | 0o775, 4096, 0))
                else:
                    self._queue(local, struct.pack("<4s3I", b"STAT", 0, 0, 0))
            elif req == b"RECV":
                self._recv(local, path)
            elif req == b"QUIT":
                stream.close_when_drained = True
                self._pump(local)
                return
            else:
                msg = f"unsupported sync request {req!r}".encode()
                self._queue(local, struct.pack("<4sI", b"FAIL", len(msg)) + msg)

    def _listdir(self, path: str) -> list[tuple[str, int, int, int]]:
        """The card's listing plus the hostile extras and self-containing loop folders."""
        key = path.rstrip("/") or "/"
        entries = self.card.listdir(key)
        looping = any(key == d or key.startswith(d + "/") for d in self.loop_dirs)
        children = [d.rpartition("/")[2] for d in self.loop_dirs
                    if (d.rpartition("/")[0] or "/") == key]
        if entries is None and not (looping or children or key in self.extra_entries):
            return []
        out = list(entries or [(".", stat.S_IFDIR | 0o775, 4096, 0),
                               ("..", stat.S_IFDIR | 0o775, 4096, 0)])
        out += [(n, m, size, 0) for n, m, size in self.extra_entries.get(key, [])]
        out += [(c, stat.S_IFDIR | 0o775, 4096, 0) for c in children]
        if looping:
            out.append(("loop", stat.S_IFDIR | 0o775, 4096, 0))
        return out

    def _recv(self, local: int, path: str) -> None:
        entry = self.card.files.get(path)
        if entry is None:
            msg = b"No such file or directory"
            self._queue(local, struct.pack("<4sI", b"FAIL", len(msg)) + msg)
            return
        data = entry[0]
        if self.oversize_next_download_bytes:
            data = data + bytes(self.oversize_next_download_bytes)
            self.oversize_next_download_bytes = None
        if self.endless_next_download:
            self.endless_next_download = False
            chunk = struct.pack("<4sI", b"DATA", SYNC_DATA_MAX) + bytes(SYNC_DATA_MAX)
            self._streams[local].refill = lambda: chunk * 16
            self._queue(local, chunk)
            return
        limit, unplug = self.stall_download_after_bytes, self.unplug_during_download_after_bytes
        cut = limit if limit is not None else unplug
        self.stall_download_after_bytes = self.unplug_during_download_after_bytes = None
        out = bytearray()
        for i in range(0, len(data), SYNC_DATA_MAX):
            chunk = data[i:i + SYNC_DATA_MAX]
            out += struct.pack("<4sI", b"DATA", len(chunk)) + chunk
        out += struct.pack("<4sI", b"DONE", 0)
        if cut is not None:
            self._queue(local, bytes(out[:cut]))
            if unplug is not None:
                self.on_unplug()
            return
        self._queue(local, bytes(out))

    # ---- shell ----------------------------------------------------------------------------
    def _photo_dir(self) -> str:
        return f"/storage/sdcard1/DCIM/{self.photo_folder}{PHOTO_DIR_RE_PREFIX}"

    def _capture(self) -> bytes:
        if self.card.shots_remaining() <= 0:
            return b"lyt: capture failed: storage full\n"
        data = bytearray(self.make_lfr())
        if self.corrupt_next_capture and data:
            data[len(data) // 2] ^= 0xFF
            self.corrupt_next_capture = False
        if self.next_number > self.files_per_folder:
            self.next_number, self.photo_folder = 1, self.photo_folder + 100
        path = f"{self._photo_dir()}/IMG_{self.next_number:04d}.LFR"
        self.next_number += 1
        self.card.put(path, bytes(data), int(self.clock_s()))
        self.captures += 1
        return b""

    def _shell(self, command: str) -> tuple[bytes, bool]:
        """(output, finished). Unfinished commands (a hung capture) never close."""
        self.shell_log.append(command)
        try:
            argv = shlex.split(command)
        except ValueError:
            return b"/system/bin/sh: syntax error\n", True
        if not argv:
            return b"", True
        name, args = argv[0], argv[1:]
        if " ".join(argv) in self.shell_overrides:
            return self.shell_overrides[" ".join(argv)], True
        if name == "lyt" and args[:1] in (["captureBlocking"], ["capture"]):
            if self.hang_next_capture:
                self.hang_next_capture = False
                return b"", False
            return self._capture(), True
        if name == "model" and len(args) >= 3 and args[0] == "set":
            self.model[args[1]] = " ".join(args[2:])
            return b"", True
        if name == "model" and len(args) == 2 and args[0] == "get":
            return f"{args[1]} value is: {self.model.get(args[1], '0')}\n".encode(), True
        if name == "state" and args == ["get", "shotsremaining"]:
            return f"shotsremaining: {self.card.shots_remaining()}\n".encode(), True
        if name == "batgauge":
            return (f"voltage: 7.91 V\ntemperature: 31 C\n{self.battery_percent} percent "
                    f"charged\n").encode(), True
        if name == "getprop" and args == ["ro.build.display.id"]:
            return f"{self.firmware}\n".encode(), True
        if name == "cat" and len(args) == 1:
            path = args[0] if args[0].startswith("/") else "/" + args[0]
            entry = self.card.files.get(path)
            if entry is None:
                return f"{args[0]}: No such file or directory\n".encode(), True
            return entry[0], True
        if name == "rm" and args:
            out = b""
            for path in (a for a in args if not a.startswith("-")):
                if self.card.files.pop(path, None) is None:
                    out += f"rm failed for {path}, No such file or directory\n".encode()
            return out, True
        if name == "ls" and len(args) <= 1:
            entries = self.card.listdir(args[0] if args else "/")
            if entries is None:
                return f"{args[0]}: No such file or directory\n".encode(), True
            return "".join(f"{n}\n" for n, *_ in entries if n not in (".", "..")).encode(), True
        return f"/system/bin/sh: {name}: not found\n".encode(), True

    # ---- helpers for tests and the simulated world ----------------------------------------
    def add_calibration(self, files: dict[str, bytes], root: str = "/unitdata") -> None:
        """Put calibration files (e.g. ``MOD_0000.RAW``/``.TXT``) under ``root``."""
        for name, data in files.items():
            self.card.put(f"{root}/{name}", data, 0)

    def file_sha1(self, path: str) -> str:
        return hashlib.sha1(self.card.files[path][0]).hexdigest()


def make_illum_usb(make_lfr: Callable[[], bytes], serial: str = "B5151500001",
                   other_devices: list[FakeUsbDevice] | None = None,
                   **emulator_kwargs: object) -> tuple[FakeUsbBackend, FakeUsbDevice,
                                                       AdbDeviceEmulator]:
    """A fake USB bus with a Lytro Illum (vendor 0x24CF) running the ADB emulator."""
    emulator = AdbDeviceEmulator(make_lfr, serial=serial, **emulator_kwargs)  # type: ignore[arg-type]
    device = FakeUsbDevice(0x24CF, 0x00A1, manufacturer="Lytro, Inc.", product="ILLUM",
                           serial=serial, function=emulator, address=7)
    emulator.on_unplug = device.unplug
    backend = FakeUsbBackend([*(other_devices or []), device])
    return backend, device, emulator
