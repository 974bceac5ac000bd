"""Real-time factors of the full simulated station, with and without our systems in the loop.

`station_realtime_factors()` measures, in one process, for each of the four tasks:

- `rtf_full`: a full station episode with contact (build_station_rig + IterationRunner.run_episode:
  plant, switch mechanics, F/T sensor, gravity feed-forward, servo smoothing, task-axis
  measurement, the joint path's lookup, admittance, learner, reference, loggers);
  `rtf_full_differential`, `overhead_differential`: the same with Drake's differential IK
  working every tick instead of the lookup (`servo.inverse_kinematics: differential`);
- `rtf_plant`: the same scene (the station's own plant and scene graph, `add_station_plant`) with
  the plant alone under a constant command: the PD servo's desired state held at the joint angles
  of the stroke's deepest point and the gravity torques of that pose fed as constants, started
  from the task's start pose (the arm moves into contact within ~0.1 s and stays there);
- `overhead`: time of the full episode over the plant-alone run, minus 1 (the target: <= 0.5);
- `rtf_plant_replay`, `overhead_vs_replay`: the plant alone replaying the joint command the
  controllers produced in that episode (recorded per tick, held in between), still without the
  switch springs (a pressed button then stays down);
- `rtf_replay_with_switches`, `overhead_vs_replay_with_switches`: the same replay with the switch
  mechanics (Python) in, as the station has them: the closest to the episode's own physics;
- `rtf_plant_with_ik`, `overhead_ik_only`: the plant-alone run with the station's differential
  IK (`TaskAxisAdapter`'s DifferentialInverseKinematicsIntegrator, same parameters, on the
  controller plant) running every control tick beside it, toward the tip pose of the stroke's
  deepest point, its output unused (so the physics are the plant-alone run's): C++ systems only,
  so `overhead_ik_only` is the share of the 50 % budget that Drake's IK alone takes in the loop,
  a floor that no work on our Python systems can go under.

Reading them: a held command is a nearly static contact that SAP solves in few iterations, and
without the springs a press hardly moves the switch; the switch springs' explicit forces make
every step of a press costlier. So `overhead` counts some plant work as ours (the presses'
plant costs ~25-50 % more with the springs and the moving contact than under a held command),
and `overhead_vs_replay_with_switches` is a fairer split of controllers vs physics, though
not exact either (the replay is the IK's output per tick as the servo got it, but the
constant gravity torques and the missing closed loop leave a slightly different contact
history).

The RTFs are simulated time over this process's CPU time ("on one core": much less sensitive
than wall time to other processes on the machine, though cache and memory contention still
slow it; `*_wall` are the wall-clock ones). Every figure is the best of `repeats` runs after a
warm-up run (the first episode pays for the hydroelastic meshes' set-up and Python's first
calls), with the kinds of run interleaved so that a changing background load hits all alike.
`python -m benchmarks.station_bench` prints the JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.inverse_kinematics import DifferentialInverseKinematicsIntegrator
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context, Diagram, DiagramBuilder, EventStatus
from pydrake.systems.primitives import (
    ConstantValueSource,
    ConstantVectorSource,
    LinearSystem,
    TrajectorySource,
)
from pydrake.trajectories import PiecewisePolynomial

from station.geometry import (
    make_controller_plant,
    solve_positions,
    start_positions,
    task_frames,
    tip_target,
)
from station.iteration_runner import IterationRunner
from station.scenario import Scenario, load_scenario
from station.sim_station import add_station_plant, servo_smoothing_filter, station_switch_config
from station.station_rig import (
    StationRig,
    build_station_rig,
    reference_samples,
    station_task_reference,
)
from station.tasks import load_task
from systems.switches import SwitchBoxMechanics, add_switch_box_mechanics
from systems.task_axis import TaskAxisConfig, make_diff_ik_parameters

TASKS = ("press_auto_reset", "twist_gear_knob", "press_estop", "reset_estop")


def _clock() -> tuple[float, float]:
    return time.process_time(), time.perf_counter()


def _elapsed(start: tuple[float, float]) -> tuple[float, float]:
    cpu, wall = _clock()
    return cpu - start[0], wall - start[1]


def _reference(scenario: Scenario) -> np.ndarray:
    dt = scenario.control_period_s
    table = station_task_reference(scenario, "law")
    return reference_samples(table, dt, int(round(table[-1, 0] / dt)))


def _deepest_target(scenario: Scenario, reference: np.ndarray) -> RigidTransform:
    """The tip's pose at the reference's extreme x (the bottom of a press, the end of a twist),
    at the task's axial offset: a pose in contact."""
    x_max = float(reference[np.argmax(np.abs(reference[:, 1])), 1])
    return tip_target(task_frames(scenario), x_max)


