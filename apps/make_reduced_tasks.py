r"""Makes reduced-model tasks: a new task from a force-position profile, or the shipped tasks' data.

    python -m apps.make_reduced_tasks --profile PROFILE.csv --name NAME --out DIR \
        --axis translation|rotation --stroke T0,X0 T1,X1 ... [--duration S] \
        [--initial-mbk M B K] [--control-period S] [--overwrite]
    python -m apps.make_reduced_tasks --shipped --out DIR [--overwrite]

--profile writes a new task: DIR/NAME.yaml (a task file for station.tasks.load_task),
DIR/NAME_reference.csv and DIR/NAME_profile.csv. PROFILE.csv has the header `position,force`,
strictly increasing positions and the environment's resistance F(x) (> 0 resists the motion,
< 0 assists it, as a detent past its peak does). The reference is a demonstration along the
stroke: way-points (time s, position) from time 0, joined by minimum-jerk segments, within the
profile's positions. Defaults: duration = the last way-point's time, control period 0.008 s,
initial m b k = 1 10 1000 (translation, m and N) or 0.1 0.1 0.1 (rotation, rad and N*m), and the
presets `paper` (the default: lag 0.05 s, force noise 0.1 % of the peak, initial offset -2e-5 m
or -2e-3 rad, stiffness mismatch 0.2 %) and `ideal` (no error sources), as the shipped tasks have.

--shipped writes the profile and reference CSVs of the four shipped tasks (the paper's; their
YAML files are written by hand) into DIR; `--shipped --out models/tasks --overwrite` rewrites
the shipped ones. The profiles follow ../shared/design/PHYSICAL_DATA.md (the "paper" magnitudes:
button ≈ 1585 N/m with a tactile dip, knob over-centre detent τ_pk ≈ 0.2 N·m with end stops,
e-stop ≈ 1831 N/m with a latch bump, reset ≈ 0.09 N·m/rad).

A demonstration is what a slow recorded stroke through the switch gives: the stroke sampled at
1 kHz, the force the switch gives back along it (f = -F(x), the reaction on the tool) with seeded
sensor noise, both filtered zero-phase (scipy.signal.filtfilt) as the paper filters its recorded
curves. Without --overwrite an output file that exists already is refused; every file is written
to a temporary file in DIR and then renamed over its name. A bad argument or input file is one
line naming it and what is accepted, exit code 2, and nothing is written.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from apps.cli import USAGE_ERROR, Parser, positive_float, require_writable_dir, run_main
from station.files import write_synced
from station.tasks import TaskError, load_csv_table
from systems.filters import zero_phase_lowpass

PROG = "make_reduced_tasks"
RATE_HZ = 1000.0

# (position, resistance) points; resistance < 0 means the switch assists the motion.
MM = 1e-3
PROFILES = {
    "press_auto_reset": [
        (-1.0 * MM, 0.0),
        (0.0, 0.0),
        (0.5 * MM, 0.85),
        (1.0 * MM, 1.65),
        (1.5 * MM, 2.4),
        (2.0 * MM, 3.1),
        (2.4 * MM, 3.7),
        (2.6 * MM, 3.45),
        (2.8 * MM, 3.9),
        (3.2 * MM, 4.6),
        (3.6 * MM, 5.3),
        (4.3 * MM, 6.5),
        (4.5 * MM, 30.0),
    ],
    "press_estop": [
        (-1.0 * MM, 0.0),
        (0.0, 0.0),
        (1.0 * MM, 1.7),
        (2.0 * MM, 3.5),
        (3.0 * MM, 5.4),
        (3.5 * MM, 6.5),
        (3.7 * MM, 7.6),
        (3.9 * MM, 6.6),
        (4.2 * MM, 7.2),
        (4.5 * MM, 25.0),
    ],
    "reset_estop": [
        (-0.1, 0.0),
        (0.0, 0.0),
        (0.2, 0.018),
        (0.4, 0.036),
        (0.55, 0.05),
        (0.61, 0.055),
        (0.7, 0.3),
    ],
}
KNOB_PEAK_NM = 0.2
STOP_STIFFNESS_NM_PER_RAD = 5.0

# Stroke of each demonstration: (time_s, position) way-points joined by minimum-jerk segments.
STROKES = {
    "press_auto_reset": [
        (0.0, 0.0),
        (0.2, 0.0),
        (0.9, 3.2 * MM),
        (1.2, 3.2 * MM),
        (1.9, 0.0),
        (2.0, 0.0),
    ],
    "twist_gear_knob": [(0.0, 0.0), (0.2, 0.0), (1.7, np.pi / 2), (3.0, np.pi / 2)],
    "press_estop": [
        (0.0, 0.0),
        (0.2, 0.0),
        (1.0, 4.0 * MM),
        (1.3, 4.0 * MM),
        (1.9, 0.0),
        (2.0, 0.0),
    ],
    "reset_estop": [(0.0, 0.0), (0.2, 0.0), (1.2, 0.61), (1.5, 0.61), (2.3, 0.0), (2.5, 0.0)],
}


Waypoints = list[tuple[float, float]]

# A new task's defaults, by axis kind: units, initial m b k, and the paper preset's initial offset.
UNITS = {"translation": ("m", "N"), "rotation": ("rad", "N*m")}
DEFAULT_MBK = {"translation": (1.0, 10.0, 1000.0), "rotation": (0.1, 0.1, 0.1)}
INITIAL_OFFSET = {"translation": -2.0e-5, "rotation": -2.0e-3}
DEFAULT_CONTROL_PERIOD_S = 0.008
NEW_DEMONSTRATION_SEED = 0  # the recorded force noise of a new task's demonstration
NEW_PLANT_NOISE_SEED = 11  # its presets' noise_seed (the reduced plant's force noise)
#: The demonstration's zero-phase filters need more than 9 samples: a stroke of >= 10 ms.
MIN_STROKE_S = 0.01
NAME_PATTERN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def knob_profile() -> list[tuple[float, float]]:
    """Over-centre detent τ = τ_pk sin(4θ) between the end stops at 0 and 90°."""
    theta = np.linspace(0.0, np.pi / 2, 46)
    points = [(-0.05, -0.05 * STOP_STIFFNESS_NM_PER_RAD)]
    points += [(float(t), float(KNOB_PEAK_NM * np.sin(4.0 * t))) for t in theta]
    points.append((np.pi / 2 + 0.05, 0.05 * STOP_STIFFNESS_NM_PER_RAD))
    return points


def minimum_jerk(t: np.ndarray, waypoints: Waypoints) -> np.ndarray:
    """The stroke at times t (none before the first way-point); after the last it holds there."""
    x = np.full_like(t, waypoints[-1][1])
    for (t0, x0), (t1, x1) in zip(waypoints[:-1], waypoints[1:], strict=True):
        inside = (t >= t0) & (t <= t1)
        s = (t[inside] - t0) / (t1 - t0)
        x[inside] = x0 + (x1 - x0) * (10 * s**3 - 15 * s**4 + 6 * s**5)
    return x


def demonstration(waypoints: Waypoints, profile: np.ndarray, seed: int) -> np.ndarray:
    """(t, v, x, f) of a demonstration through the switch, as a slow recorded stroke would give.

    The stroke runs from time 0 to the last way-point's time, sampled at RATE_HZ. The position is
    filtered at 15 Hz; the force is what the switch gives back along it, f = -F(x), recorded with
    sensor noise (0.1 % of its peak, seeded) and filtered at 30 Hz — so the reference is slightly
    inconsistent with the profile, as a real filtered recording is.
    """
    t = np.arange(0.0, waypoints[-1][0] + 0.5 / RATE_HZ, 1.0 / RATE_HZ)
    x = zero_phase_lowpass(minimum_jerk(t, waypoints), 1.0 / RATE_HZ, 15.0)
    f = -np.interp(x, profile[:, 0], profile[:, 1])
    rng = np.random.default_rng(seed)
    recorded = f + rng.normal(0.0, 1e-3 * np.max(np.abs(f)), len(f))
    smoothed = zero_phase_lowpass(recorded, 1.0 / RATE_HZ, 30.0)
    return np.column_stack([t, np.gradient(x, t), x, smoothed])


def csv_bytes(table: np.ndarray, header: str) -> bytes:
    stream = io.StringIO()
    np.savetxt(stream, table, delimiter=",", header=header, comments="", fmt="%.9g")
    return stream.getvalue().encode()


def profile_and_reference(
    name: str, profile: np.ndarray, waypoints: Waypoints, seed: int
) -> dict[str, bytes]:
    """NAME_profile.csv and NAME_reference.csv (the demonstration along the way-points)."""
    return {
        f"{name}_profile.csv": csv_bytes(profile, "position,force"),
        f"{name}_reference.csv": csv_bytes(demonstration(waypoints, profile, seed), "t_s,v,x,f"),
    }


def shipped_task_files() -> dict[str, bytes]:
    """File name -> bytes of the shipped tasks' profile and reference CSVs (models/tasks/)."""
    files: dict[str, bytes] = {}
    for seed, name in enumerate(sorted(STROKES)):
        profile = np.array(knob_profile() if name == "twist_gear_knob" else PROFILES[name])
        files.update(profile_and_reference(name, profile, STROKES[name], seed))
    return files


