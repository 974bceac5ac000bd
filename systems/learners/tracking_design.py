"""The tracking design of SG-ILC's parameters-only schedule: the loop gain that tracks best, as
close to the identified ceiling as the identification's own uncertainty allows.

Feedback alone leaves a tracking error that shrinks roughly as 1/K up to the loop's stability
ceiling, so the gains that track best sit near it. SG-ILC's first design keeps K stable at
×gain_margin (a fixed guess at the model's error); once it has run, the trials have said how
well they pin the robot down, and the margin can follow that instead:

- the servo: every servo the trials cannot tell from the identified one
  (servo_identification.identify_servos: its closed-loop replay scores within a factor of the best);
- the environment: how much the identified stiffness k_env changes from trial to trial at the
  same position (a switch whose stiffness varies, noise in the binned profile).

The design then picks, among constant gains (K, B), the one whose re-simulated trial
(lifted_model.predicted_cost) tracks best without leaving the positions the trials and the
reference have visited (lifted_model.known_range), subject to the loop staying stable
(spectral radius <= ROBUST_RADIUS) for every plausible servo with K raised by the stiffness
spread and at least by MIN_TRACKING_MARGIN. It never proposes a gain below the one that ran.

Its second step, the shaped design (`shaped_gains`), uses the per-step freedom a constant lacks,
from the trial of the constant design: a gain K(t) that rises with the environment's stiffness
in contact (where the force error is made, as a constant m-b-k's k_env/m term does) and starts
lower while the trial's initial offset decays (at a gain near its ceiling that transient rings
through the trial). A per-step gain has no frozen-loop test of its own, so it must hold on the
trial itself: under every plausible servo its re-simulated trial is predicted no worse than
the constant's that ran, and with the gain off by ×margin no worse than the first trial (what
a learned trial must never exceed), and no step's gain reaches the identified servo's ceiling.
A shape nears the ceiling only for part of the trial (in contact), so a gain error there costs
tracking, which the regression rule then undoes, rather than a loop that diverges.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from systems.learners.base import Episode
from systems.learners.lifted_model import predicted_cost, robust_mask
from systems.learners.servo_identification import ServoModel, stiffness_bins

#: The smallest margin on K the tracking design keeps, however sharp the identification.
MIN_TRACKING_MARGIN = 1.1
#: Candidate gains: K log-spaced from the running gain to the best plausible ceiling, B linear.
K_POINTS = 25
B_GRID = np.linspace(0.0, 1.2, 13)
#: The shaped design's candidates: the gain out of contact relative to the constant's; the rise
#: in contact, CONTACT_POINTS from none to the ceiling; the start's dip (log of the gain at t = 0
#: relative to the shape's) and how long it lasts.
FREE_SCALES = (0.9, 1.0, 1.05, 1.1)
CONTACT_POINTS = 8
START_DIPS = (0.0, -0.2, -0.5, -1.0)
START_SPANS_S = (0.15, 0.3, 0.5)


def stiffness_spread(episodes: Sequence[Episode], x: np.ndarray) -> np.ndarray:
    """At each position x: the spread (max - min) of k_env over the trials' identified profiles."""
    profiles = [np.interp(x, *stiffness_bins(e.measured[:, 1], e.measured[:, 2])) for e in episodes]
    return np.ptp(np.array(profiles), axis=0)


def tracking_margin(
    episodes: Sequence[Episode], episode: Episode, parameters: np.ndarray, k_gain: float
) -> float:
    """The margin on K the data call for: the largest relative change of the realised gain
    Δt²·(1/m)·Δk_env along `episode` when k_env moves by its trial-to-trial spread, on top of
    MIN_TRACKING_MARGIN."""
    dt = episode.dt
    spread = stiffness_spread(episodes, episode.measured[:-1, 1])
    relative = dt * dt * parameters[:, 2] * spread / max(k_gain, 1e-12)
    return MIN_TRACKING_MARGIN * (1.0 + float(np.max(relative, initial=0.0)))


