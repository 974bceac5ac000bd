"""How well can any controller do on a reduced robot: the bound its environment and its force
sensor set on the paper's mean improvement vs Table I (station/score_bound.py).

    python -m apps.score_bound [--tasks TASK|FILE ...] [--presets NAME ... | --family reduced] \
        [--control-period 0.008 ...] [--trials 5]

Prints a Markdown table, one row per robot and control period: the bound per task (its mean over
the first --trials trials), their mean, the best trial's (the trials differ by their noise and,
on a robot whose stiffness varies, by their environment), and whether the paper's level (its
mean improvement vs Table I) is within reach of any controller in one of those trials. Table I
runs a few trials per task and robot for the metric's weights.
"""

from __future__ import annotations

import numpy as np

from apps.cli import Parser, positive_float, positive_int, run_main
from station.families import load_family
from station.metrics import PAPER_VS_ADMITTANCE
from station.score_bound import LEVEL_TRIALS, robot_bounds
from station.tasks import TaskError, load_task, task_names, trial_ticks

PROG = "score_bound"


def parse_args(argv: list[str] | None = None):
    parser = Parser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=task_names(), metavar="TASK")
    parser.add_argument(
        "--control-period", nargs="+", type=positive_float, default=[0.008], metavar="S"
    )
    robots = parser.add_mutually_exclusive_group()
    robots.add_argument("--presets", nargs="+", default=None, metavar="NAME")
    robots.add_argument("--family", default=None, help="a reduced family's name or file")
    parser.add_argument("--trials", type=positive_int, default=LEVEL_TRIALS)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    family = load_family(args.family) if args.family else None
    if family is not None and family.overrides:
        raise TaskError(f"{family.source}: a station family; the bound is the reduced model's"
                        " (its environment's force law)")  # fmt: skip
    robots = args.presets or (family.robots if family else [None])
    # Every file and period checked before the first row: a mistake costs no run.
    rigs = [[load_task(name, robot, family) for name in args.tasks] for robot in robots]
    for task in (task for tasks in rigs for task in tasks):
        for dt in args.control_period:
            trial_ticks(task.duration_s, dt, f"--control-period ({task.name})")
    print(f"| robot | Δt (s) | {' | '.join(args.tasks)} | mean | best trial | the paper's level"
          f" ({PAPER_VS_ADMITTANCE:.2%}) in {args.trials} trials |")  # fmt: skip
    print("|---" * (len(args.tasks) + 5) + "|")
    for tasks in rigs:
        for dt in args.control_period:
            bounds = robot_bounds(tasks, dt, args.trials)
            per_trial = bounds.mean(axis=1)
            best = int(np.argmax(per_trial))
            reach = "within reach" if per_trial[best] >= PAPER_VS_ADMITTANCE else "out of reach"
            cells = " | ".join(f"{b:.2%}" for b in bounds.mean(axis=0))
            print(f"| {tasks[0].preset_name} | {dt:g} | {cells} | {per_trial.mean():.2%} |"
                  f" {per_trial[best]:.2%} (trial {best + 1}) | {reach} |", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    run_main(PROG, main)
