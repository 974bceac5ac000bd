"""Tests of the hardware interface (station/hardware/interface.py, config.py).

Two kinds:
- in-process, with fake ur_rtde objects and a fake F/T source (no sockets): the tick logic, the
  exact tick a fault shows in `station.status`, the stop sequence, calibration, compensation;
- end to end with the real ur_rtde 1.6.5 against the loopback emulator (`apps.emulate_ur`).
  The emulator runs in a subprocess, and so does each client scenario (`client_*` below, run as
  `python tests/test_hardware_interface.py NAME [ARGS]`, printing one JSON line): ur_rtde's
  constructors hold the GIL and `RTDEReceiveInterface()` blocks without timeout, so a hung
  client is killed by `subprocess.run(timeout=...)`. The emulator's ports are fixed: the lock
  file of tests/test_ur_emulator.py serialises both files across pytest processes.
"""

import dataclasses
import json
import math
import os
import re
import sys
import threading
import time
import warnings
from pathlib import Path

import emulator_harness as harness
import numpy as np
import pytest
from emulator_harness import port_lock
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, Context, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput

from station.hardware import bounded_call, homing, pacing
from station.hardware import ft_drivers as ft
from station.hardware import interface as hi
from station.hardware import rtde_link as rl
from station.hardware import rtde_status as rs
from station.hardware import tick_log as tl
from station.hardware.config import (
    HardwareConfig,
    HardwareConfigError,
    RtdeFlags,
    load_hardware_config,
    rtde_flag_bits,
    validate_hardware_config,
)
from station.hardware.connection import KICK_AFTER_IDLE_SHARE
from systems import safety_supervisor as ss
from systems import ur5_kinematics

ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
CLIENT_TIMEOUT_S = 25.0
HOME = np.array([0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0])
CONTRACT_INPUTS = {"ur5.position": 6}
CONTRACT_OUTPUTS = {
    "ur5.position_measured": 6,
    "ur5.velocity_estimated": 6,
    "ur5.state_estimated": 12,
    "ft.wrench": 6,
    "station.status": ss.STATUS_SIZE,
}


class JointRamp(LeafSystem):
    """Command q0 + [speed·t, 0, ...]; q0 is a parameter set after Initialize (the measured
    start), so that changing it invalidates the cached command."""

    def __init__(self, speed: float) -> None:
        super().__init__()
        self.speed = speed
        self._q0 = self.DeclareNumericParameter(BasicVector(np.full(6, np.nan)))
        self.DeclareVectorOutputPort("q", 6, self._calc)

    def set_start(self, context: Context, q0: np.ndarray) -> None:
        context.get_mutable_numeric_parameter(self._q0).SetFromVector(q0)

    def _calc(self, context: Context, output) -> None:
        q0 = context.get_numeric_parameter(self._q0).get_value()
        output.SetFromVector(q0 + np.r_[self.speed * context.get_time(), np.zeros(5)])


def build_rig(interface: hi.HardwareInterface, speed: float = 0.1):
    """interface + a joint-0 ramp + loggers; returns (simulator, ramp, loggers)."""
    builder = DiagramBuilder()
    builder.AddSystem(interface)
    ramp = builder.AddSystem(JointRamp(speed))
    builder.Connect(ramp.get_output_port(), interface.GetInputPort("ur5.position"))
    dt = interface.config.control_period_s
    loggers = {
        "q": LogVectorOutput(interface.GetOutputPort("ur5.position_measured"), builder, dt),
        "command": LogVectorOutput(ramp.get_output_port(), builder, dt),
        "wrench": LogVectorOutput(interface.GetOutputPort("ft.wrench"), builder, dt),
        "status": LogVectorOutput(interface.GetOutputPort("station.status"), builder, dt),
    }
    simulator = Simulator(builder.Build())
    return simulator, ramp, loggers


def start(simulator: Simulator, interface: hi.HardwareInterface, ramp: JointRamp) -> np.ndarray:
    """Initialize (connects) and start the ramp at the measured joints."""
    simulator.Initialize()
    context = interface.GetMyContextFromRoot(simulator.get_context())
    q0 = interface.GetOutputPort("ur5.position_measured").Eval(context).copy()
    ramp.set_start(ramp.GetMyMutableContextFromRoot(simulator.get_mutable_context()), q0)
    return q0


# ======================================================================= client scenarios
# (child processes; ur_rtde is imported only there, by the interface)


def _timed_connector(times: dict):
    def connector(config: HardwareConfig):
        times["connect_start"] = time.perf_counter()
        handles = rl.connect_ur_rtde(config)
        times["connected"] = time.perf_counter()
        return handles

    return connector


def _emulated_config(rate: float = 125.0, *, wide: bool = False) -> HardwareConfig:
    """The loopback robot at `rate`; `wide`: the harness's wide staleness limits (RTDE and F/T)."""
    config = HardwareConfig(
        controller_rate_hz=rate,
        ft_source=ft.OptoForceEthernetConfig(port=49152),
        rt_priority=harness.client_rt_priority(),
    )
    config = harness.at_emulator_host(config)
    if wide:
        config.stale_cycles = harness.wide_stale_cycles(rate)
        config.max_data_delay_s = harness.WIDE_DATA_DELAY_S
        config.ft_source.stale_after_s = harness.WIDE_FT_STALE_AFTER_S
    return config


def client_nominal(seconds: str = "1.0", rate: str = "125") -> dict:
    """Ramp joint 0 at 0.1 rad/s for `seconds`; report tracking, wrench, status, timing."""
    config = _emulated_config(float(rate), wide=True)
    times: dict = {}
    interface = hi.MakeHardwareInterface(config, connector=_timed_connector(times))
    simulator, ramp, loggers = build_rig(interface, speed=0.1)
    q0 = start(simulator, interface, ramp)
    wall = time.perf_counter()
    simulator.AdvanceTo(float(seconds))
    wall = time.perf_counter() - wall
    root = simulator.get_context()
    logs = {name: log.FindLog(root).data().T for name, log in loggers.items()}
    stats = interface.driver.tick_stats()
    tick_log = interface.driver.tick_log()
    stamps = tick_log["rtde_timestamp"]
    message = interface.fault_message(root)
    interface.close()
    dt = config.control_period_s
    # The measured joint lags the command by one tick plus the emulated servo's 20 ms.
    # (The loggers' first sample is taken in Initialize, before the ramp's start is set.)
    lag = logs["command"][1:-1, 0] - logs["q"][2:, 0]
    return {
        "q0": q0.tolist(),
        "q_end": logs["q"][-1].tolist(),
        "command_end": logs["command"][-1].tolist(),
        "max_lag": float(np.max(np.abs(lag))),
        "wrench_finite": bool(np.all(np.isfinite(logs["wrench"][1:]))),
        "status_max": float(np.max(logs["status"])),
        "message": message,
        "servoj_count": interface.driver.servoj_count,
        "ticks_expected": int(round(float(seconds) / dt)),
        "wall_s": wall,
        "stats": stats,
        "stop_events": [list(map(str, e)) for e in interface.driver.link.stop_events],
        "stop_reason": interface.driver.stop_reason,
        "detected_period": interface.driver.link.detected_controller_period_s,
        "package_steps": np.round(np.diff(stamps) / dt).astype(int).tolist(),
        "tick_periods_s": np.diff(tick_log["host_time"]).tolist(),
    }


def client_fault(seconds: str = "1.5") -> dict:
    """Ramp until the emulator's fault stops it; report how and when it was seen."""
    config = _emulated_config()
    config.safety.max_force = 60.0
    times: dict = {}
    interface = hi.MakeHardwareInterface(config, connector=_timed_connector(times))
    simulator, ramp, loggers = build_rig(interface, speed=0.05)
    start(simulator, interface, ramp)
    simulator.AdvanceTo(float(seconds))
    root = simulator.get_context()
    driver = interface.driver
    log = driver.tick_log()
    flagged = np.flatnonzero(log["status_bits"] > 0)
    first = int(flagged[0]) if flagged.size else -1
    sent_after = int(np.sum(log["servoj_sent"][first:])) if first >= 0 else -1
    status_log = loggers["status"].FindLog(root).data().T
    result = {
        "first_flag_tick": first,
        "ticks": len(log["host_time"]),
        "status_bits_at_flag": int(log["status_bits"][first]) if first >= 0 else 0,
        "status_bits_before": int(log["status_bits"][first - 1]) if first > 0 else -1,
        "flag_names": ss.fault_names(status_log[-1]),
        "servoj_sent_from_flag": sent_after,
        "tick_gap_at_flag": float(log["host_time"][first] - log["host_time"][first - 1])
        if first > 0
        else -1.0,
        "rtde_step_at_flag": float(log["rtde_timestamp"][first] - log["rtde_timestamp"][first - 1])
        if first > 0
        else -1.0,
        # Fault times count from the script upload, inside the connector: after its start,
        # before its end (which a busy machine delays by more than 10 ms).
        "flag_after_connect_s": float(log["host_time"][first] - times["connected"])
        if first >= 0
        else -1.0,
        "flag_after_connect_start_s": float(log["host_time"][first] - times["connect_start"])
        if first >= 0
        else -1.0,
        "stop_reason": driver.stop_reason,
        "stop_events": [list(map(str, e)) for e in driver.link.stop_events],
        "stop_duration_s": driver.link.stop_duration_s,
        "message": interface.fault_message(root),
        "supervisor_tripped": bool(
            interface.supervisor.is_tripped(interface.supervisor.GetMyContextFromRoot(root))
        ),
        "servoj_count": driver.servoj_count,
    }
    # Re-initialising (as the iteration runner does) must not resume.
    simulator.Initialize()
    result["resumed_after_initialize"] = driver.connected
    result["message_after_initialize"] = interface.fault_message(root)
    return result


