"""The emulated arm's physics in a process of its own (emulator/physics_process.py): the same
arm as in process, one step per step() of the emulator's loop, its state shared, its faults a
stop."""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest
from emulator_harness import wait_for

from emulator import EmulatorConfig, UrEmulator
from emulator.physics_process import PhysicsProcessError, ProcessArm
from station.scenario import load_scenario

#: How long the tests wait for the emulator to notice a dead child (s) on a loaded machine.
PATIENCE_S = 20.0


def _wait_for(condition, patience_s: float = PATIENCE_S) -> bool:
    return wait_for(condition, patience_s, 0.02)


@pytest.fixture(scope="module")
def arm():
    arm = ProcessArm(load_scenario("press_auto_reset"))
    yield arm
    arm.close()


def _steps(arm: ProcessArm, n: int, dt: float = 0.002) -> None:
    for _ in range(n):
        arm.step(dt)


def test_the_physics_steps_with_the_loop_and_follows_servoj_as_in_process(arm: ProcessArm) -> None:
    from emulator.plant_arm import PlantArm

    here = PlantArm(load_scenario("press_auto_reset"))
    np.testing.assert_allclose(arm.q(), here.q(), atol=1e-6)  # the same station, same start
    np.testing.assert_allclose(arm.tcp_pose(), here.tcp_pose(), atol=1e-6)
    start_time, q0 = arm.time_s, arm.q()
    time.sleep(0.1)
    assert arm.time_s == start_time  # no step asked, none taken: the loop's ticks are its time
    _steps(arm, 5)
    for _ in range(5):
        here.step(0.002)
    assert arm.time_s == pytest.approx(start_time + 0.010)
    # A command acts from the next step on, as in process: the two arms move alike.
    target = q0 + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.05])  # turn the wrist, free of the box
    arm.command_servoj(target, 0.008, 0.1, 300.0)
    here.command_servoj(target, 0.008, 0.1, 300.0)
    _steps(arm, 1)
    here.step(0.002)
    np.testing.assert_allclose(arm.q(), here.q(), atol=1e-9)
    _steps(arm, 200)
    assert abs(arm.q()[5] - target[5]) < 1e-3 and np.max(np.abs(arm.qd())) < 0.5
    arm.command_servoj([np.nan] * 6, 0.008, 0.1, 300.0)  # ignored, as by PlantArm
    arm.servo_stop(10.0)  # holds where it is
    _steps(arm, 1)
    held = arm.q()
    _steps(arm, 100)
    np.testing.assert_allclose(arm.q(), held, atol=2e-3)
    arm.command_servoj(q0, 0.008, 0.1, 300.0)
    _steps(arm, 200)
    assert abs(arm.q()[5] - q0[5]) < 1e-3
    assert np.all(np.isfinite(arm.sensor_wrench())) and arm.tcp_force().shape == (6,)


def test_requests_are_answered_and_the_summary_counts_the_steps(arm: ProcessArm) -> None:
    arm.reset_switches("")
    arm.start_trial(1, 0.0)
    arm.end_trial()
    summary = arm.switch_summary()
    assert summary.startswith("plant arm: simulated")
    assert "physics process" not in summary  # the steps' figures come with the last one


def test_close_is_bounded_and_keeps_the_last_summary() -> None:
    arm = ProcessArm(load_scenario("press_auto_reset"))
    _steps(arm, 3)
    started = time.monotonic()
    arm.close()
    assert time.monotonic() - started < 3.0
    summary = arm.switch_summary()
    assert "physics process: 3 steps" in summary
    with pytest.raises(PhysicsProcessError, match="ended"):
        arm.step(0.002)
    arm.close()  # a second close does nothing


def test_a_dead_physics_process_stops_the_emulator_with_one_line() -> None:
    arm = ProcessArm(load_scenario("press_auto_reset"))
    lines: list[str] = []
    emulator = UrEmulator(arm=arm, config=EmulatorConfig(host="127.0.0.9", serve_ft=False),
                          log=lines.append)  # fmt: skip
    emulator.start()
    try:
        os.kill(arm._process.pid, signal.SIGKILL)
        assert _wait_for(lambda: any("physics failed" in line for line in lines), 5.0)
        assert _wait_for(lambda: emulator._stop.is_set(), 1.0)
    finally:
        emulator.stop()
        arm.close()
    assert "the physics process ended" in next(line for line in lines if "physics failed" in line)
    assert "physics process ended" in arm.switch_summary()


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two cores")
def test_the_physics_runs_on_the_core_it_is_given() -> None:
    """With a core (apps.emulate_ur --physics-core) the physics process runs there alone, so the
    servers' and the client's work on the other cores never delays a step."""
    core = max(os.sched_getaffinity(0))
    placed = ProcessArm(load_scenario("press_auto_reset"), core)
    try:
        assert os.sched_getaffinity(placed._process.pid) == {core}
        _steps(placed, 5)  # and it steps there
        assert placed.time_s == pytest.approx(0.01)
    finally:
        placed.close()
