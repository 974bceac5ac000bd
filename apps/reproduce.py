"""Reproduce (and extend) the paper's Table II: every task x every method, K iterations each.

    python -m apps.reproduce --fidelity reduced|station --iterations 750 --out DIR \
        [--tasks TASK|FILE ...] [--methods ...] [--control-period 0.05|0.008] \
        [--preset paper | --presets A B ... | --family reduced] \
        [--override YAML] [--references DIR] [--workers N] [--overwrite]

Writes DIR/table.md, DIR/table.csv, DIR/<task>.png, DIR/summary.json (schema in
docs/reproduce.md; with the versions used) and DIR/metrics/<task>__<method>.csv (RMSE per
iteration). A task is a shipped name or a task file's path. --presets (reduced only) runs every
method on each named robot (a preset of the task files, or a member of --family, default the
shipped `reduced` family); --family alone runs all its members (with --fidelity station, a
station family's scenario overrides, e.g. `--family station`). Each robot's table then goes to
DIR/<robot>/ and DIR/robustness.md (.csv) compares the methods over them
(station/robustness.py). The tuned baselines (admittance_tuned, cfdl_mfac_tuned) run with their
values tuned on each robot (apps.tune_baselines; a robot they were not tuned on is refused
before anything runs). --fidelity station runs the full MultibodyPlant station
(station/scenarios/<task>.yaml, the references of models/tasks/station/) and adds every
iteration's switch events to summary.json; --override (station only) is a YAML string applied to
every task's scenario, and --references DIR (station only) takes the references
DIR/<task>_reference.csv instead (record them for the overridden scenarios with
apps.record_reference: a reference recorded for another scenario is refused; a station family's
member may name its own, station/families.py); --preset (reduced
only) selects the reduced model's error sources. --hardware (station only) runs every job on the
scenarios' UR5 (`hardware_interface`), one after the other; a job that faults stops there (its
arm stays stopped) and the reproduction ends with exit status 3 after writing what it has. A DIR
that is not empty is refused; --overwrite clears it first (only a run's directory: one holding a
summary.json, robustness.json, table.md or checkpoint.pkl). The control period must divide each
task's trial into 10 to 5000 ticks; --workers is capped at the jobs and the cores. """

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from apps.cli import (
    FAULT_EXIT,
    INTERRUPTED_EXIT,
    Parser,
    check_out_is_free,
    clear_out,
    positive_float,
    positive_int,
    require_writable_dir,
    run_main,
)
from station.baselines import STATION_ROBOT, tuned_baseline
from station.experiment import (
    REDUCED,
    SIMULATED,
    STATION,
    Job,
    check_hardware_jobs,
    resolve_scenario,
    run_grid,
    station_job,
)
from station.families import Family, load_family
from station.metrics import json_safe
from station.report import (
    append_switch_events,
    by_task,
    plot_task,
    summarise,
    write_metrics_csv,
    write_tables,
)
from station.robustness import robustness_rows, write_robustness
from station.score_bound import level_bound
from station.tasks import Task, TaskError, load_task, rounding_note, task_names, trial_ticks
from systems.learners.registry import ALL_METHODS, METHODS, TUNED_METHODS

PROG = "reproduce"


def parse_args(argv: list[str] | None = None):
    parser = Parser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--fidelity", choices=SIMULATED, default=REDUCED)
    parser.add_argument("--iterations", type=positive_int, default=750)
    parser.add_argument("--out", type=Path, required=True, help="run directory to write")
    parser.add_argument("--tasks", nargs="+", default=task_names(), metavar="TASK")
    parser.add_argument("--methods", nargs="+", default=None, metavar="METHOD")
    parser.add_argument(
        "--control-period", type=positive_float, default=0.008, help="Δt in s (0.008 or 0.05)"
    )
    robots = parser.add_mutually_exclusive_group()
    robots.add_argument("--preset", default=None, help="error-source preset (default: paper)")
    robots.add_argument("--presets", nargs="+", default=None, metavar="NAME",
                        help="reduced only: a robustness run over these robots")  # fmt: skip
    parser.add_argument("--family", default=None, help="a family name or file (all its robots)")
    parser.add_argument("--override", default="", help="YAML for the station scenarios")
    parser.add_argument(
        "--references", type=Path, default=None, metavar="DIR",
        help="station only: DIR/<task>_reference.csv instead of models/tasks/station/",
    )  # fmt: skip
    parser.add_argument(
        "--hardware", action="store_true", help="station only: on the scenarios' UR5, in turn"
    )
    parser.add_argument("--workers", type=positive_int, default=None)
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument(
        "--overwrite", action="store_true", help="clear a run already in --out (else refused)"
    )
    args = parser.parse_args(argv)
    # On the station only the admittance is tuned (apps.tune_baselines --fidelity station).
    accepted = ALL_METHODS if args.fidelity == REDUCED else [*METHODS, "admittance_tuned"]
    args.methods = args.methods or accepted
    unknown = [m for m in args.methods if m not in accepted]
    if unknown:
        parser.error(f"--methods: unknown {', '.join(unknown)}; accepted: {', '.join(accepted)}")
    if args.presets and args.fidelity != REDUCED:
        parser.error("--presets: only with --fidelity reduced (the reduced robots)")
    if args.family and args.override:
        parser.error("--override: not with --family (its members are the overrides)")
    if args.override and args.fidelity != STATION:
        parser.error("--override: only with --fidelity station (scenario fields)")
    if args.references is not None and args.fidelity != STATION:
        parser.error("--references: only with --fidelity station")
    if args.references is not None and not args.references.is_dir():
        parser.error(f"--references: {args.references} is not a directory")
    if args.hardware and args.fidelity != STATION:
        parser.error("--hardware: only with --fidelity station (the reduced model is a model)")
    check_out_is_free(parser, "--out", args.out, args.overwrite)
    require_writable_dir(parser, "--out", args.out)
    return args


