"""Common shape of every learner: a LeafSystem that plays a per-time-step schedule.

A learner outputs its schedule (`schedule`): the admittance parameters u(t_i) and a feed-forward
acceleration for every control tick i of the iteration, held in its context (abstract state); the
admittance controller plays row i at tick i. Between iterations the runner hands it the logged
Episode and the learner replaces the schedule by its update law (a plain function in the learner's
module). The output changes only between iterations, so an episode evaluates it once: no learner
code runs in the control tick.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, LeafSystem

#: A trial's loop ran unstable where its velocity's roughness (the RMS of its second
#: differences) in the last of OSCILLATION_WINDOWS windows is UNSTABLE_GROWTH times the median
#: of the first half's, having grown over each of the last three: an oscillation that builds up
#: to the end of the trial. Contact events (a snap, a release) and the noise bring bursts of
#: roughness anywhere in a trial, but do not grow window after window into its end.
OSCILLATION_WINDOWS = 8
UNSTABLE_GROWTH = 20.0


def oscillation_grows(velocity: np.ndarray) -> bool:
    """Whether a trial's measured velocity (its samples t_0..t_n) shows the loop that ran
    unstable (OSCILLATION_WINDOWS): a fact of the trial, whatever a model of its servo says."""
    second = np.diff(np.asarray(velocity, dtype=float)[1:], n=2)
    if len(second) < OSCILLATION_WINDOWS:
        return False  # too short a trial to tell growth from a burst
    rough = np.array(
        [np.sqrt(np.mean(part**2)) for part in np.array_split(second, OSCILLATION_WINDOWS)]
    )
    grew = bool(np.all(np.diff(rough[-3:]) > 0.0))
    early = float(np.median(rough[: OSCILLATION_WINDOWS // 2]))
    return grew and rough[-1] > UNSTABLE_GROWTH * early


@dataclass
class Episode:
    """What one iteration logged, at the control ticks t_i = iΔt, i = 0..n.

    reference, measured: (n + 1, 3) r(t_i) = [v_r, x_r, f_r] and y(t_i) = [v, x, f].
    command: (n + 1, 2) [x_c, v_c] that the robot was asked to reach at t_i.
    parameters: (n, p) the schedule that was applied at t_0..t_{n-1}.
    feedforward: (n,) the feed-forward acceleration applied at t_0..t_{n-1}.
    aborted: the iteration ended in a fault; learners must not learn from it.
    """

    dt: float
    reference: np.ndarray
    measured: np.ndarray
    command: np.ndarray
    parameters: np.ndarray
    feedforward: np.ndarray
    aborted: bool = False

    @property
    def error(self) -> np.ndarray:
        """e(t_i) = r(t_i) - y(t_i), (n + 1, 3)."""
        return self.reference - self.measured

    @property
    def grew_oscillation(self) -> bool:
        """Whether the measured velocity shows the loop that ran unstable (`oscillation_grows`)."""
        return oscillation_grows(self.measured[:, 0])


@dataclass
class Schedule:
    """What a learner plays in one iteration: parameters (n, p) and feed-forward (n,), row i at
    control tick i (AdmittanceController's `schedule` input)."""

    parameters: np.ndarray
    feedforward: np.ndarray


def mbk_ranges(parameters: np.ndarray) -> dict:
    """Ranges of m, b and k over an (n, 3) schedule of u = [b/m, k/m, 1/m].

    A tick with 1/m = 0 has the force channel off (a learner may turn it down to nothing): its
    m is infinite (m's max is then inf) and its b and k are not defined, so they leave b's and
    k's ranges (None when no tick defines them); `infinite_m_ticks` counts such ticks.
    """
    inverse_m = parameters[:, 2]
    defined = inverse_m != 0.0
    m = np.full(len(parameters), np.inf)
    m[defined] = 1.0 / inverse_m[defined]
    b = parameters[defined, 0] * m[defined]
    k = parameters[defined, 1] * m[defined]
    ranges = {
        name: {"min": float(np.min(v)), "max": float(np.max(v))} if v.size else
        {"min": None, "max": None}
        for name, v in (("m", m), ("b", b), ("k", k))
    }  # fmt: skip
    return {**ranges, "infinite_m_ticks": int(np.count_nonzero(~defined))}


class ScheduleLearner(LeafSystem):
    """Base LeafSystem of the learners.

    Subclasses provide `initial_memory()` (their own state dataclass, or None) and
    `update(schedule, memory, episode) -> (schedule, memory)`, which calls their pure update law.
    Output port: `schedule` (abstract Schedule), the learner's current schedule.
    """

    method_name = "learner"

    def __init__(self, u0: np.ndarray, n_steps: int, control_period_s: float):
        super().__init__()
        self._dt = float(control_period_s)
        self._n = int(n_steps)
        self._u0 = np.array(u0, dtype=float)
        initial = (self.initial_schedule(), self.initial_memory())
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(initial))
        self.DeclareAbstractOutputPort(
            "schedule",
            lambda: AbstractValue.Make(initial[0]),
            self._calc_schedule,
            prerequisites_of_calc={self.abstract_state_ticket(self._state_index)},
        )

    # -- what subclasses implement -------------------------------------------------------------
    def initial_schedule(self) -> Schedule:
        return Schedule(np.tile(self.initial_parameters_row(), (self._n, 1)), np.zeros(self._n))

    def initial_parameters_row(self) -> np.ndarray:
        return self._u0

    def initial_memory(self) -> object:
        return None

    def update(
        self, schedule: Schedule, memory: object, episode: Episode
    ) -> tuple[Schedule, object]:
        return schedule, memory

    def report(self, schedule: Schedule, memory: object) -> dict:
        """What a user should see of the learned state (JSON-serialisable)."""
        if schedule.parameters.shape[1] != 3:
            return {}
        return mbk_ranges(schedule.parameters)

    # -- used by the runner ----------------------------------------------------------------------
    @property
    def n_steps(self) -> int:
        return self._n

    @property
    def control_period_s(self) -> float:
        return self._dt

    def schedule(self, context: Context) -> Schedule:
        return context.get_abstract_state(self._state_index).get_value()[0]

    def memory(self, context: Context) -> object:
        return context.get_abstract_state(self._state_index).get_value()[1]

    def snapshot(self, context: Context) -> tuple[Schedule, object]:
        """A deep copy of the learner's state, e.g. to checkpoint or restore it."""
        return copy.deepcopy(context.get_abstract_state(self._state_index).get_value())

    def restore(self, context: Context, state: tuple[Schedule, object]) -> None:
        context.get_mutable_abstract_state(self._state_index).set_value(copy.deepcopy(state))

    def learn(self, context: Context, episode: Episode) -> None:
        """Replace the schedule by the update law's; a faulted episode is never learned from."""
        if episode.aborted:
            return
        schedule, memory = self.update(self.schedule(context), self.memory(context), episode)
        context.get_mutable_abstract_state(self._state_index).set_value((schedule, memory))

    # -- ports -----------------------------------------------------------------------------------
    def _calc_schedule(self, context: Context, output: AbstractValue) -> None:
        output.set_value(self.schedule(context))
