"""SG-ILC's loop gain as a schedule (systems/learners/safe_gain_ilc.py): the per-step m-b-k
that realises a loop gain (K, B) on the environment's stiffness k_env(t), the servo prior and the
first trial it designs, and the choices between the gain that ran and a new design (the
identified design weighed against a prior's running gain, or refused where it is predicted to
track the position worse or to take a channel past the first trial's error; the tracking
design and its shape).

The memory these read is SG-ILC's (`SgIlcMemory`); they change nothing in it but the gains and
the history of the design they choose.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from systems.learners.base import Episode, Schedule
from systems.learners.lifted_model import (
    MAP_EXTENSION,
    known_range,
    least_stable,
    mapped_rmse,
    noise_spread,
    predict_trial,
    predicted_cost,
    robust_gains,
    spectral_radius,
    stability_ceiling,
    stays_within,
    trial_cost,
)
from systems.learners.servo_identification import (
    ServoModel,
    identify_servos,
    prior_servos,
    reference_stiffness,
)
from systems.learners.tracking_design import (
    shaped_candidates,
    shaped_gains,
    tracking_gains,
    tracking_margin,
)

if TYPE_CHECKING:
    from systems.learners.safe_gain_ilc import SgIlcMemory

#: The predicted improvement over the running schedule for which a new design is run (the
#: tracking design; a design that would replace a prior's running gain): a near tie in the
#: model's prediction is no evidence for a trial.
TRACKING_GAIN = 0.05
#: The same for the shaped design, smaller: a shape must also be predicted no worse than the
#: constant that ran under every plausible servo (tracking_design.shaped_gains), so a small
#: predicted gain risks one trial near the constant's, which the regression rule undoes.
SHAPED_GAIN = 0.02


@dataclass(frozen=True)
class ServoPrior:
    """What SG-ILC assumes of the robot's servo before its first trial (see the module docstring).

    lag_time_constant_s: the range of the servo's first-order lag. A UR's servoJ smooths its
    target over its lookahead time, documented as 0.03-0.2 s; the station smooths over 50 ms,
    the reduced model's paper preset lags 50 ms (what trials identify: docs/learners.md). The
    design must hold over the whole range: in this loop a fast servo has the lowest gain ceiling
    (K < 4/(1 - a²)), and the damping that suits a fast, delayed servo leaves a slow one's loop
    slow, so the min-max design takes less than either end would.
    max_dead_time_s: transport delay from command to measurement, one CB3 controller cycle
    (125 Hz); in whole control ticks, rounded (none at Δt = 0.05 s).
    samples: lags sampled over the range (log-spaced, ends included) for the design.
    """

    lag_time_constant_s: tuple[float, float] = (0.03, 0.15)
    max_dead_time_s: float = 0.008
    samples: int = 6

    def admits(self, servo: ServoModel) -> bool:
        """Whether an identified servo lies in the range this prior's design was made for: its
        equivalent time constant (lag and dead time) within the lag range plus the dead time."""
        lo, hi = self.lag_time_constant_s
        return lo <= servo.equivalent_time_constant_s() <= hi + self.max_dead_time_s


def effective_gain(parameters: np.ndarray, k_env: np.ndarray, dt: float) -> float:
    """Median K = Δt²(k/m + k_env/m) the schedule realises along the trial."""
    return float(
        np.median(dt * dt * (parameters[:, 1] + parameters[:, 2] * k_env[: len(parameters)]))
    )


def gain_schedule(
    k_gain: float | np.ndarray, b_gain: float, inverse_mass: float, k_env: np.ndarray, dt: float
) -> np.ndarray:
    """u(t) that realises the loop gain (K, B) at every step given k_env(t); k/m, b/m >= 0.
    k_gain: one K for the whole trial, or K(t) per step."""
    n = len(k_env)
    total = k_gain / (dt * dt)
    u3 = np.where(inverse_mass * k_env > total, total / np.maximum(k_env, 1e-300), inverse_mass)
    u2 = np.maximum(total - u3 * k_env, 0.0)
    return np.column_stack([np.full(n, b_gain / dt), u2, u3])


@functools.lru_cache(maxsize=16)
def prior_gains(prior: ServoPrior, dt: float, gain_margin: float) -> tuple[float, float]:
    """The margin-safe loop gain (K, B) for every servo the prior admits (`robust_gains`)."""
    servos = prior_servos(prior.lag_time_constant_s, prior.max_dead_time_s, dt, prior.samples)
    k_gain, b_gain, _ = robust_gains(servos, gain_margin)
    return k_gain, b_gain


def prior_schedule(
    u0: np.ndarray, reference: np.ndarray, dt: float, prior: ServoPrior, gain_margin: float
) -> tuple[Schedule, float, float]:
    """The first trial's schedule: the prior's design on the reference's own k_env(t)."""
    k_gain, b_gain = prior_gains(prior, dt, gain_margin)
    n = len(reference) - 1
    k_env = reference_stiffness(reference)[:n]
    parameters = gain_schedule(k_gain, b_gain, float(u0[2]), k_env, dt)
    return Schedule(parameters, np.zeros(n)), k_gain, b_gain


