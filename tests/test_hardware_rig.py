"""The learning loop on the hardware path (station/hardware_rig.py) against the emulated UR whose
arm is the station's MultibodyPlant (`apps.emulate_ur --scenario`, emulator/plant_arm.py).

As in tests/test_hardware_interface.py, the emulator runs in a subprocess under the shared port
lock, and so does the client (`client_*` below, run as `python tests/test_hardware_rig.py NAME
[ARGS]`, printing one JSON line): ur_rtde's constructors hold the GIL and RTDEReceiveInterface()
blocks without timeout, so a hung client is killed by `subprocess.run(timeout=...)`; the
emulator is always terminated (then killed) when the block ends.
"""

import dataclasses
import json
import os
import pty
import select
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import emulator_harness as harness
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script: the client child process
    sys.path.insert(0, str(ROOT))

PYTHON = sys.executable
SCENARIO = "station/scenarios/press_auto_reset.yaml"
TASK = "press_auto_reset"
METHOD = "sg_ilc"
ITERATIONS = 3
CLIENT_TIMEOUT_S = 120.0  # a hang, not a slow machine: lock step runs at the machine's pace
EMULATOR_START_TIMEOUT_S = 20.0  # the station model is built before the servers start
#: The injected protective stop's time on the lock-stepped emulator's clock (the client's
#: ticks): each iteration is a ~0.2 s homing move and its 2 s trial, so 3.4 s is the middle of
#: the second trial.
PROTECTIVE_STOP_AT_S = 3.4


# ======================================================================= client scenarios


#: The emulator's --override for each F/T source the learning test runs with (OptoForce is the
#: scenario's own; ATI's Net F/T at its default 1e6 counts per unit, on the same port; the
#: controller's TCP force, base axes, over RTDE).
FT_OVERRIDES = {
    "optoforce_ethernet": "",
    "ati_netft": "{hardware_interface: {ft_source: !AtiNetFtConfig {}}}",
    "rtde_tcp_force": "{hardware_interface: {ft_source: !RtdeTcpForceConfig {}}}",
}
#: The client's own ft_source (ft_drivers) for each.
SOURCE_CONFIGS = {
    "optoforce_ethernet": "OptoForceEthernetConfig",
    "ati_netft": "AtiNetFtConfig",
    "rtde_tcp_force": "RtdeTcpForceConfig",
}


def _build_rig(
    ft_kind: str = "optoforce_ethernet", task: str = TASK, method: str = METHOD, operator=None
):
    from station.experiment import load_station_reference
    from station.hardware import ft_drivers as ft
    from station.hardware_rig import build_hardware_rig
    from station.scenario import load_scenario
    from station.station_rig import reference_samples
    from station.tasks import load_task

    scenario = load_scenario(f"station/scenarios/{task}.yaml")
    table = load_station_reference(task)
    dt = scenario.control_period_s
    reference = reference_samples(table, dt, int(round(table[-1, 0] / dt)))
    # The scenario's hardware section (its safety limits) against the emulator in lock step,
    # so that only the injected fault stops it, however loaded the machine.
    source = getattr(ft, SOURCE_CONFIGS[ft_kind])()
    config = harness.lock_stepped(
        dataclasses.replace(scenario.hardware_interface, ft_source=source, rt_priority=0)
    )
    return build_hardware_rig(
        scenario, method, reference, load_task(task).u0, config, operator=operator
    )


def _episode_packages(rig) -> dict:
    """How many controller packages each tick read inside the episodes, from each one's third
    tick on (an episode starts on the free-running emulator, lock-stepped from the client's
    first servoJ), where it skipped, and the ticks' periods (ms), which in lock step are the
    machine's, not the controller's."""
    log = rig.interface.driver.tick_log()
    dt = rig.interface.driver.config.control_period_s
    steps = np.round(np.diff(log["rtde_timestamp"]) / dt).astype(int)
    periods = np.diff(log["host_time"]) * 1e3
    # Between episodes the controller's clock runs on: a jump of many packages.
    episodes = np.split(steps, np.flatnonzero(steps > round(0.1 / dt)))
    settled = np.concatenate([e[1:][2:] if i else e[2:] for i, e in enumerate(episodes)])
    return {
        "steps": np.unique(settled, return_counts=True)[0].tolist(),
        "single_share": float(np.mean(settled == 1)),
        "skipped_at": [
            [i, np.flatnonzero(e > 1).tolist()] for i, e in enumerate(episodes) if np.any(e > 1)
        ],
        "ticks": int(settled.size),
        "period_p50_ms": float(np.median(periods)),
    }