@dataclass
class NewTask:
    """A new reduced-model task, as given on the command line (validated)."""

    name: str
    axis: str
    profile: np.ndarray  # (p, 2): position, force
    profile_source: Path
    stroke: Waypoints
    duration_s: float
    initial_mbk: tuple[float, float, float]
    control_period_s: float


def _preset(lag_s: float, noise: float, offset: float, mismatch: float) -> str:
    return (
        f"    lag_time_constant_s: {lag_s!r}\n"
        f"    force_noise_fraction_of_peak: {noise!r}\n"
        f"    noise_seed: {NEW_PLANT_NOISE_SEED}\n"
        f"    initial_offset: {offset!r}\n"
        f"    stiffness_mismatch: {mismatch!r}\n"
        "    force_sign: reaction\n"
    )


def json_string(text: str) -> str:
    """`text` as a YAML double-quoted scalar (JSON's string syntax is YAML's)."""
    return json.dumps(text, ensure_ascii=False)


def task_yaml(task: NewTask) -> str:
    """The task file of `task` (station.tasks.TaskFile), its CSVs named NAME_*.csv beside it."""
    position_unit, force_unit = UNITS[task.axis]
    m, b, k = task.initial_mbk
    stroke = " ".join(f"{t!r},{x!r}" for t, x in task.stroke)
    description = f"{task.name}: a demonstration along a stroke through {task.profile_source}"
    return (
        f"# Reduced-model task written by `python -m apps.make_reduced_tasks` from the profile\n"
        f"# {task.profile_source} along the stroke (time s, position) {stroke}.\n"
        "# The \"paper\" preset (the default) carries the shipped tasks' error sources; \"ideal\""
        " none.\n"
        f"name: {json_string(task.name)}\n"
        f"description: {json_string(description)}\n"
        f"axis: {{kind: {task.axis}, position_unit: {position_unit}, force_unit: {force_unit}}}\n"
        f"control_period_s: {task.control_period_s!r}\n"
        f"duration_s: {task.duration_s!r}\n"
        f"initial_parameters: {{m: {m!r}, b: {b!r}, k: {k!r}}}\n"
        f"reference_csv: {task.name}_reference.csv\n"
        f"profile_csv: {task.name}_profile.csv\n"
        "default_preset: paper\n"
        "presets:\n"
        "  paper:\n" + _preset(0.05, 0.001, INITIAL_OFFSET[task.axis], 0.002) +
        "  ideal:\n" + _preset(0.0, 0.0, 0.0, 0.0)
    )  # fmt: skip


