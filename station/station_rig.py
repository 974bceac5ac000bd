"""The full-fidelity rig: the simulated station under the admittance controller and a learner.

`build_station_rig` wires the simulated station + ReferenceSource + the learner (registry) +
AdmittanceController + TaskAxisAdapter + loggers, and satisfies the `Rig` protocol of
station/iteration_runner.py, so the same IterationRunner and learners run on it unchanged.
`build_scripted_rig` drives the same station and adapter with an open-loop stroke instead (the
scripted operations of the tests, and the slow position-controlled probe behind the references).

References (`station_task_reference`) are tables in the task-axis coordinates with the columns of
models/tasks/*_reference.csv: t_s, v, x, f. Each task's stroke goes from its start pose to
contact, through the switch and back (presses), or turns the engaged knob / the latched e-stop
head through its travel; f is either the switch preset's force law along the stroke ("law") or
what the station measures when the stroke is played slowly in pure position control ("probe");
or x and f are both what the station measures when the stroke is played at its own speed in
position control, averaged over repeats ("demonstration", `demonstration_reference`: the
shipped station references, apps/record_reference.py).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import Frame
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import (
    BasicVector,
    Context,
    Diagram,
    DiagramBuilder,
    LeafSystem,
    OutputPort,
)
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink, ZeroOrderHold

from station.episode_recording import switch_events
from station.geometry import TaskFrames, make_controller_plant, start_positions
from station.iteration_runner import SimulatedRig
from station.learning_loop import add_learning_loop
from station.scenario import Scenario
from station.sim_station import STATUS_FLAGS, SimStation, build_sim_station
from station.tasks import TaskError
from systems.admittance import AdmittanceController
from systems.axis_path import AxisPath, solve_axis_path, target_rate
from systems.filters import zero_phase_lowpass
from systems.learners.base import ScheduleLearner
from systems.learners.registry import TunedBaseline
from systems.reference import min_jerk, tick_index
from systems.switch_laws import (
    LATCHED,
    UNLATCHED,
    SwitchBoxConfig,
    button_force,
    estop_push_force,
    estop_twist_torque,
    knob_torque,
)
from systems.task_axis import ROTATION, TRANSLATION, TaskAxisAdapter, TaskAxisConfig, axis_target

REFERENCE_COLUMNS = ("t_s", "v", "x", "f")
DEG = math.pi / 180.0

#: Each task's stroke: knots (t s, x) in task-axis coordinates, joined by minimum-jerk segments.
#: "gap" stands for -start_gap_m and "depth" for the scenario's press depth of the task
#: (geometry.button_press_depth_m / estop_press_depth_m). Presses: 0.2 s still, in to the
#: bottom, hold, back out. The knob: turn past the detent's centre to 95° (the knob snaps on to
#: its 90° stop), back to 90° (the fork centred on the bar). The e-stop reset: turn past the 35°
#: reset angle to 40° and hold there (turning back while still pressing in would latch the head
#: again).
STROKES: dict[str, list[tuple[float, float | str]]] = {
    "press_auto_reset": [(0.0, "gap"), (0.2, "gap"), (0.9, "depth"), (1.2, "depth"),
                         (1.8, "gap"), (2.0, "gap")],
    "press_estop": [(0.0, "gap"), (0.2, "gap"), (0.9, "depth"), (1.2, "depth"), (1.8, "gap"),
                    (2.0, "gap")],
    "twist_gear_knob": [(0.0, 0.0), (0.3, 0.0), (1.8, 95 * DEG), (2.2, 95 * DEG),
                        (2.7, 90 * DEG), (3.0, 90 * DEG)],
    "reset_estop": [(0.0, 0.0), (0.4, 0.0), (1.6, 40 * DEG), (2.5, 40 * DEG)],
}  # fmt: skip
#: What each task's stroke must do to its switch: the switch events, in order ("{device}": the
#: scenario's device), and the geometry field that sets how far the stroke goes into it.
OPERATIONS: dict[str, tuple[tuple[str, ...], str | None]] = {
    "press_auto_reset": (("{device} pressed", "{device} released"), "button_press_depth_m"),
    "twist_gear_knob": (("knob 0->1",), None),
    "press_estop": (("estop latched",), "estop_press_depth_m"),
    "reset_estop": (("estop released",), "estop_reset_press_depth_m"),
}
#: Free play of the knob's bar in the fork (rad), for the force-law reference: the bar is 7 mm
#: wide in a 12 mm slot, so the fork turns ~10° before a prong meets it.
KNOB_BACKLASH_RAD = 10 * DEG


# --------------------------------------------------------------------------------------------
# Strokes and references (pure functions)
# --------------------------------------------------------------------------------------------


def stroke_samples(knots: list[tuple[float, float]], dt: float) -> np.ndarray:
    """(n + 1, 3) [t, x, v] of a stroke through the knots, sampled at dt (n = t_last / dt)."""
    n = int(round(knots[-1][0] / dt))
    t = np.arange(n + 1) * dt
    x = np.full(n + 1, float(knots[0][1]))
    v = np.zeros(n + 1)
    for (t0, x0), (t1, x1) in zip(knots[:-1], knots[1:], strict=True):
        inside = (t >= t0) & (t <= t1)
        blend, rate = min_jerk((t[inside] - t0) / (t1 - t0))
        x[inside] = x0 + (x1 - x0) * blend
        v[inside] = (x1 - x0) * rate / (t1 - t0)
    return np.column_stack([t, x, v])


def task_stroke(scenario: Scenario) -> list[tuple[float, float]]:
    """The scenario's stroke knots with the start gap and the press depth filled in."""
    g = scenario.geometry
    depth = g.button_press_depth_m if scenario.task == "press_auto_reset" else g.estop_press_depth_m
    named = {"gap": -g.start_gap_m, "depth": depth}
    return [(t, named[x] if isinstance(x, str) else float(x)) for t, x in STROKES[scenario.task]]


