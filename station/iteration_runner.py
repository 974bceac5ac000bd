"""Runs learning iterations on a built rig: one Simulator reused, the plant reset, the learner kept.

Each iteration (trial): put the plant and the admittance back at the same initial state, clear the
loggers, re-run initialization, advance over the episode, turn the logs into an Episode, compute
the RMSE, and let the learner update its schedule from it — unless the episode faulted or diverged,
in which case the learner's state is left exactly as it was before the trial.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context, Diagram
from pydrake.systems.primitives import VectorLogSink

from station.metrics import episode_rmse
from systems.learners.base import Episode, ScheduleLearner

#: An episode whose position or force RMSE exceeds this multiple of the first one's has diverged
#: (on a real robot such a trial would have been aborted long before).
DIVERGENCE_FACTOR = 1e3


class Rig(Protocol):
    """What a fidelity level provides to the runner (reduced station, full station, hardware)."""

    diagram: Diagram
    learner: ScheduleLearner
    loggers: dict[str, VectorLogSink]
    duration_s: float
    control_period_s: float

    def start_episode(self, root: Context, iteration: int) -> None: ...

    def status_fault(self, root: Context) -> str: ...


@dataclass
class RunResult:
    """Per-iteration RMSE of one method on one task, and what happened."""

    rmse: dict[str, list[float]] = field(default_factory=lambda: {"position": [], "force": []})
    diverged: bool = False
    diverged_at: int | None = None
    aborted: list[int] = field(default_factory=list)
    first: Episode | None = None
    last: Episode | None = None


def _episode_from_logs(rig: Rig, root: Context, n: int) -> Episode:
    # Copies: the loggers reuse their buffers, so views would change under a kept Episode.
    data = {name: logger.FindLog(root).data().T.copy() for name, logger in rig.loggers.items()}
    return Episode(
        dt=rig.control_period_s,
        reference=data["reference"][: n + 1],
        measured=data["measured"][: n + 1],
        command=data["command"][: n + 1],
        parameters=data["parameters"][:n],
        feedforward=data["feedforward"][:n, 0],
    )


class IterationRunner:
    """Owns the Simulator of a rig and runs iterations on it."""

    def __init__(self, rig: Rig) -> None:
        self.rig = rig
        self.simulator = Simulator(rig.diagram)
        self.context = self.simulator.get_mutable_context()
        self._n = int(round(rig.duration_s / rig.control_period_s))

    @property
    def learner_context(self) -> Context:
        return self.rig.learner.GetMyMutableContextFromRoot(self.context)

    def run_episode(self, iteration: int) -> Episode:
        """One trial from the common initial state; does not learn."""
        self.context.SetTime(0.0)
        self.rig.start_episode(self.context, iteration)
        for logger in self.rig.loggers.values():
            logger.FindMutableLog(self.context).Clear()
        self.simulator.Initialize()
        self.simulator.AdvanceTo(self.rig.duration_s)
        episode = _episode_from_logs(self.rig, self.context, self._n)
        episode.aborted = bool(self.rig.status_fault(self.context))
        return episode

    def run(
        self,
        iterations: int,
        on_iteration: Callable[[int, Episode, dict[str, float]], None] | None = None,
    ) -> RunResult:
        result = RunResult()
        first = None
        for k in range(iterations):
            episode = self.run_episode(k)
            rmse = episode_rmse(episode)
            first = first or rmse
            if any(
                not np.isfinite(rmse[s]) or rmse[s] > DIVERGENCE_FACTOR * first[s] for s in rmse
            ):
                result.diverged, result.diverged_at = True, k
                break
            for signal, value in rmse.items():
                result.rmse[signal].append(value)
            result.first = result.first or episode
            result.last = episode
            if episode.aborted:
                result.aborted.append(k)
            else:
                try:
                    self.rig.learner.learn(self.learner_context, episode)
                except np.linalg.LinAlgError:
                    # The update law itself broke down numerically: that is divergence too.
                    result.diverged, result.diverged_at = True, k + 1
                    break
            if on_iteration is not None:
                on_iteration(k, episode, rmse)
        return result
