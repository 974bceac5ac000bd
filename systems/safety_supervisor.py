"""Second, independent safety layer between the controller and the robot (simulation and hardware).

`SafetySupervisor` passes the joint position command through while every check holds; the first
tick a check fails it trips, latches the fault and from then on outputs a hold command that brings
the commanded joints to rest with a bounded deceleration. It never resumes by itself: only
`reset(context)`, called by the runner between iterations, clears the latch. The robot's own safety
configuration remains the primary layer (HARDWARE.md, safety conventions).

Checks (pure functions below, one tick each):
    - the station's fault flags (`station.status`, layout `STATUS_*` below);
    - |F| and |T| of `ft.wrench` against limits, and a non-finite wrench;
    - the tool position (forward kinematics of the commanded and of the measured joints, on a DH
      table, nominal UR5 CB3 by default) inside a box around the task pose (robot base frame);
    - the commanded joint speed, (q_c(k) - q_c(k-1)) / Δt, against a limit;
    - non-finite commands or measurements.

Timing. `ur5.position`, `fault` and `tripped` are evaluated from the current inputs and the latched
state (direct feedthrough), so a condition present at an input at tick k already changes the
outputs at tick k; the periodic update at the same tick latches it. A loop through a station whose
outputs come from its state (sim station, hardware interface) is therefore not algebraic.

`station.status` layout (the sim station and the hardware interface fill it; 1.0 = set):
    0 FT_STALE            no fresh F/T sample within the source's staleness window
    1 LINK_LOST           the controller link is down (isConnected() False)
    2 PROTECTIVE_STOP     the controller's safety system stopped the arm (protective/safeguard)
    3 FT_NONFINITE        the F/T sample is NaN/inf or a railed count
    4 TIMESTAMP_FROZEN    the controller timestamp stopped advancing
    5 EMERGENCY_STOP      an emergency stop is active
    6 PROGRAM_NOT_RUNNING the control script is not running (runtime state not PLAYING)
    7 FT_INVALID          the F/T sample is invalid otherwise (overload, error bits, sequence)
A shorter status vector (e.g. the first three flags) is accepted: missing flags read as clear.
"""

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (
    BasicVector,
    Context,
    LeafSystem,
    State,
    ValueProducer,
)

from systems.ur5_kinematics import UR5_DH_A, UR5_DH_ALPHA, UR5_DH_D, dh_point, dh_rows

# --------------------------------------------------------------------------------------------
# station.status layout and the supervisor's fault codes
# --------------------------------------------------------------------------------------------

FT_STALE = 0
LINK_LOST = 1
PROTECTIVE_STOP = 2
FT_NONFINITE = 3
TIMESTAMP_FROZEN = 4
EMERGENCY_STOP = 5
PROGRAM_NOT_RUNNING = 6
FT_INVALID = 7
STATUS_SIZE = 8

# Faults found by the supervisor's own checks follow the status flags in the fault vector, so a
# status flag's index is also its fault code.
FORCE_LIMIT = 8
TORQUE_LIMIT = 9
WORKSPACE = 10
JOINT_SPEED = 11
NONFINITE_INPUT = 12
N_FAULTS = 13

FAULT_NAMES = (
    "F/T stale",
    "link lost",
    "protective stop",
    "F/T non-finite",
    "RTDE data stale",
    "emergency stop",
    "program not running",
    "F/T invalid",
    "force limit",
    "torque limit",
    "workspace",
    "joint speed",
    "non-finite command or measurement",
)
#: How `fault_message` prints the value recorded with each fault.
_VALUE_FORMATS = {
    FT_STALE: "{:.0f} stale tick(s)",
    TIMESTAMP_FROZEN: "{:.0f} stale tick(s)",
    FORCE_LIMIT: "|F| = {:.3g} N",
    TORQUE_LIMIT: "|T| = {:.3g} N·m",
    WORKSPACE: "{:.3g} m outside the box",
    JOINT_SPEED: "{:.3g} rad/s",
}

