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
every episode the rig connects (first time), drives the arm back to the task's start pose with
slow minimum-jerk joint moves streamed as servoJ at the controller rate (peak joint speed
`MoveConfig.max_joint_speed`) — from afar by way of poses lifted off the panel
(`ApproachPlanner`, the way across checked on the model's collision geometry, `ToolClearance`,
tilting the wrist where turning it straight would sweep the tool through the forearm), so the
tool never sweeps through the switch box or the arm — waits until it is there
and at rest, tares the F/T sensor there (out of contact, at rest: the sensor's own gate), then
resets the safety supervisor (its workspace box re-centres on the start pose), the adapter's IK
state and the admittance state. The moves are the interface's public `move_to` (servoJ at the
controller rate under the driver's I/O lock, so the idle watchdog keeper waits meanwhile); any
fault seen while homing runs the interface's stop sequence. After a stop nothing moves again:
the episode is aborted by `status_fault` (the latched fault), the learner is not updated, and
an operator must reconnect (`run_task --resume`).

Demonstrations (`hardware_demonstration_reference`, apps.record_reference --hardware): the
task's stroke in position control through the same adapter (`build_hardware_stroke_rig`, the
station's scripted rig on the robot), from the start pose, homed and tared likewise, the
supervisor watching; averaged and filtered as the station's demonstrations are.
"""

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import Context, Diagram, DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink

from station.checkpoint import HARDWARE_TICKS, STOP_RECORD
from station.files import replace_atomically
from station.geometry import (
    SWITCH_BOX_URL,
    add_arm_and_tool,
    add_package,
    make_controller_plant,
    solve_positions,
    start_positions,
    switch_box_pose,
    task_frames,
)
from station.hardware.config import (
    SELF_PACING_ACCEPTED,
    SELF_PACING_MODES,
    HardwareConfig,
    HardwareDemonstrationFault,
)
from station.hardware.homing import MoveConfig, MoveResult
from station.hardware.interface import HardwareInterface, MakeHardwareInterface
from station.hardware.operator import SWITCH_RESETS, Operator, require_operator
from station.hardware.tick_log import stream_disturbance
from station.iteration_runner import IterationRunner
from station.learning_loop import add_learning_loop
from station.scenario import Scenario
from station.station_rig import (
    StrokeSource,
    average_demonstrations,
    connect_adapter,
    demonstration_stroke,
    make_task_adapter,
)
from systems.admittance import AdmittanceController
from systems.filters import preload as preload_filters
from systems.learners.base import ScheduleLearner
from systems.learners.registry import TunedBaseline
from systems.task_axis import TaskAxisAdapter


@dataclass
class ApproachConfig:
    """How the arm reaches the start pose from afar: out of the panel, across, back in.

    clearance_m: height above the panel (along its outward normal) of the way across.
    near_start_rad: within this of the start pose (every joint) the arm moves there directly
        (the usual case between episodes: a trial ends at its start pose).
    min_gap_m: the least gap the way across may leave between the tool and the arm, and
        between either and the switch box (`ToolClearance`, on the model's collision geometry).
        The model's tool passes its own working poses 6.8 mm from the forearm.
    """

    clearance_m: float = 0.08
    near_start_rad: float = 0.02
    min_gap_m: float = 0.003


class ApproachError(RuntimeError):
    """No way to the start pose keeps the tool clear (the arm must be brought nearer by hand)."""


class ToolClearance:
    """Gaps between the tool and the arm, and between either and the switch box, on the
    model's collision geometry (the arm, tool and box as the station has them, in a plant of
    their own): the check of a joint path before the arm moves along it. Pairs a design keeps
    near (the tool and the wrist link it is mounted on, links joined by a joint) do not count.
    """

    QUERY_M = 0.05  # gaps beyond this are not computed

    def __init__(self, scenario: Scenario) -> None:
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
        ur5, tool = add_arm_and_tool(plant)
        (box,) = add_package(Parser(plant)).AddModels(url=SWITCH_BOX_URL)
        plant.WeldFrames(
            plant.world_frame(), plant.GetFrameByName("switch_box", box), switch_box_pose(scenario)
        )
        plant.Finalize()
        self._diagram = builder.Build()
        context = self._diagram.CreateDefaultContext()
        self._plant, self._ur5, self._scene_graph = plant, ur5, scene_graph
        self._plant_context = plant.GetMyMutableContextFromRoot(context)
        self._query_context = scene_graph.GetMyContextFromRoot(context)
        self._group: dict[object, tuple[str, str]] = {}
        for instance, kind in ((tool, "tool"), (ur5, "arm"), (box, "box")):
            for index in plant.GetBodyIndices(instance):
                body = plant.get_body(index)
                if body.name() == "wrist_3_link":  # the tool's mount
                    continue
                for geometry in plant.GetCollisionGeometriesForBody(body):
                    self._group[geometry] = (kind, body.name())

    def gap(self, q: np.ndarray) -> tuple[float, str]:
        """The least gap (m) at joint angles q among the checked pairs, and the pair's bodies
        (QUERY_M and "" when none is nearer)."""
        self._plant.SetPositions(self._plant_context, self._ur5, q)
        query = self._scene_graph.get_query_output_port().Eval(self._query_context)
        least, names = self.QUERY_M, ""
        for pair in query.ComputeSignedDistancePairwiseClosestPoints(self.QUERY_M):
            a, b = self._group.get(pair.id_A), self._group.get(pair.id_B)
            if a is None or b is None or a[0] == b[0] or pair.distance >= least:
                continue
            least, names = pair.distance, f"{a[1]}–{b[1]}"
        return least, names

    def path_gap(self, waypoints: list[np.ndarray], step_rad: float = 0.02) -> tuple[float, str]:
        """The least gap along straight joint moves between consecutive waypoints, sampled every
        `step_rad` of the joint that moves most."""
        least = (self.QUERY_M, "")
        for q0, q1 in zip(waypoints[:-1], waypoints[1:], strict=False):
            n = max(1, int(math.ceil(float(np.max(np.abs(q1 - q0))) / step_rad)))
            for s in np.linspace(0.0, 1.0, n + 1):
                least = min(least, self.gap(q0 + s * (q1 - q0)))
        return least


class ApproachPlanner:
    """Joint waypoints to the task's start pose that keep the tool off the switch box.

    A joint-space move between two poses near the panel can sweep the tool through the devices
    (another task's start pose, where a previous job left the arm, or wherever an operator
    jogged it). From afar the path is: the tool lifted from where it is along the panel's
    outward normal (same orientation), the start pose lifted likewise, the start pose, each
    reached by a joint move (MoveConfig). Poses from Drake's InverseKinematics on the
    controller plant, seeded at the previous waypoint.
    """

    def __init__(self, scenario: Scenario, q_start: np.ndarray, approach: ApproachConfig) -> None:
        self._plant, _, self._tool = make_controller_plant()
        self._context = self._plant.CreateDefaultContext()
        frames = task_frames(scenario)
        self._tip = frames.tip_frame
        # Out of the panel: the box's +x (the tip's +z points into it).
        normal = np.array(switch_box_pose(scenario).rotation().matrix()[:, 0])
        self._lift = RigidTransform(approach.clearance_m * normal)
        self._approach = approach
        self._clearance = ToolClearance(scenario)
        self.q_start = np.asarray(q_start, dtype=float)
        self.q_above_start = self._lifted(self.q_start)

    def _lifted(self, q: np.ndarray) -> np.ndarray:
        self._plant.SetPositions(self._context, q)
        frame = self._plant.GetFrameByName(self._tip, self._tool)
        X_W_tip = frame.CalcPoseInWorld(self._context)
        return solve_positions(self._plant, self._tool, self._tip, self._lift @ X_W_tip, seed=q)

    def path(self, q_now: np.ndarray, via_above: bool = False) -> list[np.ndarray]:
        """The waypoints from the measured joints `q_now` (model joints) to the start pose;
        `via_above`: by way of the lifted poses even from near it (the arm then waits above the
        start pose, off the switch, before the last one). ApproachError if no way across keeps
        `min_gap_m` (`across`)."""
        q_now = np.asarray(q_now, dtype=float)
        near = float(np.max(np.abs(q_now - self.q_start))) <= self._approach.near_start_rad
        if near and not via_above:
            return [self.q_start]
        lifted = self._lifted(q_now)
        return [lifted, *self.across(lifted), self.q_start]

    def across(self, q_lifted: np.ndarray) -> list[np.ndarray]:
        """The waypoints from `q_lifted` to the pose above the start pose that keep the tool
        clear of the arm and both clear of the box. Straight across in joint space if that is
        clear; else (a change of tool end turns the wrist by up to half a turn, which can sweep
        the tool through the forearm) tilt the wrist first, turn the last joint there, and go
        across. The first of those that keeps `min_gap_m`, the shortest first."""
        target = self.q_above_start
        candidates = [[target]]
        for tilt in self.WRIST_TILTS_RAD:
            tilted = q_lifted + np.array([0.0, 0.0, 0.0, *tilt, 0.0])
            turned = tilted.copy()
            turned[5] = target[5]
            candidates.append([tilted, turned, target])
        best = (-math.inf, "")
        for waypoints in candidates:
            gap = self._clearance.path_gap([q_lifted, *waypoints])
            if gap[0] >= self._approach.min_gap_m:
                return waypoints
            best = max(best, gap)
        raise ApproachError(
            f"no way from here to above the start pose keeps the tool "
            f"{self._approach.min_gap_m * 1e3:g} mm clear of the arm and the box (best: "
            f"{best[0] * 1e3:.1f} mm, {best[1]}); bring the arm near the task's start pose first"
        )

    #: Wrist tilts tried before turning the last joint: (joint 4, joint 5) offsets, rad.
    WRIST_TILTS_RAD = ((-0.5, 0.0), (0.5, 0.0), (-0.5, 0.5), (0.5, 0.5), (-1.0, 0.0),
                       (1.0, 0.0), (0.0, 0.5), (0.0, 1.0), (-1.0, 0.5), (1.0, 1.0))  # fmt: skip


#: The ticks at an episode's start whose packages `disturbance` does not judge: the arm is at
#: rest at its start pose there, and a lock-stepped emulator, free-running between episodes,
#: locks onto the client's stream at its first servoJ.
SETTLING_TICKS = 2


@dataclass(kw_only=True)
class _StartPose:
    """Bringing the arm to the task's start pose before a run: what both hardware rigs share."""

    on_hardware: ClassVar[bool] = True
    has_switch_state: ClassVar[bool] = False
    #: The driver reads the robot in an update at the tick (driver.py): logged a tick later.
    measured_lag_ticks: ClassVar[int] = 1
    interface: HardwareInterface
    adapter: TaskAxisAdapter
    q_start: np.ndarray
    planner: ApproachPlanner
    homing: MoveConfig = field(default_factory=MoveConfig)
    homing_log: list[MoveResult] = field(default_factory=list)
    #: Tare the F/T sensor at the start pose before every episode (out of contact, at rest;
    #: refused, and logged, otherwise): sensor drift does not add up over a learning run.
    bias_each_episode: bool = True
    bias_log: list[tuple[bool, str]] = field(default_factory=list)
    task: str = ""
    #: Puts the switch back before each trial (SWITCH_RESETS); what it was asked, in order.
    operator: Operator | None = None
    operator_log: list[str] = field(default_factory=list)
    #: The driver's tick number at the start of the current episode (after homing).
    episode_first_tick: int = 0

    def _to_start_pose(self, root: Context) -> None:
        """Connect (first time), home along the planner's path, tare and reset the supervisor;
        after a stop nothing moves and the supervisor keeps its latch. For a task in
        SWITCH_RESETS the arm goes by way of the pose above the start pose and waits there
        while the operator puts the switch back.

        The tare is taken off the switch: above the start pose where the path passes it (the
        twists start engaged, and a tare there would take their contact wrench for the sensor's
        offset for the whole trial), else at the start pose (a press's, short of the switch)."""
        driver = self.interface.driver
        reset = SWITCH_RESETS.get(self.task)
        path: list[np.ndarray] = []
        if not driver.stopped:
            driver.connect()
            try:
                path = self.planner.path(self.interface.measured_positions(), reset is not None)
            except ApproachError as error:
                driver.stop(f"approach: {error}")  # nothing has moved
            for i, q in enumerate(path):
                if i == len(path) - 1 and i > 0:  # above the start pose, off the switch
                    if reset is not None:
                        self.operator_log.append(reset)
                        self.operator(reset)  # type: ignore[misc]
                    self._tare(root)
                self.homing_log.append(self.interface.move_to(q, self.homing))
                if driver.stopped:
                    break
        if len(path) == 1:  # homed from near the start pose: a press's, off the switch
            self._tare(root)
        if not driver.stopped:
            supervisor = self.interface.supervisor
            supervisor.reset(supervisor.GetMyMutableContextFromRoot(root))
        self.episode_first_tick = driver.ticks_recorded

    def _tare(self, root: Context) -> None:
        """Tare the F/T sensor here (`bias_each_episode`; refused, and logged, if the arm
        moves or the tool carries a load)."""
        driver = self.interface.driver
        if self.bias_each_episode and not driver.stopped:
            context = driver.GetMyMutableContextFromRoot(root)
            self.bias_log.append(driver.bias_ft(context, in_contact=False))

    def status_fault(self, root: Context) -> str:
        """'' while fine, else the interface's fault message (supervisor trip, driver stop)."""
        return self.interface.fault_message(root)

    def disturbance(self, root: Context) -> str:
        """'' unless a tick of the episode after its first SETTLING_TICKS read other than one
        new controller package (tick_log.stream_disturbance), with `pacing: rtde_stream`: on
        the host's clock (`wait_period`) ticks read packages twice or miss them by design, so
        there it says nothing."""
        driver = self.interface.driver
        if driver.config.pacing != "rtde_stream":
            return ""
        stamps = driver.tick_log(since=self.episode_first_tick)["rtde_timestamp"]
        return stream_disturbance(stamps[SETTLING_TICKS:], driver.config.control_period_s)

    def halt(self, root: Context) -> None:
        """Stop the arm now (the stop sequence, once) because of the current fault: the
        runner ends the episode at the step a fault appears, so a supervisor trip must not wait
        for the driver's next tick to stop the arm."""
        self.interface.driver.stop(self.status_fault(root) or "halted")

    def close(self) -> None:
        """Stop sequence (servoStop → stopScript → disconnect) if still connected."""
        self.interface.close()

    def save_artifacts(self, directory: Path) -> None:
        """The driver's tick log with the time its stop began (HARDWARE_TICKS) and the stop's
        record (STOP_RECORD: reason, each call of the stop sequence, duration, abandoned
        calls)."""
        driver = self.interface.driver
        link = driver.link
        np.savez(directory / HARDWARE_TICKS, stopped_at=link.stopped_at, **driver.tick_log())
        record = {
            "reason": link.stop_reason,
            "events": [[name, str(what)] for name, what in link.stop_events],
            "duration_s": link.stop_duration_s,
            "abandoned_calls": link.stop_abandoned,
        }
        replace_atomically(directory / STOP_RECORD, json.dumps(record, indent=1).encode())


@dataclass
class HardwareRig(_StartPose):
    """The learning loop on the hardware interface, with what the iteration runner needs."""

    diagram: Diagram
    learner: ScheduleLearner
    admittance: AdmittanceController
    loggers: dict[str, VectorLogSink]
    reference: np.ndarray
    duration_s: float
    control_period_s: float
    #: perf_counter() at the start of each episode (after homing), for timing and tests.
    episode_started_at: list[float] = field(default_factory=list)

    def start_episode(self, root: Context, iteration: int) -> None:
        """Connect (first time), bring the arm back to the start pose, reset the supervisor,
        the adapter's IK and the admittance; the learner's state is untouched. After a stop
        nothing moves and the supervisor keeps its latch (never auto-resume)."""
        self._to_start_pose(root)
        self.interface.driver.episode = iteration
        self.adapter.reset(root, self.q_start)
        self.admittance.GetMyMutableContextFromRoot(root).SetDiscreteState(np.zeros(2))
        self.episode_started_at.append(time.perf_counter())


def _interface_and_adapter(
    scenario: Scenario, config: HardwareConfig, meshcat: Meshcat | None = None
) -> tuple[DiagramBuilder, HardwareInterface, TaskAxisAdapter]:
    """A builder holding the robot's interface wired to the task's adapter (both rigs)."""
    interface = MakeHardwareInterface(config, meshcat)
    adapter = make_task_adapter(scenario, task_frames(scenario), on_robot=True)
    builder = DiagramBuilder()
    builder.AddNamedSystem("hardware", interface)
    builder.AddNamedSystem("task_axis", adapter)
    connect_adapter(builder, interface, adapter)
    return builder, interface, adapter


def _start_pose_fields(
    scenario: Scenario,
    homing: MoveConfig | None,
    approach: ApproachConfig | None,
    operator: Operator | None,
) -> dict[str, object]:
    """The `_StartPose` fields of a rig for the scenario's task (both rigs)."""
    q_start = start_positions(scenario)
    return {
        "q_start": q_start,
        "planner": ApproachPlanner(scenario, q_start, approach or ApproachConfig()),
        "homing": homing or MoveConfig(),
        "task": scenario.task,
        "operator": operator,
    }


def build_hardware_rig(
    scenario: Scenario,
    method: str,
    reference: np.ndarray,
    u0: np.ndarray,
    config: HardwareConfig,
    homing: MoveConfig | None = None,
    meshcat: Meshcat | None = None,
    approach: ApproachConfig | None = None,
    operator: Operator | None = None,
    tuned: TunedBaseline | None = None,
) -> HardwareRig:
    """Build the rig for one task and one learning method on the robot of `config` (a tuned
    baseline with its `tuned` values: the station's, as the simulation tuned them).

    reference: (n + 1, 3) r(t_i) = [v_r, x_r, f_r] at the control period; u0: the initial
    admittance parameters. The controller rate must equal the scenario's control period (the
    learner's schedule is per control tick). Checks that the robot is reachable; connects in
    the first `start_episode`. Call `close()` when done. With `meshcat`, the measured arm is
    shown there. `operator` puts the switch back before each trial of a task in
    SWITCH_RESETS (required there; `operator_for` gives the terminal's).
    """
    dt = scenario.control_period_s
    require_operator(scenario.task, operator)
    if not math.isclose(config.control_period_s, dt, rel_tol=1e-9):
        raise ValueError(
            f"hardware.controller_rate_hz = {config.controller_rate_hz:g} gives a "
            f"{config.control_period_s * 1e3:g} ms period but the scenario's control_period_s "
            f"is {dt:g} s; accepted: equal periods"
        )
    if config.pacing not in SELF_PACING_MODES:
        raise ValueError(
            f"hardware.pacing = {config.pacing!r}; accepted for the hardware rig: "
            f"{SELF_PACING_ACCEPTED} (IterationRunner's Simulator does not pace in real time)"
        )
    reference = np.asarray(reference, dtype=float)
    # The learners' Q-filter imports scipy.signal at its first use, between two trials, while
    # only the idle keeper feeds the robot's watchdog: import it before the robot is driven.
    preload_filters()
    builder, interface, adapter = _interface_and_adapter(scenario, config, meshcat)
    loop = add_learning_loop(builder, method, u0, reference, dt, adapter, tuned)
    return HardwareRig(
        diagram=builder.Build(),
        adapter=adapter,
        interface=interface,
        **loop.rig_fields(),
        **_start_pose_fields(scenario, homing, approach, operator),
    )


# --------------------------------------------------------------------------------------------
# Demonstrations on the robot (apps.record_reference --hardware)
# --------------------------------------------------------------------------------------------


@dataclass
class HardwareStrokeRig(_StartPose):
    """The hardware interface and the task's adapter under an open-loop stroke (a demonstration
    in position control, the station's `build_scripted_rig` on the robot), homed and tared
    before every run as the learning rig is; logs `measured` and `command`."""

    diagram: Diagram
    loggers: dict[str, VectorLogSink]
    duration_s: float
    control_period_s: float

    def start_episode(self, root: Context, iteration: int) -> None:
        self._to_start_pose(root)
        self.adapter.reset(root, self.q_start)


def build_hardware_stroke_rig(
    scenario: Scenario,
    samples: np.ndarray,
    config: HardwareConfig,
    homing: MoveConfig | None = None,
    approach: ApproachConfig | None = None,
    operator: Operator | None = None,
) -> HardwareStrokeRig:
    """The robot of `config` playing the stroke `samples` ((n + 1, 3) [t, x, v] at the control
    period) through the task's adapter, the safety supervisor watching as in every trial;
    `operator` as for build_hardware_rig."""
    dt = scenario.control_period_s
    require_operator(scenario.task, operator)
    builder, interface, adapter = _interface_and_adapter(scenario, config)
    stroke = builder.AddNamedSystem("stroke", StrokeSource(samples, dt))
    builder.Connect(stroke.get_output_port(), adapter.GetInputPort("command"))
    ports = {"measured": adapter.GetOutputPort("measured"), "command": stroke.get_output_port()}
    loggers = {name: LogVectorOutput(port, builder, dt) for name, port in ports.items()}
    return HardwareStrokeRig(
        diagram=builder.Build(),
        adapter=adapter,
        interface=interface,
        loggers=loggers,
        duration_s=float(samples[-1, 0]),
        control_period_s=dt,
        **_start_pose_fields(scenario, homing, approach, operator),
    )


def hardware_demonstration_reference(
    scenario: Scenario,
    config: HardwareConfig,
    slowdown: float,
    cutoff_hz: float,
    repeats: int,
    on_demonstration: Callable[[int, np.ndarray], None] | None = None,
    operator: Operator | None = None,
) -> np.ndarray:
    """(m, 4) [t_s, v, x, f]: `demonstration_reference` on the robot of `config`: the task's
    stroke in position control `repeats` times, each from the start pose after homing and a
    tare there, the measured [v, x, f] averaged and filtered alike. The supervisor's limits
    hold as in a trial; a fault stops the arm and raises HardwareDemonstrationFault (nothing is
    averaged from a faulted stroke). `on_demonstration(i, measured)` after each one."""
    samples = demonstration_stroke(scenario, slowdown)
    rig = build_hardware_stroke_rig(scenario, samples, config, operator=operator)
    n = len(samples)
    runs = []
    try:
        runner = IterationRunner(rig)  # type: ignore[arg-type]  # no learner
        for i in range(repeats):
            fault = runner.advance(i)
            if fault:
                raise HardwareDemonstrationFault(f"demonstration {i + 1} of {repeats}: {fault}")
            log = rig.loggers["measured"].FindLog(runner.context)
            lag = rig.measured_lag_ticks
            runs.append(log.data().T[lag : n + lag].copy())
            if on_demonstration is not None:
                on_demonstration(i, runs[-1])
        slow_t = log.sample_times()[:n].copy()
    finally:
        rig.close()
    return average_demonstrations(scenario, runs, slow_t, slowdown, cutoff_hz)
