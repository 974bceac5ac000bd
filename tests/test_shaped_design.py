"""SG-ILC's shaped design (parameters only): a per-step gain, checked on the trial itself."""

import numpy as np
import pytest

from station.iteration_runner import IterationRunner
from station.reduced_station import build_reduced_station
from station.tasks import load_task
from systems.learners.gain_schedule import effective_gain, gain_schedule
from systems.learners.lifted_model import error_scales, stability_ceiling, trial_cost
from systems.learners.servo_identification import identify_servos, identify_stiffness
from systems.learners.tracking_design import shaped_candidates, shaped_gains

DT = 0.008


def _learned(task_name: str, iterations: int):
    rig = build_reduced_station(load_task(task_name), "sg_ilc_params_only", DT)
    runner = IterationRunner(rig)
    trials = []
    result = runner.run(iterations, on_iteration=lambda k, episode, rmse: trials.append(episode))
    return rig.learner.memory(runner.learner_context), trials, result


def test_every_candidate_stays_below_the_ceiling_and_starts_at_or_below_its_shape():
    k_env = np.concatenate([np.zeros(50), np.linspace(0.0, 1800.0, 100), np.full(100, 1800.0)])
    ceiling = 14.6
    candidates = shaped_candidates(13.0, ceiling, k_env, DT)
    assert len(candidates) > 0
    assert np.all(np.max(candidates, axis=1) < ceiling)
    # Out of contact and after the start each candidate is a constant; in contact it is higher.
    free = candidates[:, 40]
    assert np.all(candidates[:, -1] >= free - 1e-12)
    assert np.all(candidates[:, 0] <= free + 1e-12)
    assert np.any(candidates[:, -1] > 1.05 * free) and np.any(candidates[:, 0] < 0.9 * free)


def test_a_shape_that_would_diverge_with_its_gain_off_by_the_margin_is_refused():
    """Two constant gains from the button's second trial (the first design, far below the
    ceiling): 0.97 of the ceiling tracks better on the identified servo than 0.75, but ×1.1 it
    is above the ceiling and its trial diverges: with the margin it is refused, without it
    taken."""
    _, trials, _ = _learned("press_auto_reset", 2)
    episode = trials[-1]
    servo, _ = identify_servos(trials)
    k_env = identify_stiffness(episode)
    ceiling = stability_ceiling(0.0, servo)
    n = len(episode.parameters)
    bold, safe = np.full(n, 0.97 * ceiling), np.full(n, 0.75 * ceiling)
    scales = error_scales(trials[0])

    def schedule_of(k_gain: np.ndarray) -> np.ndarray:
        return gain_schedule(k_gain, 0.0, episode.parameters[0, 2], k_env[:-1], DT)

    first = trial_cost(trials[0], scales)
    candidates = np.stack([bold, safe])
    taken, _ = shaped_gains(episode, [servo], 1.0, k_env, scales, candidates, schedule_of, first)
    assert taken is not None and taken[0] == pytest.approx(bold[0])
    kept, cost = shaped_gains(episode, [servo], 1.1, k_env, scales, candidates, schedule_of, first)
    assert kept is not None and kept[0] == pytest.approx(safe[0]) and np.isfinite(cost)
    none, cost = shaped_gains(episode, [servo], 1.1, k_env, scales, candidates[:1], schedule_of,
                              first)  # fmt: skip
    assert none is None and cost == np.inf


@pytest.mark.parametrize(("task_name", "rises_in_contact"),
                         [("press_auto_reset", False), ("press_estop", True)])  # fmt: skip
def test_the_learned_gain_starts_low_runs_above_the_constant_and_tracks_better(
    task_name, rises_in_contact
):
    """After the constant tracking design the learner shapes the gain: its schedule starts below
    its gain out of contact, runs above the constant that ran before it (the e-stop's higher
    still in contact, where its force error is made), and tracks better than that constant in
    both signals."""
    memory, trials, result = _learned(task_name, 8)
    assert any(event.startswith("shaped design K(t)") for event in memory.history)
    k_env = identify_stiffness(trials[-1])[:-1]
    gains = [DT * DT * (e.parameters[:, 1] + e.parameters[:, 2] * k_env) for e in trials]
    # The last trial of a constant gain (the tracking design's) before the shape.
    constant = max(i for i, gain in enumerate(gains) if np.ptp(gain) < 1e-3 * np.mean(gain))
    assert constant < len(trials) - 1
    shaped, free = gains[-1], effective_gain(trials[-1].parameters, k_env, DT)
    assert shaped[0] < 0.9 * free
    assert free > 1.03 * np.mean(gains[constant])
    in_contact = np.max(shaped[k_env > 0.5 * np.max(k_env)])
    assert (in_contact > 1.03 * free) == rises_in_contact
    for signal in ("position", "force"):
        assert result.rmse[signal][-1] < result.rmse[signal][constant], signal