STALE_FLAGS = (FT_STALE, TIMESTAMP_FROZEN)


def status_vector(*flags: int, size: int = STATUS_SIZE) -> np.ndarray:
    """A `station.status` vector with the given flags set, e.g. status_vector(LINK_LOST)."""
    status = np.zeros(size)
    for flag in flags:
        status[flag] = 1.0
    return status


def fault_names(faults: Sequence[float]) -> list[str]:
    """Names of the set entries of a fault (or status) vector."""
    return [FAULT_NAMES[i] for i, v in enumerate(faults) if v > 0.5]


# --------------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------------


@dataclass
class SafetyConfig:
    """Limits of the SafetySupervisor (SI units; joint quantities in rad, rad/s, rad/s²).

    max_force / max_torque: on |F| and |T| of the environment's wrench on the tool (about 1.5-2x
        the expected switch force of the task; the defaults cover the datasheet e-stop).
    max_joint_speed: on the commanded joint speed, every joint.
    stop_deceleration: of the hold command after a trip (also the servoStop deceleration).
    workspace_center: centre of the tool-position box in the robot base frame (m); None takes the
        tool position at the first tick after construction or reset (the episode's start pose,
        next to the task pose).
    workspace_half_extents: half sizes of the box along the base axes (m).
    tool_offset: the tool point checked against the box, in the flange frame (m).
    stale_cycles_allowed: consecutive ticks FT_STALE or TIMESTAMP_FROZEN may be set before the
        supervisor trips (0: trip on the first). A NaN wrench that comes with an F/T flag is
        taken as explained by it; keep 0 with a station that reports stale samples as NaN (the
        hardware interface does, and its config refuses another value), or the controller
        sees NaN for the allowed ticks.
    dh_d, dh_a, dh_alpha: standard DH table of the arm (nominal UR5 CB3).
    """

    control_period_s: float = 0.008
    max_force: float = 90.0
    max_torque: float = 2.0
    max_joint_speed: float = 1.0
    stop_deceleration: float = 10.0
    workspace_center: list[float] | None = None
    workspace_half_extents: list[float] = field(default_factory=lambda: [0.15, 0.15, 0.15])
    tool_offset: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    stale_cycles_allowed: int = 0
    dh_d: list[float] = field(default_factory=lambda: list(UR5_DH_D))
    dh_a: list[float] = field(default_factory=lambda: list(UR5_DH_A))
    dh_alpha: list[float] = field(default_factory=lambda: list(UR5_DH_ALPHA))


def validate_safety_config(config: SafetyConfig, prefix: str = "") -> None:
    """One-line ValueError naming the first bad field and what it accepts."""

    def positive(name: str, value: float) -> None:
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ValueError(f"{prefix}{name} = {value!r}; accepted: a finite number > 0")

    for name in ("control_period_s", "max_force", "max_torque", "max_joint_speed"):
        positive(name, getattr(config, name))
    positive("stop_deceleration", config.stop_deceleration)
    vectors = {
        "workspace_half_extents": config.workspace_half_extents,
        "tool_offset": config.tool_offset,
    }
    if config.workspace_center is not None:
        vectors["workspace_center"] = config.workspace_center
    for name, value in vectors.items():
        arr = np.asarray(value, dtype=float)
        if arr.shape != (3,) or not np.all(np.isfinite(arr)):
            raise ValueError(f"{prefix}{name} = {value!r}; accepted: 3 finite numbers (m)")
    if np.any(np.asarray(config.workspace_half_extents) <= 0):
        raise ValueError(
            f"{prefix}workspace_half_extents = {config.workspace_half_extents!r}; accepted: > 0"
        )
    if not isinstance(config.stale_cycles_allowed, int) or config.stale_cycles_allowed < 0:
        raise ValueError(
            f"{prefix}stale_cycles_allowed = {config.stale_cycles_allowed!r}; accepted: int >= 0"
        )
    for name in ("dh_d", "dh_a", "dh_alpha"):
        arr = np.asarray(getattr(config, name), dtype=float)
        if arr.shape != (6,) or not np.all(np.isfinite(arr)):
            raise ValueError(f"{prefix}{name} has {arr.size} entries; accepted: 6 finite numbers")


