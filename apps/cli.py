"""Shared command-line plumbing: one-line errors with exit code 2, never a traceback."""

from __future__ import annotations

import argparse
import faulthandler
import os
import shutil
import signal
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

from station.hardware.bounded_call import abandoned_calls
from station.hardware.config import HardwareConfigError
from station.hardware.rtde_link import HardwareConnectionError
from station.scenario import scenario_path
from station.tasks import TaskError

USAGE_ERROR = 2
FAULT_EXIT = 3  # a hardware fault stopped the run (its state is saved)
INTERRUPTED_EXIT = 130  # Ctrl-C (128 + SIGINT, as a shell reports it)


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(USAGE_ERROR)


def require_writable_dir(parser: argparse.ArgumentParser, flag: str, directory: Path) -> None:
    """Check that a file can be written in `directory` (made for the check if it is missing, and
    removed again) before the run: an output that cannot be written must stop the app before the
    work, or the robot's time, not after it."""
    if directory.exists() and not directory.is_dir():
        parser.error(f"{flag}: {directory} exists and is not a directory")
    missing = [d for d in (directory, *directory.parents) if not d.exists()]
    try:
        directory.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=directory):
            pass
    except OSError as error:
        parser.error(f"{flag}: cannot write in {directory} ({error.strerror or error})")
    finally:
        for made in missing:  # deepest first; the app makes them again when it writes
            if made.is_dir():
                made.rmdir()


#: Files that mark a directory as one of our runs' (a run, a reproduction, a robustness study).
RUN_MARKERS = ("summary.json", "robustness.json", "checkpoint.pkl", "table.md")


def check_out_is_free(
    parser: argparse.ArgumentParser, flag: str, out: Path, overwrite: bool
) -> None:
    """Refuse an output directory that holds anything unless `overwrite`, and with it one that
    is not a run's (it will be cleared completely: never a directory of the user's own)."""
    if not out.is_dir() or not any(out.iterdir()):
        return
    if not overwrite:
        parser.error(f"{flag}: {out} is not empty; --overwrite clears it first (a run's only)")
    if not any((out / marker).exists() for marker in RUN_MARKERS):
        parser.error(
            f"{flag}: {out} holds no run (none of {', '.join(RUN_MARKERS)}); --overwrite clears"
            " only a run's directory"
        )


def clear_out(out: Path, overwrite: bool) -> None:
    """Remove a run directory that `check_out_is_free` accepted for --overwrite (the run makes it
    again as it writes); called once every input has been checked, so that a refused run loses
    nothing."""
    if overwrite and out.is_dir():
        shutil.rmtree(out)


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value > 0.0:
        raise argparse.ArgumentTypeError(f"{text!r} must be > 0")
    return value


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 1")
    return value


def scenario_source(scenario: str, override: str) -> str:
    """How messages name a scenario given on the command line: its file, and the override."""
    where = str(scenario_path(scenario))
    return f"{where} (override {override!r})" if override else where


def run_main(prog: str, main: Callable[[], int]) -> None:
    """Run an app's main; a user's mistake (a bad file or field, an unreachable or misconfigured
    robot) is one line, exit 2. `kill -USR1 PID` prints every thread's Python stack to stderr
    (and the run goes on): where a run that hangs waits, e.g. in a ur_rtde call."""
    # The process's own stderr, not sys.stderr: that may be a stream without a file descriptor
    # (a caller capturing the output), which faulthandler cannot write to from a signal.
    if hasattr(signal, "SIGUSR1") and sys.__stderr__ is not None:
        faulthandler.register(signal.SIGUSR1, file=sys.__stderr__, all_threads=True)
    try:
        code = main()
    except (TaskError, HardwareConfigError, HardwareConnectionError) as error:
        sys.stderr.write(f"{prog}: error: {error}\n")
        code = USAGE_ERROR
    except KeyboardInterrupt:
        sys.stderr.write(f"{prog}: interrupted\n")
        code = INTERRUPTED_EXIT
    if abandoned_calls():
        # A stop abandoned a ur_rtde call that never returned; the interpreter's exit would wait
        # for it (ur_rtde's destructors). Everything is written: end now, with the run's code.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    raise SystemExit(code)
