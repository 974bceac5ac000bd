"""ReducedContactPlant: the paper's discrete model along one task axis, with real error sources.

The paper's model (eq. 2/13) assumes the robot reaches every command exactly, in which case the
admittance loop has nothing to learn (the error is zero for any parameters). This plant adds the
error sources a real station has, each configurable:

- robot position-loop lag: a first-order servo with time constant τ, discretised at Δt, that
  sees the command d ticks late (dead time),
      [v, x](t) = a [v, x](t-Δt) + (1-a) [v_c, x_c](t - dΔt),   a = exp(-Δt/τ)
  (τ = 0, d = 0 gives the paper's ideal robot, x = x_c). With `velocity_form: rate` the velocity
  is the rate of the position, v(t) = (x(t) - x(t-Δt))/Δt, as a real arm's joint encoders give it,
  instead of the paper's velocity lagging its own command;
- seeded force noise (a fresh, reproducible draw for every iteration);
- an initial position offset (the same every iteration, so Assumption 1 still holds);
- a reference mismatch: the environment's stiffness differs from the demonstration's by a factor,
  constant, and optionally varying from trial to trial (uniform in ±`stiffness_variation`,
  seeded by (seed, iteration) like the noise);
- a hard stop: past `hard_stop_position` the force rises at `hard_stop_stiffness` on top of the
  profile's (0: none), as a switch that bottoms out does.

The environment is a position-force profile table F(x) >= 0 (the resistance of the switch when
pushed to depth x). With the default "reaction" sign the measured force is the force the
environment exerts on the tool, f = -F(x) (see systems/admittance.py); the "paper" sign, f = +F(x),
is offered for the reproduction only (its task's reference is flipped with it, station/tasks.py).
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
#: Velocity forms: the paper's velocity lagging its own command, or the rate of the position.
LAGGED = "lagged"
RATE = "rate"
VELOCITY_FORMS = (LAGGED, RATE)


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
    dead_time_ticks: int = 0
    velocity_form: str = LAGGED
    stiffness_variation: float = 0.0
    hard_stop_position: float = float("inf")
    hard_stop_stiffness: float = 0.0


def lag_factor(dt: float, tau: float) -> float:
    """a = exp(-Δt/τ) of the discretised first-order servo (0 for an ideal robot)."""
    return 0.0 if tau <= 0.0 else float(np.exp(-dt / tau))


def profile_resistance(x: float, config: ReducedPlantConfig) -> float:
    """F(x) of the profile table, with the hard stop (see the module)."""
    resistance = float(np.interp(x, config.profile_position, config.profile_force))
    if x > config.hard_stop_position:
        resistance += config.hard_stop_stiffness * (x - config.hard_stop_position)
    return resistance


def environment_force(x: float, config: ReducedPlantConfig, stiffness_factor: float = 1.0) -> float:
    """Measured force at depth x (noise-free), with the configured sign and mismatch, and the
    trial's stiffness factor (`trial_stiffness_factor`)."""
    factor = (1.0 + config.stiffness_mismatch) * stiffness_factor
    resistance = factor * profile_resistance(x, config)
    return -resistance if config.force_sign == REACTION else resistance


def trial_stiffness_factor(config: ReducedPlantConfig, iteration: int) -> float:
    """The environment's stiffness factor in one trial: 1 ± `stiffness_variation`, uniform,
    seeded by (seed, iteration) apart from the noise's draw."""
    if config.stiffness_variation <= 0.0:
        return 1.0
    rng = np.random.default_rng([config.noise_seed, iteration, 1])
    return float(1.0 + config.stiffness_variation * rng.uniform(-1.0, 1.0))


def noise_samples(config: ReducedPlantConfig, iteration: int, n_samples: int) -> np.ndarray:
    """The force noise of one iteration: seeded by (seed, iteration), so runs are reproducible."""
    if config.force_noise_std <= 0.0:
        return np.zeros(n_samples)
    rng = np.random.default_rng([config.noise_seed, iteration])
    return rng.normal(0.0, config.force_noise_std, n_samples)


