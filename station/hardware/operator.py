"""The operator beside the real box: who puts a switch back between trials.

A real switch stays where the operation left it (the auto reset button springs back); the
paper's Assumption 1 (every trial from the same state), which the simulation gets by resetting
its plant, needs a person on the robot. The hardware rig asks the operator before each trial,
with the arm waiting above the panel.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable

from tqdm import tqdm

from station.hardware.config import HardwareConfigError
from station.hardware.ft_drivers import is_loopback

#: The tasks whose switch stays where the operation left it, and what the operator does to put
#: it back before each trial.
SWITCH_RESETS = {
    "twist_gear_knob": "turn the knob back to position 0",
    "press_estop": "release the e-stop (turn it until it springs out)",
    "reset_estop": "press the e-stop in until it latches",
}
#: Asks the operator to do what it is given, and returns when it is done.
Operator = Callable[[str], None]


def terminal_operator(instruction: str, hint: str = "") -> None:
    """Ask at this terminal and wait for Enter (the run's progress bar cleared meanwhile)."""
    with tqdm.external_write_mode():
        input(f"operator: {instruction}{hint}, then press Enter: ")


def operator_for(task: str, robot_ip: str = "") -> Operator | None:
    """Who resets the switch of `task` between trials on the robot at `robot_ip`: the
    terminal's operator (None for a task that needs no reset); HardwareConfigError (one line)
    without a terminal. A loopback `robot_ip` is the emulator (a dry run): the prompt says how
    to reset its box."""
    if task not in SWITCH_RESETS:
        return None
    if not sys.stdin.isatty():
        raise HardwareConfigError(
            f"hardware: {task} leaves its switch changed after every trial and the arm cannot "
            f"put it back; run it from a terminal, where the operator is asked to "
            f"({SWITCH_RESETS[task]}) before each trial while the arm waits above the panel"
        )
    if robot_ip and is_loopback(robot_ip):
        host = "" if robot_ip == "127.0.0.1" else f" --host {robot_ip}"
        hint = (
            f" (dry run: python -m apps.emulate_ur --reset-switches {task}{host} in another "
            "terminal)"
        )
        return functools.partial(terminal_operator, hint=hint)
    return terminal_operator


def require_operator(task: str, operator: Operator | None) -> None:
    """HardwareConfigError (one line) if `task` needs an operator and none is given."""
    if task in SWITCH_RESETS and operator is None:
        raise HardwareConfigError(
            f"hardware: {task} needs an operator to {SWITCH_RESETS[task]} before each trial "
            "(operator_for)"
        )
