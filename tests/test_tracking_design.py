"""SG-ILC's identification of uncertain servos and its tracking design (parameters only, and
before the feed-forward where the identified ceiling leaves room for it)."""

import numpy as np
import pytest

from station.families import load_family
from station.iteration_runner import IterationRunner
from station.metrics import episode_rmse
from station.reduced_station import build_reduced_station
from station.tasks import load_task, task_names
from systems.learners.base import Episode
from systems.learners.lifted_model import (
    known_range,
    predict_trial,
    predicted_cost,
    stability_ceiling,
)
from systems.learners.safe_gain_ilc import FEEDFORWARD_PHASES
from systems.learners.servo_identification import identify_servos, identify_stiffness
from systems.learners.tracking_design import MIN_TRACKING_MARGIN, tracking_margin

DT = 0.008


def _trials(task_name: str, robot: str, method: str, count: int) -> list[Episode]:
    task = load_task(task_name, robot, load_family("reduced"))
    runner = IterationRunner(build_reduced_station(task, method, DT))
    trials: list[Episode] = []
    runner.run(count, on_iteration=lambda k, episode, rmse: trials.append(episode))
    return trials


SERVOS = [("nominal", 0, 0.05), ("dead_2_ticks", 2, 0.05 + 2 * DT)]


@pytest.mark.parametrize(("robot", "dead_ticks", "tau_s"), SERVOS)
def test_the_servo_and_its_dead_time_are_identified_sharply(robot, dead_ticks, tau_s):
    """Up to two ticks of dead time, the lag refined off the grid: the ceiling the design works
    to is the true one, and the trials leave no other servo plausible."""
    trials = _trials("press_auto_reset", robot, "sg_ilc_prior_params_only", 2)
    servo, plausible = identify_servos(trials)
    assert servo.dead_time_ticks == dead_ticks
    assert servo.equivalent_time_constant_s() == pytest.approx(tau_s, rel=0.01)
    assert all(s.dead_time_ticks == dead_ticks for s in plausible)
    if robot == "nominal":
        a = np.exp(-DT / 0.05)
        assert stability_ceiling(0.0, servo) == pytest.approx(4.0 / (1.0 - a * a), rel=0.01)


def test_a_predicted_trial_that_leaves_the_visited_positions_is_not_trusted():
    """Beyond the positions a trial or the reference has reached the environment is unknown (a
    switch's end stop): a schedule predicted to go there costs inf, whatever it predicts."""
    trials = _trials("press_estop", "nominal", "admittance", 1)
    episode = trials[0]
    k_env = identify_stiffness(episode)
    scales = np.ones(3)
    stiffer = episode.parameters * np.array([1.0, 40.0, 1.0])  # follows the reference closer
    free = predicted_cost(episode, stiffer, _servo(trials), k_env, scales)
    assert np.isfinite(free)
    lo, hi = known_range(trials)
    narrow = (lo, lo + 0.5 * (hi - lo))
    assert predicted_cost(episode, stiffer, _servo(trials), k_env, scales, narrow) == np.inf
    # In a batch, each schedule on its own: the trial's own schedule stays where it went.
    batch = predicted_cost(episode, np.stack([episode.parameters, stiffer]), _servo(trials),
                           k_env, scales, (lo, hi))  # fmt: skip
    reach = predict_trial(episode, stiffer, _servo(trials), k_env)[:, 1]
    assert np.isfinite(batch[0])
    assert np.isfinite(batch[1]) == (lo <= reach.min() and reach.max() <= hi)


def _servo(trials):
    return identify_servos(trials)[0]


def test_a_prior_does_not_move_a_sharp_identification():
    """A prior decides only between servos whose replays tie with the best (TIE_SCORE_RATIO):
    a trial that pins the servo down keeps it whatever the prior admits, and the plausible set
    is the trials' alone. (The station's knob, whose first trial cannot tell a 70 ms lag from a
    0.5 s one, is where the prior decides: tests/test_station.py.)"""
    trials = _trials("press_auto_reset", "nominal", "sg_ilc_prior_params_only", 1)
    best, plausible = identify_servos(trials)

    def tau_of(servo) -> float:
        return servo.equivalent_time_constant_s()

    tau = tau_of(best)
    for admits in (
        lambda servo: True,
        lambda servo: abs(tau_of(servo) - tau) > 1e-4,  # anything but the best's lag
        lambda servo: tau_of(servo) > 0.2,  # only slow servos
    ):
        servo, same = identify_servos(trials, admits)
        assert tau_of(servo) == tau and servo.dead_time_ticks == best.dead_time_ticks
        assert [tau_of(s) for s in same] == [tau_of(s) for s in plausible]