def client_learn(ft_kind: str) -> dict:
    """ITERATIONS of the learner on the emulated station, reading the F/T sensor `ft_kind`
    (FT_OVERRIDES); RMSE, timing, what the arm measured."""
    from station.iteration_runner import IterationRunner

    rig = _build_rig(ft_kind)
    try:
        runner = IterationRunner(rig)  # as experiment.run_job builds it
        wall = time.perf_counter()
        result = runner.run(ITERATIONS)
        wall = time.perf_counter() - wall
        message = rig.status_fault(runner.context)
        last = result.last
        return {
            "rmse": result.rmse,
            "aborted": result.aborted,
            "diverged": result.diverged,
            "disturbed": sorted(result.disturbed),
            "message": message,
            "min_force": float(np.min(last.measured[:, 2])),
            "min_reference_force": float(np.min(last.reference[:, 2])),
            "max_x": float(np.max(last.measured[:, 1])),
            "homing": [[h.ok, h.duration_s, h.distance_rad, h.error_rad] for h in rig.homing_log],
            "bias": rig.bias_log,
            "packages": _episode_packages(rig),
            "compute": rig.interface.driver.tick_stats(),
            "wall_s": wall,
        }
    finally:
        rig.close()


def client_fault() -> dict:
    """ITERATIONS with a protective stop injected by the emulator during the second one."""
    from station.iteration_runner import IterationRunner

    rig = _build_rig()
    try:
        runner = IterationRunner(rig)  # as experiment.run_job builds it
        snapshots = {}

        def keep(k, _episode, _rmse) -> None:
            snapshots[k] = rig.learner.snapshot(runner.learner_context)

        result = runner.run(ITERATIONS, on_iteration=keep)
        before, after = snapshots[0][0], rig.learner.schedule(runner.learner_context)
        initial = rig.learner.initial_schedule()
        driver = rig.interface.driver
        return {
            "rmse": result.rmse,
            "aborted": result.aborted,
            "diverged": result.diverged,
            "message": rig.status_fault(runner.context),
            "schedule_kept": bool(
                np.array_equal(before.parameters, after.parameters)
                and np.array_equal(before.feedforward, after.feedforward)
            ),
            "learned_once": not np.array_equal(before.parameters, initial.parameters)
            or not np.array_equal(before.feedforward, initial.feedforward),
            "disturbed": sorted(result.disturbed),
            "stopped": driver.stopped,
            "stop_reason": driver.stop_reason,
            "stop_events": [list(map(str, e)) for e in driver.link.stop_events],
            "servoj_count": driver.servoj_count,
            "homing": [[h.ok, h.why] for h in rig.homing_log],
        }
    finally:
        rig.close()


def _run_and_close(rig, iterations: int) -> dict:
    """Run `iterations` on the rig as experiment.run_job does and close it; what happened."""
    from station.iteration_runner import IterationRunner

    try:
        runner = IterationRunner(rig)
        result = runner.run(iterations)
        driver = rig.interface.driver
        return {
            "aborted": result.aborted,
            "message": rig.status_fault(runner.context),
            "rmse": result.rmse,
            "stopped": driver.stopped,
            "stop_reason": driver.stop_reason,
            "operator_log": rig.operator_log,
            "homing": [[h.ok, h.why] for h in rig.homing_log],
        }
    finally:
        rig.close()


def client_collide() -> dict:
    """One iteration with the switch box 10 mm nearer than the client's scenario puts it (the
    emulator's own scenario is shifted): the homing move runs into the button."""
    return _run_and_close(_build_rig(), 1)


def client_stay_put(task: str) -> dict:
    """Two iterations of `task`, the emulated operator putting its switch back before each."""
    from emulator.servers import send_reset_switches

    asked, replies = [], []

    def operator(instruction: str) -> None:
        asked.append(instruction)
        replies.append(send_reset_switches(task, host=harness.emulator_host()))

    rig = _build_rig(task=task, method="sg_ilc_prior", operator=operator)
    driver, tared_at = rig.interface.driver, []
    bias_ft = driver.bias_ft

    def recording_bias_ft(context, in_contact: bool = False):
        tared_at.append(rig.interface.measured_positions().tolist())
        return bias_ft(context, in_contact)

    driver.bias_ft = recording_bias_ft
    above, start = rig.planner.q_above_start.tolist(), rig.q_start.tolist()
    return {**_run_and_close(rig, 2), "asked": asked, "replies": replies, "tared_at": tared_at,
            "bias": rig.bias_log, "above": above, "start": start}  # fmt: skip


def client_one_trial() -> dict:
    """One iteration of the button (its first trial already presses it), from wherever the
    emulated arm is."""
    return _run_and_close(_build_rig(method="sg_ilc_prior"), 1)


