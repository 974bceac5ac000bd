"""A run on the robot in a child process, so that the death of the client itself is recorded.

ur_rtde can end the process that uses it: a mutex assertion inside its threads (SIGABRT) when
the link dies under it. No handler in that process runs then, so `supervise` runs the same
command in a child and waits for it. A child that ends on its own (its exit code, 0, 2, 3 or
130) is passed through; one that a signal killed is a fault: the supervisor records it in the
run directory (CLIENT_FAULT, beside the checkpoint the child wrote before each iteration, so the
run is resumable), writes one line naming the cause and exits FAULT_EXIT. The arm is stopped by
its controller's watchdog (set at connect, station/hardware/connection.py) once the client's
kicks stop.

The child shares the terminal (an operator may be prompted), so a Ctrl-C reaches it directly;
the supervisor ignores it, and kills a child that has not ended INTERRUPT_GRACE_S after one.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from apps.cli import FAULT_EXIT
from station.checkpoint import CHECKPOINT_JSON, CLIENT_FAULT

#: Set in the child's environment: it runs the work itself instead of supervising again.
SUPERVISED_ENV = "ADMITTANCE_ILC_SUPERVISED"
INTERRUPT_GRACE_S = 5.0


def is_supervised() -> bool:
    return os.environ.get(SUPERVISED_ENV) == "1"


def _iterations_done(out: Path) -> int:
    try:
        return int(json.loads((out / CHECKPOINT_JSON).read_text())["iterations_completed"])
    except (OSError, ValueError, KeyError):
        return 0


def supervise(command: list[str], out: Path, prog: str) -> int:
    """Run `command` (the app itself) as the child described in the module docstring."""
    interrupted: list[float] = []
    started = time.time()
    previous = signal.signal(signal.SIGINT, lambda *_: interrupted.append(time.monotonic()))
    try:
        child = subprocess.Popen(command, env={**os.environ, SUPERVISED_ENV: "1"})
        while True:
            try:
                code = child.wait(timeout=0.2)
                break
            except subprocess.TimeoutExpired:
                if interrupted and time.monotonic() - interrupted[0] > INTERRUPT_GRACE_S:
                    child.kill()
    finally:
        signal.signal(signal.SIGINT, previous)
    if code >= 0:
        return code
    name = signal.Signals(-code).name
    done = _iterations_done(out)
    summary = out / "summary.json"
    if summary.is_file() and summary.stat().st_mtime >= started:
        # The run had ended and was written (its own line said how); ur_rtde's threads then
        # killed the process on its way out. Recorded, and said, but the run's outcome stands.
        record = {"cause": f"the client process died ({name}) after writing the run",
                  "signal": name, "iteration": None, "iterations_completed": done}  # fmt: skip
        (out / CLIENT_FAULT).write_text(json.dumps(record, indent=1))
        sys.stderr.write(f"{prog}: note: {record['cause']} ({out}/{CLIENT_FAULT})\n")
        return FAULT_EXIT
    cause = f"the client process died ({name}) in iteration {done + 1}"
    if interrupted:
        cause += f", killed {INTERRUPT_GRACE_S:g} s after a Ctrl-C it did not end on"
    record = {"cause": cause, "signal": name, "iteration": done + 1, "iterations_completed": done}
    out.mkdir(parents=True, exist_ok=True)
    (out / CLIENT_FAULT).write_text(json.dumps(record, indent=1))
    resumable = (out / CHECKPOINT_JSON).is_file()
    then = f"resume with --resume {out} once the robot is cleared" if resumable else "no run kept"
    sys.stderr.write(
        f"{prog}: stopped: {cause}; the controller's watchdog stops the arm; {out}/{CLIENT_FAULT}"
        f" records it ({then})\n"
    )
    return FAULT_EXIT
