"""The hardware interface: a real (or emulated) UR5 over ur_rtde and a wrist F/T sensor, behind
the simulated station's port contract (ARCHITECTURE.md).

`MakeHardwareInterface(config)` returns a `HardwareInterface` Diagram with exactly the station's
ports:

    input   ur5.position (6, rad)            servoJ joint position command
    outputs ur5.position_measured (6, rad)   getActualQ (+ calibration offsets)
            ur5.velocity_estimated (6, rad/s) getActualQd
            ur5.state_estimated (12)         [q; q̇]
            ft.wrench (6, N, N·m)            environment's wrench on the tool, sensor frame, tool
                                             weight compensated; NaN while the sample is invalid
            station.status (8)               fault flags, layout of systems/safety_supervisor.py

Inside, the command goes through a `SafetySupervisor` (the interface never drives the arm without
the second safety layer) to `UrRtdeDriver`, whose periodic update at the controller rate is the
whole I/O cycle: pace, read the controller (q, q̇, TCP pose, timestamp, safety bits, runtime state,
isConnected of both interfaces), poll the F/T source, fill `station.status`, and then either send
one servoJ or, on any fault or a supervisor trip, run the stop sequence servoStop → stopScript →
disconnect. It never resumes by itself: `reconnect()` is explicit. The servoJ feeds the
controller's watchdog (it updates the watched input register), so a tick sends no kick after
it: ur_rtde does not disable Nagle's algorithm, and a second small package right behind the
first waits for the controller's delayed ACK, which stalls the next servoJ by up to 40 ms.

Pacing: with `pacing: rtde_stream` (the default) each tick starts when the controller's next
state package is in (its timestamp moved on; slept towards, then polled), so the loop runs on
the controller's clock: every tick reads exactly one new package and commands right after it,
at the same delay every tick and every trial, which a learner that models the loop needs (UR's
ROS driver paces on the stream the same way). With `pacing: wait_period` each tick starts with
ur_rtde's waitPeriod on the previous tick's initPeriod, a fixed grid of the host's clock: near
the packages' phase, or as the two clocks drift, some ticks read a package twice and others
miss one (measured against the emulator: 2-11 % of the ticks of a button run; 0-0.3 % on
the stream). Either way the Simulator needs no real-time rate, and the waits release the GIL,
so the F/T receiver thread keeps stamping packets. With `pacing: none` the caller paces
(Simulator.set_target_realtime_rate(1.0)).

Connection: the build checks the configuration and that the RTDE and dashboard ports accept TCP
within `connect_timeout_s` (ur_rtde has no timeout of its own), so a bad address fails at once with
`HardwareConnectionError`. ur_rtde is imported and constructed only in the initialization event
(`Simulator.Initialize()`), right before the first tick, because setWatchdog must be followed by
commands within 1/min_frequency. ur_rtde holds the GIL in its constructors: never run a
controller emulator in the same process.

Between episodes nothing ticks; a keeper thread kicks the watchdog while the driver is idle (at
most `idle_keepalive_s`), so a learner's update between iterations does not stop the script.
The stop sequence takes about 1 s (each ur_rtde disconnect sleeps 500 ms) inside the tick that
runs it; with either link down servoStop/stopScript are skipped (ur_rtde would block).

Meshcat (optional): a model-only UR5 plant posed from the measured joints.

Frames: the TCP pose is the controller's (base frame); gravity is taken along -z of the robot
base (an upright base). The UR5 kinematics elsewhere are the nominal DH; only per-joint offsets
are calibrated (q_model = q_robot + offsets).
"""

import collections
import dataclasses
import math
import os
import socket
import threading
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat, MeshcatVisualizer, SceneGraph
from pydrake.math import RollPitchYaw
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import (
    BasicVector,
    Context,
    Diagram,
    DiagramBuilder,
    DiscreteValues,
    LeafSystem,
    State,
)
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from station.hardware import ft_drivers as ft
from station.hardware.bounded_call import BoundedCall, call_within
from station.hardware.config import (
    HardwareConfig,
    HardwareConfigError,
    rtde_flag_bits,
    validate_hardware_config,
)
from systems import safety_supervisor as ss

PACKAGE_XML = Path(__file__).resolve().parents[2] / "models" / "package.xml"
UR5_URL = "package://ilc_admittance_models/ur5/ur5.sdf"
RTDE_PORT = 30004
DASHBOARD_PORT = 29999
RUNTIME_PLAYING = 2

# safety_status_bits (UR RTDE guide): which bits mean "the arm was stopped by the safety system".
SAFETY_PROTECTIVE_BITS = (1 << 2) | (1 << 4) | (1 << 8) | (1 << 9) | (1 << 10)  # protective,
# safeguard, violation, fault, stopped due to safety
SAFETY_EMERGENCY_BITS = (1 << 5) | (1 << 6) | (1 << 7)  # system, robot, emergency stopped

#: `pacing: rtde_stream`: how often the wait looks at the controller's timestamp (time.sleep
#: wakes ~50-100 µs late on Linux, so a new package is seen within ~0.2 ms), from how long before
#: the next package is due (it sleeps until then), and the longest wait, in control periods:
#: room for a package up to half a period late.
STREAM_POLL_S = 0.0001
STREAM_POLL_AHEAD_S = 0.001
STREAM_WAIT_PERIODS = 1.5
#: `emulator_lock_step`: the longest a tick waits for its package (s), longer than the
#: emulator's hold (LOCK_STEP_HOLD_S), so that a client stalled by the machine is waited for by
#: the emulator rather than ticking on an old package.
LOCK_STEP_PACKAGE_WAIT_S = 0.3
#: The longest each call of the stop sequence is waited for (s; bounded_call.py): together at
#: most STOP_BOUND_S, so that a stop ends within it of the tick that showed the fault.
STOP_CALL_TIMEOUT_S = {"isConnected": 0.1, "servoStop": 0.4, "stopScript": 0.3, "disconnect": 0.9}
STOP_BOUND_S = 2.0
#: A tick's command goes out this long (simulated time) after the tick, in an update of its own:
#: then the controllers' updates of the tick have run, so the servoJ answering package k carries
#: the command computed from package k, as a controller's loop reads, computes and writes in one
#: cycle. (At the tick's own instant it would run before them, and carry the command of the
#: tick before: a control period more of delay than the simulated station has.)
SEND_OFFSET_S = 1e-6
#: After a tare the driver averages TARE_SAMPLES fresh readings (those from TARE_SETTLE_S after
#: the request on: the device's bias takes effect over its link; at most TARE_TIMEOUT_S) and
#: subtracts that mean from then on: a device that tares on one noisy sample leaves each trial a
#: constant offset of the noise's σ, different every trial, which no learner can learn away
#: (σ/√n averaged). Counted in samples, not seconds: a stream may pause (a lock-stepped
#: emulator holds its next package for a while after a move's last servoJ).
TARE_SETTLE_S = 0.02
TARE_SAMPLES = 32
TARE_TIMEOUT_S = 1.0
TICK_LOG_ROWS = 20000  # ring buffer of per-tick records (~160 s at 125 Hz, 40 s at 500 Hz)
TICK_LOG_COLUMNS = (
    "host_time",
    "rtde_timestamp",
    "safety_bits",
    "runtime_state",
    "connected",
    "ft_valid",
    "status_bits",
    "servoj_sent",
    "compute_s",
    "observe_s",
    "wait_start",
    "wait_end",
    "wait_start_cpu",
    "wait_end_cpu",
)


_SENT_COLUMN = TICK_LOG_COLUMNS.index("servoj_sent")
_COMPUTE_COLUMN = TICK_LOG_COLUMNS.index("compute_s")
_NAN6 = (math.nan,) * 6


