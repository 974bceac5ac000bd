"""The emulated UR controller's state: registers, runtime/safety state, the arm, the faults.

Sockets live in `servers`; this module holds what they share, behind one lock. It plays the part
of ur_rtde's uploaded control script: each input package's `input_int_register_<offset>` is a
command id with arguments in the int/double input registers; the reply goes to
`output_int_register_<offset>` (1 = ready for the next command, 2 = done with a non-realtime
command). No URScript is interpreted.
"""

import math
import random
import re
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from emulator.arm import EmulatedArm
from emulator.faults import LATCHED_FAULTS, FaultSpec, active_faults
from emulator.rtde_protocol import TYPE_FORMATS, output_type
from station.hardware.pacing import LOCK_STEP_EPISODE_TAG_STEP, LOCK_STEP_TAG_MODULUS_S

# Runtime states (RTDE `runtime_state`).
RUNTIME_STOPPING = 0
RUNTIME_STOPPED = 1
RUNTIME_PLAYING = 2
RUNTIME_PAUSING = 3
RUNTIME_PAUSED = 4
RUNTIME_RESUMING = 5

# safety_status_bits
SAFETY_NORMAL_BIT = 1 << 0
SAFETY_PROTECTIVE_STOP_BIT = 1 << 2
SAFETY_EMERGENCY_STOP_BIT = 1 << 7

# robot_status_bits: power on, program running.
ROBOT_POWER_ON_BIT = 1 << 0
ROBOT_PROGRAM_RUNNING_BIT = 1 << 1

# safety_mode values
SAFETY_MODE_NORMAL = 1
SAFETY_MODE_PROTECTIVE_STOP = 3
ROBOT_MODE_RUNNING = 7
JOINT_MODE_RUNNING = 253

# Command ids of ur_rtde 1.6.5's control script (HARDWARE.md).
CMD_NONE = 0
CMD_MOVEJ = 1
CMD_MOVEL = 3
CMD_FORCE_MODE = 6
CMD_FORCE_MODE_STOP = 7
CMD_ZERO_FT_SENSOR = 8
CMD_SPEEDJ = 9
CMD_SPEEDL = 10
CMD_SERVOJ = 11
CMD_SPEED_STOP = 15
CMD_SERVO_STOP = 16
CMD_SERVOL = 24
CMD_SET_WATCHDOG = 35
CMD_KICK_WATCHDOG = 99
CMD_STOP_SCRIPT = 255
REALTIME_COMMANDS = frozenset({24, 11, 9, 10, 6, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71})

REPLY_READY = 1
REPLY_DONE = 2
REPLY_BUSY = 0

#: How far a package's timestamp, as a client echoes it, may be from the emulator's time of
#: its cycle (s): far less than a cycle, more than the clocks' rounding. The client echoes it
#: modulo STAMP_MODULUS_S, the lock-stepped client's own constant (servoJ's speed argument,
#: where it goes, is limited to [0, 3.14] by ur_rtde).
STAMP_TOLERANCE_S = 1e-4
STAMP_MODULUS_S = LOCK_STEP_TAG_MODULUS_S


def answers(echoed: float, stamp: float) -> bool:
    """Whether a servoJ that echoes `echoed` answers the package stamped `stamp`, or a later
    one (by less than half the modulus)."""
    ahead = (echoed - stamp + STAMP_TOLERANCE_S) % STAMP_MODULUS_S
    return ahead < 0.5 * STAMP_MODULUS_S


SPIKE_WRENCH = np.array([0.0, 0.0, 400.0, 0.0, 0.0, 0.0])
JITTER_MAX_S = 0.020


def classify_command(command: int) -> str:
    """'clear' (0, also a watchdog kick), 'realtime' (answered 1) or 'other' (answered 2)."""
    if command == CMD_NONE:
        return "clear"
    if command in REALTIME_COMMANDS:
        return "realtime"
    return "other"