def client_rate_mismatch() -> dict:
    """Ask for 500 Hz from the CB3 emulator: the rate check must refuse it."""
    interface = hi.MakeHardwareInterface(_emulated_config(500.0))
    simulator, _ramp, _loggers = build_rig(interface)
    started = time.perf_counter()
    try:
        simulator.Initialize()
    except Exception as err:  # noqa: BLE001 - the test looks at the type
        return {
            "type": type(err).__name__,
            "is_value_error": isinstance(err, ValueError),
            "message": str(err),
            "seconds": time.perf_counter() - started,
        }
    return {"type": None}


def client_two_episodes(pause: str = "0.5") -> dict:
    """Two episodes as the iteration runner runs them, with a pause (the learner's update)
    longer than the watchdog's 0.1 s in between."""
    config = _emulated_config(wide=True)
    interface = hi.MakeHardwareInterface(config)
    simulator, ramp, loggers = build_rig(interface, speed=0.05)
    root = simulator.get_mutable_context()
    messages, q_ends = [], []
    for _episode in range(2):
        root.SetTime(0.0)
        interface.supervisor.reset(interface.supervisor.GetMyMutableContextFromRoot(root))
        start(simulator, interface, ramp)
        simulator.AdvanceTo(0.3)
        messages.append(interface.fault_message(root))
        q_ends.append(
            interface.GetOutputPort("ur5.position_measured")
            .Eval(interface.GetMyContextFromRoot(root))
            .tolist()
        )
        time.sleep(float(pause))
    status = loggers["status"].FindLog(root).data()
    result = {
        "messages": messages,
        "idle_kicks": interface.driver.link.idle_kicks,
        "status_max": float(np.max(status)),
        "servoj_count": interface.driver.servoj_count,
        "q_ends": q_ends,
    }
    interface.close()
    result["stop_events"] = [list(map(str, e)) for e in interface.driver.link.stop_events]
    return result


CLIENTS = {
    name.removeprefix("client_"): fn
    for name, fn in dict(globals()).items()
    if name.startswith("client_")
}


# ======================================================================= emulator fixtures


def emulator_process(*args: str):
    return harness.emulator_process(*args, duration_s=60)


def _run_client_once(name: str, args: tuple[str, ...], log: Path | None):
    return harness.run_client_script(Path(__file__).resolve(), name, args, CLIENT_TIMEOUT_S, log)


def run_client(name: str, *args: str, log: Path | None = None) -> dict:
    """One client scenario in a child process with a hard timeout."""
    return harness.client_result(name, _run_client_once(name, args, log), harness.read_log(log))


def run_fault_client(fault: str) -> dict:
    """The fault client against a fresh emulator injecting `fault`.

    ur_rtde 1.6.5 itself sometimes dies of a signal (SIGSEGV) in its reconnect thread after the
    emulator closed the sockets, and on a loaded machine the emulator (not real time) sometimes
    falls behind far enough to trip a default limit before the fault is injected at 0.5 s; such
    a run says nothing about our code, so it is repeated once with a fresh emulator. (On a robot
    the controller's watchdog stops the arm in the first case.)
    """
    kind = fault.split("@")[0]
    for attempt in range(2):
        with emulator_process("--fault", fault) as log:
            done = _run_client_once("fault", (), log)
            log_text = harness.read_log(log)
        log.unlink(missing_ok=True)
        if (done.returncode >= 0 and not harness.stopped_before_fault(kind, log_text)) or attempt:
            break
    return harness.client_result("fault", done, log_text)


def _read(path: Path | None) -> str:
    return path.read_text() if path is not None and path.exists() else ""


def _servoj_summary(log_text: str) -> str:
    return next((line for line in log_text.splitlines() if "servoJ packages" in line), "")


#: The stop sequence's records in order (station/hardware/interface.py): with the link up, and
#: with it down (servoStop skipped, the script left to the controller's watchdog).
FULL_STOP = ["servoStop", "stopScript", "disconnect control", "disconnect receive", "ft close"]
LINK_DOWN_STOP = ["servoStop", "disconnect control", "disconnect receive", "ft close"]


# ======================================================================= end to end


@pytest.mark.parametrize(("version", "rate"), [("3.15", "125"), ("5.11", "500")])
def test_emulated_robot_follows_and_reports_clear_status(version: str, rate: str) -> None:
    with emulator_process("--controller-version", version) as log:
        result = run_client("nominal", "1.0", rate, log=log)
    text = _read(log)
    summary = _servoj_summary(text)
    log.unlink(missing_ok=True)
    # A real-time emulator where the machine allows it (tests/emulator_harness.py).
    rt_line = f"real time: SCHED_FIFO priority {harness.EMULATOR_RT_PRIORITY}"
    assert (rt_line in text) == harness.real_time_permitted(), text
    dt = 1.0 / float(rate)
    print(f"\n{rate} Hz: ticks {result['stats']}, wall {result['wall_s']:.3f} s\n  emu: {summary}")
    assert result["message"] == "" and result["status_max"] == 0.0
    assert result["wrench_finite"]
    # 1 s of 0.1 rad/s on joint 0: followed within a tick plus the emulated servo's 20 ms lag.
    assert result["command_end"][0] - result["q0"][0] == pytest.approx(0.1, abs=2 * dt)
    assert result["q_end"][0] - result["q0"][0] == pytest.approx(0.1, abs=0.006)
    # The emulator is not real time: a stall of its stream (its longest servoJ interval, 15.9 ms
    # seen at 500 Hz in a CI run) lags the measured arm by the ramp's motion over the stall.
    longest = re.search(r"interval .* max ([\d.]+) ms", summary)
    assert longest, summary
    stall = float(longest.group(1)) / 1e3 - dt
    assert result["max_lag"] < 0.1 * (0.02 + 2 * dt + max(stall, 0.0)) + 1e-3
    np.testing.assert_allclose(result["q_end"][1:], result["q0"][1:], atol=1e-9)
    # One servoJ per control period, each on the controller's next package (the default
    # pacing, rtde_stream, wakes on the package's arrival). The emulator is not real time and
    # the machine may be busy: a tick that reads no new package or skips one is explained by
    # lateness, its own period or the one before off by a third of a period (a late package
    # times out the wait, the next tick reads two). In lock step every tick reads exactly one
    # (tests/test_hardware_rig.py).
    assert abs(result["servoj_count"] - result["ticks_expected"]) <= 1
    steps = np.array(result["package_steps"])
    late = np.abs(np.array(result["tick_periods_s"]) - dt) > dt / 3
    explained = late | np.concatenate([[False], late[:-1]])
    assert np.all(steps >= 0), steps
    unexplained = (steps != 1) & ~explained
    assert np.mean(unexplained) < 0.05, (steps[unexplained], np.unique(steps, return_counts=True))
    # Never faster than the controller's stream, and never much slower: the ticks follow the
    # emulator's packages, which a busy machine slows (at 500 Hz with both cores kept busy by
    # other processes they came every 2.5-3.2 ms at the median), while a wrong rate would be 4x.
    assert result["wall_s"] > 0.95
    assert 0.9 * dt < result["stats"]["period_p50"] < 2.0 * dt
    # The whole tick, from its read through the controllers to its servoJ, within the period.
    assert result["stats"]["compute_p50"] < dt
    assert result["detected_period"] == pytest.approx(dt, rel=0.01)
    assert f"servoJ packages received: {result['servoj_count']}," in summary
    # The stop sequence ran at close().
    assert [e[0] for e in result["stop_events"]] == FULL_STOP
    assert result["stop_events"][0][1] == "True" and result["stop_reason"] == "shutdown"


FAULT_CASES = [
    ("protective_stop@0.5", "protective stop", True),
    ("ft_dropout@0.5", "F/T stale", True),
    ("rtde_link_loss@0.5", "link lost", False),
    ("stale_data@0.5:0.4", "RTDE data stale", True),
    ("program_stopped@0.5", "program not running", True),
    ("ft_nan@0.5", "F/T non-finite", True),
]


@pytest.mark.parametrize(("fault", "name", "control_up"), FAULT_CASES)
def test_emulated_fault_shows_in_status_and_stops(fault: str, name: str, control_up: bool) -> None:
    result = run_fault_client(fault)
    dt = 0.008
    print(
        f"\n{fault}: first flag at tick {result['first_flag_tick']}, "
        f"{result['flag_after_connect_s'] * 1e3:.1f} ms after connect (fault at 500 ms), "
        f"tick gap {result['tick_gap_at_flag'] * 1e3:.1f} ms, stop sequence "
        f"{result['stop_duration_s']:.2f} s {result['stop_events']}"
    )
    assert name in result["flag_names"]
    assert result["status_bits_before"] == 0
    assert result["status_bits_at_flag"] & (1 << ss.FAULT_NAMES.index(name))
    # Seen on the first tick after it appeared: the tick before was clear and ticks are one
    # period apart (up to two: a busy machine stretches a tick, 12.2 ms seen with both cores
    # kept busy by other processes); the fault was injected 0.5 s after the script upload.
    assert result["tick_gap_at_flag"] < 2.0 * dt
    # Never before the fault (the upload came after the connector started), and seen within
    # two ticks of it (the upload came before the connector returned).
    allowance = {"F/T stale": 0.02, "RTDE data stale": 3 * dt}.get(name, 0.0)  # debounce
    assert result["flag_after_connect_start_s"] - 0.5 > -0.01, result
    assert result["flag_after_connect_s"] - 0.5 < 2 * dt + allowance + 0.01, result
    # No servoJ from the flagged tick on; the stop sequence ran.
    assert result["servoj_sent_from_flag"] == 0
    assert name in result["stop_reason"]
    steps = [e[0] for e in result["stop_events"]]
    if control_up:
        assert steps == FULL_STOP
    else:
        assert steps == LINK_DOWN_STOP and "skipped" in result["stop_events"][0][1]
    # ur_rtde's own disconnects take ~0.5 s each, and after a link loss its reconnect thread
    # can hold them up to ~3 s (seen in a clean-clone CI run).
    assert result["stop_duration_s"] < (2.0 if control_up else 5.0)
    assert result["supervisor_tripped"] and name in result["message"]
    assert "hardware stopped" in result["message"]
    assert not result["resumed_after_initialize"] and name in result["message_after_initialize"]


