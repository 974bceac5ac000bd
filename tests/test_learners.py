"""The learners alone (pure update laws against hand computation) and on small reduced runs."""

import dataclasses
import math
import warnings
from collections.abc import Callable

import numpy as np
import pytest

from station.families import load_family
from station.iteration_runner import IterationRunner
from station.reduced_station import build_reduced_station
from station.tasks import load_task
from systems.admittance import gain_matrix, parameters_from_mbk, project_to_parameters
from systems.learners.base import Episode, Schedule, mbk_ranges
from systems.learners.cfdl_mfac import CfdlMfacConfig, CfdlMfacMemory, cfdl_mfac_update
from systems.learners.fixed import FixedParameters
from systems.learners.ilc_mbk import (
    IlcMbk,
    IlcMbkConfig,
    IlcMbkMemory,
    delta_gain,
    estimate_c_hat,
    ilc_mbk_preset,
    ilc_mbk_update,
    initial_c_hat,
)
from systems.learners.lifted_model import (
    ROBUST_RADIUS,
    damping_for,
    error_scales,
    explained_share,
    lifted_position_response,
    robust_gains,
    robust_mask,
    spectral_radius,
    stability_ceiling,
    trial_cost,
)
from systems.learners.registry import METHODS, make_learner
from systems.learners.safe_gain_ilc import Phase
from systems.learners.servo_identification import (
    first_order_servo,
    identify_servo,
    identify_stiffness,
    prior_servos,
)

DT = 0.05
U0 = parameters_from_mbk(12.0, 19.0, 2784.0)


def _episode(n: int = 6, seed: int = 0) -> Episode:
    rng = np.random.default_rng(seed)
    reference = np.column_stack(
        [rng.normal(0, 1e-3, n + 1), rng.uniform(0, 3e-3, n + 1), -rng.uniform(1, 4, n + 1)]
    )
    measured = reference + rng.normal(0, [1e-4, 1e-4, 0.1], (n + 1, 3))
    return Episode(
        dt=DT,
        reference=reference,
        measured=measured,
        command=np.column_stack([measured[:, 1], measured[:, 0]]),
        parameters=np.tile(U0, (n, 1)),
        feedforward=np.zeros(n),
    )


def test_the_schedule_output_is_the_learner_s_state_and_follows_it():
    learner = FixedParameters(U0, 5, DT)
    context = learner.CreateDefaultContext()
    np.testing.assert_array_equal(
        learner.GetOutputPort("schedule").Eval(context).parameters, np.tile(U0, (5, 1))
    )
    table = np.arange(15.0).reshape(5, 3)
    learner.restore(context, (Schedule(table, np.arange(5.0)), None))
    played = learner.GetOutputPort("schedule").Eval(context)
    np.testing.assert_array_equal(played.parameters, table)
    np.testing.assert_array_equal(played.feedforward, np.arange(5.0))


def test_fixed_parameters_never_change_and_aborted_trials_are_not_learned():
    learner = IlcMbk(U0, 6, DT, _episode().reference, ilc_mbk_preset("safeguarded"))
    context = learner.CreateDefaultContext()
    before = learner.snapshot(context)
    episode = _episode()
    episode.aborted = True
    learner.learn(context, episode)
    np.testing.assert_array_equal(learner.schedule(context).parameters, before[0].parameters)
    fixed = FixedParameters(U0, 6, DT)
    fixed_context = fixed.CreateDefaultContext()
    fixed.learn(fixed_context, _episode())
    np.testing.assert_array_equal(fixed.schedule(fixed_context).parameters, np.tile(U0, (6, 1)))


def test_ilc_mbk_delta_gain_is_eq_14_by_hand():
    episode = _episode()
    config = IlcMbkConfig(epsilon=1e-9)  # the paper's preset with a known ε
    c_hat = initial_c_hat(episode.reference)
    got = delta_gain(c_hat, episode, config)
    e = episode.error
    for i in range(len(got)):
        pinv = np.linalg.pinv(c_hat[i + 1])
        expected = np.outer(pinv @ e[i + 1], e[i] / (e[i] @ e[i] + 1e-9))
        np.testing.assert_allclose(got[i], expected, rtol=1e-10)


def test_ilc_mbk_estimator_is_eq_15_by_hand():
    episode = _episode()
    config = IlcMbkConfig(eta=0.7, mu=1e-6)
    c_hat = initial_c_hat(episode.reference)
    got = estimate_c_hat(c_hat, episode, config)
    for i in range(len(got)):
        phi = -episode.measured[i, :2]
        residual = episode.measured[i] - c_hat[i] @ phi
        expected = c_hat[i] + 0.7 * np.outer(residual, phi) / (1e-6 + phi @ phi)
        np.testing.assert_allclose(got[i], expected, rtol=1e-10)
    # the first two rows are exact (y = [v, x] = -φ) so only the stiffness row moves
    np.testing.assert_allclose(got[:, :2], c_hat[:, :2])


def test_ilc_mbk_structured_update_projects_and_limits():
    episode = _episode()
    paper = ilc_mbk_preset("paper")
    memory = IlcMbkMemory(initial_c_hat(episode.reference), U0)
    schedule = Schedule(np.tile(U0, (6, 1)), np.zeros(6))
    expected_du = [project_to_parameters(d, DT) for d in delta_gain(memory.c_hat, episode, paper)]
    new, _ = ilc_mbk_update(schedule, memory, episode, paper)
    np.testing.assert_allclose(new.parameters, U0 + paper.alpha * np.array(expected_du))
    safe = ilc_mbk_preset("safeguarded")
    memory = IlcMbkMemory(initial_c_hat(episode.reference), U0)
    new, _ = ilc_mbk_update(schedule, memory, episode, safe)
    assert np.all(np.abs(new.parameters - U0) <= safe.step_clip * np.abs(U0) + 1e-12)
    assert np.all(new.parameters > 0)  # m > 0, b >= 0, k >= 0 inside the trust region


def test_ilc_mbk_unstructured_keeps_a_free_gain():
    learner = make_learner("ilc_mbk_unstructured", U0, 4, DT, _episode(4).reference)
    context = learner.CreateDefaultContext()
    played = learner.GetOutputPort("schedule").Eval(context).parameters
    assert played.shape == (4, 6)
    np.testing.assert_allclose(played, np.tile(gain_matrix(U0, DT).ravel(), (4, 1)))
    with pytest.raises(ValueError):
        ilc_mbk_preset("bogus")


def test_cfdl_mfac_first_update_by_hand_and_reset_rule():
    episode = _episode()
    config = CfdlMfacConfig()
    phi0 = np.tile(np.eye(3), (6, 1, 1))
    schedule = Schedule(np.tile(U0, (6, 1)), np.zeros(6))
    new, memory = cfdl_mfac_update(schedule, CfdlMfacMemory(phi0.copy()), episode, U0, config)
    scale = np.sqrt(np.mean(episode.reference**2, axis=0))
    e_n = episode.error[1:] / scale
    step = config.rho * e_n / (config.lam + 3.0)  # Φ̂ = I: Φ̂ᵀe / (λ + ‖I‖²_F)
    np.testing.assert_allclose(new.parameters, (1.0 + step) * U0)
    # second update: a diagonal sign flip of the estimate resets it to Φ̂0
    memory.phi[:, 0, 0] = 1e-3
    _, again = cfdl_mfac_update(new, memory, _episode(seed=3), U0, config)
    assert np.all(np.abs(np.diagonal(again.phi, axis1=1, axis2=2)) > 0)


def _linear_task(tau: float):
    """press_auto_reset with a linear spring and no noise, offset or mismatch: a linear plant."""
    task = load_task("press_auto_reset", "ideal")
    task.profile = np.array([[-1.0, -1500.0], [1.0, 1500.0]])
    task.errors = dataclasses.replace(task.errors, lag_time_constant_s=tau)
    return task