class HardwareConnectionError(ValueError):
    """The robot or the sensor cannot be reached or does not behave as configured."""


# --------------------------------------------------------------------------------------------
# Pure parts
# --------------------------------------------------------------------------------------------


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


def tick_intervals(log: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The per-tick durations of a tick log (UrRtdeDriver.tick_log), s: compute and observe
    of the ticks that sent a servoJ, host_work / host_cpu from one pacing wait's end to the
    next one's start (wall / thread CPU), period between ticks, paced_period between the ends
    of consecutive waits."""
    sent = log["servoj_sent"] > 0.5
    host_work = log["wait_start"][1:] - log["wait_end"][:-1]
    host_cpu = log["wait_start_cpu"][1:] - log["wait_end_cpu"][:-1]
    paced = np.diff(log["wait_end"])
    return {
        "compute": log["compute_s"][sent],
        "observe": log["observe_s"][sent],
        "host_work": host_work[np.isfinite(host_work)],
        "host_cpu": host_cpu[np.isfinite(host_cpu)],
        "period": np.diff(log["host_time"]),
        "paced_period": paced[np.isfinite(paced)],
    }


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


def rotation_from_rotvec(rotvec: np.ndarray) -> np.ndarray:
    """UR axis-angle [rx, ry, rz] → rotation matrix (Rodrigues' formula)."""
    rx, ry, rz = (float(v) for v in rotvec)
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle < 1e-12:
        return np.eye(3)
    x, y, z = rx / angle, ry / angle, rz / angle
    c, s = math.cos(angle), math.sin(angle)
    t = 1.0 - c
    return np.array(
        [
            [t * x * x + c, t * x * y - s * z, t * x * z + s * y],
            [t * x * y + s * z, t * y * y + c, t * y * z - s * x],
            [t * x * z - s * y, t * y * z + s * x, t * z * z + c],
        ]
    )


@dataclass
class ToolLoad:
    """The tool's weight parameters: mass (kg), centre of mass in the sensor frame (m)."""

    mass: float
    com: np.ndarray


def environment_wrench(
    sample: ft.FtSample,
    base_axes: bool,
    R_BT: np.ndarray,
    R_TS: np.ndarray,
    tool: ToolLoad,
    R_BS_at_bias: np.ndarray | None,
) -> np.ndarray:
    """The sensor-frame, tool-weight compensated wrench of a sample; NaN when it is invalid.

    `base_axes`: the sample is in robot base axes (the UR's actual_TCP_force), turned into the
    sensor's axes here (its moment stays about the TCP). Gravity is -z of the base.
    """
    if not sample.valid:
        return np.full(6, np.nan)
    wrench = np.asarray(sample.wrench, dtype=float)
    if not base_axes and tool.mass == 0.0:
        return wrench  # in the sensor's axes already, nothing to compensate: no rotation needed
    R_BS = R_BT @ R_TS
    if base_axes:
        wrench = np.concatenate([R_BS.T @ wrench[:3], R_BS.T @ wrench[3:]])
    if tool.mass == 0.0:
        return wrench
    return ft.compensate_tool_weight(wrench, tool.mass, tool.com, R_BS, R_BS_at_bias)


def _thread_ids() -> set[int]:
    """Native ids of this process's threads (Linux; empty elsewhere)."""
    try:
        return {int(tid) for tid in os.listdir("/proc/self/task")}
    except OSError:
        return set()


def controller_period(timestamps: list[float]) -> float:
    """The controller's period from polled timestamps: their smallest step (repeats ignored);
    NaN with too few. The controller stamps every package on its cycle grid, so a poller that
    a busy host holds up sees whole multiples of the period, never less (a median of a few
    steps once read a 500 Hz stream as 250 Hz)."""
    steps = np.diff(np.asarray(timestamps, dtype=float))
    steps = steps[steps > 0]
    return float(np.min(steps)) if steps.size else math.nan


def first_line(err: BaseException) -> str:
    text = str(err).strip()
    return text.splitlines()[0] if text else type(err).__name__


# --------------------------------------------------------------------------------------------
# Connecting (the only place ur_rtde is imported)
# --------------------------------------------------------------------------------------------

Connector = Callable[[HardwareConfig], tuple[object, object]]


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
    if isinstance(source_config, ft.OptoForceUsbConfig):
        raise HardwareConfigError(
            "hardware.ft_source.kind = 'optoforce_usb' is not supported by the hardware "
            "interface yet (it needs a serial reader); accepted: optoforce_ethernet, ati_netft, "
            "rtde_tcp_force"
        )
    return ft.make_ft_source(source_config)


# --------------------------------------------------------------------------------------------
# The driver LeafSystem
# --------------------------------------------------------------------------------------------


@dataclass
class MoveConfig:
    """A slow joint move streamed as servoJ (`UrRtdeDriver.move_to`): rad, rad/s, s, N, N·m.

    A move makes no contact (it ends start_gap_m short of the switch), though it may leave one
    (a trial that ends holding a switch in): once the sensor is tared, a rise of the compensated
    F/T force or torque magnitude above the least it has been in the move by more than
    `max_force_change_N` / `max_torque_change_Nm` is a collision; before the first tare (an
    unknown offset), a change from the move's start by as much. So is a move the sensor cannot
    watch (an invalid or stale sample). Either runs the stop sequence. The limits leave room for
    an uncompensated tool weight turning with the wrist (0.35 kg: up to 7 N).

    Settled (`settle_*`, within `settle_timeout_s` or the move fails), the move holds the target
    until the arm is at rest (`rest_*`) or for `rest_timeout_s` more, which is no failure: a
    trial starts where the move left the arm, and an arm still 1e-3 rad (some 0.4 mm at the
    tool) off and moving starts every trial differently, which is what iterative learning
    cannot learn."""

    max_joint_speed: float = 0.25  # peak speed of the minimum-jerk move, every joint
    min_duration_s: float = 0.2
    settle_tolerance_rad: float = 1e-3
    settle_speed_rad_s: float = 1e-2
    settle_timeout_s: float = 2.0
    rest_tolerance_rad: float = 2e-5
    rest_speed_rad_s: float = 1e-3
    rest_timeout_s: float = 0.5
    max_force_change_N: float = 10.0
    max_torque_change_Nm: float = 1.0


@dataclass
class MoveResult:
    """What one `move_to` did."""

    ok: bool
    duration_s: float
    distance_rad: float  # largest joint distance at the move's start
    error_rad: float  # largest joint error at its end
    why: str = ""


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


class UrRtdeDriver(LeafSystem):
    """The I/O cycle with the controller and the F/T sensor, one periodic update per period.

    Input ports:
        ur5.position (6, rad): the (supervised) servoJ command of this tick
        stop_request (1): > 0.5 runs the stop sequence instead of servoJ
    Output ports (from state, so loops through this system are not algebraic):
        ur5.position_measured (6, rad), ur5.velocity_estimated (6, rad/s),
        ur5.state_estimated (12), ft.wrench (6, N, N·m), station.status (8)

    The ur_rtde objects and the F/T source live on this object, not in the context: one driver
    talks to one robot, so use one context per driver.
    """

    def __init__(
        self,
        config: HardwareConfig,
        connector: Connector = connect_ur_rtde,
        ft_factory: Callable[[HardwareConfig, object, object], ft.FtSource] = make_ft_for,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        super().__init__()
        self.config = config
        self._dt = config.control_period_s
        self._connector = connector
        self._ft_factory = ft_factory
        self._clock = clock
        self._offsets = np.asarray(config.kinematics.joint_offsets, dtype=float)
        self._R_TS = RollPitchYaw(config.tool.sensor_rpy_in_tcp).ToRotationMatrix().matrix()
        self._tool = ToolLoad(config.tool.mass, np.asarray(config.tool.com, dtype=float))
        self._base_axes = isinstance(config.ft_source, ft.RtdeTcpForceConfig)
        # The wrench needs the TCP orientation only in base axes or with a tool weight.
        self._needs_pose = self._base_axes or self._tool.mass != 0.0
        self._R_BS_at_bias: np.ndarray | None = None
        self._tare_residual = np.zeros(6)  # the mean reading after the last tare (_average_tare)

        self._command = self.DeclareVectorInputPort("ur5.position", 6)
        self._stop_request = self.DeclareVectorInputPort("stop_request", 1)
        nan6 = np.full(6, np.nan)
        self._q = self.DeclareDiscreteState(nan6)
        self._qd = self.DeclareDiscreteState(nan6)
        self._wrench = self.DeclareDiscreteState(nan6)
        self._status = self.DeclareDiscreteState(np.zeros(ss.STATUS_SIZE))
        self.DeclareStateOutputPort("ur5.position_measured", self._q)
        self.DeclareStateOutputPort("ur5.velocity_estimated", self._qd)
        self.DeclareVectorOutputPort(
            "ur5.state_estimated", 12, self._calc_state, prerequisites_of_calc={self.xd_ticket()}
        )
        self.DeclareStateOutputPort("ft.wrench", self._wrench)
        self.DeclareStateOutputPort("station.status", self._status)
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        # An unrestricted update, which the Simulator runs (and applies) before the discrete
        # updates of the same instant: the controllers' updates of this tick (supervisor,
        # admittance, IK) see this tick's reading, not the previous one's, as the station's
        # plant (Drake's discrete MultibodyPlant also steps in an unrestricted update) does.
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._dt, 0.0, self._tick)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._dt, SEND_OFFSET_S, self._send)

        self._control: object | None = None
        self._receive: object | None = None
        self._ft: ft.FtSource | None = None
        self._stopped = False
        self.stop_reason = ""
        self.stop_events: list[tuple[str, object]] = []
        self.stop_duration_s = 0.0
        # A stop call that did not return within its bound (bounded_call.py): its thread may
        # still hold ur_rtde, so the process must not wait for it at exit either.
        self.stop_abandoned = False
        self.stopped_at = math.nan
        self._latched_status = np.zeros(ss.STATUS_SIZE)
        self._t_cycle: object | None = None
        self._stream_ticked = False  # rtde_stream: a tick of this episode has run
        # What a tick leaves to its send (SEND_OFFSET_S later): its status, its start on the
        # clock and its row of the tick log; None once sent (or when the tick stopped).
        self._to_send: tuple[np.ndarray, float, int] | None = None
        self._package_seen_at = -math.inf  # host time a new package was first seen (rtde_stream)
        # When this tick's pacing wait started and ended (NaN: no wait, e.g. an episode's first),
        # on the clock and on the ticking thread's CPU clock.
        self._wait_start = self._wait_end = math.nan
        self._wait_start_cpu = self._wait_end_cpu = math.nan
        self._last_timestamp: float | None = None
        self._frozen_ticks = 0
        # Lock step: the F/T sample's sequence at the last read, and for how many reads since.
        self._ft_sequence: int | None = None
        self._ft_still_reads = 0
        self._delay = DataDelay()
        self._last_delay_s = 0.0
        self.servoj_count = 0
        self.idle_kicks = 0
        self.detected_controller_period_s = math.nan
        # Serialises the ur_rtde calls of the ticks, the stop sequence and the idle keeper.
        self._io_lock = threading.RLock()
        self._last_io = clock()
        self._keeper: threading.Thread | None = None
        self._keeper_stop = threading.Event()
        self._log = np.full((TICK_LOG_ROWS, len(TICK_LOG_COLUMNS)), np.nan)
        self._log_rows = 0
        # Real-time scheduling of the ticking thread (rt_priority > 0): while it ticks only.
        self._rt_tid: int | None = None  # the thread raised to SCHED_FIFO, None while not
        self._rt_restore: tuple[int, object] | None = None  # its policy and param before
        self.rt_error = ""  # why raising it failed (then it is not tried again)
        # The last measured joints (robot units), from a tick or a move: what the outputs keep
        # after a stop.
        self._last_joints: tuple[np.ndarray, np.ndarray] | None = None

    # ---------------------------------------------------------------- connection

    @property
    def connected(self) -> bool:
        return self._control is not None and not self._stopped

    @property
    def stopped(self) -> bool:
        return self._stopped

    def connect(self) -> None:
        """Open the F/T source and ur_rtde, set the watchdog, check the rate and the first F/T
        sample. Everything opened is closed again if a step fails."""
        if self._control is not None:
            return
        cfg = self.config
        threads_before = _thread_ids()
        control, receive = self._connector(cfg)
        # ur_rtde's own threads (receive, control): 1.6.5 leaves them at normal scheduling
        # whatever rt_priority it is given (measured), so raise them here.
        ur_rtde_threads = sorted(_thread_ids() - threads_before)
        try:
            # Right after connecting: without it a crashed client leaves the last command on.
            control.setWatchdog(cfg.watchdog_min_frequency_hz)  # type: ignore[attr-defined]
            self._check_rate(control, receive)
            source = self._ft_factory(cfg, control, receive)
        except BaseException:
            self._close_rtde(control, receive)
            raise
        try:
            start = getattr(source, "start", None)
            if start is not None:
                start()
            self._wait_first_sample(source, control)
        except BaseException:
            source.close()
            self._close_rtde(control, receive)
            raise
        self._control, self._receive, self._ft = control, receive, source
        self._last_joints = (
            np.asarray(receive.getActualQ(), dtype=float),  # type: ignore[attr-defined]
            np.asarray(receive.getActualQd(), dtype=float),  # type: ignore[attr-defined]
        )
        self._stopped = False
        self.stop_reason = ""
        self.stop_events = []
        self._latched_status = np.zeros(ss.STATUS_SIZE)
        self._t_cycle = None
        self._stream_ticked = False
        self._last_timestamp = None
        self._frozen_ticks = 0
        self._delay.reset()
        self._last_io = self._clock()
        self._keeper_stop = threading.Event()
        self._keeper = threading.Thread(target=self._keep_alive, name="ur-watchdog", daemon=True)
        self._keeper.start()
        if cfg.rt_priority > 0:
            # ur_rtde's threads, the watchdog keeper and the F/T receiver do little, but late is
            # a fault (stale data, script stopped, F/T stale): real-time for the whole
            # connection, not only while ticking.
            helpers = [self._keeper, getattr(source, "_thread", None)]
            tids = [t.native_id for t in helpers if t is not None and t.native_id]
            self._raise_threads(ur_rtde_threads + tids)

    def _keep_alive(self) -> None:
        """Kick the watchdog while no tick runs (between episodes, while the learner updates):
        the controller would otherwise stop the script after 1/min_frequency. It only feeds the
        watchdog; the arm holds its last servoJ target. If this process dies, the kicks stop."""
        frequency = self.config.watchdog_min_frequency_hz
        # Kick after half the watchdog's period of idling, polling at a tenth (not a quarter):
        # a loaded machine delays this thread by tens of ms, and the kick must still come well
        # before the watchdog's period is out.
        while not self._keeper_stop.wait(0.1 / frequency):
            with self._io_lock:
                if self._stopped or self._control is None or self._keeper_stop.is_set():
                    return
                idle = self._clock() - self._last_io
                if idle > self.config.idle_keepalive_s:
                    # A client that forgot to close(): let the controller's watchdog stop it.
                    return
                if idle > 0.5 / frequency:
                    self._control.kickWatchdog()  # type: ignore[attr-defined]
                    self.idle_kicks += 1
                    # Between episodes the thread runs the learner: not at real-time priority.
                    self._lower_priority()

    def _raise_priority(self) -> None:
        """SCHED_FIFO at `rt_priority` for the thread that ticks (the pacing wait's wake-up is
        then not queued behind other processes). Lowered again when the ticks pause (the idle
        keeper) and by the stop sequence; raised again by the next tick. (The keeper and the
        F/T receiver thread are raised for the whole connection, in `connect`.)"""
        tid = threading.get_native_id()
        try:
            restore = (os.sched_getscheduler(0), os.sched_getparam(0))
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.config.rt_priority))
        except (OSError, AttributeError) as err:  # no permission, or not Linux
            self.rt_error = f"rt_priority {self.config.rt_priority}: {err}"
            warnings.warn(f"hardware interface: {self.rt_error}; ticking without it", stacklevel=2)
            return
        self._rt_restore, self._rt_tid = restore, tid

    def _raise_threads(self, tids: list[int]) -> None:
        """SCHED_FIFO at `rt_priority` for other threads of this process (by native id)."""
        param = os.sched_param(self.config.rt_priority)
        for tid in tids:
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, param)
            except (OSError, AttributeError) as err:
                self.rt_error = f"rt_priority {self.config.rt_priority}: {err}"
                warnings.warn(f"hardware interface: {self.rt_error}; without it", stacklevel=2)
                return

    def _lower_priority(self) -> None:
        """Back to the ticking thread's scheduling before `_raise_priority` (from any thread)."""
        tid, restore = self._rt_tid, self._rt_restore
        self._rt_tid = None
        if tid is None or restore is None:
            return
        try:
            os.sched_setscheduler(tid, restore[0], restore[1])  # type: ignore[arg-type]
        except OSError:  # the thread is gone
            pass

    def _check_rate(self, control: object, receive: object) -> None:
        """The controller streams at its own rate whatever ur_rtde asked for: compare."""
        stamps = [receive.getTimestamp()]  # type: ignore[attr-defined]
        deadline = self._clock() + 0.3
        while len(set(stamps)) < 8 and self._clock() < deadline:
            control.kickWatchdog()  # type: ignore[attr-defined]
            time.sleep(0.0005)
            stamps.append(receive.getTimestamp())  # type: ignore[attr-defined]
        period = controller_period(stamps)
        self.detected_controller_period_s = period
        expected = self._dt
        if not (abs(period - expected) < 0.25 * expected):
            seen = f"{1.0 / period:.0f} Hz" if period > 0 else "no new data"
            raise HardwareConnectionError(
                f"hardware.controller_rate_hz = {self.config.controller_rate_hz:g} but the "
                f"controller at {self.config.robot_ip} streams at {seen}; accepted: the "
                "controller's own rate (125 CB3, 500 e-Series)"
            )

    def _wait_first_sample(self, source: ft.FtSource, control: object) -> None:
        deadline = self._clock() + self.config.ft_first_sample_timeout_s
        sample = source.latest()
        while not sample.valid and self._clock() < deadline:
            control.kickWatchdog()  # type: ignore[attr-defined]
            time.sleep(0.002)
            sample = source.latest()
        if not sample.valid:
            raise HardwareConnectionError(
                f"hardware.ft_source ({self.config.ft_source.kind}): no valid sample within "
                f"{self.config.ft_first_sample_timeout_s:g} s ({sample.reason})"
            )

    @staticmethod
    def _close_rtde(control: object, receive: object) -> list[tuple[str, object]]:
        """disconnect() both sides at once, within STOP_CALL_TIMEOUT_S["disconnect"] (closing
        after a failure: the first error is the one reported); what each did."""
        timeout = STOP_CALL_TIMEOUT_S["disconnect"]
        # Both at once: each waits for its own threads to end.
        calls = [(side, BoundedCall(handle.disconnect, f"disconnect {side}"))  # type: ignore[attr-defined]
                 for side, handle in (("control", control), ("receive", receive))]  # fmt: skip
        deadline = time.perf_counter() + timeout
        return [
            (f"disconnect {side}", call.outcome(deadline - time.perf_counter()).describe(timeout))
            for side, call in calls
        ]

    # ---------------------------------------------------------------- the cycle

    def _read(self, with_pose: bool = True) -> RtdeReading:
        """One getter call per quantity; the TCP pose only `with_pose` (else NaN)."""
        receive, control = self._receive, self._control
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

    def _observe(
        self, with_pose: bool | None = None
    ) -> tuple[RtdeReading, ft.FtSample, np.ndarray, np.ndarray]:
        """Read everything once; returns (reading, sample, status, wrench). The TCP pose is read
        only when the wrench needs it (base axes or tool weight) or `with_pose`."""
        if with_pose is None:
            with_pose = self._needs_pose
        reading = self._read(with_pose)
        sample = self._ft.latest()  # type: ignore[union-attr]
        if self._last_timestamp is not None and reading.timestamp == self._last_timestamp:
            self._frozen_ticks += 1
        else:
            self._frozen_ticks = 0
        self._last_timestamp = reading.timestamp
        delay = self._last_delay_s = self._delay.update(self._clock(), reading.timestamp)
        # In lock step the controller's clock waits for ours: its lag says nothing.
        max_delay = math.inf if self.config.emulator_lock_step else self.config.max_data_delay_s
        status = status_from_reading(
            reading, self._frozen_ticks, self.config.frozen_tick_limit, delay, max_delay
        )
        if self.config.emulator_lock_step:
            sample = self._stale_on_controller_clock(sample)
        if not sample.valid:
            status = np.maximum(status, status_from_ft(sample))
        return reading, sample, status, self._compensated(sample, reading.tcp_pose)

    def _stale_on_controller_clock(self, sample: ft.FtSample) -> ft.FtSample:
        """Lock step: a sample whose sequence has not moved for the control periods of the
        source's `stale_after_s` is stale. The source judges staleness on the host's clock,
        which a lock-stepped emulator outruns on a quick machine (it steps as fast as both
        processes go): a dropout late in a trial would go unseen in that trial."""
        if not sample.valid or sample.sequence != self._ft_sequence:
            self._ft_sequence, self._ft_still_reads = sample.sequence, 0
            return sample
        self._ft_still_reads += 1
        if self._ft_still_reads > math.ceil(self._ft.stale_after_s / self._dt):  # type: ignore[union-attr]
            return dataclasses.replace(sample, valid=False, reason="stale")
        return sample

    def _compensated(self, sample: ft.FtSample, tcp_pose: np.ndarray | None) -> np.ndarray:
        """`environment_wrench` of a sample with this driver's tool, axes and tare (the device's
        and the residual mean after it); the TCP pose ([x, y, z, rx, ry, rz]) is needed only
        when `_needs_pose`."""
        R_BT = rotation_from_rotvec(np.asarray(tcp_pose)[3:]) if self._needs_pose else None
        wrench = environment_wrench(
            sample,
            self._base_axes,
            R_BT,  # type: ignore[arg-type]
            self._R_TS,
            self._tool,
            self._R_BS_at_bias,
        )
        return wrench - self._tare_residual

    def _write(self, state: DiscreteValues, reading: RtdeReading, wrench, status) -> None:
        self._last_joints = (reading.q, reading.qd)
        state.get_mutable_vector(self._q).SetFromVector(reading.q + self._offsets)
        state.get_mutable_vector(self._qd).SetFromVector(reading.qd)
        state.get_mutable_vector(self._wrench).SetFromVector(wrench)
        state.get_mutable_vector(self._status).SetFromVector(status)

    def _initialize(self, context: Context, state: DiscreteValues) -> None:
        if self._stopped:
            # Never resume by itself: the outputs keep the last reading and the fault flags.
            # The joints are the last ones measured even if the stop came before the first
            # tick (e.g. while homing): NaN joints would abort Drake's kinematics downstream.
            if self._last_joints is not None:
                q, qd = self._last_joints
                state.get_mutable_vector(self._q).SetFromVector(q + self._offsets)
                state.get_mutable_vector(self._qd).SetFromVector(qd)
            state.get_mutable_vector(self._status).SetFromVector(self._latched_status)
            return
        self.connect()
        with self._io_lock:
            reading, _sample, status, wrench = self._observe()
            self._last_io = self._clock()
        self._write(state, reading, wrench, status)
        self._t_cycle = None
        self._stream_ticked = False

    def _tick(self, context: Context, full_state: State) -> None:
        state = full_state.get_mutable_discrete_state()
        control = self._control
        if (
            self._rt_tid is None
            and self.config.rt_priority > 0
            and not self.rt_error
            and not self._stopped
        ):
            # Under the lock and marked as I/O: the idle keeper must not take this first tick
            # for idling and lower the priority just raised.
            with self._io_lock:
                self._last_io = self._clock()
                self._raise_priority()
        self._wait_start = self._wait_end = math.nan
        self._wait_start_cpu = self._wait_end_cpu = math.nan
        if control is not None and not self._stopped and self.config.pacing == "rtde_stream":
            self._wait_for_package()
            if not self._stream_ticked:
                # An episode's first tick also waits for a new package, but its wait is no
                # control period (as with waitPeriod, whose first tick does not wait): unlogged.
                self._wait_start = self._wait_end = math.nan
                self._wait_start_cpu = self._wait_end_cpu = math.nan
            self._stream_ticked = True
        elif control is not None and not self._stopped and self.config.pacing == "wait_period":
            # Outside the lock: waiting is not I/O, and the idle keeper must not queue behind it.
            if self._t_cycle is not None:
                self._wait_start_cpu = time.thread_time()
                self._wait_start = self._clock()
                control.waitPeriod(self._t_cycle)  # type: ignore[attr-defined]
                self._wait_end = self._clock()
                self._wait_end_cpu = time.thread_time()
            self._t_cycle = control.initPeriod()  # type: ignore[attr-defined]
        with self._io_lock:
            self._tick_locked(context, state)
            self._last_io = self._clock()

    def _wait_for_package(self) -> None:
        """Until the controller's timestamp has moved on from the last tick's (its next state
        package is in: ur_rtde's receive thread stores it), polled every STREAM_POLL_S from
        STREAM_POLL_AHEAD_S before the package is due, or at most STREAM_WAIT_PERIODS control
        periods: a late package then leaves this tick on the old one, which the frozen-clock
        and data-delay checks count as on any pacing. Outside the lock, like waitPeriod:
        waiting is not I/O."""
        last = self._last_timestamp
        self._wait_start_cpu = time.thread_time()
        self._wait_start = self._clock()
        lock_step = self.config.emulator_lock_step
        longest = LOCK_STEP_PACKAGE_WAIT_S if lock_step else STREAM_WAIT_PERIODS * self._dt
        deadline = self._wait_start + longest
        # The next package is due a period after the last one came in: sleep until shortly
        # before that, so that the polling (a wake-up each) covers the last STREAM_POLL_AHEAD_S.
        # In lock step it comes when the emulator has stepped: polled from the start.
        doze = self._package_seen_at + self._dt - STREAM_POLL_AHEAD_S - self._wait_start
        if doze > 0.0 and not lock_step:
            time.sleep(min(doze, self._dt))
        stamp, polled = self._poll_package(last, deadline)
        self._wait_end = self._clock()
        self._wait_end_cpu = time.thread_time()
        # Only a package that came in while polling tells when packages come; one that was in
        # already (a late tick) does not, and the next wait then polls from its start.
        arrived = polled and stamp != last
        self._package_seen_at = self._wait_end if arrived else -math.inf

    def _status_reason(self, status: np.ndarray) -> str:
        """The flags' names; for stale RTDE data also which of its two causes it was, which is
        where one looks next (a stalled controller stream, or a late link or receive thread)."""
        names = ss.fault_names(status)
        if status[ss.TIMESTAMP_FROZEN] > 0.5:
            if self._frozen_ticks > self.config.frozen_tick_limit:
                detail = f"timestamp unchanged for {self._frozen_ticks} ticks"
            else:
                detail = (
                    f"data {self._last_delay_s * 1e3:.0f} ms later than usual, limit "
                    f"{self.config.max_data_delay_s * 1e3:.0f} ms"
                )
            stale = ss.FAULT_NAMES[ss.TIMESTAMP_FROZEN]
            names = [f"{n} ({detail})" if n == stale else n for n in names]
        return ", ".join(names)

    def _tick_locked(self, context: Context, state: DiscreteValues) -> None:
        if self._control is None or self._stopped:
            state.get_mutable_vector(self._status).SetFromVector(self._latched_status)
            return
        started = self._clock()
        reading, sample, status, wrench = self._observe()
        observed = self._clock() - started
        if (status > 0.5).any():
            self.stop("station.status: " + self._status_reason(status), status)
        # The stop tick reports what was observed; the ticks after it add PROGRAM_NOT_RUNNING
        # (see _stop_sequence), after the supervisor has latched the cause alone.
        self._write(state, reading, wrench, status)
        row = self._record(reading, sample, status, False, self._clock() - started, observed,
                           started)  # fmt: skip
        self._to_send = None if self._stopped else (status, started, row)

    def _send(self, context: Context, full_state: State) -> None:
        """The command of this tick's controllers, or the stop: the supervisor's trip, a
        non-finite command, or the link found lost by the servoJ (reported on station.status
        at once). The tick log's row of the tick records whether it was sent, and its compute
        time from the tick's start to the servoJ's return."""
        pending, self._to_send = self._to_send, None
        if pending is None:
            return
        status, started, row = pending
        with self._io_lock:
            control = self._control
            if control is None or self._stopped:
                return
            cfg = self.config
            sent = False
            if self._stop_request.Eval(context)[0] > 0.5:
                self.stop("safety supervisor tripped", status)
            elif not np.isfinite(command := self._command.Eval(context) - self._offsets).all():
                self.stop("non-finite joint command", status)
            else:
                try:
                    control.servoJ(  # type: ignore[attr-defined]
                        command.tolist(), 0.0, 0.0, self._dt, cfg.servoj_lookahead_s,
                        cfg.servoj_gain,
                    )  # fmt: skip
                except RuntimeError as error:
                    # ur_rtde raises ("End of file", "Broken pipe") when the link drops between
                    # this tick's read and its command: that is a link loss, seen this tick.
                    status = status.copy()
                    status[ss.LINK_LOST] = 1.0
                    self.stop(f"station.status: link lost ({error})", status)
                    state = full_state.get_mutable_discrete_state()
                    state.get_mutable_vector(self._status).SetFromVector(status)
                else:
                    self.servoj_count += 1
                    sent = True
            self._log[row, _SENT_COLUMN] = float(sent)
            self._log[row, _COMPUTE_COLUMN] = self._clock() - started
            self._last_io = self._clock()

    def _record(
        self, reading, sample, status, sent: bool, compute: float, observed: float, at: float
    ) -> int:
        """One row of the tick log; its index."""
        bits = 0
        if (status > 0.5).any():
            bits = int(sum(1 << i for i, v in enumerate(status) if v > 0.5))
        row = self._log_rows % TICK_LOG_ROWS
        self._log[row] = (
            at,
            reading.timestamp,
            reading.safety_bits,
            reading.runtime_state,
            float(reading.receive_connected and reading.control_connected),
            float(sample.valid),
            bits,
            float(sent),
            compute,
            observed,
            self._wait_start,
            self._wait_end,
            self._wait_start_cpu,
            self._wait_end_cpu,
        )
        self._log_rows += 1
        return row

    def _calc_state(self, context: Context, output: BasicVector) -> None:
        q = context.get_discrete_state(self._q).get_value()
        qd = context.get_discrete_state(self._qd).get_value()
        output.SetFromVector(np.concatenate([q, qd]))

    # ---------------------------------------------------------------- stopping

    def stop(self, reason: str, status: np.ndarray | None = None) -> None:
        """servoStop (bounded deceleration) → stopScript → disconnect, once; latches the reason
        and the status flags. Safe to call at any time (shutdown, faults)."""
        if self._stopped or self._control is None:
            return
        # The keeper sees the event once it holds the lock, and exits; no join here, since a
        # tick calls this with the lock held.
        self._keeper_stop.set()
        with self._io_lock:
            self._stop_sequence(reason, status)

    def _stop_sequence(self, reason: str, status: np.ndarray | None) -> None:
        if self._stopped or self._control is None:
            return
        started = time.perf_counter()
        self.stopped_at = started  # perf_counter() when the stop sequence began
        self._stopped = True
        self._lower_priority()
        self.stop_reason = reason
        latched = np.zeros(ss.STATUS_SIZE) if status is None else np.array(status)
        # We stop the script ourselves: from now on it is not running, whatever the cause.
        latched[ss.PROGRAM_NOT_RUNNING] = 1.0
        self._latched_status = latched
        control, receive, events = self._control, self._receive, []
        # Either side lost counts, and the tick's own LINK_LOST flag: with both cores busy,
        # after the emulator closed every connection the control side still said connected
        # and servoStop waited on the dead link for good (the app never ended). Every call is
        # bounded (bounded_call.py): with the link dying ur_rtde can block in any of them, or
        # raise from its own threads; the controller's watchdog stops the script if ours do
        # not get through.
        link_up = not (status is not None and status[ss.LINK_LOST] > 0.5)
        try:
            connected = call_within(
                lambda: bool(receive.isConnected() and control.isConnected()),  # type: ignore[attr-defined]
                STOP_CALL_TIMEOUT_S["isConnected"], "isConnected",
            )  # fmt: skip
            if link_up and connected.ok and connected.value:
                decel = self.config.safety.stop_deceleration
                for name, call in (
                    ("servoStop", lambda: bool(control.servoStop(decel))),  # type: ignore[attr-defined]
                    ("stopScript", control.stopScript),  # type: ignore[attr-defined]
                ):
                    timeout = STOP_CALL_TIMEOUT_S[name]
                    outcome = call_within(call, timeout, name)
                    events.append((name, outcome.describe(timeout)))
                    self.stop_abandoned |= outcome.timed_out
                    if not outcome.ok:
                        break  # the link is failing: the watchdog stops the script
            else:
                # With a link down ur_rtde's non-realtime commands block (seen: > 15 s, and for
                # good); the controller's watchdog stops the script instead.
                why = "link down" if connected.ok else connected.describe(
                    STOP_CALL_TIMEOUT_S["isConnected"])  # fmt: skip
                events.append(("servoStop", f"skipped: {why}"))
                self.stop_abandoned |= connected.timed_out
        finally:
            # The F/T source closes while ur_rtde disconnects: both are cleanup, one deadline.
            ft_close = BoundedCall(self._ft.close, "ft close") if self._ft is not None else None
            closed = self._close_rtde(control, receive)
            if ft_close is not None:
                closed.append(
                    (
                        "ft close",
                        ft_close.outcome(STOP_CALL_TIMEOUT_S["disconnect"]).describe(
                            STOP_CALL_TIMEOUT_S["disconnect"]
                        ),
                    )
                )
            events.extend(closed)
            self.stop_abandoned |= any(str(what).startswith("abandoned") for _, what in closed)
            self._control = self._receive = self._ft = None
            self.stop_events = events
            self.stop_duration_s = time.perf_counter() - started

    def join_keeper(self, timeout_s: float = 1.0) -> None:
        """Wait for the idle keeper thread to end (after a stop); call without the lock."""
        keeper = self._keeper
        if keeper is not None and keeper is not threading.current_thread():
            keeper.join(timeout=timeout_s)

    def reconnect(self, context: Context) -> None:
        """Explicitly connect again after a stop (operator action); re-reads the state into
        `context` (this system's)."""
        self._stopped = False
        self.connect()
        reading, _sample, status, wrench = self._observe()
        values = context.get_mutable_discrete_state()
        self._write(values, reading, wrench, status)

    # ---------------------------------------------------------------- moves between episodes

    def measured_positions(self) -> np.ndarray:
        """getActualQ now, as model joints (calibration offsets applied); NaN if not connected.
        For use between episodes (a tick's reading is the `ur5.position_measured` output)."""
        with self._io_lock:
            if self._receive is None or self._stopped:
                return np.full(6, np.nan)
            q = np.asarray(self._receive.getActualQ(), dtype=float)  # type: ignore[attr-defined]
        return q + self._offsets

    def move_to(self, q_model: np.ndarray, move: MoveConfig | None = None) -> MoveResult:
        """Stream a minimum-jerk servoJ move from the measured joints to `q_model` (model joints:
        the calibration offsets are removed as for every command), then hold until settled.
        Only between episodes (no tick runs); the idle keeper waits on the I/O lock meanwhile.
        A controller fault, a refused servoJ, or contact or a blind sensor (MoveConfig) runs the
        stop sequence (never resumes)."""
        move = move or MoveConfig()
        dt = self._dt
        target = np.asarray(q_model, dtype=float) - self._offsets
        started = time.perf_counter()
        with self._io_lock:
            control, receive = self._control, self._receive
            if control is None or receive is None or self._stopped:
                return MoveResult(False, 0.0, math.nan, math.nan, "not connected")
            q0 = np.asarray(receive.getActualQ(), dtype=float)  # type: ignore[attr-defined]
            qd0 = np.asarray(receive.getActualQd(), dtype=float)  # type: ignore[attr-defined]
            self._last_joints = (q0, qd0)
            delta = target - q0
            distance = float(np.max(np.abs(delta)))
            # Minimum jerk peaks at 1.875 x the mean speed.
            duration = max(move.min_duration_s, 1.875 * distance / move.max_joint_speed)
            n_move = int(math.ceil(duration / dt))
            n_settle = n_move + int(math.ceil(move.settle_timeout_s / dt))
            n_rest = int(math.ceil(move.rest_timeout_s / dt))
            settled_at: int | None = None
            error = math.nan
            start_wrench, why = self._move_wrench(receive)
            if why:
                why = f"{why} at the move's start"
            # The least force and torque magnitude seen in this move (the tared rule below).
            least = [
                float(np.linalg.norm(start_wrench[:3])),
                float(np.linalg.norm(start_wrench[3:])),
            ]
            t_cycle = None
            lock_step = self.config.emulator_lock_step
            stamp = receive.getTimestamp()  # type: ignore[attr-defined]
            for k in range(1, n_settle + n_rest + 1):
                if why:
                    break
                if lock_step:
                    # Each servoJ on its package: the emulator holds the next one for it.
                    stamp = self._next_package(stamp)
                elif t_cycle is not None:
                    control.waitPeriod(t_cycle)  # type: ignore[attr-defined]
                if not lock_step:
                    t_cycle = control.initPeriod()  # type: ignore[attr-defined]
                why = controller_fault(receive, control) or self._move_contact(
                    receive, start_wrench, least, move
                )
                if why:
                    break
                s = min(k / n_move, 1.0)
                command = q0 + delta * (s**3 * (10.0 - 15.0 * s + 6.0 * s * s))
                sent = control.servoJ(  # type: ignore[attr-defined]
                    command.tolist(), 0.0, 0.0, dt, self.config.servoj_lookahead_s,
                    self.config.servoj_gain,
                )  # fmt: skip
                if not sent:
                    why = "servoJ refused"
                    break
                q = np.asarray(receive.getActualQ(), dtype=float)  # type: ignore[attr-defined]
                qd = np.asarray(receive.getActualQd(), dtype=float)  # type: ignore[attr-defined]
                self._last_joints = (q, qd)
                error = float(np.max(np.abs(q - target)))
                speed = float(np.max(np.abs(qd)))
                if (
                    settled_at is None
                    and k >= n_move
                    and (error < move.settle_tolerance_rad and speed < move.settle_speed_rad_s)
                ):
                    settled_at = k
                if settled_at is None and k >= n_settle:
                    why = f"not settled within {move.settle_timeout_s:g} s (error {error:.4f} rad)"
                    break
                if settled_at is not None and (
                    (error < move.rest_tolerance_rad and speed < move.rest_speed_rad_s)
                    or k - settled_at >= n_rest
                ):
                    break
            if t_cycle is not None and not why:
                control.waitPeriod(t_cycle)  # type: ignore[attr-defined]
            if why:
                self.stop(f"move: {why}")
            self._last_io = self._clock()
        return MoveResult(not why, time.perf_counter() - started, distance, error, why)

    def _poll_package(self, last: float | None, deadline: float) -> tuple[float, bool]:
        """The controller's timestamp once it has moved on from `last` (polled every
        STREAM_POLL_S), or at `deadline`; and whether it was polled for at all."""
        receive = self._receive
        polled = False
        stamp = receive.getTimestamp()  # type: ignore[attr-defined, union-attr]
        while stamp == last and self._clock() < deadline:
            polled = True
            time.sleep(STREAM_POLL_S)
            stamp = receive.getTimestamp()  # type: ignore[attr-defined, union-attr]
        return stamp, polled

    def _next_package(self, last: float) -> float:
        """The timestamp of the package after `last`, or after LOCK_STEP_PACKAGE_WAIT_S (the
        check after it sees a stopped controller)."""
        return self._poll_package(last, self._clock() + LOCK_STEP_PACKAGE_WAIT_S)[0]

    def _move_wrench(self, receive: object) -> tuple[np.ndarray, str]:
        """The compensated F/T wrench now (sensor frame), or NaN and why it cannot be trusted."""
        sample = self._ft.latest()  # type: ignore[union-attr]
        if not sample.valid:
            return np.full(6, np.nan), f"F/T {sample.reason}"
        pose = receive.getActualTCPPose() if self._needs_pose else None  # type: ignore[attr-defined]
        return self._compensated(sample, pose), ""

    def _move_contact(
        self, receive: object, start: np.ndarray, least: list[float], move: MoveConfig
    ) -> str:
        """'' while the move touches nothing, else the collision or the blind sensor."""
        wrench, why = self._move_wrench(receive)
        if why:
            return f"{why} during the move"
        if self._R_BS_at_bias is not None:
            # Tared out of contact: the reading is the contact load itself. A move may leave a
            # contact (after a trial that ends holding a switch in) but not make one: the load
            # may fall, not rise above the least it has been in this move.
            magnitudes = (float(np.linalg.norm(wrench[:3])), float(np.linalg.norm(wrench[3:])))
            least[:] = [min(a, b) for a, b in zip(least, magnitudes, strict=True)]
            force, torque = (m - low for m, low in zip(magnitudes, least, strict=True))
        else:
            # Not tared yet: an unknown offset, so the change from the move's start.
            force = float(np.linalg.norm(wrench[:3] - start[:3]))
            torque = float(np.linalg.norm(wrench[3:] - start[3:]))
        if force > move.max_force_change_N or torque > move.max_torque_change_Nm:
            return (
                f"contact: the F/T force changed by {force:.1f} N and the torque by {torque:.2f} "
                f"N·m (limits {move.max_force_change_N:g}, {move.max_torque_change_Nm:g}); is the "
                "switch box where the scenario's switch_box puts it?"
            )
        return ""

    # ---------------------------------------------------------------- F/T bias

    def bias_ft(self, context: Context, in_contact: bool = False) -> tuple[bool, str]:
        """Tare the sensor if the arm is stationary and out of contact (ft_drivers.bias_allowed);
        later compensation then removes only the change of the tool weight's wrench."""
        if not self.connected:
            return False, "not connected"
        # Under the I/O lock, as every ur_rtde call: with an RTDE TCP force source the bias is
        # zeroFtSensor, which waits for the controller's reply, and a watchdog kick from the
        # idle keeper in the meantime would interleave two commands in ur_rtde's registers.
        with self._io_lock:
            reading, before, _status, wrench = self._observe(with_pose=True)
            ok, why = ft.request_bias(self._ft, reading.qd, wrench, in_contact)  # type: ignore[arg-type]
            self._last_io = self._clock()
        if ok:
            self._R_BS_at_bias = rotation_from_rotvec(reading.tcp_pose[3:]) @ self._R_TS
            self._tare_residual = np.zeros(6)
            self._tare_residual = self._average_tare(reading.tcp_pose, before.sequence)
        return ok, why

    def _average_tare(self, tcp_pose: np.ndarray, sequence_before: int) -> np.ndarray:
        """The mean compensated wrench of TARE_SAMPLES fresh samples after a tare (not the one
        read before it, `sequence_before`; the arm stands still at `tcp_pose`); zeros if none
        came (the staleness checks then stop)."""
        time.sleep(TARE_SETTLE_S)
        wrenches, last = [], sequence_before
        deadline = self._clock() + TARE_TIMEOUT_S
        while len(wrenches) < TARE_SAMPLES and self._clock() < deadline:
            sample = self._ft.latest()  # type: ignore[union-attr]
            if sample.valid and sample.sequence != last:
                last = sample.sequence
                wrenches.append(self._compensated(sample, tcp_pose))
            time.sleep(0.001)
        return np.mean(wrenches, axis=0) if wrenches else np.zeros(6)

    # ---------------------------------------------------------------- measurements

    def tick_log(self) -> dict[str, np.ndarray]:
        """Per-tick records (the newest TICK_LOG_ROWS), by column name."""
        n = min(self._log_rows, TICK_LOG_ROWS)
        start = self._log_rows % TICK_LOG_ROWS if self._log_rows > TICK_LOG_ROWS else 0
        rows = np.roll(self._log, -start, axis=0)[:n]
        return {name: rows[:, i] for i, name in enumerate(TICK_LOG_COLUMNS)}

    def tick_stats(self) -> dict[str, float]:
        """Per-tick figures, p50/p99/max, in seconds:

        - compute: from the tick's read to its servoJ's return (read, F/T, status, the
          controllers' updates of the tick, the command, servoJ), excluding the pacing wait and
          the stop sequence;
        - observe: its reading part (controller, F/T, status flags, wrench);
        - host_work: everything the process did between the end of one pacing wait and the start
          of the next (the whole Diagram's tick: this driver, the supervisor, and every other
          system's updates, outputs and publishes), only for consecutive paced ticks, wall
          time; host_cpu: the same interval on the ticking thread's CPU clock (without the time
          the OS gave to other threads and processes);
        - period: host-time step between ticks; paced_period: step between the ends of
          consecutive pacing waits (paced ticks only), and jitter_p99 = p99 of
          |paced_period - control period|.
        """
        log = self.tick_log()
        intervals = tick_intervals(log)
        paced = intervals["paced_period"]
        out: dict[str, float] = {"ticks": float(len(log["host_time"]))}
        if paced.size:
            out["jitter_p99"] = float(np.percentile(np.abs(paced - self._dt), 99))
        for name, values in intervals.items():
            if values.size:
                out[f"{name}_p50"] = float(np.percentile(values, 50))
                out[f"{name}_p99"] = float(np.percentile(values, 99))
                out[f"{name}_max"] = float(values.max())
        return out


