"""FeedForwardIlc: learn the input, not the parameters (a comparison the paper omits).

The "learn the reference" family of the paper's related work: the admittance parameters stay at
the task's initial (Table I) values and a per-time-step feed-forward acceleration a_ff(t) is
learned by norm-optimal ILC (Amann, Owens & Rogers 1996) through the lifted loop model identified
from each trial (systems/learners/lifted_model.py). It is the same feed-forward step SG-ILC uses
once its gains have settled, so the two differ only in whether the gains are learned too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from systems.learners.base import Episode, Schedule, ScheduleLearner
from systems.learners.lifted_model import feedforward_update, identify_lag, identify_stiffness


@dataclass
class FeedForwardIlcConfig:
    """Step gain (0, 1] and relative regularisation of the norm-optimal step."""

    gain: float = 0.8
    regularisation: float = 1e-4


def feedforward_ilc_update(
    schedule: Schedule, episode: Episode, config: FeedForwardIlcConfig
) -> Schedule:
    feedforward = feedforward_update(
        episode,
        schedule.feedforward,
        identify_lag(episode),
        identify_stiffness(episode),
        config.gain,
        config.regularisation,
    )
    return Schedule(schedule.parameters, feedforward)


class FeedForwardIlc(ScheduleLearner):
    """LeafSystem of the feed-forward ILC (fixed parameters, learned a_ff(t))."""

    method_name = "ff_ilc"

    def __init__(
        self, u0: np.ndarray, n_steps: int, control_period_s: float, config: FeedForwardIlcConfig
    ) -> None:
        self._config = config
        super().__init__(u0, n_steps, control_period_s)

    def update(
        self, schedule: Schedule, memory: object, episode: Episode
    ) -> tuple[Schedule, object]:
        return feedforward_ilc_update(schedule, episode, self._config), memory
