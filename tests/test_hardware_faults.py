"""Every emulated fault kind, end to end through the user's command: `python -m apps.run_task
--hardware` (real ur_rtde) against `apps.emulate_ur --scenario` (the arm is the station's plant).

The fault is injected early in the second of three SG-ILC iterations of press_auto_reset,
with the emulator in lock step (but for latency_jitter, whose subject is the host's clock).
Each case checks what a user relies on: the run ends with exit status 3 and a one-line message
naming the cause; iteration 1 was learned from and iteration 2 was not (the checkpoint's learner
state after iteration 2 is the state after iteration 1, and differs from the initial one);
iteration 3 never ran (a stopped arm is never resumed by itself); the aborted iteration's
signals and the driver's tick log are saved; and the arm was stopped within one control period
of the tick that showed the fault, with no servoJ from a flagged tick on.
"""

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import emulator_harness as harness
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = "station/scenarios/press_auto_reset.yaml"
DT = 0.008
#: The fault's time on the emulator's stream clock (lock step's lock-stepped seconds, and in real
#: time `--fault-clock stream`: the seconds the client streams servoJ): each iteration is a
#: homing move of ~0.2 s (and its rest) and its 2 s trial, so 2.9 s is early in the second trial
#: whatever the machine takes for the learning between them: the ~1.3 s of the trial left after
#: a dropout outlast the client's F/T staleness limit (LOCK_STEP_FT_STALE_AFTER_S; in lock step
#: counted in control periods too, since lock step may outrun the host's clock).
FAULT_AT_S = 2.9
RUN_TIMEOUT_S = 240.0  # a hang, not a slow machine
#: Real time (latency_jitter): the harness's wide RTDE staleness limits, which the fault still
#: trips (its 0-20 ms per 8 ms package piles up to the emulator's 100 ms resync), and its client
#: priority. The fault's subject is the RTDE stream's lateness, so the F/T sensor's limit is
#: lock step's: on a loaded machine a 50 ms one tripped first (ft_dropout tests that limit).
STALE_OVERRIDE = (
    f"{{hardware_interface: {{robot_ip: {harness.emulator_host()},"
    f" stale_cycles: {harness.wide_stale_cycles(1.0 / DT)},"
    f" max_data_delay_s: {harness.WIDE_DATA_DELAY_S}, rt_priority: {harness.client_rt_priority()},"
    " ft_source: !OptoForceEthernetConfig"
    f" {{host: {harness.emulator_host()}, port: 49152,"
    f" stale_after_s: {harness.LOCK_STEP_FT_STALE_AFTER_S}}}}}}}"
)
#: kind → (duration, a word the stop message must contain). In lock step a tick waits up to
#: LOCK_STEP_PACKAGE_WAIT_S for its package, so frozen data is seen after 4 such waits: the stale
#: stream lasts well beyond that.
FAULTS = {
    "ft_dropout": ("", "F/T stale"),
    "ft_nan": ("", "F/T non-finite"),
    "ft_spike": (":0.2", "force limit"),
    "rtde_link_loss": ("", "link lost"),
    "stale_data": (":3.0", "RTDE data stale"),
    "protective_stop": ("", "protective stop"),
    "program_stopped": ("", "program not running"),
    "latency_jitter": (":2.0", "RTDE data stale"),
}
#: The kinds whose subject is the host's clock: run in real time, the others in lock step.
REAL_TIME_FAULTS = ("latency_jitter",)


def _run_app(command: list[str]) -> subprocess.CompletedProcess | None:
    """The app to its end, or None after RUN_TIMEOUT_S, printing where it hung: its threads'
    stacks (SIGUSR1, apps/cli.py) before it is killed."""
    proc = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)  # fmt: skip
    try:
        out, err = proc.communicate(timeout=RUN_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGUSR1)
        time.sleep(2.0)
        proc.kill()
        out, err = proc.communicate()
        print(f"run_task hung; its stderr, with every thread's stack:\n{err[-6000:]}")
        return None
    return subprocess.CompletedProcess(command, proc.returncode, out, err)


