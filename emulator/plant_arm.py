"""The station's MultibodyPlant as the arm of the loopback UR controller emulator.

`PlantArm` implements the emulator's `EmulatedArm` protocol (emulator/arm.py) on the
simulated station of a scenario (`build_sim_station`, with its own Simulator), so that servoJ
packages sent by ur_rtde move the simulated UR5 and the switch box reacts: the hardware path
(ur_rtde + HardwareInterface) can then run the same learning loop as the simulated rig.

- `command_servoj(q, ...)` fixes the station's `ur5.position` input; the value is held until
  the next one (the station's servo smoothing plays servoJ's lookahead; time/gain are ignored).
- `servo_stop(decel)` holds the measured position as the target (the PD servo brings the arm
  to rest; the deceleration is not modelled).
- `step(dt)` advances the station's Simulator by dt and caches what the RTDE stream and the F/T
  server read (they read every 2 ms, the cache keeps those reads free of Drake calls).
- `q()`, `qd()`: `ur5.position_measured`, `ur5.velocity_estimated`.
- `tcp_pose()`: tool0 (the flange, i.e. a UR TCP without offset) in the base frame as
  [x, y, z, rx, ry, rz]; the station's world is the UR5 base frame.
- `sensor_wrench()`: the station's `ft.wrench` unchanged: the environment's wrench on the tool in
  the tool's `ft_frame` (N, N·m, tool weight compensated). Pass it to `UrEmulator(wrench_fn=...)`:
  the emulated OptoForce then reports exactly what the hardware interface passes on as
  `ft.wrench` with `tool.mass = 0` and `tool.sensor_rpy_in_tcp = 0` (a sample in the sensor's
  own axes is not rotated, see wrench.environment_wrench), which is the frame the task-axis
  adapter reads (`ft_frame` of the controller plant).
- `tcp_force()`: the same wrench as `actual_TCP_force`: base axes, moment about tool0's origin.

The station's sensor noise is drawn once (iteration 0), and again at each trial's start that a
lock-stepped client names (`start_trial`: that trial's draw, as the simulated station's); between
such trials there is none (`end_trial`). Its switch state is tracked for the emulator's summary
(`switch_summary`). Not thread-safe: the emulator calls it under its lock.
"""

import math
from collections.abc import Sequence

import numpy as np
from pydrake.systems.analysis import Simulator

from station.scenario import Scenario
from station.sim_station import build_sim_station
from systems.switch_laws import SWITCH_STATE_NAMES
from systems.ur5_kinematics import pose_from_transform


