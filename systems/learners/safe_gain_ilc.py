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
   lag with 0 to 2 ticks of dead time, the velocity's form and any velocity lead — in closed loop:
   each candidate is scored by re-simulating the whole trial (the known admittance law, the
   applied schedule, the reference) under it, so data from a stiff loop cannot pass a slow servo
   off as an ideal one (servo_identification.identify_servo, over the first and the latest
   trials). It identifies the environment's local stiffness k_env(t) from the measured
   force-position pairs.
   It then chooses the loop gain (K, B) with the fastest frozen loop among those that stay stable
   (spectral radius <= 0.98) with K off by ×`gain_margin` (default 1.5): a margin to the
   identified ceiling by construction. The per-step schedule realises that gain at every step
   despite the changing environment: b/m = B/Δt, k/m(t) = K/Δt² - (1/m) k_env(t) (so the knob's
   negative stiffness past its over-centre point is compensated), 1/m kept at its initial value
   unless k/m would go negative. The gain may be approached in steps of at most ×`ramp_factor`
   per trial (by default it goes to the margin-safe design at once: intermediate gains help
   little and, on the knob, can be worse than either end). After a prior's first trial the
   design keeps the running damping B where that is margin-safe at the new K: the identified
   servo's fastest-decaying B is sharp in a lag one trial identifies loosely, and less damping
   than the prior's buys decay, not tracking. If a trial comes out worse than the best so far
   (by `REGRESSION_TOLERANCE`), the learner restores the best schedule and caps the gain there:
   it never runs a second trial past a gain that did not help. A trial whose own velocity shows
   its loop ran unstable, an oscillation that grows window after window into the trial's end
   (base.oscillation_grows: a servo outside the identified family, such as the
   station's PD joints under 20 ms of command smoothing, can make the prior's gain do that), is
   never the best schedule: the next trial runs at `UNSTABLE_DETUNE` of its gain, which caps
   every later design, whatever the servo model says. Before leaving a running gain for
   the design it also predicts both (lifted_model.predicted_cost: the trial re-simulated under
   the identified servo with either schedule) and keeps the running one if that servo agrees it
   is stable (it ran: no margin is asked of it) and it is predicted no worse: the design picks
   the fastest decaying loop, not the smallest tracking error, and a prior's gain can track
   better than it. Table I's gain is weighed on the position alone (`design_tracks_worse`):
   the design is not run where the re-simulated trial says it tracks the position worse (at
   20 Hz a nearly lag-free servo's fastest-decaying loop can), the prediction of the position
   being sharp where the force's, through the binned stiffness, is not. From any start, no
   design runs that the trial's own force-position map puts past the first trial's error in a
   channel (`exceeds_first_trial`): where the reference does not fit the robot, a loop
   that tracks the position better makes the force worse.
2. Feed-forward (optional, `feedforward: true`). Once the gains have settled, a norm-optimal ILC
   step per trial on a per-step feed-forward acceleration a_ff(t), through the lifted linearised
   loop built from the same identified servo and k_env(t) (lifted_model.feedforward_update). It
   removes the repeatable part of the error that feedback alone leaves (the lag's demand), down to
   the noise floor; its step gain halves once a step stops paying or a step makes the trial's
   position worse (the best schedule is then restored; each step is judged on the position it
   targets, the force guarded by `first_trial_guard`), and it is dropped, the best schedule
   kept, if a step at the smallest gain still makes it worse, or if after
   `FEEDFORWARD_PATIENCE` trials it has not cut the cost by `FEEDFORWARD_MIN_GAIN` (a plant the
   linear model does not describe well enough). It starts only from a trial whose loop the
   identified servo agrees is stable and whose position error its replay reproduces, or whose loop
   keeps the design's margin under it (`_feedforward_model_holds`: a step inverts the model on that
   error; where the model misses much of it a step in a well-damped loop still goes the right way,
   as against a stiff latch, but near the ceiling the miss is amplified, as on an arm whose fast
   command smoothing lets the first trial ring on a button's snap), and each step is predicted with
   what an earlier step's trial ran above its prediction in a channel, per unit of the change it
   made (`miss_per_change`: the model's error in a change's response grows with the change, so a
   second full step after a missed one can run far past what the model alone puts just under the
   guard); where a channel's allowance to 1.05x lies within its noise (`noise_bound`: a torque
   at the sensor's noise) the steps start at half the gain and the first that runs above its
   prediction there ends the feed-forward; none runs there if the force chatters while the
   reference rests before its stroke (`rest_chatters`: a contact the tool rests on whose
   response to a step the force-position map cannot see). A step's trial that grows an
   oscillation (as in the gains, above) is never the best: the Q-filter's corner is cut
   (`_lower_corner`, down to `FEEDFORWARD_CUTOFF_MIN_HZ`; past it the feed-forward ends) and the
   next trial runs the same schedule filtered at the new corner, without a new step, before the
   steps go on under it.
   Two choices make it work on the full station, not only on the reduced model:
   - the step targets the position error only (`FEEDFORWARD_FORCE_WEIGHT` 0): the references
     are demonstrations — position and force recorded together, at the task's speed — so
     tracking the demonstrated position makes the environment produce the demonstrated force,
     while the linearised force channel (e_f = k_env Δx with a binned k_env) is wrong exactly
     where the force error is (contact onsets, the knob's backlash and detent, the latch): with
     the force rows weighted like the position rows the knob's step made it worse every time;
   - the schedule is Q-filtered (`FEEDFORWARD_CUTOFF_HZ`, zero-phase low-pass, the standard
     robust ILC): above ~10 Hz the first-order servo model does not describe the arm (its PD
     joints, the IK, contact transients), and an unfiltered step there replayed the last trial's
     transients and noise (the button regressed every third trial). At Δt = 0.05 s the corner
     is at Nyquist and the filter does nothing.
   With `feedforward: false` ("parameters only") users see what the gains alone do.
3. Tracking design (`tracking_headroom`). The fastest-decaying design of part 1 is not the
   best-tracking one: feedback alone leaves an error that falls roughly as 1/K up to the
   ceiling. Once the gains have settled, the learner designs once more,
   for tracking (tracking_design.py): the constant gain whose re-simulated trial tracks best,
   stable for every servo the trials cannot rule out (servo_identification.identify_servos) with a
   margin that follows the stiffness's spread between trials instead of a fixed ×1.5. It runs
   only if predicted at least TRACKING_GAIN better than the schedule that ran, and is judged by
   the same regression rule as any gain step. From that constant's trial it then shapes the gain
   per step (tracking_design.shaped_gains: higher in contact, lower while the start's offset
   decays), under the same rules. The parameters-only methods always take this part; the
   feed-forward ones only where the identified ceiling lies far above the gain that ran
   (FEEDBACK_HEADROOM): the fastest-decaying gain stays near the same K whatever the control
   period while the ceiling grows as the period shrinks, and there the error only feedback
   rejects (the noise, the stiffness's change from trial to trial) is most of what the
   feed-forward leaves; nearer the ceiling the two trials it takes go to the feed-forward.

Every design, the prior's gain weighed against the identified one included, is refused if its
re-simulated trial leaves the positions the trials and the reference have visited
(lifted_model.known_range): there the binned stiffness only extrapolates, and a switch's end stop
is far stiffer than its last visited slope. A gain design whose trial would go further past them
than a force map is continued runs instead the largest gain between it and the running one whose
trial does not (gain_schedule.gain_within_known_range): that trial widens what is known for the
next design. A trial of the schedule that is already the best coming out worse is its noise,
and restores nothing; where such repeats spread far beyond their noise, the robot itself
changes from trial to trial, and the feed-forward's guard and its misses are widened by that
spread (`_note_repeat`). The learner's place in all this is one
`Phase`, moving only forward: GAINS (part 1) → SETTLED → TRACKED → SHAPED (part 3) →
FEEDFORWARD (part 2) → DROPPED; each update first undoes a change that made the trial worse,
then takes its phase's step (`sg_ilc_update`).

The first trial. Before any trial there are no data to identify from, but there is prior
knowledge (`SgIlcConfig.prior`, a `ServoPrior`, systems/learners/gain_schedule.py): the range of
lag and dead time a position-servoed arm follows its command with, and the reference, a
demonstration whose own position-force pairs give k_env(t) (`reference_stiffness`). The first
trial runs the same margin-safe design as later ones, done for the whole range at once
(`robust_gains` over `prior_servos`), realised on the reference's k_env(t). It replaces Table
I's parameters, with which the measured-error law barely follows a lagging servo (no switch
operates on the station). `prior: None` starts from Table I's u0. From the second trial on,
everything is identified.

No oracle knowledge: the servo, the stiffness and the ceiling all come from logged trials and,
for the first trial, from a stated prior and the reference.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from systems.learners.base import Episode, Schedule, ScheduleLearner
from systems.learners.gain_schedule import (
    CAUTIOUS_SERVOS,
    DESIGN_SHARE,
    LEARNED_TRIAL_LIMIT,
    ServoPrior,
    design_tracks_worse,
    effective_gain,
    exceeds_first_trial,
    gain_schedule,
    gain_within_known_range,
    prior_schedule,
    running_gain_is_no_worse,
    shaped_schedule,
    tracking_schedule,
)
from systems.learners.lifted_model import (
    EXPLAINED_SHARE,
    adapted_step_gain,
    damping_for,
    error_scales,
    explained_share,
    guarded_feedforward_update,
    least_stable,
    noise_sigma,
    noise_spread,
    position_cost,
    q_filter,
    robust_gains,
    robust_mask,
    spectral_radius,
    stability_ceiling,
    trial_cost,
)
from systems.learners.servo_identification import (
    ServoModel,
    identify_servos,
    identify_stiffness,
)

#: A feed-forward step pays if it cuts the position cost to this fraction of the last trial's
#: (else lifted_model.adapted_step_gain halves the step gain, or the feed-forward has converged).
STEP_PROGRESS = 0.8


#: The servo is identified from the first trial and the latest IDENTIFICATION_TRIALS - 1.
IDENTIFICATION_TRIALS = 3
#: While the gains change, a trial this much worse than the best (relative cost) is a regression.
REGRESSION_TOLERANCE = 0.02
#: Once they have settled, trials differ by their noise: only a clear loss is a regression.
FEEDFORWARD_REGRESSION_TOLERANCE = 0.5
#: The feed-forward's norm-optimal step gain: its first, and the smallest it is halved to.
FEEDFORWARD_GAIN = 0.8
FEEDFORWARD_GAIN_MIN = 0.1
#: After this many feed-forward trials it must have cut the gains alone's position cost by
#: FEEDFORWARD_MIN_GAIN, or it is dropped (a plant the linear model does not describe).
FEEDFORWARD_PATIENCE = 5
FEEDFORWARD_MIN_GAIN = 0.05
#: The step's Tikhonov weight on the feed-forward's change (lifted_model.feedforward_update).
FEEDFORWARD_REGULARISATION = 1e-4
#: The Q-filter's corner: above it the first-order servo model does not describe the arm.
FEEDFORWARD_CUTOFF_HZ = 10.0
#: The step targets the position: the references are demonstrations (module docstring, part 2).
FEEDFORWARD_FORCE_WEIGHT = 0.0
#: With the feed-forward, the tracking design runs first where the identified ceiling lies this
#: many times above the gain that ran (module docstring, part 3).
FEEDBACK_HEADROOM = 8.0


@dataclass
class SgIlcConfig:
    """Settings of SG-ILC; the defaults are the ones the registry's methods run with. What does
    not vary between them is a module constant below, with its reason.

    gain_margin: every design not yet run must stay stable with its gain off by this factor;
    ramp_factor: the most the gain may grow per trial (module docstring, part 1).

    prior: the servo prior that designs the first trial (`ServoPrior()`, the registry's
    `sg_ilc_prior*` methods, `make demo`'s); None (`sg_ilc*`) starts from Table I's u0, as the
    paper does.

    tracking_headroom: after the gains settle, redesign them once for tracking (module
    docstring, part 3) if the identified ceiling is at least this many times the gain that ran:
    0 (the parameters-only methods) always, FEEDBACK_HEADROOM (the feed-forward ones) where
    the fastest-decaying gain leaves most of the loop's room unused, inf never.

    first_trial_guard: once learning the feed-forward, a trial in which any channel's RMSE
    reaches this fraction of the first trial's counts as a regression, whatever the position
    did (None: only the position counts); a channel the gains left above it is held at its
    first trial's error instead, widened by its noise (`guard_levels`). The steps are judged on
    the position they target (a force error that moves from trial to trial by as much as a step
    changes it, as a real sensor's does, must not undo them), so this guard is what keeps the
    force, which they do not target, from drifting back up to its first trial's error.

    feedforward_converged: once the feed-forward's best trial is under this fraction of the
    gains alone's position cost, the first step that no longer cuts it by a fifth ends the
    learning (the best schedule kept): on the station the steps from there replayed the
    trials' noise and moved the force they do not target by more than its own spread (None:
    the step gain halves instead and the steps go on).
    """

    prior: ServoPrior | None = None
    feedforward: bool = True
    tracking_headroom: float = FEEDBACK_HEADROOM
    gain_margin: float = 1.5
    ramp_factor: float = 1e5
    first_trial_guard: float | None = 0.9
    feedforward_converged: float | None = 0.1


class Phase(Enum):
    """Where SG-ILC's learning stands (module docstring); it moves only forward, in this order,
    and may skip a phase (no tracking design without the headroom for it, no feed-forward
    with `feedforward: false`)."""

    GAINS = "gains"  # identifying the servo and designing the loop gain, trial by trial
    SETTLED = "settled"  # the gains are fixed; the tracking design or the feed-forward is next
    TRACKED = "tracked"  # the tracking design's constant gain has been proposed
    SHAPED = "shaped"  # its shaped per-step gain has been proposed (parameters only: the last)
    FEEDFORWARD = "feedforward"  # feed-forward steps, each judged on the position
    DROPPED = "dropped"  # the feed-forward stopped: the best schedule is kept


PHASES = list(Phase)
#: The phases in which trials are judged on their position and the force guard holds.
FEEDFORWARD_PHASES = (Phase.FEEDFORWARD, Phase.DROPPED)
#: The phases whose trials ran a new gain design, judged by REGRESSION_TOLERANCE.
GAIN_PHASES = (Phase.GAINS, Phase.TRACKED, Phase.SHAPED)


@dataclass
class SgIlcMemory:
    """What SG-ILC remembers between trials."""

    first: Episode | None = None
    recent: list[Episode] = field(default_factory=list)
    servo: ServoModel | None = None
    plausible: list[ServoModel] = field(default_factory=list)  # servos the trials allow
    gain_k: float = 0.0
    gain_b: float = 0.0
    designed: bool = False  # a trial has run at a gain designed from identified data
    kept_running: bool = False  # the running (prior) gain was kept once over the design
    damped_for_range: bool = False  # a design's damping was raised to stay in the known range
    prior_k: float | None = None
    prior_b: float | None = None
    gain_cap: float = np.inf
    identified_ceiling: float = 0.0
    target_k: float = 0.0
    best_cost: float = np.inf
    best_schedule: Schedule | None = None
    best_k: float = 0.0
    phase: Phase = Phase.GAINS
    feedforward_gain: float = 0.0
    feedforward_cost: float = np.inf  # the last feed-forward trial's position cost
    gains_only_cost: float = np.inf
    guard_levels: np.ndarray | None = None  # first_trial_guard per channel [x, f] (guard_levels)
    step_levels: np.ndarray | None = None  # what a feed-forward step may be predicted to reach
    # The last step's predicted [x, f] (over the first trial's error) and its change's RMS, and
    # the most a step's trial ran above its prediction per unit of that change.
    step_prediction: tuple[np.ndarray, float] | None = None
    miss_per_change: np.ndarray = field(default_factory=lambda: np.zeros(2))
    # Each step's trial: [x, f] it ran, its prediction, its change (the misses, `_note_miss`).
    steps_run: list[tuple[np.ndarray, np.ndarray, float]] = field(default_factory=list)
    guard_episode: Episode | None = None  # the trial the guard's levels were fixed on
    best_runs: list[np.ndarray] = field(default_factory=list)  # [x, f] of the best's trials
    trial_spread: np.ndarray = field(default_factory=lambda: np.zeros(2))  # `_note_repeat`
    noise_bound: np.ndarray = field(default_factory=lambda: np.zeros(2, dtype=bool))  # [x, f]
    feedforward_trials: int = 0
    feedforward_backed_off: bool = False
    feedforward_cutoff_hz: float = FEEDFORWARD_CUTOFF_HZ  # the Q-filter's corner (`_lower_corner`)
    scales: np.ndarray | None = None
    history: list[str] = field(default_factory=list)

    def advance(self, phase: Phase) -> None:
        """Move on to `phase` if it is later than the current one (the phases never go back)."""
        if PHASES.index(phase) > PHASES.index(self.phase):
            self.phase = phase


def _first_trial_ratio(episode: Episode, memory: SgIlcMemory) -> np.ndarray:
    """Each channel's RMSE [x, f] over the first trial's (the scales)."""
    return np.sqrt(np.mean(episode.error[1:, 1:] ** 2, axis=0)) / memory.scales[1:]


def guard_levels(
    episode: Episode, memory: SgIlcMemory, guard: float
) -> tuple[np.ndarray, np.ndarray]:
    """The guard's levels per channel [x, f] over the first trial's error, fixed on the trial
    the feed-forward starts from: (what a trial may reach, what a step may be predicted to).

    `guard` for both, unless the gains left a channel above that already (a force at its noise
    floor, or one the reference does not fit, which no step can bring under it): such a channel
    is held at its first trial's error, or where the gains left it if that is higher. A trial
    may reach that widened by three times the spread its noise alone gives a repeat (a repeat
    of the same schedule must not count as a regression); a step may be predicted to take only
    DESIGN_SHARE of what is left above it of LEARNED_TRIAL_LIMIT, and never past the widened
    level: steps taken each within the noise drift the channel up to the widened level, and a
    repeat of the schedule they leave goes past the limit.
    """
    ratio = _first_trial_ratio(episode, memory)
    held = np.maximum(ratio, 1.0)
    judged = held * (1.0 + 3.0 * noise_spread(episode)[1:])
    step = np.minimum(held + DESIGN_SHARE * np.maximum(LEARNED_TRIAL_LIMIT - held, 0.0), judged)
    return np.where(ratio < guard, guard, judged), np.where(ratio < guard, guard, step)


#: Runs of one schedule that differ by more than this many times the spread their noise alone
#: gives are a robot that changes from trial to trial (`_note_repeat`).
TRIAL_TO_TRIAL_FACTOR = 3.0


def _note_repeat(memory: SgIlcMemory, episode: Episode) -> None:
    """A trial that ran the best schedule again: where its runs spread by more than
    TRIAL_TO_TRIAL_FACTOR times what their noise gives (relative standard deviations), the
    robot itself changes between trials (a stiffness that varies, a start pose that scatters),
    and a trial's error there is as much that trial's draw as the schedule's. The guard's trial
    level is then widened by three of that spread's standard deviations, and so is what a
    step's trial counts as its miss (`_refresh_misses`): a draw must not undo, nor stop, the
    steps on such a robot, while the repeats of a robot that does not change keep the noise's
    levels. `trial_spread` is that standard deviation per channel [x, f], in units of the first
    trial's error (0 where the runs spread as their noise does)."""
    memory.best_runs.append(_first_trial_ratio(episode, memory))
    if len(memory.best_runs) < 2:
        return
    runs = np.array(memory.best_runs)
    spread = np.std(runs, axis=0, ddof=1)
    beyond = spread > TRIAL_TO_TRIAL_FACTOR * noise_spread(episode)[1:] * np.mean(runs, axis=0)
    if not np.any(beyond & (spread > memory.trial_spread)):
        return
    memory.trial_spread = np.maximum(memory.trial_spread, np.where(beyond, spread, 0.0))
    memory.history.append(
        f"repeats of the best schedule spread by {np.round(spread, 3)} of the first trial's"
        " [x, f] error: the robot changes between trials, the guard widened by it"
    )
    _refresh_misses(memory)
    _widen_guard(memory)


def _widen_guard(memory: SgIlcMemory) -> None:
    """The guard's trial levels at least three trial-to-trial spreads (`_note_repeat`) above
    where the trial they were fixed on held each channel."""
    if memory.guard_levels is not None and memory.guard_episode is not None:
        held = np.maximum(_first_trial_ratio(memory.guard_episode, memory), 1.0)
        widened = np.where(memory.trial_spread > 0.0, held + 3.0 * memory.trial_spread, 0.0)
        memory.guard_levels = np.maximum(memory.guard_levels, widened)


def _note_miss(memory: SgIlcMemory, episode: Episode) -> None:
    """This trial ran a feed-forward step: how far it came out above its prediction."""
    predicted, change = memory.step_prediction
    memory.steps_run.append((_first_trial_ratio(episode, memory), predicted, change))
    memory.step_prediction = None
    _refresh_misses(memory)


def _refresh_misses(memory: SgIlcMemory) -> None:
    """`miss_per_change`: the most a step's trial ran above its prediction per channel, per unit
    of its change, beyond three of the robot's trial-to-trial spreads (`_note_repeat`)."""
    memory.miss_per_change = np.zeros(2)
    for ran, predicted, change in memory.steps_run:
        miss = (ran - predicted - 3.0 * memory.trial_spread) / max(change, 1e-300)
        memory.miss_per_change = np.maximum(memory.miss_per_change, miss)


def _near_first_trial(episode: Episode, memory: SgIlcMemory, config: SgIlcConfig) -> bool:
    """Whether a channel's RMSE reached its guard level (`guard_levels`) over the first trial's."""
    if config.first_trial_guard is None or memory.scales is None:
        return False
    levels = memory.guard_levels if memory.guard_levels is not None else config.first_trial_guard
    return bool(np.any(_first_trial_ratio(episode, memory) >= levels))


def _same_schedule(a: Schedule, b: Schedule | None) -> bool:
    return (
        b is not None
        and np.array_equal(a.parameters, b.parameters)
        and np.array_equal(a.feedforward, b.feedforward)
    )


def _identify(memory: SgIlcMemory, episode: Episode, config: SgIlcConfig) -> None:
    """The servo and the plausible set from the first and the latest trials (Phase.GAINS only:
    once the gains have settled the loop no longer changes, and neither does the model). The
    first trial (the prior's design, or Table I's) is the least stiff one, so it always takes
    part."""
    memory.first = memory.first or episode
    memory.recent = [*memory.recent, episode][-(IDENTIFICATION_TRIALS - 1) :]
    others = (e for e in memory.recent if e is not memory.first)
    admits = config.prior.admits if config.prior is not None else None
    memory.servo, memory.plausible = identify_servos([memory.first, *others], admits)


def _restore_best(memory: SgIlcMemory, current_k: float, cause: str, config: SgIlcConfig) -> None:
    """After a change that did not help: the gain is capped at the best schedule's, the gains
    settle, and a feed-forward step is shortened (dropped if it failed at its shortest: the
    model does not describe this plant)."""
    memory.gain_cap = min(memory.gain_cap, memory.best_k)
    memory.advance(Phase.SETTLED)
    memory.history.append(f"{cause} at K={current_k:.3g}: restored the best schedule")
    if memory.phase in FEEDFORWARD_PHASES:
        if memory.feedforward_gain <= FEEDFORWARD_GAIN_MIN:
            memory.advance(Phase.DROPPED)
            memory.history.append("feed-forward regressed at its smallest step: dropped it")
        memory.feedforward_gain = max(0.5 * memory.feedforward_gain, FEEDFORWARD_GAIN_MIN)
        memory.feedforward_backed_off = True


def _running_gain(memory: SgIlcMemory, episode: Episode, current_k: float) -> tuple[float, float]:
    """The loop gain (K, B) that ran: the one designed for it, or Table I's as it ran."""
    if memory.gain_k > 0.0:
        return memory.gain_k, memory.gain_b
    return current_k, float(np.median(episode.dt * episode.parameters[:, 0]))


def _gain_step(
    schedule: Schedule,
    memory: SgIlcMemory,
    episode: Episode,
    u0: np.ndarray,
    k_env_samples: np.ndarray,
    current_k: float,
    config: SgIlcConfig,
) -> Schedule | None:
    """Phase.GAINS: the next trial's gain design, the running gain kept, or None once the gains
    have settled (the phase then moves on in the same update)."""
    dt = episode.dt
    k_env = k_env_samples[:-1]
    # A design not yet run must hold for the servos the trials cannot rule out.
    cautious = least_stable(memory.servo, memory.plausible, CAUTIOUS_SERVOS)
    target_k, _, _ = robust_gains(cautious, config.gain_margin)
    memory.target_k = target_k
    memory.identified_ceiling = stability_ceiling(0.0, memory.servo)
    next_k = min(target_k, max(current_k, 1e-9) * config.ramp_factor, memory.gain_cap)
    # A prior's damping was chosen for its whole servo range, and one raised to keep a trial
    # within the visited positions for the overshoot it prevents: kept where still margin-safe.
    kept_damping = memory.prior_b is not None or memory.damped_for_range
    floor_b = memory.gain_b if kept_damping else 0.0
    next_b = damping_for(next_k, cautious, config.gain_margin, at_least=floor_b)
    # The gains settle once a trial has run the design (the prior's gain, even if higher, was
    # not designed from data: the identified design always gets its own trial).
    settled = memory.designed and memory.gain_k >= min(target_k, memory.gain_cap) * 0.999
    memory.designed = True

    def schedule_of(k_gain: float, b_gain: float) -> np.ndarray:
        return gain_schedule(k_gain, b_gain, float(u0[2]), k_env, dt)

    parameters = schedule_of(next_k, next_b)
    running_k, running_b = _running_gain(memory, episode, current_k)
    changed = not (np.isclose(next_k, running_k, rtol=1e-3) and np.isclose(next_b, running_b))
    if (
        settled
        and not changed
        and config.feedforward
        and not _tracking_follows(memory, current_k, config)
    ):
        # That trial ran this very design: the feed-forward starts from it, on its own k_env(t)
        # (a trial more of the same gain realised on that k_env bought nothing the feed-forward
        # does not correct, and cost it a trial). A tracking design that follows gets that
        # trial: its margin follows the stiffness's spread between the trials it has.
        memory.advance(Phase.SETTLED)
        return None
    refused = ""
    if changed:
        inside = gain_within_known_range(
            episode, memory, k_env_samples, (next_k, next_b), running_k,
            lambda k_gain: damping_for(k_gain, cautious, config.gain_margin, at_least=floor_b),
            lambda k_gains, b_gains: robust_mask(k_gains, b_gains, cautious, config.gain_margin),
            schedule_of,
        )  # fmt: skip
        if inside is None:
            refused = "predicted to leave the positions the trials and the reference have visited"
        elif inside != (next_k, next_b):
            memory.history.append(
                f"design K={next_k:.3g}, B={next_b:.3g} predicted to leave the visited positions:"
                f" K={inside[0]:.3g}, B={inside[1]:.3g}"
            )
            memory.damped_for_range = memory.damped_for_range or inside[1] > next_b
            next_k, next_b = inside
            parameters = schedule_of(next_k, next_b)
    # Only a prior's running gain is weighed against the design (from Table I the design is
    # taken unless predicted to track the position worse, below).
    keep = (
        changed
        and not refused
        and memory.prior_k is not None
        and running_gain_is_no_worse(
            episode, parameters, memory, k_env_samples, running_k, running_b
        )
    )
    if not keep and changed and not refused:
        if memory.prior_k is None and design_tracks_worse(
            episode, parameters, memory, k_env_samples, REGRESSION_TOLERANCE
        ):
            # From Table I the design is otherwise taken unweighed: where even the sharp
            # position prediction says it tracks worse, running it would only show that (and
            # be undone).
            refused = "predicted to track the position worse than the running gain"
        elif exceeds_first_trial(episode, parameters, memory, k_env_samples, share=1.0):
            # Where the reference does not fit the robot, tracking its position costs force: a
            # design the trial's own force map puts past the first trial's error is not run (a
            # gain between the two ends can be worse than either, the map no sharper there).
            refused = "predicted past the first trial's error in a channel"
    if refused:
        memory.history.append(
            f"design K={next_k:.3g}, B={next_b:.3g} {refused}: kept the running gain"
            f" K={running_k:.3g}"
        )
        memory.gain_k, memory.gain_b = running_k, running_b
        memory.advance(Phase.SETTLED)
        return None
    if not keep:
        if settled:
            memory.advance(Phase.SETTLED)
        memory.gain_k, memory.gain_b = next_k, next_b
        return Schedule(parameters, schedule.feedforward)
    # The schedule that ran is margin-safe under the identified servo and predicted to do at
    # least as well as the new design: keep it. Where the first trial confirms the prior (its
    # identified servo inside the prior's range) the feed-forward starts from it at once, each
    # step guarded as always; otherwise (an unexpected servo, or the tracking design, nearer
    # the ceiling) a second trial confirms the choice first: one trial's model is not trusted.
    memory.history.append(
        f"kept the running gain K={running_k:.3g}, B={running_b:.3g}: predicted no worse"
        f" than the design K={next_k:.3g}, B={next_b:.3g}"
    )
    if settled:
        memory.advance(Phase.SETTLED)
    confirmed = bool(config.feedforward and config.prior and config.prior.admits(memory.servo))
    if not (confirmed or memory.kept_running):
        memory.kept_running = True
        return schedule
    memory.advance(Phase.SETTLED)
    return None


#: A loop seen to run unstable (base.oscillation_grows) runs next at this share of its
#: gain, which also caps every later design: the trial has shown what the servo model may not.
UNSTABLE_DETUNE = 0.6


def _detuned(
    schedule: Schedule, memory: SgIlcMemory, running: tuple[float, float], inverse_mass: float,
    k_env: np.ndarray, dt: float,
) -> Schedule:  # fmt: skip
    """The next trial's schedule after one whose loop ran unstable at the loop gain `running`
    (K, B): its gain cut to UNSTABLE_DETUNE and capped there, its damping kept, realised on
    `k_env`. The unstable trial is never the best schedule, so no regression restores it."""
    running_k, running_b = running
    memory.gain_cap = min(memory.gain_cap, UNSTABLE_DETUNE * running_k)
    memory.gain_k, memory.gain_b = memory.gain_cap, running_b
    memory.history.append(
        f"the loop ran unstable at K={running_k:.3g}, B={running_b:.3g} (an oscillation that grew"
        f" to the trial's end): the gain cut to K={memory.gain_k:.3g} and capped there"
    )
    parameters = gain_schedule(memory.gain_k, running_b, inverse_mass, k_env, dt)
    return Schedule(parameters, schedule.feedforward)


def _tracking_follows(memory: SgIlcMemory, current_k: float, config: SgIlcConfig) -> bool:
    """Whether the tracking design runs once the gains settle: the identified ceiling at least
    `config.tracking_headroom` times the gain that ran (module docstring, part 3)."""
    return memory.identified_ceiling / max(current_k, 1e-9) >= config.tracking_headroom


def _feedforward_model_holds(
    episode: Episode,
    memory: SgIlcMemory,
    k_env_samples: np.ndarray,
    current_k: float,
    config: SgIlcConfig,
) -> bool:
    """Whether a feed-forward may be designed on the identified servo from this trial: the
    servo agrees that the loop that ran is stable, and either its replay reproduces the trial's
    position error (`explained_share`) or the loop keeps the design's margin under it. A step
    inverts the lifted model on the trial's error; a model that calls the loop that ran unstable
    is contradicted by the trial (as for the gains, nothing is designed from it); one that
    misses much of the error still steps the right way where the loop is well damped (a latch
    the tool is held against), but near the loop's ceiling its error is amplified (a fast
    servo's trial ringing on a button's snap)."""
    k_gain, b_gain = _running_gain(memory, episode, current_k)
    if not spectral_radius(k_gain, b_gain, memory.servo) < 1.0:
        return False
    if explained_share(episode, memory.servo, k_env_samples) >= EXPLAINED_SHARE:
        return True
    margin = robust_mask(np.array([k_gain]), np.array([b_gain]), [memory.servo], config.gain_margin)
    return bool(margin[0])


def _start_feedforward(
    schedule: Schedule, memory: SgIlcMemory, episode: Episode, config: SgIlcConfig
) -> float:
    """Phase.FEEDFORWARD begins from this schedule: from here on the trials are judged on their
    position, and the force guard's levels are fixed on this trial. Returns its position cost."""
    cost = position_cost(episode, memory.scales)
    memory.advance(Phase.FEEDFORWARD)
    memory.best_cost, memory.best_schedule = cost, schedule
    memory.best_runs = [_first_trial_ratio(episode, memory)]
    memory.feedforward_gain = FEEDFORWARD_GAIN
    memory.gains_only_cost = cost
    memory.guard_episode = episode
    if config.first_trial_guard is not None:
        memory.guard_levels, memory.step_levels = guard_levels(
            episode, memory, config.first_trial_guard
        )
        _widen_guard(memory)
        memory.noise_bound = noise_bound(episode, memory, config.first_trial_guard)
        if np.any(memory.noise_bound):
            memory.feedforward_gain = NOISE_BOUND_GAIN
            memory.history.append(
                f"a channel's allowance to {LEARNED_TRIAL_LIMIT}x lies within its noise"
                f" {memory.noise_bound} [x, f]: steps from gain {NOISE_BOUND_GAIN}, the first"
                " that runs above its prediction there ends the feed-forward"
            )
    return cost


#: The first step's gain where a channel is noise-bound (`noise_bound`): half the usual.
NOISE_BOUND_GAIN = 0.5 * FEEDFORWARD_GAIN


#: A trial's noise estimate (`noise_sigma`) is its sensor's where it is at least this many times
#: what the same estimate gives on the reference, a smooth demonstration (`noise_bound`).
NOISE_CREDIBLE = 4.0


def noise_bound(episode: Episode, memory: SgIlcMemory, guard: float) -> np.ndarray:
    """Per channel [x, f]: held by the guard (`guard_levels`: the gains left it above `guard`),
    with what is left to LEARNED_TRIAL_LIMIT within three noise spreads of a repeat (a torque at
    the sensor's noise, as the e-stop reset's on the station), where that noise is credibly the
    sensor's (NOISE_CREDIBLE: at 20 Hz a switch's force curve bends between samples as much as
    the noise does, and the estimate is the curve's). There the model's force prediction cannot
    be told from the noise, a step's own trial is all that shows what it does to the channel,
    and a repeat of a schedule that raised it by less than the noise still runs past the limit:
    the steps start at NOISE_BOUND_GAIN, and the first whose trial runs above its prediction
    there, near the limit, ends the feed-forward (`_noise_bound_miss`)."""
    ratio = _first_trial_ratio(episode, memory)
    held = np.maximum(ratio, 1.0)
    within = LEARNED_TRIAL_LIMIT - held <= 3.0 * noise_spread(episode)[1:] * held
    credible = noise_sigma(episode.measured) >= NOISE_CREDIBLE * noise_sigma(episode.reference)
    return (ratio >= guard) & within & credible[1:]


def _noise_bound_miss(memory: SgIlcMemory, episode: Episode) -> bool:
    """Whether this step's trial ran above its prediction on a noise-bound channel by more
    than its noise spread (`noise_bound`; and than three of the robot's trial-to-trial
    spreads, `_note_repeat`), to where a repeat of it could reach LEARNED_TRIAL_LIMIT within
    three noise spreads: a model that misses there leaves the next step no room."""
    predicted = memory.step_prediction[0]
    ran, spread = _first_trial_ratio(episode, memory), noise_spread(episode)[1:]
    missed = ran - predicted > spread * predicted + 3.0 * memory.trial_spread
    over = missed & (ran * (1.0 + 3.0 * spread) >= LEARNED_TRIAL_LIMIT)
    return bool(np.any(memory.noise_bound & over))


#: The reference rests while its position is within this share of its stroke from its start.
REST_SHARE = 0.01
#: Ticks of the moving average a resting force's chatter is measured against (`rest_chatters`).
CHATTER_WINDOW = 12
#: A resting force chatters where it varies about its moving average by more than this many
#: times the trial's noise σ (white noise alone: about once).
CHATTER_FACTOR = 2.0


def rest_chatters(episode: Episode) -> bool:
    """Whether the trial's force chatters while the reference rests before its stroke: its
    tick-to-tick variation about a moving average (CHATTER_WINDOW) above CHATTER_FACTOR times the
    trial's noise σ (`noise_sigma`). Such a contact (the tool resting on a latch's head under a
    fast servo) changes its force with the smallest shift of the schedule, by as much as a
    stiffness the binned force-position map lumps into one bin cannot show: on a noise-bound
    channel (`noise_bound`) no step is then both within the limit and large enough for its
    trial to show what it does, so none is run."""
    reference = episode.reference[:, 1]
    moved = np.abs(reference - reference[0]) >= REST_SHARE * np.ptp(reference)
    rest = episode.measured[1 : int(np.argmax(moved)) if np.any(moved) else None, 2]
    if len(rest) < 3 * CHATTER_WINDOW:
        return False
    average = np.convolve(rest, np.ones(CHATTER_WINDOW) / CHATTER_WINDOW, mode="valid")
    start = CHATTER_WINDOW // 2
    chatter = np.std(rest[start : start + len(average)] - average)
    return bool(chatter > CHATTER_FACTOR * noise_sigma(episode.measured)[2])


def _step_limits(memory: SgIlcMemory, episode: Episode) -> np.ndarray:
    """What a step from `episode` may be predicted to reach per channel [x, f] over the first
    trial's error: the guard's step levels (none without the guard). On a channel the robot's
    own changes spread (`_note_repeat`) the prediction starts at this trial's draw, so there the
    levels move with it: a step may add as much to this trial as to the one they were fixed on."""
    if memory.step_levels is None:
        return np.full(2, np.inf)
    if memory.guard_episode is None or not np.any(memory.trial_spread > 0.0):
        return memory.step_levels
    start = _first_trial_ratio(memory.guard_episode, memory)
    draw = np.maximum(_first_trial_ratio(episode, memory) - start, 0.0)
    return memory.step_levels + np.where(memory.trial_spread > 0.0, draw, 0.0)


def _feedforward_step(
    schedule: Schedule,
    memory: SgIlcMemory,
    episode: Episode,
    k_env_samples: np.ndarray,
    config: SgIlcConfig,
) -> Schedule:
    """Phase.FEEDFORWARD: the next norm-optimal step, guarded (`guarded_feedforward_update`),
    or the best schedule once the feed-forward is dropped."""
    if (
        memory.feedforward_trials > FEEDFORWARD_PATIENCE
        and memory.best_cost > (1.0 - FEEDFORWARD_MIN_GAIN) * memory.gains_only_cost
    ):
        # The feed-forward has not paid (the model is not good enough for it on this plant):
        # keep the best schedule and stop learning it, rather than keep trying on the robot.
        memory.advance(Phase.DROPPED)
        memory.history.append("feed-forward did not pay: kept the best schedule")
        return memory.best_schedule
    # The guard judges a trial after it ran; a step the model itself predicts to take a
    # channel to its guard is shortened before it runs, or not run at all.
    guarded = guarded_feedforward_update(
        episode,
        schedule.feedforward,
        memory.servo,
        k_env_samples,
        halvings(memory.feedforward_gain, FEEDFORWARD_GAIN_MIN),
        _step_limits(memory, episode) * memory.scales[1:],
        FEEDFORWARD_REGULARISATION,
        memory.scales,
        memory.feedforward_cutoff_hz,
        FEEDFORWARD_FORCE_WEIGHT,
        # A channel a step ran above its prediction on this robot is predicted with that miss,
        # in proportion to the step.
        memory.miss_per_change * memory.scales[1:],
    )
    if guarded is None:
        memory.advance(Phase.DROPPED)
        memory.history.append("every feed-forward step predicted past its guard: dropped it")
        return memory.best_schedule
    feedforward, memory.feedforward_gain, predicted, change = guarded
    memory.step_prediction = predicted / memory.scales[1:], change
    return Schedule(schedule.parameters, feedforward)


#: A feed-forward step's trial that grew an oscillation cuts the Q-filter's corner by this
#: factor, down to FEEDFORWARD_CUTOFF_MIN_HZ: the mode it excited lies above the corner, where the
#: servo model does not hold. Not a half: below the corner lies what the schedule has learned (on
#: a turn a half moves its torque as much as a step does).
FEEDFORWARD_CUTOFF_CUT = 0.7
FEEDFORWARD_CUTOFF_MIN_HZ = 2.5


def _lower_corner(memory: SgIlcMemory) -> bool:
    """A step's trial grew an oscillation (base.oscillation_grows): the feed-forward excites a
    mode of the arm the identified servo does not contain, so every later schedule is filtered
    at a lower corner (the whole feed-forward, not only its next step: the mode is fed by what
    the schedule holds). False if the corner is at FEEDFORWARD_CUTOFF_MIN_HZ already."""
    corner = max(FEEDFORWARD_CUTOFF_CUT * memory.feedforward_cutoff_hz, FEEDFORWARD_CUTOFF_MIN_HZ)
    if corner >= memory.feedforward_cutoff_hz:
        return False
    memory.feedforward_cutoff_hz = corner
    memory.history.append(f"a step's trial ran unstable: the Q-filter's corner to {corner:g} Hz")
    return True


def _converged(cost: float, memory: SgIlcMemory, config: SgIlcConfig) -> bool:
    """The feed-forward has paid (its best trial under `feedforward_converged` × the gains
    alone's position cost) and its last step no longer cut the cost by a fifth."""
    return (
        config.feedforward_converged is not None
        and memory.best_cost < config.feedforward_converged * memory.gains_only_cost
        and cost > STEP_PROGRESS * memory.feedforward_cost
    )


def sg_ilc_update(
    schedule: Schedule, memory: SgIlcMemory, episode: Episode, u0: np.ndarray, config: SgIlcConfig
) -> tuple[Schedule, SgIlcMemory]:
    """One SG-ILC update between trials: the phases of the module docstring, in order (Phase).

    Whatever the phase, a change that made the trial worse is undone first (the best schedule
    restored); then the phase's own step: the gain design, the tracking design, the
    feed-forward step.
    """
    if memory.scales is None:
        memory.scales = error_scales(episode)
    learning_feedforward = memory.phase in FEEDFORWARD_PHASES
    # A feed-forward step is judged on what it targets, the position (its force is guarded by
    # first_trial_guard): on a real sensor the force error's trial-to-trial spread (the sample's
    # age against the controller's cycle at a contact's onset) is as large as what the step
    # changes, and in the squared cost it restored better schedules as regressions.
    cost = (position_cost if learning_feedforward else trial_cost)(episode, memory.scales)
    if memory.phase is Phase.GAINS:
        _identify(memory, episode, config)
    k_env_samples = identify_stiffness(episode)
    current_k = effective_gain(episode.parameters, k_env_samples[:-1], episode.dt)

    # While the gains change (their design, the tracking design and its shape) any loss is a
    # warning sign; once learning the feed-forward, trials differ by their noise, so only a
    # clear loss (a step the model got wrong) counts.
    tolerance = (
        FEEDFORWARD_REGRESSION_TOLERANCE
        if config.feedforward and memory.phase not in GAIN_PHASES
        else REGRESSION_TOLERANCE
    )
    if memory.step_prediction is not None:
        if _noise_bound_miss(memory, episode):
            memory.step_prediction = None
            # Kept if it is the best yet and within the guard (the model held on position).
            near_first = _near_first_trial(episode, memory, config)
            if cost < memory.best_cost and not near_first:
                memory.best_cost, memory.best_schedule = cost, schedule
            memory.advance(Phase.DROPPED)
            memory.history.append(
                "a step ran above its prediction on a noise-bound channel: kept the best schedule"
            )
            return memory.best_schedule, memory
        _note_miss(memory, episode)
    # The best schedule itself coming out worse is its noise, not a change that failed.
    repeat = _same_schedule(schedule, memory.best_schedule)
    if memory.phase is Phase.DROPPED and repeat:
        return schedule, memory  # nothing is learned any more
    if repeat:
        _note_repeat(memory, episode)
    stepped = memory.phase is Phase.FEEDFORWARD and not repeat
    if stepped and episode.grew_oscillation and not _lower_corner(memory):
        memory.advance(Phase.DROPPED)
        memory.history.append("a step's trial ran unstable at the lowest corner: kept the best")
        return memory.best_schedule, memory
    near_first = learning_feedforward and _near_first_trial(episode, memory, config)
    if (cost > memory.best_cost * (1.0 + tolerance) or near_first) and not repeat:
        cause = "a channel near its first-trial error" if near_first else "regressed"
        _restore_best(memory, current_k, cause, config)
        return memory.best_schedule, memory
    unstable = episode.grew_oscillation and (memory.phase is Phase.GAINS or stepped)
    if cost < memory.best_cost and not unstable:
        memory.best_cost = cost
        memory.best_schedule = schedule
        memory.best_k = current_k
        if not repeat:  # the same schedule's runs stay together (`_note_repeat`)
            memory.best_runs = [_first_trial_ratio(episode, memory)]

    if unstable and memory.phase is Phase.GAINS:
        running = _running_gain(memory, episode, current_k)
        detuned = _detuned(schedule, memory, running, float(u0[2]), k_env_samples[:-1], episode.dt)
        return detuned, memory
    if unstable:
        # The next trial runs this schedule under the lowered corner, no new step: it shows
        # what of the progress the filtered schedule keeps without the mode.
        memory.step_prediction = None
        filtered = q_filter(schedule.feedforward, episode.dt, memory.feedforward_cutoff_hz)
        return Schedule(schedule.parameters, filtered), memory
    if memory.phase is Phase.GAINS:
        designed = _gain_step(schedule, memory, episode, u0, k_env_samples, current_k, config)
        if designed is not None:
            return designed, memory
    if memory.phase is Phase.SETTLED and _tracking_follows(memory, current_k, config):
        memory.advance(Phase.TRACKED)
        tracking = tracking_schedule(episode, memory, u0, k_env_samples, current_k)
        if tracking is not None:
            return Schedule(tracking, schedule.feedforward), memory
    if memory.phase is Phase.TRACKED:
        memory.advance(Phase.SHAPED)
        shaped = shaped_schedule(episode, memory, u0, k_env_samples)
        if shaped is not None:
            return Schedule(shaped, schedule.feedforward), memory
    if not config.feedforward or memory.phase is Phase.DROPPED:
        return schedule, memory
    if memory.phase is not Phase.FEEDFORWARD:
        if not _feedforward_model_holds(episode, memory, k_env_samples, current_k, config):
            memory.advance(Phase.DROPPED)
            memory.history.append(
                "the identified servo calls the loop that ran unstable, or neither reproduces"
                " the trial's position error nor leaves the loop a margin: no feed-forward,"
                " kept the best schedule"
            )
            return memory.best_schedule or schedule, memory
        cost = _start_feedforward(schedule, memory, episode, config)
        if memory.noise_bound[1] and rest_chatters(episode):
            memory.advance(Phase.DROPPED)
            memory.history.append(
                "the force chatters at rest on a noise-bound channel: no feed-forward, kept"
                " the best schedule"
            )
            return memory.best_schedule, memory
    elif memory.feedforward_backed_off:
        memory.feedforward_backed_off = False  # already shortened when it regressed
    elif _converged(cost, memory, config):
        # What is left of the position error is the floor the model cannot see under: steps
        # from here replay the trials' noise and move the channels they do not target.
        memory.advance(Phase.DROPPED)
        memory.history.append("feed-forward converged: kept the best schedule")
        return memory.best_schedule, memory
    else:
        memory.feedforward_gain = adapted_step_gain(
            memory.feedforward_gain,
            cost,
            memory.feedforward_cost,
            FEEDFORWARD_GAIN_MIN,
            STEP_PROGRESS,
        )
    memory.feedforward_cost = cost
    memory.feedforward_trials += 1
    return _feedforward_step(schedule, memory, episode, k_env_samples, config), memory


def halvings(gain: float, minimum: float) -> list[float]:
    """`gain`, `gain`/2, ... down to `minimum` (the last one `minimum` itself)."""
    gains = [gain]
    while gains[-1] > minimum:
        gains.append(max(0.5 * gains[-1], minimum))
    return gains


class SafeGainIlc(ScheduleLearner):
    """LeafSystem of SG-ILC (ports of ScheduleLearner)."""

    method_name = "sg_ilc"

    def __init__(
        self,
        u0: np.ndarray,
        n_steps: int,
        control_period_s: float,
        config: SgIlcConfig,
        reference: np.ndarray | None = None,
    ) -> None:
        """reference: (n_steps + 1, 3) [v, x, f]; with `config.prior` it designs the first
        trial (without a reference, or with `prior: None`, the first trial is Table I's u0)."""
        self._config = config
        self._prior = None
        if config.prior is not None and reference is not None:
            if len(reference) != n_steps + 1:
                raise ValueError(f"reference: {len(reference)} samples, need n_steps + 1")
            self._prior = prior_schedule(
                np.asarray(u0, float),
                np.asarray(reference, float),
                control_period_s,
                config.prior,
                config.gain_margin,
            )
        super().__init__(u0, n_steps, control_period_s)

    def initial_schedule(self) -> Schedule:
        if self._prior is None:
            return super().initial_schedule()
        schedule = self._prior[0]
        return Schedule(schedule.parameters.copy(), schedule.feedforward.copy())

    def initial_memory(self) -> SgIlcMemory:
        if self._prior is None:
            return SgIlcMemory()
        _, k_gain, b_gain = self._prior
        return SgIlcMemory(gain_k=k_gain, gain_b=b_gain, prior_k=k_gain, prior_b=b_gain)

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
            "prior_K": memory.prior_k,
            "prior_B": memory.prior_b,
            "fraction_of_ceiling": memory.gain_k / memory.identified_ceiling
            if memory.identified_ceiling
            else None,
            "phase": memory.phase.value,
            # A repeat's spread beyond its noise, over the first trial's RMSE [position, force].
            "trial_to_trial_spread": [float(v) for v in memory.trial_spread],
            "events": memory.history,
        }


class HeldPrior(SafeGainIlc):
    """SG-ILC's first trial (the prior's design) repeated unchanged, never learned from.

    A baseline for the learner's worst trial over its first: what the robot's noise and its
    trial-to-trial changes alone do to a repeat of that trial. A learned trial above 1.05× the
    first is the learner's doing only where this repeat stays under it.
    """

    method_name = "sg_ilc_prior_held"

    def update(
        self, schedule: Schedule, memory: SgIlcMemory, episode: Episode
    ) -> tuple[Schedule, SgIlcMemory]:
        return schedule, memory
