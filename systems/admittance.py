"""The paper's admittance law (eqs. 1-4) along one task axis, as pure functions and a LeafSystem.

Signals (one axis; SI units, or rad and N·m for a rotation axis):
    r = [v_r, x_r, f_r]   reference velocity, position, force
    y = [v, x, f]         measured velocity, position, force
    e = r - y             output error
    s = [Δv, Δx]          admittance state
    u = [b/m, k/m, 1/m]   the learned parameters (the "inputs" of eq. 4)

The law is evaluated from the *measured* error each control period Δt (eqs. 1-2):

    Δẍ        = -(b/m) e_v - (k/m) e_x + (1/m) e_f + a_ff
    Δv(t+Δt)  = e_v(t) + Δẍ Δt
    Δx(t+Δt)  = e_x(t) + Δv(t+Δt) Δt
    command   : x_c = x_r - Δx,  v_c = v_r - Δv

`a_ff` is an optional learned feed-forward acceleration (zero in the paper).

Sign convention. `f` is the force (torque) the environment exerts on the tool along +x, where +x is
the direction of pressing (twisting). It is negative while the tool pushes into a switch, and so is
the reference f_r. With this sign the law yields to excess force: pressing too hard makes f more
negative than f_r, so e_f > 0, Δẍ > 0, Δx grows and the command x_c = x_r - Δx backs off. The
closed loop's stiffness is k + k_env. (With the paper's printed f = +k_env x the stiffness would be
k - k_env: it pushes harder when the force is too high. The reduced plant offers that sign as a
preset for the reproduction only.)

Matrix form (eq. 4), used by the ILC-MBK learner and checked by the tests:
    s(t+Δt) = U(t) e(t),  U = β uᵀ A + E,  β = [Δt, Δt²]ᵀ, A = diag(-1, -1, 1),
    E = [[1, 0, 0], [Δt, 1, 0]].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from systems.reference import tick_index

#: Parameterisations the controller accepts on its `parameters` port.
MBK = "mbk"  # u = [b/m, k/m, 1/m]
MATRIX = "matrix"  # a free 2x3 gain U, row-major (the "unstructured" ILC-MBK reading)

A_SIGN = np.diag([-1.0, -1.0, 1.0])


def beta(dt: float) -> np.ndarray:
    """β = [Δt, Δt²]ᵀ of eq. 4."""
    return np.array([dt, dt * dt])


def e_matrix(dt: float) -> np.ndarray:
    """E = [[1, 0, 0], [Δt, 1, 0]] of eq. 4."""
    return np.array([[1.0, 0.0, 0.0], [dt, 1.0, 0.0]])


def gain_matrix(u: np.ndarray, dt: float) -> np.ndarray:
    """U = β uᵀ A + E: the 2x3 map from the error e(t) to the state s(t+Δt)."""
    return np.outer(beta(dt), A_SIGN @ u) + e_matrix(dt)


def project_to_parameters(delta_u_matrix: np.ndarray, dt: float) -> np.ndarray:
    """Least-squares Δu whose β Δuᵀ A is closest to a 2x3 ΔU (A is orthogonal)."""
    b = beta(dt)
    return A_SIGN @ delta_u_matrix.T @ b / float(b @ b)


def mbk_from_parameters(u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(m, b, k) from u = [b/m, k/m, 1/m]; works on (3,) or (n, 3) arrays."""
    u = np.asarray(u, dtype=float)
    m = 1.0 / u[..., 2]
    return m, u[..., 0] * m, u[..., 1] * m


def parameters_from_mbk(m: float, b: float, k: float) -> np.ndarray:
    """u = [b/m, k/m, 1/m] from the physical admittance parameters."""
    if not m > 0.0:
        raise ValueError(f"admittance mass must be > 0, got {m}")
    return np.array([b / m, k / m, 1.0 / m])


def admittance_step(e: np.ndarray, u: np.ndarray, dt: float, accel_ff: float = 0.0) -> np.ndarray:
    """s(t+Δt) = [Δv, Δx] from the measured error e = [e_v, e_x, e_f] (eqs. 1-2)."""
    accel = -u[0] * e[0] - u[1] * e[1] + u[2] * e[2] + accel_ff
    dv = e[0] + accel * dt
    return np.array([dv, e[1] + dv * dt])


