"""The admittance law: hand-computed eqs. 1-2, the matrix identities of eq. 4, the LeafSystem."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue

from systems.admittance import (
    A_SIGN,
    MATRIX,
    AdmittanceConfig,
    AdmittanceController,
    admittance_step,
    beta,
    command_from_state,
    e_matrix,
    gain_matrix,
    mbk_from_parameters,
    parameters_from_mbk,
    project_to_parameters,
)
from systems.learners.base import Schedule

DT = 0.05


def test_step_matches_hand_computed_equations():
    m, b, k = 12.0, 19.0, 2784.0
    e = np.array([0.01, -0.002, 0.5])  # e_v, e_x, e_f
    u = parameters_from_mbk(m, b, k)
    accel = -(b / m) * e[0] - (k / m) * e[1] + (1.0 / m) * e[2]
    dv = e[0] + accel * DT
    dx = e[1] + dv * DT
    np.testing.assert_allclose(admittance_step(e, u, DT), [dv, dx], rtol=1e-14)
    # a feed-forward acceleration adds to Δẍ
    with_ff = admittance_step(e, u, DT, accel_ff=2.0)
    np.testing.assert_allclose(with_ff - admittance_step(e, u, DT), [2.0 * DT, 2.0 * DT * DT])


def test_matrix_form_equals_the_law():
    rng = np.random.default_rng(1)
    for _ in range(20):
        u = rng.uniform(0.1, 300.0, 3)
        e = rng.normal(size=3)
        np.testing.assert_allclose(gain_matrix(u, DT) @ e, admittance_step(e, u, DT), rtol=1e-12)
    np.testing.assert_array_equal(e_matrix(DT), [[1.0, 0.0, 0.0], [DT, 1.0, 0.0]])
    np.testing.assert_array_equal(beta(DT), [DT, DT * DT])


def test_projection_recovers_a_structured_change():
    rng = np.random.default_rng(2)
    du = rng.normal(size=3)
    delta = np.outer(beta(DT), A_SIGN @ du)  # ΔU = β Δuᵀ A
    np.testing.assert_allclose(project_to_parameters(delta, DT), du, rtol=1e-12)


def test_output_identity_of_the_ideal_model():
    # y = C s + D r with D = C T, C = -[[1,0],[0,1],[0,k]], T = -[[1,0,0],[0,1,0]] (paper sign)
    k_env = 1585.0
    c = -np.array([[1.0, 0.0], [0.0, 1.0], [0.0, k_env]])
    t = -np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    d = c @ t
    np.testing.assert_array_equal(d, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, k_env, 0.0]])
    r = np.array([0.003, 0.002, 3.0])
    s = np.array([0.0004, -0.0001])
    v, x = r[0] - s[0], r[1] - s[1]  # the ideal robot: x = x_r - Δx, v = v_r - Δv
    np.testing.assert_allclose(c @ s + d @ r, [v, x, k_env * x])
    np.testing.assert_allclose(s + t @ r, -np.array([v, x]))


def test_mbk_round_trip_and_bad_mass():
    m, b, k = mbk_from_parameters(parameters_from_mbk(0.06, 0.084, 0.084))
    assert (m, b, k) == pytest.approx((0.06, 0.084, 0.084))
    with pytest.raises(ValueError):
        parameters_from_mbk(0.0, 1.0, 1.0)


def _controller_context(controller, r, y, u, ff=0.0):
    context = controller.CreateDefaultContext()
    controller.GetInputPort("reference").FixValue(context, r)
    controller.GetInputPort("measured").FixValue(context, y)
    schedule = Schedule(np.tile(u, (4, 1)), np.full(4, ff))
    controller.GetInputPort("schedule").FixValue(context, AbstractValue.Make(schedule))
    return context


def test_leaf_system_update_and_command():
    controller = AdmittanceController(AdmittanceConfig(DT))
    r = np.array([0.001, 0.002, -3.0])
    y = np.array([0.0005, 0.0015, -3.2])
    u = parameters_from_mbk(12.0, 19.0, 2784.0)
    context = _controller_context(controller, r, y, u)
    # before any update the state is zero and the command is the reference
    np.testing.assert_allclose(controller.GetOutputPort("command").Eval(context), [r[1], r[0]])
    state = controller.EvalUniquePeriodicDiscreteUpdate(context).get_vector().get_value()
    np.testing.assert_allclose(state, admittance_step(r - y, u, DT))
    context.SetDiscreteState(state)
    np.testing.assert_allclose(
        controller.GetOutputPort("command").Eval(context), command_from_state(r, state)
    )


def test_tick_i_plays_the_schedule_s_row_i_and_the_last_row_past_the_end():
    controller = AdmittanceController(AdmittanceConfig(DT))
    r, y = np.array([0.001, 0.002, -3.0]), np.array([0.0005, 0.0015, -3.2])
    rows = np.array([parameters_from_mbk(m, 19.0, 2784.0) for m in (12.0, 6.0, 3.0)])
    feedforward = np.array([0.0, 0.5, -2.0])
    context = _controller_context(controller, r, y, rows[0])
    controller.GetInputPort("schedule").FixValue(
        context, AbstractValue.Make(Schedule(rows, feedforward))
    )
    for time_s, i in ((0.0, 0), (DT * (1 + 1e-9), 1), (2 * DT, 2), (40 * DT, 2)):
        context.SetTime(time_s)
        state = controller.EvalUniquePeriodicDiscreteUpdate(context).get_vector().get_value()
        np.testing.assert_array_equal(state, admittance_step(r - y, rows[i], DT, feedforward[i]))


def test_yields_to_excess_force():
    """Pressing harder than the reference (f more negative) makes the command back off."""
    controller = AdmittanceController(AdmittanceConfig(0.008))
    u = parameters_from_mbk(12.0, 19.0, 2784.0)
    r = np.array([0.0, 0.002, -3.0])
    on_track = _controller_context(controller, r, np.array([0.0, 0.002, -3.0]), u)
    too_hard = _controller_context(controller, r, np.array([0.0, 0.002, -6.0]), u)
    for context in (on_track, too_hard):
        state = controller.EvalUniquePeriodicDiscreteUpdate(context).get_vector().get_value()
        context.SetDiscreteState(state)
    x_on_track = controller.GetOutputPort("command").Eval(on_track)[0]
    x_too_hard = controller.GetOutputPort("command").Eval(too_hard)[0]
    assert x_on_track == pytest.approx(0.002)
    assert x_too_hard < x_on_track


def test_matrix_parameterisation_equals_mbk():
    u = parameters_from_mbk(1.0, 0.945, 0.945)
    r, y = np.array([0.1, 0.2, -0.1]), np.array([0.05, 0.1, -0.2])
    mbk = AdmittanceController(AdmittanceConfig(DT))
    free = AdmittanceController(AdmittanceConfig(DT, MATRIX))
    a = mbk.EvalUniquePeriodicDiscreteUpdate(_controller_context(mbk, r, y, u))
    b = free.EvalUniquePeriodicDiscreteUpdate(
        _controller_context(free, r, y, gain_matrix(u, DT).ravel())
    )
    np.testing.assert_allclose(a.get_vector().get_value(), b.get_vector().get_value())


def test_unknown_parameterisation_is_rejected():
    with pytest.raises(ValueError, match="parameterisation"):
        AdmittanceController(AdmittanceConfig(DT, "polar"))
