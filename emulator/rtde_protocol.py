"""RTDE wire format (protocol version 2) for the loopback UR controller emulator.

Pure functions and tables: frame packing, an incremental frame splitter for a TCP byte stream,
the type of every RTDE variable the emulator serves or accepts, and value (de)serialisation.
Frames are `>H size` (including the 3-byte header), `>B type`, payload, all big-endian.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Iterator, Sequence

# Message types (ASCII codes).
REQUEST_PROTOCOL_VERSION = ord("V")
GET_URCONTROL_VERSION = ord("v")
TEXT_MESSAGE = ord("M")
DATA_PACKAGE = ord("U")
CONTROL_PACKAGE_SETUP_OUTPUTS = ord("O")
CONTROL_PACKAGE_SETUP_INPUTS = ord("I")
CONTROL_PACKAGE_START = ord("S")
CONTROL_PACKAGE_PAUSE = ord("P")

HEADER = struct.Struct(">HB")

# struct format of each RTDE type (without the '>' prefix).
TYPE_FORMATS: dict[str, str] = {
    "VECTOR6D": "6d",
    "VECTOR3D": "3d",
    "VECTOR6INT32": "6i",
    "VECTOR6UINT32": "6I",
    "DOUBLE": "d",
    "UINT64": "Q",
    "UINT32": "I",
    "INT32": "i",
    "UINT8": "B",
    "BOOL": "?",
}

# Fixed-name outputs the controller can stream (UR RTDE guide, CB3 3.x / e-Series 5.x).
_OUTPUT_TYPES: dict[str, str] = {
    "timestamp": "DOUBLE",
    "target_q": "VECTOR6D",
    "target_qd": "VECTOR6D",
    "target_qdd": "VECTOR6D",
    "target_current": "VECTOR6D",
    "target_moment": "VECTOR6D",
    "actual_q": "VECTOR6D",
    "actual_qd": "VECTOR6D",
    "actual_current": "VECTOR6D",
    "actual_current_window": "VECTOR6D",
    "actual_current_as_torque": "VECTOR6D",
    "joint_control_output": "VECTOR6D",
    "actual_TCP_pose": "VECTOR6D",
    "actual_TCP_speed": "VECTOR6D",
    "actual_TCP_force": "VECTOR6D",
    "target_TCP_pose": "VECTOR6D",
    "target_TCP_speed": "VECTOR6D",
    "actual_digital_input_bits": "UINT64",
    "joint_temperatures": "VECTOR6D",
    "actual_execution_time": "DOUBLE",
    "robot_mode": "INT32",
    "joint_mode": "VECTOR6INT32",
    "safety_mode": "INT32",
    "safety_status": "INT32",
    "actual_tool_accelerometer": "VECTOR3D",
    "speed_scaling": "DOUBLE",
    "target_speed_fraction": "DOUBLE",
    "actual_momentum": "DOUBLE",
    "actual_main_voltage": "DOUBLE",
    "actual_robot_voltage": "DOUBLE",
    "actual_robot_current": "DOUBLE",
    "actual_joint_voltage": "VECTOR6D",
    "actual_digital_output_bits": "UINT64",
    "runtime_state": "UINT32",
    "elbow_position": "VECTOR3D",
    "elbow_velocity": "VECTOR3D",
    "robot_status_bits": "UINT32",
    "safety_status_bits": "UINT32",
    "analog_io_types": "UINT32",
    "standard_analog_input0": "DOUBLE",
    "standard_analog_input1": "DOUBLE",
    "standard_analog_output0": "DOUBLE",
    "standard_analog_output1": "DOUBLE",
    "io_current": "DOUBLE",
    "euromap67_input_bits": "UINT32",
    "euromap67_output_bits": "UINT32",
    "euromap67_24V_voltage": "DOUBLE",
    "euromap67_24V_current": "DOUBLE",
    "tool_mode": "UINT32",
    "tool_analog_input_types": "UINT32",
    "tool_analog_input0": "DOUBLE",
    "tool_analog_input1": "DOUBLE",
    "tool_output_voltage": "INT32",
    "tool_output_current": "DOUBLE",
    "tool_temperature": "DOUBLE",
    "tcp_force_scalar": "DOUBLE",
    "output_bit_registers0_to_31": "UINT32",
    "output_bit_registers32_to_63": "UINT32",
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
    "tool_output_mode": "UINT8",
    "tool_digital_output0_mode": "UINT8",
    "tool_digital_output1_mode": "UINT8",
    "payload": "DOUBLE",
    "payload_cog": "VECTOR3D",
    "payload_inertia": "VECTOR6D",
    "script_control_line": "UINT32",
    "ft_raw_wrench": "VECTOR6D",
    "joint_position_deviation_ratio": "DOUBLE",
    "collision_detection_ratio": "DOUBLE",
    "actual_qdd": "VECTOR6D",
    "target_TCP_acceleration": "VECTOR6D",
}

_INPUT_TYPES: dict[str, str] = {
    "speed_slider_mask": "UINT32",
    "speed_slider_fraction": "DOUBLE",
    "standard_digital_output_mask": "UINT8",
    "standard_digital_output": "UINT8",
    "configurable_digital_output_mask": "UINT8",
    "configurable_digital_output": "UINT8",
    "tool_digital_output_mask": "UINT8",
    "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8",
    "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE",
    "standard_analog_output_1": "DOUBLE",
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
    "external_force_torque": "VECTOR6D",
}

_REGISTER = re.compile(r"^(input|output)_(int|double|bit)_register_(\d+)$")
_REGISTER_TYPES = {"int": "INT32", "double": "DOUBLE", "bit": "BOOL"}


def _register_type(name: str, direction: str) -> str | None:
    """Type of a numbered register; input registers can also be read as outputs."""
    match = _REGISTER.match(name)
    if match is None:
        return None
    kind, index = match.group(2), int(match.group(3))
    if match.group(1) == "output" and direction == "input":
        return None
    if kind == "bit" and not 64 <= index <= 127:
        return None
    if kind != "bit" and index > 47:
        return None
    return _REGISTER_TYPES[kind]


def output_type(name: str) -> str | None:
    """RTDE type of an output (controller → client) variable, or None if unknown."""
    return _OUTPUT_TYPES.get(name) or _register_type(name, "output")


def input_type(name: str) -> str | None:
    """RTDE type of an input (client → controller) variable, or None if unknown."""
    return _INPUT_TYPES.get(name) or _register_type(name, "input")


def pack_frame(message_type: int, payload: bytes = b"") -> bytes:
    """One RTDE frame."""
    return HEADER.pack(HEADER.size + len(payload), message_type) + payload


class FrameSplitter:
    """Cuts a TCP byte stream into (type, payload) frames as bytes arrive."""

    def __init__(self) -> None:
        self._buffer = bytearray()

    def feed(self, data: bytes) -> Iterator[tuple[int, bytes]]:
        self._buffer.extend(data)
        while len(self._buffer) >= HEADER.size:
            size, message_type = HEADER.unpack_from(self._buffer)
            if size < HEADER.size:
                raise ValueError(f"RTDE frame size {size} below the header size")
            if len(self._buffer) < size:
                return
            payload = bytes(self._buffer[HEADER.size : size])
            del self._buffer[:size]
            yield message_type, payload


def recipe_format(types: Sequence[str]) -> struct.Struct:
    """struct of a recipe's values (big-endian, no padding)."""
    return struct.Struct(">" + "".join(TYPE_FORMATS[t] for t in types))


def flatten_values(types: Sequence[str], values: Sequence[object]) -> list[object]:
    """Flatten vector values so they can be handed to `struct.pack`."""
    flat: list[object] = []
    for rtde_type, value in zip(types, values, strict=True):
        if rtde_type.startswith("VECTOR"):
            flat.extend(value)  # type: ignore[arg-type]
        else:
            flat.append(value)
    return flat


def unflatten_values(types: Sequence[str], flat: Sequence[object]) -> list[object]:
    """Inverse of `flatten_values`: vectors come back as tuples."""
    out: list[object] = []
    i = 0
    for rtde_type in types:
        n = 6 if rtde_type.startswith("VECTOR6") else 3 if rtde_type == "VECTOR3D" else 1
        out.append(tuple(flat[i : i + n]) if n > 1 else flat[i])
        i += n
    return out


def parse_names(payload: bytes) -> list[str]:
    """Comma-separated variable names of a setup request."""
    text = payload.decode("ascii", errors="replace").strip("\x00 ")
    return [name.strip() for name in text.split(",") if name.strip()]
