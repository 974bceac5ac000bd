"""Tests of the F/T sensor model: the compensation math by hand, then the sensor in the station.

In the station the oracle is the plant's own hydroelastic contact result: the force the switch
exerts on the tool, which the gravity-compensated sensor must report (rotated into the sensor
frame) within 2 % while a button is held pressed; in free space it must read ~0 in any pose.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.math import SpatialForce
from pydrake.systems.analysis import Simulator

from station.geometry import make_controller_plant, solve_positions, tip_target
from station.scenario import apply_overrides, load_scenario
from station.sim_station import SimStation, build_sim_station
from systems.ft_sensor import (
    FtSensorConfig,
    FtSensorModel,
    environment_wrench_from_reaction,
    lowpass_alpha,
    noise_table,
    spatial_force_to_wrench,
    tool_weight_wrench,
)

G = np.array([0.0, 0.0, -9.81])
NO_NOISE = "{ft_sensor: {force_noise_std_N: 0.0, torque_noise_std_Nm: 0.0, lowpass_cutoff_hz: 0.0}}"


def test_tool_weight_wrench_by_hand() -> None:
    # Sensor z up: the weight is -m g along z, its moment about the origin is p × F.
    w = tool_weight_wrench(np.eye(3), 0.25, np.array([0.01, 0.0, 0.02]), G)
    np.testing.assert_allclose(w[:3], [0.0, 0.0, -2.4525])
    np.testing.assert_allclose(w[3:], [0.0, 0.01 * 2.4525, 0.0])
    # Sensor turned 90° about x (its y points down): the weight is +m g along y of the sensor.
    R_WS = RotationMatrix.MakeXRotation(math.pi / 2)
    w = tool_weight_wrench(R_WS.inverse().matrix(), 0.25, np.zeros(3), G)
    np.testing.assert_allclose(w[:3], [0.0, -2.4525, 0.0], atol=1e-12)


def test_environment_wrench_balances_reaction_and_weight() -> None:
    weight = np.array([0.0, 0.0, -2.0, 0.1, 0.0, 0.0])
    reaction = np.array([1.0, 0.0, 5.0, -0.1, 0.2, 0.0])  # what the weld does on the tool
    env = environment_wrench_from_reaction(reaction, weight)
    np.testing.assert_allclose(env + reaction + weight, 0.0)
    force = SpatialForce([1.0, 2.0, 3.0], [4.0, 5.0, 6.0])  # (torque, force)
    np.testing.assert_allclose(spatial_force_to_wrench(force), [4, 5, 6, 1, 2, 3])


def test_lowpass_and_noise_are_reproducible() -> None:
    assert lowpass_alpha(0.0, 0.008) == 1.0
    assert lowpass_alpha(40.0, 0.008) == pytest.approx(1.0 - math.exp(-2 * math.pi * 0.32))
    a = noise_table(3, 7, 1000, 0.1, 0.002)
    np.testing.assert_array_equal(a, noise_table(3, 7, 1000, 0.1, 0.002))
    assert not np.allclose(a, noise_table(3, 8, 1000, 0.1, 0.002))  # a fresh draw per iteration
    assert np.std(a[:, :3]) == pytest.approx(0.1, rel=0.1)
    assert np.std(a[:, 3:]) == pytest.approx(0.002, rel=0.1)


def _hold(station: SimStation, q_command: np.ndarray, duration_s: float) -> Simulator:
    simulator = Simulator(station.diagram)
    context = simulator.get_mutable_context()
    station.reset(context)
    station.diagram.GetInputPort("ur5.position").FixValue(context, q_command)
    simulator.AdvanceTo(duration_s)
    return simulator


def _contact_force_on_tool_W(station: SimStation, context) -> np.ndarray:
    """Sum of the hydroelastic and point contact forces on the tool's bodies (world frame)."""
    plant, inspector = station.plant, station.scene_graph.model_inspector()
    tool_bodies = {
        plant.GetBodyByName(name, station.tool).index() for name in ("tool", "ft_sensor")
    }
    results = station.diagram.GetOutputPort("contact_results").Eval(context)
    total = np.zeros(3)
    for i in range(results.num_hydroelastic_contacts()):
        info = results.hydroelastic_contact_info(i)
        # F_Ac_W acts on the body of geometry M; the body of N gets its negative.
        body_m = plant.GetBodyFromFrameId(inspector.GetFrameId(info.contact_surface().id_M()))
        sign = 1.0 if body_m.index() in tool_bodies else -1.0
        total += sign * info.F_Ac_W().translational()
    for i in range(results.num_point_pair_contacts()):
        info = results.point_pair_contact_info(i)
        sign = 1.0 if info.bodyB_index() in tool_bodies else -1.0
        total += sign * info.contact_force()
    return total