def parse_register_offset(script: str) -> int:
    """Register offset the uploaded script declares (24 with UPPER_RANGE_REGISTERS, else 0).

    ur_rtde 1.6.5 injects the value after the marker comment `# int register offset` and its
    newline, so the assignment's value sits at the start of the next line:
    `global reg_offset_int = # int register offset` / `24    global ...`. A plain
    `reg_offset_int = 24` is accepted too.
    """
    match = re.search(r"reg_offset_int\s*=\s*(?:#[^\n]*\n\s*)?(\d+)", script)
    return int(match.group(1)) if match else 0


def script_complete(text: str) -> bool:
    """A full `def ...: ... end` program: the closing `end` is the only unindented one."""
    stripped = text.rstrip()
    return "def " in stripped and re.search(r"(^|\n)end$", stripped) is not None


def zero_value(rtde_type: str) -> object:
    """Default value of an RTDE type."""
    fmt = TYPE_FORMATS[rtde_type]
    if fmt[0].isdigit():
        n, code = int(fmt[:-1]), fmt[-1]
        return tuple(0.0 if code == "d" else 0 for _ in range(n))
    return {"d": 0.0, "?": False}.get(fmt, 0)


@dataclass
class ControllerConfig:
    """What the emulated controller reports and how it behaves."""

    controller_version: str = "3.15"
    # Physics tick of the emulated arm.
    tick_s: float = 0.002
    serial_number: str = "20185500001"


VERSIONS = {
    "3.15": ((3, 15, 7, 106331), "URSoftware 3.15.7.106331 (Dec 12 2022)"),
    "5.11": ((5, 11, 1, 108318), "URSoftware 5.11.1.108318 (Nov 11 2021)"),
}


@dataclass
class ControllerStatus:
    """Snapshot for logs and tests."""

    runtime_state: int
    safety_status_bits: int
    script_time: float | None
    commands: dict[int, int] = field(default_factory=dict)


#: A stream's gap of at most this many cycles without a servoJ is a late command, not its end.
LATE_GAP_CYCLES = 2


@dataclass
class CycleTiming:
    """How a client's servoJ stream met the controller's cycles: `cycles` that executed a new
    command, `late` cycles inside a stream that had none (its command came after the cycle
    began: the arm ran a cycle more on the one before), `overwritten` commands replaced by a
    later one before their cycle began (never executed). A stream's own start and end (a gap of
    more than LATE_GAP_CYCLES) count as neither."""

    cycles: int = 0
    late: int = 0
    overwritten: int = 0
    _servojs_seen: int = 0  # the servoJ count at the last cycle's start
    _cycles_without: int = 0  # cycles since the last one that brought a servoJ

    def count(self, servoj_count: int) -> None:
        """A cycle starts; `servoj_count` is how many servoJs have been received so far."""
        arrived, self._servojs_seen = servoj_count - self._servojs_seen, servoj_count
        if not arrived:
            self._cycles_without += 1
            return
        self.cycles += 1
        self.overwritten += arrived - 1
        if 0 < self._cycles_without <= LATE_GAP_CYCLES and self.cycles > 1:
            self.late += self._cycles_without
        self._cycles_without = 0

    def summary(self) -> str:
        return (
            f"servoJ cycles: {self.cycles} executed a new command, {self.late} inside a stream "
            f"had none (late), {self.overwritten} commands replaced before their cycle"
        )