#: How many of the plausible servos (beside the identified one) the gain design is made robust
#: for: those with the lowest ceilings (lifted_model.least_stable). The tracking design, which
#: goes nearer the ceiling, weighs them all.
CAUTIOUS_SERVOS = 4


def running_gain_is_no_worse(
    episode: Episode,
    parameters: np.ndarray,
    memory: SgIlcMemory,
    k_env: np.ndarray,
    running_k: float,
    running_b: float,
) -> bool:
    """Whether the schedule that ran is stable under the identified servo and is not predicted,
    by re-simulating the trial under that servo, to cost TRACKING_GAIN more than a new
    schedule's `parameters` (lifted_model.predicted_cost), which must not leave the positions
    the trials and the reference have visited (lifted_model.known_range), where that prediction
    cannot be trusted. The schedule that ran has shown on the robot that its loop holds, so the
    model is only asked to agree (no margin: a model that puts a gain that ran well near its
    ceiling is the pessimistic one), and one that calls it unstable is contradicted by the
    trial: the running gain is kept (a trial that itself shows its loop unstable,
    `oscillation_grows`, never gets here: SG-ILC cuts its gain first). A new design, not yet
    run, keeps its margin for every servo the trials allow, and must be predicted clearly
    better: a near tie is the model's error, and a softer loop it prefers by a hair can track
    several times worse."""
    if not spectral_radius(running_k, running_b, memory.servo) < 1.0:
        # The model calls unstable a loop that ran, and ran well: the trials have not pinned the
        # servo down, and nothing designed from it is run.
        return True
    trials = [memory.first, *memory.recent] if memory.first else [episode]
    ran = predicted_cost(episode, episode.parameters, memory.servo, k_env, memory.scales)
    new = predicted_cost(episode, parameters, memory.servo, k_env, memory.scales,
                         known_range(trials))  # fmt: skip
    return (1.0 - TRACKING_GAIN) * ran <= new


#: The gains tried, geometrically spaced from a design down to the running gain, for one whose
#: trial stays within the visited positions (`gain_within_known_range`), and the dampings tried
#: at each (those at or above its fastest-decaying one).
RANGE_STEPS = 8
RANGE_DAMPINGS = np.linspace(0.0, 1.5, 16)


