"""The iteration runner's record across a resume (on the reduced station: fast, deterministic)."""

import copy

import numpy as np
import pytest
from pydrake.systems.framework import Context, EventStatus

from station.iteration_runner import IterationRunner
from station.reduced_station import build_reduced_station
from station.tasks import load_task

DT = 0.05


def test_a_run_resumed_after_a_fault_runs_to_the_end_and_keeps_the_fault_on_record() -> None:
    """A run that stopped on a fault (the arm's way) and is resumed goes on to every iteration
    asked for; the old fault stays in the record, and the run is not reported as stopped."""
    task = load_task("press_auto_reset")
    first = IterationRunner(build_reduced_station(task, "sg_ilc", DT)).run(2)
    stopped = copy.deepcopy(first)
    stopped.aborted, stopped.faults = [1], {1: "protective stop"}
    stopped.stopped_on_fault = True
    runner = IterationRunner(build_reduced_station(task, "sg_ilc", DT))
    runner.stop_on_fault = True  # as on the robot (the reduced rig never faults)
    result = runner.run(5, resume=stopped)
    assert result.completed == 5 and len(result.rmse["position"]) == 5
    assert not result.stopped_on_fault
    assert result.aborted == [1] and result.faults == {1: "protective stop"}
    assert stopped.stopped_on_fault and stopped.completed == 2  # the input record is kept


def test_every_monitor_sees_every_step_and_the_first_that_acts_decides() -> None:
    """Observers share the Simulator's one monitor (a second set_monitor would silently drop
    the first: e.g. the switch-event log and the fault stop)."""
    runner = IterationRunner(build_reduced_station(load_task("press_auto_reset"), "admittance", DT))
    seen: list[float] = []

    def record(root: Context) -> EventStatus:
        seen.append(root.get_time())
        return EventStatus.DidNothing()

    def stop_late(root: Context) -> EventStatus:
        if root.get_time() >= 0.5:
            return EventStatus.ReachedTermination(None, "enough")
        return EventStatus.DidNothing()

    runner.add_monitor(record)
    runner.add_monitor(stop_late)
    runner.advance(0)
    assert 0.5 <= runner.context.get_time() < 0.5 + 2 * DT
    assert len(seen) >= 0.5 / DT and max(seen) >= 0.5


@pytest.mark.parametrize("dt", [0.002, 0.008, 0.05])
def test_an_episode_a_tick_late_in_its_logs_is_whole_and_shifted_back(dt: float) -> None:
    """A rig whose measurement is logged a tick late (the hardware rig, `measured_lag_ticks`)
    gets a whole episode at every control period (the runner advances to the instant of the
    last logged reading, a multiple of the period as Drake computes it, which T + Δt misses in
    floating point at 2 ms): n + 1 rows each, row i the log's row i + 1, no tick run past it."""
    task = load_task("press_auto_reset")
    plain = IterationRunner(build_reduced_station(task, "admittance", dt))
    rig = build_reduced_station(task, "admittance", dt)
    rig.measured_lag_ticks = 1  # as if the plant side read its measurement in an update
    late = IterationRunner(rig)
    n = plain._n
    first, shifted = plain.run_episode(0), late.run_episode(0)
    assert len(shifted.reference) == len(shifted.measured) == n + 1
    assert len(shifted.parameters) == len(shifted.feedforward) == n
    log = rig.loggers["measured"].FindLog(late.context)
    assert log.data().shape[1] == n + 2
    np.testing.assert_array_equal(shifted.measured, log.data().T[1:])
    np.testing.assert_array_equal(shifted.reference, first.reference)
    np.testing.assert_array_equal(shifted.command, first.command)


def test_a_disturbed_trial_is_recorded_and_its_schedule_run_again_unlearned() -> None:
    """A trial the rig calls disturbed (`Rig.disturbance`: on the robot, a tick that read other
    than one new controller package) is kept in the record, and the learner's state stays as it
    was: the next trial runs the same schedule, where a clean run's learner changes it."""

    def schedules_of(runner: IterationRunner, iterations: int) -> list[np.ndarray]:
        ran: list[np.ndarray] = []
        runner.run(iterations, on_iteration=lambda _k, episode, _rmse: ran.append(
            np.column_stack([episode.parameters, episode.feedforward])))  # fmt: skip
        return ran

    task = load_task("press_auto_reset")
    clean = schedules_of(IterationRunner(build_reduced_station(task, "sg_ilc", DT)), 3)
    rig = build_reduced_station(task, "sg_ilc", DT)
    asked: list[int] = []

    def disturbance(_root: Context) -> str:
        asked.append(len(asked))
        return "the controller's stream was irregular" if len(asked) == 2 else ""

    rig.disturbance = disturbance  # type: ignore[method-assign]
    runner = IterationRunner(rig)
    disturbed = schedules_of(runner, 3)
    assert runner.result.disturbed == {1: "the controller's stream was irregular"}
    assert len(runner.result.rmse["position"]) == 3 and not runner.result.aborted
    np.testing.assert_array_equal(disturbed[0], clean[0])
    np.testing.assert_array_equal(disturbed[1], clean[1])
    np.testing.assert_array_equal(disturbed[2], disturbed[1])  # not learned from
    assert not np.array_equal(clean[2], clean[1])  # what learning from it would have changed