def _deepest_command(scenario: Scenario, reference: np.ndarray) -> np.ndarray:
    """Joint angles of the tip at `_deepest_target`."""
    plant, _, tool = make_controller_plant()
    return solve_positions(
        plant,
        tool,
        task_frames(scenario).tip_frame,
        _deepest_target(scenario, reference),
        seed=start_positions(scenario),
    )


@dataclass
class PlantAlone:
    """The station's plant with the servo smoothing and a constant command only (and, if asked,
    the differential IK running idle beside it)."""

    diagram: Diagram
    plant: MultibodyPlant
    ur5: ModelInstanceIndex
    box: ModelInstanceIndex
    servo: LinearSystem
    mechanics: SwitchBoxMechanics | None = None
    ik: DifferentialInverseKinematicsIntegrator | None = None
    ik_plant: MultibodyPlant | None = None  # the controller plant the IK keeps a reference to

    def episode_time_s(
        self,
        simulator: Simulator,
        q_start: np.ndarray,
        duration_s: float,
        estop_latched: bool = False,
    ) -> tuple[float, float]:
        """(CPU, wall) time of one run from the start pose at rest, switches at rest (the e-stop
        latched if asked and the switch mechanics are in)."""
        root = simulator.get_mutable_context()
        root.SetTime(0.0)
        plant, context = self.plant, self.plant.GetMyMutableContextFromRoot(root)
        plant.SetPositions(context, self.box, np.zeros(plant.num_positions(self.box)))
        plant.SetVelocities(context, self.box, np.zeros(plant.num_velocities(self.box)))
        if self.mechanics is not None:
            self.mechanics.set_estop_latched(
                self.mechanics.GetMyMutableContextFromRoot(root), estop_latched, plant, context
            )
        plant.SetPositions(context, self.ur5, q_start)
        plant.SetVelocities(context, self.ur5, np.zeros(plant.num_velocities(self.ur5)))
        self.servo.GetMyMutableContextFromRoot(root).SetDiscreteState(q_start)
        if self.ik is not None:
            self.ik.SetPositions(self.ik.GetMyMutableContextFromRoot(root), q_start)
        start = _clock()
        simulator.Initialize()
        simulator.AdvanceTo(duration_s)
        return _elapsed(start)


