"""Slow joint moves between episodes, streamed as servoJ on the open connection, watched by the
controller's fault checks and by the F/T sensor for contact."""

import math
import time
from dataclasses import dataclass

import numpy as np

from station.hardware.connection import RobotConnection
from station.hardware.pacing import Pacer, servoj_speed
from station.hardware.rtde_status import controller_fault
from station.hardware.wrench import WrenchCompensation
from systems.reference import min_jerk


@dataclass
class MoveConfig:
    """A slow joint move streamed as servoJ (`stream_move`): rad, rad/s, s, N, N·m.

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
    cannot learn. At rest is well below the errors the learned trials reach (micrometres at
    the tool); an arm whose readings never get there waits out the timeout."""

    max_joint_speed: float = 0.25  # peak speed of the minimum-jerk move, every joint
    min_duration_s: float = 0.2
    settle_tolerance_rad: float = 1e-3
    settle_speed_rad_s: float = 1e-2
    settle_timeout_s: float = 2.0
    rest_tolerance_rad: float = 1e-6
    rest_speed_rad_s: float = 1e-5
    rest_timeout_s: float = 0.5
    max_force_change_N: float = 10.0
    max_torque_change_Nm: float = 1.0


@dataclass
class MoveResult:
    """What one move did."""

    ok: bool
    duration_s: float
    distance_rad: float  # largest joint distance at the move's start
    error_rad: float  # largest joint error at its end
    why: str = ""


class _ContactWatch:
    """The compensated F/T wrench during a move, against the move's start (MoveConfig)."""

    def __init__(self, link: RobotConnection, wrench: WrenchCompensation, move: MoveConfig):
        self._link, self._wrench, self._move = link, wrench, move
        self.start, self.why = self.now()
        if self.why:
            self.why = f"{self.why} at the move's start"
        # The least force and torque magnitude seen in this move (the tared rule).
        self._least = [float(np.linalg.norm(self.start[:3])), float(np.linalg.norm(self.start[3:]))]

    def now(self) -> tuple[np.ndarray, str]:
        """The compensated F/T wrench now (sensor frame), or NaN and why it cannot be trusted."""
        sample = self._link.ft.latest()  # type: ignore[union-attr]
        if not sample.valid:
            return np.full(6, np.nan), f"F/T {sample.reason}"
        receive = self._link.receive
        pose = receive.getActualTCPPose() if self._wrench.needs_pose else None  # type: ignore[union-attr]
        return self._wrench.compensated(sample, pose), ""

    def contact(self) -> str:
        """'' while the move touches nothing, else the collision or the blind sensor."""
        wrench, why = self.now()
        if why:
            return f"{why} during the move"
        move = self._move
        if self._wrench.is_tared:
            # Tared out of contact: the reading is the contact load itself. A move may leave a
            # contact (after a trial that ends holding a switch in) but not make one: the load
            # may fall, not rise above the least it has been in this move.
            magnitudes = (float(np.linalg.norm(wrench[:3])), float(np.linalg.norm(wrench[3:])))
            self._least = [min(a, b) for a, b in zip(self._least, magnitudes, strict=True)]
            force, torque = (m - low for m, low in zip(magnitudes, self._least, strict=True))
        else:
            # Not tared yet: an unknown offset, so the change from the move's start.
            force = float(np.linalg.norm(wrench[:3] - self.start[:3]))
            torque = float(np.linalg.norm(wrench[3:] - self.start[3:]))
        if force > move.max_force_change_N or torque > move.max_torque_change_Nm:
            return (
                f"contact: the F/T force changed by {force:.1f} N and the torque by {torque:.2f} "
                f"N·m (limits {move.max_force_change_N:g}, {move.max_torque_change_Nm:g}); is the "
                "switch box where the scenario's switch_box puts it?"
            )
        return ""


def stream_move(
    link: RobotConnection,
    pacer: Pacer,
    wrench: WrenchCompensation,
    target: np.ndarray,
    move: MoveConfig,
) -> MoveResult:
    """Stream a minimum-jerk servoJ move from the measured joints to `target` (robot joints),
    then hold until settled and at rest. Only between episodes (no tick runs); the idle keeper
    waits on the I/O lock meanwhile. A controller fault, a refused servoJ, or contact or a blind
    sensor runs the stop sequence (never resumes)."""
    config = link.config
    dt = config.control_period_s
    started = time.perf_counter()
    with link.io_lock:
        control, receive = link.control, link.receive
        if control is None or receive is None or link.stopped:
            return MoveResult(False, 0.0, math.nan, math.nan, "not connected")
        q0 = np.asarray(receive.getActualQ(), dtype=float)  # type: ignore[attr-defined]
        qd0 = np.asarray(receive.getActualQd(), dtype=float)  # type: ignore[attr-defined]
        link.last_joints = (q0, qd0)
        delta = target - q0
        distance = float(np.max(np.abs(delta)))
        # Minimum jerk peaks at 1.875 x the mean speed.
        duration = max(move.min_duration_s, 1.875 * distance / move.max_joint_speed)
        n_move = int(math.ceil(duration / dt))
        n_settle = n_move + int(math.ceil(move.settle_timeout_s / dt))
        n_rest = int(math.ceil(move.rest_timeout_s / dt))
        settled_at: int | None = None
        error = math.nan
        watch = _ContactWatch(link, wrench, move)
        why = watch.why
        t_cycle = None
        lock_step = config.emulator_lock_step
        stamp = receive.getTimestamp()  # type: ignore[attr-defined]
        for k in range(1, n_settle + n_rest + 1):
            if why:
                break
            if lock_step:
                # Each servoJ on its package: the emulator holds the next one for it.
                stamp = pacer.next_package(receive, stamp)
            elif t_cycle is not None:
                control.waitPeriod(t_cycle)  # type: ignore[attr-defined]
            if not lock_step:
                t_cycle = control.initPeriod()  # type: ignore[attr-defined]
            why = controller_fault(receive, control) or watch.contact()
            if why:
                break
            command = q0 + delta * float(min_jerk(np.asarray(k / n_move))[0])
            sent = control.servoJ(  # type: ignore[attr-defined]
                command.tolist(), servoj_speed(config, stamp), 0.0, dt,
                config.servoj_lookahead_s, config.servoj_gain,
            )  # fmt: skip
            if not sent:
                why = "servoJ refused"
                break
            q = np.asarray(receive.getActualQ(), dtype=float)  # type: ignore[attr-defined]
            qd = np.asarray(receive.getActualQd(), dtype=float)  # type: ignore[attr-defined]
            link.last_joints = (q, qd)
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
            link.stop(f"move: {why}")
        link.touch()
    return MoveResult(not why, time.perf_counter() - started, distance, error, why)
