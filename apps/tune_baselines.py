"""Tune the baselines a practitioner would use on each robot, and save them as data.

    python -m apps.tune_baselines [--tasks TASK|FILE ...] [--control-period 0.008 ...] \
        [--presets NAME ... | --family reduced | --fidelity station] \
        [--methods admittance_tuned cfdl_mfac_tuned] \
        [--iterations 30] [--workers N]

For every task, control period and robot (a preset of the task file, or a member of --family;
default: the task's default preset; with --fidelity station, the task's shipped station scenario
and reference, its admittance only) it tunes the constant admittance (`admittance_tuned`) and,
on the presets themselves, CFDL-MFAC's settings from it (`cfdl_mfac_tuned`, for `--iterations`
trials; a family member keeps its preset's), as station/tuning.py describes, and writes them into
models/tasks/baselines/<task>.yaml (station/baselines.py) beside the task file, replacing only
the entries it tuned. The file is rewritten after every finished entry, so an interrupted run
keeps what it tuned.
"""

from __future__ import annotations

import multiprocessing
import os
import shlex
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass

from tqdm import tqdm

from apps.cli import Parser, positive_float, positive_int, run_main
from station.baselines import (
    STATION_ROBOT,
    baselines_path,
    load_baselines,
    period_key,
    save_baselines,
    tuned_baseline,
)
from station.families import load_family
from station.tasks import Task, TaskError, load_task, rounding_note, task_names, trial_ticks
from station.tuning import (
    reduced_admittance_cost,
    station_admittance_cost,
    tune_admittance,
    tune_cfdl,
)
from systems.learners.registry import TUNED_METHODS

PROG = "tune_baselines"
#: The station's smaller search: its episodes cost far more than a reduced model's.
STATION_BUDGET = {"maxiter": 8, "popsize": 6}


@dataclass(frozen=True)
class Cell:
    """One thing to tune: a method on one task's robot at one control period."""

    task: Task
    dt: float
    method: str
    iterations: int
    robot: str  # the task's preset or family member, or STATION_ROBOT


def parse_args(argv: list[str] | None = None):
    parser = Parser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=task_names(), metavar="TASK")
    parser.add_argument(
        "--control-period", nargs="+", type=positive_float, default=[0.008], metavar="S"
    )
    parser.add_argument("--fidelity", choices=("reduced", "station"), default="reduced")
    parser.add_argument("--presets", nargs="+", default=None, metavar="NAME")
    parser.add_argument("--family", default=None, help="a family name or file (all members)")
    parser.add_argument(
        "--methods", nargs="+", default=None, choices=list(TUNED_METHODS),
        help="default: both on the reduced model, admittance_tuned on the station",
    )  # fmt: skip
    parser.add_argument("--iterations", type=positive_int, default=30, help="CFDL-MFAC's trials")
    parser.add_argument("--workers", type=positive_int, default=None)
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    station = args.fidelity == "station"
    args.methods = args.methods or (["admittance_tuned"] if station else list(TUNED_METHODS))
    if station and (args.presets or args.family):
        parser.error("--presets/--family: the reduced model's robots (not with --fidelity station)")
    if station and "cfdl_mfac_tuned" in args.methods:
        parser.error("--methods: on the station only admittance_tuned is tuned")
    return args


def _tune(cell: Cell) -> tuple[Cell, object]:
    if cell.robot == STATION_ROBOT:
        return cell, tune_admittance(station_admittance_cost(cell.task, cell.dt), **STATION_BUDGET)
    if cell.method == "admittance_tuned":
        return cell, tune_admittance(reduced_admittance_cost(cell.task, cell.dt))
    u = tuned_baseline(cell.task, "admittance_tuned", cell.dt).u
    return cell, tune_cfdl(cell.task, cell.dt, u, cell.iterations)


def _save(cell: Cell, values: object, command: str) -> None:
    path = baselines_path(cell.task)
    baselines = load_baselines(path)
    if command not in baselines.commands:
        baselines.commands.append(command)
    table = getattr(baselines, cell.method).setdefault(period_key(cell.dt), {})
    table[cell.robot] = values
    save_baselines(path, baselines)


def _run(cells: list[Cell], workers: int, command: str, quiet: bool) -> None:
    bar = tqdm(total=len(cells), unit="entry", disable=quiet, desc="tuning")
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(workers, mp_context=context) as pool:
        for future in as_completed([pool.submit(_tune, cell) for cell in cells]):
            cell, values = future.result()
            _save(cell, values, command)  # only this process writes the files
            bar.update(1)
            bar.write(f"{cell.task.name} {cell.robot} Δt={cell.dt:g} {cell.method}:"
                      f" cost {values.cost:.4g} ({values.evaluations} evaluations)")  # fmt: skip
    bar.close()


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    station = args.fidelity == "station"
    family = load_family(args.family) if args.family else None
    if family is not None and family.overrides:
        raise TaskError(f"{family.source}: a station family; the station is tuned on its nominal"
                        " scenario (--fidelity station)")  # fmt: skip
    robots = args.presets or (family.robots if family else [None])
    tasks = [load_task(t, p, family) for t in args.tasks for p in robots]
    for task in tasks:
        for dt in args.control_period:
            trial_ticks(task.duration_s, dt, f"--control-period ({task.name})")
            if note := rounding_note(task.name, task.duration_s, dt):
                sys.stderr.write(f"{PROG}: note: {note}\n")
    cells = {
        m: [Cell(t, dt, m, args.iterations, STATION_ROBOT if station else t.preset_name)
            for t in tasks for dt in args.control_period
            if m == "admittance_tuned" or t.base_preset == t.preset_name]
        for m in args.methods
    }  # fmt: skip
    for cell in cells.get("cfdl_mfac_tuned", []):
        if "admittance_tuned" not in args.methods:
            tuned_baseline(cell.task, "admittance_tuned", cell.dt)  # refused now if missing
    cores = os.cpu_count() or 1
    command = shlex.join(["python", "-m", f"apps.{PROG}", *(argv or sys.argv[1:])])
    start = time.perf_counter()
    for method in args.methods:  # the admittance first: CFDL-MFAC learns from it
        if cells[method]:
            workers = min(args.workers or cores, cores, len(cells[method]))
            _run(cells[method], workers, command, args.quiet)
    print(f"tuned {sum(len(c) for c in cells.values())} entries in"
          f" {time.perf_counter() - start:.0f} s")  # fmt: skip
    return 0


if __name__ == "__main__":
    run_main(PROG, lambda: main(sys.argv[1:]))
