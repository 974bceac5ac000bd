"""The iteration runner's record across a resume (on the reduced station: fast, deterministic)."""

import copy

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