def client_logged_as_acted_on() -> dict:
    """One trial of the button; what the admittance read at each of its ticks beside the
    episode the runner made of the logs, and how many ticks the driver ran and sent."""
    from station.iteration_runner import IterationRunner
    from systems.admittance import AdmittanceController

    acted_on: list[list[float]] = []
    update = AdmittanceController._update

    def recording_update(self, context, discrete_state) -> None:
        acted_on.append(self._measured.Eval(context).tolist())
        update(self, context, discrete_state)

    AdmittanceController._update = recording_update  # this client's own process
    rig = _build_rig(method="sg_ilc_prior")
    try:
        runner = IterationRunner(rig)
        episode = runner.run_episode(0)
        ticks = rig.interface.driver.tick_log()
        return {
            "acted_on": acted_on,
            "logged": episode.measured.tolist(),
            "ticks": int(ticks["servoj_sent"].size),
            "sent": int(ticks["servoj_sent"].sum()),
            "message": rig.status_fault(runner.context),
        }
    finally:
        rig.close()


CLIENTS = {
    name.removeprefix("client_"): fn
    for name, fn in dict(globals()).items()
    if name.startswith("client_")
}


# ======================================================================= fixtures


def emulator_process(
    *args: str, override: str = "", scenario: str = SCENARIO, duration_s: float = 300.0
):
    return harness.emulator_process(
        *args,
        "--scenario",
        scenario,
        *(("--override", override) if override else ()),
        duration_s=duration_s,
        start_timeout_s=EMULATOR_START_TIMEOUT_S,
        stop_timeout_s=5.0,
        lock_step=True,
    )


def run_client(name: str, log: Path, *args: str, timeout_s: float = CLIENT_TIMEOUT_S) -> dict:
    """One client scenario in a child process with a hard timeout."""
    done = harness.run_client_script(Path(__file__).resolve(), name, args, timeout_s, log)
    return harness.client_result(name, done, harness.read_log(log))


def _plant_summary(log_text: str) -> str:
    return next((line for line in log_text.splitlines() if "plant arm:" in line), "")


# ======================================================================= tests


@pytest.mark.parametrize("ft_kind", sorted(FT_OVERRIDES))
def test_sg_ilc_learns_on_the_emulated_station_over_ur_rtde(ft_kind: str) -> None:
    with emulator_process(override=FT_OVERRIDES[ft_kind]) as log:
        result = run_client("learn", log, ft_kind)
    text = log.read_text()  # complete now: the emulator has exited and logged its summary
    assert not result["diverged"], result
    assert result["aborted"] == [], result
    assert result["message"] == "", result
    # A trial the machine's load disturbed (a tick read no new package, or skipped one) is
    # not learned from; the last trial runs a learned schedule if one before it was clean.
    learned = set(range(ITERATIONS - 1)) - set(result["disturbed"])
    for channel in ("position", "force"):
        rmse = result["rmse"][channel]
        assert len(rmse) == ITERATIONS and all(np.isfinite(rmse)), result
        assert rmse[-1] < rmse[0] or not learned, (channel, rmse, result["disturbed"])
    # The plant behind the emulator had its button pressed (past the switching depth), and the
    # wrench it reported reached the controller through the emulated F/T sensor.
    summary = _plant_summary(text)
    assert "button_1.pressed x0" not in summary and "button_1.pressed x" in summary, text
    assert result["min_force"] < 0.5 * result["min_reference_force"] < 0.0, result
    assert all(ok for ok, *_ in result["homing"]), result
    # Tared at the start pose before every episode (at rest, out of contact).
    assert result["bias"] == [[True, ""]] * ITERATIONS, result["bias"]
    # Paced on the controller's stream (rtde_stream), lock-stepped: all but a few ticks of every
    # episode read the next package (an episode begins on the free-running emulator; a tick the
    # machine stalls past the emulator's hold lets it run on, and one that the machine keeps
    # from publishing in time reads none new).
    packages = result["packages"]
    assert packages["single_share"] > 0.99, packages
    assert packages["ticks"] >= ITERATIONS * (250 - 3), packages


def _first_trial_rmse(out: Path) -> dict:
    run = json.loads((out / "summary.json").read_text())["tasks"][TASK][METHOD]
    return {channel: values[0] for channel, values in run["rmse"].items()}


