"""The emulated arm behind the loopback UR controller, and a simple kinematic one.

`EmulatedArm` is the plug-in point: the emulator's physics thread calls `step(dt)` at its tick
rate and forwards the decoded register commands; RTDE data packages are filled from `q()`,
`qd()`, `tcp_pose()` and `tcp_force()`. The station's MultibodyPlant-backed arm is meant to
implement the same protocol. All calls come from the emulator, under one lock, so an
implementation need not be thread-safe itself.

`KinematicArm` is a first-order joint servo tracking the last servoJ target with a velocity
limit, plus the UR5 DH forward kinematics for the TCP pose; it has no dynamics and no contact.
"""

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from systems.ur5_kinematics import (
    axis_angle_to_rotation,
    pose_from_transform,
    ur5_forward_kinematics,
)


@runtime_checkable
class EmulatedArm(Protocol):
    """What the emulator needs from an arm model. Units: rad, rad/s, m, N, N·m, s.

    - `step(dt)`: advance the model by `dt` seconds of emulated time.
    - `command_servoj(q, time, lookahead, gain)`: a new servoJ target (UR semantics: reach `q`
      in `time` seconds; `lookahead` 0.03-0.2 s and `gain` 100-2000 shape the UR's servo and may
      be ignored by a model).
    - `servo_stop(decel)`: stop servoing and decelerate joints at `decel` rad/s² to rest.
    - `q()`, `qd()`: joint positions and velocities, shape (6,).
    - `tcp_pose()`: [x, y, z, rx, ry, rz] of the TCP in the base frame (axis-angle), as RTDE.
    - `tcp_force()`: wrench at the TCP in the base frame, [Fx, Fy, Fz, Tx, Ty, Tz], as
      `actual_TCP_force`; also feeds the emulated F/T sensor.
    """

    def step(self, dt: float) -> None: ...

    def command_servoj(
        self, q: Sequence[float], time: float, lookahead: float, gain: float
    ) -> None: ...

    def servo_stop(self, decel: float) -> None: ...

    def q(self) -> np.ndarray: ...

    def qd(self) -> np.ndarray: ...

    def tcp_pose(self) -> np.ndarray: ...

    def tcp_force(self) -> np.ndarray: ...


# A comfortable home pose (elbow up, tool pointing down).
UR5_HOME_Q = (0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0)


def base_wrench_to_tcp_frame(tcp_pose: Sequence[float], wrench_B: Sequence[float]) -> np.ndarray:
    """Re-express a TCP wrench given in base axes (as `actual_TCP_force`) in the TCP's axes,
    which is how a wrist F/T sensor aligned with the flange reports it."""
    rotation = axis_angle_to_rotation(np.asarray(tcp_pose, dtype=float)[3:6])
    wrench = np.asarray(wrench_B, dtype=float)
    return np.concatenate([rotation.T @ wrench[:3], rotation.T @ wrench[3:]])


def servo_velocity(
    q: np.ndarray, target: np.ndarray, time_constant: float, max_speed: float
) -> np.ndarray:
    """First-order servo law: approach the target with the given time constant, speed-limited."""
    return np.clip((target - q) / time_constant, -max_speed, max_speed)


def decelerate(qd: np.ndarray, decel: float, dt: float) -> np.ndarray:
    """Reduce every joint speed towards zero by at most `decel * dt`."""
    return np.sign(qd) * np.maximum(np.abs(qd) - decel * dt, 0.0)


@dataclass
class KinematicArmConfig:
    """Parameters of `KinematicArm`."""

    initial_q: list[float] = field(default_factory=lambda: list(UR5_HOME_Q))
    # The servo reaches ~63 % of a step in this time; UR's servoJ with lookahead 0.1 is similar.
    time_constant: float = 0.02
    max_joint_speed: float = 3.14
    tcp_offset_z: float = 0.0


class KinematicArm:
    """First-order joint servo on the last servoJ target, UR5 DH kinematics, optional wrench.

    `wrench_fn(arm)` (optional) returns the TCP wrench in the base frame, e.g. a virtual spring
    for tests; without it the arm is in free space and `tcp_force()` is zero.
    """

    def __init__(
        self,
        config: KinematicArmConfig | None = None,
        wrench_fn: "Callable[[KinematicArm], Sequence[float]] | None" = None,
    ) -> None:
        self.config = config or KinematicArmConfig()
        self._q = np.asarray(self.config.initial_q, dtype=float).copy()
        self._qd = np.zeros(6)
        self._target: np.ndarray | None = None
        self._stop_decel: float | None = None
        self._wrench_fn = wrench_fn

    def step(self, dt: float) -> None:
        cfg = self.config
        if self._stop_decel is not None:
            self._qd = decelerate(self._qd, self._stop_decel, dt)
        elif self._target is not None:
            self._qd = servo_velocity(self._q, self._target, cfg.time_constant, cfg.max_joint_speed)
        else:
            self._qd = np.zeros(6)
        self._q = self._q + self._qd * dt

    def command_servoj(
        self, q: Sequence[float], time: float, lookahead: float, gain: float
    ) -> None:
        target = np.asarray(q, dtype=float)
        if target.shape != (6,) or not np.all(np.isfinite(target)):
            return  # The UR script would raise on such a target; the model just ignores it.
        self._target = target
        self._stop_decel = None

    def servo_stop(self, decel: float) -> None:
        self._target = None
        self._stop_decel = max(float(decel), 1e-3)

    def q(self) -> np.ndarray:
        return self._q.copy()

    def qd(self) -> np.ndarray:
        return self._qd.copy()

    def tcp_pose(self) -> np.ndarray:
        return pose_from_transform(ur5_forward_kinematics(self._q, self.config.tcp_offset_z))

    def tcp_force(self) -> np.ndarray:
        if self._wrench_fn is None:
            return np.zeros(6)
        return np.asarray(self._wrench_fn(self), dtype=float)
