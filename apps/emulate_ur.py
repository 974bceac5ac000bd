"""Run the loopback UR controller emulator in the foreground (on 127.0.0.1, or --host).

    python -m apps.emulate_ur [--controller-version 3.15|5.11] [--fault KIND@TIME[:DURATION] ...]
                              [--duration S] [--scenario FILE [--override YAML]] [--no-ft]
                              [--fault-clock script|stream] [--lock-step] [--rt-priority N]
                              [--physics-core N] [--host ADDR] [--verbose]
    python -m apps.emulate_ur --reset-switches [TASK] [--host ADDR]

Without `--scenario` the arm is the kinematic one (emulator/arm.py, KinematicArm). With a
station scenario file the arm is the simulated station of that scenario (PlantArm: the station's
MultibodyPlant with the switch box, starting at the task's start pose; in real time it steps in
a process of its own, one 2 ms step per tick of the emulator's cycle loop,
emulator/physics_process.py), and the emulated F/T
sensor reports the station's `ft.wrench`; the switch activations are logged at exit. The
scenario's `hardware_interface` picks the controller version (125 Hz: 3.15, 500 Hz: 5.11) unless
--controller-version is given, and its `ft_source` the F/T sensor served: an OptoForce Ethernet
DAQ or an ATI Net F/T (RDT) on that source's UDP port with its counts per unit, or none for
rtde_tcp_force (the emulated controller's TCP force); a USB sensor or a host off this machine is
refused.

--host ADDR serves on another loopback address (127.0.0.0/8): ur_rtde's ports are fixed, so a
second emulator on the machine (a second dry run, a second test worker) takes an address of its
own, and its client sets `hardware_interface.robot_ip` and `ft_source.host` to it.
--override takes the same YAML as run_task's, so a dry run emulates the scenario the run uses
(e.g. "{switch_preset: datasheet}" for the stiffer e-stop, or a 500 Hz e-Series). A 500 Hz dry
run also needs the client at rt_priority 0: on a small machine a real-time client starves the
emulator (docs/dry_runs.md).

A fault's TIME counts the seconds since the control script started (`--fault-clock script`, the
default in real time), or with `--fault-clock stream` only the seconds the client streams servoJ
(its trials and moves): the fault then lands at the same point of a trial however long the
learning between trials takes on the machine, as it does in lock step.

--lock-step holds every state package until the servoJ answering the one before it has come in,
on a controller clock that is the physics' own: a dry run or a test on a loaded machine then
sees the same arm whatever the two processes' timing. Its client needs
`hardware_interface: {emulator_lock_step: true}` (the host clock tells nothing about the data's
lateness there).

--rt-priority N runs the emulator's threads at SCHED_FIFO priority N (1-99), as a robot's
controller runs: CPU-bound work beside it (other simulations, a build) then no longer delays its
packages. Give the client a lower `rt_priority`, so the emulated controller keeps its clock. It
needs the right to (root, CAP_SYS_NICE or an RLIMIT_RTPRIO of N); refused in one line otherwise.

--physics-core N (real time, with --scenario) runs the physics process on core N alone and the
emulator's servers on the other cores this process may use, so the client's and the servers' work
never delays a physics step (start the client off core N too, e.g. `taskset -c 0`). It needs two
cores at least.

A hardware run of a task whose switch stays changed (the knob, the e-stop) asks its operator to
put it back before each trial; in a dry run, `python -m apps.emulate_ur --reset-switches TASK`
in another terminal does that to the emulated box (a dashboard command of the emulator's own).

ur_rtde must run in another process (its constructors hold the GIL). Bad arguments print one
line naming the flag and what it accepts, and exit with code 2.
"""

from __future__ import annotations

import argparse
import ipaddress
import math
import os
import signal
import sys
from typing import TYPE_CHECKING

from emulator import (
    FAULT_KINDS,
    ControllerConfig,
    EmulatorConfig,
    UrEmulator,
    parse_fault,
)
from emulator.controller import VERSIONS
from emulator.ft_sensor import FT_PROTOCOLS
from emulator.servers import FAULT_CLOCKS, send_reset_switches
from station.tasks import task_names