def test_force_spike_trips_the_embedded_supervisor_which_stops_the_arm() -> None:
    result = run_fault_client("ft_spike@0.5:0.1")
    assert "force limit" in result["message"]
    assert result["stop_reason"] == "safety supervisor tripped"
    assert [e[0] for e in result["stop_events"]] == FULL_STOP
    assert result["stop_events"][0][1] == "True"  # the controller was still running: accepted


def test_pause_between_episodes_keeps_the_watchdog_fed() -> None:
    with emulator_process() as log:
        result = run_client("two_episodes", "0.5", log=log)
    text = _read(log)
    log.unlink(missing_ok=True)
    assert result["messages"] == ["", ""] and result["status_max"] == 0.0
    assert result["idle_kicks"] >= 10  # 2 x 0.5 s idle, kicked at least every 60 ms
    assert "watchdog expired" not in text
    assert abs(result["servoj_count"] - 2 * 0.3 / 0.008) <= 2
    # The second episode started where the first ended and moved on from there.
    assert result["q_ends"][1][0] - result["q_ends"][0][0] == pytest.approx(0.015, abs=0.003)
    assert result["stop_events"][0] == ["servoStop", "True"]


def test_rate_mismatch_with_the_controller_is_a_one_line_error() -> None:
    with emulator_process() as log:  # a CB3 (125 Hz)
        result = run_client("rate_mismatch", log=log)
    log.unlink(missing_ok=True)
    assert result["type"] == "HardwareConnectionError" and result["is_value_error"]
    assert "controller_rate_hz = 500" in result["message"] and "125 Hz" in result["message"]
    assert "\n" not in result["message"] and result["seconds"] < 2.0


def test_unreachable_robot_is_a_quick_one_line_error() -> None:
    with port_lock():  # holding the lock: no emulator is serving the fixed ports now
        started = time.perf_counter()
        with pytest.raises(rl.HardwareConnectionError) as err:
            hi.MakeHardwareInterface(
                HardwareConfig(robot_ip=harness.emulator_host(), connect_timeout_s=0.5)
            )
        elapsed = time.perf_counter() - started
    message = str(err.value)
    assert isinstance(err.value, ValueError)
    assert harness.emulator_host() in message and "30004" in message and "\n" not in message
    assert elapsed < 1.0


# ======================================================================= in process, fakes


class FakeReceive:
    """Enough of RTDEReceiveInterface; the test edits its attributes between ticks."""

    def __init__(self) -> None:
        self.q = HOME.copy()
        self.qd = np.zeros(6)
        self.pose = np.array([0.1, -0.2, 0.4, np.pi, 0.0, 0.0])  # tool pointing down
        self.timestamp = 0.0
        self.advance = True
        self.safety_bits = 1
        self.runtime_state = 2
        self.connected = True
        self.tcp_force = np.zeros(6)
        self.disconnected = False
        self.step = 0.008

    def getActualQ(self):  # noqa: N802 - ur_rtde's names
        return list(self.q)

    def getActualQd(self):  # noqa: N802
        return list(self.qd)

    def getActualTCPPose(self):  # noqa: N802
        return list(self.pose)

    def getActualTCPForce(self):  # noqa: N802
        return list(self.tcp_force)

    def getTimestamp(self):  # noqa: N802
        if self.advance:
            self.timestamp += self.step
        return self.timestamp

    def getSafetyStatusBits(self):  # noqa: N802
        return self.safety_bits

    def getRuntimeState(self):  # noqa: N802
        return self.runtime_state

    def isConnected(self):  # noqa: N802
        return self.connected

    def disconnect(self):
        self.disconnected = True


