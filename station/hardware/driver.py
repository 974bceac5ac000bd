"""UrRtdeDriver: the I/O cycle with the UR controller and the F/T sensor as a LeafSystem.

Its periodic update at the controller rate is the whole cycle: pace (pacing.py), read the
controller (q, q̇, TCP pose, timestamp, safety bits, runtime state, isConnected of both
interfaces), poll the F/T source, fill `station.status` (rtde_status.py), and, once the tick's
controllers have run, either send one servoJ or, on any fault or a supervisor trip, run the stop
sequence (connection.py). The servoJ feeds the controller's watchdog (it updates the watched
input register), so a tick sends no kick after it: ur_rtde does not disable Nagle's algorithm,
and a second small package right behind the first waits for the controller's delayed ACK, which
stalls the next servoJ by up to 40 ms.

Frames: the TCP pose is the controller's (base frame); the UR5 kinematics elsewhere are the
nominal DH; only per-joint offsets are calibrated (q_model = q_robot + offsets).
"""

import dataclasses
import math
import time
from collections.abc import Callable

import numpy as np
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem, State

from station.hardware import ft_drivers as ft
from station.hardware.config import HardwareConfig
from station.hardware.connection import RobotConnection
from station.hardware.homing import MoveConfig, MoveResult, stream_move
from station.hardware.pacing import STREAM_POLL_S, Pacer, servoj_acceleration, servoj_speed
from station.hardware.rtde_link import Connector, connect_ur_rtde, make_ft_for
from station.hardware.rtde_status import (
    DataDelay,
    RtdeReading,
    read_controller,
    status_from_ft,
    status_from_reading,
)
from station.hardware.tick_log import TickLog, tick_stats
from station.hardware.wrench import WrenchCompensation, request_bias
from systems import safety_supervisor as ss

#: Lock step: the longest a tick waits for the F/T samples of its cycle (s), and how many ticks'
#: sample counts give the count a cycle brings (their median).
LOCK_STEP_FT_WAIT_S = 0.02
LOCK_STEP_FT_HISTORY = 8


