"""``rlff-capture doctor CONFIG``: check a lab set-up before a session and say how to fix it.

Checks, in order: the config; the Python packages the backends need; the arm (ports reachable,
then a real connection through the driver: modes, remote control, pose); the camera (on USB,
ADB accepted, battery and shots remaining, card space); the sync box (answers); disk space for
the planned session. Nothing moves and nothing is written (no ADB key is generated; a
missing one is reported). Exit status: 0 ready, 2 the config is invalid, 5 other problems.
"""

from __future__ import annotations

import argparse
import importlib
import os
import shutil
import socket
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from rich.console import Console
from rich.table import Table

from acquisition.config import ConfigError, SessionConfig, load_config
from acquisition.exitcodes import EXIT_CONFIG, EXIT_OK, EXIT_PROBLEMS
from acquisition.progress import plural
from drivers.errors import DriverError

COMMAND = "doctor"
UR_PORTS = {"dashboard": 29999, "script": 30003, "RTDE": 30004}
ILLUM_LFR_BYTES = 53_000_000  # a full Illum LFR, with margin


@dataclass
class Check:
    name: str
    ok: bool
    detail: str
    fix: str = ""
    warning: bool = False  # ok, but worth a look (shown as WARNING, not a problem)


def add_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(COMMAND, help="check robot, camera, sync box and disk for a session")
    p.add_argument("config", type=Path)
    p.add_argument("--timeout", type=float, default=2.0, help="per network probe, s")


def run(args: argparse.Namespace) -> int:
    checks = diagnose(args.config, args.timeout)
    table = Table(title=f"rlff-capture doctor: {args.config}")
    for col in ("check", "result", "detail", "how to fix"):
        table.add_column(col)
    for c in checks:
        result = "[red]PROBLEM" if not c.ok else "[yellow]WARNING" if c.warning else "[green]ok"
        table.add_row(c.name, result, c.detail, c.fix)
    console = Console()
    if not console.is_terminal:
        console.width = max(console.width, 160)
    console.print(table)
    bad = [c for c in checks if not c.ok]
    console.print("[green]ready for a session" if not bad else
                  f"[red]{plural(len(bad), 'problem')}: fix them before `rlff-capture run`")
    if not bad:
        return EXIT_OK
    return EXIT_CONFIG if bad[0].name == "config" else EXIT_PROBLEMS


def diagnose(config_path: Path, timeout_s: float = 2.0) -> list[Check]:
    try:
        config = load_config(config_path)
    except ConfigError as e:
        return [Check("config", False, str(e), "edit the config; `rlff-capture plan` shows it")]
    checks = [Check("config", True, f"{len(config.poses())} poses, arm {config.arm.type}, "
                                    f"camera {config.camera.type}, sync {config.sync.type}")]
    checks += _packages(config)
    checks += _arm(config, timeout_s)
    checks += _camera(config)
    checks += _camera_calibration(config)
    checks += _sync(config)
    checks.append(_disk(config))
    return checks


def _packages(config: SessionConfig) -> list[Check]:
    needed = {"ur": [("rtde_control", "ur-rtde")],
              "illum": [("usb", "pyusb"), ("adb_shell", "adb-shell")],
              "serial": [("serial", "pyserial")]}
    out = []
    for backend in (config.arm.type, config.camera.type, config.sync.type):
        for module, package in needed.get(backend, []):
            try:
                importlib.import_module(module)
                out.append(Check(f"package {package}", True, "importable"))
            except ImportError as e:
                out.append(Check(f"package {package}", False, str(e),
                                 f"python3 -m pip install {package}"))
    return out


def _port_open(host: str, port: int, timeout_s: float) -> str | None:
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return None
    except OSError as e:
        return f"{type(e).__name__}: {e}"


def _dashboard(host: str, query: str, timeout_s: float) -> str:
    with socket.create_connection((host, UR_PORTS["dashboard"]), timeout=timeout_s) as s:
        f = s.makefile("rw", newline="\n")
        f.readline()  # greeting
        f.write(query + "\n")
        f.flush()
        return f.readline().strip()


def _arm(config: SessionConfig, timeout_s: float) -> list[Check]:
    if config.arm.type != "ur":
        return [Check("arm", True, f"{config.arm.type}: simulated, nothing to check")]
    host = str(config.arm.host)  # type: ignore[attr-defined]
    out = []
    for name, port in UR_PORTS.items():
        err = _port_open(host, port, timeout_s)
        out.append(Check(f"arm {name} port {port}", err is None, err or f"{host}:{port} open",
                         "" if err is None else "check the cable, the robot's IP (Settings > "
                         "System > Network) and that the controller is booted"))
    if not all(c.ok for c in out):
        return out
    try:
        remote = _dashboard(host, "is in remote control", timeout_s)
        mode = _dashboard(host, "robotmode", timeout_s)
        safety = _dashboard(host, "safetystatus", timeout_s)
    except OSError as e:
        return [*out, Check("arm dashboard", False, str(e), "restart the controller")]
    out.append(Check("arm remote control", remote.lower().endswith("true"), remote,
                     "pendant: Settings > System > Remote Control: Enable, then switch to "
                     "Remote (top right)"))
    out.append(Check("arm robot mode", "RUNNING" in mode.upper(), mode,
                     "power on and release the brakes on the pendant"))
    out.append(Check("arm safety", "NORMAL" in safety.upper(), safety,
                     "clear the stop on the pendant (and find out why it stopped)"))
    return out