class DemonstrationError(TaskError):
    """A demonstration's stroke did not operate its switch (so it is no reference)."""


def check_operated(scenario: Scenario, events: list[str]) -> None:
    """DemonstrationError unless `events` contain the task's operation (OPERATIONS), in order."""
    expected, depth_field = OPERATIONS[scenario.task]
    wanted = [event.format(device=scenario.resolved_device) for event in expected]
    remaining = iter(events)
    if all(any(seen == event for seen in remaining) for event in wanted):
        return
    hint = ""
    if depth_field is not None:
        depth = getattr(scenario.geometry, depth_field)
        hint = (
            f"; the stroke goes geometry.{depth_field} = {depth:g} m past contact, a stiffer"
            f" switch (switch_preset {scenario.switch_preset}) may need it deeper"
        )
    raise DemonstrationError(
        f"the demonstration did not operate the switch: expected {', '.join(wanted)}, got"
        f" {', '.join(events) or 'no switch event'}{hint}"
    )


def law_force(scenario: Scenario, x: np.ndarray) -> np.ndarray:
    """f along a stroke x(t) from the switch preset's force laws (f < 0 while resisting).

    The tool is taken as rigid, so x is the switch's travel; the e-stop press follows the latch:
    once the stroke has reached the trigger depth, the latched law applies.
    """
    config = SwitchBoxConfig(preset=scenario.switch_preset)
    task = scenario.task
    if task == "press_auto_reset":
        return np.where(x > 0.0, -button_force(np.maximum(x, 0.0), config.button), 0.0)
    if task == "press_estop":
        p = config.resolved_estop()
        latched = np.maximum.accumulate(x) >= p.trigger_depth_m
        depth = np.clip(x, 0.0, p.stroke_m)
        free = estop_push_force(depth, UNLATCHED, p)
        held = np.maximum(estop_push_force(depth, LATCHED, p), 0.0)
        return np.where(x > 0.0, -np.where(latched, held, free), 0.0)
    if task == "twist_gear_knob":
        knob = config.resolved_knob()
        angle = x - KNOB_BACKLASH_RAD
        resisting = (angle > 0.0) & (angle < 0.5 * knob.throw_rad)
        return np.where(resisting, -np.maximum(knob_torque(angle, knob), 0.0), 0.0)
    p = config.resolved_estop()
    return np.where(x > 0.0, -estop_twist_torque(np.clip(x, 0.0, p.twist_max_rad), p), 0.0)