class StreamingReceive(FakeReceive):
    """A controller that streams on its own clock: the timestamp is that of its latest package,
    one per `step` of real time, with the controller's clock off by `clock_error` (relative)
    and its packages `phase_s` out of step with the start; `stall()` freezes the stream."""

    def __init__(self, step: float, clock_error: float = 0.0, phase_s: float = 0.0) -> None:
        super().__init__()
        self.step = step
        self._scale = 1.0 + clock_error
        self._start = time.perf_counter() - phase_s
        self._stalled_at: float | None = None

    def _controller_time(self) -> float:
        return (time.perf_counter() - self._start) * self._scale

    def stall(self) -> None:
        self._stalled_at = self.getTimestamp()

    def getTimestamp(self):  # noqa: N802
        if self._stalled_at is not None:
            return self._stalled_at
        return (self._controller_time() // self.step) * self.step


class FakeControl:
    def __init__(self, receive: FakeReceive) -> None:
        self.receive = receive
        self.calls: list[tuple] = []

    def _call(self, name: str, *args):
        self.calls.append((name, *args))
        return True

    def setWatchdog(self, f):  # noqa: N802
        return self._call("setWatchdog", f)

    def kickWatchdog(self):  # noqa: N802
        return self._call("kickWatchdog")

    def servoJ(self, q, speed, acc, t, lookahead, gain):  # noqa: N802
        self.receive.q = np.asarray(q)  # a perfect servo, one tick late
        return self._call("servoJ", list(q), speed, acc, t, lookahead, gain)

    def servoStop(self, a):  # noqa: N802
        self.calls.append(("servoStop", a))
        return self.receive.safety_bits == 1

    def stopScript(self):  # noqa: N802
        return self._call("stopScript")

    def initPeriod(self):  # noqa: N802
        return 0.0

    def waitPeriod(self, _t_cycle):  # noqa: N802
        return None

    def isConnected(self):  # noqa: N802
        return self.receive.connected

    def zeroFtSensor(self):  # noqa: N802
        return self._call("zeroFtSensor")

    def disconnect(self):
        self._call("disconnect")

    def names(self) -> list[str]:
        return [c[0] for c in self.calls if c[0] != "kickWatchdog"]


class FakeFt(ft.FtSource):
    def __init__(self) -> None:
        self.stale_after_s = 0.02
        self.sample = ft.FtSample(0.0, 1, 0, np.zeros(6), True)
        self.closed = False
        self.biased = 0

    def latest(self) -> ft.FtSample:
        return self.sample

    def bias(self) -> bool:
        self.biased += 1
        return True

    def _last_sample(self):
        return self.sample

    def close(self) -> None:
        self.closed = True


class FakeRig:
    """HardwareInterface on fakes, stepped one tick per `tick()`."""

    def __init__(
        self,
        config: HardwareConfig | None = None,
        fake_ft: bool = True,
        max_data_delay_s: float = 1.0,
        ft_fake: "FakeFt | None" = None,
        receive: FakeReceive | None = None,
    ) -> None:
        # The fake controller's clock advances per read, not in real time, so the data-delay
        # check would take every pause between ticks for late data: widest limit by default.
        self.config = dataclasses.replace(
            config or HardwareConfig(pacing="none"), max_data_delay_s=max_data_delay_s
        )
        self.receive = receive or FakeReceive()
        self.receive.step = self.config.control_period_s  # streams at the configured rate
        self.control = FakeControl(self.receive)
        self.ft = ft_fake or FakeFt()

        def factory(cfg, control, receive):
            return self.ft if fake_ft else rl.make_ft_for(cfg, control, receive)

        self.interface = hi.MakeHardwareInterface(
            self.config, connector=lambda _cfg: (self.control, self.receive), ft_factory=factory
        )
        self.simulator, self.ramp, self.loggers = build_rig(self.interface, speed=0.1)
        self.k = 0
        start(self.simulator, self.interface, self.ramp)

    @property
    def context(self) -> Context:
        return self.interface.GetMyContextFromRoot(self.simulator.get_context())

    def tick(self, n: int = 1) -> None:
        for _ in range(n):
            self.k += 1
            self.simulator.AdvanceTo(self.k * self.config.control_period_s)

    def output(self, name: str) -> np.ndarray:
        return self.interface.GetOutputPort(name).Eval(self.context).copy()


class ScriptedFt(FakeFt):
    """A FakeFt whose reads return the samples given to `play` in turn, then the last one."""

    def __init__(self) -> None:
        super().__init__()
        self._queue: list[ft.FtSample] = []

    def play(self, *samples: ft.FtSample) -> None:
        self._queue = list(samples)

    def latest(self) -> ft.FtSample:
        if self._queue:
            self.sample = self._queue.pop(0) if len(self._queue) > 1 else self._queue[0]
        return self.sample


def _ft(wrench: list[float]) -> ft.FtSample:
    return ft.FtSample(0.0, 1, 0, np.array(wrench, dtype=float), True)


#: An untared sensor's offset: before a tare a move watches the change from its start.
OFFSET = [20.0, -5.0, 30.0, 0.4, 0.0, 0.0]


@pytest.mark.parametrize(
    ("reads", "later", "why"),
    [
        (5, _ft([20.0, -5.0, 18.0, 0.4, 0.0, 0.0]), "contact: the F/T force changed by 12.0 N"),
        (5, _ft([20.0, -5.0, 30.0, 0.4, 0.0, 1.5]), "torque by 1.50 N·m"),
        (5, ft.invalid_sample(0.0, "stale"), "F/T stale during the move"),
        (1, ft.invalid_sample(0.0, "no sample yet"), "F/T no sample yet at the move's start"),
    ],
)
def test_a_move_stops_on_contact_or_a_blind_sensor(
    reads: int, later: ft.FtSample, why: str
) -> None:
    rig = FakeRig(ft_fake=ScriptedFt())
    rig.ft.play(*[_ft(OFFSET)] * (reads - 1), later)  # `later` at the move's reads-th read
    sent_before = rig.control.names().count("servoJ")
    result = rig.interface.move_to(HOME + 0.3)
    sent = rig.control.names().count("servoJ") - sent_before
    assert not result.ok and why in result.why, result
    assert rig.interface.driver.stopped and why in rig.interface.driver.stop_reason
    assert "servoStop" in rig.control.names()
    # The move's first read is its start; every tick reads once before its servoJ, so the
    # tick that sees the change sends nothing more.
    assert sent == max(reads - 2, 0), sent


def test_a_move_ignores_the_sensor_s_offset_and_changes_within_the_limits() -> None:
    # 7.2 N and 0.5 N·m of change (an uncompensated tool weight turning, say): limits 10 and 1.
    rig = FakeRig(ft_fake=ScriptedFt())
    rig.ft.play(_ft(OFFSET), _ft(OFFSET), _ft([26.0, -5.0, 34.0, 0.4, 0.5, 0.0]))
    result = rig.interface.move_to(HOME + 0.3)
    assert result.ok and not rig.interface.driver.stopped, result


def test_the_heap_is_frozen_while_the_robot_is_connected_and_released_after_the_stop() -> None:
    # The idle keeper is a Python thread: a full garbage collection over the whole station,
    # at any moment between trials, would hold the GIL past the watchdog's slack.
    import gc

    gc.unfreeze()
    rig = FakeRig()
    assert rig.interface.driver.link.connected and gc.get_freeze_count() > 0
    rig.interface.driver.stop("test")
    assert gc.get_freeze_count() == 0


class LaggingControl(FakeControl):
    """A servo that closes `share` of its distance to the command each servoJ, and stops short
    of it by `offset` rad (a joint that never quite gets there)."""

    def __init__(self, receive: FakeReceive, share: float, offset: float = 0.0) -> None:
        super().__init__(receive)
        self.share, self.offset = share, offset

    def servoJ(self, q, speed, acc, t, lookahead, gain):  # noqa: N802
        q_before = np.array(self.receive.q, dtype=float)
        target = np.asarray(q) - self.offset
        self.receive.q = q_before + self.share * (target - q_before)
        self.receive.qd = (self.receive.q - q_before) / t
        return self._call("servoJ", list(q), speed, acc, t, lookahead, gain)


@pytest.mark.parametrize(("offset", "at_rest"), [(0.0, True), (5e-4, False)])
def test_a_move_holds_until_the_arm_is_at_rest_or_a_while_longer(
    offset: float, at_rest: bool
) -> None:
    # Settled at 1e-3 rad the arm is still some 0.4 mm off at the tool and moving: the move
    # holds on until it is at rest (`rest_tolerance_rad`). One that stops short still ends the
    # move (no failure) after rest_timeout_s.
    rig = FakeRig()
    rig.control = LaggingControl(rig.receive, share=0.1, offset=offset)
    rig.interface.driver.link.control = rig.control
    move = homing.MoveConfig()
    result = rig.interface.move_to(HOME + 0.3, move)
    assert result.ok and not rig.interface.driver.stopped, result
    if at_rest:
        assert result.error_rad < move.rest_tolerance_rad, result
    else:
        assert result.error_rad == pytest.approx(offset, rel=0.05), result
        dt = rig.config.control_period_s
        moving = max(move.min_duration_s, 1.875 * 0.3 / move.max_joint_speed)
        # The move, then settled at once (0.5 mm off is within 1e-3 rad), held rest_timeout_s.
        held = rig.control.names().count("servoJ") * dt - moving
        assert held == pytest.approx(move.rest_timeout_s, abs=3 * dt), held


def test_once_tared_a_move_may_leave_a_contact_but_not_make_one() -> None:
    rig = FakeRig(ft_fake=ScriptedFt())
    driver = rig.interface.driver
    assert driver.bias_ft(driver.GetMyMutableContextFromRoot(rig.simulator.get_context()))[0]
    # A trial that ends holding a switch in: 15 N at the move's start, none once lifted off.
    pressed, free = _ft([0.0, 0.0, 15.0, 0.0, 0.0, 0.0]), _ft([0.2, 0.0, 0.0, 0.0, 0.0, 0.0])
    rig.ft.play(pressed, pressed, _ft([0.0, 0.0, 6.0, 0.0, 0.0, 0.0]), free)
    assert rig.interface.move_to(HOME + 0.3).ok
    # Then 11 N where there was nothing: a collision (10.8 N above the least, 0.2 N).
    rig.ft.play(free, free, free, _ft([0.0, 0.0, 11.0, 0.0, 0.0, 0.0]))
    result = rig.interface.move_to(HOME)
    assert not result.ok and "contact: the F/T force changed by 10.8 N" in result.why, result


def test_ports_are_exactly_the_station_contract() -> None:
    rig = FakeRig()
    iface = rig.interface
    inputs = {
        iface.get_input_port(i).get_name(): iface.get_input_port(i).size()
        for i in range(iface.num_input_ports())
    }
    outputs = {
        iface.get_output_port(i).get_name(): iface.get_output_port(i).size()
        for i in range(iface.num_output_ports())
    }
    assert inputs == CONTRACT_INPUTS and outputs == CONTRACT_OUTPUTS


def test_meshcat_shows_the_measured_arm() -> None:
    from pydrake.geometry import Meshcat

    meshcat = Meshcat()  # serves on localhost only
    receive = FakeReceive()
    control = FakeControl(receive)
    interface = hi.MakeHardwareInterface(
        HardwareConfig(pacing="none"),
        meshcat=meshcat,
        connector=lambda _c: (control, receive),
        ft_factory=lambda *_a: FakeFt(),
    )
    simulator, ramp, _loggers = build_rig(interface)
    start(simulator, interface, ramp)
    simulator.AdvanceTo(0.1)
    plant = interface.visual_plant
    assert plant is not None and plant.num_positions() == 6
    assert all(plant.HasFrameNamed(tip) for tip in ("push_tip", "knob_tip", "cap_tip"))  # tool
    assert meshcat.HasPath("/drake/visualizer")
    inputs = {interface.get_input_port(i).get_name() for i in range(interface.num_input_ports())}
    assert inputs == set(CONTRACT_INPUTS)


def test_connect_sets_the_watchdog_first_then_one_servoj_per_tick() -> None:
    rig = FakeRig()
    assert rig.control.calls[0] == ("setWatchdog", 10.0)
    rig.tick(10)
    servoj = [c for c in rig.control.calls if c[0] == "servoJ"]
    # The servoJ feeds the watchdog: no kick behind it (Nagle: interface.py); from the first
    # servoJ on, only the idle keeper's (none, unless the machine stalled a tick).
    names = [c[0] for c in rig.control.calls]
    kicks = names[names.index("servoJ") :].count("kickWatchdog")
    assert len(servoj) == 10 and kicks == rig.interface.driver.link.idle_kicks
    _name, q, speed, acc, t, lookahead, gain = servoj[-1]
    assert (speed, acc, t, lookahead, gain) == (0.0, 0.0, 0.008, 0.1, 300.0)
    # The ramp is a function of time, read at the last tick's send (a publish at the next
    # tick's instant: the controllers read here compute from state, not from time).
    assert q[0] == pytest.approx(HOME[0] + 0.1 * 10 * 0.008)
    # Each tick reads before it sends: the measurement is the previous tick's servo target.
    np.testing.assert_allclose(rig.output("ur5.state_estimated")[:6], servoj[-2][1])
    assert not np.any(rig.output("station.status"))


@pytest.mark.parametrize(
    ("change", "flag"),
    [
        ({"safety_bits": 1 << 2}, ss.PROTECTIVE_STOP),
        ({"safety_bits": 1 << 7}, ss.EMERGENCY_STOP),
        ({"runtime_state": 1}, ss.PROGRAM_NOT_RUNNING),
        ({"connected": False}, ss.LINK_LOST),
        ({"ft": "stale"}, ss.FT_STALE),
        ({"ft": "non-finite (railed count)"}, ss.FT_NONFINITE),
        ({"ft": "overload bits 0x10"}, ss.FT_INVALID),
    ],
)
def test_fault_shows_in_status_on_the_tick_it_is_read(change: dict, flag: int) -> None:
    rig = FakeRig()
    rig.tick(5)
    for key, value in change.items():
        if key == "ft":
            rig.ft.sample = ft.invalid_sample(0.0, value)
        else:
            setattr(rig.receive, key, value)
    before = len([c for c in rig.control.calls if c[0] == "servoJ"])
    rig.tick(1)  # the tick that reads it
    status = rig.output("station.status")
    assert status[flag] == 1.0
    assert len([c for c in rig.control.calls if c[0] == "servoJ"]) == before  # none sent
    assert rig.interface.driver.stopped
    names = rig.control.names()
    tail = names[names.index("servoStop") :] if "servoStop" in names else names[-1:]
    if flag == ss.LINK_LOST:
        assert tail == ["disconnect"]  # servoStop would block with the link down
    else:
        assert tail == ["servoStop", "stopScript", "disconnect"]
    assert rig.receive.disconnected and rig.ft.closed
    if flag in (ss.FT_STALE, ss.FT_NONFINITE, ss.FT_INVALID):
        assert np.all(np.isnan(rig.output("ft.wrench")))  # never the last good wrench
    assert ss.FAULT_NAMES[flag] in rig.interface.fault_message(rig.simulator.get_context())
    rig.tick(1)
    # The supervisor latched the cause alone (not the script stop that followed it).
    supervisor = rig.interface.supervisor
    root = rig.simulator.get_context()
    assert supervisor.faults(supervisor.GetMyContextFromRoot(root)) == [ss.FAULT_NAMES[flag]]
    assert rig.output("station.status")[ss.PROGRAM_NOT_RUNNING] == 1.0  # now stopped
    # Further ticks and a re-Initialize leave it stopped and flagged.
    rig.tick(5)
    rig.simulator.Initialize()
    rig.tick(2)
    assert rig.output("station.status")[flag] == 1.0 and rig.interface.driver.stopped


def test_frozen_clock_budget_is_24_ms_at_either_rate_unless_set() -> None:
    assert HardwareConfig().frozen_tick_limit == 3
    assert HardwareConfig(controller_rate_hz=500.0).frozen_tick_limit == 12
    assert HardwareConfig(controller_rate_hz=500.0, stale_cycles=5).frozen_tick_limit == 5
    rig = FakeRig(HardwareConfig(controller_rate_hz=500.0, pacing="none"))
    rig.tick(3)
    rig.receive.advance = False
    rig.tick(12)
    assert not np.any(rig.output("station.status"))
    rig.tick(1)
    assert "RTDE data stale (timestamp unchanged for 13 ticks)" in rig.interface.driver.stop_reason


@pytest.mark.parametrize(
    ("config", "hint"),
    [
        (HardwareConfig(pacing="none"), "run it in lock step (apps.emulate_ur --lock-step"),
        (HardwareConfig(pacing="none"), "or widen its staleness limits (docs/dry_runs.md)"),
        (HardwareConfig(pacing="none", controller_rate_hz=500.0, rt_priority=80),
         "and set rt_priority: 0"),
        (HardwareConfig(pacing="none", robot_ip="10.0.0.5", allow_non_loopback=True), None),
    ],
)  # fmt: skip
def test_a_stale_stop_against_the_emulator_says_what_a_dry_run_takes(
    config: HardwareConfig, hint: str | None
) -> None:
    rig = FakeRig(config)
    rig.tick(3)
    rig.receive.advance = False
    rig.tick(config.frozen_tick_limit + 1)
    message = rig.interface.fault_message(rig.simulator.get_context())
    assert "RTDE data stale" in message and "\n" not in message
    if hint is None:  # a real robot: the limits are its own
        assert "dry run" not in message
    else:
        assert "a dry run against the emulator?" in message and hint in message
        assert ("rt_priority" in message) == (config.controller_rate_hz == 500.0)


def test_timestamp_frozen_after_stale_cycles() -> None:
    rig = FakeRig(HardwareConfig(pacing="none", stale_cycles=3))
    rig.tick(3)
    rig.receive.advance = False
    rig.tick(3)
    assert not np.any(rig.output("station.status"))
    rig.tick(1)  # 4th tick without a new timestamp
    assert rig.output("station.status")[ss.TIMESTAMP_FROZEN] == 1.0
    assert "RTDE data stale (timestamp unchanged for 4 ticks)" in rig.interface.driver.stop_reason


def test_an_episode_s_ticks_are_disturbed_by_a_package_read_twice_not_by_ticks_before_it() -> None:
    """What the hardware rig asks of a trial before learning from it (tick_log.stream_disturbance
    over the driver's records since the episode's first tick): a tick that read no new package
    disturbs the ticks it is among, not those recorded after it."""
    rig = FakeRig(HardwareConfig(pacing="none", stale_cycles=3))
    rig.tick(4)
    driver = rig.interface.driver
    first = driver.ticks_recorded
    rig.tick(3)
    rig.receive.advance = False
    rig.tick(1)  # read its package again (within the stale budget: no fault)
    rig.receive.advance = True
    rig.tick(3)
    assert not np.any(rig.output("station.status"))
    assert driver.ticks_recorded == first + 7
    period = rig.config.control_period_s
    stamps = driver.tick_log(since=first)["rtde_timestamp"]
    assert len(stamps) == 7
    assert "1 tick(s) read no new package" in tl.stream_disturbance(stamps, period)
    after = driver.tick_log(since=first + 4)["rtde_timestamp"]
    assert tl.stream_disturbance(after, period) == ""


def test_late_data_stops_and_says_how_late() -> None:
    # The fake controller's clock moves one period per read: a 0.1 s pause between two ticks
    # makes the next package ~92 ms later than the freshest ones were.
    rig = FakeRig(max_data_delay_s=0.05)
    rig.tick(5)
    assert not np.any(rig.output("station.status"))
    time.sleep(0.1)
    rig.tick(1)
    assert rig.output("station.status")[ss.TIMESTAMP_FROZEN] == 1.0
    reason = rig.interface.driver.stop_reason
    assert re.search(r"RTDE data stale \(data \d+ ms later than usual, limit 50 ms\)", reason)
    late_ms = int(re.search(r"data (\d+) ms", reason).group(1))
    assert 90 <= late_ms < 200, reason


def test_link_dropping_mid_tick_is_a_link_loss_not_a_crash() -> None:
    # ur_rtde raises from servoJ when the socket closes between a tick's read and its command.
    rig = FakeRig()
    rig.tick(5)

    def broken(*_args):
        rig.receive.connected = False
        raise RuntimeError("End of file")

    rig.control.servoJ = broken
    rig.tick(1)
    driver = rig.interface.driver
    assert driver.stopped and driver.stop_reason == "station.status: link lost (End of file)"
    # The send is a publish: the flag is latched with the stop and shown from the next tick.
    rig.tick(1)
    assert rig.output("station.status")[ss.LINK_LOST] == 1.0
    assert [name for name in rig.control.names() if name == "servoJ"] == ["servoJ"] * 5
    # The tick log has the loss on the tick that found it (its read was clear, its send failed)
    # and records no tick after it: the link is down.
    log = driver.tick_log()
    assert log["status_bits"].tolist() == [0] * 5 + [1 << ss.LINK_LOST]
    assert log["servoj_sent"].tolist() == [1.0] * 5 + [0.0]
    # With the link down, servoStop/stopScript are skipped (they would block), then disconnect.
    assert [e[0] for e in driver.link.stop_events] == LINK_DOWN_STOP


def test_receive_side_lost_skips_the_blocking_stop_commands() -> None:
    # The control side still says connected, the receive side has seen the loss: servoStop
    # on that link would wait for good (seen on the emulator with both cores busy).
    rig = FakeRig()
    rig.tick(5)
    rig.receive.connected = False
    rig.control.isConnected = lambda: True
    rig.tick(1)
    driver = rig.interface.driver
    assert driver.stopped and "link lost" in driver.stop_reason
    assert [e[0] for e in driver.link.stop_events] == LINK_DOWN_STOP
    assert "skipped" in str(driver.link.stop_events[0][1])
    assert "servoStop" not in rig.control.names()


class _SampleEveryTick(LeafSystem):
    """Keeps joint 0 of its input at every control tick, in a discrete update (as the
    controllers downstream of the interface do)."""

    def __init__(self, period_s: float) -> None:
        super().__init__()
        self._q = self.DeclareVectorInputPort("q", 6)
        self._seen = self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)

    def _update(self, context: Context, state) -> None:
        state.get_mutable_vector(self._seen).SetAtIndex(0, self._q.Eval(context)[0])