@pytest.mark.parametrize("dt", [0.05, 0.008])
def test_servo_is_identified_in_closed_loop(dt):
    """The lag comes out right from a Table I trial, from the prior's first trial and from a
    stiff, learned closed loop."""
    task = _linear_task(0.05)
    table_i = IterationRunner(build_reduced_station(task, "admittance", dt)).run_episode(0)
    model = identify_servo([table_i])
    assert model.equivalent_time_constant_s() == pytest.approx(0.05, rel=0.15)
    rig = build_reduced_station(task, "sg_ilc_prior_params_only", dt)
    runner = IterationRunner(rig)
    prior_trial = runner.run_episode(0)
    model = identify_servo([prior_trial])
    assert model.equivalent_time_constant_s() == pytest.approx(0.05, rel=0.15)
    runner.run(3)  # now at SG-ILC's high gains, where x follows x_c closely
    stiff = runner.run_episode(3)
    assert identify_servo([stiff]).equivalent_time_constant_s() == pytest.approx(0.05, rel=0.15)


LINEAR_DT = LINEAR_TAU = 0.05
LINEAR_K_ENV = 1500.0


def _linear_trial_and_changed(change: Callable[[Schedule], None]) -> tuple[Episode, Episode]:
    """A Table I trial on the linear plant (servo lag LINEAR_TAU, stiffness LINEAR_K_ENV) and
    the same trial with its schedule changed in place by `change`."""
    rig = build_reduced_station(_linear_task(LINEAR_TAU), "admittance", LINEAR_DT)
    runner = IterationRunner(rig)
    context = runner.learner_context
    base = runner.run_episode(0)
    schedule, memory = rig.learner.snapshot(context)
    change(schedule)
    rig.learner.restore(context, (schedule, memory))
    return base, runner.run_episode(0)


def test_lifted_response_predicts_the_plant():
    """On a linear plant with an exactly known servo, the lifted map is the true response."""
    impulse_at = 7

    def kick(schedule: Schedule) -> None:
        schedule.feedforward[impulse_at] = 0.01

    dt, tau = LINEAR_DT, LINEAR_TAU
    base, kicked = _linear_trial_and_changed(kick)
    k_env = np.full(len(base.reference), LINEAR_K_ENV)
    response = lifted_position_response(
        base.parameters, k_env, first_order_servo(np.exp(-dt / tau), dt), dt
    )
    measured = kicked.measured[1:, 1] - base.measured[1:, 1]
    np.testing.assert_allclose(measured, 0.01 * response[:, impulse_at], atol=1e-12, rtol=1e-6)
    assert np.all(response[:impulse_at, impulse_at] == 0.0)  # causal


def test_explained_share_is_whole_under_the_true_servo_and_small_under_a_wrong_one():
    """The feed-forward is designed only on a servo that reproduces the trial's position error
    (SG-ILC): under the plant's own servo the replay is the trial; a servo five times slower
    explains little of it, and an unstable one less than nothing."""
    dt, tau = LINEAR_DT, LINEAR_TAU
    base, _ = _linear_trial_and_changed(lambda schedule: None)
    k_env = np.full(len(base.reference), LINEAR_K_ENV)
    assert explained_share(base, first_order_servo(np.exp(-dt / tau), dt), k_env) > 0.999
    slow = first_order_servo(np.exp(-dt / (5.0 * tau)), dt)
    assert explained_share(base, slow, k_env) < 0.75
    unstable = first_order_servo(1.5, dt)
    assert explained_share(base, unstable, k_env) < 0.0


@pytest.mark.parametrize("stable", [True, False])
def test_sg_ilc_designs_no_feed_forward_on_a_servo_that_calls_the_loop_that_ran_unstable(stable):
    """Once the gains have settled the feed-forward starts only on a servo the trial does not
    contradict: under the plant's own servo it starts; under one that calls the loop that ran
    (and ran well) unstable nothing is designed, the best schedule kept."""
    from systems.learners.safe_gain_ilc import SgIlcConfig, SgIlcMemory, sg_ilc_update

    dt = LINEAR_DT
    base, _ = _linear_trial_and_changed(lambda schedule: None)
    ran = Schedule(base.parameters.copy(), base.feedforward.copy())
    scales = error_scales(base)
    servo = first_order_servo(np.exp(-dt / LINEAR_TAU) if stable else 1.5, dt)
    memory = SgIlcMemory(servo=servo, phase=Phase.SETTLED, scales=scales,
                         best_cost=trial_cost(base, scales), best_schedule=ran)  # fmt: skip
    config = SgIlcConfig(feedforward=True, first_trial_guard=None)
    schedule, memory = sg_ilc_update(ran, memory, base, U0, config)
    if stable:
        assert memory.phase is Phase.FEEDFORWARD and np.any(schedule.feedforward != 0.0)
        return
    assert memory.phase is Phase.DROPPED and schedule is ran
    assert "no feed-forward" in memory.history[-1]


def test_stiffness_is_identified_from_force_position_pairs():
    x = np.linspace(0.0, 3e-3, 200)
    measured = np.column_stack([np.zeros(200), x, -1500.0 * x])
    episode = Episode(DT, measured, measured, np.zeros((200, 2)), np.zeros((199, 3)), np.zeros(199))
    np.testing.assert_allclose(identify_stiffness(episode)[20:-20], 1500.0, rtol=1e-6)


def test_stability_ceiling_of_the_lagged_loop():
    for dt in (0.05, 0.008):
        a = np.exp(-dt / 0.05)
        servo = first_order_servo(a, dt)
        ceiling = stability_ceiling(0.0, servo)
        assert ceiling == pytest.approx(4.0 / (1.0 - a * a), rel=1e-6)
        assert spectral_radius(0.9 * ceiling, 0.0, servo) < 1.0
        assert spectral_radius(1.1 * ceiling, 0.0, servo) > 1.0


@pytest.mark.parametrize(("dt", "seed"), [(0.002, 0), (0.008, 1), (0.05, 2)])
def test_the_gain_search_finds_what_an_exhaustive_one_finds(dt, seed):
    """robust_gains skips candidates that cannot win; it must pick exactly the (K, B) that
    scoring every candidate under every servo picks (the first of equals in the grid's order)."""
    rng = np.random.default_rng(seed)
    servos = prior_servos((0.01, 0.25), 0.016, dt, 12)
    models = [servos[i] for i in rng.choice(len(servos), size=4, replace=False)]
    margin = float(rng.choice([1.1, 1.5, 2.0]))
    k_grid, b_grid = np.meshgrid(np.geomspace(1e-3, 8.0, 160), np.linspace(0.0, 1.5, 91))
    nominal = np.max([spectral_radius(k_grid, b_grid, m) for m in models], axis=0)
    robust = np.max([spectral_radius(margin * k_grid, b_grid, m) for m in models], axis=0)
    cost = np.where(robust <= ROBUST_RADIUS, nominal, np.inf)
    best = np.unravel_index(np.argmin(cost), cost.shape)
    assert robust_gains(models, margin) == (k_grid[best], b_grid[best], nominal[best])
    assert np.array_equal(robust_mask(k_grid, b_grid, models, margin), robust <= ROBUST_RADIUS)


@pytest.mark.parametrize(
    "method", ["sg_ilc", "sg_ilc_params_only", "sg_ilc_prior", "sg_ilc_prior_params_only"]
)
def test_sg_ilc_learns_fast_and_never_past_its_ceiling(method):
    task = load_task("press_auto_reset")
    table_i = IterationRunner(build_reduced_station(task, "admittance", 0.008)).run(1)
    rig = build_reduced_station(task, method, 0.008)
    runner = IterationRunner(rig)
    result = runner.run(8)
    first = {s: result.rmse[s][0] for s in result.rmse}
    for signal, values in result.rmse.items():
        assert max(values) <= 1.05 * first[signal]  # no trial worse than the first
        assert values[-1] < 0.02 * table_i.rmse[signal][0]  # > 98 % better than Table I
    context = runner.learner_context
    report = rig.learner.report(rig.learner.schedule(context), rig.learner.memory(context))
    assert 0.0 < report["applied_K"] < report["identified_ceiling_K"]
    assert report["identified_lag_time_constant_s"] == pytest.approx(0.05, rel=0.15)
    feedforward = rig.learner.schedule(runner.learner_context).feedforward
    assert np.any(feedforward) == (method in ("sg_ilc", "sg_ilc_prior"))