def gain_within_known_range(
    episode: Episode,
    memory: SgIlcMemory,
    k_env: np.ndarray,
    design: tuple[float, float],
    running_k: float,
    damping_of: Callable[[float], float],
    margin_safe: Callable[[np.ndarray, np.ndarray], np.ndarray],
    schedule_of: Callable[[float, float], np.ndarray],
) -> tuple[float, float] | None:
    """The design (K, B) if its trial, re-simulated under the identified servo, stays within the
    positions the trials and the reference have visited (lifted_model.known_range, as far past
    them as a force map is continued, MAP_EXTENSION of the stroke); else the first (K, B) that
    does, by K from the design's down towards the running gain (RANGE_STEPS - 1 steps), at each
    K by B up from its `damping_of` (margin-safe ones only, `margin_safe(K, B)`); None if none
    does.

    Past those positions the environment is unknown (a switch's end stop beyond its stroke,
    into which a lagging servo's fastest-decaying loop overshoots): neither the force map nor
    the regression rule can vouch for that trial. More damping keeps the gain and trades decay
    for less overshoot; a lower gain that stays inside extends the visited positions for the
    next design."""
    candidates = [design]
    for k_gain in np.geomspace(design[0], max(running_k, 1e-9), RANGE_STEPS + 1)[:-1]:
        b_low = design[1] if k_gain == design[0] else damping_of(float(k_gain))
        dampings = np.concatenate([[b_low], RANGE_DAMPINGS[RANGE_DAMPINGS > b_low]])
        safe = margin_safe(np.full_like(dampings, k_gain), dampings)
        candidates += [(float(k_gain), float(b)) for b in dampings[safe]]
    candidates = list(dict.fromkeys(candidates))  # the loop's first is the design again
    within = known_range(trials_so_far(memory, episode), MAP_EXTENSION)
    for gains in (candidates[:1], candidates[1:]):
        if not gains:
            continue
        schedules = np.stack([schedule_of(k, b) for k, b in gains])
        with np.errstate(over="ignore", invalid="ignore"):
            x = predict_trial(episode, schedules, memory.servo, k_env)[..., 1]
        inside = stays_within(x, within)
        if inside.any():
            return gains[int(np.argmax(inside))]
    return None


def design_tracks_worse(
    episode: Episode,
    parameters: np.ndarray,
    memory: SgIlcMemory,
    k_env: np.ndarray,
    tolerance: float,
) -> bool:
    """Whether a new schedule's `parameters` are predicted, by re-simulating the trial under the
    identified servo, to leave a larger squared position error than the schedule that ran, by
    more than `tolerance` (the rule a trial that ran is judged by). The position alone decides:
    its prediction is sharp where the force's, through the binned stiffness, is not."""
    both = np.stack([episode.parameters, parameters])
    with np.errstate(over="ignore", invalid="ignore"):
        predicted = predict_trial(episode, both, memory.servo, k_env)
        ran, new = np.mean((episode.reference[1:, 1] - predicted[..., 1]) ** 2, axis=-1)
    return not new <= (1.0 + tolerance) * ran


#: What a learned trial may reach over the first trial's error, per channel.
LEARNED_TRIAL_LIMIT = 1.05
#: Of what is left of that allowance above the trial that ran (or above the first trial's
#: error, if higher), the share a tracking design or its shape may be predicted to take
#: (`exceeds_first_trial`); the rest is left to the prediction's error. Their trials are
#: predicted from a trial at a designed gain, near theirs, where the force map is sharp enough
#: to take the rest from them; a gain design, predicted from the first trial's map far from
#: where that trial ran (often pessimistic), may take all of it.
DESIGN_SHARE = 0.5


def exceeds_first_trial(
    episode: Episode,
    parameters: np.ndarray,
    memory: SgIlcMemory,
    k_env: np.ndarray,
    share: float = DESIGN_SHARE,
) -> np.ndarray:
    """Per schedule in `parameters` ((..., n, 3)): whether `episode` re-run with it is predicted
    (lifted_model.mapped_rmse) past its allowance in a channel: the higher of the first trial's
    error and the same prediction of the schedule that ran, plus `share` of what is left of
    LEARNED_TRIAL_LIMIT above that; a channel the trial that ran left at or above the limit
    (a noise floor, which is predicted near its first trial's error whatever the gain) may not
    get worse by more than three times the spread its noise gives a repeat
    (lifted_model.noise_spread).

    A learned trial must be no worse than the first in any channel, and where the reference
    does not fit the robot (a demonstration on another stiffness) tracking its position better
    makes the force worse. The map predicts that only over the positions the trial visited and
    just past them (lifted_model.MAP_EXTENSION): a design whose trial goes further is not held
    back here (nothing is known against it)."""
    new = mapped_rmse(episode, parameters, memory.servo, k_env)
    ran = mapped_rmse(episode, episode.parameters, memory.servo, k_env)
    first = memory.scales[1:]
    level = np.maximum(first, ran)
    room = LEARNED_TRIAL_LIMIT * first - level
    repeat = ran * (1.0 + 3.0 * noise_spread(episode)[1:])
    allowed = np.where(room > 0.0, level + share * room, repeat)
    return np.any(new > allowed, axis=-1)


