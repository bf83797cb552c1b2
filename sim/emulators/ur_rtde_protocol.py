"""Wire format of Universal Robots' RTDE protocol (port 30004), controller side.

Every message is ``uint16 size (header included) | uint8 type | payload``, big-endian. The
client negotiates the protocol version (``V``), asks the controller version (``v``), sets up
one output recipe (``O``: ``double frequency_hz`` + comma-separated variable names) and any
number of input recipes (``I``: names), then starts (``S``) / pauses (``P``) the stream of
data packages (``U``: ``uint8 recipe_id`` + the recipe's fields in order).

Written from the public RTDE guide's message layout and variable list; no vendor code.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

HEADER = struct.Struct(">HB")

REQUEST_PROTOCOL_VERSION = ord("V")
GET_URCONTROL_VERSION = ord("v")
TEXT_MESSAGE = ord("M")
DATA_PACKAGE = ord("U")
SETUP_OUTPUTS = ord("O")
SETUP_INPUTS = ord("I")
START = ord("S")
PAUSE = ord("P")

#: struct format (without byte order) of each RTDE type name.
TYPE_FORMATS: dict[str, str] = {
    "BOOL": "?", "UINT8": "B", "UINT32": "I", "UINT64": "Q", "INT32": "i", "DOUBLE": "d",
    "VECTOR3D": "3d", "VECTOR6D": "6d", "VECTOR6INT32": "6i", "VECTOR6UINT32": "6I",
}



def _words(text: str) -> list[str]:
    return text.split()


_V6 = _words("target_q target_qd target_qdd target_current target_moment actual_q actual_qd "
       "actual_qdd actual_current joint_control_output actual_TCP_pose actual_TCP_speed "
       "actual_TCP_force target_TCP_pose target_TCP_speed joint_temperatures "
       "actual_joint_voltage ft_raw_wrench payload_inertia actual_current_window "
       "target_current_window external_force_torque")
_DOUBLE = _words("timestamp actual_execution_time speed_scaling target_speed_fraction "
           "actual_momentum actual_main_voltage actual_robot_voltage actual_robot_current "
           "standard_analog_input0 standard_analog_input1 standard_analog_output0 "
           "standard_analog_output1 payload tool_analog_input0 tool_analog_input1 "
           "tool_output_current tool_temperature io_current speed_slider_fraction "
           "standard_analog_output_0 standard_analog_output_1")
_INT32 = _words("robot_mode safety_mode safety_status tool_mode tool_output_voltage")
_UINT32 = _words("runtime_state robot_status_bits safety_status_bits output_bit_registers0_to_31 "
           "output_bit_registers32_to_63 input_bit_registers0_to_31 "
           "input_bit_registers32_to_63 speed_slider_mask")
_UINT8 = _words("standard_digital_output_mask standard_digital_output "
          "configurable_digital_output_mask configurable_digital_output "
          "tool_digital_output_mask tool_digital_output standard_analog_output_mask "
          "standard_analog_output_type tool_analog_input_types")

VARIABLE_TYPES: dict[str, str] = {
    **dict.fromkeys(_V6, "VECTOR6D"), **dict.fromkeys(_DOUBLE, "DOUBLE"),
    **dict.fromkeys(_INT32, "INT32"), **dict.fromkeys(_UINT32, "UINT32"),
    **dict.fromkeys(_UINT8, "UINT8"),
    "actual_digital_input_bits": "UINT64", "actual_digital_output_bits": "UINT64",
    "joint_mode": "VECTOR6INT32", "actual_tool_accelerometer": "VECTOR3D",
    "payload_cog": "VECTOR3D", "elbow_position": "VECTOR3D", "elbow_velocity": "VECTOR3D",
}
_REGISTER = re.compile(r"^(input|output)_(int|double|bit)_register_(\d+)$")


def variable_type(name: str) -> str | None:
    """RTDE type of a variable name (``INT32``, ``VECTOR6D`` ...), None if unknown."""
    m = _REGISTER.match(name)
    if m:
        index = int(m.group(3))
        if m.group(2) == "bit":
            return "BOOL" if 64 <= index <= 127 else None
        return None if index > 47 else ("INT32" if m.group(2) == "int" else "DOUBLE")
    return VARIABLE_TYPES.get(name)


def is_input_register(name: str) -> bool:
    m = _REGISTER.match(name)
    return bool(m and m.group(1) == "input")


def frame(msg_type: int, payload: bytes = b"") -> bytes:
    """One RTDE message: header + payload."""
    return HEADER.pack(HEADER.size + len(payload), msg_type) + payload


class FrameReader:
    """Accumulates received bytes and yields whole messages ``(type, payload)``."""

    def __init__(self) -> None:
        self._buffer = bytearray()

    def feed(self, data: bytes) -> list[tuple[int, bytes]]:
        """Add bytes; return the complete messages now available. Raises ValueError on a
        header whose size is shorter than the header itself (a corrupt stream)."""
        self._buffer += data
        out: list[tuple[int, bytes]] = []
        while len(self._buffer) >= HEADER.size:
            size, msg_type = HEADER.unpack_from(self._buffer)
            if size < HEADER.size:
                raise ValueError(f"corrupt RTDE header: size {size}")
            if len(self._buffer) < size:
                break
            out.append((msg_type, bytes(self._buffer[HEADER.size:size])))
            del self._buffer[:size]
        return out


@dataclass(frozen=True)
class Recipe:
    """A set-up recipe: id, variable names and their RTDE types (in wire order)."""

    recipe_id: int
    names: tuple[str, ...]
    types: tuple[str, ...]
    frequency_hz: float = 0.0

    @property
    def valid(self) -> bool:
        return all(t in TYPE_FORMATS for t in self.types)

    @property
    def struct(self) -> struct.Struct:
        return struct.Struct(">" + "".join(TYPE_FORMATS[t] for t in self.types))

    def reply(self) -> bytes:
        """Payload of the controller's answer to ``O`` / ``I``: id + comma-joined types."""
        return bytes([self.recipe_id if self.valid else 0]) + ",".join(self.types).encode()

    def pack(self, values: Mapping[str, Any]) -> bytes:
        """A ``U`` message payload with ``values[name]`` for every field (vectors flattened)."""
        flat: list[Any] = []
        for name, typ in zip(self.names, self.types, strict=True):
            v = values[name]
            if typ.startswith("VECTOR"):
                flat.extend(v)
            else:
                flat.append(v)
        return bytes([self.recipe_id]) + self.struct.pack(*flat)

    def unpack(self, body: bytes) -> dict[str, Any]:
        """Decode a client's ``U`` payload (after the recipe id). Fields past the end of a
        short package are left out (the controller keeps their previous values)."""
        out: dict[str, Any] = {}
        offset = 0
        for name, typ in zip(self.names, self.types, strict=True):
            st = struct.Struct(">" + TYPE_FORMATS[typ])
            if offset + st.size > len(body):
                break
            vals = st.unpack_from(body, offset)
            offset += st.size
            out[name] = list(vals) if typ.startswith("VECTOR") else vals[0]
        return out


def parse_names(payload: bytes) -> tuple[str, ...]:
    return tuple(n.strip() for n in payload.decode("ascii", "replace").split(",") if n.strip())


def output_recipe(recipe_id: int, payload: bytes) -> Recipe:
    """Decode an ``O`` request (protocol v2: double frequency + names)."""
    (frequency_hz,) = struct.unpack_from(">d", payload)
    names = parse_names(payload[8:])
    types = tuple(variable_type(n) or "NOT_FOUND" for n in names)
    return Recipe(recipe_id, names, types, frequency_hz)


def input_recipe(recipe_id: int, payload: bytes, in_use: set[str]) -> Recipe:
    """Decode an ``I`` request; names already owned by another client become ``IN_USE``."""
    names = parse_names(payload)
    types = tuple("IN_USE" if n in in_use else (variable_type(n) or "NOT_FOUND")
                  for n in names)
    return Recipe(recipe_id, names, types)