class UrRtdeDriver(LeafSystem):
    """The I/O cycle with the controller and the F/T sensor, one periodic update per period.

    Input ports:
        ur5.position (6, rad): the (supervised) servoJ command of this tick
        stop_request (1): > 0.5 runs the stop sequence instead of servoJ
    Output ports (from state, so loops through this system are not algebraic):
        ur5.position_measured (6, rad), ur5.velocity_estimated (6, rad/s),
        ur5.state_estimated (12), ft.wrench (6, N, N·m), station.status (8)

    The connection (`link`) lives on this object, not in the context: one driver talks to one
    robot, so use one context per driver.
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
        self._clock = clock
        self._offsets = np.asarray(config.kinematics.joint_offsets, dtype=float)
        self.link = RobotConnection(config, connector, ft_factory, clock)
        self._pacer = Pacer(config, clock)
        self._wrench_of = WrenchCompensation(config)
        self._log = TickLog()
        #: The episode the ticks belong to (its rig sets it at the episode's start): a
        #: lock-stepped emulator is told it with each servoJ (pacing.servoj_acceleration).
        self.episode: int | None = None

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
        # updates of the same instant: the controllers' updates of this tick (admittance, joint
        # path) see this tick's reading, not the previous one's. (The loggers publish at the
        # instant before its updates: they record the previous tick's, docs/lock_step.md.)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._dt, 0.0, self._tick)
        # The tick's command goes out in a publish at the next tick's instant, which the
        # Simulator runs at the end of the step, before that instant's updates: after every
        # controller update of the tick, before the next pacing wait, as a controller's loop
        # reads, computes and writes in one cycle. (At the tick's own instant it would run
        # before the controllers' updates and carry the command of the tick before.) One step
        # per tick: the supervisor and the task-axis measurement are evaluated once a tick.
        self.DeclarePeriodicPublishEvent(self._dt, 0.0, self._send)

        # What a tick leaves to its send: its status, its start on the clock and its row of
        # the tick log; None once sent (or when the tick stopped).
        self._to_send: tuple[np.ndarray, float, int] | None = None
        self._last_timestamp: float | None = None
        self._frozen_ticks = 0
        # Lock step: the F/T sample's sequence at the last read, and for how many reads since;
        # the sequence at the last tick and how far it moved on in the last ticks.
        self._ft_sequence: int | None = None
        self._ft_still_reads = 0
        self._ft_sequence_at_tick: int | None = None
        self._ft_advances: list[int] = []
        self._delay = DataDelay()
        self._last_delay_s = 0.0
        self.servoj_count = 0

    # ---------------------------------------------------------------- the connection

    @property
    def connected(self) -> bool:
        return self.link.connected

    @property
    def stopped(self) -> bool:
        return self.link.stopped

    @property
    def stop_reason(self) -> str:
        return self.link.stop_reason

    def connect(self) -> None:
        """Open the connection (RobotConnection.open) and start its episodes afresh."""
        if self.link.open():
            self._episode_start()

    def _episode_start(self) -> None:
        self._pacer.reset()
        self._last_timestamp = None
        self._frozen_ticks = 0
        self._delay.reset()

    def stop(self, reason: str, status: np.ndarray | None = None) -> None:
        """The stop sequence, once (RobotConnection.stop)."""
        self.link.stop(reason, status)

    def reconnect(self, context: Context) -> None:
        """Explicitly connect again after a stop (operator action); re-reads the state into
        `context` (this system's)."""
        if self.link.reopen():
            self._episode_start()
        reading, _sample, status, wrench = self._observe()
        self._write(context.get_mutable_discrete_state(), reading, wrench, status)

    # ---------------------------------------------------------------- the cycle

    def _observe(
        self, with_pose: bool | None = None
    ) -> tuple[RtdeReading, ft.FtSample, np.ndarray, np.ndarray]:
        """Read everything once; returns (reading, sample, status, wrench). The TCP pose is read
        only when the wrench needs it (base axes or tool weight) or `with_pose`."""
        if with_pose is None:
            with_pose = self._wrench_of.needs_pose
        link = self.link
        reading = read_controller(link.receive, link.control, with_pose)
        sample = link.ft.latest()  # type: ignore[union-attr]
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
            # Its cycle's F/T sample comes with a new package; none comes on a lost link.
            fresh = self._frozen_ticks == 0 and reading.receive_connected
            sample = self._stale_on_controller_clock(self._cycle_sample(sample, fresh))
        if not sample.valid:
            status = np.maximum(status, status_from_ft(sample))
        return reading, sample, status, self._wrench_of.compensated(sample, reading.tcp_pose)

    def _cycle_sample(self, sample: ft.FtSample, wait: bool) -> ft.FtSample:
        """Lock step: the F/T sample of this tick's cycle. The emulator sends a cycle's samples
        by UDP just before its state package, and the sensor's receiver thread may not have
        taken the last of them in when the package is read: a tick waits (at most
        LOCK_STEP_FT_WAIT_S) until the sequence has moved on by as many samples as a cycle
        brings (the median of the last ticks' counts), so that every tick reads its own cycle's
        sample, as the simulated station's controllers do, whatever the two threads' timing.
        `wait`: whether this tick read a new package on a live link (else nothing is waited
        for: the faults it shows are not to be held up)."""
        start = self._ft_sequence_at_tick
        if wait and start is not None and sample.valid and self._ft_advances:
            expected = int(np.median(self._ft_advances))
            deadline = self._clock() + LOCK_STEP_FT_WAIT_S
            while 0 <= sample.sequence - start < expected and self._clock() < deadline:
                time.sleep(STREAM_POLL_S)
                sample = self.link.ft.latest()  # type: ignore[union-attr]
        if start is not None and sample.valid:
            advances = [*self._ft_advances, sample.sequence - start]
            self._ft_advances = advances[-LOCK_STEP_FT_HISTORY:]
        self._ft_sequence_at_tick = sample.sequence if sample.valid else None
        return sample

    def _stale_on_controller_clock(self, sample: ft.FtSample) -> ft.FtSample:
        """Lock step: a sample whose sequence has not moved for the control periods of the
        source's `stale_after_s` is stale. The source judges staleness on the host's clock,
        which a lock-stepped emulator outruns on a quick machine (it steps as fast as both
        processes go): a dropout late in a trial would go unseen in that trial."""
        if not sample.valid or sample.sequence != self._ft_sequence:
            self._ft_sequence, self._ft_still_reads = sample.sequence, 0
            return sample
        self._ft_still_reads += 1
        if self._ft_still_reads > math.ceil(self.link.ft.stale_after_s / self._dt):  # type: ignore[union-attr]
            return dataclasses.replace(sample, valid=False, reason="stale")
        return sample

    def _write(self, state: DiscreteValues, reading: RtdeReading, wrench, status) -> None:
        self.link.last_joints = (reading.q, reading.qd)
        state.get_mutable_vector(self._q).SetFromVector(reading.q + self._offsets)
        state.get_mutable_vector(self._qd).SetFromVector(reading.qd)
        state.get_mutable_vector(self._wrench).SetFromVector(wrench)
        state.get_mutable_vector(self._status).SetFromVector(status)

    def _initialize(self, context: Context, state: DiscreteValues) -> None:
        self._to_send = None  # nothing of an earlier episode goes out at this one's start
        link = self.link
        if link.stopped:
            # Never resume by itself: the outputs keep the last reading and the fault flags.
            # The joints are the last ones measured even if the stop came before the first
            # tick (e.g. while homing): NaN joints would abort Drake's kinematics downstream.
            if link.last_joints is not None:
                q, qd = link.last_joints
                state.get_mutable_vector(self._q).SetFromVector(q + self._offsets)
                state.get_mutable_vector(self._qd).SetFromVector(qd)
            state.get_mutable_vector(self._status).SetFromVector(link.latched_status)
            return
        self.connect()
        with link.io_lock:
            reading, _sample, status, wrench = self._observe()
            link.touch()
        self._write(state, reading, wrench, status)
        self._pacer.reset()

    def _tick(self, context: Context, full_state: State) -> None:
        link = self.link
        link.raise_priority_for_ticks()
        if link.connected:
            self._pacer.wait(link.control, link.receive, self._last_timestamp)
        else:
            self._pacer.clear_waits()
        with link.io_lock:
            self._tick_locked(full_state.get_mutable_discrete_state())
            link.touch()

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

    def _tick_locked(self, state: DiscreteValues) -> None:
        link = self.link
        if not link.connected:
            state.get_mutable_vector(self._status).SetFromVector(link.latched_status)
            return
        started = self._clock()
        reading, sample, status, wrench = self._observe()
        observed = self._clock() - started
        if (status > 0.5).any():
            self.stop("station.status: " + self._status_reason(status), status)
        # The stop tick reports what was observed; the ticks after it add PROGRAM_NOT_RUNNING
        # (the latched status), after the supervisor has latched the cause alone.
        self._write(state, reading, wrench, status)
        row = self._log.record(reading, sample, status, self._clock() - started, observed,
                               started, self._pacer)  # fmt: skip
        self._to_send = None if link.stopped else (status, started, row)

    def _send(self, context: Context) -> None:
        """The command of the last tick's controllers, or the stop: the supervisor's trip, a
        non-finite command, or the link found lost by the servoJ (a publish changes no state:
        the stop latches the flag, which station.status shows from the next tick on). The tick
        log's row of the tick records whether it was sent, and its compute time from the
        tick's start to the servoJ's return."""
        pending, self._to_send = self._to_send, None
        if pending is None:
            return
        status, started, row = pending
        link = self.link
        with link.io_lock:
            control = link.control
            if not link.connected:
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
                        command.tolist(), servoj_speed(cfg, self._last_timestamp),
                        servoj_acceleration(cfg, self.episode), self._dt,
                        cfg.servoj_lookahead_s, cfg.servoj_gain,
                    )  # fmt: skip
                except RuntimeError as error:
                    # ur_rtde raises ("End of file", "Broken pipe") when the link drops between
                    # this tick's read and its command: that is a link loss, seen this tick.
                    status = status.copy()
                    status[ss.LINK_LOST] = 1.0
                    self.stop(f"station.status: link lost ({error})", status)
                else:
                    self.servoj_count += 1
                    sent = True
            self._log.sent(row, sent, self._clock() - started, status)
            link.touch()

    def _calc_state(self, context: Context, output: BasicVector) -> None:
        q = context.get_discrete_state(self._q).get_value()
        qd = context.get_discrete_state(self._qd).get_value()
        output.SetFromVector(np.concatenate([q, qd]))

    # ---------------------------------------------------------------- between episodes

    def measured_positions(self) -> np.ndarray:
        """getActualQ now, as model joints (calibration offsets applied); NaN if not connected.
        For use between episodes (a tick's reading is the `ur5.position_measured` output)."""
        with self.link.io_lock:
            if not self.link.connected:
                return np.full(6, np.nan)
            q = np.asarray(self.link.receive.getActualQ(), dtype=float)  # type: ignore[union-attr]
        return q + self._offsets

    def move_to(self, q_model: np.ndarray, move: MoveConfig | None = None) -> MoveResult:
        """A minimum-jerk servoJ move to `q_model` (model joints: the calibration offsets are
        removed as for every command), then hold until settled (homing.stream_move)."""
        target = np.asarray(q_model, dtype=float) - self._offsets
        return stream_move(self.link, self._pacer, self._wrench_of, target, move or MoveConfig())

    def bias_ft(self, context: Context, in_contact: bool = False) -> tuple[bool, str]:
        """Tare the sensor if the arm is stationary and out of contact (wrench.bias_allowed);
        later compensation then removes only the change of the tool weight's wrench and the
        mean reading just after the tare (WrenchCompensation.average_tare)."""
        link = self.link
        if not link.connected:
            return False, "not connected"
        # Under the I/O lock, as every ur_rtde call: with an RTDE TCP force source the bias is
        # zeroFtSensor, which waits for the controller's reply, and a watchdog kick from the
        # idle keeper in the meantime would interleave two commands in ur_rtde's registers.
        with link.io_lock:
            reading, before, _status, wrench = self._observe(with_pose=True)
            ok, why = request_bias(link.ft, reading.qd, wrench, in_contact)  # type: ignore[arg-type]
            link.touch()
        if ok:
            self._wrench_of.tared(reading.tcp_pose)
            self._wrench_of.average_tare(
                link.ft.latest,
                reading.tcp_pose,
                before.sequence,
                self._clock,  # type: ignore[union-attr]
            )
        return ok, why

    # ---------------------------------------------------------------- measurements

    def tick_log(self, since: int = 0) -> dict[str, np.ndarray]:
        """Per-tick records from tick number `since` on (at most the newest TICK_LOG_ROWS), by
        column name (tick_log.py)."""
        return self._log.columns(since)

    @property
    def ticks_recorded(self) -> int:
        """Ticks run so far: where the next tick's record will be (`tick_log(since=...)`)."""
        return self._log.count

    def tick_stats(self) -> dict[str, float]:
        """Per-tick figures, p50/p99/max, in seconds (tick_log.tick_stats)."""
        return tick_stats(self.tick_log(), self._dt)
