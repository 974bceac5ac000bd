"""From a raw F/T sample to the environment's wrench on the tool, in the sensor frame.

The sample may be in the robot base's axes (the UR's actual_TCP_force) or the sensor's; a tool
weight is compensated for the wrist's turn since the tare; a tare is allowed only while the arm
stands still out of contact (`bias_allowed`), and after it the mean of fresh readings is
subtracted too (`average_tare`). Gravity is -z of the robot base (an upright base).
"""

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from pydrake.math import RollPitchYaw

from station.hardware import ft_drivers as ft
from station.hardware.config import HardwareConfig
from systems.ur5_kinematics import axis_angle_to_rotation

#: After a tare the driver averages TARE_SAMPLES fresh readings (those from TARE_SETTLE_S after
#: the request on: the device's bias takes effect over its link; at most TARE_TIMEOUT_S) and
#: subtracts that mean from then on: a device that tares on one noisy sample leaves each trial a
#: constant offset of the noise's σ, different every trial, which no learner can learn away
#: (σ/√n averaged). Counted in samples, not seconds: a stream may pause (a lock-stepped
#: emulator holds its next package for a while after a move's last servoJ).
TARE_SETTLE_S = 0.02
TARE_SAMPLES = 32
TARE_TIMEOUT_S = 1.0


STANDARD_GRAVITY_W = (0.0, 0.0, -9.81)


def tool_gravity_wrench(
    mass: float,
    com_S: Sequence[float],
    R_WS: np.ndarray,
    gravity_W: Sequence[float] = STANDARD_GRAVITY_W,
) -> np.ndarray:
    """Wrench the tool's weight puts on the sensor, in the sensor frame, about its origin.

    The sensor carries the tool, so in static equilibrium it reads the tool's weight
    F = R_SW m g, applied at the tool's centre of mass: torque c × F.
    """
    force_S = np.asarray(R_WS, dtype=float).T @ (mass * np.asarray(gravity_W, dtype=float))
    torque_S = np.cross(np.asarray(com_S, dtype=float), force_S)
    return np.concatenate([force_S, torque_S])


def compensate_tool_weight(
    wrench_S: Sequence[float],
    mass: float,
    com_S: Sequence[float],
    R_WS: np.ndarray,
    R_WS_at_bias: np.ndarray | None = None,
    gravity_W: Sequence[float] = STANDARD_GRAVITY_W,
) -> np.ndarray:
    """Environment wrench on the tool (sensor frame, about the sensor origin).

    The reading is the environment's wrench plus the tool's weight; if the sensor was biased
    at orientation `R_WS_at_bias`, the weight at that orientation was already subtracted, so only
    the change of the weight's wrench since then is removed.
    """
    gravity_now = tool_gravity_wrench(mass, com_S, R_WS, gravity_W)
    if R_WS_at_bias is not None:
        gravity_now = gravity_now - tool_gravity_wrench(mass, com_S, R_WS_at_bias, gravity_W)
    return np.asarray(wrench_S, dtype=float) - gravity_now


@dataclass
class BiasGateConfig:
    """Thresholds for 'stationary and out of contact' before a bias is allowed."""

    max_joint_speed: float = 0.01  # rad/s, every joint
    max_tcp_speed: float = 0.002  # m/s
    # On the tool-weight-compensated wrench: beyond these, something touches the tool.
    max_force: float = 2.0  # N
    max_torque: float = 0.2  # N·m


def bias_allowed(
    qd: Sequence[float],
    compensated_wrench: Sequence[float],
    in_contact: bool = False,
    tcp_speed: float = 0.0,
    config: BiasGateConfig | None = None,
) -> tuple[bool, str]:
    """May the sensor be biased now? Only when stationary and out of contact.

    Biasing in contact would hide the contact force for the rest of the run, and biasing while
    moving would fold inertial loads into the offset.
    """
    cfg = config or BiasGateConfig()
    qd_arr = np.asarray(qd, dtype=float)
    wrench = np.asarray(compensated_wrench, dtype=float)
    if not (np.all(np.isfinite(qd_arr)) and np.all(np.isfinite(wrench))):
        return False, "non-finite state"
    if in_contact:
        return False, "in contact"
    if np.max(np.abs(qd_arr), initial=0.0) > cfg.max_joint_speed or tcp_speed > cfg.max_tcp_speed:
        return False, "moving"
    if np.linalg.norm(wrench[:3]) > cfg.max_force or np.linalg.norm(wrench[3:]) > cfg.max_torque:
        return False, "load on the tool (contact?)"
    return True, ""


