"""The emulated arm's physics in a process of its own (emulator/physics_process.py): the same
arm as in process, stepped on the child's real-time grid, its state shared, its faults a stop."""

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

#: How long a motion the tests wait for may take (s) on a loaded machine: the child keeps real
#: time when it can, and restarts its grid when it falls far behind.
PATIENCE_S = 20.0


def _wait_for(condition, patience_s: float = PATIENCE_S) -> bool:
    return wait_for(condition, patience_s, 0.02)


@pytest.fixture(scope="module")
def arm():
    arm = ProcessArm(load_scenario("press_auto_reset"))
    yield arm
    arm.close()


def test_the_physics_runs_on_the_child_s_clock_and_follows_servoj(arm: ProcessArm) -> None:
    from emulator.plant_arm import PlantArm

    here = PlantArm(load_scenario("press_auto_reset"))
    np.testing.assert_allclose(arm.q(), here.q(), atol=1e-6)  # the same station, same start
    np.testing.assert_allclose(arm.tcp_pose(), here.tcp_pose(), atol=1e-6)
    start_time, q0 = arm.time_s, arm.q()
    arm.step(0.002)  # the servers' tick advances nothing: the child keeps its own time
    assert _wait_for(lambda: arm.time_s > start_time + 0.1)
    target = q0 + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.05])  # turn the wrist, free of the box
    arm.command_servoj(target, 0.008, 0.1, 300.0)
    assert _wait_for(lambda: abs(arm.q()[5] - target[5]) < 1e-3)
    assert np.max(np.abs(arm.qd())) < 0.5
    arm.command_servoj([np.nan] * 6, 0.008, 0.1, 300.0)  # ignored, as by PlantArm
    arm.servo_stop(10.0)  # holds where it is
    held = arm.q()
    assert _wait_for(lambda: arm.time_s > start_time + 0.5)
    np.testing.assert_allclose(arm.q(), held, atol=2e-3)
    arm.command_servoj(q0, 0.008, 0.1, 300.0)
    assert _wait_for(lambda: abs(arm.q()[5] - q0[5]) < 1e-3)
    assert np.all(np.isfinite(arm.sensor_wrench())) and arm.tcp_force().shape == (6,)


def test_requests_are_answered_and_the_summary_counts_the_grid(arm: ProcessArm) -> None:
    arm.reset_switches("")
    summary = arm.switch_summary()
    assert summary.startswith("plant arm: simulated")
    assert "physics process" not in summary  # the grid's figures come with the last one


def test_close_is_bounded_and_keeps_the_last_summary() -> None:
    arm = ProcessArm(load_scenario("press_auto_reset"))
    time.sleep(0.2)
    started = time.monotonic()
    arm.close()
    assert time.monotonic() - started < 3.0
    summary = arm.switch_summary()
    assert "physics process:" in summary and "ticks of 2 ms" in summary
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
