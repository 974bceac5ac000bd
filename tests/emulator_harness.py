"""What the tests that talk to the UR emulator share: the port lock, the emulator subprocess and
the client subprocess (ur_rtde's constructors hold the GIL, so neither can run in-process)."""

import contextlib
import dataclasses
import functools
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PYTHON = sys.executable


def wait_for(predicate, timeout: float = 2.0, poll_s: float = 0.005) -> bool:
    """Whether `predicate()` came true within `timeout` seconds (polled every `poll_s`)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll_s)
    return False


def emulator_host() -> str:
    """The loopback address of this test process's emulator (`apps.emulate_ur --host`): each
    pytest-xdist worker has its own, so that the emulator groups (tests/conftest.py) run side by
    side, and its client subprocesses inherit it (they inherit the worker's environment).
    127.0.0.2 is never one: tests use it as an address where no robot answers."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    index = int(worker.removeprefix("gw")) if worker.startswith("gw") else 0
    return "127.0.0.1" if index == 0 else f"127.0.1.{index}"


#: Staleness limits for the emulator tests whose subject is not staleness. The emulator is not
#: real time (Python servers, and its physics a Python process): on a loaded machine (CI, other
#: simulations) its F/T packets are sometimes 20 ms late (the default limit) and its RTDE data
#: 50 ms behind (seen in CI runs), and at 500 Hz its RTDE clock once stood still for 4 periods
#: (8 ms; a CI run, servoJ gap 11.5 ms). With these a dropout is still caught at 50 ms, frozen
#: data after 48 ms, late data at 80 ms. The F/T stream stalls with the emulator's process (54 ms
#: seen while a package manager ran beside the suite), so its limit is wider still: a dropout is
#: caught after 0.2 s.
WIDE_FROZEN_S = 0.048
WIDE_DATA_DELAY_S = 0.08
WIDE_FT_STALE_AFTER_S = 0.2


def wide_stale_cycles(rate_hz: float) -> int:
    """`stale_cycles` for WIDE_FROZEN_S at `rate_hz` (6 at 125 Hz, 24 at 500 Hz)."""
    return math.ceil(WIDE_FROZEN_S * rate_hz - 1e-9)


#: Lock step (`apps.emulate_ur --lock-step` with `hardware_interface.emulator_lock_step`), for
#: the tests whose subject is not timing: the client's ticks are the emulator's cycles, so a
#: loaded machine slows the run but changes nothing it sees. The F/T sensor's staleness is
#: still judged on the host's clock while its samples come as the emulator steps: a limit that
#: leaves room for a stalled cycle and for the emulator's hold at the end of a stream
#: (LOCK_STEP_HOLD_S).
LOCK_STEP_FT_STALE_AFTER_S = 0.5
#: Between streams (and while stale data stops them) the lock-stepped emulator runs on at real
#: time, and its watchdog with it: the client's idle keeper, and its ticks that wait out a
#: stale stream, which a loaded machine can hold off for a tenth of a second, get a second.
LOCK_STEP_WATCHDOG_HZ = 1.0


def lock_step_override(source: str = "OptoForceEthernetConfig") -> str:
    """run_task's --override for a lock-stepped dry run with the F/T `source` (a tag of
    ft_drivers) against this process's emulator (it serves the sensor on port 49152)."""
    host = emulator_host()
    where = "" if source == "RtdeTcpForceConfig" else f"host: {host}, port: 49152, "
    return (
        f"{{hardware_interface: {{robot_ip: {host}, emulator_lock_step: true, "
        "watchdog_min_frequency_hz: "
        f"{LOCK_STEP_WATCHDOG_HZ}, ft_source: "
        f"!{source} {{{where}stale_after_s: {LOCK_STEP_FT_STALE_AFTER_S}}}}}}}"
    )


def at_emulator_host(config):
    """`config` (a HardwareConfig) pointed at this process's emulator: its robot_ip, and its
    F/T sensor's host unless the sensor is the controller's own."""
    host = emulator_host()
    source = config.ft_source
    if hasattr(source, "host"):
        source = dataclasses.replace(source, host=host)
    return dataclasses.replace(config, robot_ip=host, ft_source=source)


def lock_stepped(config):
    """A HardwareConfig for the lock-stepped emulator on this process's host (see
    lock_step_override)."""
    config = at_emulator_host(config)
    source = dataclasses.replace(config.ft_source, stale_after_s=LOCK_STEP_FT_STALE_AFTER_S)
    return dataclasses.replace(
        config,
        emulator_lock_step=True,
        ft_source=source,
        watchdog_min_frequency_hz=LOCK_STEP_WATCHDOG_HZ,
    )


#: The emulator's SCHED_FIFO priority in real time (`apps.emulate_ur --rt-priority`), where the
#: machine allows it: a controller keeps its clock whatever else runs, and so does the emulator
#: then (the tests whose subject is timing are about the client, not about a starved emulator).
EMULATOR_RT_PRIORITY = 20
#: The real-time tests' client (`hardware_interface.rt_priority`), below the emulator's as a
#: controller's own loop comes before any client's: with other work on the machine a client at
#: the normal priority is what falls behind (at 500 Hz its ticks came every 6.7 ms, not 2).
CLIENT_RT_PRIORITY = 10


def client_rt_priority() -> int:
    """CLIENT_RT_PRIORITY where real-time priority is permitted, else 0 (the normal one)."""
    return CLIENT_RT_PRIORITY if real_time_permitted() else 0


def run_at_client_rt_priority() -> None:
    """This process (a bare ur_rtde client scenario, and the threads it starts after) at
    `client_rt_priority()`, as the hardware interface's `rt_priority` puts its own threads."""
    if priority := client_rt_priority():
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))


