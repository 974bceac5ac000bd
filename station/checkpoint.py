"""Checkpoints of a learning run, written into its run directory after every iteration.

A run can stop at any iteration: a fault on the real arm (the hardware never resumes by itself),
a crash, Ctrl-C. After every iteration `CheckpointWriter` (an episode observer) replaces, each
atomically (a temporary file renamed over the old one, so a stop mid-write leaves the previous
checkpoint whole):

    checkpoint.pkl    the learner's state (schedule + memory) as it stands for the next
                      iteration, the run's record so far (RunResult: RMSE, aborted iterations
                      and their fault messages, first and last episodes), switch events and
                      wall times: what `run_task --resume DIR` continues from
    checkpoint.json   the same record without the learner's arrays, for people and scripts;
                      `state_sha256[k]` is the digest of the learner state after iteration k
                      (an aborted iteration leaves it unchanged), `initial_state_sha256` the
                      digest before the first
    aborted_<k>.npz   the logged signals of each aborted iteration (1-based k)

A new run is checkpointed once before its first iteration too, so that a process that dies in
it leaves a run to resume. A hardware run also leaves `hardware_ticks.npz` when it ends: the
driver's per-tick log (station/hardware/tick_log.py, TICK_LOG_COLUMNS) and `stopped_at`, the
perf_counter() time its stop sequence began (the ticks' `host_time` clock; NaN if it never
stopped); and `stop.json`: the stop's reason, what each call of the stop sequence did, how long
it took and whether a call had to be abandoned. If the client process itself dies, its
supervisor writes `client_fault.json` (apps/supervisor.py).
checkpoint.pkl is a pickle: load only run directories you made yourself.
"""

from __future__ import annotations

import hashlib
import json
import pickle
from collections.abc import Callable
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path

import numpy as np

from station.files import replace_atomically
from station.iteration_runner import IterationRunner, RunResult
from station.metrics import json_safe
from station.tasks import TaskError
from systems.learners.base import Episode, Schedule

CHECKPOINT = "checkpoint.pkl"
CHECKPOINT_JSON = "checkpoint.json"
HARDWARE_TICKS = "hardware_ticks.npz"
STOP_RECORD = "stop.json"
#: Written by the supervising process (apps/supervisor.py) when the client itself died.
CLIENT_FAULT = "client_fault.json"


@dataclass
class Checkpoint:
    """Everything needed to continue a run (see the module docstring)."""

    method: str
    iterations: int
    result: RunResult
    learner_state: tuple[Schedule, object]
    switch_events: list[list[str]] = field(default_factory=list)
    wall_s: list[float] = field(default_factory=list)
    state_sha256: list[str] = field(default_factory=list)
    initial_state_sha256: str = ""
    #: The run is on the robot (a resume must go on there, and a simulated run must not).
    hardware: bool = False


def state_digest(state: tuple[Schedule, object]) -> str:
    """SHA-256 of a learner state's values: equal states give equal digests (a pickle's bytes
    would not do: they also record which parts of the state share objects)."""
    hasher = hashlib.sha256()
    _feed(hasher.update, state)
    return hasher.hexdigest()


def _feed(update: Callable[[bytes], None], value: object) -> None:
    if is_dataclass(value) and not isinstance(value, type):
        update(type(value).__name__.encode())
        for item in fields(value):
            update(item.name.encode())
            _feed(update, getattr(value, item.name))
    elif isinstance(value, np.ndarray):
        update(f"{value.dtype}{value.shape}".encode())
        update(np.ascontiguousarray(value).tobytes())
    elif isinstance(value, list | tuple):
        update(f"{type(value).__name__}{len(value)}".encode())
        for item in value:
            _feed(update, item)
    elif isinstance(value, dict):
        update(f"dict{len(value)}".encode())
        for key in sorted(value, key=repr):
            _feed(update, key)
            _feed(update, value[key])
    else:
        update(repr(value).encode())


def write_checkpoint(directory: Path, checkpoint: Checkpoint) -> None:
    """checkpoint.pkl and checkpoint.json in `directory`, each replaced atomically."""
    replace_atomically(directory / CHECKPOINT, pickle.dumps(checkpoint, protocol=5))
    result = checkpoint.result
    record = {
        "method": checkpoint.method,
        "iterations_requested": checkpoint.iterations,
        "iterations_completed": result.completed,
        "rmse": result.rmse,
        "aborted": [k + 1 for k in result.aborted],
        "faults": {str(k + 1): message for k, message in result.faults.items()},
        "disturbed": {str(k + 1): message for k, message in result.disturbed.items()},
        "oscillating": [k + 1 for k in result.oscillating],
        "stopped_on_fault": result.stopped_on_fault,
        "diverged_at": None if result.diverged_at is None else result.diverged_at + 1,
        "switch_events": checkpoint.switch_events,
        "wall_s": checkpoint.wall_s,
        "state_sha256": checkpoint.state_sha256,
        "initial_state_sha256": checkpoint.initial_state_sha256,
        "hardware": checkpoint.hardware,
    }
    text = json.dumps(json_safe(record), indent=1, allow_nan=False)
    replace_atomically(directory / CHECKPOINT_JSON, text.encode())


