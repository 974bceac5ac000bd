"""The hardware rig: the same learning loop as the simulated station, on a UR5 over ur_rtde.

`build_hardware_rig(scenario, method, reference, u0, config)` wires MakeHardwareInterface (ur_rtde
+ F/T sensor + safety supervisor, the station's port contract) + the task's TaskAxisAdapter (on
the controller plant, arm + tool only, from the scenario's task frames: the controller never
knows the switch) + `add_learning_loop` (reference, learner, admittance, loggers), and satisfies
the `Rig` protocol of station/iteration_runner.py, so IterationRunner runs it unchanged. Against
`python -m apps.emulate_ur --scenario FILE` the robot is the simulated station of that scenario.

Pacing: the interface paces every tick on ur_rtde's initPeriod/waitPeriod (`pacing:
wait_period`), so the Simulator of IterationRunner runs at real time without a target rate;
`pacing: none` is refused here (IterationRunner sets no real-time rate).

Episode start (`start_episode`): a real arm ends an episode wherever the trial left it, so before
every episode the rig connects (first time), drives the arm back to the task's start pose with a
slow minimum-jerk joint move streamed as servoJ at the controller rate (peak joint speed
`MoveConfig.max_joint_speed`), waits until it is there and at rest, then resets the safety
supervisor (its workspace box re-centres on the start pose), the adapter's IK state and the
admittance state. The move is the interface's public `move_to` (servoJ at the controller rate
under the driver's I/O lock, so the idle watchdog keeper waits meanwhile); any fault seen while
homing runs the interface's stop sequence. After a stop nothing moves again: the episode is
aborted by `status_fault` (the latched fault), the learner is not updated, and an operator must
reconnect.
"""

import math
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.framework import Context, Diagram, DiagramBuilder
from pydrake.systems.primitives import VectorLogSink

from station.hardware.config import HardwareConfig
from station.hardware.interface import (
    HardwareInterface,
    MakeHardwareInterface,
    MoveConfig,
    MoveResult,
)
from station.learning_loop import add_learning_loop
from station.scenario import Scenario
from station.sim_station import start_positions, task_frames
from station.station_rig import connect_adapter, make_task_adapter
from systems.admittance import AdmittanceController
from systems.learners.base import ScheduleLearner
from systems.task_axis import TaskAxisAdapter


@dataclass
class HardwareRig:
    """The learning loop on the hardware interface, with what the iteration runner needs."""

    diagram: Diagram
    learner: ScheduleLearner
    admittance: AdmittanceController
    adapter: TaskAxisAdapter
    interface: HardwareInterface
    loggers: dict[str, VectorLogSink]
    reference: np.ndarray
    duration_s: float
    control_period_s: float
    q_start: np.ndarray
    homing: MoveConfig = field(default_factory=MoveConfig)
    homing_log: list[MoveResult] = field(default_factory=list)
    #: perf_counter() at the start of each episode (after homing), for timing and tests.
    episode_started_at: list[float] = field(default_factory=list)

    def start_episode(self, root: Context, iteration: int) -> None:
        """Connect (first time), bring the arm back to the start pose, reset the supervisor,
        the adapter's IK and the admittance; the learner's state is untouched. After a stop
        nothing moves and the supervisor keeps its latch (never auto-resume)."""
        driver = self.interface.driver
        if not driver.stopped:
            driver.connect()
            self.homing_log.append(self.interface.move_to(self.q_start, self.homing))
        if not driver.stopped:
            supervisor = self.interface.supervisor
            supervisor.reset(supervisor.GetMyMutableContextFromRoot(root))
        self.adapter.reset(root, self.q_start)
        self.admittance.GetMyMutableContextFromRoot(root).SetDiscreteState(np.zeros(2))
        self.episode_started_at.append(time.perf_counter())

    def status_fault(self, root: Context) -> str:
        """'' while fine, else the interface's fault message (supervisor trip, driver stop)."""
        return self.interface.fault_message(root)

    def halt(self, root: Context) -> None:
        """Stop the arm now (the stop sequence, once) because of the current fault: the
        runner ends the episode at the step a fault appears, so a supervisor trip must not wait
        for the driver's next tick to stop the arm."""
        self.interface.driver.stop(self.status_fault(root) or "halted")

    def close(self) -> None:
        """Stop sequence (servoStop → stopScript → disconnect) if still connected."""
        self.interface.close()


def build_hardware_rig(
    scenario: Scenario,
    method: str,
    reference: np.ndarray,
    u0: np.ndarray,
    config: HardwareConfig,
    homing: MoveConfig | None = None,
    meshcat: Meshcat | None = None,
) -> HardwareRig:
    """Build the rig for one task and one learning method on the robot of `config`.

    reference: (n + 1, 3) r(t_i) = [v_r, x_r, f_r] at the control period; u0: the initial
    admittance parameters. The controller rate must equal the scenario's control period (the
    learner's schedule is per control tick). Checks that the robot is reachable; connects in
    the first `start_episode`. Call `close()` when done. With `meshcat`, the measured arm is
    shown there.
    """
    dt = scenario.control_period_s
    if not math.isclose(config.control_period_s, dt, rel_tol=1e-9):
        raise ValueError(
            f"hardware.controller_rate_hz = {config.controller_rate_hz:g} gives a "
            f"{config.control_period_s * 1e3:g} ms period but the scenario's control_period_s "
            f"is {dt:g} s; accepted: equal periods"
        )
    if config.pacing != "wait_period":
        raise ValueError(
            f"hardware.pacing = {config.pacing!r}; accepted: 'wait_period' for the hardware rig "
            "(IterationRunner's Simulator does not pace in real time)"
        )
    reference = np.asarray(reference, dtype=float)
    n = len(reference) - 1
    interface = MakeHardwareInterface(config, meshcat)
    adapter = make_task_adapter(scenario, task_frames(scenario))
    builder = DiagramBuilder()
    builder.AddNamedSystem("hardware", interface)
    builder.AddNamedSystem("task_axis", adapter)
    connect_adapter(builder, interface, adapter)
    loop = add_learning_loop(
        builder,
        method,
        u0,
        reference,
        dt,
        adapter.GetOutputPort("measured"),
        adapter.GetInputPort("command"),
    )
    return HardwareRig(
        diagram=builder.Build(),
        learner=loop.learner,
        admittance=loop.admittance,
        adapter=adapter,
        interface=interface,
        loggers=loop.loggers,
        reference=reference,
        duration_s=n * dt,
        control_period_s=dt,
        q_start=start_positions(scenario),
        homing=homing or MoveConfig(),
    )
