"""Record a task's reference on the simulated station: a slow position-controlled stroke.

    python -m apps.record_reference --scenario station/scenarios/<task>.yaml --out FILE \
        [--slowdown S] [--cutoff HZ] [--override YAML]

Plays the task's stroke S times slower in position control through the switch, records the
measured position and force along the task axis, low-passes both with zero phase (filtfilt) and
writes them on the stroke's own time base in the task-file format (t_s,v,x,f). The shipped
station references were written with (models/tasks/station/README.md):

    for t in press_auto_reset twist_gear_knob press_estop reset_estop; do
      python -m apps.record_reference --scenario station/scenarios/$t.yaml \
          --out models/tasks/station/${t}_reference.csv --slowdown 4
    done
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from apps.cli import Parser, positive_float, run_main
from station.episode_recording import record_reference
from station.scenario import load_scenario
from station.station_rig import save_reference_csv

PROG = "record_reference"


def parse_args(argv: list[str] | None = None):
    parser = Parser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", required=True, help="scenario file (or task name)")
    parser.add_argument("--out", type=Path, required=True, help="reference CSV to write")
    parser.add_argument("--slowdown", type=positive_float, default=4.0, help=">= 1 (default 4)")
    parser.add_argument(
        "--cutoff", type=positive_float, default=8.0, help="low-pass corner in Hz (default 8)"
    )
    parser.add_argument("--override", default="", help='YAML, e.g. "{switch_preset: datasheet}"')
    args = parser.parse_args(argv)
    if args.slowdown < 1.0:
        parser.error(f"--slowdown: got {args.slowdown}, accepted a number >= 1")
    if not args.out.parent.is_dir():
        parser.error(f"--out: directory {args.out.parent} does not exist")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    scenario = load_scenario(args.scenario, args.override)
    limit = 0.5 * args.slowdown / scenario.control_period_s
    if args.cutoff >= limit:
        Parser(prog=PROG).error(f"--cutoff: got {args.cutoff}, accepted (0, {limit:g}) Hz")
    start = time.perf_counter()
    table = record_reference(scenario, args.slowdown, args.cutoff)
    save_reference_csv(table, str(args.out))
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
