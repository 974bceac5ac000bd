"""Configuration of the hardware interface (UR5 over ur_rtde + a wrist F/T sensor).

`HardwareConfig` is loadable with `pydrake.common.yaml.yaml_load_typed` (this module must not
postpone annotations, or the loader would see strings); the F/T source is the tagged union of
`station.hardware.ft_drivers` (`ft_source: !OptoForceEthernetConfig {...}`).
`validate_hardware_config` raises `HardwareConfigError` (a ValueError) with one line naming the
field and what it accepts.

Kinematics: the arm is modelled with the nominal UR5 CB3 DH table (`safety.dh_*`); per-unit
calibration is limited to per-joint zero offsets (`kinematics.joint_offsets`).
"""

import ipaddress
import math
import re
from dataclasses import dataclass, field, fields
from pathlib import Path

from station.hardware.ft_drivers import (
    AtiNetFtConfig,
    FtSourceConfig,
    OptoForceEthernetConfig,
    RtdeTcpForceConfig,
    is_loopback,
)
from station.yaml_errors import YAML_ERRORS, load_typed, yaml_error_line
from systems.safety_supervisor import SafetyConfig, validate_safety_config

CONTROLLER_RATES_HZ = (125.0, 500.0)  # CB3, e-Series
LOOKAHEAD_RANGE_S = (0.03, 0.2)
GAIN_RANGE = (100.0, 2000.0)
PACING_MODES = ("wait_period", "rtde_stream", "none")
#: The modes in which the interface paces itself: the ones a runner without real-time pacing
#: (IterationRunner's Simulator) can use.
SELF_PACING_MODES = ("wait_period", "rtde_stream")
SELF_PACING_ACCEPTED = " or ".join(repr(m) for m in SELF_PACING_MODES)
#: The default frozen-clock budget: 3 periods of a CB3, the same time at 500 Hz.
DEFAULT_FROZEN_CLOCK_S = 0.024
FT_KINDS = {
    OptoForceEthernetConfig: "optoforce_ethernet",
    AtiNetFtConfig: "ati_netft",
    RtdeTcpForceConfig: "rtde_tcp_force",
}
#: Calibration offsets are corrections of a few mrad; anything large is a unit or sign mistake.
MAX_JOINT_OFFSET_RAD = 0.1


class HardwareConfigError(ValueError):
    """A hardware configuration value outside what is accepted (one-line message)."""


class HardwareDemonstrationFault(RuntimeError):
    """A demonstration on the robot ended on a fault (the arm is stopped; nothing is kept)."""


@dataclass
class RtdeFlags:
    """ur_rtde RTDEControlInterface flags (HARDWARE.md); the default is FLAG_UPLOAD_SCRIPT."""

    upload_script: bool = True
    use_ext_ur_cap: bool = False
    verbose: bool = False
    upper_range_registers: bool = False
    no_wait: bool = False
    custom_script: bool = False
    # Needed when a URCap owns the controller's external_force_torque input.
    no_ext_ft: bool = False
    disable_remote_control_check: bool = False


RTDE_FLAG_BITS = {
    "upload_script": 1,
    "use_ext_ur_cap": 2,
    "verbose": 4,
    "upper_range_registers": 8,
    "no_wait": 16,
    "custom_script": 32,
    "no_ext_ft": 64,
    "disable_remote_control_check": 128,
}


def rtde_flag_bits(flags: RtdeFlags) -> int:
    """The integer `flags` argument of RTDEControlInterface."""
    return sum(bit for name, bit in RTDE_FLAG_BITS.items() if getattr(flags, name))


@dataclass
class ToolConfig:
    """The tool carried by the F/T sensor, for weight compensation (sensor frame, SI units).

    sensor_rpy_in_tcp: orientation of the sensor frame in the controller's TCP frame (roll,
    pitch, yaw in rad); zeros for a sensor aligned with the flange and a TCP without rotation.
    With `rtde_tcp_force`, set mass 0 if the payload is configured on the controller (the UR
    already removes it).
    """

    mass: float = 0.0
    com: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    sensor_rpy_in_tcp: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])


@dataclass
class KinematicsCalibration:
    """Per-joint zero offsets (rad): q_model = q_robot + joint_offsets. The DH is nominal."""

    joint_offsets: list[float] = field(default_factory=lambda: [0.0] * 6)


