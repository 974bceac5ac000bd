"""SG-ILC (stability-guarded gain and feed-forward ILC): our learner of the m-b-k schedule.

Why not the paper's law. In the measured-error admittance loop the parameters act through one
scalar per step, δ = -(b/m) e_v - (k/m) e_x + (1/m) e_f, so learning them means learning the loop's
gain. A robot whose position servo lags (time constant τ) needs some acceleration to follow the
reference; with feedback only, the residual error shrinks as the effective stiffness
K = Δt²(k/m + k_env/m) grows — but the lagged loop is stable only below a ceiling
(systems/learners/lifted_model.py: K < 4/(1 - a²) at B = 0, a = exp(-Δt/τ)). Per-step gradient
laws (ILC-MBK, CFDL-MFAC) walk this bilinear surface blindly and either stall far below the ceiling
or run a trial past it. SG-ILC instead learns the schedule in two parts, both from trial data:

1. Gains, with the ceiling identified. After each trial it identifies the servo — a first-order
   lag with 0 or 1 tick of dead time, the velocity's form and any velocity lead — in closed loop:
   each candidate is scored by re-simulating the whole trial (the known admittance law, the
   applied schedule, the reference) under it, so data from a stiff loop cannot pass a slow servo
   off as an ideal one (lifted_model.identify_servo, over the first and the latest trials). It
   identifies the environment's local stiffness k_env(t) from the measured force-position pairs.
   It then chooses the loop gain (K, B) with the fastest frozen loop among those that stay stable
   (spectral radius <= 0.98) with K off by ×`gain_margin` (default 1.5): a margin to the
   identified ceiling by construction. The per-step schedule realises that gain at every step
   despite the changing environment: b/m = B/Δt, k/m(t) = K/Δt² - (1/m) k_env(t) (so the knob's
   negative stiffness past its over-centre point is compensated), 1/m kept at its initial value
   unless k/m would go negative. The gain may be approached in steps of at most ×`ramp_factor`
   per trial (by default it goes to the margin-safe design at once: intermediate gains help
   little and, on the knob, can be worse than either end). If a trial comes out worse than the
   best so far (by `regression_tolerance`), the learner restores the best schedule and caps the
   gain there: it never runs a second trial past a gain that did not help.
2. Feed-forward (optional, `feedforward: true`). Once the gains have settled, a norm-optimal ILC
   step per trial on a per-step feed-forward acceleration a_ff(t), through the lifted linearised
   loop built from the same identified servo and k_env(t) (lifted_model.feedforward_update). It
   removes the repeatable part of the error that feedback alone leaves (the lag's demand), down to
   the noise floor; its step gain halves once a step stops paying or a step makes the trial
   worse (the best schedule is then restored), and it is dropped, the best schedule kept, if a
   step at the smallest gain still makes it worse, or if after `feedforward_patience` trials it
   has not cut the cost by `feedforward_min_gain` (a plant the linear model does not describe
   well enough). Two choices make it work on the full station, not only on the reduced model:
   - the step targets the position error only (`feedforward_force_weight` 0): the references
     are demonstrations — position and force recorded together, at the task's speed — so
     tracking the demonstrated position makes the environment produce the demonstrated force,
     while the linearised force channel (e_f = k_env Δx with a binned k_env) is wrong exactly
     where the force error is (contact onsets, the knob's backlash and detent, the latch): with
     the force rows weighted like the position rows the knob's step made it worse every time;
   - the schedule is Q-filtered (`feedforward_cutoff_hz`, zero-phase low-pass, the standard
     robust ILC): above ~10 Hz the first-order servo model does not describe the arm (its PD
     joints, the IK, contact transients), and an unfiltered step there replayed the last trial's
     transients and noise (the button regressed every third trial). At Δt = 0.05 s the corner
     is at Nyquist and the filter does nothing.
   With `feedforward: false` ("parameters only") users see what the gains alone do.

No oracle knowledge: the servo, the stiffness and the ceiling all come from logged trials.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from systems.learners.base import Episode, Schedule, ScheduleLearner
from systems.learners.lifted_model import (
    ServoModel,
    adapted_step_gain,
    damping_for,
    error_scales,
    feedforward_update,
    identify_servo,
    identify_stiffness,
    robust_gains,
    stability_ceiling,
    trial_cost,
)


@dataclass
class SgIlcConfig:
    """Settings of SG-ILC; the defaults are the ones the README's figures were measured with."""

    feedforward: bool = True
    gain_margin: float = 1.5
    ramp_factor: float = 1e5
    identification_trials: int = 3
    regression_tolerance: float = 0.02
    feedforward_regression_tolerance: float = 0.5
    feedforward_gain: float = 0.8
    feedforward_gain_min: float = 0.1
    feedforward_patience: int = 5
    feedforward_min_gain: float = 0.05
    feedforward_regularisation: float = 1e-4
    feedforward_cutoff_hz: float | None = 10.0
    feedforward_force_weight: float = 0.0


