"""Tests of the loopback UR controller emulator, driven by the real ur_rtde 1.6.5 client.

The emulator runs in a subprocess (ur_rtde's constructors hold the GIL, an in-process server
would deadlock), and so does each ur_rtde client scenario: `RTDEReceiveInterface()` blocks with
no timeout, so a client that hangs is killed by `subprocess.run(timeout=...)` instead of
blocking the suite. The client scenarios are the `client_*` functions below, run as
`python tests/test_ur_emulator.py <name> [args]`; they print one JSON line of observations.

The emulator's ports are fixed (ur_rtde hard-codes them): a lock file serialises these tests
across concurrent pytest processes, and they must not run in parallel with each other.
"""

from __future__ import annotations

import dataclasses
import json
import os
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import emulator_harness as harness
import numpy as np
import pytest

from emulator import (
    ControllerCore,
    EmulatedArm,
    EmulatorConfig,
    KinematicArm,
    UrEmulator,
    parse_fault,
)
from emulator import arm as arm_module
from emulator import controller as ctl
from emulator import rtde_protocol as rp
from emulator.rtde_session import RtdeSession
from station.hardware import ft_drivers as ft
from station.hardware.rtde_status import controller_period
from systems.ur5_kinematics import axis_angle_to_rotation, ur5_forward_kinematics

ROOT = Path(__file__).resolve().parents[1]
PYTHON = sys.executable
CLIENT_TIMEOUT_S = 20.0


# ======================================================================= client scenarios
# (run in a child process; ur_rtde is imported only there)


def _connect(upper_range: bool = False):
    import rtde_control
    import rtde_receive

    host = harness.emulator_host()
    receive = rtde_receive.RTDEReceiveInterface(host)
    if upper_range:
        flags = rtde_control.RTDEControlInterface.Flags
        control = rtde_control.RTDEControlInterface(
            host, -1.0, flags.FLAG_UPLOAD_SCRIPT | flags.FLAG_UPPER_RANGE_REGISTERS
        )
    else:
        control = rtde_control.RTDEControlInterface(host)
    return control, receive


def _servo_period(receive) -> float:
    # The emulator's controller version decides the rate: poll until 8 distinct stamps and
    # take the smallest step (one step alone read 4 ms at 500 Hz in a CI run: a late poll).
    stamps = [receive.getTimestamp()]
    deadline = time.perf_counter() + 1.0
    while len(set(stamps)) < 8 and time.perf_counter() < deadline:
        time.sleep(0.0005)
        stamps.append(receive.getTimestamp())
    return round(controller_period(stamps), 4)


def client_servoj(seconds: str = "1.0", registers: str = "lower") -> dict:
    """Stream a joint-0 ramp with servoJ for `seconds`, measure loop periods and tracking."""
    control, receive = _connect(upper_range=registers == "upper")
    dt = _servo_period(receive)
    result: dict = {"dt": dt, "watchdog": control.setWatchdog(10.0)}
    q = list(receive.getActualQ())
    result["q0"] = list(q)
    stamps, errors = [], []
    # A count of periods, not a time: a loaded machine stretches periods, not the ramp.
    for _ in range(round(float(seconds) / dt)):
        t_cycle = control.initPeriod()
        q[0] += 0.2 * dt  # 0.2 rad/s ramp
        control.servoJ(q, 0.5, 0.5, dt, 0.1, 300.0)
        errors.append(abs(receive.getActualQ()[0] - q[0]))
        control.waitPeriod(t_cycle)
        stamps.append(time.perf_counter())
    settle = time.perf_counter()
    while time.perf_counter() - settle < 0.2:
        control.kickWatchdog()  # the 10 Hz watchdog would stop the script during the settle
        time.sleep(0.01)
    result["target"] = list(q)
    result["actual"] = list(receive.getActualQ())
    result["max_lag"] = max(errors)
    periods = np.diff(stamps)
    result["periods"] = {
        "n": len(periods),
        "mean": float(periods.mean()),
        "p50": float(np.median(periods)),
        "std": float(periods.std()),
        "p99": float(np.percentile(periods, 99)),
        "max": float(periods.max()),
    }
    result["tcp_pose"] = list(receive.getActualTCPPose())
    result["servo_stop"] = control.servoStop(10.0)
    result["stop_script"] = control.stopScript()
    time.sleep(0.05)
    result["runtime_after_stop"] = receive.getRuntimeState()
    control.disconnect()
    receive.disconnect()
    return result


def client_protective_stop() -> dict:
    """Servo until the protective-stop fault shows, then try servoStop."""
    control, receive = _connect()
    result: dict = {"watchdog": control.setWatchdog(10.0)}
    q = list(receive.getActualQ())
    start = time.perf_counter()
    while not receive.isProtectiveStopped() and time.perf_counter() - start < 5.0:
        t_cycle = control.initPeriod()
        q[0] += 0.0005
        control.servoJ(q, 0.5, 0.5, 0.008, 0.1, 300.0)
        control.waitPeriod(t_cycle)
    result["protective_stopped"] = receive.isProtectiveStopped()
    result["safety_status_bits"] = receive.getSafetyStatusBits()
    result["runtime_state"] = receive.getRuntimeState()
    t0 = time.perf_counter()
    result["servo_stop"] = control.servoStop(10.0)
    result["servo_stop_s"] = time.perf_counter() - t0
    q_stopped = receive.getActualQ()[0]
    for _ in range(25):  # keep commanding: a stopped arm must not follow
        q[0] += 0.01
        control.servoJ(q, 0.5, 0.5, 0.008, 0.1, 300.0)
        time.sleep(0.008)
    result["moved_after_stop"] = abs(receive.getActualQ()[0] - q_stopped)
    return result


def client_program_stopped() -> dict:
    """Wait for the program_stopped fault, then try servoStop."""
    control, receive = _connect()
    start = time.perf_counter()
    while receive.getRuntimeState() == 2 and time.perf_counter() - start < 5.0:
        time.sleep(0.01)
    result: dict = {"runtime_state": receive.getRuntimeState()}
    result["servo_stop"] = control.servoStop(10.0)
    return result


