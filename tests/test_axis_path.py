"""The task axis's joint path (systems/axis_path.py): exact on the axis, looked up per tick, and
never extrapolated: a command beyond it is refused by the safety supervisor."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from station.geometry import make_controller_plant, start_positions, task_frames
from station.scenario import load_scenario
from station.station_rig import (
    COMMAND_SPEED_SHARE,
    PATH_MARGIN,
    run_scripted,
    stroke_samples,
    task_axis_path,
    task_stroke,
)
from systems import safety_supervisor as ss
from systems.axis_path import AxisPathLookup, pose_error
from systems.task_axis import axis_target

TASKS = ["press_auto_reset", "twist_gear_knob", "press_estop", "reset_estop"]


def path_pose(plant, tip, path, x: float):
    """The tip's pose at the path's joint positions for x (forward kinematics)."""
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, path.positions(x))
    return plant.CalcRelativeTransform(context, plant.world_frame(), tip)


def _task_path(task: str):
    scenario = load_scenario(task)
    plant, _, tool = make_controller_plant()
    frames = task_frames(scenario)
    tip = plant.GetFrameByName(frames.tip_frame, tool)
    return scenario, frames, plant, tip, task_axis_path(plant, tip, scenario, frames)


@pytest.mark.parametrize("task", TASKS)
def test_the_path_puts_the_tip_on_the_task_axis_over_the_stroke_and_its_margin(task: str):
    scenario, frames, plant, tip, path = _task_path(task)
    stroke = [x for _, x in task_stroke(scenario)]
    margin = PATH_MARGIN[frames.kind]
    assert path.x_min <= min(stroke) - margin and path.x_max >= max(stroke) + margin
    # Between the grid points too (the spline), not only at them.
    xs = np.linspace(path.x_min, path.x_max, 997)
    errors = np.array([
        pose_error(axis_target(frames.kind, frames.X_WC, x, frames.axial_offset_m),
                   path_pose(plant, tip, path, x))
        for x in xs
    ])  # fmt: skip
    assert np.abs(errors[:, :3]).max() < 1e-5  # rad
    assert np.abs(errors[:, 3:]).max() < 1e-6  # m
    # The branch through the start pose, not another solution of the same poses.
    start = path.positions(frames.x_start)
    np.testing.assert_allclose(start, start_positions(scenario), atol=0.05)


def test_a_command_beyond_the_path_is_refused_by_the_supervisor_not_extrapolated():
    _, _, _, _, path = _task_path("press_auto_reset")
    lookup = AxisPathLookup(path, 0.008)
    context = lookup.CreateDefaultContext()
    commands = {"inside": path.x_max - 1e-4, "beyond": path.x_max + 1e-4}
    outputs = {}
    for name, x_c in commands.items():
        lookup.GetInputPort("command").FixValue(context, [x_c, 0.0])
        state = lookup.EvalUniquePeriodicDiscreteUpdate(context)
        context.SetDiscreteState(state)
        outputs[name] = lookup.GetOutputPort("joint_positions").Eval(context).copy()
    np.testing.assert_allclose(outputs["inside"], path.positions(commands["inside"]))
    assert np.all(np.isnan(outputs["beyond"]))

    supervisor = ss.SafetySupervisor(ss.SafetyConfig())
    simulator = Simulator(supervisor)
    root = simulator.get_mutable_context()
    q = outputs["inside"]
    for port, value in (
        ("ur5.position_command", outputs["beyond"]),
        ("ur5.position_measured", q),
        ("ur5.velocity_estimated", np.zeros(6)),
        ("ft.wrench", np.zeros(6)),
        ("station.status", np.zeros(ss.STATUS_SIZE)),
    ):
        supervisor.GetInputPort(port).FixValue(root, value)  # fmt: skip
    simulator.Initialize()
    assert supervisor.GetOutputPort("tripped").Eval(root)[0] == 1.0
    assert "non-finite command" in ss.fault_names(supervisor.GetOutputPort("fault").Eval(root))[0]
    assert np.all(np.isfinite(supervisor.GetOutputPort("ur5.position").Eval(root)))  # a hold


def test_in_simulation_a_command_beyond_the_path_stops_at_its_end():
    """The simulated station has no supervisor and its plant takes no NaN: a stroke commanded
    past the path's end runs to the end and stays there."""
    scenario, frames, _, _, path = _task_path("press_auto_reset")
    lookup = AxisPathLookup(path, 0.008, clamp=True)
    context = lookup.CreateDefaultContext()
    lookup.GetInputPort("command").FixValue(context, [path.x_max + 0.01, 0.0])
    context.SetDiscreteState(lookup.EvalUniquePeriodicDiscreteUpdate(context))
    end = lookup.GetOutputPort("joint_positions").Eval(context)
    np.testing.assert_array_equal(end, path.positions(path.x_max))
    beyond = [(0.0, frames.x_start), (0.5, frames.x_start), (1.5, path.x_max + 0.01)]
    log = run_scripted(scenario, stroke_samples(beyond, 0.008))
    assert np.all(np.isfinite(log["measured"]))