# --------------------------------------------------------------------------------------------
# Pure checks
# --------------------------------------------------------------------------------------------


def box_violation(point: np.ndarray, center: np.ndarray, half_extents: np.ndarray) -> float:
    """How far (m, largest axis) `point` lies outside the box; 0 inside, NaN for a NaN point."""
    excess = np.abs(np.asarray(point) - center) - half_extents
    return float(max(np.max(excess), 0.0)) if np.all(np.isfinite(excess)) else math.nan


def commanded_speed(command: np.ndarray, previous: np.ndarray, dt: float) -> float:
    """Largest joint speed (rad/s) a servo must reach to go from `previous` to `command` in dt."""
    return float(np.max(np.abs(np.asarray(command) - previous)) / dt)


@dataclass
class CheckInputs:
    """One tick's inputs of the checks."""

    command: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    wrench: np.ndarray
    status: np.ndarray


def _all_finite(values: Sequence[float]) -> bool:
    isfinite = math.isfinite
    for v in values:
        if not isfinite(v):
            return False
    return True


def _max_abs_diff(a: Sequence[float], b: Sequence[float]) -> float:
    """max |a - b| with numpy's NaN propagation (NaN if any difference is NaN)."""
    out = -math.inf
    for x, y in zip(a, b, strict=True):
        d = abs(x - y)
        if d != d:
            return math.nan
        if d > out:
            out = d
    return out


def _box_excess(point: Sequence[float], center: Sequence[float], half: Sequence[float]) -> float:
    """box_violation on floats."""
    ex = [abs(p - c) - h for p, c, h in zip(point, center, half, strict=True)]
    if not _all_finite(ex):
        return math.nan
    return max(max(ex), 0.0)


class _Checks:
    """`evaluate_checks` with the configuration turned into floats once (the per-tick path).

    The checks work on Python floats: on 6-vectors, numpy's per-call overhead is most of the
    cost. Same arithmetic, same order, same NaN handling as the array formulas they replace."""

    def __init__(self, config: SafetyConfig) -> None:
        self.dt = float(config.control_period_s)
        self.max_force = float(config.max_force)
        self.max_torque = float(config.max_torque)
        self.max_joint_speed = float(config.max_joint_speed)
        self.stale_allowed = config.stale_cycles_allowed
        self.half = [float(v) for v in config.workspace_half_extents]
        self.rows = dh_rows(config.dh_d, config.dh_a, config.dh_alpha)
        self.tool = tuple(float(v) for v in config.tool_offset)

    def tool_position(self, q: Sequence[float]) -> tuple[float, float, float]:
        return dh_point(q, self.rows, *self.tool)

    def run(
        self,
        command: list[float],
        q: list[float],
        qd: list[float],
        wrench: list[float],
        status: list[float],
        previous: list[float],
        stale_counts: list[float],
        center: list[float],
    ) -> tuple[list[float], list[float], list[float]]:
        """(flags, values, counts) as lists; see evaluate_checks."""
        flags = [0.0] * N_FAULTS
        values = [0.0] * N_FAULTS
        for index in range(min(len(status), STATUS_SIZE)):
            # NaN in a flag means the status itself is broken: treat it as set.
            if not status[index] < 0.5:
                flags[index] = values[index] = 1.0
        # A station reports an invalid sample's wrench as NaN: the F/T flags explain it.
        ft_flagged = bool(flags[FT_STALE] or flags[FT_NONFINITE] or flags[FT_INVALID])
        counts = list(stale_counts)
        for slot, index in enumerate(STALE_FLAGS):
            counts[slot] = counts[slot] + 1.0 if flags[index] else 0.0
            values[index] = counts[slot]
            flags[index] = 1.0 if counts[slot] > self.stale_allowed else 0.0

        if not _all_finite(wrench):
            if not ft_flagged:
                flags[FT_NONFINITE] = values[FT_NONFINITE] = 1.0
        else:
            fx, fy, fz, tx, ty, tz = wrench
            force = math.sqrt(fx * fx + fy * fy + fz * fz)
            torque = math.sqrt(tx * tx + ty * ty + tz * tz)
            if force > self.max_force:
                flags[FORCE_LIMIT], values[FORCE_LIMIT] = 1.0, force
            if torque > self.max_torque:
                flags[TORQUE_LIMIT], values[TORQUE_LIMIT] = 1.0, torque

        if not (_all_finite(command) and _all_finite(q) and _all_finite(qd)):
            flags[NONFINITE_INPUT] = values[NONFINITE_INPUT] = 1.0
            return flags, values, counts

        speed = _max_abs_diff(command, previous) / self.dt
        if speed > self.max_joint_speed:
            flags[JOINT_SPEED], values[JOINT_SPEED] = 1.0, speed

        outside = max(
            _box_excess(self.tool_position(joints), center, self.half) for joints in (command, q)
        )
        if outside > 0.0:
            flags[WORKSPACE], values[WORKSPACE] = 1.0, outside
        return flags, values, counts