def client_link_loss() -> dict:
    """Servo through a link-loss fault; note when each side sees it and what it returns."""
    control, receive = _connect()
    control.setWatchdog(10.0)
    q = list(receive.getActualQ())
    start = time.perf_counter()
    result: dict = {"connected_before": [receive.isConnected(), control.isConnected()]}
    result["servoj_raised"] = ""
    while receive.isConnected() and time.perf_counter() - start < 5.0:
        if result["servoj_raised"]:
            time.sleep(0.008)
            continue
        t_cycle = control.initPeriod()
        q[0] += 0.0005
        try:
            control.servoJ(q, 0.5, 0.5, 0.008, 0.1, 300.0)
        except RuntimeError as err:
            # ur_rtde's other way of seeing the closed socket (when its write comes first, as
            # on a busy machine): "End of file". The receive side must still see the loss.
            result["servoj_raised"] = str(err) or type(err).__name__
            continue
        control.waitPeriod(t_cycle)
    result["receive_lost_after_s"] = time.perf_counter() - start
    stamp = receive.getTimestamp()
    time.sleep(0.3)
    result["timestamp_frozen"] = receive.getTimestamp() == stamp
    result["connected_after"] = [receive.isConnected(), control.isConnected()]
    return result


def client_stale_and_watchdog() -> dict:
    """stale_data pauses the stream with the link up; then let the RTDE watchdog expire."""
    control, receive = _connect()
    result: dict = {"watchdog": control.setWatchdog(20.0)}
    start = time.perf_counter()
    frozen_for = 0.0
    last, last_change = receive.getTimestamp(), time.perf_counter()
    while time.perf_counter() - start < 2.0:
        control.kickWatchdog()
        now_stamp = receive.getTimestamp()
        now = time.perf_counter()
        if now_stamp != last:
            last, last_change = now_stamp, now
        frozen_for = max(frozen_for, now - last_change)
        time.sleep(0.005)
    result["longest_frozen_s"] = frozen_for
    result["connected"] = receive.isConnected()
    # Silence: no input packages for 0.3 s > 1/20 Hz, so the script must stop.
    time.sleep(0.3)
    result["runtime_after_silence"] = receive.getRuntimeState()
    return result


CLIENTS = {
    name.removeprefix("client_"): fn
    for name, fn in dict(globals()).items()
    if name.startswith("client_")
}


# ======================================================================= helpers


def emulator(*args: str):
    return harness.emulator_process(*args, duration_s=40, remove_log=True)


def run_client(
    name: str, *args: str, log: Path | None = None, signal_death_ok: bool = False
) -> dict | None:
    """Run one client scenario in a child process with a hard timeout.

    With `signal_death_ok`, a client killed by a signal returns None instead of failing: ur_rtde
    1.6.5 itself sometimes dies of SIGSEGV reconnecting after the controller closed the sockets.
    """
    done = harness.run_client_script(Path(__file__).resolve(), name, args, CLIENT_TIMEOUT_S, log)
    if signal_death_ok and done.returncode < 0:
        return None
    return harness.client_result(name, done, harness.read_log(log))


# ======================================================================= tests with ur_rtde


@pytest.mark.parametrize(
    ("version", "dt", "registers"),
    [("3.15", 0.008, "lower"), ("5.11", 0.002, "lower"), ("3.15", 0.008, "upper")],
)
def test_servoj_stream_is_followed(version: str, dt: float, registers: str) -> None:
    with emulator("--controller-version", version) as log:
        result = run_client("servoj", "1.0", registers, log=log)
    assert result["dt"] == pytest.approx(dt, abs=1e-4)
    assert result["watchdog"] is True
    assert result["target"][0] - result["q0"][0] == pytest.approx(0.2, abs=0.02)
    np.testing.assert_allclose(result["actual"], result["target"], atol=2e-3)
    assert result["max_lag"] < 0.02
    periods = result["periods"]
    print(f"\nservoJ loop at {1 / dt:.0f} Hz ({version}, {registers} registers): {periods}")
    # The median: a period a busy machine stretches is not made up by shorter ones (waitPeriod
    # sleeps from each cycle's own start), so the mean grows with the load (2.18 ms seen at
    # 500 Hz with both cores kept busy by other processes).
    assert periods["p50"] == pytest.approx(dt, rel=0.05)
    # The tail is the machine's (waitPeriod sleeps on the host's clock): a host whose CPU is
    # taken by others stretches some periods several-fold, which says nothing of the emulator.
    assert periods["p99"] < 6.0 * dt
    np.testing.assert_allclose(
        result["tcp_pose"][:3], ur5_forward_kinematics(result["actual"])[:3, 3], atol=1e-3
    )
    assert result["servo_stop"] is True
    assert result["runtime_after_stop"] == ctl.RUNTIME_STOPPED


def test_protective_stop_is_seen_and_refuses_servo_stop() -> None:
    with emulator("--fault", "protective_stop@0.5") as log:
        result = run_client("protective_stop", log=log)
    print(f"\nprotective stop: {result}")
    assert result["watchdog"] is True
    assert result["protective_stopped"] is True
    assert result["safety_status_bits"] & (1 << 2)
    assert result["servo_stop"] is False
    assert result["servo_stop_s"] < 1.0
    assert result["moved_after_stop"] < 1e-3


def test_program_stopped_fault() -> None:
    with emulator("--fault", "program_stopped@0.3") as log:
        result = run_client("program_stopped", log=log)
    assert result["runtime_state"] == ctl.RUNTIME_STOPPED
    assert result["servo_stop"] is False


def test_link_loss_turns_is_connected_false() -> None:
    result = None
    for _ in range(2):  # once more, with a fresh emulator, if ur_rtde itself crashed
        with emulator("--fault", "rtde_link_loss@0.5") as log:
            result = run_client("link_loss", log=log, signal_death_ok=True)
        if result is not None:
            break
    assert result is not None, "ur_rtde died of a signal twice after the link loss"
    print(f"\nlink loss: {result}")
    assert result["connected_before"] == [True, True]
    assert result["receive_lost_after_s"] < 3.0
    assert result["connected_after"] == [False, False]
    assert result["timestamp_frozen"] is True


def test_stale_data_keeps_link_and_watchdog_stops_script() -> None:
    with emulator("--fault", "stale_data@0.5:0.4") as log:
        result = run_client("stale_and_watchdog", log=log)
    assert result["watchdog"] is True
    assert 0.3 < result["longest_frozen_s"] < 0.6
    assert result["connected"] is True
    assert result["runtime_after_silence"] == ctl.RUNTIME_STOPPED


