"""Runs learning iterations on a built rig: one Simulator reused, the plant reset, the learner kept.

Each iteration (trial): put the plant and the admittance back at the same initial state, clear the
loggers, re-run initialization, advance over the episode, turn the logs into an Episode, compute
the RMSE, and let the learner update its schedule from it — unless the episode faulted, diverged
or was disturbed (`Rig.disturbance`), in which case the learner's state is left exactly as it was
before the trial.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar, Protocol

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context, Diagram, EventStatus
from pydrake.systems.primitives import VectorLogSink

from station.metrics import episode_rmse
from systems.learners.base import Episode, ScheduleLearner

#: An episode whose position or force RMSE exceeds this multiple of the first one's has diverged
#: (on a real robot such a trial would have been aborted long before).
DIVERGENCE_FACTOR = 1e3
NO_RMSE = {"position": float("nan"), "force": float("nan")}


class Rig(Protocol):
    """What a fidelity level provides to the runner (reduced station, full station, hardware).

    The runner, the experiment and the apps ask only this of a rig: whether it drives an arm,
    not which class it is, so the hardware branch stays in the one place that builds the rig.
    """

    diagram: Diagram
    learner: ScheduleLearner
    loggers: dict[str, VectorLogSink]
    duration_s: float
    control_period_s: float
    #: It drives a real (or emulated) arm: a fault ends the run, and `halt` stops the arm at the
    #: step the fault appears (a stop is never resumed by itself). A simulation's fault ends only
    #: its episode.
    on_hardware: bool
    #: It simulates the switches, so their events can be read from its `switch_state`.
    has_switch_state: bool
    #: How many ticks later a tick's measurement reaches the `measured` logger: 1 when the
    #: plant side reads its measurement in an update at the tick (the hardware driver), which
    #: Drake's loggers, publishing at an instant before its updates, record a tick late; 0 when
    #: the plant side's output at the tick is already the tick's measurement (a simulation).
    measured_lag_ticks: int

    def start_episode(self, root: Context, iteration: int) -> None: ...

    def status_fault(self, root: Context) -> str: ...

    def disturbance(self, root: Context) -> str:
        """'' when the episode just run is one the learner may learn from, else why not: a
        trial whose loop ran other than as the controller's clock paces it (the hardware's
        stream skipped or repeated a package) holds the link's timing as well as the
        schedule's errors. It is recorded, and not learned from."""
        ...

    def halt(self, root: Context) -> None:
        """Stop the arm now because of the current fault (on_hardware only)."""

    def close(self) -> None:
        """Release what the rig holds (the robot's connection, after its stop sequence)."""

    def save_artifacts(self, directory: Path) -> None:
        """Write what the rig alone knows of the run into its run directory, at the run's end
        (the hardware's tick log and stop record; nothing for a simulation)."""


class SimulatedRig:
    """The parts of the rig protocol every simulation shares: no arm to stop, nothing to
    release, nothing to save beyond the checkpoint."""

    on_hardware: ClassVar[bool] = False
    has_switch_state: ClassVar[bool] = False
    measured_lag_ticks: ClassVar[int] = 0

    def disturbance(self, root: Context) -> str:
        """A simulation's loop runs on its own clock: never disturbed."""
        return ""

    def halt(self, root: Context) -> None:
        """Nothing to stop (never called: a simulation is not on_hardware)."""

    def close(self) -> None:
        """Nothing to release."""

    def save_artifacts(self, directory: Path) -> None:
        """A simulation leaves nothing beyond the checkpoint."""


@dataclass
class RunResult:
    """Per-iteration RMSE of one method on one task, and what happened."""

    rmse: dict[str, list[float]] = field(default_factory=lambda: {"position": [], "force": []})
    diverged: bool = False
    diverged_at: int | None = None
    aborted: list[int] = field(default_factory=list)
    #: The fault message of each aborted iteration (0-based), as the rig reported it.
    faults: dict[int, str] = field(default_factory=dict)
    #: Why each disturbed iteration (0-based; `Rig.disturbance`) was not learned from.
    disturbed: dict[int, str] = field(default_factory=dict)
    #: The iterations (0-based) whose loop ran unstable: an oscillation that grew into the
    #: trial's end (`Episode.grew_oscillation`), whatever the method.
    oscillating: list[int] = field(default_factory=list)
    #: The run ended early on a fault (`run(stop_on_fault=True)`: the real arm is stopped).
    stopped_on_fault: bool = False
    first: Episode | None = None
    last: Episode | None = None

    @property
    def completed(self) -> int:
        """Iterations run so far (a resumed run continues from here)."""
        return len(self.rmse["position"])


def _episode_from_logs(rig: Rig, root: Context, n: int) -> Episode:
    # Copies: the loggers reuse their buffers, so views would change under a kept Episode.
    data = {name: logger.FindLog(root).data().T.copy() for name, logger in rig.loggers.items()}
    lag = rig.measured_lag_ticks
    # Row i is what the controllers acted on at tick i, on every rig; an episode that ended
    # early (a fault) has its last tick's reading not logged yet: it ends a row sooner.
    rows = max(0, min(n + 1, len(data["measured"]) - lag))
    # What the admittance played at tick i is the schedule's row i (the learner learns after).
    played = rig.learner.schedule(rig.learner.GetMyContextFromRoot(root))
    return Episode(
        dt=rig.control_period_s,
        reference=data["reference"][:rows],
        measured=data["measured"][lag : lag + rows],
        command=data["command"][:rows],
        parameters=played.parameters[: min(n, rows)].copy(),
        feedforward=played.feedforward[: min(n, rows)].copy(),
    )