class PlantArm:
    """An `EmulatedArm` backed by the simulated station of `scenario` (starts at the task's
    start pose, at rest, switches at rest)."""

    def __init__(self, scenario: Scenario) -> None:
        self.station = build_sim_station(scenario)
        diagram = self.station.diagram
        self.simulator = Simulator(diagram)
        self._root = self.simulator.get_mutable_context()
        self.station.reset(self._root, 0)
        self._command = diagram.GetInputPort("ur5.position")
        self._command.FixValue(self._root, self.station.q_start)
        self.simulator.Initialize()
        plant = self.station.plant
        self._plant = plant
        self._plant_context = plant.GetMyContextFromRoot(self._root)
        self._tool0 = plant.GetFrameByName("tool0", self.station.ur5)
        self._ft_frame = plant.GetFrameByName("ft_frame", self.station.tool)
        self._ports = {
            name: diagram.GetOutputPort(name)
            for name in (
                "ur5.position_measured",
                "ur5.velocity_estimated",
                "ft.wrench",
                "switch_state",
                "switch_positions",
            )
        }
        self.steps = 0
        self.servoj_count = 0
        n = len(SWITCH_STATE_NAMES)
        self._switch_was = np.zeros(n)
        self.switch_activations = np.zeros(n, dtype=int)  # rising edges of each state entry
        self.switch_deactivations = np.zeros(n, dtype=int)  # and falling ones (a release)
        self.max_switch_travel = np.zeros(len(self._ports["switch_positions"].Eval(self._root)))
        self._tcp_cache: tuple[np.ndarray, np.ndarray] | None = None
        self._refresh()

    # ---------------------------------------------------------------- EmulatedArm

    def step(self, dt: float) -> None:
        # To a whole multiple of dt, computed as a product as Drake computes its periodic
        # events' times: a sum of steps drifts by rounding, and a plant update due at the
        # target instant would run in some steps (the state one plant step newer) and not in
        # others (AdvanceTo leaves the updates at its end pending), unlike the station's rig.
        self.simulator.AdvanceTo(round((self._root.get_time() + dt) / dt) * dt)
        self.steps += 1
        self._refresh()

    def command_servoj(
        self, q: Sequence[float], time: float, lookahead: float, gain: float
    ) -> None:
        target = np.asarray(q, dtype=float)
        if target.shape != (6,) or not np.all(np.isfinite(target)):
            return  # the UR script would raise; the model ignores it (as KinematicArm does)
        self._command.FixValue(self._root, target)
        self.servoj_count += 1

    def servo_stop(self, decel: float) -> None:
        self._command.FixValue(self._root, self._q.copy())

    def start_trial(self, iteration: int, elapsed_s: float) -> None:
        """Trial `iteration` began `elapsed_s` ago (the package its first tick read): from now
        on the sensor's noise is the one the simulated station draws for that trial, sample by
        sample from the trial's start. The samples already taken keep theirs: those at the
        trial's start and after it, before now (the one due now is still to come)."""
        sensor = self.station.sensor
        taken = math.ceil(elapsed_s / self.station.scenario.ft_sensor.sample_period_s - 1e-6)
        sensor.restart_noise(sensor.GetMyMutableContextFromRoot(self._root), iteration, taken)

    def end_trial(self) -> None:
        """Between a lock-stepped client's trials (and before its first) the sensor reads no
        noise: what the client's tare averages then is the physics' alone, the same in every
        run, as the simulated station, which has no tare, has no offset."""
        sensor = self.station.sensor
        sensor.quiet(sensor.GetMyMutableContextFromRoot(self._root))

    def q(self) -> np.ndarray:
        return self._q.copy()

    def qd(self) -> np.ndarray:
        return self._qd.copy()

    def tcp_pose(self) -> np.ndarray:
        return self._tcp()[0].copy()

    def tcp_force(self) -> np.ndarray:
        return self._tcp()[1].copy()

    # ---------------------------------------------------------------- extras

    def reset_switches(self, task: str = "") -> None:
        """What the operator does on a real box between trials (SWITCH_RESETS of
        station/hardware/operator.py): every switch back to the start state of `task` (default:
        the scenario's), at rest with the e-stop released, or latched for reset_estop. Only with
        the tool off the box: a switch set back into the tool would start in contact."""
        self.station.reset_switch_box(self._root, task)
        self._refresh()

    def sensor_wrench(self) -> np.ndarray:
        """The emulated F/T sensor's reading: the station's `ft.wrench` (ft_frame axes)."""
        return self._wrench.copy()

    @property
    def time_s(self) -> float:
        return self._root.get_time()

    def switch_summary(self) -> str:
        """One line: simulated time, servoJ targets, activations, deactivations and max travel
        per switch."""

        def counts(edges: np.ndarray) -> str:
            return ", ".join(
                f"{name} x{count}" for name, count in zip(SWITCH_STATE_NAMES, edges, strict=True)
            )

        travel = ", ".join(f"{1e3 * v:.2f}" for v in self.max_switch_travel)
        return (
            f"plant arm: simulated {self.time_s:.3f} s, servoJ targets {self.servoj_count}, "
            f"switch activations [{counts(self.switch_activations)}], deactivations "
            f"[{counts(self.switch_deactivations)}], max switch travel [{travel}] (mm|mrad)"
        )

    def _tcp(self) -> tuple[np.ndarray, np.ndarray]:
        """The TCP pose [x, y, z, rx, ry, rz] and the TCP force (world axes, moment about
        tool0), computed when first asked for after a step: only the RTDE packages read them, a
        cycle's last physics tick."""
        if self._tcp_cache is None:
            X_W_tcp = self._tool0.CalcPoseInWorld(self._plant_context)
            X_W_ft = self._ft_frame.CalcPoseInWorld(self._plant_context)
            R = X_W_ft.rotation().matrix()
            force_W = R @ self._wrench[:3]
            # Moment about tool0's origin: shift the sensor's moment by the lever arm ft → tool0.
            lever = X_W_ft.translation() - X_W_tcp.translation()
            torque_W = R @ self._wrench[3:] + np.cross(lever, force_W)
            pose = pose_from_transform(X_W_tcp.GetAsMatrix4())
            self._tcp_cache = (pose, np.concatenate([force_W, torque_W]))
        return self._tcp_cache

    def _refresh(self) -> None:
        root = self._root
        self._q = np.array(self._ports["ur5.position_measured"].Eval(root))
        self._qd = np.array(self._ports["ur5.velocity_estimated"].Eval(root))
        self._wrench = np.array(self._ports["ft.wrench"].Eval(root))
        self._tcp_cache = None
        state = np.array(self._ports["switch_state"].Eval(root))
        on, was = state > 0.5, self._switch_was > 0.5
        self.switch_activations += (on & ~was).astype(int)
        self.switch_deactivations += (~on & was).astype(int)
        self._switch_was = state
        travel = np.abs(np.array(self._ports["switch_positions"].Eval(root)))
        self.max_switch_travel = np.maximum(self.max_switch_travel, travel)