# ======================================================================= emulator F/T sensor


def _upload_dummy_script() -> float:
    """Start the emulator's fault clock without ur_rtde (any `def` program will do); returns
    the host time of the upload, the zero of the fault times."""
    with socket.create_connection((harness.emulator_host(), 30003), timeout=2.0) as sock:
        sent_at = time.monotonic()
        sock.sendall(b"def probe():\n  global reg_offset_int = 0\nend\n")
        time.sleep(0.1)
    return sent_at


def test_emulated_ft_sensor_and_its_faults() -> None:
    with emulator("--fault", "ft_dropout@0.5:0.4", "--fault", "ft_nan@1.2:0.4"):
        start = _upload_dummy_script()
        client = ft.OptoForceEthernetClient(
            ft.OptoForceEthernetConfig(host=harness.emulator_host(), stale_after_s=0.05)
        )
        try:
            client.start()
            seen: dict[str, float] = {}
            while time.monotonic() - start < 2.0:
                sample = client.latest()
                key = "valid" if sample.valid else sample.reason
                seen.setdefault(key, time.monotonic() - start)
                time.sleep(0.005)
        finally:
            client.close()
    assert seen["valid"] < 0.5
    assert 0.5 < seen["stale"] < 0.7
    assert 1.2 < seen["non-finite (railed count)"] < 1.4


#: F/T sources other than the emulator's default, each on a port and with counts per unit of
#: its own: `--scenario` must serve them as the client reads them, or a dry run reads the forces
#: off by the ratio of the scales (before, it served every OptoForce at 10000 counts/N on 49152
#: and refused ATI).
SCENARIO_FT_SOURCES = {
    "ati_netft": "!AtiNetFtConfig {port: 49153, counts_per_force: 1000.0, counts_per_torque: "
    "2000.0, stale_after_s: 0.05}",
    "optoforce_ethernet": "!OptoForceEthernetConfig {port: 49154, counts_per_force: 1000.0, "
    "counts_per_torque: 2000.0, stale_after_s: 0.05}",
}


@pytest.mark.parametrize("kind", sorted(SCENARIO_FT_SOURCES))
def test_the_scenario_s_ft_source_is_served_as_its_client_reads_it(kind: str) -> None:
    from station.scenario import load_scenario

    # The station's sensor reads 5 N along z at rest: the tare has something to take away.
    override = (
        f"{{hardware_interface: {{ft_source: {SCENARIO_FT_SOURCES[kind]}}}, "
        "ft_sensor: {force_bias_N: [0.0, 0.0, 5.0]}}"
    )
    source = load_scenario("press_auto_reset", override).hardware_interface.ft_source
    assert source.kind == kind
    source = dataclasses.replace(source, host=harness.emulator_host())
    scenario = str(ROOT / "station/scenarios/press_auto_reset.yaml")
    readings: list[tuple[float, bool, float, str]] = []
    biased = False
    with emulator(
        "--scenario", scenario, "--override", override,
        "--fault", "ft_spike@0.4:0.3", "--fault", "ft_nan@1.3:0.2",
    ):  # fmt: skip
        start = _upload_dummy_script()
        client = ft.make_ft_source(source)
        try:
            client.start()
            while (t := time.monotonic() - start) < 1.6:
                if not biased and t > 0.85:
                    biased = client.bias()
                sample = client.latest()
                readings.append((t, sample.valid, float(sample.wrench[2]), sample.reason))
                time.sleep(0.005)
        finally:
            client.close()

    def fz(t0: float, t1: float) -> np.ndarray:
        values = np.array([f for t, ok, f, _ in readings if t0 < t < t1 and ok])
        assert values.size > 10, (t0, t1, readings[:5])
        return values

    assert biased
    np.testing.assert_allclose(fz(0.15, 0.35), 5.0, atol=0.5)  # at the client's scale
    np.testing.assert_allclose(fz(0.5, 0.65), 405.0, atol=0.5)  # the spike on top
    np.testing.assert_allclose(fz(0.95, 1.25), 0.0, atol=0.5)  # tared (ATI's bias takes no data)
    assert any(
        r == "non-finite (railed count)" for t, ok, _, r in readings if 1.3 < t < 1.55 and not ok
    )


def test_reset_switches_asks_the_running_emulator() -> None:
    host = harness.emulator_host()
    command = [PYTHON, "-m", "apps.emulate_ur", "--reset-switches", "--host", host]
    with emulator():  # the kinematic arm: no switch box to reset
        done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=20)
    assert done.returncode == 0 and done.stdout.strip() == "Failed: this arm has no switch box"
    with harness.port_lock():  # nothing serves now
        done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=20)
    assert done.returncode == 1 and f"no emulator on {host}:29999" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


def test_two_emulators_serve_side_by_side_each_on_an_address_of_its_own() -> None:
    # ur_rtde's ports are fixed: a second emulator on the machine takes another loopback address.
    other = "127.0.3.1"
    with emulator(), harness.emulator_process(duration_s=40, remove_log=True, host=other):
        for host in (harness.emulator_host(), other):
            done = subprocess.run(
                [PYTHON, "-m", "apps.emulate_ur", "--reset-switches", "--host", host],
                cwd=ROOT, capture_output=True, text=True, timeout=20,
            )  # fmt: skip
            assert done.returncode == 0, (host, done.stderr)
            assert done.stdout.strip() == "Failed: this arm has no switch box"


def test_the_emulated_operator_resets_the_box_for_the_task_named() -> None:
    from emulator.plant_arm import PlantArm
    from station.scenario import load_scenario

    arm = PlantArm(load_scenario("twist_gear_knob"))  # its own task's start: e-stop released
    state = arm._ports["switch_state"]
    emulator = UrEmulator(arm=arm, log=lambda _message: None)
    assert emulator.dashboard_reply("emulator reset switch box for reset_estop") == (
        "Switch box reset"
    )
    assert state.Eval(arm._root)[3] == 1.0  # estop.latched: the reset task's start
    assert emulator.dashboard_reply("emulator reset switch box") == "Switch box reset"
    assert state.Eval(arm._root)[3] == 0.0  # the emulated scenario's own start


