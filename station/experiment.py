"""Runs a grid of (task, method) learning runs, in parallel processes, with a progress bar.

Each job builds its own rig and Simulator (Drake systems are not shared across processes) and
returns plain data: the RMSE curves, whether it diverged, the first and last episodes' signals and
the learner's report. The reduced fidelity is built here; other fidelities plug in a builder.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from station.iteration_runner import IterationRunner, Rig
from station.reduced_station import build_reduced_station
from station.tasks import load_task
from systems.learners.base import Episode


@dataclass
class Job:
    task: str
    method: str
    iterations: int
    control_period_s: float
    preset: str | None = None
    fidelity: str = "reduced"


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


def build_rig(job: Job) -> Rig:
    if job.fidelity != "reduced":
        raise ValueError(f"fidelity {job.fidelity!r} is not built by this runner")
    task = load_task(job.task, job.preset)
    return build_reduced_station(task, job.method, job.control_period_s)


def run_job(job: Job, progress: Callable[[], None] | None = None) -> JobResult:
    start = time.perf_counter()
    runner = IterationRunner(build_rig(job))
    result = runner.run(
        job.iterations, on_iteration=(lambda *_: progress()) if progress is not None else None
    )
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
    )


_queue = None


def _init_worker(queue) -> None:
    global _queue
    _queue = queue


PROGRESS_BATCH = 25


def _run_in_worker(job: Job) -> JobResult:
    done = [0]

    def tick() -> None:
        # Batched: a put per iteration would cost more than a reduced-model episode.
        done[0] += 1
        if done[0] % PROGRESS_BATCH == 0:
            _queue.put(PROGRESS_BATCH)

    result = run_job(job, progress=tick)
    _queue.put(done[0] % PROGRESS_BATCH)
    return result


def run_grid(jobs: Sequence[Job], workers: int | None = None, show_progress: bool = True):
    """Run every job; returns the JobResults in the order of `jobs`."""
    workers = workers or min(len(jobs), os.cpu_count() or 1)
    total = sum(job.iterations for job in jobs)
    bar = tqdm(total=total, unit="it", disable=not show_progress, desc="learning", leave=False)
    if workers <= 1:
        results = [run_job(job, progress=lambda: bar.update(1)) for job in jobs]
        bar.close()
        return results
    context = multiprocessing.get_context("spawn")
    queue = context.Manager().Queue()
    with context.Pool(workers, initializer=_init_worker, initargs=(queue,)) as pool:
        pending = pool.map_async(_run_in_worker, jobs)
        while not pending.ready() or not queue.empty():
            while not queue.empty():
                bar.update(queue.get())
            pending.wait(0.05)
        results = pending.get()
    bar.close()
    return results