def test_in_lock_step_the_first_trial_over_ur_rtde_is_the_simulated_station_s(
    tmp_path: Path,
) -> None:
    """The hardware path (ur_rtde, the driver, the F/T sensor's wire format, compensation and
    frames) against the plain simulated station: the first trial, on the same schedule, must
    track alike. A sign, frame, unit or delay slip on the hardware path shows here as a
    different error; lock step makes the hardware side repeatable enough to compare."""
    base = ["--scenario", SCENARIO, "--method", METHOD, "--iterations", "1", "--quiet"]
    simulated = subprocess.run(
        [PYTHON, "-m", "apps.run_task", *base, "--out", str(tmp_path / "sim")],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert simulated.returncode == 0, simulated.stderr
    with emulator_process():
        hardware = subprocess.run(
            [PYTHON, "-m", "apps.run_task", *base, "--out", str(tmp_path / "hw"), "--hardware",
             "--override", LOCK_STEP],
            cwd=ROOT, capture_output=True, text=True, timeout=120,
        )  # fmt: skip
    assert hardware.returncode == 0, hardware.stderr
    sim, hw = _first_trial_rmse(tmp_path / "sim"), _first_trial_rmse(tmp_path / "hw")
    # (The hardware side reads the F/T sensor's latest UDP sample, which may be a physics tick
    # older than the station's: a few per cent on the force.)
    assert hw["position"] == pytest.approx(sim["position"], rel=0.03), (hw, sim)
    assert hw["force"] == pytest.approx(sim["force"], rel=0.05), (hw, sim)


def test_in_lock_step_the_station_s_learned_schedules_run_over_ur_rtde_as_on_the_station() -> None:
    """Beyond the first trial: the station learns four trials of the button, and the hardware
    path runs those four schedules in turn; each trial must read as the station's. Without
    sensor noise, so that only the two paths differ. Broken by an emulated arm that now and
    then stepped ahead of its packages (the fourth trial at 4x the station's position error),
    and, on a loaded machine, by a command executed in its own package's cycle (1.2-1.8x)."""
    from benchmarks.lock_step_tasks import hardware_run, station_run

    quiet = "{ft_sensor: {force_noise_std_N: 0.0, torque_noise_std_Nm: 0.0}}"
    station, _, schedules = station_run(TASK, "sg_ilc_prior", 4, quiet)
    hardware, _, _ = hardware_run(TASK, "sg_ilc_prior", 4, False, quiet, schedules)
    assert len(hardware["position"]) == 4, hardware  # no trial stopped
    np.testing.assert_allclose(hardware["position"], station["position"], rtol=0.03)
    # (A tick whose cycle's F/T sample comes late, on a loaded machine, reads the one before.)
    np.testing.assert_allclose(hardware["force"], station["force"], rtol=0.05)


def test_the_episode_over_ur_rtde_holds_what_the_controllers_acted_on(tmp_path: Path) -> None:
    """Row i of a hardware episode is the reading the admittance acted on at tick i, as on the
    simulated station: the driver reads the robot in an update at the tick, which Drake's
    loggers (publishing before the tick's updates) record a tick late, so the runner goes on to
    the instant the last reading is logged and shifts it back — without a tick past the
    episode (no servoJ more than the trial's). A learner fed the previous tick's reading would
    see the arm one control period late."""
    with emulator_process():
        out = run_client("logged_as_acted_on", tmp_path / "client.log")
    acted_on, logged = np.array(out["acted_on"]), np.array(out["logged"])
    assert logged.shape[0] > 100 and acted_on.shape == logged.shape, out["message"]
    np.testing.assert_array_equal(logged, acted_on)
    assert out["ticks"] == out["sent"] == logged.shape[0]


def test_protective_stop_aborts_the_iteration_keeps_the_schedule_and_stops() -> None:
    for _attempt in range(2):  # once more if the machine, not the fault, stopped the run
        with emulator_process("--fault", f"protective_stop@{PROTECTIVE_STOP_AT_S}") as log:
            result = run_client("fault", log)
        text = log.read_text()
        if not harness.stopped_before_fault("protective_stop", text):
            break
    assert "fault protective_stop" in text, text
    # The first iteration ran clean and was learned from (unless the machine's load made a
    # tick of it read no new package: then it is disturbed, and rightly not learned from); the
    # second was aborted by the stop, which ended the run (the third never ran: a stopped arm
    # is not resumed by itself).
    assert not result["diverged"], result
    assert result["learned_once"] == (result["disturbed"] == []), result
    assert result["schedule_kept"], result
    assert result["stopped"], result
    assert "protective" in result["stop_reason"], result
    assert "protective" in result["message"], result
    assert result["aborted"] == [1] and len(result["rmse"]["position"]) == 2, result
    assert len(result["homing"]) == 2, result  # homed before the two iterations run


#: The emulated switch box, its panel 10 mm higher than the shipped scenario's (the press axis
#: is -z): the model's start pose, 2 mm above the modeled button cap, is 8 mm into the real one.
BOX_NEARER = "{switch_box: {xyz_m: [-0.45, 0.0, 0.01]}}"


def test_a_homing_move_that_runs_into_the_box_stops_at_contact() -> None:
    with emulator_process(override=BOX_NEARER) as log:
        result = run_client("collide", log)
    assert result["stopped"] and "move: contact" in result["stop_reason"], result
    assert "switch_box" in result["stop_reason"], result  # says what to check
    assert result["homing"][-1][0] is False and "contact" in result["homing"][-1][1], result
    assert result["aborted"] == [0], result  # nothing ran, nothing learned
    assert result["message"].startswith("hardware stopped (move: contact"), result  # the cause
    # Stopped at the first tick past the limit (the force jumps by several N a tick once the
    # button, 4.3 mm of travel and 4.7 N at its end, bottoms out), not held against the stop:
    # without the check the move pushed on for its 2 s settle time ("not settled").
    change = float(result["stop_reason"].split("changed by ", 1)[1].split(" N", 1)[0])
    assert 10.0 < change < 30.0, result["stop_reason"]


def test_locate_switch_box_measures_the_emulated_box() -> None:
    # The emulated arm waits at its own task's start pose: start_gap_m (2 mm) short of the real
    # (emulated) button, so that is the standoff. The model is 10 mm off.
    command = [PYTHON, "-m", "apps.locate_switch_box", "--scenario", SCENARIO, "--standoff-m",
               "0.002", "--override", LOCK_STEP_RT0]  # fmt: skip
    with emulator_process(override=BOX_NEARER):
        done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert "10.00 mm short of the modeled device along the press axis" in lines[0], lines
    assert "0.00 mm across it; tilt 0.0 deg" in lines[0], lines
    assert lines[1].endswith('"{switch_box: {xyz_m: [-0.45, 0, 0.01]}}"'), lines
    assert len(lines) == 2, lines  # no warning


#: A client run from the command line against the lock-stepped emulator.
LOCK_STEP = harness.lock_step_override()


#: LOCK_STEP for an app run from a terminal against the emulator on this machine: a client at
#: real-time priority starves the emulator on 2 cores (docs/dry_runs.md).
LOCK_STEP_RT0 = LOCK_STEP.replace(
    "{hardware_interface: {", "{hardware_interface: {rt_priority: 0, "
)


def _record_on_the_emulator(out: Path, *emulator_args: str) -> subprocess.CompletedProcess:
    command = [PYTHON, "-m", "apps.record_reference", "--hardware", "--scenario", SCENARIO,
               "--repeats", "2", "--out", str(out), "--override", LOCK_STEP]  # fmt: skip
    with emulator_process(*emulator_args):
        return subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=90)