#: The probe reference's force low-pass (Hz): the probe is played slowly, so its force is too.
PROBE_CUTOFF_HZ = 8.0

#: Sensor-noise seeds of the demonstrations: offset from the scenario's seed so that no
#: demonstration shares its noise with a learning trial (those draw (seed, iteration)).
DEMONSTRATION_SEED_OFFSET = 1000


def demonstration_reference(
    scenario: Scenario,
    slowdown: float = 1.0,
    cutoff_hz: float | None = None,
    repeats: int = 16,
    control_period_s: float | None = None,
) -> np.ndarray:
    """(m, 4) [t_s, v, x, f]: a demonstrated reference, recorded on the station (m | rad, N | N·m);
    DemonstrationError if a demonstration does not operate its switch (`check_operated`).

    The task's stroke is played in pure position control, `slowdown` times slower than the
    task's own timing (1 = at the operating speed, as the paper's demonstrations: the recorded
    position and force are then a pair the station really produces at that speed, contact
    onsets and the switches' dynamics included), `repeats` times, each with its own sensor noise
    (seeds DEMONSTRATION_SEED_OFFSET + i past the scenario's); the runs are averaged (the
    motion repeats exactly, the noise averages down by √repeats), low-passed with zero phase
    (Butterworth, `cutoff_hz` on the stroke's own time scale, filtfilt; default: the F/T
    sensor's own low-pass corner, so the filter removes no more of the signal than the sensor
    already did) and mapped back onto the stroke's time at the control period; v is the rate of
    the filtered position.
    """
    if not slowdown >= 1.0:
        raise ValueError(f"slowdown must be >= 1, got {slowdown}")
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    dt = scenario.control_period_s
    cutoff = cutoff_hz or scenario.ft_sensor.lowpass_cutoff_hz or 8.0
    if not 0.0 < cutoff / slowdown < 0.5 / dt:
        raise ValueError(f"cutoff_hz must be in (0, {0.5 * slowdown / dt}), got {cutoff}")
    samples = demonstration_stroke(scenario, slowdown)
    seed = scenario.ft_sensor.noise_seed + DEMONSTRATION_SEED_OFFSET
    runs = []
    for i in range(repeats):
        demo = dataclasses.replace(
            scenario, ft_sensor=dataclasses.replace(scenario.ft_sensor, noise_seed=seed + i)
        )
        logs = run_scripted(demo, samples)
        check_operated(demo, switch_events(logs["switch_state"]))
        runs.append(logs["measured"])
    return average_demonstrations(scenario, runs, logs["t"], slowdown, cutoff, control_period_s)


def demonstration_stroke(scenario: Scenario, slowdown: float) -> np.ndarray:
    """(n + 1, 3) [t, x, v]: the task's stroke played `slowdown` times slower, at the control
    period (what a demonstration commands, on the station and on the robot)."""
    knots = task_stroke(scenario)
    return stroke_samples([(t * slowdown, x) for t, x in knots], scenario.control_period_s)