@pytest.mark.parametrize(
    ("method", "feedforward_from"), [("sg_ilc", 2), ("sg_ilc_params_only", None)]
)
def test_the_feed_forward_starts_on_the_trial_after_the_design_ran(method, feedforward_from):
    """From Table I: trial 1 is Table I, trial 2 the gain design; the feed-forward's first step
    is trial 3 (no second trial of the same gain first). The parameters-only learner repeats the
    design (trial 3) before its tracking design (trial 4), whose margin reads the spread between
    its trials."""
    trials: list = []
    rig = build_reduced_station(load_task("press_auto_reset"), method, 0.05)
    IterationRunner(rig).run(4, on_iteration=lambda k, episode, rmse: trials.append(episode))
    assert not np.array_equal(trials[1].parameters, trials[0].parameters)  # the design ran
    with_feedforward = [k for k, episode in enumerate(trials) if np.any(episode.feedforward)]
    assert with_feedforward[:1] == ([] if feedforward_from is None else [feedforward_from])
    if feedforward_from is None:
        k_gain = [np.median(e.parameters[:, 1]) for e in trials]  # k/m: the loop's stiffness
        assert k_gain[2] == pytest.approx(k_gain[1], rel=0.05) and k_gain[3] != k_gain[2]


def test_feedforward_ilc_improves_on_table_i():
    task = load_task("press_estop")
    rig = build_reduced_station(task, "ff_ilc", 0.05)
    runner = IterationRunner(rig)
    result = runner.run(6)
    assert result.rmse["position"][-1] < 0.2 * result.rmse["position"][0]
    schedule = rig.learner.schedule(runner.learner_context)
    np.testing.assert_array_equal(
        schedule.parameters, np.tile(task.u0, (len(schedule.parameters), 1))
    )
    assert np.any(schedule.feedforward)


def test_every_registered_method_builds_and_runs():
    task = load_task("reset_estop")
    for method in METHODS:
        result = IterationRunner(build_reduced_station(task, method, 0.05)).run(2)
        assert len(result.rmse["position"]) == 2 or result.diverged
    with pytest.raises(KeyError, match="accepted"):
        make_learner("nope", U0, 3, DT, np.zeros((4, 3)))


def test_the_held_prior_repeats_the_prior_s_first_trial_unchanged():
    """Its first trial is sg_ilc_prior's to the digit; its schedule never changes, so its later
    trials differ from the first only by the robot's noise."""
    task = load_task("press_auto_reset")
    rig = build_reduced_station(task, "sg_ilc_prior_held", 0.05)
    runner = IterationRunner(rig)
    start, _ = rig.learner.snapshot(runner.learner_context)
    held = runner.run(3)
    after, _ = rig.learner.snapshot(runner.learner_context)
    assert np.array_equal(after.parameters, start.parameters)
    assert np.array_equal(after.feedforward, start.feedforward)
    learned = IterationRunner(build_reduced_station(task, "sg_ilc_prior", 0.05)).run(1)
    assert held.rmse["position"][0] == learned.rmse["position"][0]
    assert len(set(held.rmse["force"])) == 3  # the noise differs from trial to trial


def test_a_diverging_learner_is_stopped_and_reported():
    """A schedule that blows up is reported as diverged, and learning stops there."""
    task = load_task("press_auto_reset")
    rig = build_reduced_station(task, "admittance", 0.05)
    runner = IterationRunner(rig)

    def break_after_first(k, episode, rmse):
        if k == 0:  # after a normal first trial: k/m far past the lagged loop's ceiling
            schedule, memory = rig.learner.snapshot(runner.learner_context)
            schedule.parameters[:, 1] *= 1e4
            rig.learner.restore(runner.learner_context, (schedule, memory))

    result = runner.run(5, on_iteration=break_after_first)
    assert result.diverged and result.diverged_at == 1
    assert len(result.rmse["position"]) == 1


def test_kept_episodes_are_not_overwritten_by_later_ones():
    rig = build_reduced_station(load_task("press_auto_reset"), "sg_ilc", 0.05)
    result = IterationRunner(rig).run(4)
    first_rmse = np.sqrt(np.mean(result.first.error[1:, 1] ** 2))
    assert first_rmse == pytest.approx(result.rmse["position"][0])
    assert not np.allclose(result.first.measured, result.last.measured)


def _feedforward_phase(scales: np.ndarray, best_cost: float, **fields):
    """SG-ILC's memory once its gains have settled and a feed-forward step has run, with the
    best schedule so far (no feed-forward) and its cost; and the schedule that ran (with one)."""
    from systems.learners.safe_gain_ilc import SgIlcMemory

    best = Schedule(np.tile(U0, (6, 1)), np.zeros(6))
    memory = SgIlcMemory(
        servo=first_order_servo(0.4, DT),
        phase=Phase.FEEDFORWARD,
        scales=scales,
        best_cost=best_cost,
        best_schedule=best,
        feedforward_cost=best_cost,
        gains_only_cost=best_cost,
        feedforward_gain=0.8,
        **fields,
    )
    return memory, best, Schedule(np.tile(U0, (6, 1)), np.ones(6))


def test_sg_ilc_filters_its_feed_forward_lower_after_a_step_s_trial_grows_an_oscillation():
    """A step's trial whose loop ran unstable is never the best: the Q-filter's corner is cut
    and the next trial runs the same schedule filtered there (no new step); at the lowest
    corner the feed-forward ends on the best schedule."""
    from systems.learners.lifted_model import q_filter
    from systems.learners.safe_gain_ilc import (
        FEEDFORWARD_CUTOFF_CUT,
        FEEDFORWARD_CUTOFF_HZ,
        FEEDFORWARD_CUTOFF_MIN_HZ,
        SgIlcConfig,
        SgIlcMemory,
        sg_ilc_update,
    )

    n = 64
    episode = _episode(n)
    ticks = np.arange(n + 1)
    episode.measured[:, 0] += 1e-4 * np.exp(ticks / 6.0) * np.sin(2.4 * ticks)
    assert episode.grew_oscillation
    best = Schedule(np.tile(U0, (n, 1)), np.zeros(n))
    ran = Schedule(np.tile(U0, (n, 1)), np.sin(np.arange(n) * 2.4))  # 7.6 Hz at DT
    memory = SgIlcMemory(
        servo=first_order_servo(0.4, DT), phase=Phase.FEEDFORWARD, scales=error_scales(episode),
        best_cost=1e6, best_schedule=best, feedforward_cost=1e6, gains_only_cost=1e6,
        feedforward_gain=0.8,
    )  # fmt: skip
    config = SgIlcConfig(first_trial_guard=None)
    schedule, memory = sg_ilc_update(ran, memory, episode, U0, config)
    corner = FEEDFORWARD_CUTOFF_CUT * FEEDFORWARD_CUTOFF_HZ
    assert memory.feedforward_cutoff_hz == corner
    assert memory.best_schedule is best and memory.phase is Phase.FEEDFORWARD
    np.testing.assert_array_equal(schedule.parameters, ran.parameters)
    np.testing.assert_allclose(schedule.feedforward, q_filter(ran.feedforward, DT, corner))
    assert np.std(schedule.feedforward) < 0.5 * np.std(ran.feedforward)
    memory.feedforward_cutoff_hz = FEEDFORWARD_CUTOFF_MIN_HZ
    again, memory = sg_ilc_update(ran, memory, episode, U0, config)
    assert again is best and memory.phase is Phase.DROPPED
    # The same trial without the oscillation is the best so far, and the steps go on at 10 Hz.
    calm = _episode(n)
    assert not calm.grew_oscillation
    memory.phase, memory.feedforward_cutoff_hz = Phase.FEEDFORWARD, FEEDFORWARD_CUTOFF_HZ
    memory.best_cost = 1e6
    _, memory = sg_ilc_update(ran, memory, calm, U0, config)
    assert memory.best_schedule is ran and memory.feedforward_cutoff_hz == FEEDFORWARD_CUTOFF_HZ


