"""What a tick reads from the UR controller, and how it becomes `station.status`.

Pure parts of the hardware interface: the reading of one tick, the safety and runtime bits that
mean a stopped arm, the data-delay and frozen-clock checks, the F/T sample's flags. The layout of
`station.status` is systems/safety_supervisor.py's.
"""

import collections
import math
from dataclasses import dataclass

import numpy as np

from station.hardware import ft_drivers as ft
from systems import safety_supervisor as ss

RUNTIME_PLAYING = 2

# safety_status_bits (UR RTDE guide): which bits mean "the arm was stopped by the safety system".
SAFETY_PROTECTIVE_BITS = (1 << 2) | (1 << 4) | (1 << 8) | (1 << 9) | (1 << 10)  # protective,
# safeguard, violation, fault, stopped due to safety
SAFETY_EMERGENCY_BITS = (1 << 5) | (1 << 6) | (1 << 7)  # system, robot, emergency stopped

_NAN6 = (math.nan,) * 6


@dataclass
class RtdeReading:
    """One tick's reading of the controller (robot units: rad, m, axis-angle, s). `tcp_pose` is
    NaN in the ticks that do not need it (F/T in the sensor's axes and no tool weight)."""

    q: np.ndarray
    qd: np.ndarray
    tcp_pose: np.ndarray
    timestamp: float
    safety_bits: int
    runtime_state: int
    receive_connected: bool
    control_connected: bool


def read_controller(receive: object, control: object, with_pose: bool = True) -> RtdeReading:
    """One getter call per quantity; the TCP pose only `with_pose` (else NaN)."""
    pose = receive.getActualTCPPose() if with_pose else _NAN6  # type: ignore[attr-defined]
    return RtdeReading(
        q=np.array(receive.getActualQ(), dtype=float),  # type: ignore[attr-defined]
        qd=np.array(receive.getActualQd(), dtype=float),  # type: ignore[attr-defined]
        tcp_pose=np.array(pose, dtype=float),
        timestamp=float(receive.getTimestamp()),  # type: ignore[attr-defined]
        safety_bits=int(receive.getSafetyStatusBits()),  # type: ignore[attr-defined]
        runtime_state=int(receive.getRuntimeState()),  # type: ignore[attr-defined]
        receive_connected=bool(receive.isConnected()),  # type: ignore[attr-defined]
        control_connected=bool(control.isConnected()),  # type: ignore[attr-defined]
    )


class DataDelay:
    """How much later than usual the controller's data is (s), tick by tick.

    The host clock minus the controller's timestamp of the newest package, over its smallest
    value in the last `window_s` of host time: the clocks' offset and their slow drift cancel,
    and what remains is how much older this package is than the freshest ones were (packages
    delayed on the link, a receive thread falling behind, a frozen stream).
    """

    def __init__(self, window_s: float = 2.0) -> None:
        self._window = window_s
        self._minima: collections.deque[tuple[float, float]] = collections.deque()

    def reset(self) -> None:
        self._minima.clear()

    def update(self, host_time_s: float, controller_time_s: float) -> float:
        offset = host_time_s - controller_time_s
        minima = self._minima
        while minima and minima[-1][1] >= offset:
            minima.pop()
        minima.append((host_time_s, offset))
        while minima[0][0] < host_time_s - self._window:
            minima.popleft()
        return offset - minima[0][1]


def status_from_reading(
    reading: RtdeReading, frozen_ticks: int, stale_cycles: int, delay_s: float = 0.0,
    max_delay_s: float = math.inf,
) -> np.ndarray:  # fmt: skip
    """The controller's part of `station.status`: data stale when the timestamp stood still for
    more than `stale_cycles` ticks or the data is `max_delay_s` later than usual (DataDelay)."""
    status = np.zeros(ss.STATUS_SIZE)
    if not (reading.receive_connected and reading.control_connected):
        status[ss.LINK_LOST] = 1.0
    if frozen_ticks > stale_cycles or delay_s > max_delay_s:
        status[ss.TIMESTAMP_FROZEN] = 1.0
    if reading.safety_bits & SAFETY_PROTECTIVE_BITS:
        status[ss.PROTECTIVE_STOP] = 1.0
    if reading.safety_bits & SAFETY_EMERGENCY_BITS:
        status[ss.EMERGENCY_STOP] = 1.0
    if reading.runtime_state != RUNTIME_PLAYING:
        status[ss.PROGRAM_NOT_RUNNING] = 1.0
    return status


def status_from_ft(sample: ft.FtSample) -> np.ndarray:
    """The F/T part of `station.status`: stale, non-finite or otherwise invalid."""
    status = np.zeros(ss.STATUS_SIZE)
    if sample.valid:
        return status
    if sample.reason in ("stale", "no sample yet"):
        status[ss.FT_STALE] = 1.0
    elif sample.reason.startswith("non-finite"):
        status[ss.FT_NONFINITE] = 1.0
    else:
        status[ss.FT_INVALID] = 1.0
    return status


def controller_fault(receive: object, control: object) -> str:
    """'' while the controller is fine, else what is wrong (the checks of a driver tick)."""
    if not (receive.isConnected() and control.isConnected()):  # type: ignore[attr-defined]
        return "link lost"
    bits = int(receive.getSafetyStatusBits())  # type: ignore[attr-defined]
    if bits & SAFETY_PROTECTIVE_BITS:
        return "protective stop"
    if bits & SAFETY_EMERGENCY_BITS:
        return "emergency stop"
    if int(receive.getRuntimeState()) != RUNTIME_PLAYING:  # type: ignore[attr-defined]
        return "program not running"
    return ""


def controller_period(timestamps: list[float]) -> float:
    """The controller's period from polled timestamps: their smallest step (repeats ignored);
    NaN with too few. The controller stamps every package on its cycle grid, so a poller that
    a busy host holds up sees whole multiples of the period, never less (a median of a few
    steps once read a 500 Hz stream as 250 Hz)."""
    steps = np.diff(np.asarray(timestamps, dtype=float))
    steps = steps[steps > 0]
    return float(np.min(steps)) if steps.size else math.nan


def fitting_period(timestamps: list[float], periods: tuple[float, ...]) -> float:
    """The longest of `periods` whose whole multiples every step of the polled timestamps is
    (repeats ignored); NaN if none fits or too few. A poller that a busy host holds up skips
    packages, so it sees whole multiples of the controller's period, never less: a 500 Hz stream
    read every other package still fits 2 ms and no longer period (steps of 4, 6, ... ms), while
    a 125 Hz stream fits 8 ms."""
    steps = np.diff(np.asarray(timestamps, dtype=float))
    steps = steps[steps > 0]
    if not steps.size:
        return math.nan
    fits = [p for p in periods if np.all(np.abs(steps / p - np.round(steps / p)) < 0.25)]
    return max(fits, default=math.nan)
