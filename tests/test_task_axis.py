"""Tests of the task-axis adapter: the 1-D coordinates by hand, then the Drake systems with fixed
inputs on the controller plant (UR5 + tool, no switch box).

Oracles: poses built independently with RigidTransform algebra (the contact pose moved along or
turned about its z axis) and joint angles from Drake's InverseKinematics for them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.analysis import Simulator

from station.geometry import make_controller_plant, solve_positions, task_frames, tip_target
from station.scenario import load_scenario
from systems.task_axis import (
    ROTATION,
    TRANSLATION,
    TaskAxisAdapter,
    TaskAxisConfig,
    TaskAxisMeasurement,
    axis_force,
    axis_position,
    axis_target,
    axis_velocity,
)


def test_axis_coordinates_by_hand() -> None:
    X_WC = RigidTransform(RotationMatrix.MakeYRotation(math.pi), [0.1, 0.2, 0.3])  # z_C = -z_W
    X_WT = RigidTransform(X_WC.rotation(), [0.1, 0.2, 0.3 - 0.004])  # 4 mm down: 4 mm in
    assert axis_position(TRANSLATION, X_WC, X_WT) == pytest.approx(0.004)
    turned = X_WC @ RigidTransform(RotationMatrix.MakeZRotation(0.7), [0, 0, 0])
    assert axis_position(ROTATION, X_WC, turned) == pytest.approx(0.7)
    assert axis_position(ROTATION, X_WC, axis_target(ROTATION, X_WC, 1.6)) == pytest.approx(1.6)
    z_C = X_WC.rotation().col(2)
    V = np.array([0.0, 0.0, -2.0, 0.0, 0.0, -0.01])  # [ω; v] world
    assert axis_velocity(TRANSLATION, z_C, V) == pytest.approx(0.01)
    assert axis_velocity(ROTATION, z_C, V) == pytest.approx(2.0)
    # A push back against the press (+z_W on the tool): f < 0. A torque about the axis through
    # the tip from a sideways force at a lever arm: T = r × F.
    wrench_S = np.array([0.0, 0.0, 3.0, 0.0, 0.0, 0.0])
    assert axis_force(TRANSLATION, z_C, wrench_S, np.eye(3), np.zeros(3), np.zeros(3)) == -3.0
    sideways = np.array([0.0, 1.0, 0.0, 0.0, 0.0, 0.0])  # +y at the sensor, 0.1 m +x of the tip
    f = axis_force(ROTATION, z_C, sideways, np.eye(3), np.array([0.1, 0, 0]), np.zeros(3))
    assert f == pytest.approx(-0.1)  # (0.1 x) × (1 y) = 0.1 z_W, about z_C = -z_W
    # The target moves along / turns about z_C (plus the axial depth for rotations).
    X = axis_target(TRANSLATION, X_WC, 0.003)
    np.testing.assert_allclose(X.translation(), [0.1, 0.2, 0.297], atol=1e-12)
    X = axis_target(ROTATION, X_WC, 0.0, axial_offset_m=0.002)
    np.testing.assert_allclose(X.translation(), [0.1, 0.2, 0.298], atol=1e-12)


def _adapter(task: str) -> tuple[TaskAxisAdapter, object, object, object]:
    scenario = load_scenario(task)
    frames = task_frames(scenario)
    plant, _, tool = make_controller_plant()
    config = TaskAxisConfig(frames.kind, frames.X_WC, scenario.control_period_s,
                            frames.axial_offset_m)  # fmt: skip
    tip = plant.GetFrameByName(frames.tip_frame, tool)
    adapter = TaskAxisAdapter(plant, tip, plant.GetFrameByName("ft_frame", tool), config)
    return adapter, plant, tool, frames


@pytest.mark.parametrize(
    "task,x", [("press_auto_reset", 2.0e-3), ("press_estop", -1.5e-3), ("twist_gear_knob", 0.6)]
)
def test_measured_x_of_a_known_configuration(task: str, x: float) -> None:
    adapter, plant, tool, frames = _adapter(task)
    q = solve_positions(plant, tool, frames.tip_frame, tip_target(frames, x))
    context = adapter.CreateDefaultContext()
    adapter.GetInputPort("ur5.position_measured").FixValue(context, q)
    adapter.GetInputPort("ur5.velocity_estimated").FixValue(context, np.zeros(6))
    adapter.GetInputPort("ft.wrench").FixValue(context, np.zeros(6))
    adapter.GetInputPort("command").FixValue(context, np.zeros(2))
    v, x_measured, f = adapter.GetOutputPort("measured").Eval(context)
    assert x_measured == pytest.approx(x, abs=1e-6)
    assert v == 0.0 and f == 0.0


def test_measured_velocity_is_the_tip_rate_along_the_axis() -> None:
    adapter, plant, tool, frames = _adapter("press_auto_reset")
    measurement: TaskAxisMeasurement = adapter.measurement
    q0 = solve_positions(plant, tool, frames.tip_frame, tip_target(frames, 0.0))
    q1 = solve_positions(plant, tool, frames.tip_frame, tip_target(frames, 1e-4), q0)
    v_joint = (q1 - q0) / 0.01  # the joint rates that move the tip 0.1 mm in 10 ms
    v, _, _ = measurement.measure(q0, v_joint, np.zeros(6))
    assert v == pytest.approx(0.01, rel=2e-3)


@pytest.mark.parametrize(
    "task,x_c", [("press_auto_reset", 3.0e-3), ("twist_gear_knob", 0.5), ("reset_estop", 0.3)]
)
def test_commanded_x_moves_the_tip_along_the_axis(task: str, x_c: float) -> None:
    adapter, plant, tool, frames = _adapter(task)
    q_start = solve_positions(plant, tool, frames.tip_frame, tip_target(frames, 0.0))
    simulator = Simulator(adapter)
    context = simulator.get_mutable_context()
    adapter.reset(context, q_start)
    adapter.GetInputPort("ur5.position_measured").FixValue(context, q_start)
    adapter.GetInputPort("ur5.velocity_estimated").FixValue(context, np.zeros(6))
    adapter.GetInputPort("ft.wrench").FixValue(context, np.zeros(6))
    adapter.GetInputPort("command").FixValue(context, np.array([x_c, 0.0]))
    simulator.AdvanceTo(0.5)  # the IK integrates towards the target within its speed limits
    q = adapter.GetOutputPort("ur5.position").Eval(context)
    plant_context = plant.CreateDefaultContext()
    plant.SetPositions(plant_context, q)
    X_WT = plant.GetFrameByName(frames.tip_frame, tool).CalcPoseInWorld(plant_context)
    expected = tip_target(frames, x_c)  # includes the constant axial depth of the e-stop reset
    assert axis_position(frames.kind, frames.X_WC, X_WT) == pytest.approx(x_c, abs=1e-6)
    # The other five DoF are held at the task pose.
    np.testing.assert_allclose(X_WT.translation(), expected.translation(), atol=1e-6)
    angle = (X_WT.rotation().inverse() @ expected.rotation()).ToAngleAxis().angle()
    assert abs(angle) < 1e-5


def test_pressing_into_the_switch_gives_negative_f() -> None:
    adapter, plant, tool, frames = _adapter("press_auto_reset")
    q = solve_positions(plant, tool, frames.tip_frame, tip_target(frames, 1e-3))
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    X_WS = plant.GetFrameByName("ft_frame", tool).CalcPoseInWorld(context)
    # The switch pushes the tool back out along -z_C with 4 N: in the sensor frame that is...
    force_S = X_WS.rotation().inverse() @ (-4.0 * frames.X_WC.rotation().col(2))
    _, _, f = adapter.measurement.measure(q, np.zeros(6), np.concatenate([force_S, np.zeros(3)]))
    assert f == pytest.approx(-4.0)
    # ...and the knob resisting a positive twist pushes the prong back: a negative torque.
    adapter, plant, tool, frames = _adapter("twist_gear_knob")
    q = solve_positions(plant, tool, frames.tip_frame, tip_target(frames, 0.2))
    plant.SetPositions(context := plant.CreateDefaultContext(), q)
    X_WS = plant.GetFrameByName("ft_frame", tool).CalcPoseInWorld(context)
    torque_S = X_WS.rotation().inverse() @ (-0.1 * frames.X_WC.rotation().col(2))
    wrench = np.concatenate([np.zeros(3), torque_S])
    assert adapter.measurement.measure(q, np.zeros(6), wrench)[2] == pytest.approx(-0.1)
    assert frames.kind == ROTATION