def test_controllers_see_the_reading_of_their_own_tick() -> None:
    # The driver ticks in an unrestricted update, applied before the discrete updates of the
    # same instant: a controller updating at tick k works on reading k, not on reading k - 1.
    config = HardwareConfig(pacing="none", max_data_delay_s=1.0)
    receive, fake_ft = FakeReceive(), FakeFt()
    control = FakeControl(receive)
    interface = hi.MakeHardwareInterface(
        config, connector=lambda _cfg: (control, receive), ft_factory=lambda *_: fake_ft
    )
    builder = DiagramBuilder()
    builder.AddSystem(interface)
    ramp = builder.AddSystem(JointRamp(0.0))
    builder.Connect(ramp.get_output_port(), interface.GetInputPort("ur5.position"))
    probe = builder.AddSystem(_SampleEveryTick(config.control_period_s))
    builder.Connect(interface.GetOutputPort("ur5.position_measured"), probe.get_input_port())
    simulator = Simulator(builder.Build())
    start(simulator, interface, ramp)
    probe_context = probe.GetMyContextFromRoot(simulator.get_context())
    for k in range(1, 6):
        reported = HOME[0] + 1e-3 * k  # what the arm reports at tick k
        receive.q[0] = reported
        simulator.AdvanceTo(k * config.control_period_s)
        seen = probe_context.get_discrete_state_vector().GetAtIndex(0)
        assert seen == pytest.approx(reported, abs=1e-12), (k, seen, reported)


def test_supervisor_trip_stops_the_arm_in_the_tick_that_read_it() -> None:
    rig = FakeRig()
    rig.tick(5)
    sent = rig.control.names().count("servoJ")
    rig.ft.sample = ft.FtSample(0.0, 2, 0, np.array([0.0, 0.0, 150.0, 0, 0, 0]), True)
    # Reads 150 N: the status is clear, the supervisor trips on it in the same tick, and its
    # stop_request comes before the tick's servoJ, which is never sent.
    rig.tick(1)
    assert rig.interface.driver.stopped
    assert rig.control.names().count("servoJ") == sent
    assert rig.interface.driver.stop_reason == "safety supervisor tripped"
    assert rig.control.names()[-3:] == ["servoStop", "stopScript", "disconnect"]
    message = rig.interface.fault_message(rig.simulator.get_context())
    assert "force limit (|F| = 150 N)" in message and "dry run" not in message  # not a stale stop


def test_a_stop_before_the_first_tick_keeps_the_last_measured_joints() -> None:
    """E.g. a fault while homing: the outputs are the joints measured when connecting or moving
    (never NaN, which aborts Drake's kinematics downstream), the status latched, no servoJ."""
    receive = FakeReceive()
    control = FakeControl(receive)
    config = HardwareConfig(pacing="none")
    config.kinematics.joint_offsets = [0.01] + [0.0] * 5
    interface = hi.MakeHardwareInterface(
        config, connector=lambda _cfg: (control, receive), ft_factory=lambda *_a: FakeFt()
    )
    simulator, _ramp, _loggers = build_rig(interface)
    interface.driver.connect()
    interface.driver.stop("move: program not running")
    simulator.Initialize()
    context = interface.GetMyContextFromRoot(simulator.get_context())
    q = interface.GetOutputPort("ur5.position_measured").Eval(context)
    np.testing.assert_allclose(q, HOME + np.r_[0.01, np.zeros(5)])
    assert np.all(interface.GetOutputPort("ur5.velocity_estimated").Eval(context) == 0.0)
    status = interface.GetOutputPort("station.status").Eval(context)
    assert status[ss.PROGRAM_NOT_RUNNING] == 1.0
    simulator.AdvanceTo(0.05)
    assert "servoJ" not in control.names()