class ReducedContactPlant(LeafSystem):
    """One-axis robot + environment at the control period.

    Input port `command` (2): [x_c, v_c].
    Output port `measured` (3): y = [v, x, f], from the servo state and the command d ticks ago
    (the current one without dead time).
    State: the previous measured [v, x], then the last d commands, oldest first. The episode's
    noise and stiffness factor are numeric parameters, set by `start_episode`, so the output is
    a pure function of the context.
    """

    def __init__(self, config: ReducedPlantConfig, n_samples: int) -> None:
        super().__init__()
        if config.force_sign not in (REACTION, PAPER):
            raise ValueError(f"force_sign must be '{REACTION}' or '{PAPER}'")
        if config.velocity_form not in VELOCITY_FORMS:
            raise ValueError(f"velocity_form must be one of {', '.join(VELOCITY_FORMS)}")
        if config.dead_time_ticks < 0:
            raise ValueError("dead_time_ticks must be >= 0")
        self._config = config
        self._dt = float(config.control_period_s)
        self._a = lag_factor(self._dt, config.lag_time_constant_s)
        self._n = int(n_samples)
        self._delay = int(config.dead_time_ticks)
        self._command = self.DeclareVectorInputPort("command", 2)
        self._state_index = self.DeclareDiscreteState(2 + 2 * self._delay)
        self._noise_index = self.DeclareNumericParameter(BasicVector(np.zeros(self._n)))
        self._stiffness_index = self.DeclareNumericParameter(BasicVector([1.0]))
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        self._measured = self.DeclareVectorOutputPort(
            "measured",
            3,
            self._calc_measured,
            prerequisites_of_calc={
                self.xd_ticket(),
                self.numeric_parameter_ticket(NumericParameterIndex(self._noise_index)),
                self.numeric_parameter_ticket(NumericParameterIndex(self._stiffness_index)),
                self._command.ticket(),
                self.time_ticket(),
            },
        )

    @property
    def lag_factor(self) -> float:
        return self._a

    def start_episode(self, context: Context, iteration: int, initial_vx: np.ndarray) -> None:
        """Put the robot at rest at its start state (the commands still in flight hold it there)
        and draw this iteration's noise and stiffness factor."""
        v0, x0 = np.array(initial_vx, dtype=float) + np.array([0.0, self._config.initial_offset])
        context.SetDiscreteState(self._state_index, [v0, x0] + [x0, 0.0] * self._delay)
        context.get_mutable_numeric_parameter(self._noise_index).SetFromVector(
            noise_samples(self._config, iteration, self._n)
        )
        context.get_mutable_numeric_parameter(self._stiffness_index).SetAtIndex(
            0, trial_stiffness_factor(self._config, iteration)
        )

    def _servo(self, context: Context) -> np.ndarray:
        state = context.get_discrete_state(self._state_index).get_value()
        previous_vx = state[:2]
        x_c, v_c = state[2:4] if self._delay else self._command.Eval(context)
        v, x = self._a * previous_vx + (1.0 - self._a) * np.array([v_c, x_c])
        if self._config.velocity_form == RATE:
            v = (x - previous_vx[1]) / self._dt
        return np.array([v, x])

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        # The measured output of this tick is cached; its [v, x] is the servo's new state, and
        # this tick's command joins the end of the dead-time queue.
        v, x, _ = self._measured.Eval(context)
        state = context.get_discrete_state(self._state_index).get_value()
        queue = np.concatenate([state[4:], self._command.Eval(context)]) if self._delay else []
        discrete_state.set_value(self._state_index, np.concatenate([[v, x], queue]))

    def _calc_measured(self, context: Context, output: BasicVector) -> None:
        v, x = self._servo(context)
        noise = context.get_numeric_parameter(self._noise_index).get_value()
        factor = context.get_numeric_parameter(self._stiffness_index).GetAtIndex(0)
        f = (
            environment_force(x, self._config, factor)
            + noise[tick_index(context.get_time(), self._dt, self._n)]
        )
        output.SetFromVector([v, x, f])
