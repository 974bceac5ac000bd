"""Runs a grid of (task, method) learning runs, in parallel processes, with a progress bar.

Each job builds its own rig and Simulator (Drake systems are not shared across processes) and
returns plain data: the RMSE curves, whether it diverged, the first and last episodes' signals and
the learner's report. Two fidelities are built here: "reduced" (the paper's model along one axis,
from the task file) and "station" (the full MultibodyPlant station of a scenario file, with the
station reference recorded on it, models/tasks/station/<task>_reference.csv, and the task's
Table I parameters). Station jobs also report the switch events of every iteration. A job whose
scenario says `hardware: true` (or the apps' --hardware) has the fidelity "hardware": it runs the
same controllers on the UR5 of the scenario's `hardware_interface` (station/hardware_rig.py):
one job at a time, no switch events (the real box has no sensors), and a fault ends the job.
A station or hardware job carries its scenario resolved (`resolve_scenario`, `station_job`):
the file is parsed once per run, where the job is made.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat
from tqdm import tqdm

from station.baselines import STATION_ROBOT, tuned_baseline
from station.checkpoint import Checkpoint
from station.episode_recording import EpisodeObserver, SwitchEventLog
from station.hardware.operator import Operator, operator_for
from station.hardware.rtde_link import HardwareConnectionError
from station.hardware_rig import build_hardware_rig, hardware_demonstration_reference
from station.iteration_runner import IterationRunner, Rig
from station.reduced_station import ReducedRig, build_reduced_station
from station.reference_recording import check_reference
from station.scenario import Scenario, apply_overrides, load_scenario, scenario_path
from station.station_rig import (
    REFERENCE_COLUMNS,
    build_station_rig,
    demonstration_reference,
    reference_samples,
)
from station.tasks import TASKS_DIR, Task, TaskError, load_csv_table, load_task, trial_ticks
from systems.learners.base import Episode
from systems.learners.registry import TUNED_METHODS, TunedBaseline

REDUCED = "reduced"
STATION = "station"
HARDWARE = "hardware"
#: Where a job runs: the reduced model of its task file, the simulated station of its scenario,
#: or the robot of that scenario (`hardware: true`, or the apps' --hardware).
FIDELITIES = (REDUCED, STATION, HARDWARE)
#: The fidelities a reproduction or a sweep names (the robot is a station scenario's).
SIMULATED = (REDUCED, STATION)
#: The station's references, recorded on the station by apps/record_reference.py.
STATION_REFERENCES_DIR = TASKS_DIR / "station"


@dataclass
class Job:
    """One (task, method) run.

    Reduced: resolved, the task already loaded (its file and preset, or family member; default:
    models/tasks/<task>.yaml with `preset`). Station and hardware (`station_job`): scenario, the
    resolved scenario (its file, overrides, Δt and noise seed applied, parsed once per run);
    source, where it came from, for messages; reference, the station reference CSV it tracks
    ("": the task's shipped one) and reference_table, its samples, already checked against
    the scenario; preset, the station family member whose overrides it runs."""

    task: str
    method: str
    iterations: int
    control_period_s: float
    preset: str | None = None
    fidelity: str = REDUCED
    scenario: Scenario | None = None
    source: str = ""
    reference: str = ""
    reference_table: np.ndarray | None = None
    resolved: Task | None = None
    #: A tuned baseline's values, already looked up (default: from the task's baselines file).
    tuned: TunedBaseline | None = None


@dataclass
class JobResult:
    task: str
    method: str
    rmse: dict[str, list[float]]
    diverged: bool
    diverged_at: int | None
    aborted: list[int]
    first: dict[str, list] = field(default_factory=dict)
    last: dict[str, list] = field(default_factory=dict)
    learner: dict = field(default_factory=dict)
    wall_s: float = 0.0
    switch_events: list[list[str]] = field(default_factory=list)
    faults: dict[int, str] = field(default_factory=dict)
    #: Why each disturbed iteration (0-based) was not learned from (RunResult.disturbed).
    disturbed: dict[int, str] = field(default_factory=dict)
    #: The iterations (0-based) whose loop ran unstable (RunResult.oscillating).
    oscillating: list[int] = field(default_factory=list)
    stopped_on_fault: bool = False
    hardware: bool = False
    #: The robot the job ran on: the reduced model's preset or family member, a station family's
    #: member ("" on the station otherwise).
    preset: str = ""


def _signals(episode: Episode | None) -> dict[str, list]:
    if episode is None:
        return {}
    n = len(episode.reference)
    return {
        "t_s": (np.arange(n) * episode.dt).tolist(),
        "reference": episode.reference.tolist(),
        "measured": episode.measured.tolist(),
    }


RigBuilder = Callable[[Job], Rig]


def station_reference_path(task: str) -> Path:
    return STATION_REFERENCES_DIR / f"{task}_reference.csv"


def job_reference_path(job: Job) -> Path:
    """The station reference CSV a job uses: its own, or the task's shipped one."""
    return Path(job.reference) if job.reference else station_reference_path(job.task)


def load_station_reference(task: str, path: Path | None = None) -> np.ndarray:
    """The (m, 4) [t_s, v, x, f] station reference of a task (default: the shipped one);
    TaskError if missing/bad."""
    path = path if path is not None else station_reference_path(task)
    if not path.is_file():
        raise TaskError(
            f"{path}: station reference not found (record it with python -m"
            f" apps.record_reference --scenario station/scenarios/{task}.yaml --out {path})"
        )
    table = load_csv_table(path, list(REFERENCE_COLUMNS), "reference")
    if table[0, 0] != 0.0:
        raise TaskError(f"{path}: t_s: must start at 0, got {table[0, 0]}")
    return table


def resolve_scenario(
    name: str,
    overrides: str = "",
    task: str | None = None,
    control_period_s: float | None = None,
    seed: int | None = None,
    hardware: bool = False,
) -> tuple[Scenario, str]:
    """A station run's scenario, resolved once: the file (or shipped name) with the overrides,
    Δt, the F/T noise seed and --hardware applied; and its source for messages. TaskError if it
    runs another task than `task`."""
    source = str(scenario_path(name))
    scenario = load_scenario(name, overrides)
    if task is not None and scenario.task != task:
        raise TaskError(f"{name}: task: got {scenario.task!r}, the job runs {task!r}")
    if control_period_s is not None and control_period_s != scenario.control_period_s:
        scenario = apply_overrides(
            scenario, f"{{control_period_s: {control_period_s!r}}}", "--control-period"
        )
    if seed is not None:
        scenario = apply_overrides(scenario, f"{{ft_sensor: {{noise_seed: {seed}}}}}", source)
    if hardware and not scenario.hardware:
        source = f"{source} with --hardware"
        scenario = apply_overrides(scenario, "{hardware: true}", source)
    return scenario, source


def station_job(
    scenario: Scenario,
    source: str,
    method: str,
    iterations: int,
    preset: str | None = None,
    reference: str = "",
    tuned: TunedBaseline | None = None,
) -> Job:
    """The job of a resolved scenario (`resolve_scenario`): on the station, or on the robot if
    the scenario says `hardware: true`. Its reference is loaded and checked here (TaskError if it
    was recorded for another scenario, station/reference_recording.py, or does not fit Δt)."""
    path = Path(reference) if reference else station_reference_path(scenario.task)
    table = load_station_reference(scenario.task, path)
    check_reference(path, scenario, source)
    trial_ticks(float(table[-1, 0]), scenario.control_period_s, f"{source}: control_period_s")
    fidelity = HARDWARE if scenario.hardware else STATION
    return Job(scenario.task, method, iterations, scenario.control_period_s, preset, fidelity,
               scenario, source, reference, table, tuned=tuned)  # fmt: skip


def _station_inputs(job: Job) -> tuple[np.ndarray, np.ndarray, TunedBaseline | None]:
    """A station or hardware job's reference samples at Δt, Table I's u0 and tuned values."""
    dt = job.control_period_s
    table = job.reference_table
    reference = reference_samples(table, dt, int(round(table[-1, 0] / dt)))
    tuned = job.tuned
    if tuned is None and job.method in TUNED_METHODS:
        tuned = tuned_baseline(load_task(job.task), job.method, dt, STATION_ROBOT)
    return reference, load_task(job.task).u0, tuned


def record_demonstration(
    scenario: Scenario,
    slowdown: float,
    cutoff_hz: float,
    repeats: int,
    on_demonstration: Callable[[int, np.ndarray], None] | None = None,
) -> np.ndarray:
    """(m, 4) [t_s, v, x, f]: the task's demonstrated reference, on the simulated station or,
    with the scenario's `hardware: true`, on its robot (`on_demonstration(i, measured)` after
    each stroke there; HardwareDemonstrationFault if one ends on a fault)."""
    if not scenario.hardware:
        return demonstration_reference(scenario, slowdown, cutoff_hz, repeats)
    hardware = scenario.hardware_interface
    return hardware_demonstration_reference(
        scenario, hardware, slowdown, cutoff_hz, repeats, on_demonstration,
        operator_for(scenario.task, hardware.robot_ip),
    )  # fmt: skip


def build_rig(job: Job, meshcat: Meshcat | None = None, operator: Operator | None = None) -> Rig:
    """The rig of a job's fidelity: the reduced model, the simulated station (a Meshcat shows
    its scene) or, the one place a run goes to the robot, the same controllers on the UR5 of
    the scenario's hardware_interface (station/hardware_rig.py). `operator` puts a stay-put
    switch back between trials on the robot (default: the terminal's, `operator_for`)."""
    if job.fidelity == REDUCED:
        task = job.resolved or load_task(job.task, job.preset)
        return build_reduced_station(task, job.method, job.control_period_s, job.tuned)
    if job.fidelity not in FIDELITIES:
        raise ValueError(f"fidelity {job.fidelity!r}: accepted {', '.join(FIDELITIES)}")
    scenario = job.scenario
    reference, u0, tuned = _station_inputs(job)
    if job.fidelity == STATION:
        return build_station_rig(scenario, job.method, reference, u0, meshcat, tuned)
    hardware = scenario.hardware_interface
    try:
        return build_hardware_rig(
            scenario, job.method, reference, u0, hardware, meshcat=meshcat,
            operator=operator or operator_for(scenario.task, hardware.robot_ip), tuned=tuned,
        )  # fmt: skip
    except HardwareConnectionError as error:
        raise TaskError(f"{job.source}: hardware_interface: {error}") from None


def run_job(
    job: Job,
    progress: Callable[[], None] | None = None,
    observers: Sequence[EpisodeObserver] = (),
    meshcat: Meshcat | None = None,
    events: SwitchEventLog | None = None,
    resume: Checkpoint | None = None,
) -> JobResult:
    """Run one job; observers follow its episodes. Simulated station jobs always log switch
    events (into `events` if given, e.g. for a checkpoint writer among the observers). A
    hardware job ends at its first fault (the arm is stopped and stays stopped) and always
    closes the connection. resume: continue from a checkpoint (learner state and record)."""
    start = time.perf_counter()
    rig = build_rig(job, meshcat)
    try:
        runner = IterationRunner(rig)
        if rig.has_switch_state:
            events = events if events is not None else SwitchEventLog()
        else:
            events = None
        if resume is not None:
            rig.learner.restore(runner.learner_context, resume.learner_state)
            if events is not None:
                events.per_iteration[:] = resume.switch_events
                events.times[:] = [[] for _ in resume.switch_events]
        # The event log first, so that the other observers see an iteration's events complete.
        watchers = ([events] if events is not None else []) + list(observers)
        for watcher in watchers:
            watcher.attach(runner)

        def on_iteration(k: int, episode: Episode, rmse: dict[str, float]) -> None:
            for watcher in watchers:
                watcher.after_episode(k, episode, rmse)
            if progress is not None:
                progress()

        result = runner.run(
            job.iterations,
            on_iteration=on_iteration,
            resume=resume.result if resume is not None else None,
        )
        for watcher in watchers:
            watcher.finish(result)
    finally:
        rig.close()
    learner = runner.rig.learner
    context = runner.learner_context
    return JobResult(
        task=job.task,
        method=job.method,
        rmse=result.rmse,
        diverged=result.diverged,
        diverged_at=result.diverged_at,
        aborted=result.aborted,
        first=_signals(result.first),
        last=_signals(result.last),
        learner=learner.report(learner.schedule(context), learner.memory(context)),
        wall_s=time.perf_counter() - start,
        switch_events=events.per_iteration if events is not None else [],
        faults=result.faults,
        disturbed=result.disturbed,
        oscillating=result.oscillating,
        stopped_on_fault=result.stopped_on_fault,
        hardware=rig.on_hardware,
        preset=rig.task.preset_name if isinstance(rig, ReducedRig) else job.preset or "",
    )


_queue = None


def _init_worker(queue) -> None:
    global _queue
    _queue = queue
    # A terminal's Ctrl-C reaches every process of the group: the parent alone handles it, so
    # that the jobs the workers finished before it are still collected.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


PROGRESS_BATCH = 25


def _run_in_worker(job: Job) -> JobResult:
    done = [0]
    # Batched: a put per iteration would cost more than a reduced-model episode (not a station's).
    batch = PROGRESS_BATCH if job.fidelity == REDUCED else 1

    def tick() -> None:
        done[0] += 1
        if done[0] % batch == 0:
            _queue.put(batch)

    result = run_job(job, progress=tick)
    _queue.put(done[0] % batch)
    return result


def _drain(queue, bar: tqdm) -> None:
    while not queue.empty():
        bar.update(queue.get())


def check_hardware_jobs(jobs: Sequence[Job]) -> list[Job]:
    """The jobs that run on the robot (one robot: they run one after the other, in this
    process); TaskError now if one's switch needs an operator that is not there."""
    hardware_jobs = [j for j in jobs if j.fidelity == HARDWARE]
    for job in hardware_jobs:
        operator_for(job.task)
    return hardware_jobs


def worker_count(requested: int | None, jobs: int) -> int:
    """Processes for `jobs` jobs: as requested (default: as many as the jobs), at most one per
    job and per core: more only cost memory (each holds a Drake station)."""
    return max(1, min(requested or jobs, jobs, os.cpu_count() or 1))


def run_grid(jobs: Sequence[Job], workers: int | None = None, show_progress: bool = True):
    """Run every job; returns the JobResults in the order of `jobs` (on the hardware, only up to
    the first job a fault stopped). A Ctrl-C returns the jobs finished before it (in the order
    of `jobs`), for the caller to keep: on the robot they are its time, in the worker pool its
    minutes; with nothing finished it propagates."""
    workers = 1 if check_hardware_jobs(jobs) else worker_count(workers, len(jobs))
    total = sum(job.iterations for job in jobs)
    bar = tqdm(total=total, unit="it", disable=not show_progress, desc="learning", leave=False)
    if workers <= 1:
        results = []
        try:
            for job in jobs:
                results.append(run_job(job, progress=lambda: bar.update(1)))
                if results[-1].stopped_on_fault:
                    break  # the arm is stopped and stays so: the remaining jobs are not run
        except KeyboardInterrupt:
            if not results:
                raise
        finally:
            bar.close()
        return results
    context = multiprocessing.get_context("spawn")
    queue = context.Manager().Queue()
    with context.Pool(workers, initializer=_init_worker, initargs=(queue,)) as pool:
        pending = [pool.apply_async(_run_in_worker, (job,)) for job in jobs]
        try:
            while waiting := [p for p in pending if not p.ready()]:
                for failed in (p for p in pending if p.ready() and not p.successful()):
                    failed.get()  # a job's error ends the grid now, as it would run in turn
                _drain(queue, bar)
                waiting[0].wait(0.05)
            _drain(queue, bar)  # the last jobs' progress, put before their results
            return [p.get() for p in pending]
        except KeyboardInterrupt:
            finished = [p.get() for p in pending if p.ready() and p.successful()]
            pool.terminate()
            if not finished:
                raise
            return finished
        finally:
            bar.close()