def new_task_files(task: NewTask) -> dict[str, bytes]:
    """File name -> bytes of NAME.yaml, NAME_reference.csv and NAME_profile.csv."""
    files = {f"{task.name}.yaml": task_yaml(task).encode()}
    files.update(
        profile_and_reference(task.name, task.profile, task.stroke, NEW_DEMONSTRATION_SEED)
    )
    return files


def write_atomically(directory: Path, files: dict[str, bytes]) -> list[Path]:
    """Write every file to `.NAME.tmp` in `directory`, then rename each over NAME; the paths."""
    directory.mkdir(parents=True, exist_ok=True)
    temporaries: dict[Path, Path] = {}
    try:
        for name, data in files.items():
            temporary = directory / f".{name}.tmp"
            temporaries[directory / name] = temporary
            write_synced(temporary, data)
        for path, temporary in temporaries.items():
            os.replace(temporary, path)
    finally:
        for temporary in temporaries.values():
            temporary.unlink(missing_ok=True)
    return list(temporaries)


def finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} must be finite")
    return value


def waypoint(text: str) -> tuple[float, float]:
    """`T,X`: a time in s and a position (m or rad), both finite."""
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise argparse.ArgumentTypeError("")
        return finite_float(parts[0]), finite_float(parts[1])
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not T,X (a time in s and a position, finite numbers)"
        ) from None