def test_the_plant_arm_after_each_step_is_its_station_at_that_multiple_of_the_step() -> None:
    """A step ends at a whole multiple of dt, so a plant update due there runs in the next step
    at every step, as in the station's rig (its controllers read the state before the plant's
    update of their instant); a sum of steps had it run early in some steps (the state one
    plant step newer: a 4 ms jump in the measured position of a moving arm)."""
    from emulator.plant_arm import PlantArm
    from station.scenario import load_scenario

    scenario = load_scenario("press_auto_reset")
    stepped, exact = PlantArm(scenario), PlantArm(scenario)
    dt, q0 = 0.002, stepped.q()
    for k in range(1, 41):
        if k % 4 == 1:  # a new command each controller cycle: the wrist turning
            target = q0 + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.002 * k])
            for arm in (stepped, exact):
                arm.command_servoj(target, 0.008, 0.1, 300.0)
        stepped.step(dt)
        exact.simulator.AdvanceTo(k * dt)
        exact._refresh()
        np.testing.assert_array_equal(stepped.q(), exact.q(), err_msg=f"step {k}")
        np.testing.assert_array_equal(stepped.qd(), exact.qd(), err_msg=f"step {k}")


def test_in_lock_step_the_plant_arm_s_sensor_is_quiet_until_the_client_s_trial_starts() -> None:
    """Between a lock-stepped client's trials its driver tares the sensor (an average of its
    readings at rest): those readings carry no noise, so the tare, and with it every trial, is
    the same in every run whichever samples the average spans; the trial's own draw comes back
    with `start_trial`."""
    from emulator.plant_arm import PlantArm
    from emulator.servers import EmulatorConfig
    from station.scenario import load_scenario

    arm = PlantArm(load_scenario("press_auto_reset"))
    UrEmulator(arm=arm, config=EmulatorConfig(lock_step=True), log=lambda _message: None)

    def readings(n: int) -> np.ndarray:
        out = []
        for _ in range(n):
            arm.step(0.008)
            out.append(arm.sensor_wrench())
        return np.array(out)

    readings(100)  # the arm settles at its start pose
    at_rest = readings(10)
    np.testing.assert_allclose(at_rest - at_rest[-1], 0.0, atol=1e-6)
    arm.start_trial(1, 0.0)
    assert np.ptp(readings(10)[:, :3], axis=0).max() > 1e-3  # the trial's noise
    arm.end_trial()
    readings(50)  # the sensor's low-pass forgets the trial's noise
    np.testing.assert_allclose(readings(10) - at_rest[-1], 0.0, atol=1e-6)


def test_ft_requests_mean_what_each_protocol_says() -> None:
    from emulator.ft_sensor import ft_request_action

    def ati(command: int, count: int = 0) -> tuple[str, int] | None:
        return ft_request_action("ati_netft", ft.ati_rdt_request(command, count))

    def opto(command: int, data: int = 0) -> tuple[str, int] | None:
        return ft_request_action("optoforce_ethernet", ft.optoforce_eth_request(command, data))

    assert ati(ft.ATI_CMD_START_REALTIME, 0) == ("start", 0)
    assert ati(ft.ATI_CMD_STOP) == ("stop", 0)
    assert ati(ft.ATI_CMD_SET_SOFTWARE_BIAS) == ("bias", 1)
    assert ati(ft.OPTO_ETH_CMD_SPEED, 4) is None  # no such RDT command
    assert opto(ft.OPTO_ETH_CMD_START, 5) == ("start", 5)
    assert opto(ft.OPTO_ETH_CMD_BIAS, 0xFF) == ("bias", 1)
    assert opto(ft.OPTO_ETH_CMD_BIAS, 0) == ("bias", 0)
    assert opto(ft.OPTO_ETH_CMD_SPEED, 4) == ("speed", 4)
    assert ft_request_action("ati_netft", bytes.fromhex("4321000200000000")) is None


# ======================================================================= command line