def average_demonstrations(
    scenario: Scenario,
    runs: list[np.ndarray],
    slow_t: np.ndarray,
    slowdown: float,
    cutoff_hz: float,
    control_period_s: float | None = None,
) -> np.ndarray:
    """(m, 4) [t_s, v, x, f] from demonstrations' measured [v, x, f] logs at times `slow_t`
    (`demonstration_reference`): averaged, low-passed with zero phase at `cutoff_hz` on the
    stroke's own time scale, v the rate of the filtered position, on the stroke's time."""
    dt = scenario.control_period_s
    mean = np.mean(runs, axis=0)
    x_slow = zero_phase_lowpass(mean[:, 1], dt, cutoff_hz / slowdown)
    f_slow = zero_phase_lowpass(mean[:, 2], dt, cutoff_hz / slowdown)
    v_slow = np.gradient(x_slow, slow_t) * slowdown
    step = control_period_s or dt
    t = np.arange(int(round(task_stroke(scenario)[-1][0] / step)) + 1) * step
    columns = [np.interp(t * slowdown, slow_t, signal) for signal in (v_slow, x_slow, f_slow)]
    return np.column_stack([t, *columns])


def station_task_reference(
    scenario: Scenario,
    source: str = "law",
    control_period_s: float | None = None,
    probe_slowdown: float = 4.0,
) -> np.ndarray:
    """(m, 4) [t_s, v, x, f]: the task's reference in task-axis coordinates (m | rad, N | N·m).

    source "law": f from the switch preset's force law along the stroke; "probe": f measured by
    the station while the stroke is played `probe_slowdown` times slower in pure position control
    (so damping and inertia hardly enter), low-passed with zero phase and mapped back onto the
    stroke's time; "demonstration": the stroke played at its own speed in position control,
    x and f both as measured (`demonstration_reference`, what the shipped station references
    are). Write it with `save_reference_csv` to get a models/tasks-style CSV.
    """
    dt = control_period_s or scenario.control_period_s
    if source == "demonstration":
        return demonstration_reference(scenario, control_period_s=dt)
    knots = task_stroke(scenario)
    t, x, v = stroke_samples(knots, dt).T
    if source == "law":
        f = law_force(scenario, x)
    elif source == "probe":
        if not probe_slowdown >= 1.0:
            raise ValueError(f"probe_slowdown must be >= 1, got {probe_slowdown}")
        slow = [(k * probe_slowdown, xk) for k, xk in knots]
        logs = run_scripted(scenario, stroke_samples(slow, scenario.control_period_s))
        f_slow = zero_phase_lowpass(logs["measured"][:, 2], scenario.control_period_s,
                                    PROBE_CUTOFF_HZ)  # fmt: skip
        f = np.interp(t * probe_slowdown, logs["t"], f_slow)
    else:
        raise ValueError(
            f"reference source must be 'law', 'probe' or 'demonstration', got {source!r}"
        )
    return np.column_stack([t, v, x, f])


def reference_samples(table: np.ndarray, dt: float, n_steps: int) -> np.ndarray:
    """(n + 1, 3) [v, x, f] at t_i = iΔt from a [t_s, v, x, f] table (linear interpolation)."""
    t = np.arange(n_steps + 1) * dt
    return np.column_stack([np.interp(t, table[:, 0], table[:, c]) for c in (1, 2, 3)])


def save_reference_csv(table: np.ndarray, path: str) -> None:
    """Write a [t_s, v, x, f] table in the format of models/tasks/*_reference.csv."""
    np.savetxt(path, table, delimiter=",", header=",".join(REFERENCE_COLUMNS), comments="",
               fmt="%.9g")  # fmt: skip


# --------------------------------------------------------------------------------------------
# Systems and rigs
# --------------------------------------------------------------------------------------------


class StrokeSource(LeafSystem):
    """Output port `command` (2): [x_c, v_c] of a stroke table (n, 3: t, x, v) at the current
    control tick, for open-loop (scripted) runs through the task-axis adapter."""

    def __init__(self, samples: np.ndarray, control_period_s: float) -> None:
        super().__init__()
        self._samples = np.array(samples, dtype=float)
        self._dt = float(control_period_s)
        self.DeclareVectorOutputPort(
            "command", 2, self._calc, prerequisites_of_calc={self.time_ticket()}
        )

    def _calc(self, context: Context, output: BasicVector) -> None:
        row = self._samples[tick_index(context.get_time(), self._dt, len(self._samples))]
        output.SetFromVector(row[1:3])