def test_sensor_matches_contact_force_while_pressing_a_button() -> None:
    scenario = load_scenario("press_auto_reset", NO_NOISE)
    station = build_sim_station(scenario)
    plant, _, tool = make_controller_plant()
    target = tip_target(station.frames, 3.0e-3)
    q = solve_positions(plant, tool, station.frames.tip_frame, target, station.q_start)
    simulator = _hold(station, q, 0.6)
    context = station.diagram.GetMyContextFromRoot(simulator.get_context())
    contact_W = _contact_force_on_tool_W(station, context)
    assert np.linalg.norm(contact_W) > 3.0  # really pressing (preload 2.5 N)
    plant_context = station.plant.GetMyContextFromRoot(simulator.get_context())
    R_WS = station.plant.GetFrameByName("ft_frame", station.tool).CalcPoseInWorld(plant_context)
    expected_S = R_WS.rotation().inverse() @ contact_W
    for port in ("ft.wrench", "ft.wrench_ideal"):
        measured = station.diagram.GetOutputPort(port).Eval(context)[:3]
        error = np.linalg.norm(measured - expected_S) / np.linalg.norm(expected_S)
        assert error < 0.02, (port, measured, expected_S)
    # The button pushes the tool back along the press axis (-z of the tip frame).
    tip = station.plant.GetFrameByName(station.frames.tip_frame, station.tool)
    z_tip_W = tip.CalcPoseInWorld(plant_context).rotation().col(2)
    assert contact_W @ z_tip_W < -3.0


@pytest.mark.parametrize("rpy_deg", [(0, 0, 0), (0, 60, 0), (90, 0, 30), (-45, 120, -60)])
def test_sensor_reads_zero_in_free_space(rpy_deg: tuple[float, float, float]) -> None:
    scenario = apply_overrides(load_scenario("press_auto_reset"), NO_NOISE)
    station = build_sim_station(scenario)
    # A pose 0.15 m above the box with the tool turned every way: gravity acts along all of the
    # sensor's axes in turn.
    X = RigidTransform(RollPitchYaw(np.radians(rpy_deg)), [-0.45, 0.0, 0.35])
    plant, _, tool = make_controller_plant()
    q = solve_positions(plant, tool, "ft_frame", X, station.q_start)
    station.q_start = q  # start the hold at rest in the pose
    simulator = _hold(station, q, 0.3)
    context = station.diagram.GetMyContextFromRoot(simulator.get_context())
    wrench = station.diagram.GetOutputPort("ft.wrench").Eval(context)
    assert np.abs(wrench[:3]).max() < 0.02, wrench
    assert np.abs(wrench[3:]).max() < 0.002, wrench