def test_the_path_and_the_differential_ik_press_the_button_alike():
    """The scripted press through either joint command: the same switch events, the tip within
    a few micrometres (the integrator's QP solves to its tolerance; the path is exact)."""
    logs = {}
    for mode in ("path", "differential"):
        scenario = load_scenario("press_auto_reset", f"{{servo: {{inverse_kinematics: {mode}}}}}")
        logs[mode] = run_scripted(scenario, stroke_samples(task_stroke(scenario), 0.008))
    for name in ("switch_state",):
        np.testing.assert_array_equal(logs["path"][name], logs["differential"][name])
    x = {mode: log["measured"][:, 1] for mode, log in logs.items()}
    assert np.max(np.abs(x["path"] - x["differential"])) < 2e-5


@pytest.mark.parametrize("task", TASKS)
def test_the_joint_command_s_speed_bound_leaves_room_for_the_task_s_own_stroke(task: str):
    """The joint command is bounded below the supervisor's limit (COMMAND_SPEED_SHARE): the
    stroke's own joint speed must sit under that bound with room for a stiff admittance."""
    scenario, _, _, _, path = _task_path(task)
    samples = stroke_samples(task_stroke(scenario), scenario.control_period_s)
    q = np.array([path.positions(x) for x in samples[:, 1]])
    speed = np.max(np.abs(np.diff(q, axis=0))) / scenario.control_period_s
    bound = COMMAND_SPEED_SHARE * scenario.hardware_interface.safety.max_joint_speed
    assert speed * 1.3 < bound, speed


def _step_through(lookup: AxisPathLookup, q0: np.ndarray, x_c: float, ticks: int) -> np.ndarray:
    """The lookup's joint command over `ticks` control ticks (q0 first) for a constant x_c."""
    context = lookup.CreateDefaultContext()
    lookup.set_positions(context, q0)
    lookup.GetInputPort("command").FixValue(context, [x_c, 0.0])
    out = [q0]
    for _ in range(ticks):
        context.SetDiscreteState(lookup.EvalUniquePeriodicDiscreteUpdate(context))
        out.append(lookup.GetOutputPort("joint_positions").Eval(context).copy())
    return np.array(out)


def test_the_lookup_follows_a_jump_no_faster_than_its_joint_and_axis_speed_bounds():
    """A command 0.3 rad ahead (a switch giving way under a soft admittance): the joints move
    at most at their bound, the axis at most at its own, and the command arrives exactly."""
    _, frames, _, _, path = _task_path("reset_estop")
    dt, q0, x_c = 0.008, path.positions(frames.x_start), frames.x_start + 0.3
    unbounded = _step_through(AxisPathLookup(path, dt), q0, x_c, 1)
    assert np.max(np.abs(unbounded[1] - q0)) / dt > 20.0
    for joint_bound, axis_bound in ((1.8, math.inf), (math.inf, 0.5), (1.8, 0.5)):
        lookup = AxisPathLookup(path, dt, max_joint_speed_rad_s=joint_bound,
                                max_axis_speed=axis_bound)  # fmt: skip
        q = _step_through(lookup, q0, x_c, 200)
        speed = np.max(np.abs(np.diff(q, axis=0)), axis=1) / dt
        assert speed.max() <= joint_bound * 1.01, speed.max()
        np.testing.assert_allclose(q[-1], path.positions(x_c), atol=1e-12)
        # At the bound, not short of it: the shortest way there that the bounds allow.
        arrived = int(np.argmax(np.all(np.abs(q - q[-1]) < 1e-12, axis=1)))
        steepest = np.max(np.abs(path.slope), axis=1).max()
        fastest = min(axis_bound, joint_bound / steepest)
        assert arrived <= math.ceil(0.3 / (fastest * dt) * 1.2) + 1, arrived


@pytest.mark.parametrize("mode", ["path", "differential"])
def test_a_command_that_jumps_is_followed_below_the_supervisor_s_joint_speed_limit(mode: str):
    """The e-stop reset's stroke with a 0.3 rad jump in its command, on the station, through
    either joint command: never faster than COMMAND_SPEED_SHARE of the scenario's limit."""
    scenario = load_scenario("reset_estop", f"{{servo: {{inverse_kinematics: {mode}}}}}")
    frames, dt = task_frames(scenario), scenario.control_period_s
    x0 = frames.x_start
    jump = [(0.0, x0), (0.3, x0), (0.3 + dt, x0 + 0.3), (0.8, x0 + 0.3)]
    log = run_scripted(scenario, stroke_samples(jump, dt))
    speed = np.max(np.abs(np.diff(log["joint_command"], axis=0)), axis=1) / dt
    bound = COMMAND_SPEED_SHARE * scenario.hardware_interface.safety.max_joint_speed
    assert speed[1:].max() <= bound * 1.01, speed.max()
    assert speed[1:].max() > 0.5 * bound  # it did ask for more, and moved at the bound