if TYPE_CHECKING:
    from emulator.physics_process import ProcessArm
    from emulator.plant_arm import PlantArm
    from station.hardware.config import HardwareConfig
    from station.hardware.ft_drivers import AtiNetFtConfig, OptoForceEthernetConfig
    from station.scenario import Scenario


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
        "29999, script 30003, F/T sensor on UDP 49152: OptoForce Ethernet, or with --scenario "
        "its ft_source: OptoForce Ethernet or ATI Net F/T on its port), on one loopback address",
    )
    parser.add_argument(
        "--controller-version",
        choices=sorted(VERSIONS),
        default=None,
        help="reported controller version: 3.15 (CB3, 125 Hz) or 5.11 (e-Series, 500 Hz); "
        "default: the one of the scenario's hardware_interface.controller_rate_hz, else 3.15",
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
        "--fault-clock",
        choices=FAULT_CLOCKS,
        default=None,
        help="what a --fault TIME counts: script (seconds since the script started; the default "
        "in real time) or stream (only the seconds a client streams servoJ; lock step always "
        "counts those)",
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
        "hardware_interface section sets the controller version and the F/T sensor served",
    )
    parser.add_argument(
        "--override",
        default="",
        metavar="YAML",
        help='with --scenario: YAML applied to it, as run_task --override (e.g. "{switch_preset:'
        ' datasheet}")',
    )
    parser.add_argument("--no-ft", action="store_true", help="do not serve the F/T sensor")
    parser.add_argument(
        "--lock-step",
        action="store_true",
        help="hold each state package until the servoJ answering the one before it arrives (the "
        "controller's clock is the physics'); the client needs hardware_interface."
        "emulator_lock_step: true",
    )
    parser.add_argument(
        "--reset-switches",
        nargs="?",
        const="",
        default=None,
        choices=["", *task_names()],
        metavar="TASK",
        help="do not emulate: tell the emulator running here to put its switch box in the start "
        "state of TASK (default: its scenario's task), what the operator does on a real box "
        "when a hardware run of the knob or the e-stop asks for it, and exit",
    )
    parser.add_argument(
        "--rt-priority",
        type=_rt_priority,
        default=0,
        metavar="N",
        help="run at SCHED_FIFO priority N (1-99), as a robot's controller does (default 0: the "
        "normal scheduler)",
    )
    parser.add_argument(
        "--physics-core",
        type=int,
        default=None,
        metavar="N",
        help="real time with --scenario: run the physics process on core N alone, everything "
        "else of the emulator off it",
    )
    parser.add_argument(
        "--host",
        type=_loopback_host,
        default="127.0.0.1",
        metavar="ADDR",
        help="the loopback address to serve on (default 127.0.0.1); another one of 127.0.0.0/8 "
        "lets a second emulator run on this machine",
    )
    parser.add_argument("--verbose", action="store_true", help="log recipes and commands")
    return parser


def _loopback_host(text: str) -> str:
    try:
        address = ipaddress.IPv4Address(text)
    except ValueError:
        address = None
    if address is None or not address.is_loopback:
        raise argparse.ArgumentTypeError(
            f"expected an IPv4 loopback address, e.g. 127.0.0.3, got {text!r}"
        )
    return str(address)