def test_sg_ilc_drops_a_feed_forward_that_does_not_pay():
    from systems.learners.safe_gain_ilc import FEEDFORWARD_PATIENCE, SgIlcConfig, sg_ilc_update

    episode = _episode()
    # A feed-forward step is judged on the position: this episode's position cost with its own
    # scales is 1, no better than the gains alone.
    memory, best, current = _feedforward_phase(
        error_scales(episode), 1.0, feedforward_trials=FEEDFORWARD_PATIENCE
    )
    # This trial is its own first trial's error level, which the first-trial guard alone would
    # take for a regression: the patience rule is what is tested here.
    config = SgIlcConfig(first_trial_guard=None)
    schedule, memory = sg_ilc_update(current, memory, episode, U0, config)
    assert memory.phase is Phase.DROPPED and schedule is best
    again, _ = sg_ilc_update(schedule, memory, episode, U0, config)
    assert again is schedule  # nothing more is learned once dropped


@pytest.mark.parametrize("converged", [0.1, None])
def test_sg_ilc_keeps_its_best_schedule_once_the_feed_forward_has_converged(converged):
    """The feed-forward has cut the position cost to 1 % of the gains alone's, and its last step
    no longer paid (cost 1 against 0.95 before): converged, the best schedule is kept and
    nothing more is learned; without the rule the next step is taken."""
    from systems.learners.safe_gain_ilc import SgIlcConfig, sg_ilc_update

    episode = _episode()
    memory, best, current = _feedforward_phase(error_scales(episode), 0.95)
    memory.gains_only_cost = 95.0
    config = SgIlcConfig(first_trial_guard=None, feedforward_converged=converged)
    schedule, memory = sg_ilc_update(current, memory, episode, U0, config)
    if converged is None:
        assert memory.phase is Phase.FEEDFORWARD and schedule is not best
        return
    assert memory.phase is Phase.DROPPED and schedule is best
    assert memory.history[-1] == "feed-forward converged: kept the best schedule"
    again, _ = sg_ilc_update(schedule, memory, episode, U0, config)
    assert again is schedule


def test_sg_ilc_shortens_then_drops_a_feed_forward_step_that_regresses():
    from systems.learners.safe_gain_ilc import FEEDFORWARD_GAIN_MIN, SgIlcConfig, sg_ilc_update

    episode = _episode()
    config = SgIlcConfig()
    # Best position cost 0.5; this episode's is 1: a clear regression.
    memory, best, current = _feedforward_phase(error_scales(episode), 0.5)
    schedule, memory = sg_ilc_update(current, memory, episode, U0, config)
    assert schedule is best and memory.feedforward_gain == pytest.approx(0.4)
    assert memory.phase is not Phase.DROPPED
    memory.feedforward_gain = FEEDFORWARD_GAIN_MIN
    schedule, memory = sg_ilc_update(current, memory, episode, U0, config)
    assert schedule is best and memory.phase is Phase.DROPPED


def test_sg_ilc_judges_a_feed_forward_step_on_the_position_it_targets():
    from systems.learners.safe_gain_ilc import SgIlcConfig, sg_ilc_update

    # The best trial so far: position at 0.5x the first trial's, force at 0.2x. The step halves
    # the position again while the force error rises to 0.7x the first's (a sensor's sample
    # age at a contact's onset moves it that much from trial to trial): the squared total cost
    # grew from 0.29 to 0.5525, beyond the tolerance, but the step did what it targets and the
    # force stays under the first-trial guard: not a regression.
    first = _episode()
    scales = error_scales(first)
    episode = _episode()
    error = first.measured - first.reference
    episode.measured = episode.reference + error * np.array([1.0, 0.25, 0.7])
    memory, best, current = _feedforward_phase(scales, 0.25)
    schedule, memory = sg_ilc_update(current, memory, episode, U0, SgIlcConfig())
    assert schedule is not best and memory.best_schedule is current
    assert memory.best_cost == pytest.approx(0.0625)
    # The same force on a step that did not pay off in position is a regression.
    episode.measured = episode.reference + error * np.array([1.0, 0.75, 0.7])
    memory, best, current = _feedforward_phase(scales, 0.25)
    schedule, memory = sg_ilc_update(current, memory, episode, U0, SgIlcConfig())
    assert schedule is best


@pytest.mark.parametrize(
    ("force_ratio", "guard", "restored"),
    [(0.95, 0.9, True), (0.5, 0.9, False), (0.95, None, False)],
)
def test_sg_ilc_backs_off_a_feed_forward_step_that_brings_a_channel_near_its_first_trial(
    force_ratio, guard, restored
):
    """The total cost fell (position much better), but the force channel came back to
    `force_ratio` × the first trial's error: at the guard that is a regression."""
    from systems.learners.safe_gain_ilc import SgIlcConfig, sg_ilc_update

    episode = _episode()
    rms = error_scales(episode)
    # The first trial's errors: position 100× this one's, force this one's / force_ratio.
    scales = np.array([rms[0], 100.0 * rms[1], rms[2] / force_ratio])
    config = SgIlcConfig(first_trial_guard=guard)
    # Best cost 2; this trial costs 1e-4 + force_ratio² < 1: better in total.
    memory, best, current = _feedforward_phase(scales, 2.0)
    schedule, memory = sg_ilc_update(current, memory, episode, U0, config)
    assert (schedule is best) == restored
    assert memory.feedforward_backed_off == restored
    assert any("near its first-trial error" in h for h in memory.history) == restored


def test_q_filter_is_zero_phase_low_pass():
    from systems.learners.lifted_model import q_filter

    dt = 0.008
    t = np.arange(400) * dt
    slow = np.sin(2 * np.pi * 1.0 * t)
    fast = 0.5 * np.sin(2 * np.pi * 40.0 * t)
    filtered = q_filter(slow + fast, dt, 10.0)
    inner = slice(50, -50)
    np.testing.assert_allclose(filtered[inner], slow[inner], atol=0.03)  # no lag at 1 Hz
    assert q_filter(slow + fast, dt, None) is not None
    np.testing.assert_array_equal(q_filter(slow + fast, dt, None), slow + fast)
    # At or above Nyquist (e.g. 10 Hz at Δt = 0.05 s) there is nothing to remove.
    np.testing.assert_array_equal(q_filter(slow, 0.05, 10.0), slow)


def test_prior_design_is_margin_safe_over_the_whole_prior_range():
    """The first trial's gain is stable with K off by ×gain_margin for every servo of the prior,
    sampled far more densely than the design did, at both control periods."""
    from systems.learners.gain_schedule import ServoPrior, prior_gains
    from systems.learners.lifted_model import ROBUST_RADIUS
    from systems.learners.safe_gain_ilc import SgIlcConfig
    from systems.learners.servo_identification import prior_servos

    prior, margin = ServoPrior(), SgIlcConfig().gain_margin
    for dt in (0.05, 0.008):
        k_gain, b_gain = prior_gains(prior, dt, margin)
        assert k_gain > 1.0  # far above Table I's (K ~ 1e-4..0.02)
        dense = prior_servos(prior.lag_time_constant_s, prior.max_dead_time_s, dt, 60)
        assert len(dense) == 60 * 2 * (2 if dt == 0.008 else 1)  # dead time: 1 tick at 8 ms
        radius = [spectral_radius(margin * k_gain, b_gain, m) for m in dense]
        assert max(radius) <= ROBUST_RADIUS