def build_plant_alone(
    scenario: Scenario,
    q_command: np.ndarray,
    replay: PiecewisePolynomial | None = None,
    switch_springs: bool = False,
    ik_target: RigidTransform | None = None,
) -> PlantAlone:
    """Plant + scene graph + servo smoothing, the command q_command (or the recorded joint
    command `replay`, held between ticks) and the gravity torques of q_command held constant
    (the arm moves by millimetres or a wrist turn, so they hardly change). Only C++ systems,
    unless `switch_springs` adds the switch box mechanics (Python) as the station has them.

    With `ik_target`, the station's differential IK (the TaskAxisAdapter's integrator, same
    parameters) runs beside them every control tick toward that tip pose from the start pose,
    its output unused: the physics are exactly the run without it, so the difference in time is
    what the IK costs in the loop (its caches cold from the contact solve, as in an episode)."""
    builder = DiagramBuilder()
    plant, _, ur5, _, box, effort = add_station_plant(builder, scenario)
    mechanics = None
    if switch_springs:
        mechanics = add_switch_box_mechanics(builder, plant, box, station_switch_config(scenario))
    servo = builder.AddSystem(
        servo_smoothing_filter(
            6, scenario.servo.lookahead_time_constant_s, scenario.plant_config.time_step
        )
    )
    command = builder.AddSystem(
        ConstantVectorSource(q_command) if replay is None else TrajectorySource(replay)
    )
    builder.Connect(command.get_output_port(), servo.get_input_port())
    controller, _, tool = make_controller_plant()
    ik = None
    if ik_target is not None:
        frames = task_frames(scenario)
        config = TaskAxisConfig(
            kind=frames.kind, X_WC=frames.X_WC, control_period_s=scenario.control_period_s
        )
        ik = builder.AddSystem(
            DifferentialInverseKinematicsIntegrator(
                controller,
                controller.world_frame(),
                controller.GetFrameByName(frames.tip_frame, tool),
                scenario.control_period_s,
                make_diff_ik_parameters(controller, config),
            )
        )
        target = builder.AddSystem(ConstantValueSource(AbstractValue.Make(ik_target)))
        builder.Connect(target.get_output_port(), ik.GetInputPort("X_AE_desired"))
    builder.Connect(servo.get_output_port(), plant.get_desired_state_input_port(ur5))
    controller_context = controller.CreateDefaultContext()
    controller.SetPositions(controller_context, q_command)
    tau = -controller.CalcGravityGeneralizedForces(controller_context)
    gravity = builder.AddSystem(ConstantVectorSource(np.clip(tau, -effort, effort)))
    builder.Connect(gravity.get_output_port(), plant.get_actuation_input_port(ur5))
    return PlantAlone(
        builder.Build(), plant, ur5, box, servo, mechanics, ik, controller if ik else None
    )


def _recorded_command(runner: IterationRunner, rig: StationRig) -> PiecewisePolynomial:
    """The joint command of one episode, one sample per control tick (an untimed run)."""
    port = rig.adapter.GetOutputPort("ur5.position")
    context = rig.adapter.GetMyContextFromRoot(runner.context)
    dt = rig.control_period_s
    samples: dict[int, np.ndarray] = {}

    def record(root: Context) -> EventStatus:
        # The last value seen within a tick is the IK's output after that tick's update, what
        # the servo is commanded from then until the next tick.
        samples[int(math.floor(root.get_time() / dt + 1e-9))] = port.Eval(context).copy()
        return EventStatus.Succeeded()

    runner.simulator.set_monitor(record)
    runner.run_episode(0)
    runner.simulator.clear_monitor()
    ticks = sorted(samples)
    return PiecewisePolynomial.ZeroOrderHold(
        np.array(ticks, dtype=float) * dt, np.column_stack([samples[k] for k in ticks])
    )