def _floats(values: object) -> list[float]:
    return np.asarray(values, dtype=float).ravel().tolist()


def evaluate_checks(
    config: SafetyConfig,
    inputs: CheckInputs,
    previous_command: np.ndarray,
    stale_counts: np.ndarray,
    workspace_center: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which faults this tick's inputs raise.

    Returns (flags, values, stale_counts): flags (N_FAULTS,) 0/1, the value behind each flag
    (for the message), and the updated consecutive-tick counts of the STALE_FLAGS.
    """
    flags, values, counts = _Checks(config).run(
        _floats(inputs.command),
        _floats(inputs.q),
        _floats(inputs.qd),
        _floats(inputs.wrench),
        _floats(inputs.status),
        _floats(previous_command),
        _floats(stale_counts),
        _floats(workspace_center),
    )
    return np.array(flags), np.array(values), np.array(counts)


def hold_step(
    q: np.ndarray, v: np.ndarray, deceleration: float, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """Next sample of the stop command: every joint's speed falls by at most deceleration·dt."""
    v_next = np.sign(v) * np.maximum(np.abs(v) - deceleration * dt, 0.0)
    return q + 0.5 * (v + v_next) * dt, v_next


def format_fault_message(faults: np.ndarray, values: np.ndarray, trip_time: float) -> str:
    """'' when no fault is set, else one line naming every latched fault."""
    parts = []
    for index in np.flatnonzero(np.asarray(faults) > 0.5):
        fmt = _VALUE_FORMATS.get(int(index))
        detail = f" ({fmt.format(values[index])})" if fmt else ""
        parts.append(f"{FAULT_NAMES[index]}{detail}")
    if not parts:
        return ""
    return f"safety supervisor tripped at t = {trip_time:.3f} s: " + "; ".join(parts)


# --------------------------------------------------------------------------------------------
# The LeafSystem
# --------------------------------------------------------------------------------------------

# Layout of the single discrete state vector.
_Q = slice(0, 6)  # last output command (rad)
_V = slice(6, 12)  # its speed (rad/s), the starting speed of the hold ramp
_FAULTS = slice(12, 12 + N_FAULTS)  # latched fault flags
_VALUES = slice(12 + N_FAULTS, 12 + 2 * N_FAULTS)  # value behind each latched flag
_COUNTS = slice(12 + 2 * N_FAULTS, 14 + 2 * N_FAULTS)  # consecutive stale ticks
_CENTER = slice(14 + 2 * N_FAULTS, 17 + 2 * N_FAULTS)  # workspace box centre (m)
_PRIMED = 17 + 2 * N_FAULTS  # 1 once the first tick ran (else q_out is not yet meaningful)
_TRIP_TIME = 18 + 2 * N_FAULTS
_STATE_SIZE = 19 + 2 * N_FAULTS


@dataclass
class _Evaluation:
    """What one evaluation of the inputs against the latched state yields (cached)."""

    faults: np.ndarray
    values: np.ndarray
    command: np.ndarray
    velocity: np.ndarray
    counts: np.ndarray
    center: np.ndarray
    trip_time: float
    tripped: bool
    state: np.ndarray  # the next discrete state (the fields above are views of it)


def _evaluation_of(state: np.ndarray, trip_time: float, tripped: bool) -> _Evaluation:
    """An evaluation whose fields are views into `state` (its layout, _Q ... _TRIP_TIME)."""
    return _Evaluation(
        state[_FAULTS],
        state[_VALUES],
        state[_Q],
        state[_V],
        state[_COUNTS],
        state[_CENTER],
        trip_time,
        tripped,
        state,
    )


def _empty_evaluation() -> _Evaluation:
    return _evaluation_of(np.zeros(_STATE_SIZE), 0.0, False)


class SafetySupervisor(LeafSystem):
    """Latched safety gate on the joint position command.

    Input ports:
        ur5.position_command (6, rad): the controller's command
        ur5.position_measured (6, rad)
        ur5.velocity_estimated (6, rad/s)
        ft.wrench (6, N and N·m): environment's wrench on the tool, sensor frame
        station.status (status_size): fault flags, layout STATUS_* of this module
    Output ports:
        ur5.position (6, rad): the command while safe; once tripped the decelerating hold
        fault (N_FAULTS): latched fault flags (index = fault code, names FAULT_NAMES)
        tripped (1): 1 once any fault is latched
    """

    def __init__(self, config: SafetyConfig, status_size: int = STATUS_SIZE) -> None:
        super().__init__()
        validate_safety_config(config)
        if not 1 <= status_size <= STATUS_SIZE:
            raise ValueError(f"status_size = {status_size}; accepted: 1..{STATUS_SIZE}")
        self._config = config
        self._checks = _Checks(config)
        self._dt = float(config.control_period_s)
        self._command = self.DeclareVectorInputPort("ur5.position_command", 6)
        self._q = self.DeclareVectorInputPort("ur5.position_measured", 6)
        self._qd = self.DeclareVectorInputPort("ur5.velocity_estimated", 6)
        self._wrench = self.DeclareVectorInputPort("ft.wrench", 6)
        self._status = self.DeclareVectorInputPort("station.status", status_size)
        self._state = self.DeclareDiscreteState(_STATE_SIZE)
        # An unrestricted update, as the hardware interface's tick: both are computed from the
        # state before the tick and applied together, so the latch records the evaluation the
        # driver acted on (its cause), not the consequences of the stop it requested.
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._dt, 0.0, self._update)
        self._evaluation = self.DeclareCacheEntry(
            description="safety evaluation",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(_empty_evaluation()),
                calc=self._calc_evaluation,
            ),
            prerequisites_of_calc={
                self.all_input_ports_ticket(),
                self.xd_ticket(),
                self.time_ticket(),  # the trip time is part of the evaluation
            },
        )
        needs = {self._evaluation.ticket()}
        self.DeclareVectorOutputPort(
            "ur5.position", 6, self._calc_position, prerequisites_of_calc=needs
        )
        self.DeclareVectorOutputPort(
            "fault", N_FAULTS, self._calc_fault, prerequisites_of_calc=needs
        )
        self.DeclareVectorOutputPort("tripped", 1, self._calc_tripped, prerequisites_of_calc=needs)

    @property
    def config(self) -> SafetyConfig:
        return self._config

    # ---------------------------------------------------------------- evaluation

    def _evaluate(self, context: Context) -> _Evaluation:
        return self._evaluation.Eval(context)

    def _calc_evaluation(self, context: Context, value: AbstractValue) -> None:
        cfg = self._config
        checks = self._checks
        # Lists (copies): the cached evaluation must not alias the context's state memory, and
        # the checks run on Python floats (numpy's per-call overhead dominates on 6-vectors).
        x = context.get_discrete_state(self._state).get_value().tolist()
        command_in = self._command.Eval(context).tolist()
        q = self._q.Eval(context).tolist()
        primed = x[_PRIMED] > 0.5
        if primed:
            previous, velocity, center = x[_Q], x[_V], x[_CENTER]
        else:
            # First tick: the arm is where it was measured, at rest.
            q_finite = _all_finite(q)
            previous = list(q) if q_finite else x[_Q]
            velocity = [0.0] * 6
            if cfg.workspace_center is not None:
                center = [float(v) for v in cfg.workspace_center]
            elif q_finite:
                center = list(checks.tool_position(q))
            else:
                center = x[_CENTER]
        new, values, counts = checks.run(
            command_in,
            q,
            self._qd.Eval(context).tolist(),
            self._wrench.Eval(context).tolist(),
            self._status.Eval(context).tolist(),
            previous,
            x[_COUNTS],
            center,
        )
        latched = x[_FAULTS]
        already = any(v > 0.5 for v in latched)
        # Only the faults of the trip tick are latched: after it, the hold command departs from
        # the controller's command and the stop sequence stops the script, which would add
        # consequences (joint speed, program not running) to the causes.
        faults = latched if already else new
        tripped = any(v > 0.5 for v in faults)
        if tripped:
            hold_q, hold_v = hold_step(
                np.array(previous), np.array(velocity), cfg.stop_deceleration, self._dt
            )
            command, velocity = hold_q.tolist(), hold_v.tolist()
            if already:
                values = x[_VALUES]
            else:
                values = [v if f > 0.5 else 0.0 for f, v in zip(new, values, strict=True)]
            trip_time = float(x[_TRIP_TIME]) if already else context.get_time()
        else:
            command = command_in
            dt, limit = self._dt, cfg.max_joint_speed
            # np.clip((command - previous) / dt, -limit, limit), NaN kept.
            velocity = [
                min(max((c - p) / dt, -limit), limit)
                for c, p in zip(command, previous, strict=True)
            ]
            values = [0.0] * N_FAULTS
            trip_time = 0.0
        # The next state in one vector (its layout, _Q ... _TRIP_TIME); the fields are views.
        state = np.array(command + velocity + faults + values + counts + center + [1.0, trip_time])
        value.set_value(_evaluation_of(state, trip_time, tripped))

    def _update(self, context: Context, state: State) -> None:
        state.get_mutable_discrete_state(self._state).SetFromVector(self._evaluate(context).state)

    def _calc_position(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._evaluate(context).command)

    def _calc_fault(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._evaluate(context).faults)

    def _calc_tripped(self, context: Context, output: BasicVector) -> None:
        output.SetAtIndex(0, 1.0 if self._evaluate(context).tripped else 0.0)

    # ---------------------------------------------------------------- for the runner

    def fault_message(self, context: Context) -> str:
        """'' while no fault is latched (or present at the inputs), else one line naming them.

        `context` is this system's context (use GetMyContextFromRoot on a Diagram's)."""
        ev = self._evaluate(context)
        if not ev.tripped:  # the common case, every step of a runner that watches for faults
            return ""
        return format_fault_message(ev.faults, ev.values, ev.trip_time)

    def faults(self, context: Context) -> list[str]:
        """Names of the latched (or now present) faults."""
        return fault_names(self._evaluate(context).faults)

    def is_tripped(self, context: Context) -> bool:
        return self._evaluate(context).tripped

    def reset(self, context: Context) -> None:
        """Clear the latch and re-prime on the next tick (hold ramp, box centre, stale counts).

        The only way to clear a fault: call it between iterations, never automatically."""
        context.get_mutable_discrete_state(self._state).SetFromVector(np.zeros(_STATE_SIZE))
