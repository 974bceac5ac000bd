"""The emulated arm's physics in a process of its own, stepped by the emulator's cycle loop.

In one process the station's physics and the emulator's servers share the GIL: while a server
thread decodes a package or the F/T thread sends a sample, the physics tick waits, and the arm's
motion between two RTDE packages varies with what the servers did. `ProcessArm` is an
`EmulatedArm` (emulator/arm.py) whose model, the `PlantArm` of a scenario, runs in a child
process:

- `step(dt)` of the servers' physics loop asks the child for one step and waits for it (the
  parent's thread sleeps on the pipe meanwhile, so the servers run; the contact solve runs on
  the child's core); the child applies the latest command first (servoJ holds the target until
  the next, as `PlantArm.command_servoj` does; a stop holds the measured position), steps,
  publishes the state and answers. So the arm's simulated time is the loop's ticks × dt, and
  the state a package reports and the instant a command acts are the same ticks of it every
  cycle, as a UR controller's cycle is (a physics clock of its own would put a phase between
  the two that decides how old a package's state is, and that phase drifts);
- the servers' side reads the arm's latest state (q, qd, TCP pose and force, the sensor's
  wrench, the simulated time) from a block of shared memory, and writes the latest command
  (a servoJ target, or a stop) into it; one lock guards the block, held only to copy it;
- a child that is gone, or does not answer a step within REQUEST_TIMEOUT_S, raises
  PhysicsProcessError, so the emulator stops publishing and its client's staleness checks stop
  the arm;
- what is no command (putting the switch box back, the switch summary at exit) is a request
  over the same pipe, answered within REQUEST_TIMEOUT_S (one request at a time).

Lock step keeps the in-process `PlantArm`: there every package waits for the physics anyway, and
one process is deterministic. The child inherits the parent's scheduling (an `--rt-priority`
emulator's physics runs at the same SCHED_FIFO priority) and CPU affinity; with `core` it runs on
that core alone (apps.emulate_ur --physics-core, which moves everything else off it).
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from collections.abc import Sequence
from multiprocessing.connection import Connection
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from emulator.plant_arm import PlantArm
    from station.scenario import Scenario

#: A step that takes longer than this (s) counts as slow in the child's summary.
SLOW_STEP_S = 0.001
#: How long a request (and the child's start, building the station) may take (s).
REQUEST_TIMEOUT_S = 5.0
START_TIMEOUT_S = 120.0
#: How long `close` waits for the child to end before it is terminated (s).
STOP_TIMEOUT_S = 2.0

# The shared block's layout (float64): the command, then the state.
_SEQ, _KIND = 0, 1
_TARGET = slice(2, 8)
_Q, _QD, _POSE, _FORCE, _WRENCH = (slice(8 + 6 * i, 14 + 6 * i) for i in range(5))
_TIME = 38
_SIZE = 39
_SERVOJ, _STOP = 1.0, 2.0


class PhysicsProcessError(RuntimeError):
    """The physics process ended, or did not answer."""


class ProcessArm:
    """An `EmulatedArm` whose `PlantArm(scenario)` steps in a child process, one step per
    `step(dt)` (module docstring). `close()` ends the child; the arm is unusable after it."""

    def __init__(self, scenario: Scenario, core: int | None = None) -> None:
        context = multiprocessing.get_context("spawn")
        self._lock = context.Lock()
        self._raw = context.RawArray("d", _SIZE)
        self._block = np.frombuffer(self._raw, dtype=float)
        self._conn, child_conn = context.Pipe()
        self._process = context.Process(
            target=_run_physics,
            args=(scenario, self._raw, self._lock, child_conn, core),
            name="emu-physics",
            daemon=True,
        )
        self._process.start()
        child_conn.close()
        self._seq = 0
        self._pipe_lock = threading.Lock()  # one request and its answer at a time
        self._closed_summary: str | None = None
        self._request("ready", timeout_s=START_TIMEOUT_S)

    # ---------------------------------------------------------------- EmulatedArm

    def step(self, dt: float) -> None:
        if not self._process.is_alive():
            raise PhysicsProcessError(
                f"the physics process ended (exit code {self._process.exitcode})"
            )
        self._request("step", dt)

    def command_servoj(
        self, q: Sequence[float], time: float, lookahead: float, gain: float
    ) -> None:
        target = np.asarray(q, dtype=float)
        if target.shape != (6,) or not np.all(np.isfinite(target)):
            return  # as PlantArm: the UR script would raise, the model ignores it
        self._command(_SERVOJ, target)

    def servo_stop(self, decel: float) -> None:
        self._command(_STOP, np.zeros(6))

    def q(self) -> np.ndarray:
        return self._read(_Q)

    def qd(self) -> np.ndarray:
        return self._read(_QD)

    def tcp_pose(self) -> np.ndarray:
        return self._read(_POSE)

    def tcp_force(self) -> np.ndarray:
        return self._read(_FORCE)

    # ---------------------------------------------------------------- PlantArm's extras

    def sensor_wrench(self) -> np.ndarray:
        return self._read(_WRENCH)

    @property
    def time_s(self) -> float:
        with self._lock:
            return float(self._block[_TIME])

    def reset_switches(self, task: str = "") -> None:
        self._request("reset_switches", task)

    def start_trial(self, iteration: int, elapsed_s: float) -> None:
        self._request("start_trial", (iteration, elapsed_s))

    def end_trial(self) -> None:
        self._request("end_trial", None)

    def switch_summary(self) -> str:
        if self._closed_summary is not None:
            return self._closed_summary
        return self._request("summary")

    def close(self) -> None:
        """End the child (its last summary is kept for `switch_summary`); bounded by
        STOP_TIMEOUT_S, after which it is terminated."""
        if self._closed_summary is not None:
            return
        try:
            self._closed_summary = self._request("stop", timeout_s=STOP_TIMEOUT_S)
        except PhysicsProcessError as err:
            self._closed_summary = f"plant arm: {err}"
        self._process.join(STOP_TIMEOUT_S)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join(STOP_TIMEOUT_S)
        self._conn.close()

    # ---------------------------------------------------------------- plumbing

    def _read(self, part: slice) -> np.ndarray:
        with self._lock:
            return self._block[part].copy()

    def _command(self, kind: float, target: np.ndarray) -> None:
        self._seq += 1
        with self._lock:
            self._block[_TARGET] = target
            self._block[_KIND] = kind
            self._block[_SEQ] = self._seq

    def _request(
        self, name: str, argument: object = "", timeout_s: float = REQUEST_TIMEOUT_S
    ) -> str:
        try:
            with self._pipe_lock:
                if name != "ready":
                    self._conn.send((name, argument))
                if not self._conn.poll(timeout_s):
                    raise PhysicsProcessError(f"the physics process did not answer {name!r} "
                                              f"in {timeout_s:g} s")  # fmt: skip
                ok, answer = self._conn.recv()
        except (EOFError, OSError) as err:
            raise PhysicsProcessError(
                f"the physics process ended (exit code {self._process.exitcode}): {err}"
            ) from None
        if not ok:
            raise PhysicsProcessError(f"the physics process failed: {answer}")
        return answer


def _publish(arm: PlantArm, block: np.ndarray, lock) -> None:
    state = (arm.q(), arm.qd(), arm.tcp_pose(), arm.tcp_force(), arm.sensor_wrench())
    with lock:
        for part, value in zip((_Q, _QD, _POSE, _FORCE, _WRENCH), state, strict=True):
            block[part] = value
        block[_TIME] = arm.time_s


def _run_physics(scenario: Scenario, raw, lock, conn: Connection, core: int | None) -> None:
    """The child: on `core` if one is given, build the arm, then answer requests (a step each,
    or another) until "stop"."""
    try:
        if core is not None:
            os.sched_setaffinity(0, {core})
        from emulator.plant_arm import PlantArm

        arm = PlantArm(scenario)
    except Exception as err:  # the parent reports it in one line and exits
        conn.send((False, f"{type(err).__name__}: {err}"))
        return
    block = np.frombuffer(raw, dtype=float)
    _publish(arm, block, lock)
    conn.send((True, ""))
    seen, steps, slow, longest = 0.0, 0, 0, 0.0
    while True:
        try:
            name, argument = conn.recv()
        except EOFError:  # the emulator is gone
            return
        if name == "step":
            started = time.perf_counter()
            with lock:
                seq, kind, target = block[_SEQ], block[_KIND], block[_TARGET].copy()
            if seq != seen:
                seen = seq
                if kind == _SERVOJ:
                    arm.command_servoj(target, 0.0, 0.0, 0.0)
                else:
                    arm.servo_stop(0.0)
            try:
                arm.step(float(argument))
            except Exception as err:  # the model failed: the parent stops the emulator
                conn.send((False, f"{type(err).__name__}: {err}"))
                return
            _publish(arm, block, lock)
            took = time.perf_counter() - started
            steps, slow, longest = steps + 1, slow + (took > SLOW_STEP_S), max(longest, took)
            conn.send((True, ""))
        elif name == "reset_switches":
            arm.reset_switches(str(argument))
            _publish(arm, block, lock)
            conn.send((True, ""))
        elif name == "start_trial":
            arm.start_trial(*argument)
            conn.send((True, ""))
        elif name == "end_trial":
            arm.end_trial()
            conn.send((True, ""))
        elif name == "summary":
            conn.send((True, arm.switch_summary()))
        else:  # "stop"
            conn.send((True, arm.switch_summary() + _steps_summary(steps, slow, longest)))
            return


def _steps_summary(steps: int, slow: int, longest: float) -> str:
    return (
        f"; physics process: {steps} steps, {slow} took over {1e3 * SLOW_STEP_S:g} ms"
        f" (longest {1e3 * longest:.2f} ms)"
    )
