"""Every emulated fault at two times, several runs each, through the user's command.

    python -m benchmarks.fault_study [--runs 3] [--kinds KIND ...] [--out DIR] [--lock-step]

For each fault kind of the UR emulator (emulator/faults.py) and each time
(FAULT_TIMES: in the first iteration's trial and in the second's), starts
`apps.emulate_ur --fault KIND@T` and runs `apps.run_task --hardware` (three SG-ILC iterations of
the button, the wide staleness limits of a dry run) against it, and checks what a user relies on:
exit 3, the one line naming the cause, a resumable run directory with the fault recorded
(checkpoint.json's faults), the stop's own record (stop.json) and its duration within
STOP_BOUND_S, no hang (RUN_TIMEOUT_S) and no crash; then resumes the first run of each row
against a fresh emulator without the fault, which must finish the run and exit 0. Prints one row
per (kind, time).

The fault's time counts the seconds the client streams servoJ (`apps.emulate_ur --fault-clock
stream`), so it lands at the same point of a trial whatever the learning between trials takes.
--lock-step runs the emulator in lock step (apps.emulate_ur --lock-step, the client with the
lock-step override of a dry run) for every kind but latency_jitter, whose subject is the host's
clock: its times count the lock-stepped seconds, so a run sees the same arm whatever the
machine's load. The emulator takes its port lock (emulator/port_lock.py), so
the study waits for a test or a benchmark that holds it.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from emulator.faults import FAULT_KINDS
from emulator.port_lock import emulator_port_lock
from station.hardware.rtde_link import STOP_BOUND_S

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = "station/scenarios/press_auto_reset.yaml"
#: Stream times of the fault (s; each iteration is a ~0.2 s homing move and its 2 s trial): in
#: the first iteration's trial, and early in the second's (tests/test_hardware_faults.py).
FAULT_TIMES = {"first iteration": 1.0, "second iteration": 2.9}
#: How long a fault lasts, where it has a duration; in lock step a tick waits up to 0.3 s for a
#: package, so frozen data is seen only after about 1.2 s.
DURATIONS = {"ft_spike": ":0.2", "stale_data": ":1.0", "latency_jitter": ":2.0"}
LOCK_STEP_DURATIONS = {**DURATIONS, "stale_data": ":3.0"}
#: The kinds whose subject is the host's clock: real time even with --lock-step.
REAL_TIME_KINDS = ("latency_jitter",)
RUN_TIMEOUT_S = 90.0
DT = 0.008
STALE_OVERRIDE = (
    f"{{hardware_interface: {{stale_cycles: {math.ceil(0.048 / DT - 1e-9)}, max_data_delay_s: 0.08,"
    " ft_source: !OptoForceEthernetConfig {host: 127.0.0.1, port: 49152, stale_after_s: 0.05}}}"
)
LOCK_STEP_OVERRIDE = (
    "{hardware_interface: {emulator_lock_step: true, watchdog_min_frequency_hz: 1.0, ft_source:"
    " !OptoForceEthernetConfig {host: 127.0.0.1, port: 49152, stale_after_s: 0.5}}}"
)


def _emulator(fault: str | None, lock_step: bool, log: Path) -> subprocess.Popen | None:
    """The emulator, once it serves (None if it did not start)."""
    args = ["--fault", fault] if fault else []
    with log.open("w") as stream:
        emulator = subprocess.Popen(
            [sys.executable, "-m", "apps.emulate_ur", "--scenario", SCENARIO, *args,
             "--fault-clock", "stream", *(["--lock-step"] if lock_step else []),
             "--duration", "120"],
            cwd=ROOT, stdout=stream, stderr=subprocess.STDOUT,
        )  # fmt: skip
    deadline = time.monotonic() + 30.0
    while "emulator on 127.0.0.1" not in log.read_text():
        if emulator.poll() is not None or time.monotonic() > deadline:
            emulator.kill()
            emulator.wait()
            return None
        time.sleep(0.05)
    return emulator


def resume_run(out: Path, lock_step: bool) -> str:
    """`run_task --resume` of a stopped run against an emulator without the fault: its exit."""
    emulator = _emulator(None, lock_step, out.parent / f"{out.name}.resume.log")
    if emulator is None:
        return "emulator did not start"
    try:
        done = subprocess.run(
            [sys.executable, "-m", "apps.run_task", "--resume", str(out), "--iterations", "3",
             "--quiet"], cwd=ROOT, capture_output=True, text=True, timeout=RUN_TIMEOUT_S,
        )  # fmt: skip
    except subprocess.TimeoutExpired:
        return "hang"
    finally:
        emulator.kill()
        emulator.wait()
    return f"exit {done.returncode}"


def one_run(kind: str, at_s: float, out: Path, lock_step: bool) -> dict:
    """One emulator and one client run; what came of it."""
    durations = LOCK_STEP_DURATIONS if lock_step else DURATIONS
    fault = f"{kind}@{at_s}{durations.get(kind, '')}"
    out.parent.mkdir(parents=True, exist_ok=True)
    emulator = _emulator(fault, lock_step, out.parent / f"{out.name}.emulator.log")
    if emulator is None:
        return {"outcome": "emulator did not start", "wall_s": math.nan}
    try:
        command = [sys.executable, "-m", "apps.run_task", "--scenario", SCENARIO, "--method",
                   "sg_ilc_prior", "--iterations", "3", "--hardware", "--quiet", "--out", str(out),
                   "--override", LOCK_STEP_OVERRIDE if lock_step else STALE_OVERRIDE]  # fmt: skip
        start = time.perf_counter()
        try:
            done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True,
                                  timeout=RUN_TIMEOUT_S)  # fmt: skip
        except subprocess.TimeoutExpired:
            return {"outcome": "hang", "wall_s": RUN_TIMEOUT_S}
        wall = time.perf_counter() - start
    finally:
        emulator.kill()
        emulator.wait()
    lines = [line for line in done.stderr.splitlines() if line.startswith("run_task: ")]
    record = out / "checkpoint.json"
    faults = json.loads(record.read_text())["faults"] if record.is_file() else {}
    stop = json.loads((out / "stop.json").read_text()) if (out / "stop.json").is_file() else {}
    crashed = (out / "client_fault.json").is_file()
    clean = (
        done.returncode == 3
        and bool(lines)
        and lines[0].startswith("run_task: stopped")
        and "Traceback" not in done.stderr
        and bool(faults)
        and bool(stop)
        and stop["duration_s"] <= STOP_BOUND_S
    )
    outcome = "clean" if clean else ("crash recorded" if crashed else f"exit {done.returncode}")
    return {
        "outcome": outcome,
        "wall_s": wall,
        "stop_s": stop.get("duration_s", math.nan),
        "iteration": next(iter(faults), "-"),
        "line": lines[0][:90] if lines else "",
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--kinds", nargs="+", default=list(FAULT_KINDS), choices=list(FAULT_KINDS))
    parser.add_argument("--out", type=Path, default=None, help="keep the run directories here")
    parser.add_argument("--lock-step", action="store_true", help="lock step (module docstring)")
    args = parser.parse_args(argv)
    root = args.out or Path(tempfile.mkdtemp(prefix="fault_study_"))
    print("| fault | time | clean | outcomes | stopped at iteration | stop (s), max | wall (s) |"
          " resumed |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for kind in args.kinds:
        lock_step = args.lock_step and kind not in REAL_TIME_KINDS
        for label, at_s in FAULT_TIMES.items():
            with emulator_port_lock(timeout_s=3600.0):
                runs = [one_run(kind, at_s, root / f"{kind}_{at_s}_{k}", lock_step)
                        for k in range(args.runs)]  # fmt: skip
                resumed = resume_run(root / f"{kind}_{at_s}_0", lock_step)
            clean = sum(r["outcome"] == "clean" for r in runs)
            outcomes = ", ".join(sorted({r["outcome"] for r in runs}))
            stops = [r["stop_s"] for r in runs if not math.isnan(r.get("stop_s", math.nan))]
            where = ", ".join(sorted({str(r.get("iteration", "-")) for r in runs}))
            walls = "/".join(f"{r['wall_s']:.0f}" for r in runs)
            stop = max(stops, default=math.nan)
            mode = "lock step" if lock_step else "real time"
            print(f"| {kind} | {label} ({at_s:g} s, {mode}) | {clean} of {len(runs)} | {outcomes} |"
                  f" {where} | {stop:.2f} | {walls} | {resumed} |", flush=True)  # fmt: skip
    print(f"run directories: {root}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