def test_reconnect_is_explicit_and_clears_the_latch() -> None:
    rig = FakeRig()
    rig.tick(3)
    rig.receive.safety_bits = 1 << 2
    rig.tick(1)
    root = rig.simulator.get_mutable_context()
    assert rig.interface.fault_message(root)
    rig.receive.safety_bits = 1  # the operator cleared the protective stop
    rig.interface.reconnect(root)
    assert rig.interface.fault_message(root) == "" and rig.interface.driver.connected
    q0 = rig.output("ur5.position_measured")
    q0[0] -= 0.1 * rig.k * 0.008  # the ramp's time keeps running
    rig.ramp.set_start(rig.ramp.GetMyMutableContextFromRoot(root), q0)
    rig.tick(5)
    assert rig.interface.fault_message(root) == ""


def test_calibration_offsets_apply_both_ways() -> None:
    offsets = [0.01, -0.02, 0.0, 0.0, 0.005, 0.0]
    config = HardwareConfig(pacing="none")
    config.kinematics.joint_offsets = offsets
    rig = FakeRig(config)
    np.testing.assert_allclose(rig.output("ur5.position_measured"), HOME + offsets)
    rig.tick(1)
    sent = np.array([c for c in rig.control.calls if c[0] == "servoJ"][-1][1])
    q0 = rig.ramp.get_output_port().Eval(rig.ramp.GetMyContextFromRoot(rig.simulator.get_context()))
    # The model's command (the ramp at the first tick's send, now), less the offsets.
    np.testing.assert_allclose(sent + offsets, q0)


def test_tool_weight_is_compensated_in_the_sensor_frame() -> None:
    config = HardwareConfig(pacing="none")
    config.tool.mass = 0.5
    config.tool.com = [0.0, 0.0, 0.05]
    rig = FakeRig(config)
    # Tool pointing down (TCP z = -base z): its weight pulls along +z of the sensor.
    weight = np.array([0.0, 0.0, 0.5 * 9.81, 0.0, 0.0, 0.0])
    rig.ft.sample = ft.FtSample(0.0, 2, 0, weight + [1.0, 0, 0, 0, 0, 0], True)
    rig.tick(1)
    np.testing.assert_allclose(rig.output("ft.wrench"), [1.0, 0, 0, 0, 0, 0], atol=1e-12)


def test_rtde_tcp_force_is_turned_into_sensor_axes() -> None:
    rig = FakeRig(HardwareConfig(pacing="none", ft_source=ft.RtdeTcpForceConfig()), fake_ft=False)
    rig.receive.tcp_force = np.array([1.0, 2.0, 10.0, 0.0, 0.0, 0.5])  # base axes
    rig.tick(1)
    np.testing.assert_allclose(rig.output("ft.wrench"), [1.0, -2.0, -10.0, 0, 0, -0.5], atol=1e-9)


def test_bias_is_gated() -> None:
    rig = FakeRig()
    ok, _ = rig.interface.driver.bias_ft(rig.context)
    assert ok and rig.ft.biased == 1
    rig.receive.qd = np.full(6, 0.1)
    ok, why = rig.interface.driver.bias_ft(rig.context)
    assert not ok and why == "moving"


class NoisyTaredFt(FakeFt):
    """A sensor that tares on the one sample it reads at the request: from then on it reads the
    noise of every sample less that one (alternating ±0.1 N on z), a fresh sample each read."""

    def __init__(self) -> None:
        super().__init__()
        self.reads = 0

    def latest(self) -> ft.FtSample:
        self.reads += 1
        if not self.biased:
            return self.sample
        noise = 0.1 if self.reads % 2 else -0.1
        # Tared on a sample that read +0.1: the device subtracts that noise forever after.
        wrench = np.array([0.0, 0.0, noise - 0.1, 0.0, 0.0, 0.0])
        return ft.FtSample(0.0, self.reads, 0, wrench, True)


def test_a_tare_takes_the_mean_of_the_readings_after_it_not_one_noisy_sample() -> None:
    rig = FakeRig(ft_fake=NoisyTaredFt())
    ok, _ = rig.interface.driver.bias_ft(rig.context)
    assert ok and rig.ft.biased == 1
    # The device's tare left a -0.1 N offset; the driver's mean after it takes it away.
    rig.tick(1)
    assert abs(rig.output("ft.wrench")[2]) == pytest.approx(0.1, abs=0.02)
    forces = []
    for _ in range(20):
        rig.tick(1)
        forces.append(rig.output("ft.wrench")[2])
    assert np.mean(forces) == pytest.approx(0.0, abs=0.02)


def test_idle_keeper_kicks_only_between_ticks_and_ends_with_the_stop() -> None:
    rig = FakeRig()
    rig.tick(3)
    assert rig.interface.driver.link.idle_kicks == 0
    time.sleep(0.3)  # no ticks: the 10 Hz watchdog needs a kick every 0.1 s
    assert rig.interface.driver.link.idle_kicks >= 3
    rig.interface.close()
    kicks = rig.interface.driver.link.idle_kicks
    time.sleep(0.1)
    assert rig.interface.driver.link.idle_kicks == kicks
    assert not rig.interface.driver.link.keeper.is_alive()


class SchedCalls:
    """os.sched_* stand-ins: records what the driver asks for; `fail` raises PermissionError."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch, fail: bool = False) -> None:
        self.calls: list[tuple[int, int, int]] = []
        self.fail = fail
        monkeypatch.setattr(os, "sched_getscheduler", lambda _pid: os.SCHED_OTHER)
        monkeypatch.setattr(os, "sched_getparam", lambda _pid: os.sched_param(0))
        monkeypatch.setattr(os, "sched_setscheduler", self._set)

    def _set(self, pid: int, policy: int, param: os.sched_param) -> None:
        if self.fail:
            raise PermissionError(1, "Operation not permitted")
        self.calls.append((pid, policy, param.sched_priority))


def test_rt_priority_raises_the_ticking_thread_only_while_it_ticks(monkeypatch) -> None:
    sched = SchedCalls(monkeypatch)
    rig = FakeRig(HardwareConfig(pacing="none", rt_priority=40))
    keeper = rig.interface.driver.link.keeper.native_id
    assert sched.calls == [(keeper, os.SCHED_FIFO, 40)]  # at connect, for the whole connection
    rig.tick(5)
    assert sched.calls[1:] == [(0, os.SCHED_FIFO, 40)]  # once, for the calling (ticking) thread
    time.sleep(0.3)  # no ticks: the idle keeper lowers it again (it kicks the watchdog too)
    assert sched.calls[2:] == [(threading.get_native_id(), os.SCHED_OTHER, 0)]
    rig.tick(2)  # the next episode's ticks raise it again
    assert sched.calls[3:] == [(0, os.SCHED_FIFO, 40)]
    rig.interface.close()  # and the stop sequence lowers it
    assert sched.calls[4:] == [(threading.get_native_id(), os.SCHED_OTHER, 0)]
    assert rig.interface.driver.link.rt_error == ""


def test_rt_priority_raises_the_ur_rtde_and_ft_receiver_threads(monkeypatch) -> None:
    """ur_rtde 1.6.5 leaves its own threads at normal scheduling: the driver raises the threads
    its constructors started, and the F/T receiver, for the connection."""
    sched = SchedCalls(monkeypatch)
    source = FakeFt()
    source._thread = threading.Thread(target=time.sleep, args=(0.3,))  # a UDP client's receiver
    source._thread.start()
    receive = FakeReceive()
    started: list[threading.Thread] = []

    def connector(_cfg):
        started.append(threading.Thread(target=time.sleep, args=(0.3,)))  # like ur_rtde's
        started[0].start()
        return FakeControl(receive), receive

    interface = hi.MakeHardwareInterface(
        HardwareConfig(pacing="none", rt_priority=30),
        connector=connector,
        ft_factory=lambda *_a: source,
    )
    interface.driver.connect()
    raised = {pid for pid, policy, prio in sched.calls if policy == os.SCHED_FIFO and prio == 30}
    assert {source._thread.native_id, started[0].native_id} <= raised
    assert threading.get_native_id() not in raised  # the caller only once it ticks
    interface.close()


def test_rt_priority_zero_leaves_scheduling_alone_and_a_refusal_is_one_warning(
    monkeypatch,
) -> None:
    sched = SchedCalls(monkeypatch)
    rig = FakeRig()
    rig.tick(3)
    time.sleep(0.2)
    rig.interface.close()
    assert sched.calls == []
    sched.fail = True
    with pytest.warns(UserWarning, match="rt_priority 40: .*not permitted; without it"):
        rig = FakeRig(HardwareConfig(pacing="none", rt_priority=40))  # connects: the keeper
    assert "not permitted" in rig.interface.driver.link.rt_error
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        rig.tick(3)  # not tried again, not for the ticking thread either
    assert caught == []
    assert rig.control.names().count("servoJ") == 3  # the ticks went on
    rig.interface.close()


def test_idle_keeper_gives_up_after_idle_keepalive_s() -> None:
    rig = FakeRig(HardwareConfig(pacing="none", idle_keepalive_s=0.15))
    rig.tick(2)
    time.sleep(0.4)
    kicks = rig.interface.driver.link.idle_kicks
    # Kicked from 30 ms (0.3 of the 10 Hz watchdog's period) to 150 ms of idling, polled every
    # 10 ms, then left to the watchdog.
    period = 1.0 / rig.config.watchdog_min_frequency_hz
    first = KICK_AFTER_IDLE_SHARE * period
    assert 3 <= kicks <= math.ceil((0.15 - first) / (0.1 * period)) + 1, kicks
    assert not rig.interface.driver.link.keeper.is_alive()


def test_close_is_the_stop_sequence_once() -> None:
    rig = FakeRig()
    rig.tick(2)
    rig.interface.close()
    rig.interface.close()
    assert rig.control.names().count("servoStop") == 1
    assert rig.control.names()[-3:] == ["servoStop", "stopScript", "disconnect"]
    assert rig.interface.driver.stop_reason == "shutdown"


def test_a_500_hz_controller_read_every_other_package_is_still_a_500_hz_controller() -> None:
    """On a busy machine the rate check's poller may see only every other package: the steps it
    sees are whole multiples of the period, and they do not fit a CB3's 8 ms."""
    receive = FakeReceive()
    receive.step = 0.004
    interface = hi.MakeHardwareInterface(
        HardwareConfig(pacing="none", controller_rate_hz=500.0),
        connector=lambda _c: (FakeControl(receive), receive),
        ft_factory=lambda *_a: FakeFt(),
    )
    interface.driver.connect()
    assert interface.driver.link.detected_controller_period_s == pytest.approx(0.002)
    interface.close()


