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
from systems.learners.lifted_model import (
    adapted_step_gain,
    error_scales,
    feedforward_update,
    trial_cost,
)
from systems.learners.servo_identification import ServoModel, identify_servo, identify_stiffness


@dataclass
class FeedForwardIlcConfig:
    """Initial and smallest step gain (0, 1] and relative regularisation of the step."""

    gain: float = 0.8
    gain_min: float = 0.1
    regularisation: float = 1e-4


@dataclass
class FeedForwardIlcMemory:
    gain: float
    previous_cost: float = np.inf
    scales: np.ndarray | None = None
    servo: ServoModel | None = None


def feedforward_ilc_update(
    schedule: Schedule, memory: FeedForwardIlcMemory, episode: Episode, config: FeedForwardIlcConfig
) -> tuple[Schedule, FeedForwardIlcMemory]:
    scales = error_scales(episode) if memory.scales is None else memory.scales
    cost = trial_cost(episode, scales)
    gain = adapted_step_gain(memory.gain, cost, memory.previous_cost, config.gain_min)
    # The gains never change, so the loop the first trial identified is the loop for good.
    servo = memory.servo or identify_servo([episode])
    feedforward = feedforward_update(
        episode,
        schedule.feedforward,
        servo,
        identify_stiffness(episode),
        gain,
        config.regularisation,
        scales,
    )
    memory = FeedForwardIlcMemory(gain, cost, scales, servo)
    return Schedule(schedule.parameters, feedforward), memory


class FeedForwardIlc(ScheduleLearner):
    """LeafSystem of the feed-forward ILC (fixed parameters, learned a_ff(t))."""

    method_name = "ff_ilc"

    def __init__(
        self, u0: np.ndarray, n_steps: int, control_period_s: float, config: FeedForwardIlcConfig
    ) -> None:
        self._config = config
        super().__init__(u0, n_steps, control_period_s)

    def initial_memory(self) -> FeedForwardIlcMemory:
        return FeedForwardIlcMemory(self._config.gain)

    def update(
        self, schedule: Schedule, memory: FeedForwardIlcMemory, episode: Episode
    ) -> tuple[Schedule, FeedForwardIlcMemory]:
        return feedforward_ilc_update(schedule, memory, episode, self._config)
