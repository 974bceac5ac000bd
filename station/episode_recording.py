"""Recording station episodes: switch events, Meshcat replays and a live label.

Observers follow one learning run on an IterationRunner (`attach` before the first episode,
`after_episode` after each one, `finish` at the end; station/experiment.py's run_job calls them):

- `SwitchEventLog` samples the station's sim-only `switch_state` output (SWITCH_STATE_NAMES) at
  every simulator step and turns its changes into events ("button_1 pressed", "knob 0->1",
  "estop latched", ...), one list per iteration. A simulator monitor, because the rig's loggers
  are fixed by station_rig and do not include switch_state.
- `MeshcatReplays` records every episode into its own Meshcat recording (frames at equal times
  overwrite each other, and every episode restarts at t = 0) and saves the first and the last
  as self-contained `StaticHtml` files.
- `MeshcatLabel` shows the current iteration and the last RMSE in the live Meshcat's controls.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.framework import Context, EventStatus

from station.iteration_runner import IterationRunner, RunResult
from station.sim_station import SimStation
from systems.learners.base import Episode
from systems.switch_laws import RELEASED, SWITCH_STATE_NAMES, UNLATCHED

# Columns of switch_state (SWITCH_STATE_NAMES) and their device names in the events.
_BUTTONS = {SWITCH_STATE_NAMES.index("button_1.pressed"): "button_1",
            SWITCH_STATE_NAMES.index("button_2.pressed"): "button_2"}  # fmt: skip
_KNOB = SWITCH_STATE_NAMES.index("knob.position_index")
_ESTOP = SWITCH_STATE_NAMES.index("estop.latched")
_LATCH_STATE = SWITCH_STATE_NAMES.index("estop.latch_state")


class EpisodeObserver(Protocol):
    """Follows a learning run: called before the first episode, after each one, and at the end."""

    def attach(self, runner: IterationRunner) -> None: ...

    def after_episode(self, k: int, episode: Episode, rmse: dict[str, float]) -> None: ...

    def finish(self, result: RunResult) -> None: ...


# --------------------------------------------------------------------------------------------
# Switch events
# --------------------------------------------------------------------------------------------


def state_events(before: np.ndarray, after: np.ndarray) -> list[str]:
    """The events between two switch_state samples (SWITCH_STATE_NAMES order)."""
    events = []
    for column, device in _BUTTONS.items():
        if before[column] != after[column]:
            events.append(f"{device} {'pressed' if after[column] else 'released'}")
    if before[_KNOB] != after[_KNOB]:
        events.append(f"knob {int(before[_KNOB])}->{int(after[_KNOB])}")
    if before[_ESTOP] != after[_ESTOP]:
        events.append(f"estop {'latched' if after[_ESTOP] else 'released'}")
    if before[_LATCH_STATE] == RELEASED and after[_LATCH_STATE] == UNLATCHED:
        events.append("estop re-armed")  # the twist has sprung back: it would latch again
    return events


def switch_events(states: np.ndarray) -> list[str]:
    """Events along a sequence of switch_state samples (rows), in order."""
    states = np.asarray(states)
    return [e for a, b in zip(states[:-1], states[1:], strict=True) for e in state_events(a, b)]


@dataclass
class SwitchEventLog:
    """Switch events per iteration, read from the station's `switch_state` at every step."""

    per_iteration: list[list[str]] = field(default_factory=list)
    times: list[list[float]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._station: SimStation | None = None
        self._last: np.ndarray | None = None
        self._events: list[str] = []
        self._times: list[float] = []

    def _sample(self, root: Context) -> EventStatus:
        state = self._port.Eval(self._station.diagram.GetMyContextFromRoot(root))  # type: ignore[union-attr]
        if self._last is not None:
            for event in state_events(self._last, state):
                self._events.append(event)
                self._times.append(root.get_time())
        self._last = np.array(state)
        return EventStatus.DidNothing()

    def _new_episode(self) -> None:
        self._last, self._events, self._times = None, [], []

    def attach(self, runner: IterationRunner) -> None:
        """Follow the simulated station of the runner's rig (a StationRig)."""
        self._station = runner.rig.station  # type: ignore[attr-defined]
        self._port = self._station.diagram.GetOutputPort("switch_state")
        self._new_episode()
        runner.add_monitor(self._sample)

    def after_episode(self, k: int, episode: Episode, rmse: dict[str, float]) -> None:
        self.per_iteration.append(self._events)
        self.times.append(self._times)
        self._new_episode()

    def finish(self, result: RunResult) -> None:
        # An episode whose RMSE diverged is not among the result's iterations, nor its events;
        # one kept whose learning update broke down numerically is (its RMSE is finite).
        if len(self.per_iteration) < len(result.rmse["position"]):
            self.per_iteration.append(self._events)
            self.times.append(self._times)
        self._new_episode()


# --------------------------------------------------------------------------------------------
# Meshcat
# --------------------------------------------------------------------------------------------


def quiet_meshcat() -> Meshcat:
    """A Meshcat server for recording only (no browser needs it): without the INFO line."""
    logger = logging.getLogger("drake")
    level = logger.level
    logger.setLevel(logging.WARNING)
    try:
        return Meshcat()
    finally:
        logger.setLevel(level)


#: A camera on the arm and the switch box in front of it (world = UR5 base frame, m): the
#: default view looks from far off along the x axis and shows the station small.
CAMERA_POSITION = (0.35, -0.95, 0.75)
CAMERA_TARGET = (-0.3, 0.0, 0.1)


def frame_station(meshcat: Meshcat) -> None:
    """Point the viewer's camera (and thus every replay's) at the arm and the switch box."""
    meshcat.SetCameraPose(list(CAMERA_POSITION), list(CAMERA_TARGET))


def save_recording(meshcat: Meshcat, paths: Sequence[Path]) -> None:
    """Stop the current recording, publish it and write it as StaticHtml to every path."""
    meshcat.StopRecording()
    meshcat.PublishRecording()
    html = meshcat.StaticHtml()
    for path in paths:
        Path(path).write_text(html)


@dataclass
class MeshcatReplays:
    """Every episode into its own Meshcat recording; the first and the last are saved as HTML.

    The last one is the last episode run: the final iteration, or the one a divergence stopped
    the run on (`last_iteration`, 0-based). live: also show the episodes in the connected
    browsers while recording, and keep the last recording in the viewer (its playback controls).
    """

    meshcat: Meshcat
    iterations: int
    first_path: Path
    last_path: Path
    live: bool = False
    #: A resumed run: the first episode's replay is already there, never overwrite it.
    keep_first: bool = False
    written: list[Path] = field(default_factory=list)
    last_iteration: int | None = None

    def __post_init__(self) -> None:
        self._recording = False
        self._episodes = 0

    def _start(self) -> None:
        self.meshcat.StartRecording(set_visualizations_while_recording=self.live)
        self._recording = True

    def _end(self, paths: list[Path], keep: bool) -> None:
        if paths:
            save_recording(self.meshcat, paths)
            self.written += paths
        else:
            self.meshcat.StopRecording()
        if not keep:
            self.meshcat.DeleteRecording()
        self._recording = False

    def attach(self, runner: IterationRunner) -> None:
        self._start()

    def after_episode(self, k: int, episode: Episode, rmse: dict[str, float]) -> None:
        self._episodes = k + 1
        last = k == self.iterations - 1
        first = k == 0 and not self.keep_first
        paths = ([self.first_path] if first else []) + ([self.last_path] if last else [])
        if last:
            self.last_iteration = k
        self._end(paths, keep=self.live and last)
        if not last:
            self._start()

    def finish(self, result: RunResult) -> None:
        if self._recording:
            # The run stopped early (divergence): the episode it stopped on is the last one.
            self.last_iteration = self._episodes
            done = self.keep_first or self.first_path in self.written
            first = [] if done else [self.first_path]
            self._end(first + [self.last_path], keep=self.live)


@dataclass
class MeshcatLabel:
    """The current iteration and the last RMSE as labels (buttons) in Meshcat's controls."""

    meshcat: Meshcat
    iterations: int
    position_unit: str = "m"
    force_unit: str = "N"

    def __post_init__(self) -> None:
        self._labels: list[str] = []

    def _show(self, *labels: str) -> None:
        for label in self._labels:
            self.meshcat.DeleteButton(label)
        for label in labels:
            self.meshcat.AddButton(label)
        self._labels = list(labels)

    def attach(self, runner: IterationRunner) -> None:
        self._show(f"iteration 1/{self.iterations} running")

    def after_episode(self, k: int, episode: Episode, rmse: dict[str, float]) -> None:
        done = f"iteration {k + 1}: RMSE x {rmse['position']:.3e} {self.position_unit}, " \
               f"f {rmse['force']:.3e} {self.force_unit}"  # fmt: skip
        running = f"iteration {k + 2}/{self.iterations} running"
        self._show(*((running, done) if k + 1 < self.iterations else (done,)))

    def finish(self, result: RunResult) -> None:
        if result.diverged:
            self._show(*self._labels, f"diverged at iteration {result.diverged_at + 1}")