def test_wrong_controller_rate_and_missing_ft_are_one_line_errors() -> None:
    rig_receive = FakeReceive()
    rig_receive.step = 0.002  # an e-Series streaming at 500 Hz, configured as a CB3
    control = FakeControl(rig_receive)
    interface = hi.MakeHardwareInterface(
        HardwareConfig(pacing="none"),
        connector=lambda _c: (control, rig_receive),
        ft_factory=lambda *_a: FakeFt(),
    )
    with pytest.raises(rl.HardwareConnectionError, match="streams at 500 Hz"):
        interface.driver.connect()
    assert control.names()[-1] == "disconnect" and rig_receive.disconnected

    silent = FakeFt()
    silent.sample = ft.invalid_sample(0.0, "no sample yet")
    receive = FakeReceive()
    interface = hi.MakeHardwareInterface(
        HardwareConfig(pacing="none", ft_first_sample_timeout_s=0.05),
        connector=lambda _c: (FakeControl(receive), receive),
        ft_factory=lambda *_a: silent,
    )
    with pytest.raises(rl.HardwareConnectionError, match="no valid sample within 0.05 s"):
        interface.driver.connect()
    assert silent.closed


def test_per_tick_cost_on_fakes() -> None:
    rig = FakeRig()
    rig.tick(20)
    times = []
    for _ in range(500):
        started = time.perf_counter()
        rig.tick(1)
        times.append(time.perf_counter() - started)
    p50, p99 = np.percentile(times, [50, 99]) * 1e6
    stats = rig.interface.driver.tick_stats()
    print(
        f"\ninterface tick on fakes (whole Simulator step incl. supervisor): p50 {p50:.0f} us, "
        f"p99 {p99:.0f} us; driver compute p50 {stats['compute_p50'] * 1e6:.0f} us"
    )
    assert p50 < 4000.0


# ======================================================================= configuration


@pytest.mark.parametrize(
    ("data", "field"),
    [
        ("{controller_rate_hz: 250.0}", "controller_rate_hz"),
        ("{servoj_lookahead_s: 0.5}", "servoj_lookahead_s"),
        ("{servoj_gain: 50.0}", "servoj_gain"),
        ("{watchdog_min_frequency_hz: 0.0}", "watchdog_min_frequency_hz"),
        ("{robot_ip: 'not an ip'}", "robot_ip"),
        ("{robot_ip: 192.168.1.10}", "robot_ip"),
        ("{ft_source: !MagicSensor {}}", "ft_source"),
        ("{ft_source: !OptoForceEthernetConfig {kind: magic}}", "ft_source.kind"),
        (
            "{ft_source: !OptoForceEthernetConfig {host: 192.168.1.1}}",
            "loopback unless ft_source.allow_non_loopback",
        ),
        (
            "{ft_source: !AtiNetFtConfig {host: netft.local, allow_non_loopback: true}}",
            "ft_source.host",
        ),
        ("{ft_source: !AtiNetFtConfig {port: 70000}}", "ft_source.port"),
        ("{ft_source: !AtiNetFtConfig {counts_per_force: 0.0}}", "ft_source.counts_per_force"),
        (
            "{ft_source: !OptoForceEthernetConfig {counts_per_torque: -1.0}}",
            "ft_source.counts_per_torque",
        ),
        ("{ft_source: !OptoForceEthernetConfig {speed: 0}}", "ft_source.speed"),
        ("{ft_source: !OptoForceEthernetConfig {filter: 9}}", "ft_source.filter"),
        ("{tool: {mass: -1.0}}", "tool.mass"),
        ("{kinematics: {joint_offsets: [0.0, 0.0, 0.5, 0.0, 0.0, 0.0]}}", "joint_offsets"),
        ("{safety: {max_force: 0.0}}", "safety.max_force"),
        ("{safety: {stale_cycles_allowed: 2}}", "safety.stale_cycles_allowed"),
        ("{stale_cycles: 0}", "stale_cycles"),
        ("{pacing: realtime}", "pacing"),
        ("{emulator_lock_step: true, pacing: wait_period}", "emulator_lock_step"),
        (
            "{emulator_lock_step: true, robot_ip: 10.0.0.5, allow_non_loopback: true}",
            "emulator_lock_step",
        ),
        ("{controller_rate_hz: fast}", "hardware.controller_rate_hz"),
        ("{tool: {com: 0.03}}", "hardware.tool.com"),
    ],
)
def test_bad_config_is_a_one_line_error_naming_the_field(data: str, field: str) -> None:
    with pytest.raises(HardwareConfigError) as err:
        load_hardware_config(data=data)
    message = str(err.value)
    assert field in message and "accepted" in message and "\n" not in message
    assert isinstance(err.value, ValueError)


def test_an_unknown_config_field_is_named_with_the_fields_accepted() -> None:
    with pytest.raises(HardwareConfigError) as err:
        load_hardware_config(data="{tool: {mass_kg: 0.4}}")
    assert str(
        err.value
    ) == "<string>: hardware.tool.mass_kg: unknown field; accepted: " + ", ".join(
        f.name for f in dataclasses.fields(type(HardwareConfig().tool))
    )


def test_a_yaml_syntax_error_in_the_config_is_one_line_too() -> None:
    with pytest.raises(HardwareConfigError) as err:
        load_hardware_config(data="{robot_ip: [127.0.0.1}")
    assert "<string>: YAML syntax: " in str(err.value) and "\n" not in str(err.value)


def test_unsupported_sensor_kind_fails_at_build() -> None:
    with pytest.raises(HardwareConfigError, match="ft_source") as err:
        load_hardware_config(data="{ft_source: !OptoForceUsbConfig {}}")
    assert "\n" not in str(err.value)
    config = HardwareConfig()
    config.ft_source = object()  # type: ignore[assignment]
    with pytest.raises(HardwareConfigError, match="ft_source.kind"):
        validate_hardware_config(config)


def test_config_yaml_round_trip_and_flags() -> None:
    config = load_hardware_config(
        data="""
        controller_rate_hz: 500.0
        rtde_flags: {upper_range_registers: true, no_ext_ft: true}
        ft_source: !AtiNetFtConfig {port: 49153}
        tool: {mass: 0.42, com: [0.0, 0.0, 0.03]}
        safety: {max_force: 25.0, workspace_half_extents: [0.1, 0.1, 0.05]}
        """
    )
    assert config.control_period_s == pytest.approx(0.002)
    assert isinstance(config.ft_source, ft.AtiNetFtConfig) and config.ft_source.port == 49153
    assert rtde_flag_bits(config.rtde_flags) == 1 | 8 | 64
    assert rtde_flag_bits(RtdeFlags()) == 1
    assert config.safety.max_force == 25.0 and config.tool.mass == 0.42
    interface = hi.MakeHardwareInterface(
        config, connector=lambda _c: (None, None), ft_factory=lambda *_a: FakeFt()
    )
    assert interface.supervisor.config.control_period_s == pytest.approx(0.002)


def test_pure_status_and_rate_helpers() -> None:
    reading = rs.RtdeReading(HOME, np.zeros(6), np.zeros(6), 1.0, 1, 2, True, True)
    assert not np.any(rs.status_from_reading(reading, 0, 3))
    assert rs.status_from_reading(reading, 4, 3)[ss.TIMESTAMP_FROZEN] == 1.0
    reading.safety_bits = 1 << 4  # safeguard stop counts as a protective stop
    assert rs.status_from_reading(reading, 0, 3)[ss.PROTECTIVE_STOP] == 1.0
    assert rs.controller_period([0.0, 0.0, 0.008, 0.016, 0.016, 0.024]) == pytest.approx(0.008)
    # A 500 Hz stream polled by a held-up client: mostly double steps, one single one.
    assert rs.controller_period([0.0, 0.004, 0.008, 0.010, 0.014, 0.018]) == pytest.approx(0.002)
    assert np.isnan(rs.controller_period([1.0, 1.0]))
    # Which controller's period the steps fit: a busy poller skips packages, never shortens them.
    periods = (0.008, 0.002)
    assert rs.fitting_period([0.0, 0.004, 0.010, 0.014, 0.018], periods) == pytest.approx(0.002)
    assert rs.fitting_period([0.0, 0.008, 0.024, 0.032], periods) == pytest.approx(0.008)
    assert rs.fitting_period([0.0, 0.004, 0.008], periods) == pytest.approx(0.002)
    assert np.isnan(rs.fitting_period([0.0, 0.003, 0.0061], periods))
    assert np.isnan(rs.fitting_period([1.0, 1.0], periods))
    np.testing.assert_allclose(
        ur5_kinematics.axis_angle_to_rotation(np.array([np.pi, 0, 0])),
        np.diag([1.0, -1.0, -1.0]),
        atol=1e-12,
    )

    assert rs.status_from_reading(reading, 0, 3, 0.030, 0.024)[ss.TIMESTAMP_FROZEN] == 1.0
    assert rs.status_from_reading(reading, 0, 3, 0.020, 0.024)[ss.TIMESTAMP_FROZEN] == 0.0