@dataclass
class HardwareConfig:
    """Everything the hardware interface needs.

    robot_ip: the controller; a non-loopback address also needs allow_non_loopback (keeps tests
        and emulation from reaching a real robot by accident).
    controller_rate_hz: 125 (CB3) or 500 (e-Series): the RTDE frequency and the control period
        of the interface and of its safety supervisor (safety.control_period_s is taken from it).
    servoj_lookahead_s (0.03-0.2), servoj_gain (100-2000): servoJ's smoothing and gain.
    watchdog_min_frequency_hz: setWatchdog; the script stops if no command arrives this often.
    connect_timeout_s: reachability probe of the RTDE and dashboard ports before ur_rtde is
        constructed (ur_rtde itself has no connect timeout).
    rt_priority: 1-99 runs the ticking thread at SCHED_FIFO with this priority while it ticks
        (lowered between episodes and by the stop sequence), and ur_rtde's own threads, the
        watchdog keeper and the F/T receiver for the connection; 0 leaves scheduling alone.
        Needs root or an rtprio limit (`ulimit -r`); refused, it warns once and goes on. Under
        load it is what keeps the period jitter below 1 ms: use 80 on a real arm.
    stale_cycles: consecutive ticks without a new controller timestamp before the data counts
        as stale (TIMESTAMP_FROZEN, "RTDE data stale"); None (the default): the ticks of 24 ms
        at the controller's rate, 3 on a CB3 and 12 on an e-Series at 500 Hz, so that both
        get the same frozen-clock budget (`frozen_tick_limit`).
    max_data_delay_s: the data also counts as stale when it is this much later than usual (host
        clock minus controller timestamp, over its minimum of the last 2 s): packages delayed
        on the link or a receive thread falling behind (latency jitter), which a moving
        timestamp alone does not show. 24 ms = 3 periods of a CB3.
    pacing: "wait_period" paces every tick on ur_rtde's initPeriod/waitPeriod (one servoJ per
        control period however fast the Simulator runs, on the host's clock); "rtde_stream"
        starts every tick when the controller's next state package is in (its timestamp moved
        on), so the loop runs on the controller's clock and every tick reads one new package,
        at a constant delay after it (UR's ROS driver paces the same way); "none" leaves pacing
        to the caller (e.g. Simulator.set_target_realtime_rate(1.0)).
    ft_first_sample_timeout_s: how long connecting waits for the first valid F/T sample.
    idle_keepalive_s: between episodes (no ticks) the interface kicks the watchdog for at most
        this long; after that the controller's watchdog stops the script (a forgotten client).
    emulator_lock_step: the controller is the loopback emulator in lock step
        (`apps.emulate_ur --lock-step`), which holds each package until the servoJ answering
        the one before it: each tick waits for its package up to LOCK_STEP_PACKAGE_WAIT_S
        (pacing.py) and the data's lateness is not judged by the host clock (the frozen
        clock still is, tick by tick). Loopback and rtde_stream pacing only.
    """

    robot_ip: str = "127.0.0.1"
    allow_non_loopback: bool = False
    controller_rate_hz: float = 125.0
    servoj_lookahead_s: float = 0.1
    servoj_gain: float = 300.0
    watchdog_min_frequency_hz: float = 10.0
    rtde_flags: RtdeFlags = field(default_factory=RtdeFlags)
    connect_timeout_s: float = 1.0
    rt_priority: int = 0
    ft_source: FtSourceConfig = field(default_factory=OptoForceEthernetConfig)
    ft_first_sample_timeout_s: float = 0.5
    idle_keepalive_s: float = 60.0
    tool: ToolConfig = field(default_factory=ToolConfig)
    kinematics: KinematicsCalibration = field(default_factory=KinematicsCalibration)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    stale_cycles: int | None = None
    max_data_delay_s: float = 0.024
    pacing: str = "rtde_stream"
    emulator_lock_step: bool = False

    @property
    def control_period_s(self) -> float:
        return 1.0 / self.controller_rate_hz

    @property
    def frozen_tick_limit(self) -> int:
        """`stale_cycles`, or the ticks of DEFAULT_FROZEN_CLOCK_S at the controller's rate."""
        if self.stale_cycles is not None:
            return self.stale_cycles
        return max(1, round(DEFAULT_FROZEN_CLOCK_S * self.controller_rate_hz))