@dataclass
class SgIlcMemory:
    """What SG-ILC remembers between trials."""

    first: Episode | None = None
    recent: list[Episode] = field(default_factory=list)
    servo: ServoModel | None = None
    gain_k: float = 0.0
    gain_b: float = 0.0
    gain_cap: float = np.inf
    identified_ceiling: float = 0.0
    target_k: float = 0.0
    best_cost: float = np.inf
    best_schedule: Schedule | None = None
    best_k: float = 0.0
    settled: bool = False
    feedforward_gain: float = 0.0
    feedforward_cost: float = np.inf
    gains_only_cost: float = np.inf
    feedforward_trials: int = 0
    feedforward_dropped: bool = False
    feedforward_backed_off: bool = False
    scales: np.ndarray | None = None
    history: list[str] = field(default_factory=list)


def effective_gain(parameters: np.ndarray, k_env: np.ndarray, dt: float) -> float:
    """Median K = Δt²(k/m + k_env/m) the schedule realises along the trial."""
    return float(
        np.median(dt * dt * (parameters[:, 1] + parameters[:, 2] * k_env[: len(parameters)]))
    )


def gain_schedule(
    k_gain: float, b_gain: float, inverse_mass: float, k_env: np.ndarray, dt: float
) -> np.ndarray:
    """u(t) that realises the loop gain (K, B) at every step given k_env(t); k/m, b/m >= 0."""
    n = len(k_env)
    total = k_gain / (dt * dt)
    u3 = np.where(inverse_mass * k_env > total, total / np.maximum(k_env, 1e-300), inverse_mass)
    u2 = np.maximum(total - u3 * k_env, 0.0)
    return np.column_stack([np.full(n, b_gain / dt), u2, u3])