def test_data_delay_sees_late_packages_but_not_clock_offset_or_drift() -> None:
    delay = rs.DataDelay(window_s=2.0)
    # Host and controller clocks 1000 s apart and drifting 100 ppm; packages every 8 ms, read
    # 0-8 ms after they arrived: the delay stays within a period.
    dt, seen = 0.008, []
    for k in range(2000):
        controller = 5.0 + k * dt
        host = 1005.0 + k * dt * (1 + 1e-4) + (k % 7) * 0.001
        seen.append(delay.update(host, controller))
    assert max(seen) < dt
    # One package 30 ms late shows as 30 ms (plus the read phase), and then clears.
    late = delay.update(1005.0 + 2000 * dt * (1 + 1e-4) + 0.030, 5.0 + 2000 * dt)
    assert 0.029 < late < 0.030 + dt
    on_time = delay.update(1005.0 + 2001 * dt * (1 + 1e-4), 5.0 + 2001 * dt)
    assert on_time < dt
    # A frozen stream: the same timestamp while the host clock runs on.
    frozen = [delay.update(1030.0 + k * dt, 5.0 + 2001 * dt) for k in range(5)]
    assert frozen[-1] > frozen[0] + 3 * dt


if __name__ == "__main__":
    # Client scenario runner: python tests/test_hardware_interface.py NAME [ARGS...]
    outcome = CLIENTS[sys.argv[1]](*sys.argv[2:])
    print(json.dumps(outcome), flush=True)
    # Skip ur_rtde's destructors (each disconnect sleeps 500 ms; after a link loss they retry).
    os._exit(0)


# ------------------------------------------------------------ pacing on the controller's stream


@pytest.mark.parametrize("phase_s", [0.0, 0.004, 0.0079])
def test_rtde_stream_pacing_reads_every_package_once_on_the_controllers_clock(
    phase_s: float,
) -> None:
    # The controller's clock runs 0.5 % slow against the host's, with its packages at any phase
    # of the start: host-clock pacing would see some package twice or miss one (the drift moves
    # 40 µs a tick towards the boundary); on the stream every tick reads the next package.
    dt = 0.008
    receive = StreamingReceive(dt, clock_error=-5e-3, phase_s=phase_s)
    rig = FakeRig(HardwareConfig(pacing="rtde_stream"), receive=receive)
    rig.tick(120)
    log = rig.interface.driver.tick_log()
    # (The first tick's wait is not a period and is not logged: from the second on.)
    assert np.isnan(log["wait_end"][0])
    log = {name: values[1:] for name, values in log.items()}
    steps = np.round(np.diff(log["rtde_timestamp"]) / dt, 6)
    # Never a package twice; one skipped only when the host itself was late (a tick that
    # overran, or the machine not running this process for a while), which the pacing cannot
    # help. A tick that reads s packages on comes more than s - 1 periods after the read before
    # it: that read took package p before p + 1 was in, and this one found p + s in. (Not
    # s - 1/2: the read before may itself have come late in its period.)
    gaps = np.diff(log["wait_end"])
    assert np.all(steps >= 1.0), steps
    skipped = steps > 1.0
    assert np.all(gaps[skipped] > (steps[skipped] - 1.0) * dt), (steps[skipped], gaps[skipped])
    assert np.mean(steps == 1.0) > 0.9, steps
    assert np.all(log["servoj_sent"] > 0.5) and np.all(log["status_bits"] == 0)
    # The ticks follow the controller's slower clock: 0.5 % longer than the host's period. The
    # slope of the wake-ups over the packages read (a fit, so one late wake-up at either end
    # does not decide it), within half the effect: host-clock pacing would be 0.5 % off.
    packages = np.concatenate([[0.0], np.cumsum(steps)])
    per_package = np.polyfit(packages, log["wait_end"], 1)[0]
    assert per_package == pytest.approx(dt / (1.0 - 5e-3), rel=2.5e-3)


class CountingFt(FakeFt):
    """A sensor whose every read is a fresh sample, until `freeze()`: then the same one (a
    dropout the host clock has not caught yet: each read is still recent)."""

    def __init__(self) -> None:
        super().__init__()
        self.stale_after_s = 0.05
        self.reads, self.frozen = 0, False

    def freeze(self) -> None:
        self.frozen = True

    def latest(self) -> ft.FtSample:
        if not self.frozen:
            self.reads += 1
        return ft.FtSample(time.monotonic(), self.reads, 0, np.zeros(6), True)


def test_in_lock_step_an_ft_sample_that_stands_still_for_its_limit_in_ticks_is_stale() -> None:
    # A lock-stepped emulator may step faster than real time: the sensor's staleness counts
    # the controller's periods too, not only the host's seconds (stale_after_s 0.05: 7 ticks).
    config = HardwareConfig(pacing="rtde_stream", emulator_lock_step=True)
    rig = FakeRig(config, receive=StreamingReceive(0.008), ft_fake=CountingFt())
    rig.tick(10)
    assert not rig.interface.driver.stopped
    rig.ft.freeze()
    limit = math.ceil(rig.ft.stale_after_s / 0.008)
    rig.tick(limit)
    assert not rig.interface.driver.stopped
    rig.tick(2)
    assert rig.interface.driver.stopped and "F/T stale" in rig.interface.driver.stop_reason


def test_rtde_stream_pacing_waits_a_period_and_a_half_at_most_then_the_stale_check_stops() -> None:
    dt = 0.008
    receive = StreamingReceive(dt)
    config = HardwareConfig(pacing="rtde_stream")
    rig = FakeRig(config, receive=receive)
    rig.tick(5)
    receive.stall()
    rig.tick(config.frozen_tick_limit + 1)
    log = rig.interface.driver.tick_log()
    waits = (log["wait_end"] - log["wait_start"])[-(config.frozen_tick_limit + 1) :]
    # (Bounded, not waiting for a package that never comes; the slack is a loaded machine's
    # late wake-up.)
    assert np.all(waits < (pacing.STREAM_WAIT_PERIODS + 1.0) * dt), waits
    assert np.all(waits > pacing.STREAM_WAIT_PERIODS * dt - 1e-4), waits
    assert rig.interface.driver.stopped
    assert "RTDE data stale" in rig.interface.driver.stop_reason


class _BlockingControl(FakeControl):
    """servoStop never returns (a dying link), or fails inside ur_rtde."""

    def __init__(self, receive: FakeReceive, how: str) -> None:
        super().__init__(receive)
        self.how = how
        self.release = threading.Event()

    def servoStop(self, a):  # noqa: N802
        self.calls.append(("servoStop", a))
        if self.how == "raise":
            raise RuntimeError("End of file")
        self.release.wait(30.0)
        return True

    def disconnect(self):
        self._call("disconnect")
        if self.how == "hang":
            self.release.wait(30.0)


@pytest.mark.parametrize("how", ["hang", "raise"])
def test_a_stop_call_that_blocks_or_dies_is_abandoned_within_the_bound(how, monkeypatch) -> None:
    """The stop ends within STOP_BOUND_S whatever ur_rtde does; the record says which call
    failed or was abandoned, and the sockets are still closed."""
    # This process's record of abandoned calls, for this test only (apps end by os._exit
    # after one).
    monkeypatch.setattr(bounded_call, "_abandoned", [])
    rig = FakeRig()
    rig.control = _BlockingControl(rig.receive, how)
    rig.interface.driver.link.control = None
    rig.interface.driver.connect()
    started = time.perf_counter()
    rig.interface.driver.stop("test fault")
    elapsed = time.perf_counter() - started
    assert bool(bounded_call.abandoned_calls()) == (how == "hang")  # the app: os._exit
    rig.control.release.set()
    driver = rig.interface.driver
    assert elapsed <= rl.STOP_BOUND_S
    assert sum(rl.STOP_CALL_TIMEOUT_S.values()) <= rl.STOP_BOUND_S  # the disconnects in parallel
    events = dict(driver.link.stop_events)
    if how == "raise":
        assert events["servoStop"] == "failed: RuntimeError: End of file"
        assert not driver.link.stop_abandoned
    else:
        assert str(events["servoStop"]).startswith("abandoned")
        assert str(events["disconnect control"]).startswith("abandoned")
        assert driver.link.stop_abandoned
    assert "stopScript" not in events  # after a failing call the watchdog stops the script
    assert "disconnect receive" in events and driver.stopped


def test_the_station_factory_switches_on_the_scenario_s_hardware_flag() -> None:
    # One factory, one switch, the same port names on both branches (the hardware branch here
    # on ur_rtde's fakes).
    from station.make_station import MakeStation
    from station.scenario import apply_overrides, load_scenario

    scenario = load_scenario("press_auto_reset")
    simulated = MakeStation(scenario)
    receive = FakeReceive()
    control = FakeControl(receive)
    hardware = apply_overrides(scenario, "{hardware: true}")
    fakes = {"connector": lambda _c: (control, receive), "ft_factory": lambda *_a: FakeFt()}
    robot = MakeStation(hardware, **fakes)
    assert isinstance(robot, hi.HardwareInterface)
    assert not isinstance(simulated, hi.HardwareInterface)
    for name, size in CONTRACT_OUTPUTS.items():
        assert simulated.GetOutputPort(name).size() == robot.GetOutputPort(name).size() == size
    for name, size in CONTRACT_INPUTS.items():
        assert simulated.GetInputPort(name).size() == robot.GetInputPort(name).size() == size
