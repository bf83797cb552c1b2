"""Answers of the emulated dashboard server (port 29999), PolyScope 5 wording.

One request line in, one answer line out; the answers are the ones ur_rtde's DashboardClient
parses (``Protective stop releasing``, ``Stopped``, ``Starting program``, a version string
with four numbers, ``true``/``false`` ...).
"""

from __future__ import annotations

from sim.emulators.ur_controller import (
    RUNTIME_PLAYING,
    SAFETY_NORMAL,
    SAFETY_PROTECTIVE_STOP,
    URController,
)

POLYSCOPE = "URSoftware 5.11.1.108318 (Nov 05 2021)"
SERIAL = "20235500001"
_SAFETY_NAMES = {SAFETY_NORMAL: "NORMAL", SAFETY_PROTECTIVE_STOP: "PROTECTIVE_STOP"}
_FIXED = {
    "polyscopeversion": POLYSCOPE, "get serial number": SERIAL, "get robot model": "UR5",
    "robotmode": "Robotmode: RUNNING", "power on": "Powering on", "power off": "Powering off",
    "brake release": "Brake releasing", "close popup": "closing popup",
    "close safety popup": "closing safety popup", "restart safety": "Restarting safety",
    "get loaded program": "No program loaded", "isprogramsaved": "true <unnamed>",
    "quit": "Disconnected", "shutdown": "Shutting down", "play": "Failed to execute: play",
    "pause": "Failed to execute: pause", "clear operational mode": "No longer controlling the "
    "operational mode. Current operational mode: 'AUTOMATIC'.",
    "get operational mode": "NONE",
}


def dashboard_reply(controller: URController, line: str) -> str:
    """The answer to one dashboard request ``line`` (without the newline)."""
    cmd = line.strip()
    key = cmd.lower()
    if key in _FIXED:
        return _FIXED[key]
    running = controller.s.runtime_state == RUNTIME_PLAYING
    if key in ("safetystatus", "safetymode"):
        name = _SAFETY_NAMES.get(controller.s.safety_mode, "FAULT")
        return f"{'Safetystatus' if key == 'safetystatus' else 'Safetymode'}: {name}"
    if key == "is in remote control":
        return "true" if controller.remote_control else "false"
    if key == "unlock protective stop":
        return controller.unlock_protective_stop()
    if key == "stop":
        controller.stop_program()
        return "Stopped"
    if key == "running":
        return f"Program running: {'true' if running else 'false'}"
    if key == "programstate":
        return "PLAYING rtde_control" if running else "STOPPED <unnamed>"
    if key.startswith("popup "):
        return "showing popup"
    if key.startswith("addtolog "):
        return "Added log message"
    if key.startswith("setuserrole "):
        return f"Setting user role: {cmd.split(' ', 1)[1]}"
    if key.startswith("load "):
        return f"File not found: {cmd.split(' ', 1)[1]}"
    return f"could not understand: '{cmd}'"
