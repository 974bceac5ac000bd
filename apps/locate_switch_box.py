"""Measure where the real switch box is against the scenario's model, before the first trial.

    python -m apps.locate_switch_box --scenario FILE [--override YAML] [--standoff-m M]

Bring the task's tool end onto its device by hand first (freedrive, or the pendant's jog): the
push end on the button's cap, the fork seated on the knob's bar, the cap end on the e-stop's
head, lined up with the device's axis; or a shim's thickness short of it (--standoff-m). This
reads the arm's joint angles over RTDE from the scenario's hardware_interface.robot_ip (the
receive interface only: no script is uploaded and nothing moves), and prints how far the tool
end is from the model's pose of it at the device, along the task axis and across it, and the
`switch_box` override that puts the model where the device is (station/hardware/placement.py).
A trial starts geometry.start_gap_m (2 mm) short of the modeled contact, so do this until the
offset along the axis is well under that. Against the emulator (apps.emulate_ur --scenario) it
measures the emulated box. Bad input and an unreachable robot are one line, exit code 2.
"""

from __future__ import annotations

import dataclasses
import sys

from apps.cli import Parser, run_main, scenario_source
from station.geometry import TASK_KIND
from station.hardware.placement import placement_error
from station.hardware.rtde_link import read_joint_positions
from station.scenario import load_scenario, validate_scenario
from systems.task_axis import TRANSLATION

PROG = "locate_switch_box"
#: A touch off the task axis by more than this shifts the reading: say so.
TILT_WARNING_DEG = 2.0
#: Further than this from the model, the tool end is most likely on another device.
FAR_M = 0.03


def parse_args(argv: list[str] | None = None):
    parser = Parser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", required=True, help="scenario file (or task name)")
    parser.add_argument("--override", default="", help="YAML applied to the scenario")
    parser.add_argument(
        "--standoff-m",
        type=float,
        default=0.0,
        help="the tool end sits this far short of the device along its axis (a shim), m; "
        "default 0: touching",
    )
    args = parser.parse_args(argv)
    if not 0.0 <= args.standoff_m <= 0.05:
        parser.error(f"--standoff-m: got {args.standoff_m:g}, accepted 0-0.05 (m)")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    scenario = load_scenario(args.scenario, args.override)
    where = scenario_source(args.scenario, args.override)
    # The hardware section is checked as a hardware run checks it (robot_ip loopback rule).
    validate_scenario(dataclasses.replace(scenario, hardware=True), where)
    q = read_joint_positions(scenario.hardware_interface)
    error = placement_error(scenario, q, args.standoff_m)
    axis = "press axis" if TASK_KIND[scenario.task] == TRANSLATION else "twist axis"
    side = "past" if error.axial_m > 0 else "short of"
    xyz = ", ".join(f"{v:g}" for v in error.switch_box_xyz_m)
    print(
        f"{scenario.task} ({scenario.resolved_device}, {scenario.resolved_tool_end} end): the tool"
        f" end is {abs(error.axial_m) * 1e3:.2f} mm {side} the modeled device along the {axis},"
        f" {error.lateral_m * 1e3:.2f} mm across it; tilt {error.tilt_deg:.1f} deg, turn"
        f" {error.turn_deg:.1f} deg"
    )
    print(f'the model at the measured device: --override "{{switch_box: {{xyz_m: [{xyz}]}}}}"')
    if error.tilt_deg > TILT_WARNING_DEG:
        print(
            f"warning: the tool end is tilted {error.tilt_deg:.1f} deg off the task axis; line it"
            " up with the device's axis and measure again (a tilted touch shifts the reading)"
        )
    if max(abs(error.axial_m), error.lateral_m) > FAR_M:
        print(
            f"warning: more than {FAR_M * 1e3:.0f} mm from the model: is the"
            f" {scenario.resolved_tool_end} end on {scenario.resolved_device}?"
        )
    return 0


if __name__ == "__main__":
    run_main(PROG, lambda: main(sys.argv[1:]))
