"""The bound a robot's environment and sensor set on the paper's score, whatever the control."""

import itertools
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from station.families import load_family
from station.iteration_runner import IterationRunner
from station.metrics import PAPER_VS_ADMITTANCE
from station.reduced_station import build_reduced_station
from station.score_bound import best_trade_off, table_i_rmse, trade_off_errors, trial_bound
from station.tasks import load_task
from systems.reduced_plant import trial_stiffness_factor

ROOT = Path(__file__).resolve().parents[1]


def test_the_trade_off_is_the_best_per_step_mix_of_tracking_position_and_force():
    assert best_trade_off(np.zeros(4), np.zeros(4), 0.0, 1.0, 1.0) == pytest.approx(0.0, abs=1e-9)
    # Noise alone: the force cannot go below it, the position is free.
    assert best_trade_off(np.zeros(3), np.zeros(3), 0.2, 1.0, 5.0) == pytest.approx(1.0)
    depth, force, noise, wx, wf = np.array([1.0, 3.0]), np.array([2.0, 0.5]), 0.3, 0.7, 1.1
    grid = np.linspace(0.0, 1.0, 201)
    brute = min(
        wx * np.sqrt(np.mean((a * depth) ** 2))
        + wf * np.sqrt(np.mean(((1 - a) * force) ** 2) + noise**2)
        for a in (np.array(pair) for pair in itertools.product(grid, grid))
    )
    found = best_trade_off(depth, force, noise, wx, wf)
    assert brute - 1e-3 <= found <= brute + 1e-9


def _force_ratio(task, trial: int) -> float:
    depth, force, _ = trade_off_errors(task, 0.05, trial)
    reference_force = task.reference(0.05)[1:, 2]
    contact = np.abs(reference_force) > 0.1 * np.max(np.abs(reference_force))
    assert np.all(np.abs(depth[contact]) > 0)
    return float(np.median(force[contact] / reference_force[contact]))


def test_the_environment_s_mismatch_sets_the_force_error_of_an_exact_position():
    family = load_family("reduced")
    assert _force_ratio(load_task("press_estop", "mismatch_minus_5", family), 0) == pytest.approx(
        -0.05, rel=0.05
    )
    # A stiffness that changes from trial to trial: each trial's own environment.
    varying = load_task("press_estop", "stiffness_varying_10", family)
    config = varying.plant_config(0.05)
    for trial in (0, 1, 2):
        factor = trial_stiffness_factor(config, trial)
        assert _force_ratio(varying, trial) == pytest.approx(factor - 1.0, abs=0.003)


def test_no_controller_beats_the_bound_and_a_mismatch_puts_the_paper_s_level_out_of_reach():
    """The learner comes close to the nominal robot's bound at 20 Hz and stays under it; with the
    stiffness 5 % off the demonstration's, the bound itself is under the paper's level there."""
    dt, family = 0.05, load_family("reduced")
    for robot, task_name in (("nominal", "press_auto_reset"), ("mismatch_minus_5", "press_estop")):
        task = load_task(task_name, robot, family)
        table_i = table_i_rmse(task, dt)
        learned = IterationRunner(build_reduced_station(task, "sg_ilc", dt)).run(12).rmse
        scores, bounds = [], []
        for trial, (p, f) in enumerate(zip(learned["position"], learned["force"], strict=True)):
            scores.append(1.0 - (p / table_i["position"] + f / table_i["force"]) / 2.0)
            bounds.append(trial_bound(task, dt, table_i, trial))
        # The bound is on the expected score (station/score_bound.py): over the settled trials.
        settled, bound = np.mean(scores[5:]), np.mean(bounds[5:])
        assert settled <= bound, (robot, scores, bounds)
        if robot == "nominal":
            assert settled > bound - 0.01, (settled, bound)  # a bound, not a loose one
        else:
            assert bound < PAPER_VS_ADMITTANCE, bound


def test_score_bound_prints_a_row_per_robot_and_says_whether_the_level_is_in_reach():
    done = subprocess.run(
        [sys.executable, "-m", "apps.score_bound", "--tasks", "press_estop", "--presets", "paper",
         "ideal", "--control-period", "0.05"],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    rows = done.stdout.splitlines()[2:]
    assert [row.split(" | ")[0] for row in rows] == ["| paper", "| ideal"], rows
    assert all(row.endswith(("within reach |", "out of reach |")) for row in rows), rows