class IterationRunner:
    """Owns the Simulator of a rig and runs iterations on it."""

    def __init__(self, rig: Rig) -> None:
        """On hardware (`rig.on_hardware`) the rig's halt is called at the step a fault appears,
        to stop the arm at once; the episode ends there, and the run at the first aborted
        iteration."""
        self.rig = rig
        self.stop_on_fault = rig.on_hardware
        self.simulator = Simulator(rig.diagram)
        self.context = self.simulator.get_mutable_context()
        self._monitors: list[Callable[[Context], EventStatus]] = []
        if self.stop_on_fault:
            # Nothing after a stop is worth running: the arm is still, the inputs are stale
            # or non-finite, and the controllers would only act on them.
            self.add_monitor(self._end_on_fault)
        self._n = int(round(rig.duration_s / rig.control_period_s))
        self.last_fault = ""
        self.result = RunResult()

    def add_monitor(self, monitor: Callable[[Context], EventStatus]) -> None:
        """Call `monitor` at every step, after those added before it; the first that does
        something other than nothing decides the step's status (the Simulator has one monitor:
        this is how several observers share it)."""
        self._monitors.append(monitor)
        if len(self._monitors) == 1:
            self.simulator.set_monitor(self._monitor)

    def _monitor(self, root: Context) -> EventStatus:
        for monitor in self._monitors:
            status = monitor(root)
            if status.severity() != EventStatus.Severity.kDidNothing:
                return status
        return EventStatus.DidNothing()

    def _end_on_fault(self, root: Context) -> EventStatus:
        if self.rig.status_fault(root):
            self.rig.halt(root)
            return EventStatus.ReachedTermination(None, "fault")
        return EventStatus.DidNothing()

    @property
    def learner_context(self) -> Context:
        return self.rig.learner.GetMyMutableContextFromRoot(self.context)

    def advance(self, iteration: int) -> str:
        """Simulate one episode from the rig's initial state, the loggers cleared first (they
        hold it afterwards); the rig's fault message at its end ('' when none). The simulation
        goes on `measured_lag_ticks` ticks past the episode, up to the instant the loggers
        record its last measurement: AdvanceTo leaves the updates of that instant pending, so
        no tick runs (no command goes out) past the episode."""
        rig = self.rig
        self.context.SetTime(0.0)
        rig.start_episode(self.context, iteration)
        for logger in rig.loggers.values():
            logger.FindMutableLog(self.context).Clear()
        self.simulator.Initialize()
        lag = rig.measured_lag_ticks
        # The loggers' instants are whole multiples of the period: k·Δt as Drake computes
        # them (T + Δt can fall just short of (n + 1)·Δt in floating point, e.g. at 2 ms).
        end = (self._n + lag) * rig.control_period_s if lag else rig.duration_s
        self.simulator.AdvanceTo(end)
        self.last_fault = rig.status_fault(self.context)
        return self.last_fault

    def run_episode(self, iteration: int) -> Episode:
        """One trial from the common initial state; does not learn."""
        fault = self.advance(iteration)
        episode = _episode_from_logs(self.rig, self.context, self._n)
        episode.aborted = bool(fault)
        return episode

    def run(
        self,
        iterations: int,
        on_iteration: Callable[[int, Episode, dict[str, float]], None] | None = None,
        resume: RunResult | None = None,
    ) -> RunResult:
        """Run up to `iterations` in all (with `stop_on_fault`, only until the first aborted
        one). resume: the record of the iterations already run (the learner's state restored by
        the caller); numbering and the divergence test go on from it."""
        result = copy.deepcopy(resume) if resume is not None else RunResult()
        # A resumed run goes on from its last stop: that fault stays in the record (aborted,
        # faults), but the run now ends on a fault only if one happens again.
        result.stopped_on_fault = False
        self.result = result  # the record so far, for observers (e.g. checkpoints)
        first = {s: v[0] for s, v in result.rmse.items()} if result.completed else None
        for k in range(result.completed, iterations):
            episode = self.run_episode(k)
            # An aborted episode ends where its fault did, perhaps before it logged two samples
            # (its RMSE is then NaN): it is recorded, never taken for divergence.
            rmse = episode_rmse(episode) if len(episode.reference) > 1 else NO_RMSE
            if not episode.aborted:
                first = first or rmse
                if any(
                    not np.isfinite(rmse[s]) or rmse[s] > DIVERGENCE_FACTOR * first[s] for s in rmse
                ):
                    result.diverged, result.diverged_at = True, k
                    break
            for signal, value in rmse.items():
                result.rmse[signal].append(value)
            if not episode.aborted and episode.grew_oscillation:
                result.oscillating.append(k)
            result.first = result.first or episode
            result.last = episode
            disturbance = "" if episode.aborted else self.rig.disturbance(self.context)
            if episode.aborted:
                result.aborted.append(k)
                result.faults[k] = self.last_fault
                result.stopped_on_fault = self.stop_on_fault
            elif disturbance:
                # The learner's state stays as it was: the next trial runs this schedule again.
                result.disturbed[k] = disturbance
            else:
                try:
                    self.rig.learner.learn(self.learner_context, episode)
                except np.linalg.LinAlgError:
                    # The update law itself broke down numerically: that is divergence too.
                    result.diverged, result.diverged_at = True, k + 1
                    break
            if on_iteration is not None:
                on_iteration(k, episode, rmse)
            if result.stopped_on_fault:
                break
        return result
