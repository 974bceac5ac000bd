"""ReducedContactPlant: the paper's discrete model along one task axis, with real error sources.

The paper's model (eq. 2/13) assumes the robot reaches every command exactly, in which case the
admittance loop has nothing to learn (the error is zero for any parameters). This plant adds the
error sources a real station has, each configurable:

- robot position-loop lag: a first-order servo with time constant τ, discretised at Δt,
      [v, x](t) = a [v, x](t-Δt) + (1-a) [v_c, x_c](t),   a = exp(-Δt/τ)
  (τ = 0 gives the paper's ideal robot, x = x_c);
- seeded force noise (a fresh, reproducible draw for every iteration);
- an initial position offset (the same every iteration, so Assumption 1 still holds);
- a reference mismatch: the environment's stiffness differs from the demonstration's by a factor.

The environment is a position-force profile table F(x) >= 0 (the resistance of the switch when
pushed to depth x). With the default "reaction" sign the measured force is the force the
environment exerts on the tool, f = -F(x) (see systems/admittance.py); the "paper" sign, f = +F(x),
is offered for the reproduction only.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.framework import (
    BasicVector,
    Context,
    DiscreteValues,
    LeafSystem,
    NumericParameterIndex,
)

from systems.reference import tick_index

REACTION = "reaction"
PAPER = "paper"


@dataclass
class ReducedPlantConfig:
    """Configuration of the ReducedContactPlant (position unit m or rad, force unit N or N·m)."""

    control_period_s: float = 0.008
    profile_position: list[float] = field(default_factory=lambda: [0.0, 1.0])
    profile_force: list[float] = field(default_factory=lambda: [0.0, 1.0])
    lag_time_constant_s: float = 0.05
    force_noise_std: float = 0.0
    noise_seed: int = 0
    initial_offset: float = 0.0
    stiffness_mismatch: float = 0.0
    force_sign: str = REACTION


def lag_factor(dt: float, tau: float) -> float:
    """a = exp(-Δt/τ) of the discretised first-order servo (0 for an ideal robot)."""
    return 0.0 if tau <= 0.0 else float(np.exp(-dt / tau))


def environment_force(x: float, config: ReducedPlantConfig) -> float:
    """Measured force at depth x (noise-free), with the configured sign and mismatch."""
    resistance = (1.0 + config.stiffness_mismatch) * np.interp(
        x, config.profile_position, config.profile_force
    )
    return -resistance if config.force_sign == REACTION else resistance


def noise_samples(config: ReducedPlantConfig, iteration: int, n_samples: int) -> np.ndarray:
    """The force noise of one iteration: seeded by (seed, iteration), so runs are reproducible."""
    if config.force_noise_std <= 0.0:
        return np.zeros(n_samples)
    rng = np.random.default_rng([config.noise_seed, iteration])
    return rng.normal(0.0, config.force_noise_std, n_samples)


class ReducedContactPlant(LeafSystem):
    """One-axis robot + environment at the control period.

    Input port `command` (2): [x_c, v_c].
    Output port `measured` (3): y = [v, x, f], from the servo state and the current command.
    State: the previous measured [v, x]; the noise of the episode is a numeric parameter, set by
    `start_episode`, so the output is a pure function of the context.
    """

    def __init__(self, config: ReducedPlantConfig, n_samples: int) -> None:
        super().__init__()
        if config.force_sign not in (REACTION, PAPER):
            raise ValueError(f"force_sign must be '{REACTION}' or '{PAPER}'")
        self._config = config
        self._dt = float(config.control_period_s)
        self._a = lag_factor(self._dt, config.lag_time_constant_s)
        self._n = int(n_samples)
        self._command = self.DeclareVectorInputPort("command", 2)
        self._state_index = self.DeclareDiscreteState(2)
        self._noise_index = self.DeclareNumericParameter(BasicVector(np.zeros(self._n)))
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        self._measured = self.DeclareVectorOutputPort(
            "measured",
            3,
            self._calc_measured,
            prerequisites_of_calc={
                self.xd_ticket(),
                self.numeric_parameter_ticket(NumericParameterIndex(self._noise_index)),
                self._command.ticket(),
                self.time_ticket(),
            },
        )

    @property
    def lag_factor(self) -> float:
        return self._a

    def start_episode(self, context: Context, iteration: int, initial_vx: np.ndarray) -> None:
        """Put the robot at its start state and draw this iteration's noise."""
        start = np.array(initial_vx, dtype=float) + np.array([0.0, self._config.initial_offset])
        context.SetDiscreteState(self._state_index, start)
        context.get_mutable_numeric_parameter(self._noise_index).SetFromVector(
            noise_samples(self._config, iteration, self._n)
        )

    def _servo(self, context: Context) -> np.ndarray:
        previous_vx = context.get_discrete_state(self._state_index).get_value()
        x_c, v_c = self._command.Eval(context)
        return self._a * previous_vx + (1.0 - self._a) * np.array([v_c, x_c])

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        # The measured output of this tick is cached; its [v, x] is the servo's new state.
        v, x, _ = self._measured.Eval(context)
        discrete_state.set_value(self._state_index, [v, x])

    def _calc_measured(self, context: Context, output: BasicVector) -> None:
        v, x = self._servo(context)
        noise = context.get_numeric_parameter(self._noise_index).get_value()
        f = (
            environment_force(x, self._config)
            + noise[tick_index(context.get_time(), self._dt, self._n)]
        )
        output.SetFromVector([v, x, f])