def _jobs(args, tasks: list[Task], family: Family | None) -> list[Job]:
    """Every (task, method); on the station each task once per member of a station family
    (the member's name as the job's robot), its scenario resolved and its reference checked
    once here (TaskError before any worker starts)."""
    if args.fidelity == REDUCED:
        return [Job(task.name, method, args.iterations, args.control_period, task.preset_name,
                    REDUCED, resolved=task)
                for task in tasks for method in args.methods]  # fmt: skip
    jobs = []
    for task in tasks:
        for robot, overrides in (family.overrides if family else {"": args.override}).items():
            scenario, source = resolve_scenario(
                task.name, overrides, task.name, args.control_period, hardware=args.hardware
            )
            # --references DIR, else the member's own (the family's scenario_references), else
            # the shipped ones.
            directory = args.references or (family.references.get(robot) if family else None)
            reference = str(directory / f"{task.name}_reference.csv") if directory else ""
            jobs += [station_job(scenario, source, method, args.iterations,
                                 robot or task.preset_name, reference)
                     for method in args.methods]  # fmt: skip
    return jobs


def _write_report(
    results, tasks: dict[str, Task], args, wall: float, out: Path, jobs: dict
) -> dict:
    """One robot's table, summary, metrics and figures in `out`; its summary. jobs: how many
    of the reproduction's jobs finished (a Ctrl-C or a fault leaves it partial)."""
    out.mkdir(parents=True, exist_ok=True)
    summary = summarise(results, args.fidelity, args.iterations, args.control_period)
    summary["wall_time_s"] = wall
    summary["jobs"] = jobs
    text = json.dumps(json_safe(summary), indent=1, allow_nan=False)
    (out / "summary.json").write_text(text)
    write_tables(summary, tasks, out)
    append_switch_events(summary, out)
    (out / "metrics").mkdir(exist_ok=True)
    for run in results:
        write_metrics_csv(run, [], out / "metrics" / f"{run.task}__{run.method}.csv")
    for task, runs in by_task(results).items():
        plot_task(tasks[task], runs, out / f"{task}.png")
    return summary


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    family = load_family(args.family or "reduced") if args.presets or args.family else None
    if family is not None and bool(family.overrides) != (args.fidelity == STATION):
        kind = "station" if family.overrides else "reduced"
        raise TaskError(f"{family.source}: a {kind} family, not for --fidelity {args.fidelity}")
    robots = args.presets or (family.robots if family else [args.preset])
    reduced_robots = robots if args.fidelity == REDUCED else [args.preset]
    loaded = [load_task(name, robot, family) for robot in reduced_robots for name in args.tasks]
    if args.fidelity == REDUCED:  # the station's trial is its reference's, checked below
        for task in loaded:
            trial_ticks(task.duration_s, args.control_period, f"--control-period ({task.name})")
            if note := rounding_note(task.name, task.duration_s, args.control_period):
                sys.stderr.write(f"{PROG}: note: {note}\n")
    jobs = _jobs(args, loaded, family)
    for job in jobs:
        if job.method in TUNED_METHODS:  # looked up once; refused now, with the tuning command
            robot = STATION_ROBOT if args.fidelity == STATION else None
            job.tuned = tuned_baseline(
                job.resolved or load_task(job.task), job.method, job.control_period_s, robot
            )
    check_hardware_jobs(jobs)  # every refusal before --overwrite clears anything
    clear_out(args.out, args.overwrite)
    start = time.perf_counter()
    results = run_grid(jobs, workers=args.workers, show_progress=not args.quiet)
    wall = time.perf_counter() - start
    done = {"finished": len(results), "total": len(jobs), "partial": len(results) < len(jobs)}
    if family is None:
        tasks = {task.name: task for task in loaded}
        _write_report(results, tasks, args, wall, args.out, done)
        print((args.out / "table.md").read_text())
    else:
        summaries = {}
        for robot in robots:
            tasks = {
                t.name: t for t in loaded if t.preset_name == robot or args.fidelity == STATION
            }
            mine = [r for r in results if r.preset == robot]
            if mine:
                summaries[robot] = _write_report(mine, tasks, args, wall, args.out / robot, done)
                if args.fidelity == REDUCED:  # what any controller can reach on this robot
                    bound = level_bound(list(tasks.values()), args.control_period)
                    summaries[robot]["paper_level_bound"] = bound
        write_robustness(robustness_rows(summaries), summaries, args, args.out)
        print((args.out / "robustness.md").read_text())
    print(f"wrote {args.out}/ (tables, summary.json, figures) in {wall:.1f} s")
    stopped = [r for r in results if r.stopped_on_fault]
    if stopped:
        run = stopped[0]
        k = run.aborted[-1]
        sys.stderr.write(
            f"{PROG}: stopped: {run.task} / {run.method}, iteration {k + 1}: {run.faults[k]};"
            f" {len(jobs) - len(results)} jobs not run\n"
        )
        return FAULT_EXIT
    if len(results) < len(jobs):  # a Ctrl-C: run_grid kept the jobs finished before it
        sys.stderr.write(
            f"{PROG}: interrupted: {len(results)} of {len(jobs)} jobs finished and written,"
            " the rest not run\n"
        )
        return INTERRUPTED_EXIT
    return 0


if __name__ == "__main__":
    run_main(PROG, lambda: main(sys.argv[1:]))