class ControllerCore:
    """Shared state of the emulated controller; every public method takes the lock."""

    def __init__(
        self,
        arm: EmulatedArm,
        config: ControllerConfig | None = None,
        faults: Sequence[FaultSpec] = (),
        clock: Callable[[], float] = time.monotonic,
        log: Callable[[str], None] = lambda _msg: None,
        rng: random.Random | None = None,
        fault_clock: Callable[[], float] | None = None,
    ) -> None:
        """`fault_clock` (default: `clock`) is the clock of the fault schedule's times."""
        self.config = config or ControllerConfig()
        if self.config.controller_version not in VERSIONS:
            raise ValueError(
                f"controller version {self.config.controller_version!r}; accepted: "
                + ", ".join(VERSIONS)
            )
        self.version, self.polyscope_version = VERSIONS[self.config.controller_version]
        self.max_frequency = 125.0 if self.version[0] <= 3 else 500.0
        self.arm = arm
        self.faults = list(faults)
        self.lock = threading.RLock()
        # Notified on every servoJ: what a lock-stepped physics loop waits on (hold_for_answer).
        self._servoj_arrived = threading.Condition(self.lock)
        self.servoj_count = 0
        self._servoj_count_at_stream_end = 0
        # The last servoJ received and not yet executed (start_cycle executes it), and the
        # timestamp of the state package the last one answered (lock step: hold_for_answer).
        self._servoj_pending: tuple[list[float], float, float, float] | None = None
        self._answered_stamp = math.nan
        self._episode: int | None = None  # the client's episode (lock step: _start_trial)
        self.cycle_timing = CycleTiming()  # how the servoJs met the cycles (start_cycle)
        self._clock = clock
        self._fault_clock = fault_clock or clock
        self._log = log
        self._rng = rng or random.Random(0)
        self._start = clock()
        self.inputs: dict[str, object] = {}
        self.outputs: dict[str, object] = {}
        self.runtime_state = RUNTIME_STOPPED
        self.protective_stop = False
        self.register_offset = 0
        self.script_started_at: float | None = None
        self.script_uploads = 0
        self._pending_done = False
        self._move_target: np.ndarray | None = None
        self._watchdog_period: float | None = None
        self._last_input_at = clock()
        # The TCP speed is the pose's change since the previous package that read it, over the
        # physics time between (the arm's pose is costly: it is computed only when read).
        self._arm_time_s = 0.0
        self._speed_pose, self._speed_at = arm.tcp_pose(), 0.0
        self._tcp_speed = np.zeros(6)
        self._ft_offset = np.zeros(6)
        self._latched_seen: set[int] = set()
        self._announced: set[int] = set()
        self.command_counts: dict[int, int] = {}
        self._unsupported_logged: set[int] = set()
        self._servoj_times: list[float] = []

    # ---------------------------------------------------------------- time and faults

    def now(self) -> float:
        """Controller time (RTDE `timestamp`): seconds since the emulator started."""
        return self._clock() - self._start

    def script_time(self) -> float | None:
        """Seconds since the (first) script started, the clock of fault times."""
        if self.script_started_at is None:
            return None
        return self._fault_clock() - self.script_started_at

    def active(self) -> set[str]:
        """Currently active fault kinds."""
        return active_faults(self.faults, self.script_time())

    def fault_active(self, kind: str) -> bool:
        with self.lock:
            return kind in self.active()

    # ---------------------------------------------------------------- register helpers

    def _in_int(self, index: int) -> int:
        return int(self.inputs.get(f"input_int_register_{index + self.register_offset}", 0))

    def _in_double(self, index: int) -> float:
        name = f"input_double_register_{index + self.register_offset}"
        return float(self.inputs.get(name, 0.0))  # type: ignore[arg-type]

    def _set_reply(self, value: int) -> None:
        self.outputs[f"output_int_register_{self.register_offset}"] = value

    def reply(self) -> int:
        with self.lock:
            return int(self.outputs.get(f"output_int_register_{self.register_offset}", 0))

    def running(self) -> bool:
        return self.runtime_state == RUNTIME_PLAYING and not self.protective_stop

    # ---------------------------------------------------------------- script and dashboard

    def script_uploaded(self, script: str) -> None:
        """A full program arrived on the script port: start it."""
        with self.lock:
            self.register_offset = parse_register_offset(script)
            self.script_uploads += 1
            self.runtime_state = RUNTIME_PLAYING
            self._pending_done = False
            self._watchdog_period = None
            self._set_reply(REPLY_READY)
            if self.script_started_at is None:
                self.script_started_at = self._fault_clock()
            self._last_input_at = self._clock()
            self._log(
                f"script #{self.script_uploads} received ({len(script)} chars, register offset "
                f"{self.register_offset}); runtime_state PLAYING"
            )

    def stop_program(self, why: str) -> None:
        with self.lock:
            if self.runtime_state != RUNTIME_STOPPED:
                self._log(f"program stopped: {why}")
            self.runtime_state = RUNTIME_STOPPED
            self._move_target = None
            self.arm.servo_stop(4.0)

    def unlock_protective_stop(self) -> None:
        with self.lock:
            self.protective_stop = False

    def set_runtime_state(self, state: int) -> None:
        with self.lock:
            self.runtime_state = state

    # ---------------------------------------------------------------- RTDE input

    def on_input(self, values: dict[str, object]) -> None:
        """An input data package: update registers and run the command it carries."""
        with self.lock:
            self.inputs.update(values)
            command_register = f"input_int_register_{self.register_offset}"
            if command_register not in values:
                return
            self._last_input_at = self._clock()
            command = int(values[command_register])  # type: ignore[call-overload]
            self.command_counts[command] = self.command_counts.get(command, 0) + 1
            kind = classify_command(command)
            if kind == "clear":
                self._pending_done = False
                self._set_reply(REPLY_READY)
                return
            if not self.running():
                # A paused or stopped script reads no registers: no reply, the client times out
                # or sees the runtime state / safety bits.
                return
            if kind == "realtime":
                self._realtime(command)
                self._set_reply(REPLY_READY)
                return
            if self._pending_done:
                return  # executed once already; waiting for the client's clear
            self._end_stream()
            self._pending_done = True
            if self._other(command):
                self._set_reply(REPLY_DONE)
            else:
                self._set_reply(REPLY_BUSY)

    def _realtime(self, command: int) -> None:
        if command == CMD_SERVOJ:
            q = [self._in_double(i) for i in range(6)]
            # A UR's controller reads its registers at the start of each cycle: a servoJ is
            # executed from the next cycle on (start_cycle), not the instant it arrives.
            self._servoj_pending = (q, self._in_double(8), self._in_double(9), self._in_double(10))
            # servoJ's speed, which a UR does not use: a lock-stepped client writes there the
            # timestamp of the package it answers (station/hardware/pacing.py, servoj_speed).
            self._answered_stamp = self._in_double(6)
            self._start_trial(self._in_double(7))
            self._servoj_times.append(self._clock())
            if len(self._servoj_times) > 20000:
                del self._servoj_times[:10000]
            self.servoj_count += 1
            self._servoj_arrived.notify_all()
        elif command not in self._unsupported_logged:
            self._unsupported_logged.add(command)
            self._log(f"realtime command {command} acknowledged but not emulated")

    def _start_trial(self, tag: float) -> None:
        """servoJ's acceleration, which a UR does not use: a lock-stepped client writes there
        the episode its tick belongs to (pacing.servoj_acceleration; 0 between episodes). The
        first servoJ of an episode answers the package its first tick read: the arm's trial
        began then (`start_trial`, if the arm has a sensor to draw that trial's noise for); the
        first after it, untagged, ends it (`end_trial`)."""
        episode = round((tag - 1.0) / LOCK_STEP_EPISODE_TAG_STEP) if tag >= 0.5 else None
        previous, self._episode = self._episode, episode
        start = getattr(self.arm, "start_trial", None)
        if episode is not None and episode != previous and start is not None:
            start(episode, (self.now() - self._answered_stamp) % STAMP_MODULUS_S)
        end = getattr(self.arm, "end_trial", None)
        if episode is None and previous is not None and end is not None:
            end()

    def _other(self, command: int) -> bool:
        """Execute a non-realtime command; True if done at once (else done when it finishes)."""
        if command in (CMD_SERVO_STOP, CMD_SPEED_STOP):
            self._servoj_pending = None
            decel = self._in_double(0)
            self.arm.servo_stop(decel if decel > 0 else 10.0)
        elif command == CMD_SET_WATCHDOG:
            frequency = self._in_double(0)
            self._watchdog_period = 1.0 / frequency if frequency > 0 else None
            self._log(f"watchdog set to {frequency:g} Hz")
        elif command == CMD_ZERO_FT_SENSOR:
            self._ft_offset = np.asarray(self.arm.tcp_force(), dtype=float).copy()
        elif command == CMD_STOP_SCRIPT:
            self._servoj_pending = None
            self.runtime_state = RUNTIME_STOPPED
            self.arm.servo_stop(10.0)
            self._log("stopScript: runtime_state STOPPED")
        elif command == CMD_MOVEJ:
            # Blocking moveJ: track the target; 'done' once it is reached (see tick()).
            target = np.array([self._in_double(i) for i in range(6)])
            self.arm.command_servoj(target, 0.0, 0.1, 300.0)
            self._move_target = target
            return False
        elif command not in self._unsupported_logged:
            self._unsupported_logged.add(command)
            self._log(f"command {command} answered 'done' but not emulated")
        return True

    # ---------------------------------------------------------------- lock step

    def hold_for_answer(self, stamp: float, timeout_s: float) -> bool:
        """Before a cycle's state package goes out (lock step): wait (at most `timeout_s` of
        the host's time) for the servoJ answering the package stamped `stamp`, the previous
        cycle's, which this cycle executes (`start_cycle`), while the client streams (from its
        first servoJ until a wait times out or another command comes: its stream ended, or it
        was stopped). The client names the package it answers (`_answered_stamp`), so no answer
        is taken for another package's, however the two processes' timing falls. True if it
        came; False if none was waited for or the wait ended without it, and the physics then
        runs on without the client."""
        with self._servoj_arrived:
            if self.servoj_count <= self._servoj_count_at_stream_end:
                return False
            self._servoj_arrived.wait_for(
                lambda: (
                    answers(self._answered_stamp, stamp)
                    or self.servoj_count <= self._servoj_count_at_stream_end
                ),
                timeout_s,
            )
            answered = answers(self._answered_stamp, stamp)
            if not answered:
                self._servoj_count_at_stream_end = self.servoj_count
            return answered

    def wait_for_answer(self, servojs: int, deadline: float) -> None:
        """Real time, before a cycle begins: wait until a servoJ more than `servojs` has come
        (the answer to the last package) or the host's perf_counter reaches `deadline` (the end
        of the client's period: a later answer is late, as on a UR)."""
        with self._servoj_arrived:
            self._servoj_arrived.wait_for(
                lambda: self.servoj_count > servojs, max(deadline - time.perf_counter(), 0.0)
            )

    def _end_stream(self) -> None:
        """A command other than servoJ ends the client's stream: no package waits for it."""
        self._servoj_count_at_stream_end = self.servoj_count
        self._servoj_arrived.notify_all()

    # ---------------------------------------------------------------- physics tick

    def start_cycle(self) -> None:
        """A controller cycle begins (its state package has gone out): the servoJ received
        since the last cycle, if any, is executed from now on, so a command computed from
        package k moves the arm from package k + 1's cycle, as on a UR."""
        with self.lock:
            pending, self._servoj_pending = self._servoj_pending, None
            if pending is not None and self.running():
                self.arm.command_servoj(*pending)
            self.cycle_timing.count(self.servoj_count)

    def tick(self, dt: float) -> None:
        """Advance the arm and the faults by one emulator tick."""
        with self.lock:
            self._announce_faults()
            self._apply_latched_faults()
            now = self._clock()
            if (
                self._watchdog_period is not None
                and self.runtime_state == RUNTIME_PLAYING
                and now - self._last_input_at > self._watchdog_period
            ):
                self._watchdog_period = None
                self.stop_program("RTDE watchdog expired (no input package in time)")
            self.arm.step(dt)
            self._arm_time_s += dt
            if self._move_target is not None:
                error = np.max(np.abs(self.arm.q() - self._move_target))
                if error < 1e-3 and np.max(np.abs(self.arm.qd())) < 1e-2:
                    self._move_target = None
                    self._set_reply(REPLY_DONE)

    def _announce_faults(self) -> None:
        # One line per fault when it first becomes active, so that a log tells what happened
        # before the fault (a test tells a busy machine's stop from the fault's) and after.
        script_time = self.script_time()
        for index, fault in enumerate(self.faults):
            if index not in self._announced and fault.active(script_time):
                self._announced.add(index)
                self._log(f"fault {fault.kind} from script time {script_time:.3f} s")

    def _apply_latched_faults(self) -> None:
        script_time = self.script_time()
        for index, fault in enumerate(self.faults):
            if fault.kind not in LATCHED_FAULTS or index in self._latched_seen:
                continue
            if not fault.active(script_time):
                continue
            self._latched_seen.add(index)
            if fault.kind == "protective_stop":
                self.protective_stop = True
                self.runtime_state = RUNTIME_PAUSED
                self.arm.servo_stop(10.0)
            else:
                self.stop_program("fault program_stopped")

    # ---------------------------------------------------------------- RTDE output

    def tcp_wrench(self) -> np.ndarray:
        """`actual_TCP_force` (after zeroFtSensor and with F/T faults applied)."""
        with self.lock:
            wrench = np.asarray(self.arm.tcp_force(), dtype=float) - self._ft_offset
            active = self.active()
        if "ft_nan" in active:
            return np.full(6, np.nan)
        if "ft_spike" in active:
            return wrench + SPIKE_WRENCH
        return wrench

    def output_values(self, names: Sequence[str], timestamp: float | None = None) -> list[object]:
        """Values of an output recipe, in recipe order (`timestamp` overrides the clock)."""
        with self.lock:
            q = self.arm.q()
            values = [self._output(name, q) for name in names]
        if timestamp is not None and "timestamp" in names:
            values[list(names).index("timestamp")] = timestamp
        return values

    def _speed_now(self) -> np.ndarray:
        if self._arm_time_s > self._speed_at:
            pose = self.arm.tcp_pose()
            self._tcp_speed = (pose - self._speed_pose) / (self._arm_time_s - self._speed_at)
            self._speed_pose, self._speed_at = pose, self._arm_time_s
        return self._tcp_speed

    def _output(self, name: str, q: np.ndarray) -> object:
        if name == "timestamp":
            return self.now()
        if name in ("actual_q", "target_q"):
            return tuple(q)
        if name in ("actual_qd", "target_qd"):
            return tuple(self.arm.qd())
        if name in ("actual_TCP_pose", "target_TCP_pose"):
            return tuple(self.arm.tcp_pose())
        if name in ("actual_TCP_speed", "target_TCP_speed"):
            return tuple(self._speed_now())
        if name == "actual_TCP_force":
            return tuple(self.tcp_wrench())
        if name == "runtime_state":
            return self.runtime_state
        if name == "safety_status_bits":
            return SAFETY_PROTECTIVE_STOP_BIT if self.protective_stop else SAFETY_NORMAL_BIT
        if name == "safety_mode" or name == "safety_status":
            return SAFETY_MODE_PROTECTIVE_STOP if self.protective_stop else SAFETY_MODE_NORMAL
        if name == "robot_status_bits":
            running = self.runtime_state == RUNTIME_PLAYING and not self.protective_stop
            return ROBOT_POWER_ON_BIT | (ROBOT_PROGRAM_RUNNING_BIT if running else 0)
        if name == "robot_mode":
            return ROBOT_MODE_RUNNING
        if name == "joint_mode":
            return (JOINT_MODE_RUNNING,) * 6
        if name in ("speed_scaling", "target_speed_fraction"):
            return 1.0
        if name in self.outputs:
            return self.outputs[name]
        if name in self.inputs:
            return self.inputs[name]
        rtde_type = output_type(name)
        return zero_value(rtde_type) if rtde_type else 0

    # ---------------------------------------------------------------- measurements

    def status(self) -> ControllerStatus:
        """Snapshot of the runtime/safety state and of the commands seen so far."""
        with self.lock:
            safety = SAFETY_PROTECTIVE_STOP_BIT if self.protective_stop else SAFETY_NORMAL_BIT
            return ControllerStatus(
                self.runtime_state, safety, self.script_time(), dict(self.command_counts)
            )

    def servoj_periods(self) -> np.ndarray:
        """Intervals between received servoJ packages (s), for jitter measurements."""
        with self.lock:
            return np.diff(np.asarray(self._servoj_times))

    def jitter_delay(self) -> float:
        """Extra delay of one data package while `latency_jitter` is active."""
        with self.lock:
            return (
                self._rng.uniform(0.0, JITTER_MAX_S) if "latency_jitter" in self.active() else 0.0
            )
