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
) -> tuple[float, float, float]:
    """(K, B, predicted cost) of the best-tracking safe constant gain at or above `running_k`,
    or (nan, nan, inf) if none is safe. servos[0] is the identified one (it predicts the cost);
    schedule_of(K, B) -> the (n, 3) schedule that realises a gain along the trial; within: the
    positions a predicted trial must stay in (lifted_model.known_range)."""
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
    best = int(np.argmin(costs))
    if not np.isfinite(costs[best]):
        return float("nan"), float("nan"), float("inf")
    return float(ks[best]), float(bs[best]), float(costs[best])