def load_checkpoint(directory: Path) -> Checkpoint:
    """The checkpoint of a run directory; TaskError (one line) if it has none or it is bad."""
    path = Path(directory) / CHECKPOINT
    if not path.is_file():
        raise TaskError(f"{path}: no checkpoint here (not a run directory of run_task?)")
    try:
        with path.open("rb") as stream:
            checkpoint = pickle.load(stream)  # noqa: S301 - the user's own run directory
    except Exception as error:  # noqa: BLE001 - garbage bytes make pickle raise almost anything
        raise TaskError(f"{path}: unreadable checkpoint ({type(error).__name__})") from None
    if not isinstance(checkpoint, Checkpoint):
        raise TaskError(f"{path}: not a checkpoint (holds a {type(checkpoint).__name__})")
    for part in (checkpoint, checkpoint.result, *checkpoint.learner_state):
        missing = _missing_fields(part)
        if missing:
            raise TaskError(
                f"{path}: written by another version of this code (its {type(part).__name__}"
                f" has no {', '.join(missing)}): start the run afresh"
            )
    return checkpoint


def _missing_fields(value: object) -> list[str]:
    """The fields of `value`'s dataclass that the unpickled object lacks (a pickle restores the
    attributes it was written with, not the ones the class has now)."""
    if not is_dataclass(value) or isinstance(value, type):
        return []
    return [item.name for item in fields(value) if item.name not in vars(value)]


def clear_run_files(directory: Path) -> None:
    """Remove a previous run's checkpoint, aborted episodes and tick log from `directory` (a run
    started afresh there must not leave the old one's behind to be mistaken for its own)."""
    directory = Path(directory)
    for path in [directory / CHECKPOINT, directory / CHECKPOINT_JSON, directory / HARDWARE_TICKS,
                 directory / STOP_RECORD, directory / CLIENT_FAULT,
                 *directory.glob("aborted_*.npz")]:  # fmt: skip
        path.unlink(missing_ok=True)


def save_episode(path: Path, episode: Episode) -> None:
    """An episode's logged signals as .npz (reference, measured, command, parameters, ...)."""
    np.savez(path, dt=episode.dt, reference=episode.reference, measured=episode.measured,
             command=episode.command, parameters=episode.parameters,
             feedforward=episode.feedforward)  # fmt: skip


class CheckpointWriter:
    """Episode observer: the checkpoint after every iteration (module docstring).

    switch_events / wall_s: the lists the run's switch-event log and progress observer fill
    (read after they have been updated for the iteration, so add this observer after them).
    resume: the checkpoint a resumed run continues from (its digests are kept).
    hardware: the run is on the robot.
    """

    def __init__(
        self,
        directory: Path,
        method: str,
        iterations: int,
        switch_events: list[list[str]],
        wall_s: list[float],
        resume: Checkpoint | None = None,
        hardware: bool = False,
    ) -> None:
        self.directory = Path(directory)
        self._method = method
        self._iterations = iterations
        self._events = switch_events
        self._wall = wall_s
        self._digests = list(resume.state_sha256) if resume is not None else []
        self._initial = resume.initial_state_sha256 if resume is not None else ""
        self._runner: IterationRunner | None = None
        self._hardware = hardware

    def attach(self, runner: IterationRunner) -> None:
        self._runner = runner
        if not self._initial:
            # A new run: checkpointed before its first iteration, so that whatever ends the
            # process during it (on the robot: a crash inside ur_rtde) leaves a run to resume.
            self._initial = state_digest(runner.rig.learner.snapshot(runner.learner_context))
            self._write(runner.rig.learner.snapshot(runner.learner_context))

    def _write(self, state: tuple[Schedule, object]) -> None:
        runner = self._runner
        assert runner is not None, "attach() first"
        checkpoint = Checkpoint(
            method=self._method,
            iterations=self._iterations,
            result=runner.result,
            learner_state=state,
            switch_events=list(self._events),
            wall_s=list(self._wall),
            state_sha256=list(self._digests),
            initial_state_sha256=self._initial,
            hardware=self._hardware,
        )
        write_checkpoint(self.directory, checkpoint)

    def after_episode(self, k: int, episode: Episode, rmse: dict[str, float]) -> None:
        runner = self._runner
        assert runner is not None, "attach() first"
        if episode.aborted:
            save_episode(self.directory / f"aborted_{k + 1}.npz", episode)
        state = runner.rig.learner.snapshot(runner.learner_context)
        self._digests.append(state_digest(state))
        self._write(state)

    def finish(self, result: RunResult) -> None:
        if self._runner is not None:
            self._runner.rig.save_artifacts(self.directory)