def test_first_trial_schedule_is_the_prior_design_on_the_reference_stiffness():
    from systems.learners.gain_schedule import ServoPrior, gain_schedule, prior_gains
    from systems.learners.safe_gain_ilc import SafeGainIlc, SgIlcConfig
    from systems.learners.servo_identification import reference_stiffness

    task = load_task("press_auto_reset")
    rig = build_reduced_station(task, "sg_ilc", DT)
    reference = IterationRunner(rig).run_episode(0).reference
    n = len(reference) - 1
    config = SgIlcConfig(prior=ServoPrior())
    learner = SafeGainIlc(task.u0, n, DT, config, reference)
    context = learner.CreateDefaultContext()
    k_gain, b_gain = prior_gains(config.prior, DT, config.gain_margin)
    expected = gain_schedule(k_gain, b_gain, task.u0[2], reference_stiffness(reference)[:n], DT)
    schedule = learner.schedule(context)
    np.testing.assert_allclose(schedule.parameters, expected)
    assert not np.any(schedule.feedforward)
    np.testing.assert_allclose(schedule.parameters[:, 0], b_gain / DT)  # b/m = B/Δt
    np.testing.assert_allclose(schedule.parameters[:, 2], task.u0[2])  # 1/m kept (k_env > 0)
    report = learner.report(schedule, learner.memory(context))
    assert report["prior_K"] == report["applied_K"] == k_gain
    # No prior, or no reference: Table I's u0, as the paper starts.
    for table_i in (
        SafeGainIlc(task.u0, n, DT, dataclasses.replace(config, prior=None), reference),
        SafeGainIlc(task.u0, n, DT, config),
    ):
        parameters = table_i.schedule(table_i.CreateDefaultContext()).parameters
        np.testing.assert_array_equal(parameters, np.tile(task.u0, (n, 1)))


@pytest.mark.parametrize("task_name", ["press_auto_reset", "twist_gear_knob"])
def test_prior_first_trial_is_stable_and_better_than_table_i(task_name):
    task = load_task(task_name)
    table_i = IterationRunner(build_reduced_station(task, "admittance", DT)).run(1)
    result = IterationRunner(build_reduced_station(task, "sg_ilc_prior", DT)).run(4)
    assert not result.diverged and not result.aborted
    for signal, values in result.rmse.items():
        assert values[0] < 0.6 * table_i.rmse[signal][0]  # Table I: K ~ 0.9 (press), 0.02 (knob)
        assert max(values) <= 1.05 * values[0]


def test_predicted_trial_is_the_plants_on_a_linear_plant():
    """With the true servo and stiffness, re-simulating a trial under another schedule gives
    exactly what the plant does with it (what SG-ILC compares a kept gain with)."""
    from systems.learners.lifted_model import predict_trial

    def stiffer_loop(schedule: Schedule) -> None:
        schedule.parameters[:, 1] *= 3.0  # K 0.9 -> 2.1, below its ceiling 4.6

    dt, tau = LINEAR_DT, LINEAR_TAU
    base, stiffer = _linear_trial_and_changed(stiffer_loop)
    k_env = np.full(len(base.reference), LINEAR_K_ENV)
    servo = first_order_servo(np.exp(-dt / tau), dt)
    predicted = predict_trial(base, stiffer.parameters, servo, k_env)
    np.testing.assert_allclose(predicted, stiffer.measured[1:], rtol=1e-6, atol=1e-12)


def test_sg_ilc_keeps_a_running_gain_predicted_better_than_the_design():
    """A running (prior) gain that is margin-safe and predicted no worse than the identified
    design is kept, not traded for a worse trial; the gains settle once it is kept again."""
    from systems.learners.safe_gain_ilc import SgIlcConfig, SgIlcMemory, sg_ilc_update

    dt, tau = 0.05, 0.05
    task = _linear_task(tau)
    rig = build_reduced_station(task, "sg_ilc_prior_params_only", dt)
    runner = IterationRunner(rig)
    episode = runner.run_episode(0)
    schedule, memory = rig.learner.snapshot(runner.learner_context)
    assert memory.prior_k > 0.0 and memory.gain_k == memory.prior_k
    config = SgIlcConfig(feedforward=False)
    memory = SgIlcMemory(
        gain_k=memory.gain_k,
        gain_b=memory.gain_b,
        prior_k=memory.prior_k,
        scales=error_scales(episode),
    )
    # Force the design far below the running gain: the running one is then kept, and the gains
    # settle once a second trial has confirmed it.
    low = dataclasses.replace(config, ramp_factor=1.0)
    memory.gain_cap = 0.05
    new, memory = sg_ilc_update(schedule, memory, episode, task.u0, low)
    assert new is schedule and memory.phase is Phase.GAINS
    assert "kept the running gain" in memory.history[-1]
    again, memory = sg_ilc_update(schedule, memory, episode, task.u0, low)
    assert again is schedule and memory.phase is Phase.SETTLED


@pytest.mark.parametrize(("tau", "at_once"), [(0.05, True), (0.01, False)])
def test_a_kept_prior_gain_starts_the_feed_forward_at_once_only_on_a_servo_the_prior_expects(
    tau: float, at_once: bool
):
    """With the feed-forward, a kept prior gain whose first trial identifies a servo inside the
    prior's range (50 ms in 30-150 ms) is not run again: the feed-forward's first step, guarded
    like every other, starts from its trial. A servo the prior did not expect (10 ms) has the
    kept gain confirmed by a second trial first."""
    from systems.learners.gain_schedule import ServoPrior
    from systems.learners.safe_gain_ilc import SgIlcConfig, SgIlcMemory, sg_ilc_update

    task = _linear_task(tau)
    rig = build_reduced_station(task, "sg_ilc_prior", 0.05)
    runner = IterationRunner(rig)
    episode = runner.run_episode(0)
    schedule, memory = rig.learner.snapshot(runner.learner_context)
    memory = SgIlcMemory(gain_k=memory.gain_k, gain_b=memory.gain_b, prior_k=memory.prior_k,
                         scales=error_scales(episode), gain_cap=0.05)  # fmt: skip
    config = SgIlcConfig(prior=ServoPrior(), ramp_factor=1.0)  # design below the running gain
    new, memory = sg_ilc_update(schedule, memory, episode, task.u0, config)
    assert "kept the running gain" in memory.history[0]
    assert config.prior.admits(memory.servo) is at_once
    np.testing.assert_array_equal(new.parameters, schedule.parameters)
    if at_once:
        assert memory.phase is Phase.FEEDFORWARD, memory.history
        assert np.any(new.feedforward != 0.0) and np.all(schedule.feedforward == 0.0)
        return
    assert new is schedule and memory.phase is Phase.GAINS  # the same trial again
    again, memory = sg_ilc_update(schedule, memory, episode, task.u0, config)
    assert memory.phase is Phase.FEEDFORWARD and np.any(again.feedforward != 0.0)


def test_damping_floor_is_kept_only_where_it_is_margin_safe():
    dt = 0.05
    servo = first_order_servo(np.exp(-dt / 0.05), dt)
    k_design, _, _ = robust_gains(servo, 1.5)
    below = 0.5 * k_design
    fastest = damping_for(below, servo, 1.5)
    assert robust_mask(np.array([below]), np.array([1.2]), [servo], 1.5)[0] and fastest < 1.2
    assert damping_for(below, servo, 1.5, at_least=1.2) == 1.2
    assert damping_for(below, servo, 1.5, at_least=0.5 * fastest) == fastest
    # At the design's K a damping of 1.0 is not margin-safe: the floor gives way.
    assert not robust_mask(np.array([k_design]), np.array([1.0]), [servo], 1.5)[0]
    assert damping_for(k_design, servo, 1.5, at_least=1.0) == damping_for(k_design, servo, 1.5)


def test_sg_ilc_prior_keeps_its_damping_on_a_long_lag():
    """On a 100 ms lag the identified design's fastest-decaying B is far below the prior's; the
    prior's (margin-safe there) is kept and the second trial's force is below the first's."""
    task = load_task("reset_estop", "lag_100ms", load_family("reduced"))
    rig = build_reduced_station(task, "sg_ilc_prior", 0.008)
    runner = IterationRunner(rig)
    result = runner.run(2)
    _, memory = rig.learner.snapshot(runner.learner_context)
    assert memory.prior_b > 0.0 and memory.gain_b == memory.prior_b
    assert result.rmse["force"][1] < 0.9 * result.rmse["force"][0], result.rmse["force"]