def make_adapter(station: SimStation) -> TaskAxisAdapter:
    """The task-axis adapter of the station's task, on a controller plant (arm + tool only)."""
    return make_task_adapter(station.scenario, station.frames, on_robot=False)


#: The joint command's speed bound as a share of the safety supervisor's joint-speed limit.
COMMAND_SPEED_SHARE = 0.9


def make_task_adapter(scenario: Scenario, frames: TaskFrames, on_robot: bool) -> TaskAxisAdapter:
    """The task-axis adapter of a task from its frames alone (no simulated station needed, so
    the hardware rig builds the same one), on a controller plant (arm + tool only). A command
    beyond the joint path is NaN `on_robot` (the supervisor refuses it), else the path's end
    (systems/axis_path.py). The joint command's speed bound is COMMAND_SPEED_SHARE of the
    supervisor's joint-speed limit: the controller never asks for a speed the supervisor trips
    on, in simulation as on the robot, and the supervisor's check stays for a command path that
    fails."""
    plant, _, tool = make_controller_plant()
    config = TaskAxisConfig(
        kind=frames.kind,
        X_WC=frames.X_WC,
        control_period_s=scenario.control_period_s,
        axial_offset_m=frames.axial_offset_m,
        velocity_lead_s=scenario.servo.velocity_lead_s,
        joint_velocity_limit_rad_s=COMMAND_SPEED_SHARE
        * scenario.hardware_interface.safety.max_joint_speed,
    )
    tip = plant.GetFrameByName(frames.tip_frame, tool)
    path = None
    if scenario.servo.inverse_kinematics == "path":
        path = task_axis_path(plant, tip, scenario, frames)
    sensor = plant.GetFrameByName("ft_frame", tool)
    return TaskAxisAdapter(plant, tip, sensor, config, path, clamp_to_path=not on_robot)


#: How far past its stroke the task axis's joint path reaches (m for a press, rad for a turn),
#: and its grid step: a command beyond is refused (systems/axis_path.py), not extrapolated.
PATH_MARGIN = {TRANSLATION: 0.02, ROTATION: 0.35}
PATH_STEP = {TRANSLATION: 5e-4, ROTATION: 0.01}
_PATHS: dict[tuple, AxisPath] = {}


def task_axis_path(
    plant: MultibodyPlant, tip: Frame, scenario: Scenario, frames: TaskFrames
) -> AxisPath:
    """The joint path of the task's axis over its stroke ± PATH_MARGIN, through the start pose;
    solved once per task placement and process (the same frames give the same path)."""
    stroke = [x for _, x in task_stroke(scenario)]
    margin = PATH_MARGIN[frames.kind]
    x_range = (min(stroke) - margin, max(stroke) + margin)
    # The frames fix the start pose too (start_positions solves it from them alone).
    key = (frames.kind, frames.tip_frame, frames.X_WC.GetAsMatrix4().tobytes(),
           frames.axial_offset_m, frames.x_start, x_range)  # fmt: skip
    if key not in _PATHS:
        q_start = start_positions(scenario)
        _PATHS[key] = solve_axis_path(
            plant,
            tip,
            lambda x: axis_target(frames.kind, frames.X_WC, x, frames.axial_offset_m),
            target_rate(frames.kind == TRANSLATION, frames.X_WC),
            x_range,
            frames.x_start,
            q_start,
            PATH_STEP[frames.kind],
        )
    return _PATHS[key]


def connect_adapter(builder: DiagramBuilder, station: Diagram, adapter: TaskAxisAdapter) -> None:
    """Wire the adapter to the port contract (the hardware interface; the simulated station
    through `connect_sim_adapter`)."""
    for name in ("ur5.position_measured", "ur5.velocity_estimated", "ft.wrench"):
        builder.Connect(station.GetOutputPort(name), adapter.GetInputPort(name))
    builder.Connect(adapter.GetOutputPort("ur5.position"), station.GetInputPort("ur5.position"))


