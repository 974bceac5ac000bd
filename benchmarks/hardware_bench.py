"""Hardware-mode benchmark (part of `make bench`): per-tick compute and control-period jitter of
the hardware rig (station/hardware_rig.py) over the real ur_rtde 1.6.5 client against the
loopback UR emulator whose arm is the station's MultibodyPlant.

    python -m benchmarks.hardware_bench [--episodes 3] [--repeats 2] [--rates 125 500]
                                        [--variants default rt]

For each rate, variant and repeat: `python -m apps.emulate_ur --scenario
station/scenarios/press_auto_reset.yaml --controller-version V` runs in one subprocess (V = 3.15
at 125 Hz, 5.11 at 500 Hz), and a client subprocess builds `build_hardware_rig` (SG-ILC, the
station reference, the scenario's own hardware section: OptoForce Ethernet from the emulator)
and runs `episodes` iterations with IterationRunner, halting on a fault as hardware mode does
(each: homing move, one trial, the learner's update). At 500 Hz the scenario's control_period_s
(and plant_config.time_step, which must divide it; the client does not simulate the plant) is 0.002,
and the frozen-clock limit the default 24 ms, 12 ticks (the emulator's own stream has gaps of a
few ticks at 500 Hz). Variants: `default`, rt_priority 0 and nothing real-time;
`rt`, the client's rt_priority 80 (the driver's ticking thread at SCHED_FIFO while it ticks;
ur_rtde's threads, its watchdog keeper and F/T receiver thread for the connection) and the
emulator at SCHED_FIFO 70 (a stand-in for a controller on its own real-time box); these pace on
the controller's stream (`pacing: rtde_stream`, the default), `rt_wait_period` is `rt` paced on
the host's clock (ur_rtde's initPeriod/waitPeriod) for comparison. At 500 Hz the
emulator (one Python process: its physics step of the contact model and its RTDE/F/T servers
share the GIL) falls behind in contact on this 2-core machine: an episode may end on a stale
F/T or frozen-clock trip, and the figures then cover the ticks before it (see `aborted`).
Emulator and client share the machine's cores, with whatever else runs there: every run reports
the load (machine busy cores over the run, the emulator's and the client's CPU, load average).

What is measured, from the driver's tick log (UrRtdeDriver.tick_log, perf_counter), over the
ticks inside the episodes (homing and the learner's update between episodes are not ticks):

- host_work (the whole controller tick): from the end of one tick's waitPeriod to the start of
  the next tick's waitPeriod, i.e. everything the client process does in one control period
  except the pacing wait: the driver's read of the controller (q, q̇, TCP pose, timestamp, safety
  bits, runtime state, isConnected), F/T poll, status flags and wrench, the evaluation of the
  supervised command (SafetySupervisor on the task-axis adapter's joint path lookup on the
  admittance command, which reads the learner's schedule and the reference), servoJ and
  kickWatchdog, then the remaining discrete updates of the step (supervisor latch, adapter IK
  state, admittance state), the loggers' publishes and the Simulator's own bookkeeping. The pairs
  across an episode boundary are left out (an episode's first tick has no wait). It also holds
  whatever time the OS gave to other processes and to the client's own threads (ur_rtde's
  receive thread, the F/T receiver thread) in that interval: on a loaded 2-core machine it is an
  upper bound of the compute.
- host_cpu: the same interval on the client's ticking-thread CPU clock (time.thread_time), i.e.
  without the time the OS gave to other processes or threads: the compute itself.
- driver_compute: the driver's own part (UrRtdeDriver `compute_s`: after waitPeriod/initPeriod
  to after servoJ + kickWatchdog; includes the upstream evaluation of the command through the
  supervisor, the adapter and the admittance, which the driver pulls), and driver_observe: its
  reading part (ur_rtde getters, F/T poll, status, wrench).
- period: the step between the ends of consecutive pacing waits (the pacing as the controller
  link sees it); jitter = |period - nominal|;
- ticks_reading_one_new_package (fraction), ticks_reading_no_new_package and
  ticks_skipping_a_package (counts): how many new controller packages each tick read, from
  the RTDE timestamps (one is what a learner needs: the same delay every tick and trial).

The client also reports the cost of each controller part, measured in-process after the
episodes on a copy of the rig's context from the end of the last episode that was not aborted
(`parts_us`, median µs: the state marked changed and the time moved before each sample so that
no cache serves it, the part's inputs evaluated untimed, only the part itself timed; no I/O), and
`controller_compute_us`, the per-tick compute of those parts together (sample k of each part
summed, p50 / p99 / max): what the controllers cost a tick without ur_rtde's I/O, the loggers
and the Simulator's own bookkeeping, which `host_cpu` holds. Both `warm` (one part's samples
back to back: the least it costs) and `cold` (each sample after a sleep of one control period,
as the loop runs them after its pacing wait; `cold_cpu` on the thread's CPU clock), because on
this machine a part costs several times more cold than warm (e.g. the task-axis measurement
~8 µs warm, ~55 µs after a 7 ms sleep). Nothing is asserted: the figures are printed as JSON.

The `pinned` variant runs the emulator on the machine's last core and the client on its first
(sched_setaffinity; nothing real-time): a stand-in for a controller on its own computer, as the
UR's is, without needing a real-time scheduling limit. `physics_core` gives the last core to the
emulator's physics process alone (`apps.emulate_ur --physics-core`), its servers and the client
sharing the others.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from emulator.port_lock import emulator_port_lock
from station.hardware.tick_log import packages_per_tick, tick_intervals

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = "station/scenarios/press_auto_reset.yaml"
METHOD = "sg_ilc"
VERSIONS = {125: "3.15", 500: "5.11"}
#: The emulator's fixed ports: a bench run and the emulator tests (other engineers' pytest
#: runs) take turns on them through emulator_port_lock.
EMULATOR_PORTS = (30004, 29999, 30003)
EMULATOR_START_TIMEOUT_S = 30.0
CLIENT_TIMEOUT_S = 120.0
#: variant: (the client's HardwareConfig.rt_priority, the emulator's SCHED_FIFO priority (0
#: none), what has the last core to itself ("": nothing, "emulator", "physics": the emulator's
#: physics process), the client's pacing)
VARIANTS = {
    "default": (0, 0, "", "rtde_stream"),
    "rt": (80, 70, "", "rtde_stream"),
    "pinned": (0, 0, "emulator", "rtde_stream"),
    "physics_core": (0, 0, "physics", "rtde_stream"),
    "rt_wait_period": (80, 70, "", "wait_period"),
}
VARIANT_NOTES = {
    "default": "rt_priority 0 (the default): nothing real-time",
    "rt": "rt_priority 80: the driver's ticking thread at SCHED_FIFO 80 while it ticks, ur_rtde's "
    "threads, the watchdog keeper and the F/T receiver for the whole connection; the emulator "
    "at SCHED_FIFO 70 (a stand-in for a controller on its own real-time box)",
    "pinned": "rt_priority 0; the client on the first core, the emulator on the last "
    "(a stand-in for a controller on its own computer)",
    "physics_core": "rt_priority 0; the emulator's physics process on the last core alone, its "
    "servers and the client on the others",
    "rt_wait_period": "as rt, but paced on the host's clock (pacing: wait_period, ur_rtde's "
    "initPeriod/waitPeriod) instead of the controller's stream (the default, rtde_stream)",
}
PART_REPEATS = 2000
PART_COLD_REPEATS = 300


# ======================================================================= the client (child process)


def _percentiles(values: np.ndarray, scale: float = 1e3) -> dict[str, float]:
    if values.size == 0:
        return {}
    p50, p99 = np.percentile(values, [50, 99])
    return {
        "p50": float(p50 * scale),
        "p99": float(p99 * scale),
        "max": float(values.max() * scale),
        "n": int(values.size),
    }


def _tick_figures(log: dict[str, np.ndarray], dt: float) -> dict:
    """The figures of the docstring from a tick log, in ms."""
    intervals = tick_intervals(log)
    period = intervals["paced_period"]
    jitter = np.abs(period - dt)
    out = {
        "host_work_ms": _percentiles(intervals["host_work"]),
        "host_cpu_ms": _percentiles(intervals["host_cpu"]),
        "driver_compute_ms": _percentiles(intervals["compute"]),
        "driver_observe_ms": _percentiles(intervals["observe"]),
        "period_ms": _percentiles(period),
        "jitter_ms": _percentiles(jitter),
    }
    if period.size:
        out["period_ms"]["mean"] = float(period.mean() * 1e3)
        out["periods_over_nominal_plus_1ms"] = int(np.sum(jitter > 1e-3))
    # The longest run of ticks that saw the same controller timestamp (the emulator's stream
    # gaps; the driver flags TIMESTAMP_FROZEN past stale_cycles).
    stamps = log["rtde_timestamp"]
    run = longest = 0
    for repeated in stamps[1:] == stamps[:-1]:
        run = run + 1 if repeated else 0
        longest = max(longest, run)
    out["rtde_frozen_ticks_max"] = longest
    # How many new controller packages each tick read (1 is the aim: `pacing: rtde_stream`
    # ticks on them; a host-clock pacing near the packages' phase reads some twice (0 new) and
    # misses others (2)). Steps of 10+ periods are the pauses between episodes.
    steps = packages_per_tick(stamps, dt)
    steps = steps[steps < 10]
    if steps.size:
        out["ticks_reading_one_new_package"] = float(np.mean(steps == 1))
        out["ticks_reading_no_new_package"] = int(np.sum(steps == 0))
        out["ticks_skipping_a_package"] = int(np.sum(steps >= 2))
    return out


def _part_costs(rig, root, period_s: float) -> tuple[dict[str, dict[str, float]], dict]:
    """What each controller part costs in one tick, on a context holding the state at the end
    of the last episode that was not aborted (no I/O).

    Before every sample the discrete state of the whole Diagram is marked changed and the time
    moved on (so no cache serves it), then the part's inputs are evaluated untimed and only the
    part itself is timed, on the wall clock and on the thread's CPU clock. Two ways:

    - warm: `PART_REPEATS` samples of one part back to back, its code and data in the CPU's
      caches (the least it can cost);
    - cold: `PART_COLD_REPEATS` samples, each after a sleep of one control period, as in the
      loop, where the parts run after the pacing wait and after each other (and the other
      processes' work) has evicted them from the caches.

    Returns the per-part medians (µs, `warm`, `cold`, `cold_cpu`; and `cold_cpu_p99`, the
    part's own tail, e.g. the differential IK's alone against the 0.5 ms target) and the per-tick
    compute of the issue's list (task-axis adapter, admittance with its schedule row, safety, IK;
    plus the reference): sample k of every part summed, p50 / p99 / max in µs, for each way.
    """
    adapter = rig.adapter
    # The joint command: the path's lookup, or the differential IK on the target pose (which
    # only it reads every tick).
    if adapter.HasSubsystemNamed("joint_path"):
        joints, label, target = adapter.GetSubsystemByName("joint_path"), "joint path", {}
    else:
        joints, label = adapter.GetSubsystemByName("diff_ik"), "differential IK"
        target = {
            "task-axis target (X_WT_desired output)": (
                adapter.GetSubsystemByName("task_axis_target"),
                "X_WT_desired",
            )
        }
    parts = {
        "reference (output)": (rig.diagram.GetSubsystemByName("reference"), "reference"),
        "admittance (command output)": (rig.admittance, "command"),
        "admittance (update)": (rig.admittance, None),
        "task-axis measurement (measured output)": (adapter.measurement, "measured"),
        **target,
        f"{label} (joint_positions output)": (joints, "joint_positions"),
        f"{label} (update)": (joints, None),
        # One cached evaluation gives its outputs and its next state (the update copies it).
        "safety supervisor (evaluation: outputs + next state)": (
            rig.interface.supervisor,
            "tripped",
        ),
    }
    ways = {"warm": (PART_REPEATS, 0.0), "cold": (PART_COLD_REPEATS, period_s)}
    costs: dict[str, dict[str, float]] = {}
    per_tick = {
        "warm": np.zeros(PART_REPEATS),
        "cold": np.zeros(PART_COLD_REPEATS),
        "cold_cpu": np.zeros(PART_COLD_REPEATS),
    }
    t0, sample = root.get_time(), itertools.count()
    for name, (system, port) in parts.items():
        context = system.GetMyContextFromRoot(root)
        # The IK integrator's X_WE_desired is a deprecated alias of X_AE_desired (unconnected;
        # asking it for a value prints Drake's deprecation warning).
        inputs = [
            system.get_input_port(i, warn_deprecated=False) for i in range(system.num_input_ports())
        ]
        inputs = [port_in for port_in in inputs if port_in.get_name() != "X_WE_desired"]
        costs[name] = {}
        for way, (repeats, sleep_s) in ways.items():
            wall, cpu = np.empty(repeats), np.empty(repeats)
            for k in range(repeats):
                if sleep_s:
                    time.sleep(sleep_s)
                root.SetTime(t0 + next(sample) * 1e-6)
                root.get_mutable_discrete_state()  # marks every state-dependent value stale
                for port_in in inputs:
                    if port_in.HasValue(context):
                        port_in.EvalAbstract(context)
                cpu0, wall0 = time.thread_time_ns(), time.perf_counter_ns()
                if port is None:
                    system.EvalUniquePeriodicDiscreteUpdate(context)
                else:
                    system.GetOutputPort(port).EvalAbstract(context)
                wall[k] = (time.perf_counter_ns() - wall0) / 1e3
                cpu[k] = (time.thread_time_ns() - cpu0) / 1e3
            costs[name][way] = float(np.median(wall))
            per_tick[way] += wall
            if way == "cold":
                costs[name]["cold_cpu"] = float(np.median(cpu))
                costs[name]["cold_cpu_p99"] = float(np.percentile(cpu, 99))
                per_tick["cold_cpu"] += cpu
    return costs, {way: _percentiles(v, scale=1.0) for way, v in per_tick.items()}


def client(rate: int, episodes: int, rt_priority: int = 0, pacing: str = "rtde_stream") -> dict:
    """Build the hardware rig against the running emulator, run `episodes`, report."""
    import dataclasses

    from station.experiment import build_rig, resolve_scenario, station_job
    from station.iteration_runner import IterationRunner

    dt = 1.0 / rate
    faster = f"{{control_period_s: {dt}, plant_config: {{time_step: {dt}}}}}"
    scenario, source = resolve_scenario(SCENARIO, "" if rate == 125 else faster)
    # The scenario's own hardware section (what `--hardware` runs), at this rate.
    config = dataclasses.replace(
        scenario.hardware_interface,
        controller_rate_hz=float(rate),
        rt_priority=rt_priority,
        pacing=pacing,
    )
    robot = dataclasses.replace(scenario, hardware=True, hardware_interface=config)
    rig = build_rig(station_job(robot, source, METHOD, episodes))
    cpu_start, wall = time.process_time(), time.perf_counter()
    try:
        # As in hardware mode (station/experiment.py): a fault stops the arm at the step it
        # appears, which puts the rig's fault check in every step.
        runner = IterationRunner(rig)
        # The parts are timed on the state of the last episode that ran to its end: after a
        # stop the admittance state may hold the NaN of a faulted reading, which Drake's IK
        # refuses (the stopped rig never evaluates it again).
        clean: list = []

        def keep_clean(k: int, episode, rmse) -> None:
            if not episode.aborted:
                clean[:] = [runner.context.Clone()]

        result = runner.run(episodes, on_iteration=keep_clean)
        wall = time.perf_counter() - wall
        cpu = time.process_time() - cpu_start
        driver = rig.interface.driver
        out = {
            "rate_hz": rate,
            "rt_priority": rt_priority,
            "pacing": pacing,
            "rt_error": getattr(driver, "rt_error", ""),
            "episodes": episodes,
            "aborted": result.aborted,
            "message": rig.status_fault(runner.context),
            "rmse_position": [float(v) for v in result.rmse["position"]],
            "wall_s": wall,
            "client_cpu_s": cpu,
            "ticks": int(driver.servoj_count),
            "stale_cycles": config.frozen_tick_limit,
            **_tick_figures(driver.tick_log(), dt),
        }
        if clean:
            out["parts_us"], out["controller_compute_us"] = _part_costs(rig, clean[0], dt)
        return out
    finally:
        rig.close()


# ======================================================================= the parent


def _cpu_seconds(pid: int) -> float:
    """utime + stime of a process (and its reaped children), s; NaN if it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    ticks = os.sysconf("SC_CLK_TCK")
    return sum(int(v) for v in fields[11:15]) / ticks