def _smooth_trial(noise: np.ndarray, seed: int, n: int = 300) -> Episode:
    """A trial whose error is a smooth repeatable part plus white measurement noise."""
    t = np.linspace(0.0, 2.0, n + 1)[:, None]
    reference = np.sin(np.pi * t) * np.array([1e-2, 5e-3, 4.0])
    repeatable = np.cos(3.0 * t) * np.array([1e-4, 1e-4, 0.05])
    rng = np.random.default_rng(seed)
    measured = reference - repeatable + rng.normal(0.0, noise, (n + 1, 3))
    return Episode(
        dt=DT,
        reference=reference,
        measured=measured,
        command=measured[:, [1, 0]],
        parameters=np.tile(U0, (n, 1)),
        feedforward=np.zeros(n),
    )


@pytest.mark.parametrize("force_noise", [0.005, 0.05, 0.2])
def test_noise_spread_is_the_spread_of_repeated_trials(force_noise):
    """From one trial, the RMSE spread its white noise gives a repeat: what 300 repeats show,
    whether the noise is small, comparable to or larger than the repeatable error."""
    from systems.learners.lifted_model import noise_spread

    noise = np.array([1e-5, 1e-5, force_noise])
    rmse = np.array(
        [np.sqrt(np.mean(_smooth_trial(noise, s).error[1:] ** 2, axis=0)) for s in range(300)]
    )
    measured_spread = np.std(rmse, axis=0) / np.mean(rmse, axis=0)
    predicted = noise_spread(_smooth_trial(noise, 1000))
    np.testing.assert_allclose(predicted[1:], measured_spread[1:], rtol=0.3)


def test_the_force_guard_holds_a_channel_the_gains_cannot_bring_under_it():
    """A channel under the guard keeps it; one the gains left above it (at its noise floor, or
    not fitting the reference) is held at its first trial's error: a trial may reach that
    widened by its noise, a step may not be predicted past it."""
    from systems.learners.lifted_model import noise_spread
    from systems.learners.safe_gain_ilc import SgIlcMemory, guard_levels

    first = _smooth_trial(np.array([1e-5, 1e-5, 0.05]), 0)
    memory = SgIlcMemory(scales=error_scales(first))
    judged, step = guard_levels(first, memory, 0.9)
    spread = noise_spread(first)[1:]
    assert np.all(spread > 0.0)
    np.testing.assert_allclose(judged, 1.0 + 3.0 * spread, rtol=1e-12)
    np.testing.assert_allclose(step, np.minimum(1.025, 1.0 + 3.0 * spread), rtol=1e-12)
    memory.scales = error_scales(first) * np.array([1.0, 10.0, 1.0])  # position well below
    judged, step = guard_levels(first, memory, 0.9)
    assert judged[0] == step[0] == 0.9 and step[1] == min(1.025, judged[1])


def _predicted_rmse(episode: Episode, candidate: np.ndarray, k_env: np.ndarray) -> np.ndarray:
    """[x, f] RMSE the lifted model predicts for `episode` re-run with feed-forward `candidate`."""
    servo = first_order_servo(0.4, DT)
    response = lifted_position_response(episode.parameters, k_env, servo, DT)
    moved = response @ (candidate - episode.feedforward)
    n = len(moved)
    errors = [episode.error[1:, 1] - moved, episode.error[1:, 2] + k_env[1 : n + 1] * moved]
    return np.sqrt(np.mean(np.square(errors), axis=1))


def test_a_feed_forward_step_predicted_past_a_guard_is_shortened_or_not_run():
    """The step the position asks for moves the force; a limit on the force takes the first
    shorter step the model predicts under it, and refuses every step when none is."""
    from systems.learners.lifted_model import feedforward_update, guarded_feedforward_update
    from systems.learners.safe_gain_ilc import halvings

    episode = _smooth_trial(np.array([1e-6, 1e-6, 1e-3]), 0)
    k_env = np.full(len(episode.reference), 400.0)
    servo, scales = first_order_servo(0.4, DT), error_scales(episode)
    gains = halvings(0.8, 0.1)
    assert gains == [0.8, 0.4, 0.2, 0.1]
    arguments = (1e-4, scales, None, 0.0)

    def guarded(limits):
        return guarded_feedforward_update(
            episode, episode.feedforward, servo, k_env, gains, limits, *arguments
        )

    steps = [feedforward_update(episode, episode.feedforward, servo, k_env, g, *arguments)
             for g in gains]  # fmt: skip
    force = np.array([_predicted_rmse(episode, step, k_env)[1] for step in steps])
    assert np.all(np.diff(force) < 0.0)  # the longer the step, the more it moves the force
    unlimited, gain, predicted, change = guarded(np.array([np.inf, np.inf]))
    assert gain == 0.8 and np.array_equal(unlimited, steps[0])
    np.testing.assert_allclose(predicted[1], force[0])
    assert change == pytest.approx(np.sqrt(np.mean(steps[0] ** 2)))
    shortened, gain, predicted, _ = guarded(np.array([np.inf, 0.5 * (force[1] + force[2])]))
    assert gain == 0.2 and np.array_equal(shortened, steps[2])
    np.testing.assert_allclose(predicted[1], force[2])
    assert guarded(np.array([np.inf, 0.99 * force[-1]])) is None


def test_sg_ilc_drops_a_feed_forward_whose_every_step_is_predicted_past_its_guard():
    from systems.learners.safe_gain_ilc import SgIlcConfig, sg_ilc_update

    episode = _smooth_trial(np.array([1e-6, 1e-6, 1e-3]), 0)
    # Its force error turned over, so that cancelling the position error adds to it.
    episode.measured[:, 2] = 2.0 * episode.reference[:, 2] - episode.measured[:, 2]
    scales = error_scales(episode)
    memory, best, current = _feedforward_phase(scales, 2.0)
    current = Schedule(episode.parameters, np.zeros(len(episode.parameters)))
    # The force is held at its level of this trial: any step that moves it is refused.
    memory.guard_levels = memory.step_levels = np.array([10.0, 1.0 + 1e-9])
    memory.best_schedule = current
    schedule, memory = sg_ilc_update(current, memory, episode, U0, SgIlcConfig())
    assert memory.phase is Phase.DROPPED and schedule is current
    assert "predicted past its guard" in memory.history[-1]


def test_sg_ilc_predicts_its_next_step_with_what_a_step_ran_above_its_prediction():
    """A step's trial that comes out above its prediction in a channel (the knob's torque with
    20 ms of command smoothing) is a model error on this robot, which grows with the change
    the step makes: every later step is predicted with that miss per unit of its change, so
    one the model alone puts just under the guard's level is shortened or not run."""
    from systems.learners.safe_gain_ilc import SgIlcConfig, sg_ilc_update

    episode = _smooth_trial(np.array([1e-6, 1e-6, 1e-3]), 0)
    scales = error_scales(episode)  # the trial's RMSE is its first's: its ratio is [1, 1]
    ran = Schedule(episode.parameters, np.full(len(episode.parameters), 1e-3))
    miss, change = 0.2, 1e-2

    def update(step_levels: np.ndarray, predicted_force: float | None):
        memory, _, _ = _feedforward_phase(scales, 2.0)
        memory.guard_levels, memory.step_levels = np.array([10.0, 10.0]), step_levels
        if predicted_force is not None:
            memory.step_prediction = np.array([1.0, predicted_force]), change
        return sg_ilc_update(ran, memory, episode, U0, SgIlcConfig())[1]

    full = update(np.array([10.0, np.inf]), None)
    assert full.feedforward_gain == 0.8 and full.phase is Phase.FEEDFORWARD
    predicted, full_change = full.step_prediction
    level = np.array([10.0, predicted[1] + 0.5 * miss * full_change / change])
    assert update(level, None).feedforward_gain == 0.8  # under the level by the model alone
    as_predicted = update(level, 1.0)
    np.testing.assert_allclose(as_predicted.miss_per_change, 0.0, atol=1e-9)
    assert as_predicted.feedforward_gain == 0.8
    missed = update(level, 1.0 - miss)
    np.testing.assert_allclose(missed.miss_per_change, [0.0, miss / change], atol=1e-9)
    assert missed.phase is Phase.DROPPED or missed.feedforward_gain < 0.8
    if missed.phase is Phase.FEEDFORWARD:
        shorter, shorter_change = missed.step_prediction
        assert shorter[1] + miss * shorter_change / change < level[1]