def test_sensor_system_bias_lowpass_and_sampling() -> None:
    plant, _, tool = make_controller_plant()
    weld = plant.GetJointByName("ft_weld", tool)
    config = FtSensorConfig(
        sample_period_s=0.008, force_bias_N=[1.0, 0.0, -2.0], torque_bias_Nm=[0.0, 0.1, 0.0],
        lowpass_cutoff_hz=10.0,
    )  # fmt: skip
    sensor = FtSensorModel(plant, weld, config)
    context = plant.CreateDefaultContext()
    # The weld holds the tool up against gravity and the environment pushes with 3 N along x of
    # the sensor frame: F_reaction = -(W_env + W_weight).
    R_WS = weld.frame_on_child().CalcPoseInWorld(context).rotation()
    p_com = weld.child_body().default_spatial_inertia().get_com()  # tool frame = sensor frame
    weight = tool_weight_wrench(R_WS.inverse().matrix(), sensor.tool_mass_kg, p_com, G)
    env = np.array([3.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    reaction = -(env + weight)
    forces = [SpatialForce() for _ in range(plant.num_joints())]
    forces[int(weld.index())] = SpatialForce(reaction[3:], reaction[:3])
    sensor_context = sensor.CreateDefaultContext()
    sensor.GetInputPort("reaction_forces").FixValue(sensor_context, forces)
    sensor.GetInputPort("plant_state").FixValue(
        sensor_context, plant.GetPositionsAndVelocities(context)
    )
    np.testing.assert_allclose(
        sensor.GetOutputPort("wrench_ideal").Eval(sensor_context), env, atol=1e-9
    )
    simulator = Simulator(sensor, sensor_context)
    alpha = lowpass_alpha(10.0, 0.008)
    target = env + np.array([1.0, 0.0, -2.0, 0.0, 0.1, 0.0])
    for k in range(1, 6):
        simulator.AdvanceTo(0.008 * (k - 1) + 1e-6)  # k samples taken (at 0, 8, ... ms)
        expected = target * (1.0 - (1.0 - alpha) ** k)
        np.testing.assert_allclose(sensor.GetOutputPort("wrench").Eval(sensor_context), expected)


def test_the_noise_restarts_mid_trial_where_that_trial_s_draw_is() -> None:
    """restart_noise(iteration, n): the next sample carries sample n of that iteration's draw,
    as the simulated station's trial would at that sample (the emulated UR's sensor starts a
    client's trial this way, after the trial's first samples went out)."""
    scenario = load_scenario("press_auto_reset", "{ft_sensor: {lowpass_cutoff_hz: 0.0}}")
    station = build_sim_station(scenario)
    simulator = _hold(station, station.q_start, 0.02)  # the samples at 0, 8 and 16 ms taken
    context = simulator.get_mutable_context()
    sensor_context = station.sensor.GetMyMutableContextFromRoot(context)
    station.sensor.restart_noise(sensor_context, 5, 3)
    simulator.AdvanceTo(0.03)  # one sample more, at 24 ms
    c = scenario.ft_sensor
    expected = noise_table(c.noise_seed, 5, c.noise_table_samples, c.force_noise_std_N,
                           c.torque_noise_std_Nm)[3]  # fmt: skip
    wrench = station.diagram.GetOutputPort("ft.wrench").Eval(context)
    ideal = station.diagram.GetOutputPort("ft.wrench_ideal").Eval(context)
    np.testing.assert_allclose(wrench - ideal, expected, atol=1e-9)
    assert np.max(np.abs(expected)) > 10 * 1e-9  # the draw is not nothing


def test_a_quiet_sensor_reads_the_physics_alone_until_its_noise_restarts() -> None:
    """quiet(): no noise from the next sample on (the emulated UR's sensor between a client's
    trials, so that the client's tare is the same in every run); restart_noise brings it back."""
    scenario = load_scenario("press_auto_reset", "{ft_sensor: {lowpass_cutoff_hz: 0.0}}")
    station = build_sim_station(scenario)
    simulator = _hold(station, station.q_start, 0.01)
    context = simulator.get_mutable_context()
    sensor_context = station.sensor.GetMyMutableContextFromRoot(context)

    def noise() -> np.ndarray:
        wrench = station.diagram.GetOutputPort("ft.wrench").Eval(context)
        return wrench - station.diagram.GetOutputPort("ft.wrench_ideal").Eval(context)

    assert np.max(np.abs(noise())) > 1e-6  # noisy before
    station.sensor.quiet(sensor_context)
    for t in (0.02, 0.05, 0.1):
        simulator.AdvanceTo(t)
        np.testing.assert_allclose(noise(), 0.0, atol=1e-9)
    station.sensor.restart_noise(sensor_context, 2, 0)
    simulator.AdvanceTo(0.11)
    assert np.max(np.abs(noise())) > 1e-6