def connect_sim_adapter(
    builder: DiagramBuilder, station: Diagram, adapter: TaskAxisAdapter, control_period_s: float
) -> CommandCycle:
    """Wire the adapter to the simulated station as the robot's controller has it: the joint
    command executed from the next cycle (`next_cycle`, returned)."""
    for name in ("ur5.position_measured", "ur5.velocity_estimated", "ft.wrench"):
        builder.Connect(station.GetOutputPort(name), adapter.GetInputPort(name))
    command = next_cycle(builder, adapter.GetOutputPort("ur5.position"), control_period_s)
    builder.Connect(command.output, station.GetInputPort("ur5.position"))
    return command


#: How long before the next control tick the station's rig hands the tick's joint command to the
#: arm (`next_cycle`): after every update of this tick, before the plant's step at the next.
CYCLE_HANDOVER_S = 1e-6


@dataclass(frozen=True)
class CommandCycle:
    """The joint command as a UR's controller executes it: from its next cycle on (it reads the
    registers once per cycle), one control period after the tick that computed it, as the
    emulated controller does (emulator/controller.py, `start_cycle`).

    A ZeroOrderHold sampling the adapter's command just before each tick: Drake's discrete
    plant, stepping at the tick, then moves the arm under the previous tick's command for the
    whole control period. Its first sample comes a period into the episode, so `reset` sets it
    at each episode's start.
    """

    hold: ZeroOrderHold
    source: OutputPort

    @property
    def output(self) -> OutputPort:
        return self.hold.get_output_port()

    def reset(self, root: Context) -> None:
        """Hold the source's command now (call after the adapter's reset)."""
        value = self.source.Eval(self.source.get_system().GetMyContextFromRoot(root))
        self.hold.SetVectorState(self.hold.GetMyContextFromRoot(root), value)


def next_cycle(builder: DiagramBuilder, port: OutputPort, control_period_s: float) -> CommandCycle:
    """`port`'s joint command executed from the next control cycle (`CommandCycle`)."""
    offset = control_period_s - CYCLE_HANDOVER_S
    hold = builder.AddSystem(ZeroOrderHold(control_period_s, port.size(), offset))
    builder.Connect(port, hold.get_input_port())
    return CommandCycle(hold, port)


def _status_fault(station: SimStation, root: Context) -> str:
    context = station.diagram.GetMyContextFromRoot(root)
    flags = station.diagram.GetOutputPort("station.status").Eval(context)
    return ",".join(name for name, flag in zip(STATUS_FLAGS, flags, strict=True) if flag != 0.0)


@dataclass
class StationRig(SimulatedRig):
    """A built full station under admittance control, with what the iteration runner needs."""

    diagram: Diagram
    learner: ScheduleLearner
    admittance: AdmittanceController
    adapter: TaskAxisAdapter
    station: SimStation
    loggers: dict[str, VectorLogSink]
    reference: np.ndarray
    duration_s: float
    control_period_s: float
    command_cycle: CommandCycle
    has_switch_state: ClassVar[bool] = True

    def start_episode(self, root: Context, iteration: int) -> None:
        """Same initial state every iteration (Assumption 1; the arm off it by the scenario's
        start_pose_scatter_rad, if any); the learner's state is untouched:
        plant (arm at the start pose, switches at rest, e-stop latched for its reset), latch,
        servo and IK state, admittance state, and this iteration's sensor noise."""
        self.station.reset(root, iteration)
        self.adapter.reset(root, self.station.q_start)
        self.command_cycle.reset(root)
        self.admittance.GetMyMutableContextFromRoot(root).SetDiscreteState(np.zeros(2))

    def status_fault(self, root: Context) -> str:
        """Names of the raised station.status flags ("" when none; always "" in sim)."""
        return _status_fault(self.station, root)


