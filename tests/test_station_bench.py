"""The station benchmark's IK-only floor measures what it says: Drake's differential IK working
every tick beside the plant-alone run, without changing that run's physics."""

import numpy as np
from pydrake.systems.analysis import Simulator

from benchmarks.station_bench import (
    _deepest_command,
    _deepest_target,
    _reference,
    build_plant_alone,
)
from station.geometry import start_positions
from station.scenario import load_scenario


def test_the_ik_floor_runs_the_ik_to_the_target_and_leaves_the_physics_alone():
    scenario = load_scenario("press_auto_reset")
    reference = _reference(scenario)
    q_deep = _deepest_command(scenario, reference)
    q_start = start_positions(scenario)
    alone = build_plant_alone(scenario, q_deep)
    with_ik = build_plant_alone(scenario, q_deep, ik_target=_deepest_target(scenario, reference))
    final = []
    for rig in (alone, with_ik):
        simulator = Simulator(rig.diagram)
        rig.episode_time_s(simulator, q_start, 0.4)
        root = simulator.get_context()
        final.append(rig.plant.GetPositions(rig.plant.GetMyContextFromRoot(root), rig.ur5))
    # The IK integrated from the start pose to the deepest pose's joint angles (the approach and
    # the stroke at the tip), one QP per tick...
    ik_context = with_ik.ik.GetMyContextFromRoot(root)
    q_ik = with_ik.ik.GetOutputPort("joint_positions").Eval(ik_context)
    assert np.abs(q_start - q_deep).max() > 1e-3
    assert np.abs(q_ik - q_deep).max() < 1e-5
    # ...while the arm followed the held command exactly as without the IK.
    np.testing.assert_array_equal(final[0], final[1])