def request_bias(
    source: ft.FtSource,
    qd: Sequence[float],
    compensated_wrench: Sequence[float],
    in_contact: bool = False,
    tcp_speed: float = 0.0,
    config: BiasGateConfig | None = None,
) -> tuple[bool, str]:
    """Bias `source` only if `bias_allowed`; returns (biased, reason when refused)."""
    ok, why = bias_allowed(qd, compensated_wrench, in_contact, tcp_speed, config)
    if not ok:
        return False, why
    if not source.bias():
        return False, "bias command failed"
    return True, ""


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
    return compensate_tool_weight(wrench, tool.mass, tool.com, R_BS, R_BS_at_bias)


class WrenchCompensation:
    """One sensor's axes, tool and tare: `compensated` turns its samples into the environment's
    wrench. `tared` records a tare (the sensor's orientation then, for the tool weight);
    `average_tare` then measures what the device's tare left."""

    def __init__(self, config: HardwareConfig) -> None:
        self._R_TS = RollPitchYaw(config.tool.sensor_rpy_in_tcp).ToRotationMatrix().matrix()
        self._tool = ToolLoad(config.tool.mass, np.asarray(config.tool.com, dtype=float))
        self._base_axes = isinstance(config.ft_source, ft.RtdeTcpForceConfig)
        #: The wrench needs the TCP orientation only in base axes or with a tool weight.
        self.needs_pose = self._base_axes or self._tool.mass != 0.0
        self._R_BS_at_bias: np.ndarray | None = None
        self._residual = np.zeros(6)  # the mean reading after the last tare

    @property
    def is_tared(self) -> bool:
        return self._R_BS_at_bias is not None

    def compensated(self, sample: ft.FtSample, tcp_pose: np.ndarray | None) -> np.ndarray:
        """`environment_wrench` of a sample, less the tare's residual; the TCP pose ([x, y, z,
        rx, ry, rz]) is needed only when `needs_pose`."""
        R_BT = axis_angle_to_rotation(np.asarray(tcp_pose)[3:]) if self.needs_pose else None
        wrench = environment_wrench(
            sample,
            self._base_axes,
            R_BT,  # type: ignore[arg-type]
            self._R_TS,
            self._tool,
            self._R_BS_at_bias,
        )
        return wrench - self._residual

    def tared(self, tcp_pose: np.ndarray) -> None:
        """The device has been tared with the tool at `tcp_pose`: its residual is unknown."""
        self._R_BS_at_bias = axis_angle_to_rotation(tcp_pose[3:]) @ self._R_TS
        self._residual = np.zeros(6)

    def average_tare(
        self,
        latest: Callable[[], ft.FtSample],
        tcp_pose: np.ndarray,
        sequence_before: int,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        """Subtract from now on the mean compensated wrench of TARE_SAMPLES fresh samples after
        a tare (not the one read before it, `sequence_before`; the arm stands still at
        `tcp_pose`); nothing if none came (the staleness checks then stop)."""
        time.sleep(TARE_SETTLE_S)
        wrenches, last = [], sequence_before
        deadline = clock() + TARE_TIMEOUT_S
        while len(wrenches) < TARE_SAMPLES and clock() < deadline:
            sample = latest()
            if sample.valid and sample.sequence != last:
                last = sample.sequence
                wrenches.append(self.compensated(sample, tcp_pose))
            time.sleep(0.001)
        if wrenches:
            self._residual = np.mean(wrenches, axis=0)