def build_station_rig(
    scenario: Scenario,
    method: str,
    reference: np.ndarray,
    u0: np.ndarray,
    meshcat: Meshcat | None = None,
    tuned: TunedBaseline | None = None,
) -> StationRig:
    """Build the rig for one task and one learning method.

    reference: (n + 1, 3) r(t_i) = [v_r, x_r, f_r] at the control period (e.g.
    `reference_samples(station_task_reference(scenario), dt, n)`); u0: the initial admittance
    parameters [b/m, k/m, 1/m] (e.g. load_task(task).u0); tuned: a tuned baseline's values
    (registry.TUNED_METHODS).
    """
    dt = scenario.control_period_s
    reference = np.asarray(reference, dtype=float)
    station = build_sim_station(scenario, meshcat)
    adapter = make_adapter(station)
    builder = DiagramBuilder()
    builder.AddNamedSystem("station", station.diagram)
    builder.AddNamedSystem("task_axis", adapter)
    command = connect_sim_adapter(builder, station.diagram, adapter, dt)
    loop = add_learning_loop(builder, method, u0, reference, dt, adapter, tuned)
    return StationRig(
        diagram=builder.Build(),
        adapter=adapter,
        station=station,
        command_cycle=command,
        **loop.rig_fields(),
    )


@dataclass
class ScriptedRig:
    """The station and adapter driven by an open-loop stroke; logs at the control period."""

    diagram: Diagram
    adapter: TaskAxisAdapter
    station: SimStation
    loggers: dict[str, VectorLogSink]
    duration_s: float
    command_cycle: CommandCycle

    def start_episode(self, root: Context, iteration: int = 0) -> None:
        self.station.reset(root, iteration)
        self.adapter.reset(root, self.station.q_start)
        self.command_cycle.reset(root)


def build_scripted_rig(
    scenario: Scenario, samples: np.ndarray, meshcat: Meshcat | None = None
) -> ScriptedRig:
    """Station + adapter + StrokeSource(samples: (n + 1, 3) [t, x_c, v_c]) + loggers
    (`measured`, `command`, `joint_command`, `switch_state`, `switch_positions`,
    `wrench_ideal`, `wrench`)."""
    dt = scenario.control_period_s
    station = build_sim_station(scenario, meshcat)
    adapter = make_adapter(station)
    builder = DiagramBuilder()
    builder.AddNamedSystem("station", station.diagram)
    builder.AddNamedSystem("task_axis", adapter)
    stroke = builder.AddNamedSystem("stroke", StrokeSource(samples, dt))
    command = connect_sim_adapter(builder, station.diagram, adapter, dt)
    builder.Connect(stroke.get_output_port(), adapter.GetInputPort("command"))
    ports = {
        "measured": adapter.GetOutputPort("measured"),
        "command": stroke.get_output_port(),
        "joint_command": adapter.GetOutputPort("ur5.position"),
        "switch_state": station.diagram.GetOutputPort("switch_state"),
        "switch_positions": station.diagram.GetOutputPort("switch_positions"),
        "wrench_ideal": station.diagram.GetOutputPort("ft.wrench_ideal"),
        "wrench": station.diagram.GetOutputPort("ft.wrench"),
    }
    loggers = {name: LogVectorOutput(port, builder, dt) for name, port in ports.items()}
    duration = float(samples[-1, 0])
    return ScriptedRig(builder.Build(), adapter, station, loggers, duration, command)


def run_scripted(scenario: Scenario, samples: np.ndarray) -> dict[str, np.ndarray]:
    """Play a stroke open loop on the station; the logs as (n + 1, k) arrays (and "t")."""
    rig = build_scripted_rig(scenario, samples)
    simulator = Simulator(rig.diagram)
    root = simulator.get_mutable_context()
    rig.start_episode(root)
    simulator.Initialize()
    simulator.AdvanceTo(rig.duration_s)
    n = len(samples)
    logs = {name: logger.FindLog(root).data().T[:n] for name, logger in rig.loggers.items()}
    logs["t"] = rig.loggers["measured"].FindLog(root).sample_times()[:n]
    return logs