def _machine_busy() -> tuple[float, float]:
    """(busy, total) jiffies of all cores, from /proc/stat."""
    values = [int(v) for v in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    idle = values[3] + values[4]
    return float(sum(values) - idle), float(sum(values))


def _wait_ports_free(timeout_s: float = 300.0) -> None:
    """Wait until nothing listens on the emulator's ports (an emulator started by hand takes
    them without the lock)."""
    deadline = time.monotonic() + timeout_s
    while True:
        busy = []
        for port in EMULATOR_PORTS:
            with socket.socket() as probe:
                probe.settimeout(0.2)
                if probe.connect_ex(("127.0.0.1", port)) == 0:
                    busy.append(port)
        if not busy:
            return
        if time.monotonic() > deadline:
            raise TimeoutError(f"ports {busy} stayed in use for {timeout_s:g} s")
        time.sleep(0.5)


def _placement(rt_priority: int, cores: set[int] | None) -> Callable[[], None] | None:
    """A subprocess `preexec_fn` that puts the child at SCHED_FIFO `rt_priority` (0: leave it)
    and on `cores` (None: any); None when there is nothing to do. Its threads inherit both."""
    if rt_priority <= 0 and not cores:
        return None

    def place() -> None:
        if rt_priority > 0:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
        if cores:
            os.sched_setaffinity(0, cores)

    return place


@contextlib.contextmanager
def _emulator(
    version: str,
    duration_s: float,
    rt_priority: int = 0,
    cores: set[int] | None = None,
    physics_core: int | None = None,
) -> Iterator[tuple[subprocess.Popen, Path]]:
    """The emulator until it serves; always stopped. Yields it and its log (removed after).
    With `rt_priority` it runs at SCHED_FIFO, with `cores` on those cores only (_placement),
    with `physics_core` its physics process on that core alone (apps.emulate_ur --physics-core)."""
    _wait_ports_free()
    with tempfile.NamedTemporaryFile("w+", suffix=".log", delete=False) as log:
        log_path = Path(log.name)
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "apps.emulate_ur",
                "--scenario",
                SCENARIO,
                "--controller-version",
                version,
                "--duration",
                str(duration_s),
                *(["--physics-core", str(physics_core)] if physics_core is not None else []),
            ],
            cwd=ROOT,
            stdout=log,
            stderr=subprocess.STDOUT,
            preexec_fn=_placement(rt_priority, cores),  # noqa: PLW1509 - no threads yet
        )
        try:
            deadline = time.monotonic() + EMULATOR_START_TIMEOUT_S
            while "emulator on 127.0.0.1" not in log_path.read_text():
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"emulator did not start:\n{log_path.read_text()}")
                time.sleep(0.05)
            yield proc, log_path
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=3.0)
            log_path.unlink(missing_ok=True)