def _with_device(name: str, build: Callable[[], object], probe: Callable[[object], str],
                 fix: str) -> Check:
    try:
        device = build()
        with device:  # type: ignore[attr-defined]
            return Check(name, True, probe(device))
    except DriverError as e:
        return Check(name, False, f"{type(e).__name__}: {e}", fix)


def _camera(config: SessionConfig) -> list[Check]:
    if config.camera.type == "sim":
        return [Check("camera", True, "simulated, nothing to check")]
    from acquisition.hardware import build_hardware
    from drivers.clock import SystemClock

    key = getattr(config.camera, "adb_key_path", None)
    throwaway: tempfile.TemporaryDirectory[str] | None = None
    if key is not None and not Path(os.path.expanduser(key)).is_file():
        if not config.emulate.illum_usb:
            return [Check("camera ADB key", False, f"no ADB key at {key} (doctor only reads; "
                          "it does not create one)", "`rlff-capture run` creates it and the "
                          "camera asks once to allow this computer; or copy the key that "
                          "platform-tools `adb` uses (~/.android/adbkey)")]
        # the emulated camera accepts any key: probe it with a throwaway one, removed after
        throwaway = tempfile.TemporaryDirectory(prefix="rlff-doctor-")
        config = config.model_copy(update={"camera": config.camera.model_copy(
            update={"adb_key_path": str(Path(throwaway.name) / "adbkey")})})

    def build() -> object:
        return build_hardware(config, SystemClock())[1]

    def probe(cam: object) -> str:
        info = cam.info()  # type: ignore[attr-defined]
        low = info.shots_remaining is not None and info.shots_remaining < len(config.poses())
        detail = (f"{info.model} serial {info.serial} firmware {info.firmware}; battery "
                  f"{info.battery_percent}%; {info.shots_remaining} shots left on the card")
        if low:
            raise DriverError(detail + f" < {len(config.poses())} planned poses")
        return detail

    try:
        return [_with_device("camera", build, probe,
                             "see README 'Lytro Illum over USB' (udev rule, ADB, key); replace "
                             "the card or battery if low")]
    finally:
        if throwaway is not None:
            throwaway.cleanup()


def _sync(config: SessionConfig) -> list[Check]:
    if config.sync.type == "none":
        return [Check("sync box", True, "none configured")]
    from drivers.clock import SystemClock
    from drivers.registry import SYNC_BOXES, BuildContext

    return [_with_device(
        "sync box", lambda: SYNC_BOXES.build(config.sync, BuildContext(clock=SystemClock())),
        lambda box: f"answering on {getattr(config.sync, 'port', '?')}",
        "check the USB cable and `sync.port` (ls /dev/ttyACM* /dev/ttyUSB*); flash "
        "drivers/sync_box/firmware/sync_box/sync_box.ino")]


def _disk(config: SessionConfig) -> Check:
    folder = Path(config.session.output_dir)
    probe = folder
    while not probe.exists():
        probe = probe.parent
    free = shutil.disk_usage(probe).free
    per_capture = ILLUM_LFR_BYTES if config.camera.type == "illum" else 3_000_000
    need = per_capture * len(config.poses()) * (1 + config.capture.retries)
    return Check("disk space", free > need,
                 f"{free / 1e9:.1f} GB free at {probe}, session needs up to {need / 1e9:.2f} GB",
                 "" if free > need else "free space or set session.output_dir elsewhere")


def _camera_calibration(config: SessionConfig) -> list[Check]:
    """``camera.calibration`` against the connected camera's serial and the config's zoom /
    focus steps (a mismatch is a warning: the file's H and camera-in-flange may not hold)."""
    from acquisition.camera_calibration import camera_mismatches, config_calibration, describe
    from acquisition.hardware import build_hardware
    from drivers.clock import SystemClock

    loaded = config_calibration(config)
    if loaded is None:
        return [Check("camera calibration", True, "none (camera.calibration not set): the "
                      "metadata H and arm.tool_offset are used")]
    cal = loaded[1]
    try:
        with build_hardware(config, SystemClock())[1] as cam:
            serial = cam.info().serial
    except DriverError as e:
        return [Check("camera calibration", False, f"cannot read the camera's serial: {e}",
                      "connect the camera (see the camera check)")]
    exposure = config.camera.exposure
    problems = camera_mismatches(cal, serial, exposure.zoom_step, exposure.focus_step)
    if problems:
        return [Check("camera calibration", True, f"{config.camera.calibration} was made "
                      f"for another set-up: {'; '.join(problems)}", warning=True,
                      fix="set camera.exposure zoom_step/focus_step to the calibration's, or "
                      "calibrate again for this camera and lens setting")]
    return [Check("camera calibration", True, f"{config.camera.calibration}: {describe(cal)}")]