def test_mbk_ranges_of_a_schedule_with_the_force_channel_off():
    # u = [b/m, k/m, 1/m]: tick 0 is m = 2, b = 4, k = 6; tick 1 turns the force channel off.
    parameters = np.array([[2.0, 3.0, 0.5], [1.0, 1.0, 0.0], [10.0, 1.0, 1.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no division warnings for the user to read
        ranges = mbk_ranges(parameters)
    assert ranges["m"] == {"min": 1.0, "max": math.inf}
    assert ranges["b"] == {"min": 4.0, "max": 10.0} and ranges["k"] == {"min": 1.0, "max": 6.0}
    assert ranges["infinite_m_ticks"] == 1
    off = mbk_ranges(np.array([[1.0, 1.0, 0.0]]))
    assert off["b"] == off["k"] == {"min": None, "max": None} and off["infinite_m_ticks"] == 1


@pytest.mark.parametrize("robot", ["lag_10ms", "lag_250ms", "hard_stop", "dead_2_ticks"])
def test_sg_ilc_stays_within_its_first_trial_on_hard_robots(robot):
    """From Table I at 125 Hz, on the family's shortest and longest lag, its hard stop and its
    longest dead time, no trial's RMSE exceeds 1.05x the first trial's on any task."""
    family = load_family("reduced")
    for name in ("press_auto_reset", "twist_gear_knob", "press_estop", "reset_estop"):
        task = load_task(name, robot, family)
        result = IterationRunner(build_reduced_station(task, "sg_ilc", 0.008)).run(6)
        assert not result.diverged
        for signal, values in result.rmse.items():
            assert max(values) <= 1.05 * values[0], (name, signal, values)
        assert result.rmse["position"][-1] < 0.5 * result.rmse["position"][0], name


def test_sg_ilc_does_not_run_a_design_from_table_i_predicted_to_track_worse():
    """At 20 Hz on the 20 ms servo (nearly lag-free at that period) the fastest-decaying design
    from Table I's trial tracks the button's position worse than Table I's own gain, and the
    trial re-simulated under the identified servo says so: the design is not run, and the
    feed-forward starts from Table I's gain at once."""
    history = _learned_within_first_trial("press_auto_reset", "lag_20ms", "sg_ilc")
    assert "predicted to track the position worse" in history[0], history


@pytest.mark.parametrize("method", ["sg_ilc", "sg_ilc_params_only"])
def test_sg_ilc_runs_no_design_past_the_visited_positions(method):
    """At 20 Hz on the 250 ms servo Table I's trial barely moves the e-stop's reset; the design
    identified from it would overshoot the reference's stroke into the switch's end stop (the
    torque 1.10x the first trial's, 1.13x parameters only, as it ran before this rule), and the
    trial re-simulated under the identified servo says so: the same gain runs with the damping
    whose trial stays within the positions visited, and keeps that damping."""
    history = _learned_within_first_trial("reset_estop", "lag_250ms", method)
    assert "predicted to leave the visited positions: K=3.84, B=0.5" in history[0], history


def _learned_within_first_trial(name: str, robot: str, method: str) -> list[str]:
    """Four trials of `method` at 20 Hz on the reduced family's `robot`: none above 1.05x the
    first in either channel, the position at least halved; the learner's history."""
    task = load_task(name, robot, load_family("reduced"))
    rig = build_reduced_station(task, method, 0.05)
    runner = IterationRunner(rig)
    result = runner.run(4)
    for signal, values in result.rmse.items():
        assert max(values) <= 1.05 * values[0], (signal, values)
    assert result.rmse["position"][-1] < 0.5 * result.rmse["position"][0]
    return rig.learner.memory(runner.learner_context).history


@pytest.mark.parametrize("method", ["sg_ilc", "sg_ilc_params_only"])
def test_sg_ilc_does_not_run_a_design_its_force_map_puts_past_the_first_trial(method):
    """On the robot whose button is 20 % softer than the one its reference was demonstrated on
    (mismatch_minus_20), at 20 Hz, the design from Table I's trial would track the position
    better and so the force worse (1.32x the first trial's, as it ran before this rule): the
    trial's own force-position map predicts that, and the design is not run. Parameters only,
    the tracking design after it (1.12x before the rule) is the best-tracking gain the map
    keeps within half the allowance left to 1.05x: it tracks the position better, and no trial
    exceeds 1.05x the first. The map re-runs the trial that ran to its own errors."""
    from systems.learners.lifted_model import mapped_rmse
    from systems.learners.servo_identification import identify_servos, identify_stiffness

    task = load_task("press_auto_reset", "mismatch_minus_20", load_family("reduced"))
    rig = build_reduced_station(task, method, 0.05)
    runner = IterationRunner(rig)
    result = runner.run(6)
    for signal, values in result.rmse.items():
        assert max(values) <= 1.05 * values[0], (signal, values)
    history = rig.learner.memory(runner.learner_context).history
    assert "predicted past the first trial's error in a channel" in history[0], history
    if method == "sg_ilc_params_only":
        assert history[1].startswith("tracking design K=") and "predicted cost" in history[1]
        assert result.rmse["position"][-1] < 0.9 * result.rmse["position"][0]
    first = result.first
    servo, _ = identify_servos([first])
    ran = np.sqrt(np.mean(first.error[1:, 1:] ** 2, axis=0))
    mapped = mapped_rmse(first, first.parameters, servo, identify_stiffness(first))
    np.testing.assert_allclose(mapped, ran, rtol=0.03)


@pytest.mark.parametrize(
    ("robot", "method"),
    [
        ("mismatch_plus_20", "sg_ilc"),
        ("mismatch_minus_20", "sg_ilc_prior"),
        ("mismatch_minus_20", "sg_ilc_prior_params_only"),
    ],
)
def test_sg_ilc_keeps_a_force_its_reference_does_not_fit_within_its_first_trial(robot, method):
    """At 20 Hz on a button 20 % stiffer or softer than its demonstration, every step that
    tracks the position better costs force. The steps are predicted to take only half of what
    is left of the 1.05x allowance (a tracking design, a feed-forward step), so neither a step
    nor a repeat of what they leave runs past it over 30 trials (1.051x, 1.052x and 1.059x the
    first trial's force before)."""
    task = load_task("press_auto_reset", robot, load_family("reduced"))
    result = IterationRunner(build_reduced_station(task, method, 0.05)).run(30)
    for signal, values in result.rmse.items():
        assert max(values) <= 1.05 * values[0], (signal, values)
    assert result.rmse["position"][-1] < 0.9 * result.rmse["position"][0]


def test_a_prior_gain_gives_way_only_to_a_design_predicted_clearly_better():
    """On the station with 20 ms of command smoothing (a servo faster than the prior's range)
    the knob's first trial identifies a servo whose margin-safe design is a softer loop that
    the model predicts within a few per cent of the prior's gain: the prior's gain is kept
    (and confirmed by a repeat), not replaced by a loop that tracks 3x worse."""
    from station.experiment import resolve_scenario, run_job, station_job

    scenario, source = resolve_scenario(
        "twist_gear_knob", "{servo: {lookahead_time_constant_s: 0.02}}"
    )
    result = run_job(station_job(scenario, source, "sg_ilc_prior", 3))
    for signal, values in result.rmse.items():
        assert max(values[:2]) <= 1.05 * values[0], (signal, values)
    assert any("kept the running gain" in event for event in result.learner["events"])


def test_sg_ilc_prior_learns_the_position_where_the_stiffness_varies_from_trial_to_trial():
    """On the robot whose stiffness is drawn anew each trial (±10 %), the e-stop press's force
    error is as much each trial's draw as the schedule's: the prior's first trial was a low
    draw, and the first feed-forward step's trial a high one (1.8x the first trial's force).
    A repeat of the best schedule then spreads far beyond its noise: the guard is widened by
    that spread and the step's miss forgiven by it, so the steps go on (before this rule the
    position stayed at 0.84x the first trial's: the step's draw stopped the feed-forward)."""
    task = load_task("press_estop", "stiffness_varying_10", load_family("reduced"))
    rig = build_reduced_station(task, "sg_ilc_prior", 0.008)
    runner = IterationRunner(rig)
    position = np.array(runner.run(10).rmse["position"])
    memory = rig.learner.memory(runner.learner_context)
    assert any("the robot changes between trials" in line for line in memory.history)
    assert memory.trial_spread[0] == 0.0 and memory.trial_spread[1] > 0.1
    assert position[-1] < 0.1 * position[0] and np.all(position <= 1.05 * position[0])


@pytest.mark.parametrize("name", ["press_estop", "reset_estop"])
def test_sg_ilc_prior_keeps_the_noise_s_guard_where_the_robot_does_not_change(name):
    """On the nominal robot a repeat of the best schedule differs by its noise alone: the guard
    keeps its levels and no trial is above 1.05x the first."""
    rig = build_reduced_station(load_task(name), "sg_ilc_prior", 0.008)
    runner = IterationRunner(rig)
    result = runner.run(10)
    memory = rig.learner.memory(runner.learner_context)
    assert np.all(memory.trial_spread == 0.0), memory.history
    for signal, values in result.rmse.items():
        assert max(values) <= 1.05 * values[0], (signal, values)


def test_a_repeat_spread_beyond_its_noise_widens_the_guard_and_forgives_a_miss_by_it():
    """The unit: a repeat of the best schedule whose force error is 1.6x the best's first run
    (its noise spreads it by ~1 %) widens the force's trial level to three of the runs'
    standard deviations over the held level, and a step's trial that ran less than that above
    its prediction is no miss; a repeat within its noise changes neither."""
    from systems.learners.safe_gain_ilc import (
        SgIlcConfig,
        _first_trial_ratio,
        guard_levels,
        sg_ilc_update,
    )

    first = _smooth_trial(np.array([1e-6, 1e-6, 1e-3]), 0)
    scales = error_scales(first)

    def repeat_of_first(force_factor: float):
        memory, _, _ = _feedforward_phase(scales, 2.0)
        memory.best_schedule = Schedule(first.parameters, first.feedforward)
        memory.guard_episode = first
        memory.guard_levels, memory.step_levels = guard_levels(first, memory, 0.9)
        memory.best_runs = [_first_trial_ratio(first, memory)]
        memory.steps_run = [(np.array([1.0, 1.5]), np.array([1.0, 1.0]), 1.0)]  # ran 0.5 above
        memory.miss_per_change = np.array([0.0, 0.5])
        repeat = _smooth_trial(np.array([1e-6, 1e-6, 1e-3]), 1)
        repeat.measured[:, 2] = repeat.reference[:, 2] - force_factor * repeat.error[:, 2]
        runs = [memory.best_runs[0], _first_trial_ratio(repeat, memory)]
        levels = memory.guard_levels.copy()
        schedule = Schedule(first.parameters, first.feedforward)
        memory = sg_ilc_update(schedule, memory, repeat, U0, SgIlcConfig())[1]
        return memory, levels, np.std(runs, axis=0, ddof=1)

    within, levels, _ = repeat_of_first(1.0)
    assert np.all(within.trial_spread == 0.0)
    np.testing.assert_array_equal(within.guard_levels, levels)
    np.testing.assert_allclose(within.miss_per_change, [0.0, 0.5])
    drawn, levels, spread = repeat_of_first(1.6)
    assert spread[1] > 0.4 and drawn.trial_spread[0] == 0.0
    assert drawn.trial_spread[1] == pytest.approx(spread[1], rel=1e-9)
    assert drawn.guard_levels[1] == pytest.approx(max(levels[1], 1.0 + 3.0 * spread[1]))
    np.testing.assert_allclose(drawn.miss_per_change, 0.0, atol=1e-12)


def test_a_channel_is_noise_bound_where_its_allowance_lies_within_its_noise():
    """Held at its first trial's error, a force channel whose noise spreads a repeat by more
    than a third of the 5 % allowance is noise-bound; one with a tenth of that noise, or one the
    gains brought under the guard, is not."""
    from systems.learners.lifted_model import noise_spread
    from systems.learners.safe_gain_ilc import SgIlcMemory, noise_bound

    noisy = _smooth_trial(np.array([1e-6, 1e-6, 0.05]), 0)
    quiet = _smooth_trial(np.array([1e-6, 1e-6, 0.005]), 0)
    assert 3.0 * noise_spread(noisy)[2] > 0.05 > 3.0 * noise_spread(quiet)[2]
    for trial, expected in ((noisy, True), (quiet, False)):
        memory = SgIlcMemory(scales=error_scales(trial))
        assert noise_bound(trial, memory, 0.9)[1] == expected
        memory.scales = error_scales(trial) * np.array([1.0, 1.0, 2.0])  # force under the guard
        assert not noise_bound(trial, memory, 0.9)[1]


def test_a_force_chatters_at_rest_only_where_it_varies_beyond_its_noise_before_the_stroke():
    """The reference rests for its first 0.5 s, then strokes. White noise alone, however large,
    or a slow drift at rest is not chatter; a tick-to-tick alternation of three noise σ there
    is, and the same alternation after the rest is not looked at."""
    from systems.learners.safe_gain_ilc import rest_chatters

    n, sigma, dt = 300, 1e-3, 0.008
    t = np.arange(n + 1) * dt
    stroke = np.clip((t - 0.5) / 1.5, 0.0, 1.0)
    reference = np.stack([np.gradient(0.7 * stroke, dt), 0.7 * stroke, -0.05 * stroke], axis=1)
    rng = np.random.default_rng(5)
    alternation = 3.0 * sigma * np.sign(np.sin(2.0 * np.pi * t / (6 * dt) + 0.1))

    def trial(force_extra: np.ndarray, noise: float = sigma) -> Episode:
        measured = reference.copy()
        measured[:, 2] += rng.normal(0.0, noise, n + 1) + force_extra
        return Episode(dt, reference, measured, measured[:, [1, 0]], np.tile(U0, (n, 1)),
                       np.zeros(n))  # fmt: skip

    at_rest = t < 0.5
    assert not rest_chatters(trial(np.zeros(n + 1)))
    assert not rest_chatters(trial(np.zeros(n + 1), 10.0 * sigma))
    assert not rest_chatters(trial(np.where(at_rest, 0.02 * t, 0.0)))  # a slow drift
    assert rest_chatters(trial(np.where(at_rest, alternation, 0.0)))
    assert not rest_chatters(trial(np.where(at_rest, 0.0, alternation)))


def test_a_loop_is_seen_unstable_only_where_its_oscillation_grows_to_the_trial_s_end():
    """The trial's own evidence of an unstable loop: an oscillation that builds up window after
    window into the end of the trial. A ring after a snap, the noise or a decaying oscillation
    are not, however large."""
    from systems.learners.base import oscillation_grows

    t = np.arange(251) * 0.008
    rng = np.random.default_rng(3)
    noise = 1e-4 * rng.standard_normal(len(t))
    smooth = 0.01 * np.sin(np.pi * t / t[-1])
    ring = np.sin(2.0 * np.pi * 12.5 * t)
    growing = smooth + noise + 1e-4 * np.exp(3.0 * t) * ring
    assert oscillation_grows(growing)
    assert not oscillation_grows(smooth + noise)
    assert not oscillation_grows(smooth + noise + 0.05 * np.exp(-3.0 * t) * ring)
    snap = np.where((t > 1.0) & (t < 1.3), 0.02 * ring, 0.0)  # a snap's ring mid-trial
    assert not oscillation_grows(smooth + noise + snap)
    late = np.where(t > 1.7, 0.02 * ring * np.exp(-8.0 * (t - 1.7)), 0.0)  # a release's ring
    assert not oscillation_grows(smooth + noise + late)