def _rt_priority(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= 99:
        raise argparse.ArgumentTypeError(f"expected an int 0-99, got {text!r}")
    return value


def _run_in_real_time(priority: int) -> None:
    """SCHED_FIFO at `priority` for this thread, and so for every thread it starts."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as err:
        raise ValueError(
            f"not permitted here ({err.strerror}): needs root, CAP_SYS_NICE or an RLIMIT_RTPRIO"
            f" of at least {priority}"
        ) from None


def _interrupt(_signum: int, _frame: object) -> None:
    # SIGTERM ends the run like Ctrl-C, so the servers close and the summary is logged.
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.override and args.scenario is None:
        parser.error("--override: only with --scenario (it changes the scenario's fields)")
    if args.lock_step and args.fault_clock == "script":
        parser.error("--fault-clock script: not with --lock-step (its faults count the "
                     "lock-stepped seconds)")  # fmt: skip
    if args.physics_core is not None:
        problem = _physics_core_problem(args)
        if problem:
            parser.error(f"--physics-core {args.physics_core}: {problem}")
    if args.reset_switches is not None:
        try:
            print(send_reset_switches(args.reset_switches, host=args.host))
        except OSError as err:
            print(f"emulate_ur: error: no emulator on {args.host}:29999: {err}", file=sys.stderr)
            return 1
        return 0
    if args.rt_priority:
        try:
            _run_in_real_time(args.rt_priority)
        except ValueError as err:
            parser.error(f"--rt-priority {args.rt_priority}: {err}")
    signal.signal(signal.SIGTERM, _interrupt)
    plant_arm, version, serve_ft = None, args.controller_version or "3.15", not args.no_ft
    sensor = None
    if args.scenario is not None:
        try:
            scenario = _load(args.scenario, args.override)
            scenario_version, sensor = _what_to_serve(scenario.hardware_interface)
        except (OSError, ValueError) as err:
            print(f"emulate_ur: error: --scenario {args.scenario!r}: {err}", file=sys.stderr)
            return 2
        try:
            plant_arm = _plant_arm(scenario, args.lock_step, args.physics_core)
        except RuntimeError as err:
            print(f"emulate_ur: error: --scenario {args.scenario!r}: {err}", file=sys.stderr)
            return 1
        version = args.controller_version or scenario_version
        serve_ft = serve_ft and sensor is not None
    config = EmulatorConfig(
        controller=ControllerConfig(controller_version=version),
        host=args.host,
        serve_ft=serve_ft,
        verbose=args.verbose,
        lock_step=args.lock_step,
        fault_clock=args.fault_clock or "script",
    )
    if serve_ft and sensor is not None:
        config = config.serving(sensor)
    emulator = UrEmulator(
        arm=plant_arm,
        config=config,
        faults=args.fault,
        wrench_fn=None if plant_arm is None else plant_arm.sensor_wrench,
    )
    if plant_arm is not None:
        overridden = f" with {args.override}" if args.override else ""
        emulator.log(f"arm: station plant of {args.scenario}{overridden} at the task's start pose")
    if serve_ft and sensor is not None and sensor.host != args.host:
        emulator.log(
            f"F/T served on {args.host}, not on the scenario's ft_source.host {sensor.host}: "
            f"the client needs ft_source.host {args.host}"
        )
    if args.rt_priority:
        emulator.log(f"real time: SCHED_FIFO priority {args.rt_priority}")
    try:
        emulator.run(args.duration)
    except OSError as err:
        print(f"emulate_ur: error: cannot serve on {args.host}: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        pass
    finally:
        if plant_arm is not None:
            if not args.lock_step:
                plant_arm.close()
            with emulator.core.lock:
                emulator.log(plant_arm.switch_summary())
    return 0


def _load(scenario_file: str, overrides: str = "") -> Scenario:
    # Imported here: Drake and the station model are only needed with a scenario.
    from station.scenario import load_scenario
    from station.tasks import TaskError

    try:
        return load_scenario(scenario_file, overrides)
    except TaskError as err:
        raise ValueError(str(err)) from None


def _what_to_serve(
    hardware: HardwareConfig,
) -> tuple[str, OptoForceEthernetConfig | AtiNetFtConfig | None]:
    """The controller version of the configured rate, and the F/T sensor to serve (its
    protocol, port and scale), or None for an RTDE TCP force source (it reads the controller);
    refuses what the emulator cannot serve, so a dry run fails here rather than at connect."""
    from station.hardware import ft_drivers as ft

    version = {125.0: "3.15", 500.0: "5.11"}.get(hardware.controller_rate_hz)
    if version is None:
        raise ValueError(
            f"hardware_interface.controller_rate_hz = {hardware.controller_rate_hz:g}; accepted:"
            " 125 or 500"
        )
    source = hardware.ft_source
    if isinstance(source, ft.RtdeTcpForceConfig):
        return version, None
    if not isinstance(source, ft.OptoForceEthernetConfig | ft.AtiNetFtConfig):
        raise ValueError(
            f"hardware_interface.ft_source = {source.kind}; the emulator serves "
            f"{', '.join(FT_PROTOCOLS)} (UDP) or rtde_tcp_force"
        )
    if not ft.is_loopback(source.host):
        raise ValueError(
            f"hardware_interface.ft_source.host = {source.host}; the emulator serves the sensor "
            'on this machine only (for a dry run: --override "{hardware_interface: {ft_source: '
            '{host: 127.0.0.1}}}")'
        )
    return version, source


def _plant_arm(
    scenario: Scenario, lock_step: bool, physics_core: int | None = None
) -> PlantArm | ProcessArm:
    """In lock step the station in this process (every package waits for its physics); in
    real time in a process of its own, stepped by the cycle loop (emulator/physics_process.py),
    on `physics_core` alone if given (this process, whose threads the servers are, then leaves
    that core: it is done before any server starts, and threads inherit it)."""
    if lock_step:
        from emulator.plant_arm import PlantArm

        return PlantArm(scenario)
    from emulator.physics_process import ProcessArm

    arm = ProcessArm(scenario, physics_core)
    if physics_core is not None:
        os.sched_setaffinity(0, os.sched_getaffinity(0) - {physics_core})
    return arm


def _physics_core_problem(args: argparse.Namespace) -> str:
    """Why --physics-core cannot be honoured ("" when it can)."""
    cores = sorted(os.sched_getaffinity(0))
    if args.scenario is None or args.lock_step:
        return "only in real time with --scenario (the physics process is a real-time station's)"
    if args.physics_core not in cores:
        return f"expected one of the cores this process may run on, {cores}"
    if len(cores) < 2:
        return "needs two cores at least (the servers run on the others)"
    return ""


if __name__ == "__main__":
    raise SystemExit(main())