def matrix_step(
    e: np.ndarray, u_matrix: np.ndarray, dt: float, accel_ff: float = 0.0
) -> np.ndarray:
    """s(t+Δt) = U e + β a_ff for a free 2x3 gain U (row-major 6-vector)."""
    return np.reshape(u_matrix, (2, 3)) @ e + beta(dt) * accel_ff


def command_from_state(r: np.ndarray, s: np.ndarray) -> np.ndarray:
    """[x_c, v_c] = [x_r - Δx, v_r - Δv]."""
    return np.array([r[1] - s[1], r[0] - s[0]])


@dataclass
class AdmittanceConfig:
    """Configuration of the AdmittanceController.

    control_period_s: Δt, the period of the discrete update.
    parameterisation: "mbk" (u = [b/m, k/m, 1/m]) or "matrix" (a free 2x3 U, 6 entries).
    """

    control_period_s: float = 0.008
    parameterisation: str = MBK


class AdmittanceController(LeafSystem):
    """Periodic admittance law of the paper along one task axis.

    Input ports:
        reference (3): r = [v_r, x_r, f_r]
        measured (3): y = [v, x, f]
        schedule (abstract): what the learner plays this iteration, an object with
            `parameters` (n, 3): u = [b/m, k/m, 1/m] per tick, or (n, 6): U row-major for
            "matrix", and `feedforward` (n,): a_ff added to Δẍ (m/s² or rad/s²); tick i plays
            row i, the last row past the end (systems/learners/base.py Schedule). The schedule
            is one value per iteration, read by index in the tick: no per-tick port between
            learner and admittance.
    Output ports:
        command (2): [x_c, v_c], from the state and the current reference only (so the loop
            through a plant whose output depends on the command is not algebraic)
        state (2): s = [Δv, Δx]
    """

    def __init__(self, config: AdmittanceConfig) -> None:
        super().__init__()
        if config.parameterisation not in (MBK, MATRIX):
            raise ValueError(
                f"parameterisation must be '{MBK}' or '{MATRIX}', got {config.parameterisation!r}"
            )
        self._dt = float(config.control_period_s)
        self._matrix = config.parameterisation == MATRIX
        self._reference = self.DeclareVectorInputPort("reference", 3)
        self._measured = self.DeclareVectorInputPort("measured", 3)
        self._schedule = self.DeclareAbstractInputPort("schedule", AbstractValue.Make(None))
        self._state_index = self.DeclareDiscreteState(2)
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "command",
            2,
            self._calc_command,
            prerequisites_of_calc={
                self.xd_ticket(),
                self._reference.ticket(),
            },
        )
        self.DeclareStateOutputPort("state", self._state_index)

    @property
    def control_period_s(self) -> float:
        return self._dt

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        schedule = self._schedule.Eval(context)
        i = tick_index(context.get_time(), self._dt, len(schedule.feedforward))
        a_ff = float(schedule.feedforward[i])
        if self._matrix:
            e = self._reference.Eval(context) - self._measured.Eval(context)
            u = schedule.parameters[i]
            discrete_state.set_value(self._state_index, matrix_step(e, u, self._dt, a_ff))
            return
        # admittance_step on floats, same operations in the same order (every control tick).
        r0, r1, r2 = self._reference.Eval(context).tolist()
        y0, y1, y2 = self._measured.Eval(context).tolist()
        u0, u1, u2 = schedule.parameters[i].tolist()
        e0, e1, e2 = r0 - y0, r1 - y1, r2 - y2
        accel = -u0 * e0 - u1 * e1 + u2 * e2 + a_ff
        dv = e0 + accel * self._dt
        discrete_state.set_value(self._state_index, [dv, e1 + dv * self._dt])

    def _calc_command(self, context: Context, output: BasicVector) -> None:
        # s is the only discrete state: the one-group accessor is the cheapest read.
        dv, dx = context.get_discrete_state_vector().get_value().tolist()
        v_r, x_r, _ = self._reference.Eval(context).tolist()
        output.SetFromVector([x_r - dx, v_r - dv])