def run_with_fault(kind: str, out: Path) -> tuple[subprocess.CompletedProcess, str]:
    duration, _ = FAULTS[kind]
    real_time = kind in REAL_TIME_FAULTS
    fault = f"{kind}@{FAULT_AT_S}{duration}"
    override = STALE_OVERRIDE if real_time else harness.lock_step_override()
    command = [sys.executable, "-m", "apps.run_task", "--scenario", SCENARIO, "--method",
               "sg_ilc", "--iterations", "3", "--out", str(out), "--hardware", "--quiet",
               "--override", override]  # fmt: skip
    for attempt in range(2):
        with harness.emulator_process(
            "--scenario", SCENARIO, "--fault", fault, "--fault-clock", "stream",
            duration_s=300, start_timeout_s=30.0, stop_timeout_s=5.0, lock_step=not real_time,
        ) as log:  # fmt: skip
            done = _run_app(command)
            log_text = harness.read_log(log)
            if done is None:
                pytest.fail(f"run_task hung with {fault}\n{log_text}")
        log.unlink(missing_ok=True)
        # ur_rtde 1.6.5 itself sometimes dies of SIGSEGV in its reconnect thread after a link
        # loss (tests/test_hardware_interface.py; the supervisor records it, tested in
        # tests/test_bad_inputs.py), and a stop before the fault is injected is
        # the machine falling behind (seen with both cores kept busy: frozen RTDE data, or the
        # emulator's 100 ms watchdog expiring, while the client was starved). Neither says
        # anything about our code, so once more, into a fresh directory.
        crash = out / "client_fault.json"  # recorded by run_task's supervisor
        died = crash.is_file() and json.loads(crash.read_text())["iteration"] is not None
        if (not died and not harness.stopped_before_fault(kind, log_text)) or attempt:
            break
        shutil.rmtree(out, ignore_errors=True)
    return done, log_text


@pytest.mark.parametrize("kind", list(FAULTS))
def test_fault_stops_the_run_within_a_period_and_nothing_is_learned(
    kind: str, tmp_path: Path
) -> None:
    out = tmp_path / "run"
    done, log_text = run_with_fault(kind, out)
    context = f"{kind}: exit {done.returncode}\n{done.stderr[-3000:]}\n{log_text[-2000:]}"
    assert done.returncode == 3, context
    # The run's own line (its supervisor may add a note after it: apps/supervisor.py).
    lines = [line for line in done.stderr.splitlines() if line.startswith("run_task: ")]
    message = next((line for line in lines if not line.startswith("run_task: note:")), "")
    assert message.startswith("run_task: stopped at iteration 2: "), context
    assert FAULTS[kind][1] in message, context
    assert "Traceback" not in done.stderr, context

    record = json.loads((out / "checkpoint.json").read_text())
    assert record["iterations_completed"] == 2 and record["aborted"] == [2], record
    assert record["stopped_on_fault"] and FAULTS[kind][1] in record["faults"]["2"]
    digests = record["state_sha256"]
    assert digests[1] == digests[0] != record["initial_state_sha256"], record
    summary = json.loads((out / "summary.json").read_text())
    assert summary["hardware"] and summary["stopped_on_fault"]
    aborted = np.load(out / "aborted_2.npz")
    assert aborted["measured"].shape[1] == 3

    ticks = np.load(out / "hardware_ticks.npz")
    status, sent, host = ticks["status_bits"], ticks["servoj_sent"], ticks["host_time"]
    stopped_at = float(ticks["stopped_at"])
    # The stop sequence began within one period (slack for a loaded CI) of the last tick, which
    # is where the fault showed: a driver flag stops the arm in that tick (no servoJ), a
    # supervisor trip (force limit) right after it, before another tick runs.
    assert np.isfinite(stopped_at) and host[-1] <= stopped_at
    assert stopped_at - host[-1] < DT + 0.004, stopped_at - host[-1]
    assert np.all(status[:-1] == 0) and np.all(sent[:-1] > 0.5), (status[-3:], sent[-3:])
    if status[-1] > 0:
        assert sent[-1] < 0.5  # flagged: nothing commanded in that tick