def test_record_reference_on_the_robot_demonstrates_the_real_switch(tmp_path: Path) -> None:
    from station.experiment import load_station_reference
    from station.reference_recording import recording_path
    from station.tasks import load_csv_table

    out = tmp_path / "press_auto_reset_reference.csv"
    done = _record_on_the_emulator(out)
    assert done.returncode == 0, done.stderr
    assert done.stdout.count("demonstration ") == 2, done.stdout
    assert recording_path(out).is_file()
    recorded = load_csv_table(out, ["t_s", "v", "x", "f"], "reference_csv")
    # The emulated robot is the station: its demonstration is the shipped one's (recorded on
    # the station itself), up to the emulated servo path (measured: 0.19 mm, 0.26 N RMS).
    shipped = load_station_reference(TASK)
    np.testing.assert_allclose(recorded[:, 0], shipped[:, 0])
    assert recorded[:, 2].max() == pytest.approx(shipped[:, 2].max(), abs=1e-4)
    assert recorded[:, 3].min() == pytest.approx(shipped[:, 3].min(), rel=0.1)
    assert np.sqrt(np.mean((recorded[:, 2] - shipped[:, 2]) ** 2)) < 4e-4
    assert np.sqrt(np.mean((recorded[:, 3] - shipped[:, 3]) ** 2)) < 0.6


def test_record_reference_on_the_robot_stops_on_a_fault_and_writes_nothing(
    tmp_path: Path,
) -> None:
    out = tmp_path / "ref.csv"
    done = _record_on_the_emulator(out, "--fault", "protective_stop@1.2")
    assert done.returncode == 3, (done.stdout, done.stderr)
    # Ours is one line; ur_rtde prints its own ("RTDE control script is not running!") above.
    ours = [line for line in done.stderr.splitlines() if line.startswith("record_reference:")]
    assert len(ours) == 1 and "stopped: demonstration 1 of 2" in ours[0], done.stderr
    assert "protective" in ours[0] and ours[0].endswith("nothing written"), ours
    assert "Traceback" not in done.stderr
    assert not out.exists() and not tmp_path.joinpath("ref.scenario.yaml").exists()


#: What the emulated box's exit summary shows after two trials of each task whose switch
#: stays put, the operator (the emulator's reset) putting it back before each: both knob
#: trials turned it 0 -> 1, both e-stop presses latched it, both resets released it.
STAY_PUT = {
    "twist_gear_knob": ("turn the knob back to position 0", "activations",
                        "knob.position_index x2"),
    "press_estop": ("release the e-stop (turn it until it springs out)", "activations",
                    "estop.latched x2"),
    "reset_estop": ("press the e-stop in until it latches", "deactivations", "estop.latched x2"),
}  # fmt: skip


