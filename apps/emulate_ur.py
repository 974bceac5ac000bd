"""Run the loopback UR controller emulator in the foreground (127.0.0.1 only).

    python -m apps.emulate_ur [--controller-version 3.15|5.11] [--fault KIND@TIME[:DURATION] ...]
                              [--duration S] [--scenario FILE] [--no-ft] [--verbose]

Without `--scenario` the arm is the kinematic one (ur_emulator/arm.py, KinematicArm). With a
station scenario file the arm is the simulated station of that scenario (PlantArm: the station's
MultibodyPlant with the switch box, starting at the task's start pose), and the emulated F/T
sensor reports the station's `ft.wrench`; the switch activations are logged at exit.

ur_rtde must run in another process (its constructors hold the GIL). Bad arguments print one
line naming the flag and what it accepts, and exit with code 2.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
from typing import TYPE_CHECKING

from station.hardware.ur_emulator import (
    FAULT_KINDS,
    ControllerConfig,
    EmulatorConfig,
    UrEmulator,
    parse_fault,
)
from station.hardware.ur_emulator.controller import VERSIONS

if TYPE_CHECKING:
    from station.hardware.plant_arm import PlantArm


class _OneLineParser(argparse.ArgumentParser):
    """argparse, but an error is one line on stderr and exit code 2 (no usage dump)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        print(f"emulate_ur: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _positive_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds > 0, got {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"expected seconds > 0, got {text!r}")
    return value


def _fault(text: str) -> object:
    try:
        return parse_fault(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def build_parser() -> argparse.ArgumentParser:
    faults = "; ".join(f"{kind}: {what}" for kind, what in FAULT_KINDS.items())
    parser = _OneLineParser(
        prog="python -m apps.emulate_ur",
        description="Loopback UR controller emulator for ur_rtde 1.6.5 (RTDE 30004, dashboard "
        "29999, script 30003, OptoForce F/T UDP 49152), bound to 127.0.0.1 only.",
    )
    parser.add_argument(
        "--controller-version",
        choices=sorted(VERSIONS),
        default="3.15",
        help="reported controller version: 3.15 (CB3, 125 Hz) or 5.11 (e-Series, 500 Hz)",
    )
    parser.add_argument(
        "--fault",
        action="append",
        default=[],
        type=_fault,
        metavar="KIND@TIME[:DURATION]",
        help="inject a fault TIME s after the control script starts (repeatable). " + faults,
    )
    parser.add_argument(
        "--duration",
        type=_positive_seconds,
        default=None,
        help="exit after S seconds (default: run until Ctrl-C)",
    )
    parser.add_argument(
        "--scenario",
        default=None,
        metavar="FILE",
        help="station scenario (e.g. station/scenarios/press_auto_reset.yaml): the arm is that "
        "scenario's simulated station, at its task's start pose (default: a kinematic arm); its "
        "visualization and hardware_interface sections are NOT WIRED YET (ignored)",
    )
    parser.add_argument("--no-ft", action="store_true", help="do not serve the F/T sensor")
    parser.add_argument("--verbose", action="store_true", help="log recipes and commands")
    return parser


def _interrupt(_signum: int, _frame: object) -> None:
    # SIGTERM ends the run like Ctrl-C, so the servers close and the summary is logged.
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    signal.signal(signal.SIGTERM, _interrupt)
    config = EmulatorConfig(
        controller=ControllerConfig(controller_version=args.controller_version),
        serve_ft=not args.no_ft,
        verbose=args.verbose,
    )
    plant_arm = None
    if args.scenario is not None:
        try:
            plant_arm = _plant_arm(args.scenario)
        except (OSError, ValueError) as err:
            print(f"emulate_ur: error: --scenario {args.scenario!r}: {err}", file=sys.stderr)
            return 2
    emulator = UrEmulator(
        arm=plant_arm,
        config=config,
        faults=args.fault,
        wrench_fn=None if plant_arm is None else plant_arm.sensor_wrench,
    )
    if plant_arm is not None:
        emulator.log(f"arm: station plant of {args.scenario} at the task's start pose")
    try:
        emulator.run(args.duration)
    except OSError as err:
        print(f"emulate_ur: error: cannot serve on 127.0.0.1: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        pass
    finally:
        if plant_arm is not None:
            with emulator.core.lock:
                emulator.log(plant_arm.switch_summary())
    return 0


def _plant_arm(scenario_file: str) -> PlantArm:
    # Imported here: Drake and the station model are only needed with a scenario.
    from station.hardware.plant_arm import PlantArm
    from station.scenario import load_scenario

    return PlantArm(load_scenario(scenario_file))


if __name__ == "__main__":
    raise SystemExit(main())