def sg_ilc_update(
    schedule: Schedule, memory: SgIlcMemory, episode: Episode, u0: np.ndarray, config: SgIlcConfig
) -> tuple[Schedule, SgIlcMemory]:
    """One SG-ILC update between trials (see the module docstring)."""
    dt = episode.dt
    if memory.scales is None:
        memory.scales = error_scales(episode)
    cost = trial_cost(episode, memory.scales)
    if not memory.settled:
        # The first (Table I) trial is the least closed-loop one, so it always takes part. Once
        # the gains have settled the loop no longer changes, and neither does the model.
        memory.first = memory.first or episode
        memory.recent = [*memory.recent, episode][-(config.identification_trials - 1) :]
        others = (e for e in memory.recent if e is not memory.first)
        memory.servo = identify_servo([memory.first, *others])
    k_env_samples = identify_stiffness(episode)
    k_env = k_env_samples[:-1]
    current_k = effective_gain(episode.parameters, k_env, dt)

    # While the gain ramps, any loss is a warning sign; once learning the feed-forward, trials
    # differ by their noise, so only a clear loss (a step the model got wrong) counts.
    tolerance = (
        config.feedforward_regression_tolerance if memory.settled else config.regression_tolerance
    )
    if cost > memory.best_cost * (1.0 + tolerance) and memory.best_schedule:
        # The last change did not help: go back to the best schedule and stop raising the gain.
        memory.gain_cap = min(memory.gain_cap, memory.best_k)
        memory.settled = True
        memory.history.append(f"regressed at K={current_k:.3g}: restored the best schedule")
        if memory.feedforward_cost < np.inf:
            # A feed-forward step made it worse: the next one is shorter, and one that fails
            # even at the shortest step means the model does not describe this plant.
            if memory.feedforward_gain <= config.feedforward_gain_min:
                memory.feedforward_dropped = True
                memory.history.append("feed-forward regressed at its smallest step: dropped it")
            memory.feedforward_gain = max(
                0.5 * memory.feedforward_gain, config.feedforward_gain_min
            )
            memory.feedforward_backed_off = True
        return memory.best_schedule, memory
    if cost < memory.best_cost:
        memory.best_cost = cost
        memory.best_schedule = schedule
        memory.best_k = current_k

    if not memory.settled:
        target_k, _, _ = robust_gains(memory.servo, config.gain_margin)
        memory.target_k = target_k
        memory.identified_ceiling = stability_ceiling(0.0, memory.servo)
        next_k = min(target_k, max(current_k, 1e-9) * config.ramp_factor, memory.gain_cap)
        next_b = damping_for(next_k, memory.servo, config.gain_margin)
        # Settle one trial after reaching the target gain, so that the final schedule's k_env(t)
        # comes from a trial that actually ran at that gain.
        memory.settled = memory.gain_k >= min(target_k, memory.gain_cap) * 0.999
        memory.gain_k, memory.gain_b = next_k, next_b
        parameters = gain_schedule(next_k, next_b, u0[2], k_env, dt)
        return Schedule(parameters, schedule.feedforward), memory

    if not config.feedforward or memory.feedforward_dropped:
        return schedule, memory
    if memory.feedforward_cost == np.inf:
        memory.feedforward_gain = config.feedforward_gain
        memory.gains_only_cost = cost
    elif memory.feedforward_backed_off:
        memory.feedforward_backed_off = False  # already shortened when it regressed
    else:
        memory.feedforward_gain = adapted_step_gain(
            memory.feedforward_gain, cost, memory.feedforward_cost, config.feedforward_gain_min
        )
    memory.feedforward_cost = cost
    memory.feedforward_trials += 1
    if (
        memory.feedforward_trials > config.feedforward_patience
        and memory.best_cost > (1.0 - config.feedforward_min_gain) * memory.gains_only_cost
    ):
        # The feed-forward has not paid (the model is not good enough for it on this plant):
        # keep the best schedule and stop learning it, rather than keep trying on the robot.
        memory.feedforward_dropped = True
        memory.history.append("feed-forward did not pay: kept the best schedule")
        return memory.best_schedule, memory
    feedforward = feedforward_update(
        episode,
        schedule.feedforward,
        memory.servo,
        k_env_samples,
        memory.feedforward_gain,
        config.feedforward_regularisation,
        memory.scales,
        config.feedforward_cutoff_hz,
        config.feedforward_force_weight,
    )
    return Schedule(schedule.parameters, feedforward), memory


class SafeGainIlc(ScheduleLearner):
    """LeafSystem of SG-ILC (ports of ScheduleLearner)."""

    method_name = "sg_ilc"

    def __init__(
        self, u0: np.ndarray, n_steps: int, control_period_s: float, config: SgIlcConfig
    ) -> None:
        self._config = config
        super().__init__(u0, n_steps, control_period_s)

    def initial_memory(self) -> SgIlcMemory:
        return SgIlcMemory()

    def update(
        self, schedule: Schedule, memory: SgIlcMemory, episode: Episode
    ) -> tuple[Schedule, SgIlcMemory]:
        return sg_ilc_update(schedule, memory, episode, self._u0, self._config)

    def report(self, schedule: Schedule, memory: SgIlcMemory) -> dict:
        tau = memory.servo.equivalent_time_constant_s() if memory.servo else None
        return {
            **super().report(schedule, memory),
            "identified_lag_time_constant_s": tau,
            "identified_ceiling_K": memory.identified_ceiling,
            "design_K": memory.target_k,
            "applied_K": memory.gain_k,
            "applied_B": memory.gain_b,
            "fraction_of_ceiling": memory.gain_k / memory.identified_ceiling
            if memory.identified_ceiling
            else None,
            "events": memory.history,
        }