@pytest.mark.parametrize("task", sorted(STAY_PUT))
def test_a_switch_that_stays_put_is_put_back_by_the_operator_before_every_trial(
    task: str,
) -> None:
    instruction, edges, events = STAY_PUT[task]
    with emulator_process(scenario=f"station/scenarios/{task}.yaml") as log:
        result = run_client("stay_put", log, task)
    summary = _plant_summary(log.read_text())
    assert result["aborted"] == [] and result["message"] == "", (result["message"], result)
    assert result["asked"] == [instruction] * 2, result
    assert result["replies"] == ["Switch box reset"] * 2, result
    assert events in summary.split(f"{edges} [", 1)[1].split("]", 1)[0], summary
    # Each time by way of the pose above the start pose (lift, across, down): the operator is
    # asked while the arm waits there, off the switch (the reset's trial ends pressing on the
    # released head: the lift leaves that contact without taking it for a collision).
    assert len(result["homing"]) == 6 and all(ok for ok, _ in result["homing"]), result
    # The tare there too, off the switch: at the start pose a twist's tool is engaged, and its
    # contact wrench would be taken for the sensor's offset for the whole trial.
    assert [ok for ok, _ in result["bias"]] == [True, True], result["bias"]
    for q in result["tared_at"]:
        assert np.abs(np.subtract(q, result["above"])).max() < 1e-3, (q, result["above"])
    assert np.abs(np.subtract(result["above"], result["start"])).max() > 1e-2


def _run_in_a_terminal(argv: list[str], answer: Callable[[], None], timeout_s: float) -> tuple:
    """`python ARGV` on a pseudo-terminal (its stdin a tty, as an operator's): at every
    "press Enter" it prints, call `answer()` and press Enter. (output, exit code)."""
    pid, fd = pty.fork()
    if pid == 0:  # the child: the app, on the terminal
        os.chdir(ROOT)
        os.execv(PYTHON, [PYTHON, *argv])
    out, answered, deadline = b"", 0, time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            if not select.select([fd], [], [], 0.5)[0]:
                continue
            try:
                chunk = os.read(fd, 4096)
            except OSError:  # the app exited: its side of the terminal is closed
                break
            out += chunk
            if out.count(b"press Enter") > answered:
                answered += 1
                answer()
                os.write(fd, b"\n")
    finally:
        # The app closes the terminal as it exits, so it may still be running, or already
        # reaped by this poll (its status is then the poll's): give it until the deadline.
        done, status = os.waitpid(pid, os.WNOHANG)
        while done == 0 and time.monotonic() < deadline:
            time.sleep(0.1)
            done, status = os.waitpid(pid, os.WNOHANG)
        if done == 0:
            os.kill(pid, signal.SIGKILL)
            _, status = os.waitpid(pid, 0)
        os.close(fd)
    return out.decode(errors="replace"), os.waitstatus_to_exitcode(status)


def _run_in_a_terminal_on_the_emulator(
    argv: list[str], answer: Callable[[], None], timeout_s: float, **emulator: str | float
) -> tuple[str, int, str]:
    """`_run_in_a_terminal` against a fresh emulator: (output, exit code, the emulator's log).
    Once more if the run stopped because the emulator (not real time) fell behind, which the
    app's message says of a stale stop against a loopback robot (seen: "F/T stale during the
    move" on a loaded machine)."""
    for attempt in range(2):
        with emulator_process(**emulator) as log:
            output, code = _run_in_a_terminal(argv, answer, timeout_s)
        log_text = log.read_text()  # with the arm's summary, which the emulator writes as it stops
        if attempt or "widen its staleness limits" not in output:
            break
    return output, code, log_text


def test_run_task_on_the_knob_asks_its_operator_at_the_terminal(tmp_path: Path) -> None:
    from emulator.servers import send_reset_switches

    host, knob = harness.emulator_host(), "station/scenarios/twist_gear_knob.yaml"
    argv = ["-m", "apps.run_task", "--scenario", knob, "--method", "sg_ilc_prior",
            "--iterations", "2", "--hardware", "--out", str(tmp_path / "run"), "--quiet",
            "--overwrite", "--override", LOCK_STEP_RT0]  # fmt: skip
    output, code, log_text = _run_in_a_terminal_on_the_emulator(
        argv, lambda: send_reset_switches(host=host), 300, scenario=knob
    )
    assert code == 0, output
    on_host = "" if host == "127.0.0.1" else f" --host {host}"
    prompt = (
        "operator: turn the knob back to position 0 (dry run: python -m apps.emulate_ur "
        f"--reset-switches twist_gear_knob{on_host} in another terminal), then press Enter"
    )
    assert output.replace("\r\n", "\n").count(prompt) == 2, output
    assert "operator: switch box reset" in log_text
    assert "knob.position_index x2" in _plant_summary(log_text)
    assert (tmp_path / "run" / "summary.json").is_file()