def test_the_tracking_margin_grows_with_the_stiffness_spread_between_trials():
    """A switch whose stiffness changes from trial to trial widens the margin by the share of
    the loop gain the environment carries; one that does not leaves the floor."""
    k_gain = 3.0

    def margin(trials: list[Episode]) -> float:
        parameters = trials[-1].parameters.copy()
        # The force channel carrying half the loop gain where the switch is stiffest.
        k_env = np.max(np.abs(identify_stiffness(trials[-1])))
        parameters[:, 2] = 0.5 * k_gain / (DT * DT * k_env)
        return tracking_margin(trials, trials[-1], parameters, k_gain)

    steady = margin(_trials("press_auto_reset", "nominal", "admittance", 3))
    varying = margin(_trials("press_auto_reset", "stiffness_varying_10", "admittance", 3))
    assert steady == pytest.approx(MIN_TRACKING_MARGIN, rel=0.03)
    assert varying > 1.03 * steady


def _final_relative_cost(task_name: str, method: str, table_i: dict) -> float:
    rig = build_reduced_station(load_task(task_name), method, DT)
    result = IterationRunner(rig).run(8)
    assert not result.diverged
    return float(np.mean([result.rmse[s][-1] / table_i[s] for s in table_i]))


def test_parameters_only_tracks_like_the_constant_tuned_on_the_robot():
    """With the tracking design and its shape the learned gains alone beat the tuned constant on
    every task, by far where its constant gain is a compromise (the knob's varying stiffness,
    the reset's release)."""
    for name in task_names():
        table_i = episode_rmse(
            IterationRunner(build_reduced_station(load_task(name), "admittance", DT)).run_episode(0)
        )
        learned = _final_relative_cost(name, "sg_ilc_params_only", table_i)
        tuned = _final_relative_cost(name, "admittance_tuned", table_i)
        assert learned < tuned, (name, learned, tuned)
        if name in ("twist_gear_knob", "reset_estop"):
            assert learned < 0.8 * tuned, (name, learned, tuned)


@pytest.mark.parametrize(("dt", "tracked"), [(0.002, True), (0.008, False)])
def test_the_feed_forward_starts_from_a_tracking_design_where_the_ceiling_leaves_room(dt, tracked):
    """At 500 Hz the identified ceiling lies far above the fastest-decaying gain (it grows as the
    period shrinks, that gain does not): the tracking design and its shape run before the
    feed-forward, which then starts from a loop that rejects what it cannot learn. At 125 Hz
    the feed-forward starts at once. Either way the learner ends well ahead of the constant tuned
    on the robot at that period, and no trial is worse than the first."""
    task = load_task("press_estop")
    rig = build_reduced_station(task, "sg_ilc_prior", dt)
    runner = IterationRunner(rig)
    result = runner.run(8)
    memory = rig.learner.memory(runner.learner_context)
    assert any(event.startswith("tracking design K=") for event in memory.history) == tracked
    assert memory.phase in FEEDFORWARD_PHASES, memory.history
    tuned = IterationRunner(build_reduced_station(task, "admittance_tuned", dt)).run(1)
    learned = {s: np.array(result.rmse[s]) for s in ("position", "force")}
    relative = np.mean([learned[s][-1] / tuned.rmse[s][0] for s in learned])
    assert relative < 0.7, relative  # > 30 % better than the tuned constant
    assert all(np.max(trials / trials[0]) <= 1.05 for trials in learned.values())


@pytest.mark.parametrize(
    ("robot", "task_name", "kept"),
    [("lag_250ms", "press_estop", False), ("lag_10ms", "press_auto_reset", True)],
)
def test_a_prior_start_changes_its_gain_only_for_a_design_predicted_safely_better(
    robot, task_name, kept
):
    """On the fast servo the design from one trial would lower the gain: the prior's is kept. On
    the slow one the design with the fastest-decaying damping would take the e-stop past the
    positions seen (into its stiff end); with the prior's damping kept it is safe and taken, and
    the second trial already improves. The tracking design then improves on either."""
    task = load_task(task_name, robot, load_family("reduced"))
    rig = build_reduced_station(task, "sg_ilc_prior_params_only", DT)
    runner = IterationRunner(rig)
    result = runner.run(6)
    position, force = (np.array(result.rmse[s]) for s in ("position", "force"))
    assert np.max(position / position[0]) <= 1.01
    assert np.max(force / force[0]) <= 1.06  # the repeated first schedule's noise
    assert position[-1] < 0.5 * position[0]
    history = rig.learner.memory(runner.learner_context).history
    assert any(event.startswith("kept the running gain") for event in history) == kept
    if not kept:
        assert position[1] < 0.9 * position[0] and force[1] < 0.9 * force[0]
    assert any(event.startswith("tracking design K=") for event in history)


