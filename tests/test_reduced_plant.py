"""ReducedContactPlant alone: the servo lag, the environment's sign, the seeded noise."""

import numpy as np
import pytest

from systems.reduced_plant import (
    PAPER,
    ReducedContactPlant,
    ReducedPlantConfig,
    environment_force,
    lag_factor,
    noise_samples,
    trial_stiffness_factor,
)

DT = 0.008


def _config(**overrides) -> ReducedPlantConfig:
    base = dict(
        control_period_s=DT,
        profile_position=[0.0, 0.004],
        profile_force=[0.0, 6.0],  # 1500 N/m
        lag_time_constant_s=0.05,
        force_noise_std=0.0,
    )
    base.update(overrides)
    return ReducedPlantConfig(**base)


def _measured(plant, context, command):
    plant.GetInputPort("command").FixValue(context, command)
    return plant.GetOutputPort("measured").Eval(context)


def test_lag_blends_previous_state_and_command():
    config = _config()
    plant = ReducedContactPlant(config, 10)
    context = plant.CreateDefaultContext()
    plant.start_episode(context, 0, np.array([0.0, 0.001]))
    a = lag_factor(DT, 0.05)
    assert a == pytest.approx(np.exp(-DT / 0.05))
    y = _measured(plant, context, [0.002, 0.01])  # x_c, v_c
    x = a * 0.001 + (1 - a) * 0.002
    np.testing.assert_allclose(y, [(1 - a) * 0.01, x, -1500.0 * x], rtol=1e-12)
    # the update makes the measured [v, x] the servo's state
    update = plant.EvalUniquePeriodicDiscreteUpdate(context).get_vector().get_value()
    np.testing.assert_allclose(update, y[:2])


def test_ideal_robot_reaches_the_command():
    plant = ReducedContactPlant(_config(lag_time_constant_s=0.0), 10)
    context = plant.CreateDefaultContext()
    plant.start_episode(context, 0, np.zeros(2))
    np.testing.assert_allclose(_measured(plant, context, [0.003, 0.02])[:2], [0.02, 0.003])


def test_force_sign_and_mismatch():
    reaction = _config(stiffness_mismatch=0.01)
    assert environment_force(0.002, reaction) == pytest.approx(-3.0 * 1.01)
    assert environment_force(0.002, _config(force_sign=PAPER)) == pytest.approx(3.0)
    assert environment_force(-0.001, reaction) == 0.0  # out of contact


def test_noise_is_seeded_per_iteration():
    config = _config(force_noise_std=0.01, noise_seed=7)
    a, b = noise_samples(config, 3, 500), noise_samples(config, 3, 500)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, noise_samples(config, 4, 500))
    assert np.std(a) == pytest.approx(0.01, rel=0.15)
    assert not np.any(noise_samples(_config(), 0, 5))


def test_initial_offset_and_noise_in_the_output():
    config = _config(force_noise_std=0.05, initial_offset=-1e-4, lag_time_constant_s=1e6)
    plant = ReducedContactPlant(config, 10)
    context = plant.CreateDefaultContext()
    plant.start_episode(context, 2, np.array([0.0, 0.001]))
    y = _measured(plant, context, [0.001, 0.0])
    assert y[1] == pytest.approx(0.0009, abs=1e-9)  # the robot starts offset, barely moves
    assert y[2] == pytest.approx(-1500.0 * y[1] + noise_samples(config, 2, 10)[0])


def _run_ticks(plant, context, commands):
    """Measured y after each of the commands, the plant's update run between ticks."""
    out = []
    for k, command in enumerate(commands):
        context.SetTime(k * DT)
        out.append(np.array(_measured(plant, context, command)))
        state = plant.EvalUniquePeriodicDiscreteUpdate(context).get_vector().get_value()
        context.SetDiscreteState(state)
    return np.array(out)


def test_dead_time_delays_the_command_by_whole_ticks():
    commands = [[0.001 * (k + 1), 0.0] for k in range(6)]
    outputs = {}
    for delay in (0, 2):
        plant = ReducedContactPlant(_config(dead_time_ticks=delay), 10)
        context = plant.CreateDefaultContext()
        plant.start_episode(context, 0, np.zeros(2))
        outputs[delay] = _run_ticks(plant, context, commands)
    np.testing.assert_allclose(outputs[2][:2, 1], 0.0)  # still at rest: the commands in flight
    np.testing.assert_allclose(outputs[2][2:, 1], outputs[0][:-2, 1], rtol=1e-12)


def test_rate_velocity_is_the_position_s_rate():
    plant = ReducedContactPlant(_config(velocity_form="rate"), 10)
    context = plant.CreateDefaultContext()
    plant.start_episode(context, 0, np.zeros(2))
    y = _run_ticks(plant, context, [[0.002, 0.5]] * 4)  # a velocity command the rate ignores
    x = np.concatenate([[0.0], y[:, 1]])
    np.testing.assert_allclose(y[:, 0], np.diff(x) / DT, rtol=1e-12)


def test_stiffness_varies_from_trial_to_trial_seeded():
    config = _config(stiffness_variation=0.1, noise_seed=3)
    factors = [trial_stiffness_factor(config, k) for k in range(50)]
    assert factors == [trial_stiffness_factor(config, k) for k in range(50)]
    assert 0.9 <= min(factors) < 0.95 and 1.05 < max(factors) <= 1.1
    plant = ReducedContactPlant(config, 10)
    context = plant.CreateDefaultContext()
    forces = []
    for k in (0, 1):
        plant.start_episode(context, k, np.array([0.0, 0.002]))
        forces.append(_measured(plant, context, [0.002, 0.0])[2])
    np.testing.assert_allclose(forces, [-3.0 * factors[0], -3.0 * factors[1]], rtol=1e-9)
    assert trial_stiffness_factor(_config(), 5) == 1.0


def test_hard_stop_adds_its_stiffness_past_its_position():
    config = _config(hard_stop_position=0.003, hard_stop_stiffness=1e6)
    assert environment_force(0.002, config) == pytest.approx(-3.0)
    assert environment_force(0.0031, config) == pytest.approx(-(1500.0 * 0.0031 + 100.0))