def run_once(rate: int, episodes: int, variant: str) -> dict:
    """One emulator + client pair; the client's figures plus the load during the run."""
    client_rt, emulator_rt, alone, pacing = VARIANTS[variant]
    last = (os.cpu_count() or 1) - 1
    emulator_cores, client_cores, physics_core = None, None, None
    if alone == "emulator" and last > 0:
        emulator_cores, client_cores = {last}, {0}
    elif alone == "physics" and last > 0:
        physics_core, client_cores = last, set(range(last))
    load_before = os.getloadavg()
    with (
        emulator_port_lock(600.0),
        _emulator(
            VERSIONS[rate], CLIENT_TIMEOUT_S + 30.0, emulator_rt, emulator_cores, physics_core
        ) as (emu, emu_log),
    ):
        emu_cpu0, (busy0, total0) = _cpu_seconds(emu.pid), _machine_busy()
        started = time.perf_counter()
        command = [sys.executable, "-m", "benchmarks.hardware_bench", "client"]
        try:
            done = subprocess.run(
                [*command, str(rate), str(episodes), str(client_rt), pacing],
                cwd=ROOT,
                capture_output=True,
                text=True,
                timeout=CLIENT_TIMEOUT_S,
                preexec_fn=_placement(0, client_cores),  # noqa: PLW1509 - no threads yet
            )
        except subprocess.TimeoutExpired:
            return {"rate_hz": rate, "error": f"client hung (killed after {CLIENT_TIMEOUT_S} s)"}
        wall = time.perf_counter() - started
        emu_cpu, (busy1, total1) = _cpu_seconds(emu.pid) - emu_cpu0, _machine_busy()
        emu_text = emu_log.read_text()
    lines = [line for line in done.stdout.splitlines() if line.startswith("{")]
    if done.returncode != 0 or not lines:
        tail = "\n".join(done.stderr.splitlines()[-5:])
        return {"rate_hz": rate, "error": f"client failed ({done.returncode}): {tail}"}
    result = json.loads(lines[-1])
    if result["aborted"] or result["message"]:
        # What the emulator saw (faults, watchdog, stops), to explain an aborted episode.
        notes = ("watchdog", "stop", "fault", "STOPPED")
        result["emulator_log"] = [x for x in emu_text.splitlines() if any(n in x for n in notes)]
    cores = os.cpu_count() or 1
    result["load"] = {
        "loadavg_1min_before": load_before[0],
        "machine_busy_cores": cores * (busy1 - busy0) / max(total1 - total0, 1.0),
        "emulator_cpu_cores": emu_cpu / wall,
        "client_cpu_cores": result["client_cpu_s"] / result["wall_s"],
        "cores": cores,
    }
    return result