def tracking_gains(
    episode: Episode,
    servos: Sequence[ServoModel],
    margin: float,
    k_env: np.ndarray,
    scales: np.ndarray,
    running_k: float,
    schedule_of: Callable[[float, float], np.ndarray],
    within: tuple[float, float] | None = None,
    admissible: Callable[[np.ndarray], np.ndarray] | None = None,
) -> tuple[float, float, float]:
    """(K, B, predicted cost) of the best-tracking safe constant gain at or above `running_k`,
    or (nan, nan, inf) if none is safe. servos[0] is the identified one (it predicts the cost);
    schedule_of(K, B) -> the (n, 3) schedule that realises a gain along the trial; within: the
    positions a predicted trial must stay in (lifted_model.known_range); admissible(schedules)
    -> per (n, 3) schedule whether it may run at all (e.g. no channel predicted past the first
    trial's error)."""
    k_grid, b_grid = np.meshgrid(np.geomspace(max(running_k, 1e-9), 8.0 / (1.0 - 0.999**2),
                                              8 * K_POINTS), B_GRID)  # fmt: skip
    safe = robust_mask(k_grid, b_grid, servos, margin)
    if not np.any(safe):
        return float("nan"), float("nan"), float("inf")
    k_max = float(np.max(k_grid[safe]))
    k_grid, b_grid = np.meshgrid(np.geomspace(max(running_k, k_max / 8.0), k_max, K_POINTS), B_GRID)
    candidates = robust_mask(k_grid, b_grid, servos, margin)
    ks, bs = k_grid[candidates], b_grid[candidates]
    schedules = np.array([schedule_of(k, b) for k, b in zip(ks, bs, strict=True)])
    costs = predicted_cost(episode, schedules, servos[0], k_env, scales, within)
    if admissible is not None:
        costs = np.where(admissible(schedules), costs, np.inf)
    best = int(np.argmin(costs))
    if not np.isfinite(costs[best]):
        return float("nan"), float("nan"), float("inf")
    return float(ks[best]), float(bs[best]), float(costs[best])


def shaped_candidates(k_gain: float, ceiling: float, k_env: np.ndarray, dt: float) -> np.ndarray:
    """(m, n) candidate gains K(t) around the constant k_gain (module docstring), each step's
    below `ceiling`; k_env: (n,) the environment's stiffness along the trial."""
    t = np.arange(len(k_env)) * dt
    contact = np.clip(k_env / max(float(np.max(k_env)), 1e-12), 0.0, 1.0)
    shapes = [
        (free + rise * contact) * np.exp(dip * np.clip(1.0 - t / span, 0.0, 1.0))
        for free in k_gain * np.array(FREE_SCALES)
        for rise in np.linspace(0.0, max(ceiling - free, 0.0), CONTACT_POINTS)
        for dip in START_DIPS
        for span in START_SPANS_S
    ]
    shapes = np.array(shapes)
    return shapes[np.max(shapes, axis=1) < ceiling]


def shaped_gains(
    episode: Episode,
    servos: Sequence[ServoModel],
    margin: float,
    k_env: np.ndarray,
    scales: np.ndarray,
    candidates: np.ndarray,
    schedule_of: Callable[[np.ndarray], np.ndarray],
    first_cost: float,
    within: tuple[float, float] | None = None,
) -> tuple[np.ndarray | None, float]:
    """(K(t), predicted cost) of the candidate (`shaped_candidates`) that tracks best under
    servos[0] (the identified one) and that, under every servo in `servos`, is predicted no
    worse than the schedule that ran in `episode` and, at ×margin its gain, no worse than
    `first_cost` (the first trial's `trial_cost`); (None, inf) if none is.
    schedule_of(K(t)) -> the (n, 3) schedule that realises it."""
    if len(candidates) == 0:
        return None, float("inf")
    schedules = np.array([schedule_of(k) for k in candidates])
    raised = np.array([schedule_of(k * margin) for k in candidates])
    costs = np.asarray(predicted_cost(episode, schedules, servos[0], k_env, scales, within))
    for i, servo in enumerate(servos):
        ran = predicted_cost(episode, episode.parameters, servo, k_env, scales)
        # Under the identified servo the nominal prediction is `costs` itself.
        nominal = costs if i == 0 else predicted_cost(episode, schedules, servo, k_env, scales)
        raised_cost = predicted_cost(episode, raised, servo, k_env, scales)
        costs = np.where((nominal <= ran) & (raised_cost <= first_cost), costs, np.inf)
    best = int(np.argmin(costs))
    if not np.isfinite(costs[best]):
        return None, float("inf")
    return candidates[best], float(costs[best])
