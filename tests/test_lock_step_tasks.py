"""The spread `benchmarks.lock_step_tasks --runs N` reports over repeated runs over ur_rtde: the
ranges it prints and its count of runs meeting the real-time target are the runs' own."""

import json

import numpy as np

from benchmarks.lock_step_tasks import spread_over_runs


def _run(position: list[float], force: list[float]) -> dict[str, np.ndarray]:
    return {"position": np.array(position), "force": np.array(force)}


def test_the_spread_over_runs_counts_only_complete_runs_that_meet_the_target():
    runs = [
        _run([1.0, 0.2, 0.04], [1.0, 0.5, 0.3]),  # meets it (at both limits)
        _run([1.0, 0.2, 0.01], [1.0, 1.2, 0.1]),  # a learned trial above 1.1x the first
        _run([1.0, 0.2, 0.06], [1.0, 0.5, 0.2]),  # ends above 0.05x in position
        _run([1.0, 0.2], [1.0, 0.5]),  # stopped by a fault after two trials
    ]
    disturbed = [{}, {2: "irregular"}, {0: "irregular", 1: "irregular"}, {1: "irregular"}]
    spread = spread_over_runs(runs, iterations=3, disturbed=disturbed)
    assert spread["runs"] == 4 and spread["complete"] == 3
    assert spread["disturbed_trials"] == 4 and spread["last_trial_disturbed"] == 1
    assert spread["target_met"] == 1
    assert spread["position"]["last_over_first"] == [0.01, 0.06]
    np.testing.assert_allclose(spread["force"]["worst_over_first"], 1.2)
    assert spread["position"]["worst_over_first"] == 0.2
    assert json.loads(json.dumps(spread)) == spread  # printed as JSON