def _best_of(runs: list[dict]) -> dict:
    """The best (lowest) figure of each statistic over the repeats."""
    good = [r for r in runs if "error" not in r]
    best: dict = {}

    def lowest(stats: list[dict]) -> dict:
        return {s: min(x[s] for x in stats) for s in ("p50", "p99", "max")}

    for key in (
        "host_work_ms",
        "host_cpu_ms",
        "driver_compute_ms",
        "driver_observe_ms",
        "period_ms",
        "jitter_ms",
    ):
        stats = [r[key] for r in good if r.get(key)]
        if stats:
            best[key] = lowest(stats)
    computes = [r["controller_compute_us"] for r in good if r.get("controller_compute_us")]
    if computes:
        best["controller_compute_us"] = {
            way: lowest([c[way] for c in computes]) for way in computes[0]
        }
    return best


def hardware_figures(
    episodes: int = 3, repeats: int = 2, rates=(125, 500), variants=tuple(VARIANTS)
) -> dict:
    """The figures of the docstring for each rate and variant: every repeat, and the best."""
    out = {}
    for rate in rates:
        for variant in variants:
            runs = [run_once(rate, episodes, variant) for _ in range(repeats)]
            out[f"{rate}Hz_{variant}"] = {
                "controller_version": VERSIONS[rate],
                "variant": VARIANT_NOTES[variant],
                "best_of": _best_of(runs),
                "runs": runs,
            }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--rates", type=int, nargs="+", default=[125, 500], choices=[125, 500])
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    args = parser.parse_args()
    figures = hardware_figures(args.episodes, args.repeats, args.rates, args.variants)
    print(json.dumps(figures, indent=2))


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "client":
        args = [int(v) for v in sys.argv[2:5]]
        print(json.dumps(client(*args, *sys.argv[5:6])), flush=True)
    else:
        main()