def test_reproduce_on_the_robot_runs_its_tasks_in_turn_with_the_operator(tmp_path: Path) -> None:
    """`reproduce --hardware` over two tasks with different tool ends on one emulated box: the
    arm changes task (and TCP) between them, the knob's operator is asked at the terminal, and
    the table holds both tasks' learning."""
    from emulator.servers import send_reset_switches

    out = tmp_path / "table"
    argv = ["-m", "apps.reproduce", "--fidelity", "station", "--hardware", "--tasks",
            "press_auto_reset", "twist_gear_knob", "--methods", "sg_ilc_prior", "--iterations",
            "1", "--out", str(out), "--quiet", "--override", LOCK_STEP_RT0]  # fmt: skip
    output, code, log_text = _run_in_a_terminal_on_the_emulator(
        argv, lambda: send_reset_switches("twist_gear_knob", host=harness.emulator_host()), 300
    )
    assert code == 0, output
    assert output.count("operator: turn the knob back to position 0") == 1, output
    summary = json.loads((out / "summary.json").read_text())
    for task in ("press_auto_reset", "twist_gear_knob"):
        run = summary["tasks"][task]["sg_ilc_prior"]
        assert run["aborted"] == [] and not run["diverged"], (task, run)
        assert len(run["rmse"]["position"]) == 1, (task, run)
    # The emulated box saw the button pressed and the knob turned.
    activations = _plant_summary(log_text).split("switch activations [", 1)[1].split("]", 1)[0]
    assert "button_1.pressed x1" in activations and "knob.position_index x1" in activations
    table = (out / "table.md").read_text()
    assert "| press_auto_reset | position (m) |" in table
    assert "| twist_gear_knob | position (rad) |" in table


def test_a_switch_that_stays_put_needs_an_operator(monkeypatch: pytest.MonkeyPatch) -> None:
    from station.hardware.config import HardwareConfigError
    from station.hardware.operator import operator_for, terminal_operator

    assert operator_for("press_auto_reset") is None  # springs back by itself
    monkeypatch.setattr(sys.stdin, "isatty", lambda: True)
    assert operator_for("reset_estop") is terminal_operator
    monkeypatch.setattr(sys.stdin, "isatty", lambda: False)
    with pytest.raises(HardwareConfigError) as error:
        operator_for("twist_gear_knob")
    message = str(error.value)
    assert "run it from a terminal" in message and "turn the knob back" in message, message
    assert "\n" not in message
    with pytest.raises(HardwareConfigError, match="needs an operator"):
        _build_rig(task="press_estop", operator=None)
    prompts: list[str] = []
    monkeypatch.setattr("builtins.input", lambda prompt: prompts.append(prompt) or "")
    terminal_operator("turn the knob back to position 0")
    assert prompts == ["operator: turn the knob back to position 0, then press Enter: "]
    monkeypatch.setattr(sys.stdin, "isatty", lambda: True)
    operator_for("reset_estop", "127.0.0.1")("press the e-stop in until it latches")
    assert prompts[-1] == (
        "operator: press the e-stop in until it latches (dry run: python -m apps.emulate_ur "
        "--reset-switches reset_estop in another terminal), then press Enter: "
    )
    # An emulator on another loopback address: the hint names it; a real robot has no hint.
    operator_for("reset_estop", "127.0.0.5")("press the e-stop in until it latches")
    assert "--reset-switches reset_estop --host 127.0.0.5 in another terminal" in prompts[-1]
    assert operator_for("reset_estop", "192.168.1.10") is terminal_operator


# ======================================================================= approach path (pure)


def _tip_heights(scenario, path_q: list[np.ndarray], samples: int = 40) -> np.ndarray:
    """(segments, samples, 3): heights of the three tool ends' tips above the box's back plane
    along the panel's outward normal (m), along straight joint-space moves between consecutive
    waypoints (MoveConfig moves blend along exactly these lines)."""
    from station.geometry import TIP_FRAMES, make_controller_plant, switch_box_pose

    plant, _, tool = make_controller_plant()
    context = plant.CreateDefaultContext()
    frames = [plant.GetFrameByName(name, tool) for name in TIP_FRAMES.values()]
    X_WB = switch_box_pose(scenario)
    normal, origin = X_WB.rotation().matrix()[:, 0], X_WB.translation()
    heights = np.zeros((len(path_q) - 1, samples, len(frames)))
    for k, (q0, q1) in enumerate(zip(path_q[:-1], path_q[1:], strict=True)):
        for i, s in enumerate(np.linspace(0.0, 1.0, samples)):
            plant.SetPositions(context, q0 + s * (q1 - q0))
            for j, frame in enumerate(frames):
                p = frame.CalcPoseInWorld(context).translation()
                heights[k, i, j] = float(normal @ (p - origin))
    return heights


