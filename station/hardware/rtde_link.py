"""Opening and closing the links to the UR controller: the only place ur_rtde is imported.

The build checks that the RTDE and dashboard ports accept TCP within `connect_timeout_s` (ur_rtde
has no timeout of its own), so a bad address fails at once with `HardwareConnectionError`.
ur_rtde holds the GIL in its constructors: never run a controller emulator in the same process.
"""

import socket
import time
from collections.abc import Callable

import numpy as np

from station.hardware import ft_drivers as ft
from station.hardware.bounded_call import BoundedCall
from station.hardware.config import HardwareConfig, rtde_flag_bits

RTDE_PORT = 30004
DASHBOARD_PORT = 29999
#: The longest each call of the stop sequence is waited for (s; bounded_call.py): together at
#: most STOP_BOUND_S, so that a stop ends within it of the tick that showed the fault (the two
#: disconnects run at once).
STOP_CALL_TIMEOUT_S = {"isConnected": 0.1, "servoStop": 0.4, "stopScript": 0.3, "disconnect": 0.9}
STOP_BOUND_S = 2.0

#: Opens (control, receive) for a configuration; tests replace ur_rtde with one of their own.
Connector = Callable[[HardwareConfig], tuple[object, object]]


class HardwareConnectionError(ValueError):
    """The robot or the sensor cannot be reached or does not behave as configured."""


def first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


def probe_reachable(host: str, ports: tuple[int, ...], timeout_s: float) -> None:
    """Plain TCP connects to each port; HardwareConnectionError (one line) on the first failure."""
    for port in ports:
        try:
            with socket.create_connection((host, port), timeout=timeout_s):
                pass
        except OSError as err:
            why = err.strerror or type(err).__name__
            raise HardwareConnectionError(
                f"robot_ip {host}: nothing accepts TCP on port {port} within {timeout_s:g} s "
                f"({why}); is the controller (or apps.emulate_ur) running?"
            ) from None


def _import_ur_rtde() -> tuple[object, object]:
    """The rtde_control and rtde_receive modules, or one line saying how to install them."""
    try:
        import rtde_control
        import rtde_receive
    except ImportError:
        raise HardwareConnectionError(
            "ur_rtde is not installed; pip install 'ur-rtde==1.6.5' (extra 'hardware')"
        ) from None
    return rtde_control, rtde_receive


def _receive_interface(rtde_receive: object, config: HardwareConfig) -> object:
    return rtde_receive.RTDEReceiveInterface(  # type: ignore[attr-defined]
        config.robot_ip,
        config.controller_rate_hz,
        [],
        False,
        config.rtde_flags.upper_range_registers,
        config.rt_priority,
    )


def connect_ur_rtde(config: HardwareConfig) -> tuple[object, object]:
    """(control, receive) ur_rtde interfaces, or HardwareConnectionError with one line."""
    probe_reachable(config.robot_ip, (RTDE_PORT, DASHBOARD_PORT), config.connect_timeout_s)
    rtde_control, rtde_receive = _import_ur_rtde()
    receive = control = None
    try:
        receive = _receive_interface(rtde_receive, config)
        control = rtde_control.RTDEControlInterface(  # type: ignore[attr-defined]
            config.robot_ip,
            config.controller_rate_hz,
            rtde_flag_bits(config.rtde_flags),
            50002,
            config.rt_priority,
        )
    except RuntimeError as err:
        if receive is not None:
            receive.disconnect()  # type: ignore[attr-defined]
        raise HardwareConnectionError(
            f"robot_ip {config.robot_ip}: ur_rtde could not connect: {first_line(err)}"
        ) from None
    return control, receive


def close_rtde(control: object, receive: object) -> list[tuple[str, object]]:
    """disconnect() both sides at once, within STOP_CALL_TIMEOUT_S["disconnect"] (closing after
    a failure: the first error is the one reported); what each did."""
    timeout = STOP_CALL_TIMEOUT_S["disconnect"]
    # Both at once: each waits for its own threads to end.
    calls = [(side, BoundedCall(handle.disconnect, f"disconnect {side}"))  # type: ignore[attr-defined]
             for side, handle in (("control", control), ("receive", receive))]  # fmt: skip
    deadline = time.perf_counter() + timeout
    return [
        (f"disconnect {side}", call.outcome(deadline - time.perf_counter()).describe(timeout))
        for side, call in calls
    ]


def read_joint_positions(config: HardwareConfig, samples: int = 25) -> np.ndarray:
    """The arm's joint angles now as the model has them (calibration offsets added), the mean of
    `samples` packages, read over RTDE without the control interface: no script is uploaded,
    nothing can move, so it may run while the arm is in freedrive or jogged on the pendant."""
    probe_reachable(config.robot_ip, (RTDE_PORT,), config.connect_timeout_s)
    _, rtde_receive = _import_ur_rtde()
    try:
        receive = _receive_interface(rtde_receive, config)
    except RuntimeError as err:
        raise HardwareConnectionError(
            f"robot_ip {config.robot_ip}: ur_rtde could not connect: {first_line(err)}"
        ) from None
    try:
        readings, stamp = [], None
        deadline = time.monotonic() + max(1.0, 4 * samples / config.controller_rate_hz)
        while len(readings) < samples and time.monotonic() < deadline:
            now = receive.getTimestamp()  # type: ignore[attr-defined]
            if now != stamp:
                stamp = now
                readings.append(receive.getActualQ())  # type: ignore[attr-defined]
            time.sleep(0.5 / config.controller_rate_hz)
    finally:
        receive.disconnect()  # type: ignore[attr-defined]
    if len(readings) < samples:
        raise HardwareConnectionError(
            f"robot_ip {config.robot_ip}: {len(readings)} of {samples} RTDE packages arrived"
        )
    offsets = np.asarray(config.kinematics.joint_offsets, dtype=float)
    return np.mean(np.asarray(readings, dtype=float), axis=0) + offsets


def make_ft_for(config: HardwareConfig, control: object, receive: object) -> ft.FtSource:
    """The configured F/T source, wired to ur_rtde for `rtde_tcp_force`."""
    source_config = config.ft_source
    if isinstance(source_config, ft.RtdeTcpForceConfig):
        return ft.make_ft_source(
            source_config,
            get_force=receive.getActualTCPForce,  # type: ignore[attr-defined]
            get_timestamp=receive.getTimestamp,  # type: ignore[attr-defined]
            zero=control.zeroFtSensor,  # type: ignore[attr-defined]
        )
    return ft.make_ft_source(source_config)