@pytest.mark.parametrize(
    ("args", "flag"),
    [
        (["--controller-version", "4.0"], "--controller-version"),
        (["--fault", "meteor@1"], "--fault"),
        (["--fault", "ft_nan@soon"], "--fault"),
        (["--duration", "-1"], "--duration"),
        (["--rt-priority", "100"], "--rt-priority"),
        (["--rt-priority", "high"], "--rt-priority"),
        (["--host", "10.0.0.1"], "--host"),
        (["--host", "robot"], "--host"),
        (["--fault-clock", "hour"], "--fault-clock"),
        (["--fault-clock", "script", "--lock-step"], "--fault-clock script"),
        (["--override", "{switch_preset: datasheet}"], "--override: only with --scenario"),
        (["--physics-core", "0"], "--physics-core 0: only in real time with --scenario"),
        (["--scenario", "station/scenarios/press_estop.yaml", "--lock-step", "--physics-core",
          "0"], "--physics-core 0: only in real time"),
        (["--scenario", "station/scenarios/press_estop.yaml", "--physics-core", "4096"],
         "--physics-core 4096: expected one of the cores"),
        (["--scenario", "station/scenarios/press_estop.yaml", "--override",
          "{switch_preset: firm}"], "switch_preset"),
        (["--scenario", "station/scenarios/press_estop.yaml", "--override",
          "{hardware_interface: {ft_source: {host: 192.168.1.5}}}"], "ft_source.host"),
        (["--scenario", "station/scenarios/press_estop.yaml", "--override",
          "{hardware_interface: {ft_source: !OptoForceUsbConfig {}}}"], "unknown tag"),
    ],
)  # fmt: skip
def test_bad_arguments_exit_2_with_one_line(args: list[str], flag: str) -> None:
    done = subprocess.run(
        [PYTHON, "-m", "apps.emulate_ur", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=20.0,
    )
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and flag in lines[0] and "Traceback" not in done.stderr


def test_the_emulated_station_takes_the_run_s_overrides() -> None:
    from apps.emulate_ur import _load

    scenario = _load(str(ROOT / "station/scenarios/press_estop.yaml"), "{switch_preset: datasheet}")
    assert scenario.switch_preset == "datasheet" and scenario.task == "press_estop"


def test_help_says_what_the_scenario_does() -> None:
    done = subprocess.run(
        [PYTHON, "-m", "apps.emulate_ur", "--help"], cwd=ROOT, capture_output=True, text=True
    )
    help_text = " ".join(done.stdout.split())
    assert done.returncode == 0 and "the arm is that scenario's simulated station" in help_text


# ======================================================================= pure parts


def test_fault_parsing() -> None:
    fault = parse_fault("stale_data@1.5:0.25")
    assert (fault.kind, fault.at, fault.duration) == ("stale_data", 1.5, 0.25)
    assert fault.active(1.6) and not fault.active(1.8) and not fault.active(None)
    assert parse_fault("ft_spike@2").duration == pytest.approx(0.005)
    for bad in ("ft_nan", "meteor@1", "ft_nan@-1", "ft_nan@1:0"):
        with pytest.raises(ValueError):
            parse_fault(bad)


def test_ur5_forward_kinematics_at_zero() -> None:
    # All joints zero: the arm lies along -x; hand-summed from the DH table.
    position = ur5_forward_kinematics([0.0] * 6)[:3, 3]
    np.testing.assert_allclose(position, [-0.81725, -0.19145, -0.005491], atol=1e-6)


def test_frame_splitter_and_type_table() -> None:
    frames = rp.pack_frame(rp.REQUEST_PROTOCOL_VERSION, b"\x00\x02") + rp.pack_frame(
        rp.CONTROL_PACKAGE_START
    )
    splitter = rp.FrameSplitter()
    got = list(splitter.feed(frames[:4])) + list(splitter.feed(frames[4:]))
    assert got == [(ord("V"), b"\x00\x02"), (ord("S"), b"")]
    assert rp.output_type("actual_q") == "VECTOR6D"
    assert rp.output_type("output_int_register_47") == "INT32"
    assert rp.output_type("output_int_register_48") is None
    assert rp.input_type("input_double_register_23") == "DOUBLE"
    assert rp.input_type("output_int_register_0") is None


def test_register_protocol_without_sockets() -> None:
    core = ControllerCore(KinematicArm())
    core.script_uploaded("def rtde_control():\n  global reg_offset_int = 0\nend\n")
    assert core.reply() == ctl.REPLY_READY
    servoj = {"input_int_register_0": ctl.CMD_SERVOJ}
    servoj.update({f"input_double_register_{i}": 0.1 for i in range(11)})
    core.on_input(servoj)
    assert core.reply() == ctl.REPLY_READY
    core.on_input({"input_int_register_0": ctl.CMD_SET_WATCHDOG, "input_double_register_0": 10})
    assert core.reply() == ctl.REPLY_DONE
    core.on_input({"input_int_register_0": ctl.CMD_NONE})
    assert core.reply() == ctl.REPLY_READY
    core.protective_stop = True
    core.on_input({"input_int_register_0": ctl.CMD_SERVO_STOP})
    assert core.reply() == ctl.REPLY_READY  # a stopped script never answers 'done'
    status = core.status()
    assert status.commands[ctl.CMD_SERVOJ] == 1 and status.commands[ctl.CMD_SERVO_STOP] == 1
    assert status.safety_status_bits == ctl.SAFETY_PROTECTIVE_STOP_BIT
    assert ctl.parse_register_offset("global reg_offset_int = 24") == 24
    # ur_rtde 1.6.5 puts the value after the marker comment's newline.
    injected = "global reg_offset_int = # int register offset\n24    global force_mode_type = 2"
    assert ctl.parse_register_offset(injected) == 24


def test_lock_step_holds_each_package_for_the_answer_to_the_last_until_the_stream_ends() -> None:
    core = ControllerCore(KinematicArm())
    core.script_uploaded("def rtde_control():\n  global reg_offset_int = 0\nend\n")

    def servoj(stamp: float) -> dict:
        """A lock-stepped client's servoJ answering the package stamped `stamp` (its speed
        argument, station/hardware/pacing.py)."""
        values = {"input_int_register_0": ctl.CMD_SERVOJ}
        values.update({f"input_double_register_{i}": 0.1 for i in range(11)})
        values["input_double_register_6"] = stamp % ctl.STAMP_MODULUS_S
        return values

    # No servoJ yet: nothing is waited for.
    started = time.perf_counter()
    assert core.hold_for_answer(1.000, timeout_s=5.0) is False
    assert time.perf_counter() - started < 1.0
    # From the first servoJ on, each package waits for the answer to the one before it,
    # named by its stamp: an answer to an older package does not count, however it is timed.
    core.on_input(servoj(1.000))
    threading.Timer(0.05, core.on_input, (servoj(1.008),)).start()
    assert core.hold_for_answer(1.008, timeout_s=5.0) is True
    core.on_input(servoj(1.016))
    assert core.hold_for_answer(1.016, timeout_s=5.0) is True  # already in
    assert core.hold_for_answer(1.024, timeout_s=0.05) is False  # an old answer: the stream ends
    # After that no package is held until a servoJ; a stamp a modulus later is a new package.
    started = time.perf_counter()
    assert core.hold_for_answer(1.024, timeout_s=5.0) is False
    assert time.perf_counter() - started < 1.0
    core.on_input(servoj(1.024 + ctl.STAMP_MODULUS_S))
    assert core.hold_for_answer(1.024 + ctl.STAMP_MODULUS_S, timeout_s=5.0) is True
    # Another command (here zeroFtSensor) ends the stream at once: the hold lets go.
    zero = {"input_int_register_0": ctl.CMD_ZERO_FT_SENSOR}
    threading.Timer(0.05, core.on_input, (zero,)).start()
    started = time.perf_counter()
    assert core.hold_for_answer(1.032 + ctl.STAMP_MODULUS_S, timeout_s=5.0) is False
    assert time.perf_counter() - started < 1.0


def test_in_lock_step_each_episode_s_first_servoj_starts_that_trial_on_the_arm() -> None:
    """The driver names its episode in servoJ's acceleration (pacing.servoj_acceleration); the
    first servoJ of an episode answers the package the episode's first tick read, and the
    arm's trial began at that package's time: so long ago, on the controller's clock. The
    first untagged servoJ after an episode ends its trial."""
    from station.hardware.config import HardwareConfig
    from station.hardware.pacing import servoj_acceleration

    started: list[tuple[int, float]] = []
    events: list[str] = []

    class TrialArm(KinematicArm):
        def start_trial(self, iteration: int, elapsed_s: float) -> None:
            started.append((iteration, elapsed_s))
            events.append(f"start {iteration}")

        def end_trial(self) -> None:
            events.append("end")

    now = [10.0]
    core = ControllerCore(TrialArm(), clock=lambda: now[0])
    core.script_uploaded("def rtde_control():\n  global reg_offset_int = 0\nend\n")
    config = dataclasses.replace(HardwareConfig(), emulator_lock_step=True)

    def servoj(stamp: float, episode: int | None) -> dict:
        values = {"input_int_register_0": ctl.CMD_SERVOJ}
        values.update({f"input_double_register_{i}": 0.1 for i in range(11)})
        values["input_double_register_6"] = stamp % ctl.STAMP_MODULUS_S
        values["input_double_register_7"] = servoj_acceleration(config, episode)
        return values

    def at(t: float, stamp: float, episode: int | None) -> None:
        now[0] = 10.0 + t  # the core's clock starts at 10: its packages' stamps at 0
        core.on_input(servoj(stamp, episode))

    at(1.002, 0.992, None)  # homing: no episode
    at(1.010, 1.000, None)
    at(1.018, 1.008, 7)  # episode 7's first tick answered the package at 1.008
    at(1.026, 1.016, 7)
    at(3.006, 2.992, None)  # homing again
    at(3.012, 3.000, 7)  # the same episode once more, after a move: a new trial
    at(4.504, 4.496, 31)  # a package stamped past the modulus
    assert [k for k, _ in started] == [7, 7, 31]
    np.testing.assert_allclose([s for _, s in started], [0.010, 0.012, 0.008], atol=1e-9)
    assert events == ["start 7", "end", "start 7", "start 31"]  # no end before the first
    assert servoj_acceleration(HardwareConfig(), 7) == 0.0  # a UR is never sent a tag


def test_a_servoj_is_executed_from_the_next_cycle_and_a_stop_drops_it() -> None:
    arm = KinematicArm()
    core = ControllerCore(arm)
    core.script_uploaded("def rtde_control():\n  global reg_offset_int = 0\nend\n")
    q0 = arm.q()
    target = q0 + 0.05
    servoj = {"input_int_register_0": ctl.CMD_SERVOJ}
    servoj.update({f"input_double_register_{i}": v for i, v in enumerate(target)})
    servoj.update({"input_double_register_8": 0.008, "input_double_register_9": 0.1,
                   "input_double_register_10": 300.0})  # fmt: skip
    core.on_input(servoj)
    for _ in range(10):
        core.tick(0.002)
    np.testing.assert_allclose(arm.q(), q0)  # received, not executed: its cycle has not come
    core.start_cycle()
    for _ in range(10):
        core.tick(0.002)
    assert np.all(arm.q() > q0 + 1e-4)
    moved = arm.q()
    core.on_input(servoj | {"input_double_register_0": float(q0[0])})
    core.on_input({"input_int_register_0": ctl.CMD_SERVO_STOP})
    core.start_cycle()  # the stop came after the servoJ: nothing is left to execute
    for _ in range(200):
        core.tick(0.002)
    assert arm.q()[0] >= moved[0] - 1e-9  # brought to rest, not sent back towards q0


class _CountingArm(KinematicArm):
    """A KinematicArm that counts its steps (the emulator's loop ticks)."""

    steps = 0

    def step(self, dt: float) -> None:
        self.steps += 1
        super().step(dt)


class _OnPackage:
    """An RTDE connection that calls `callback` for every state package it is sent."""

    def __init__(self, callback: Callable[[], None]) -> None:
        self._callback = callback

    def sendall(self, frame: bytes) -> None:
        if frame[2] == rp.DATA_PACKAGE:
            self._callback()


def _scripted_emulator(arm: EmulatedArm) -> UrEmulator:
    """An emulator of `arm` in this process, ur_rtde's control script uploaded, not started."""
    config = EmulatorConfig(host=harness.emulator_host(), serve_ft=False)
    emulator = UrEmulator(arm=arm, config=config, log=lambda _message: None)
    emulator.core.script_uploaded("def rtde_control():\n  global reg_offset_int = 0\nend\n")
    return emulator


def _stream_packages(emulator: UrEmulator, connection: object, seconds: float) -> None:
    """Run `emulator` for `seconds` with one RTDE session streaming timestamp and actual_q at
    125 Hz into `connection` (its `sendall` gets every frame), then stop it."""
    session = RtdeSession(emulator, connection)
    emulator.start()
    try:
        recipe = struct.pack(">d", 125.0) + b"timestamp,actual_q"
        session.handle(rp.CONTROL_PACKAGE_SETUP_OUTPUTS, recipe)
        session.handle(rp.CONTROL_PACKAGE_START, b"")
        emulator.add_session(session)
        time.sleep(seconds)
    finally:
        emulator.stop()


def test_in_real_time_each_package_goes_out_at_its_cycle_s_start_every_cycle_alike() -> None:
    """In real time the loop decides packages and cycle starts on its own ticks: a state package
    goes out at the tick its cycle starts at (so the command answering it acts from the next
    cycle's first tick), and every cycle holds the same ticks of the arm, whatever the host's
    timing does to the instant a tick runs."""
    arm = _CountingArm()
    config = EmulatorConfig(host=harness.emulator_host(), serve_ft=False)
    packages: list[int] = []
    cycles: list[int] = []

    class Connection:
        def sendall(self, frame: bytes) -> None:
            if frame[2] == rp.DATA_PACKAGE:
                packages.append(arm.steps)

    with harness.port_lock():
        emulator = UrEmulator(arm=arm, config=config, log=lambda _message: None)
        start_cycle = emulator.core.start_cycle

        def counted_start_cycle() -> None:
            cycles.append(arm.steps)
            start_cycle()

        emulator.core.start_cycle = counted_start_cycle
        _stream_packages(emulator, Connection(), 1.0)
    ticks_per_cycle = round(0.008 / emulator.config.controller.tick_s)
    assert len(packages) > 50
    assert set(np.diff(packages)) == {ticks_per_cycle}
    assert set(packages) <= set(cycles)
    assert set(np.diff(cycles)) == {ticks_per_cycle}


def test_a_command_answering_a_package_is_executed_from_the_next_cycle_however_soon() -> None:
    """The cycle starts (the last command is executed) before its package goes out: a client
    that answers a package at once, here inside the package's own send, still moves the arm
    from the next cycle on. (Executed in the package's own cycle, a command ran a cycle early
    whenever the client's answer beat the emulator's loop to its cycle start: on a loaded
    machine, now and then, also in lock step.)"""
    arm = _CountingArm()
    sent: list[int] = []  # the tick of each package
    executed: dict[int, int] = {}  # package index -> the tick its answer was executed at

    with harness.port_lock():
        emulator = _scripted_emulator(arm)
        core = emulator.core

        def answer_at_once() -> None:
            sent.append(arm.steps)
            answer = {"input_int_register_0": ctl.CMD_SERVOJ}
            answer.update({f"input_double_register_{i}": 0.1 for i in range(11)})
            answer["input_double_register_0"] = float(len(sent))  # names the package
            core.on_input(answer)

        start_cycle = core.start_cycle

        def recording_start_cycle() -> None:
            pending = core._servoj_pending
            if pending is not None:
                executed[round(pending[0][0])] = arm.steps
            start_cycle()

        core.start_cycle = recording_start_cycle
        _stream_packages(emulator, _OnPackage(answer_at_once), 0.5)
    ticks_per_cycle = round(0.008 / emulator.config.controller.tick_s)
    assert len(executed) > 20, executed
    for package, tick in executed.items():
        assert tick == sent[package - 1] + ticks_per_cycle, (package, tick, sent[package - 1])


class _StallingArm(_CountingArm):
    """A _CountingArm whose every STALL_EVERY-th step, the last of a cycle, takes STALL_S (a
    slow contact solve): the next package goes out late, and the loop catches up its next ticks
    back to back. It keeps the host time each step began and ended."""

    STALL_EVERY, STALL_S = 40, 0.009

    def __init__(self) -> None:
        super().__init__()
        self.began: list[float] = []
        self.ended: list[float] = []

    def step(self, dt: float) -> None:
        self.began.append(time.perf_counter())
        super().step(dt)
        if self.steps % self.STALL_EVERY == 0:
            time.sleep(self.STALL_S)
        self.ended.append(time.perf_counter())


def test_in_real_time_a_stalled_physics_step_leaves_a_streaming_client_its_period() -> None:
    """After a physics step that ran long, the loop catches up its ticks back to back; a UR's
    cycles are a grid of the host's clock, so within a period of it no cycle may begin before a
    streaming client has answered the last package or had a whole period since it went out
    (catching up without waiting gave the client a millisecond: its command acted a cycle late
    and the next replaced it)."""
    import queue

    arm = _StallingArm()
    servoj = {"input_int_register_0": ctl.CMD_SERVOJ}
    servoj.update({f"input_double_register_{i}": 0.1 for i in range(11)})
    sent: list[float] = []  # the host time each package went out
    # The host time the servoJ answering each (in order) was handed over, and once it was in.
    answers: list[float] = []
    answered: list[float] = []
    cycles: list[tuple[float, int]] = []  # the host time each cycle began, and its tick
    outstanding: queue.Queue[float | None] = queue.Queue()

    def client() -> None:  # answers each package 3 ms after it went out, as a client computes
        while (at := outstanding.get()) is not None:
            time.sleep(max(at + 0.003 - time.perf_counter(), 0.0))
            answers.append(time.perf_counter())
            core.on_input(servoj)
            answered.append(time.perf_counter())

    with harness.port_lock():
        emulator = _scripted_emulator(arm)
        core = emulator.core

        def answer_later() -> None:
            sent.append(time.perf_counter())
            outstanding.put(sent[-1])

        start_cycle = core.start_cycle

        def timed_start_cycle() -> None:
            cycles.append((time.perf_counter(), arm.steps))
            start_cycle()

        core.start_cycle = timed_start_cycle
        answering = threading.Thread(target=client)
        answering.start()
        try:
            _stream_packages(emulator, _OnPackage(answer_later), 1.5)
        finally:
            outstanding.put(None)
            answering.join(timeout=5.0)
    period, dt = 0.008, emulator.config.controller.tick_s
    # The loop's schedule: tick i is due at origin + i dt (a tick begins no sooner).
    origin = min(t - i * dt for i, t in enumerate(arm.began))
    checked = 0
    for i in range(1, min(len(sent), len(answered)) - 1):
        if answered[i - 1] > sent[i] - 5e-4:
            continue  # the client was late with the package before: not streaming on time
        begun, tick = next(c for c in cycles if c[0] > sent[i])
        behind = arm.ended[tick - 1] - (origin + tick * dt)
        if behind > 0.5 * period:
            continue  # the loop ran far behind the host's clock there: it catches up
        assert begun >= min(answers[i], sent[i] + period) - 5e-4, (i, sent[i], begun, answers[i])
        checked += 1
    assert arm.steps // _StallingArm.STALL_EVERY >= 5 and checked > 20, checked


def test_the_controller_counts_commands_that_missed_their_cycle() -> None:
    """A servoJ that comes after its cycle began leaves that cycle without a new command and
    piles up with the next one, which replaces it: the emulator's record of its timing (in
    its exit summary). A stream's start and end are neither."""
    arm = KinematicArm()
    core = ControllerCore(arm)
    core.script_uploaded("def rtde_control():\n  global reg_offset_int = 0\nend\n")
    servoj = {"input_int_register_0": ctl.CMD_SERVOJ}
    servoj.update({f"input_double_register_{i}": v for i, v in enumerate(arm.q())})
    servoj.update({"input_double_register_8": 0.008, "input_double_register_9": 0.1,
                   "input_double_register_10": 300.0})  # fmt: skip
    for arrivals in (0, 1, 1, 0, 2, 1, 0, 0, 0, 0, 1):  # servoJs received in each cycle
        for _ in range(arrivals):
            core.on_input(servoj)
        core.start_cycle()
    timing = core.cycle_timing
    assert (timing.cycles, timing.late, timing.overwritten) == (5, 1, 1)
    assert "1 inside a stream had none (late), 1 commands replaced" in timing.summary()


@pytest.mark.parametrize("clock", ["script", "stream"])
def test_on_the_stream_clock_a_fault_counts_only_the_seconds_of_a_servoj_stream(clock: str) -> None:
    servoj = {"input_int_register_0": ctl.CMD_SERVOJ}
    servoj.update({f"input_double_register_{i}": 0.1 for i in range(11)})
    config = EmulatorConfig(host=harness.emulator_host(), serve_ft=False, fault_clock=clock)
    with harness.port_lock():
        emulator = UrEmulator(config=config, faults=[parse_fault("protective_stop@0.3")],
                              log=lambda _message: None)  # fmt: skip
        emulator.start()
        try:
            emulator.core.script_uploaded("def rtde_control():\n  global reg_offset_int = 0\nend\n")
            time.sleep(0.6)  # no servoJ: on the stream clock no time passes
            idle = emulator.core.fault_active("protective_stop")
            streamed = time.monotonic()
            while time.monotonic() - streamed < 0.5:  # 0.5 s of a 125 Hz servoJ stream
                emulator.core.on_input(servoj)
                time.sleep(0.008)
            on = emulator.core.fault_active("protective_stop")
            script_time = emulator.core.script_time()
        finally:
            emulator.stop()
    assert on
    if clock == "script":
        assert idle and script_time == pytest.approx(1.1, abs=0.1)
    else:
        # The 0.5 s streamed, and the fault's own seconds once on (it runs its course).
        assert not idle and script_time == pytest.approx(0.5, abs=0.1)


def test_ft_stream_sends_on_its_period_counts_down_and_skips_ahead_when_far_behind() -> None:
    from emulator.ft_sensor import FtStream

    stream = FtStream(speed=2)
    assert stream.take_due(0.0) is None  # nobody asked
    stream.request("start", 3, ("127.0.0.1", 5000), now=1.0)
    sent = [t for t in 1.0 + 1e-9 + 0.001 * np.arange(20) if stream.take_due(float(t))]
    assert len(sent) == 3 and sent[1] - sent[0] == pytest.approx(0.002)  # 3 samples at 500 Hz
    assert stream.peer is None and stream.sequence == 3
    stream.request("start", 0, ("127.0.0.1", 5000), now=2.0)
    stream.request("speed", 4, None, now=2.0)
    assert stream.take_due(2.0) == ("127.0.0.1", 5000)
    assert stream.take_due(2.001) is None and stream.take_due(2.004) is not None
    assert stream.take_due(3.0) is not None and stream.next_send == pytest.approx(3.004)


def test_kinematic_arm_is_an_emulated_arm_and_tracks() -> None:
    arm = KinematicArm()
    assert isinstance(arm, EmulatedArm)
    target = np.array(arm.q()) + 0.1
    arm.command_servoj(target, 0.008, 0.1, 300.0)
    for _ in range(200):
        arm.step(0.002)
    np.testing.assert_allclose(arm.q(), target, atol=1e-6)
    arm.command_servoj(target + 1.0, 0.008, 0.1, 300.0)
    arm.step(0.002)
    arm.servo_stop(10.0)
    for _ in range(400):
        arm.step(0.002)
    assert np.all(arm.qd() == 0.0)
    np.testing.assert_allclose(arm.tcp_pose()[:3], ur5_forward_kinematics(arm.q())[:3, 3])


def test_wrench_to_tcp_frame() -> None:
    # Tool pointing down (rotation pi about x): a base +z push reads -z on the sensor.
    pose = [0.1, 0.2, 0.3, np.pi, 0.0, 0.0]
    np.testing.assert_allclose(
        arm_module.base_wrench_to_tcp_frame(pose, [1.0, 2.0, 10.0, 0.0, 0.0, 0.5]),
        [1.0, -2.0, -10.0, 0.0, 0.0, -0.5],
        atol=1e-12,
    )
    # Pose round trip, including the home pose whose rotation is (almost exactly) pi.
    rng = np.random.default_rng(0)
    for q in [arm_module.UR5_HOME_Q, *rng.uniform(-3.0, 3.0, (200, 6))]:
        transform = ur5_forward_kinematics(q)
        pose = arm_module.pose_from_transform(transform)
        np.testing.assert_allclose(axis_angle_to_rotation(pose[3:]), transform[:3, :3], atol=1e-9)


def test_fault_effects_on_the_tcp_wrench() -> None:
    clock = [0.0]
    faults = [parse_fault("ft_spike@1:0.1"), parse_fault("ft_nan@2:0.1")]
    core = ControllerCore(KinematicArm(), faults=faults, clock=lambda: clock[0])
    np.testing.assert_array_equal(core.tcp_wrench(), np.zeros(6))  # script not started
    core.script_uploaded("def p():\nend\n")
    clock[0] = 1.05
    assert core.tcp_wrench()[2] == pytest.approx(400.0)
    clock[0] = 2.05
    assert np.all(np.isnan(core.tcp_wrench()))
    clock[0] = 3.0
    np.testing.assert_array_equal(core.tcp_wrench(), np.zeros(6))
    assert core.jitter_delay() == 0.0
    core.faults.append(parse_fault("latency_jitter@3:0.2"))
    delays = [core.jitter_delay() for _ in range(50)]
    assert 0.0 < max(delays) <= ctl.JITTER_MAX_S
    core.faults.append(parse_fault("protective_stop@3.5"))
    clock[0] = 3.6
    core.tick(0.002)
    assert core.protective_stop and core.runtime_state == ctl.RUNTIME_PAUSED


def test_each_fault_is_logged_once_when_it_starts() -> None:
    # The fault-run tests tell a busy machine's stop from the fault's by this line.
    clock, lines = [0.0], []
    faults = [parse_fault("stale_data@1:0.5"), parse_fault("protective_stop@2")]
    core = ControllerCore(KinematicArm(), faults=faults, clock=lambda: clock[0], log=lines.append)
    core.script_uploaded("def p():\nend\n")
    for t in (0.5, 1.2, 1.3, 2.1, 2.2):
        clock[0] = t
        core.tick(0.002)
    announced = [line for line in lines if line.startswith("fault ")]
    assert announced == [
        "fault stale_data from script time 1.200 s",
        "fault protective_stop from script time 2.100 s",
    ], lines


if __name__ == "__main__":
    # Client scenario runner: python tests/test_ur_emulator.py NAME [ARGS...]
    harness.run_at_client_rt_priority()
    outcome = CLIENTS[sys.argv[1]](*sys.argv[2:])
    print(json.dumps(outcome), flush=True)
    # Skip ur_rtde's destructors (each disconnect sleeps 500 ms; after a link loss they retry).
    os._exit(0)