def test_approach_from_another_task_goes_over_the_panel_not_through_it() -> None:
    from station.geometry import start_positions
    from station.hardware_rig import ApproachConfig, ApproachPlanner
    from station.scenario import load_scenario

    scenario = load_scenario(SCENARIO)
    q_start = start_positions(scenario)
    clearance = 0.08
    planner = ApproachPlanner(scenario, q_start, ApproachConfig(clearance_m=clearance))
    # Near the start pose (the end of a trial): straight there.
    assert len(planner.path(q_start + 0.005)) == 1
    # From the e-stop's start pose (where a previous job of a reproduction leaves the arm).
    q_estop = start_positions(load_scenario("station/scenarios/press_estop.yaml"))
    path = planner.path(q_estop)
    assert len(path) == 3 and np.allclose(path[-1], q_start)
    heights = _tip_heights(scenario, [q_estop, *path])  # lift, across, down
    # The lift and the descent translate the whole tool along the normal by the clearance.
    np.testing.assert_allclose(heights[0, -1] - heights[0, 0], clearance, atol=2e-3)
    np.testing.assert_allclose(heights[2, 0] - heights[2, -1], clearance, atol=2e-3)
    # Lift and descent hardly leave the straight line (joint moves between nearby poses).
    for segment in (heights[0], heights[2]):
        low = np.minimum(segment[0], segment[-1])
        assert np.all(segment >= low - 0.002), (segment.min(axis=0), low)
    # Across, the lowest tool end stays most of the clearance above the lowest one at either
    # start pose (the joint move sags in the middle): never down among the devices.
    lowest = heights.min(axis=2)
    floor = min(lowest[0, 0], lowest[2, -1]) + clearance - 0.02
    assert np.all(lowest[1] >= floor), (lowest[1].min(), floor)


def test_a_change_of_tool_end_tilts_the_wrist_so_the_tool_clears_the_forearm() -> None:
    from station.geometry import start_positions
    from station.hardware_rig import ApproachConfig, ApproachError, ApproachPlanner
    from station.scenario import load_scenario

    scenario = load_scenario(SCENARIO)
    planner = ApproachPlanner(scenario, start_positions(scenario), ApproachConfig())
    clearance = planner._clearance
    # From the knob's start pose (its fork on the knob) to the button's (the push end): the
    # last joint turns half a turn. Straight across in joint space the model's tool passes
    # through the forearm (the emulated station measured 81 N there; now stopped by the
    # move's contact check) ...
    q_knob = start_positions(load_scenario("station/scenarios/twist_gear_knob.yaml"))
    path = planner.path(q_knob)
    straight = clearance.path_gap([path[0], planner.q_above_start])
    assert straight[0] < 0.0 and straight[1] == "forearm_link–tool", straight
    # ... so the way across tilts the wrist, turns there and comes back: lift, tilt, turn,
    # across, down, with the tool 6.8 mm or more off the forearm all the way.
    assert len(path) == 5 and np.allclose(path[-1], planner.q_start)
    assert abs(path[2][5] - path[1][5]) > 3.0  # the half turn, at the tilted wrist
    gap = clearance.path_gap(path[:-1])
    assert gap[0] >= ApproachConfig().min_gap_m, gap
    # A gap no way can keep: refused before anything moves, in one line.
    strict = ApproachPlanner(scenario, start_positions(scenario), ApproachConfig(min_gap_m=0.05))
    with pytest.raises(ApproachError) as error:
        strict.path(q_knob)
    assert "bring the arm near the task's start pose first" in str(error.value)
    assert "\n" not in str(error.value)


def test_from_another_task_s_pose_with_another_tool_end_the_arm_homes_clear() -> None:
    # The emulated arm waits at the knob's start pose; the run is the button's.
    with emulator_process(scenario="station/scenarios/twist_gear_knob.yaml") as log:
        result = run_client("one_trial", log, timeout_s=180.0)  # the half turn: 24 s of moves
    summary = _plant_summary(log.read_text())
    assert result["aborted"] == [] and result["message"] == "", (result["message"], result)
    assert [ok for ok, _ in result["homing"]] == [True] * 5, (
        result
    )  # lift, tilt, turn, across, down
    assert "button_1.pressed x1" in summary, summary


if __name__ == "__main__":
    print(json.dumps(CLIENTS[sys.argv[1]](*sys.argv[2:])), flush=True)
