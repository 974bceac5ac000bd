"""Record a task's reference by demonstration in position control, on the station or the UR5.

    python -m apps.record_reference --scenario station/scenarios/<task>.yaml --out FILE \
        [--slowdown S] [--repeats N] [--cutoff HZ] [--override YAML] [--hardware] [--overwrite]

Plays the task's stroke in pure position control through the switch — at the task's own timing
by default (--slowdown 1: a demonstration at the operating speed, as the paper's are, so the
recorded position and force are a pair the station really produces at that speed, contact
onsets and the switches' dynamics included) — N times with independent sensor noise, averages
the measured position and force along the task axis, low-passes them with zero phase (filtfilt,
by default at the F/T sensor's own low-pass corner) and writes them on the stroke's own time
base in the task-file format (t_s,v,x,f) (station_rig.demonstration_reference), and beside it
FILE's `<name>.scenario.yaml`: the resolved scenario it was recorded with, which run_task and
reproduce check a run's scenario against (station/reference_recording.py). A demonstration
that does not operate its switch (station_rig.OPERATIONS) is an error and nothing is written.
The shipped station references (models/tasks/station/README.md) were written with exactly:

    for t in press_auto_reset twist_gear_knob press_estop reset_estop; do
      python -m apps.record_reference --scenario station/scenarios/$t.yaml \
          --out models/tasks/station/${t}_reference.csv --slowdown 1 --repeats 16 --overwrite
    done

(the cutoff defaulting to the scenarios' ft_sensor.lowpass_cutoff_hz, 40 Hz). Earlier ones were
a single stroke played 4x slower (--slowdown 4 --repeats 1 --cutoff 8): at the operating speed
its force no longer matched its position, and the 8 Hz filter smeared the contact onsets, which
capped the force tracking any learner could reach on the station.

--hardware plays the same stroke on the scenario's UR5 (hardware_interface; a dry run against
`python -m apps.emulate_ur --scenario FILE`), as the paper recorded its references on the
real switches: before each stroke the arm homes to the start pose and the sensor is tared
there, the safety supervisor watches as in every trial, and the run's `run_task --hardware`
then tracks the real switch's own force curve rather than the simulated one
(station/experiment.py, record_demonstration). The robot shows no switch state,
so each stroke's peak force and depth are printed instead of the station's check that the
switch operated. A fault stops the arm, writes nothing and exits with code 3.
"""

from __future__ import annotations

import dataclasses
import shlex
import sys
import time
from pathlib import Path

import numpy as np

from apps.cli import (
    FAULT_EXIT,
    Parser,
    positive_float,
    require_writable_dir,
    run_main,
    scenario_source,
)
from station.experiment import record_demonstration
from station.hardware.config import HardwareDemonstrationFault
from station.reference_recording import write_recording
from station.scenario import load_scenario, validate_scenario
from station.station_rig import DemonstrationError, save_reference_csv
from station.tasks import TaskError

PROG = "record_reference"


def parse_args(argv: list[str] | None = None):
    parser = Parser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", required=True, help="scenario file (or task name)")
    parser.add_argument("--out", type=Path, required=True, help="reference CSV to write")
    parser.add_argument(
        "--slowdown", type=positive_float, default=1.0, help=">= 1 (default 1: operating speed)"
    )
    parser.add_argument(
        "--repeats", type=int, default=16, help="demonstrations averaged (default 16)"
    )
    parser.add_argument(
        "--cutoff",
        type=positive_float,
        default=None,
        help="low-pass corner in Hz (default: the scenario's F/T sensor low-pass)",
    )
    parser.add_argument("--override", default="", help='YAML, e.g. "{switch_preset: datasheet}"')
    parser.add_argument(
        "--hardware", action="store_true", help="demonstrate on the scenario's UR5 instead"
    )
    parser.add_argument(
        "--overwrite", action="store_true", help="replace --out if it exists (else refused)"
    )
    args = parser.parse_args(argv)
    if args.slowdown < 1.0:
        parser.error(f"--slowdown: got {args.slowdown}, accepted a number >= 1")
    if args.repeats < 1:
        parser.error(f"--repeats: got {args.repeats}, accepted an integer >= 1")
    if args.out.is_dir():
        parser.error(f"--out: {args.out} is a directory; accepted: the path of a CSV file")
    if args.out.exists() and not args.overwrite:
        parser.error(f"--out: {args.out} exists; --overwrite replaces it (and its recording)")
    if not args.out.parent.is_dir():
        parser.error(f"--out: directory {args.out.parent} does not exist")
    require_writable_dir(parser, "--out", args.out.parent)
    return args


def _reporter(repeats: int):
    """Prints each robot demonstration's peak force and depth (the robot shows no switch state)."""

    def report(i: int, measured: np.ndarray) -> None:
        f, x = measured[:, 2], measured[:, 1]
        print(f"demonstration {i + 1}/{repeats}: peak |f| {np.abs(f).max():.4g},"
              f" x in [{x.min():.4g}, {x.max():.4g}]", flush=True)  # fmt: skip

    return report


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    scenario = load_scenario(args.scenario, args.override)
    where = scenario_source(args.scenario, args.override)
    if args.hardware:
        # Checked as a hardware run checks it (the robot_ip rule, rate against period).
        scenario = validate_scenario(dataclasses.replace(scenario, hardware=True), where)
    limit = 0.5 * args.slowdown / scenario.control_period_s
    cutoff = args.cutoff or scenario.ft_sensor.lowpass_cutoff_hz or 8.0
    if cutoff >= limit:
        Parser(prog=PROG).error(f"--cutoff: got {cutoff}, accepted (0, {limit:g}) Hz")
    start = time.perf_counter()
    try:
        table = record_demonstration(
            scenario, args.slowdown, cutoff, args.repeats, _reporter(args.repeats)
        )
    except DemonstrationError as error:
        raise TaskError(f"{where}: {error}; nothing written") from None
    except HardwareDemonstrationFault as fault:
        sys.stderr.write(f"{PROG}: stopped: {fault}; nothing written\n")
        return FAULT_EXIT
    save_reference_csv(table, str(args.out))
    given = sys.argv[1:] if argv is None else argv
    command = shlex.join(["python", "-m", f"apps.{PROG}", *given])
    write_recording(args.out, scenario, command)
    wall = time.perf_counter() - start
    f = table[:, 3]
    print(
        f"wrote {args.out}: {scenario.task}, {len(table)} rows over {table[-1, 0]:g} s,"
        f" x in [{table[:, 2].min():.4g}, {table[:, 2].max():.4g}],"
        f" f in [{f.min():.4g}, {f.max():.4g}] (peak |f| {np.abs(f).max():.4g}) in {wall:.1f} s"
    )
    return 0


if __name__ == "__main__":
    run_main(PROG, lambda: main(sys.argv[1:]))
