"""Run N learning iterations of one method on the simulated station (or the UR5), with replays.

    python -m apps.run_task --scenario station/scenarios/<task>.yaml [--method <m>] \
        --iterations N --out DIR [--meshcat] [--graphviz] [--override YAML] [--quiet] \
        [--hardware] [--overwrite] [--reference FILE]
    python -m apps.run_task --resume DIR --iterations N     # go on to N iterations in all

--method defaults to the scenario's `learner` field. Writes DIR/scenario.yaml, summary.json
(with the switch events of every iteration), metrics.csv, learning_curve.png, tracking.png,
replay_first.html and replay_last.html (open them in a browser), checkpoint.pkl/.json after
every iteration (station/checkpoint.py), and with --graphviz diagram.dot and diagram.svg
(station/task_run.py). --meshcat (or the scenario's `visualization: {enable_meshcat_creation:
true}`) starts a live Meshcat (its URL is printed) showing the robot, the switch box, the contact
forces, the current iteration and the last RMSE.

The run tracks the task's station reference (models/tasks/station/<task>_reference.csv, copied
into DIR), or --reference FILE. A reference is recorded for one scenario (apps.record_reference
writes it beside the CSV): a run whose scenario plays another stroke or another switch (e.g.
--override "{switch_preset: datasheet}" on an e-stop task) is refused with the command that
records a fitting one.

--hardware (= the scenario's `hardware: true`) runs the same controllers on the UR5 of the
scenario's `hardware_interface` (a dry run: start `python -m apps.emulate_ur --scenario FILE`
first). A fault stops the arm and ends the run: the faulted iteration is not learned from, the
learner's state from before it stays in DIR/checkpoint.pkl, its signals go to
DIR/aborted_<k>.npz, DIR/stop.json records what each call of the stop sequence did (each is
bounded: the stop ends within 2 s of the fault), the message is printed and the exit status is 3.
On the robot the run goes on in a child process (apps/supervisor.py): if ur_rtde kills it, the
supervisor records the cause in DIR/client_fault.json, beside the checkpoint written before each
iteration, and exits 3 too.
"""

from __future__ import annotations

import sys
from pathlib import Path

from apps.cli import FAULT_EXIT, Parser, positive_int, require_writable_dir, run_main
from apps.supervisor import is_supervised, supervise
from station.checkpoint import CHECKPOINT
from station.task_run import TaskRunSettings, prepare_run, rmse_table, run_task
from systems.learners.registry import METHODS

PROG = "run_task"


def parse_args(argv: list[str] | None = None):
    parser = Parser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", help="scenario file (or task name)")
    methods = ", ".join(METHODS)
    parser.add_argument(
        "--method", default=None, help=f"one of {methods} (default: the scenario's learner)"
    )
    parser.add_argument("--iterations", type=positive_int, default=5)
    parser.add_argument("--out", type=Path, help="run directory to write")
    parser.add_argument("--meshcat", action="store_true", help="live Meshcat view")
    parser.add_argument("--graphviz", action="store_true", help="write the Diagram (dot/SVG)")
    parser.add_argument("--override", default="", help='YAML, e.g. "{switch_preset: datasheet}"')
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument("--hardware", action="store_true", help="run on the scenario's UR5")
    parser.add_argument("--resume", type=Path, metavar="DIR", help="continue the run in DIR")
    parser.add_argument(
        "--overwrite", action="store_true", help="replace a run already in --out (else refused)"
    )
    parser.add_argument(
        "--reference", type=Path, default=None, metavar="FILE",
        help="station reference CSV (default: the task's, models/tasks/station/)",
    )  # fmt: skip
    args = parser.parse_args(argv)
    if args.resume is not None:
        clashes = [flag for flag, given in (("--scenario", args.scenario), ("--out", args.out),
                   ("--method", args.method), ("--override", args.override),
                   ("--reference", args.reference)) if given]  # fmt: skip
        if clashes:
            parser.error(f"--resume: takes the run's own settings; drop {', '.join(clashes)}")
        if not (args.resume / CHECKPOINT).is_file():
            parser.error(f"--resume: {args.resume} is not a run directory (no {CHECKPOINT})")
        args.out = args.resume
    elif args.scenario is None or args.out is None:
        parser.error("--scenario and --out are required (or --resume DIR)")
    elif (args.out / CHECKPOINT).exists() and not args.overwrite:
        parser.error(
            f"--out: {args.out} holds a run already; --resume {args.out} continues it,"
            " --overwrite replaces it"
        )
    if args.reference is not None and not args.reference.is_file():
        parser.error(f"--reference: {args.reference} is not a file")
    if args.method is not None and args.method not in METHODS:
        parser.error(f"--method: unknown {args.method!r}; accepted: {', '.join(METHODS)}")
    require_writable_dir(parser, "--out", args.out)
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    settings = TaskRunSettings(
        scenario=args.scenario,
        method=args.method or "",
        iterations=args.iterations,
        out=args.out,
        overrides=args.override,
        graphviz=args.graphviz,
        show_progress=not args.quiet,
        hardware=args.hardware,
        resume=args.resume is not None,
        reference=str(args.reference) if args.reference else "",
    )
    prepared = prepare_run(settings)  # every refusal here, in this process
    if prepared.scenario.hardware and not is_supervised():
        # On the robot the run goes on in a child, so that even its death is recorded.
        argv = sys.argv[1:] if argv is None else argv
        return supervise([sys.executable, "-m", "apps.run_task", *argv], args.out, PROG)
    meshcat = None
    if args.meshcat or prepared.scenario.visualization.enable_meshcat_creation:
        from pydrake.geometry import StartMeshcat

        meshcat = StartMeshcat()
        print(f"Meshcat: {meshcat.web_url()}", flush=True)
    outcome = run_task(prepared, meshcat)
    print(rmse_table(outcome))
    for note in outcome.notes:
        print(note)
    print(f"replays: {outcome.files['replay_first']} {outcome.files['replay_last']}")
    print(f"wrote {args.out}/ in {outcome.summary['wall_time_s']:.1f} s")
    result = outcome.result
    if result.stopped_on_fault:
        k = result.aborted[-1]
        sys.stderr.write(
            f"{PROG}: stopped at iteration {k + 1}: {result.faults[k]}; not learned from it,"
            f" the learner state from before it is in {args.out}/checkpoint.pkl (resume with"
            f" --resume {args.out} once the robot is cleared)\n"
        )
        return FAULT_EXIT
    if meshcat is not None and sys.stdin.isatty():
        input(f"Meshcat still serving at {meshcat.web_url()} (last episode's replay); Enter quits")
    return 0


if __name__ == "__main__":
    run_main(PROG, lambda: main(sys.argv[1:]))