@functools.cache
def real_time_permitted() -> bool:
    """Whether a process here may run at SCHED_FIFO EMULATOR_RT_PRIORITY (tried in a child)."""
    probe = ("import os; os.sched_setscheduler(0, os.SCHED_FIFO,"
             f" os.sched_param({EMULATOR_RT_PRIORITY}))")  # fmt: skip
    return subprocess.run([PYTHON, "-c", probe], capture_output=True).returncode == 0


def stopped_before_fault(kind: str, log_text: str) -> bool:
    """Whether the emulator's log shows the script stopped (by our stop sequence or its
    watchdog) before it announced the fault `kind`, or never announced it: the machine, not
    the fault, stopped that run."""
    stop = re.search(r"stopScript: |program stopped: RTDE watchdog", log_text)
    fault = log_text.find(f"] fault {kind} from script time")
    return fault < 0 or (stop is not None and stop.start() < fault)


@contextlib.contextmanager
def port_lock(timeout: float = 180.0, host: str = "") -> Iterator[None]:
    """Hold the emulator port lock of `host` (default: emulator_host) across processes for the
    block; fail after `timeout` s.

    The emulator's ports are fixed, so only one test may run one at a time on an address."""
    # Here, not at the top: the client scripts import this module before the repository is on
    # their sys.path.
    from emulator.port_lock import emulator_port_lock

    try:
        with emulator_port_lock(timeout, host=host or emulator_host()):
            yield
    except TimeoutError:
        pytest.fail("another process held the UR emulator port lock too long")


@contextlib.contextmanager
def emulator_process(
    *args: str,
    duration_s: float,
    start_timeout_s: float = 10.0,
    stop_timeout_s: float = 3.0,
    remove_log: bool = False,
    lock_step: bool = False,
    host: str = "",
) -> Iterator[Path]:
    """`python -m apps.emulate_ur ARGS` (`--lock-step` with `lock_step`, else at real-time
    priority where permitted) on `host` (default: this process's, emulator_host) under its port
    lock, until it serves; always stopped.

    Yields its log file; after the block the log also holds what the emulator logs at exit
    (unless `remove_log`)."""
    if lock_step:
        args = (*args, "--lock-step")
    elif real_time_permitted():
        args = (*args, "--rt-priority", str(EMULATOR_RT_PRIORITY))
    host = host or emulator_host()
    command = [PYTHON, "-m", "apps.emulate_ur", "--duration", str(duration_s), "--host", host]
    with (
        port_lock(host=host),
        tempfile.NamedTemporaryFile("w+", suffix=".log", delete=False) as log,
    ):
        log_path = Path(log.name)
        proc = subprocess.Popen(
            [*command, *args],
            cwd=ROOT,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        try:
            deadline = time.monotonic() + start_timeout_s
            while f"emulator on {host}" not in log_path.read_text():
                if proc.poll() is not None or time.monotonic() > deadline:
                    pytest.fail(f"emulator did not start:\n{log_path.read_text()}")
                time.sleep(0.05)
            yield log_path
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=stop_timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=3.0)
            if remove_log:
                log_path.unlink(missing_ok=True)


def read_log(path: Path | None) -> str:
    return path.read_text() if path is not None and path.exists() else ""


def run_client_script(
    script: Path, name: str, args: tuple[str, ...], timeout_s: float, log: Path | None
) -> subprocess.CompletedProcess:
    """`python SCRIPT NAME ARGS` (a test file's client scenario) with a hard timeout."""
    try:
        return subprocess.run(
            [PYTHON, str(script), name, *args],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=timeout_s,
        )
    except subprocess.TimeoutExpired as err:
        pytest.fail(f"client {name} hung (killed after {err.timeout} s)\n{read_log(log)}")


def client_result(name: str, done: subprocess.CompletedProcess, log_text: str) -> dict:
    """The JSON result a client scenario printed last; fails the test if it did not finish."""
    lines = [line for line in done.stdout.splitlines() if line.startswith("{")]
    if done.returncode != 0 or not lines:
        pytest.fail(f"client {name} failed ({done.returncode}):\n{done.stderr}\n{log_text}")
    return json.loads(lines[-1])