def test_a_new_design_holds_for_the_least_stable_servos_the_trials_allow():
    """The stage-1 design (SG-ILC's gains) is made robust for the identified servo and the
    plausible ones with the lowest ceilings: ×1.5 its K is stable for each of them."""
    from systems.learners.gain_schedule import CAUTIOUS_SERVOS
    from systems.learners.lifted_model import (
        ROBUST_RADIUS,
        least_stable,
        robust_gains,
        spectral_radius,
    )
    from systems.learners.servo_identification import first_order_servo, servo_model

    best = first_order_servo(np.exp(-DT / 0.05), DT)
    delayed = [servo_model(np.exp(-DT / tau), 2, 0, np.exp(-DT / tau), 0.0, DT)
               for tau in (0.03, 0.05, 0.08, 0.12, 0.2, 0.3)]  # fmt: skip
    chosen = least_stable(best, [best, *delayed], CAUTIOUS_SERVOS)
    assert chosen[0] is best and len(chosen) == 1 + CAUTIOUS_SERVOS
    ceilings = [stability_ceiling(0.0, s) for s in delayed]
    assert (
        sorted(stability_ceiling(0.0, s) for s in chosen[1:]) == sorted(ceilings)[:CAUTIOUS_SERVOS]
    )
    k_gain, b_gain, _ = robust_gains(chosen, 1.5)
    alone, _, _ = robust_gains(best, 1.5)
    assert 0.0 < k_gain < alone
    for servo in chosen:
        assert spectral_radius(1.5 * k_gain, b_gain, servo) <= ROBUST_RADIUS


def test_a_design_weighs_the_least_stable_of_many_plausible_servos():
    """With many plausible servos, the few a gain design weighs are those with the lowest
    ceilings (one bisection over all of them), not the best-scoring neighbours of the identified
    one; the whole set, least stable first, is what the tracking design weighs: gains safe for
    the best-scoring 16 alone (a cap this learner once had) are not safe for the set."""
    from systems.learners.gain_schedule import CAUTIOUS_SERVOS
    from systems.learners.lifted_model import least_stable, robust_mask, stability_ceilings
    from systems.learners.servo_identification import first_order_servo, servo_model

    best = first_order_servo(np.exp(-DT / 0.05), DT)
    plausible = [best] + [
        servo_model(np.exp(-DT / tau), d, 0, np.exp(-DT / tau), 0.0, DT)
        for d in (0, 1, 2) for tau in np.geomspace(0.04, 0.4, 12)
    ]  # fmt: skip
    ceilings = stability_ceilings(0.0, plausible[1:])
    for servo, ceiling in zip(plausible[1:4], ceilings[:3], strict=True):
        assert ceiling == pytest.approx(stability_ceiling(0.0, servo), rel=1e-9)
    few = least_stable(best, plausible, CAUTIOUS_SERVOS)
    assert few[0] is best and len(few) == 1 + CAUTIOUS_SERVOS
    lowest = np.sort(ceilings)[:CAUTIOUS_SERVOS]
    np.testing.assert_allclose(stability_ceilings(0.0, few[1:]), lowest)
    everyone = least_stable(best, plausible)
    assert everyone[0] is best and len(everyone) == len(plausible)
    np.testing.assert_array_equal(np.diff(stability_ceilings(0.0, everyone[1:])) >= 0.0, True)
    k_grid, b_grid = np.meshgrid(np.geomspace(0.1, 50.0, 40), np.linspace(0.0, 1.2, 7))
    safe = robust_mask(k_grid, b_grid, everyone, 1.1)
    np.testing.assert_array_equal(safe, robust_mask(k_grid, b_grid, plausible, 1.1))
    assert np.any(robust_mask(k_grid, b_grid, plausible[:16], 1.1) & ~safe)