#: The options of --profile only (the dests), refused with --shipped.
NEW_TASK_FLAGS = ("name", "axis", "stroke", "duration", "initial_mbk", "control_period")


def build_parser() -> Parser:
    parser = Parser(
        prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--shipped", action="store_true", help="the shipped tasks' CSVs")
    mode.add_argument(
        "--profile", type=Path, metavar="FILE", help="a new task's position,force CSV"
    )
    parser.add_argument("--out", type=Path, metavar="DIR", help="directory to write into")
    parser.add_argument("--overwrite", action="store_true", help="replace files in --out")
    parser.add_argument("--name", help="the new task's name (letters, digits, _)")
    parser.add_argument("--axis", choices=list(UNITS), help="the new task's axis kind")
    parser.add_argument(
        "--stroke", nargs="+", type=waypoint, metavar="T,X",
        help="the demonstration's way-points (time s, position), from time 0",
    )  # fmt: skip
    parser.add_argument(
        "--duration",
        type=positive_float,
        metavar="S",
        help="the task's, in s (default: the stroke's)",
    )
    parser.add_argument(
        "--initial-mbk", nargs=3, type=finite_float, metavar=("M", "B", "K"),
        help="initial admittance (default: 1 10 1000 translation, 0.1 0.1 0.1 rotation)",
    )  # fmt: skip
    parser.add_argument(
        "--control-period", type=positive_float, metavar="S",
        help=f"the task's, in s (default: {DEFAULT_CONTROL_PERIOD_S})",
    )  # fmt: skip
    return parser


def check_stroke(parser: Parser, stroke: Waypoints, profile: np.ndarray, source: Path) -> None:
    if len(stroke) < 2:
        parser.error(f"--stroke: needs >= 2 way-points T,X, got {len(stroke)}")
    if stroke[0][0] != 0.0:
        parser.error(f"--stroke: the first way-point's time must be 0, got {stroke[0][0]!r}")
    for i in range(1, len(stroke)):
        if stroke[i][0] <= stroke[i - 1][0]:
            parser.error(
                f"--stroke: times must be strictly increasing (way-point {i + 1}:"
                f" {stroke[i][0]!r} after {stroke[i - 1][0]!r})"
            )
    end = stroke[-1][0]
    if end < MIN_STROKE_S or abs(end * RATE_HZ - round(end * RATE_HZ)) > 1e-6:
        parser.error(
            f"--stroke: the last time {end!r} s: accepted a whole number of ms (the demonstration"
            f" is sampled at {RATE_HZ:g} Hz), at least {MIN_STROKE_S} s"
        )
    low, high = float(profile[0, 0]), float(profile[-1, 0])
    for i, (_, x) in enumerate(stroke):
        if not low <= x <= high:
            parser.error(
                f"--stroke: way-point {i + 1}'s position {x!r} is outside the positions"
                f" [{low!r}, {high!r}] of {source}"
            )


def new_task(parser: Parser, args: argparse.Namespace) -> NewTask:
    """The new task of the command line; any problem is a parser error (one line, exit 2)."""
    missing = [f"--{flag}" for flag in ("name", "axis", "stroke") if getattr(args, flag) is None]
    if missing:
        parser.error(f"--profile: a new task needs {', '.join(missing)} too")
    if not NAME_PATTERN.fullmatch(args.name):
        parser.error(
            f"--name: got {args.name!r}, accepted a plain identifier (letters, digits and _,"
            " not starting with a digit)"
        )
    if not args.profile.is_file():
        parser.error(f"--profile: {args.profile}: file not found (a position,force CSV)")
    try:
        profile = load_csv_table(args.profile, ["position", "force"], "profile")
    except TaskError as error:
        parser.error(f"--profile: {error}")
    stroke = list(args.stroke)
    check_stroke(parser, stroke, profile, args.profile)
    m, b, k = args.initial_mbk or DEFAULT_MBK[args.axis]
    if not (m > 0.0 and b >= 0.0 and k >= 0.0):
        parser.error(f"--initial-mbk: got {m!r} {b!r} {k!r}, accepted M > 0, B >= 0, K >= 0")
    dt = args.control_period or DEFAULT_CONTROL_PERIOD_S
    duration = args.duration or stroke[-1][0]
    if not 2.0 * dt <= duration <= stroke[-1][0]:
        parser.error(
            f"--duration: got {duration!r} s, accepted from 2 control periods ({2.0 * dt!r} s)"
            f" to the stroke's last time ({stroke[-1][0]!r} s)"
        )
    return NewTask(
        name=args.name,
        axis=args.axis,
        profile=profile,
        profile_source=args.profile,
        stroke=stroke,
        duration_s=duration,
        initial_mbk=(m, b, k),
        control_period_s=dt,
    )


def planned_files(argv: list[str] | None) -> tuple[Path, dict[str, bytes]]:
    """--out and the files to write there; a bad command line is a parser error (exit 2)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not args.shipped and args.profile is None:
        parser.error("give --shipped (the shipped tasks' CSVs) or --profile FILE (a new task)")
    if args.out is None:
        parser.error("--out: required (the directory to write into)")
    if args.shipped:
        given = [f"--{f.replace('_', '-')}" for f in NEW_TASK_FLAGS if getattr(args, f)]
        if given:
            parser.error(f"--shipped: takes no new-task options; drop {', '.join(given)}")
        files = shipped_task_files()
    else:
        files = new_task_files(new_task(parser, args))
    require_writable_dir(parser, "--out", args.out)
    existing = [name for name in files if (args.out / name).exists()]
    if existing and not args.overwrite:
        parser.error(
            f"--out: {args.out} holds {', '.join(existing)} already; --overwrite replaces them"
        )
    return args.out, files


def main(argv: list[str] | None = None) -> int:
    out, files = planned_files(argv)
    try:
        written = write_atomically(out, files)
    except OSError as error:
        sys.stderr.write(f"{PROG}: error: --out: cannot write in {out} ({error})\n")
        return USAGE_ERROR
    for path in written:
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    run_main(PROG, lambda: main(sys.argv[1:]))