# --------------------------------------------------------------------------------------------
# The Diagram
# --------------------------------------------------------------------------------------------

EXPORTED_OUTPUTS = (
    "ur5.position_measured",
    "ur5.velocity_estimated",
    "ur5.state_estimated",
    "ft.wrench",
    "station.status",
)
SUPERVISED = ("ur5.position_measured", "ur5.velocity_estimated", "ft.wrench", "station.status")


class HardwareInterface(Diagram):
    """SafetySupervisor → UrRtdeDriver, exporting the simulated station's ports."""

    def __init__(
        self,
        config: HardwareConfig,
        connector: Connector = connect_ur_rtde,
        ft_factory: Callable[[HardwareConfig, object, object], ft.FtSource] = make_ft_for,
        meshcat: Meshcat | None = None,
    ) -> None:
        super().__init__()
        self.config = config
        self.visual_plant: MultibodyPlant | None = None
        builder = DiagramBuilder()
        safety = dataclasses.replace(config.safety, control_period_s=config.control_period_s)
        self.driver = builder.AddNamedSystem(
            "ur_rtde_driver", UrRtdeDriver(config, connector, ft_factory)
        )
        self.supervisor = builder.AddNamedSystem("safety_supervisor", ss.SafetySupervisor(safety))
        builder.ExportInput(self.supervisor.GetInputPort("ur5.position_command"), "ur5.position")
        builder.Connect(
            self.supervisor.GetOutputPort("ur5.position"), self.driver.GetInputPort("ur5.position")
        )
        builder.Connect(
            self.supervisor.GetOutputPort("tripped"), self.driver.GetInputPort("stop_request")
        )
        for name in SUPERVISED:
            builder.Connect(self.driver.GetOutputPort(name), self.supervisor.GetInputPort(name))
        for name in EXPORTED_OUTPUTS:
            builder.ExportOutput(self.driver.GetOutputPort(name), name)
        if meshcat is not None:
            self._add_visualization(builder, meshcat)
        builder.BuildInto(self)
        self.set_name("hardware_interface")

    def _add_visualization(self, builder: DiagramBuilder, meshcat: Meshcat) -> None:
        """Show the measured arm in Meshcat: a model-only plant (never simulated) posed from
        `ur5.position_measured` (the nominal model; joint offsets are already applied)."""
        scene_graph = builder.AddNamedSystem("visual_scene_graph", SceneGraph())
        plant = MultibodyPlant(0.0)
        plant.RegisterAsSourceForSceneGraph(scene_graph)
        parser = Parser(plant)
        parser.package_map().AddPackageXml(str(PACKAGE_XML))
        (ur5,) = parser.AddModels(url=UR5_URL)
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base", ur5))
        plant.Finalize()
        self.visual_plant = plant  # MultibodyPositionToGeometryPose keeps a reference
        to_pose = builder.AddNamedSystem("visual_pose", MultibodyPositionToGeometryPose(plant))
        builder.Connect(
            self.driver.GetOutputPort("ur5.position_measured"), to_pose.get_input_port()
        )
        builder.Connect(
            to_pose.get_output_port(), scene_graph.get_source_pose_port(plant.get_source_id())
        )
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat)

    def fault_message(self, root: Context) -> str:
        """'' while fine; else one line (the supervisor's trip and the driver's stop reason), for
        a rig's `status_fault`. `root` is the context of this Diagram or of one containing it."""
        message = self.supervisor.fault_message(self.supervisor.GetMyContextFromRoot(root))
        reason = self.driver.stop_reason
        if not self.driver.stopped:
            text = message
        elif message and reason.startswith(message):
            text = f"{message}; hardware stopped"  # the rig halted the arm on this trip
        else:
            # The driver stopped on its own (a controller fault, a homing move): the cause comes
            # first; a trip that followed only lists the stopped arm's flags.
            text = "; ".join(part for part in (f"hardware stopped ({reason})", message) if part)
        return text + self._dry_run_hint(text)

    def _dry_run_hint(self, message: str) -> str:
        """Against the loopback emulator (not real time) a stale-data stop is most often the
        machine, not the code: say which settings a dry run takes."""
        config = self.config
        stale = (ss.FAULT_NAMES[ss.FT_STALE], ss.FAULT_NAMES[ss.TIMESTAMP_FROZEN])
        if not any(name in message for name in stale) or not ft.is_loopback(config.robot_ip):
            return ""
        hint = "; a dry run against the emulator? "
        if not config.emulator_lock_step:
            hint += "run it in lock step (apps.emulate_ur --lock-step with emulator_lock_step: "
            hint += "true) or "
        hint += "widen its staleness limits"
        if config.controller_rate_hz == 500.0 and config.rt_priority > 0:
            hint += " and set rt_priority: 0 (a real-time client starves an emulator beside it)"
        return hint + " (docs/dry_runs.md)"

    def move_to(self, q_model: np.ndarray, move: MoveConfig | None = None) -> MoveResult:
        """Between episodes: a slow servoJ move to `q_model` (UrRtdeDriver.move_to)."""
        return self.driver.move_to(q_model, move)

    def measured_positions(self) -> np.ndarray:
        """Between episodes: the arm's joints now (model joints, rad; NaN if not connected)."""
        return self.driver.measured_positions()

    def reconnect(self, root: Context) -> None:
        """Operator action after a fault: reconnect the robot and clear the supervisor's latch."""
        self.driver.reconnect(self.driver.GetMyMutableContextFromRoot(root))
        self.supervisor.reset(self.supervisor.GetMyMutableContextFromRoot(root))

    def close(self) -> None:
        """Stop sequence if still connected (servoStop → stopScript → disconnect)."""
        self.driver.stop("shutdown")
        self.driver.join_keeper()

    def __enter__(self) -> "HardwareInterface":
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def MakeHardwareInterface(  # noqa: N802 - Drake's naming of builders
    config: HardwareConfig,
    meshcat: Meshcat | None = None,
    connector: Connector = connect_ur_rtde,
    ft_factory: Callable[[HardwareConfig, object, object], ft.FtSource] = make_ft_for,
) -> HardwareInterface:
    """Validate, check the robot is reachable, and build the interface (connects on
    Simulator.Initialize()). With `meshcat` the measured arm is shown there. `connector` and
    `ft_factory` replace ur_rtde and the sensor (tests)."""
    validate_hardware_config(config)
    if isinstance(config.ft_source, ft.OptoForceUsbConfig):
        make_ft_for(config, None, None)  # raises the one-line 'not supported' error
    if connector is connect_ur_rtde:
        probe_reachable(config.robot_ip, (RTDE_PORT, DASHBOARD_PORT), config.connect_timeout_s)
    return HardwareInterface(config, connector, ft_factory, meshcat)