def task_realtime_factors(task: str, method: str = "sg_ilc", repeats: int = 3) -> dict:
    """RTF of one task's full episode and of the plant alone (see the module docstring)."""
    scenario = load_scenario(task)
    reference = _reference(scenario)
    rig = build_station_rig(scenario, method, reference, load_task(task).u0)
    runner = IterationRunner(rig)
    duration = rig.duration_s
    differential = load_scenario(task, "{servo: {inverse_kinematics: differential}}")
    differential_runner = IterationRunner(
        build_station_rig(differential, method, reference, load_task(task).u0)
    )

    q_start = rig.station.q_start
    q_deep = _deepest_command(scenario, reference)
    alone_rig = build_plant_alone(scenario, q_deep)
    plant_sim = Simulator(alone_rig.diagram)
    recorded = _recorded_command(runner, rig)
    replay_rig = build_plant_alone(scenario, q_deep, recorded)
    replay_sim = Simulator(replay_rig.diagram)
    springs_rig = build_plant_alone(scenario, q_deep, recorded, switch_springs=True)
    springs_sim = Simulator(springs_rig.diagram)
    ik_rig = build_plant_alone(scenario, q_deep, ik_target=_deepest_target(scenario, reference))
    ik_sim = Simulator(ik_rig.diagram)

    def full() -> tuple[float, float]:
        start = _clock()
        runner.run_episode(0)
        return _elapsed(start)

    def full_differential() -> tuple[float, float]:
        start = _clock()
        differential_runner.run_episode(0)
        return _elapsed(start)

    def alone() -> tuple[float, float]:
        return alone_rig.episode_time_s(plant_sim, q_start, duration)

    def replay() -> tuple[float, float]:
        return replay_rig.episode_time_s(replay_sim, q_start, duration)

    def springs() -> tuple[float, float]:
        return springs_rig.episode_time_s(springs_sim, q_start, duration, latched)

    def with_ik() -> tuple[float, float]:
        return ik_rig.episode_time_s(ik_sim, q_start, duration)

    latched = task == "reset_estop"
    full(), full_differential(), alone(), replay(), springs(), with_ik()  # warm-up
    runs_full, runs_plant, runs_replay, runs_springs, runs_ik = [], [], [], [], []
    runs_differential = []
    for _ in range(repeats):
        runs_full.append(full())
        runs_differential.append(full_differential())
        runs_plant.append(alone())
        runs_replay.append(replay())
        runs_springs.append(springs())
        runs_ik.append(with_ik())
    cpu_full, cpu_plant = min(r[0] for r in runs_full), min(r[0] for r in runs_plant)
    wall_full, wall_plant = min(r[1] for r in runs_full), min(r[1] for r in runs_plant)
    cpu_replay = min(r[0] for r in runs_replay)
    cpu_springs = min(r[0] for r in runs_springs)
    cpu_ik = min(r[0] for r in runs_ik)
    cpu_differential = min(r[0] for r in runs_differential)
    return {
        "duration_s": duration,
        "cpu_full_s": cpu_full,
        "cpu_plant_s": cpu_plant,
        "rtf_full": duration / cpu_full,
        "rtf_plant": duration / cpu_plant,
        "overhead": cpu_full / cpu_plant - 1.0,
        "rtf_full_differential": duration / cpu_differential,
        "overhead_differential": cpu_differential / cpu_plant - 1.0,
        "wall_full_s": wall_full,
        "wall_plant_s": wall_plant,
        "rtf_full_wall": duration / wall_full,
        "rtf_plant_wall": duration / wall_plant,
        "cpu_plant_replay_s": cpu_replay,
        "rtf_plant_replay": duration / cpu_replay,
        "overhead_vs_replay": cpu_full / cpu_replay - 1.0,
        "cpu_replay_with_switches_s": cpu_springs,
        "rtf_replay_with_switches": duration / cpu_springs,
        "overhead_vs_replay_with_switches": cpu_full / cpu_springs - 1.0,
        "cpu_plant_with_ik_s": cpu_ik,
        "rtf_plant_with_ik": duration / cpu_ik,
        "overhead_ik_only": cpu_ik / cpu_plant - 1.0,
    }


def station_realtime_factors(
    method: str = "sg_ilc", repeats: int = 3, tasks: tuple[str, ...] = TASKS
) -> dict:
    """{task: {rtf_full, rtf_plant, overhead, ...}} for every task, measured in this process."""
    return {task: task_realtime_factors(task, method, repeats) for task in tasks}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--method", default="sg_ilc")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--tasks", nargs="*", default=list(TASKS))
    args = parser.parse_args()
    report = {
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
        "method": args.method,
        "tasks": station_realtime_factors(args.method, args.repeats, tuple(args.tasks)),
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
