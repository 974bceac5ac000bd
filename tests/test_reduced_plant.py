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