def _error(name: str, value: object, accepted: str) -> HardwareConfigError:
    return HardwareConfigError(f"hardware.{name} = {value!r}; accepted: {accepted}")


def _number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _check_range(name: str, value: object, low: float, high: float, unit: str = "") -> None:
    if not (_number(value) and low <= value <= high):  # type: ignore[operator]
        raise _error(name, value, f"{low:g}-{high:g}{unit}")


def _check_vector(name: str, value: object, size: int) -> None:
    ok = isinstance(value, list | tuple) and len(value) == size and all(map(_number, value))
    if not ok:
        raise _error(name, value, f"{size} finite numbers")


def _is_int(value: object, low: int, high: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and low <= value <= high


def _check_address(name: str, host: object, allowed: bool, allow_field: str, what: str) -> None:
    """An IP address or 'localhost', and loopback unless `allow_field` is true."""
    if host != "localhost":
        try:
            ipaddress.ip_address(host)  # type: ignore[arg-type]
        except ValueError:
            raise _error(name, host, "an IPv4/IPv6 address or 'localhost'") from None
    if not is_loopback(host) and not allowed:  # type: ignore[arg-type]
        raise _error(name, host, f"loopback unless {allow_field} is true (a real {what})")


def validate_ft_source(config: object) -> None:
    """The F/T source must be one of the tagged configs with its own `kind`, and its fields
    usable: checked here at load time, not when the run has already connected to the arm."""
    kinds = ", ".join(FT_KINDS.values())
    expected = FT_KINDS.get(type(config))
    kind = getattr(config, "kind", type(config).__name__)
    if expected is None or kind != expected:
        raise _error("ft_source.kind", kind, kinds)
    stale = getattr(config, "stale_after_s", None)
    if not (_number(stale) and 0 < stale <= 1.0):  # type: ignore[operator]
        raise _error("ft_source.stale_after_s", stale, "0-1 s (> 0)")
    if isinstance(config, OptoForceEthernetConfig | AtiNetFtConfig):
        _check_address(
            "ft_source.host",
            config.host,
            config.allow_non_loopback,
            "ft_source.allow_non_loopback",
            "sensor",
        )
        if not _is_int(config.port, 1, 65535):
            raise _error("ft_source.port", config.port, "an int 1-65535")
        for name, unit in (("counts_per_force", "N"), ("counts_per_torque", "N·m")):
            value = getattr(config, name)
            if not (_number(value) and value > 0):
                raise _error(f"ft_source.{name}", value, f"counts per {unit} > 0 (calibration)")
    if isinstance(config, OptoForceEthernetConfig):
        if config.speed is not None and not _is_int(config.speed, 1, 1000):
            raise _error("ft_source.speed", config.speed, "null or an int 1-1000 (1000/speed Hz)")
        if config.filter is not None and not _is_int(config.filter, 0, 6):
            raise _error("ft_source.filter", config.filter, "null or an int 0-6")


def validate_hardware_config(config: HardwareConfig) -> None:
    """Raise HardwareConfigError (one line: field, value, what is accepted) on the first bad
    field."""
    if not isinstance(config, HardwareConfig):
        raise HardwareConfigError(f"expected a HardwareConfig, got {type(config).__name__}")
    _check_address(
        "robot_ip", config.robot_ip, config.allow_non_loopback, "allow_non_loopback", "robot"
    )
    if config.controller_rate_hz not in CONTROLLER_RATES_HZ:
        raise _error("controller_rate_hz", config.controller_rate_hz, "125 (CB3) or 500 (e-Series)")
    _check_range("servoj_lookahead_s", config.servoj_lookahead_s, *LOOKAHEAD_RANGE_S, " s")
    _check_range("servoj_gain", config.servoj_gain, *GAIN_RANGE)
    _check_range(
        "watchdog_min_frequency_hz",
        config.watchdog_min_frequency_hz,
        1.0,
        config.controller_rate_hz,
        " Hz (at most the controller rate)",
    )
    _check_range("connect_timeout_s", config.connect_timeout_s, 0.01, 30.0, " s")
    _check_range("ft_first_sample_timeout_s", config.ft_first_sample_timeout_s, 0.01, 10.0, " s")
    _check_range("idle_keepalive_s", config.idle_keepalive_s, 0.0, 3600.0, " s")
    if not isinstance(config.rt_priority, int) or not 0 <= config.rt_priority <= 99:
        raise _error("rt_priority", config.rt_priority, "an int 0-99")
    if not isinstance(config.rtde_flags, RtdeFlags):
        raise _error("rtde_flags", config.rtde_flags, "an RtdeFlags mapping of booleans")
    for flag in fields(RtdeFlags):
        if not isinstance(getattr(config.rtde_flags, flag.name), bool):
            raise _error(f"rtde_flags.{flag.name}", getattr(config.rtde_flags, flag.name), "bool")
    validate_ft_source(config.ft_source)
    if not (_number(config.tool.mass) and config.tool.mass >= 0):
        raise _error("tool.mass", config.tool.mass, "a finite number >= 0 (kg)")
    _check_vector("tool.com", config.tool.com, 3)
    _check_vector("tool.sensor_rpy_in_tcp", config.tool.sensor_rpy_in_tcp, 3)
    offsets = config.kinematics.joint_offsets
    _check_vector("kinematics.joint_offsets", offsets, 6)
    if any(abs(v) > MAX_JOINT_OFFSET_RAD for v in offsets):
        raise _error("kinematics.joint_offsets", offsets, f"|offset| <= {MAX_JOINT_OFFSET_RAD} rad")
    stale = config.stale_cycles
    if stale is not None and (not isinstance(stale, int) or not 1 <= stale <= 100):
        raise _error("stale_cycles", stale, "an int 1-100, or null for 24 ms of ticks")
    _check_range(
        "max_data_delay_s", config.max_data_delay_s, 2.0 / config.controller_rate_hz, 1.0,
        " s (at least two control periods)",
    )  # fmt: skip
    if config.pacing not in PACING_MODES:
        raise _error("pacing", config.pacing, " or ".join(PACING_MODES))
    if not isinstance(config.emulator_lock_step, bool):
        raise _error("emulator_lock_step", config.emulator_lock_step, "true or false")
    if config.emulator_lock_step and not is_loopback(config.robot_ip):
        raise _error("emulator_lock_step", True, "only with a loopback robot_ip (the emulator's)")
    if config.emulator_lock_step and config.pacing != "rtde_stream":
        raise _error(
            "emulator_lock_step", True, "only with pacing 'rtde_stream' (ticks on its packages)"
        )
    try:
        validate_safety_config(config.safety, prefix="hardware.safety.")
    except ValueError as err:
        raise HardwareConfigError(str(err)) from None
    # The interface reports an invalid F/T sample as a NaN wrench, so a supervisor that lets
    # stale ticks pass would hand NaN forces to the admittance controller; staleness on the
    # robot is debounced where it is detected (ft_source.stale_after_s, stale_cycles).
    if config.safety.stale_cycles_allowed != 0:
        raise _error(
            "safety.stale_cycles_allowed",
            config.safety.stale_cycles_allowed,
            "0 on the robot (debounce with ft_source.stale_after_s and stale_cycles)",
        )


def describe_yaml_error(
    err: BaseException,
    section: str = "hardware",
    schema: type | None = None,
    text: str | None = None,
    prefix: str = "",
) -> str:
    """yaml_load_typed's error as one line; an unknown F/T tag lists the accepted tags, an
    unknown field (given the `schema` and `text` loaded) the fields accepted in its section."""
    first = yaml_error_line(err, schema, text, prefix)
    tag = re.search(r"type tag value '([^']*)' did not match .* for '([^']*)'", first)
    if tag:
        tags = ", ".join(f"!{cls.__name__}" for cls in FT_KINDS)
        first = f"{section}.{tag.group(2)}: unknown tag !{tag.group(1)}; accepted: {tags}"
    return first


def load_hardware_config(filename: str | None = None, data: str | None = None) -> HardwareConfig:
    """Load (from a YAML file or string) and validate; errors name the file and the field."""
    where = filename or "<string>"
    text = None
    try:
        text = Path(filename).read_text() if filename is not None else data or "{}"
        config = load_typed(HardwareConfig, text)
    except YAML_ERRORS as err:
        line = describe_yaml_error(err, schema=HardwareConfig, text=text, prefix="hardware.")
        raise HardwareConfigError(f"{where}: {line}") from None
    try:
        validate_hardware_config(config)
    except HardwareConfigError as err:
        raise HardwareConfigError(f"{where}: {err}") from None
    return config