def trials_so_far(memory: SgIlcMemory, episode: Episode) -> list[Episode]:
    """The first trial, the recent ones and `episode`, each once, for an identification."""
    return list({id(e): e for e in [memory.first, *memory.recent, episode] if e}.values())


def tracking_schedule(
    episode: Episode, memory: SgIlcMemory, u0: np.ndarray, k_env: np.ndarray, running_k: float
) -> np.ndarray | None:
    """The tracking design's schedule (tracking_design.py) from the trials so far, or None if
    no safe gain is predicted to track at least TRACKING_GAIN better than the one that ran."""
    dt = episode.dt
    trials = trials_so_far(memory, episode)
    servo, plausible = identify_servos(trials)
    bounding = least_stable(servo, plausible)
    margin = tracking_margin(trials, episode, episode.parameters, running_k)

    def schedule_of(k_gain: float, b_gain: float) -> np.ndarray:
        return gain_schedule(k_gain, b_gain, float(u0[2]), k_env[:-1], dt)

    def admissible(schedules: np.ndarray) -> np.ndarray:
        return ~exceeds_first_trial(episode, schedules, memory, k_env)

    k_gain, b_gain, cost = tracking_gains(
        episode, bounding, margin, k_env, memory.scales, running_k, schedule_of,
        known_range(trials), admissible,
    )  # fmt: skip
    ran = predicted_cost(episode, episode.parameters, servo, k_env, memory.scales)
    if not cost < (1.0 - TRACKING_GAIN) * ran:
        memory.history.append(f"tracking design (margin {margin:.3g}): no safe gain tracks better")
        return None
    if exceeds_first_trial(episode, schedule_of(k_gain, b_gain), memory, k_env):
        memory.history.append(
            f"tracking design K={k_gain:.3g}, B={b_gain:.3g} predicted past the first trial's"
            " error in a channel: not run"
        )
        return None
    memory.gain_k, memory.gain_b = k_gain, b_gain
    memory.history.append(
        f"tracking design K={k_gain:.3g}, B={b_gain:.3g} (margin {margin:.3g} over"
        f" {len(plausible)} plausible servos): predicted cost {cost:.3g} against {ran:.3g}"
    )
    return schedule_of(k_gain, b_gain)


def shaped_schedule(
    episode: Episode, memory: SgIlcMemory, u0: np.ndarray, k_env: np.ndarray
) -> np.ndarray | None:
    """The shaped design's schedule (tracking_design.shaped_gains) around the running constant
    gain (memory.gain_k, memory.gain_b), or None if no shape is safe and predicted at least
    SHAPED_GAIN better than the schedule that ran."""
    dt = episode.dt
    trials = trials_so_far(memory, episode)
    servo, plausible = identify_servos(trials)
    bounding = least_stable(servo, plausible, CAUTIOUS_SERVOS)
    margin = tracking_margin(trials, episode, episode.parameters, memory.gain_k)
    ceiling = stability_ceiling(memory.gain_b, servo)
    candidates = shaped_candidates(memory.gain_k, ceiling, k_env[:-1], dt)

    def schedule_of(k_gain: np.ndarray) -> np.ndarray:
        return gain_schedule(k_gain, memory.gain_b, float(u0[2]), k_env[:-1], dt)

    first_cost = trial_cost(memory.first or episode, memory.scales)
    gains, cost = shaped_gains(episode, bounding, margin, k_env, memory.scales, candidates,
                               schedule_of, first_cost, known_range(trials))  # fmt: skip
    ran = predicted_cost(episode, episode.parameters, servo, k_env, memory.scales)
    if gains is None or not cost < (1.0 - SHAPED_GAIN) * ran:
        memory.history.append("shaped design: no safe shape tracks better")
        return None
    if exceeds_first_trial(episode, schedule_of(gains), memory, k_env):
        memory.history.append("shaped design predicted past the first trial's error: not run")
        return None
    memory.history.append(
        f"shaped design K(t) {np.min(gains):.3g}..{np.max(gains):.3g} (margin {margin:.3g},"
        f" ceiling {ceiling:.3g}): predicted cost {cost:.3g} against {ran:.3g}"
    )
    return schedule_of(gains)
