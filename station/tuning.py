"""Tuning the baselines a practitioner would use instead of learning, on the robot itself.

- The constant admittance: m, b, k searched globally (on the reduced robot, or on the simulated
  station) (scipy's differential evolution over
  log10(u / u0) of u = [b/m, k/m, 1/m], every parameter within `admittance_decades(Δt)` of
  Table I's, so the search can find the knob's stiff, damped gains past its negative stiffness),
  then polished locally (Nelder-Mead).
- CFDL-MFAC: its step sizes, regularisers, reset threshold and initial pseudo-Jacobian searched
  the same way (log space), each candidate a whole learning run of `iterations` trials from the
  tuned admittance.

Both minimise the cost the paper's improvement is made of: the mean over position and force of
the trial's RMSE over Table I admittance's, on the same robot (the reduced model of a task's
preset or family member) with its noise drawn from seeds the evaluation never uses (the robot's
seed + TUNING_SEED_OFFSET). A candidate that diverges costs DIVERGED_COST.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.optimize import differential_evolution, minimize

from station.baselines import TunedAdmittance, TunedCfdl, cfdl_config
from station.experiment import load_station_reference
from station.iteration_runner import IterationRunner, Rig
from station.metrics import SIGNALS, episode_rmse
from station.reduced_station import build_reduced_station
from station.scenario import load_scenario
from station.station_rig import build_station_rig, reference_samples
from station.tasks import Task
from systems.admittance import mbk_from_parameters
from systems.learners.base import Schedule
from systems.learners.registry import TunedBaseline

TUNING_SEED_OFFSET = 1000


def admittance_decades(dt: float) -> tuple[float, float]:
    """The search box of log10(u / u0): wide enough for the loop gain K = Δt²(k + k_env)/m to
    reach its ceiling at any period (the parameters that give a K grow as 1/Δt²)."""
    return -3.0, 5.0 + max(0.0, 2.0 * float(np.log10(0.008 / dt)))


#: log10 bounds of CFDL-MFAC's settings: eta, rho, lam, mu, epsilon, phi0.
CFDL_BOUNDS = ((-1.5, np.log10(2.0)), (-2.0, 0.0), (-3.0, 2.0), (-3.0, 2.0), (-8.0, -2.0),
               (-2.0, 2.0))  # fmt: skip
CFDL_FIELDS = ("eta", "rho", "lam", "mu", "epsilon", "phi0")
DIVERGED_COST = 1e3


def tuning_task(task: Task) -> Task:
    """The same robot with the tuning seeds (noise and trial-to-trial stiffness)."""
    seed = task.errors.noise_seed + TUNING_SEED_OFFSET
    errors = dataclasses.replace(task.errors, noise_seed=seed)
    return dataclasses.replace(task, errors=errors)


def relative_cost(rmse: dict[str, float], table_i: dict[str, float]) -> float:
    """Mean over the signals of RMSE / Table I's RMSE; DIVERGED_COST if not finite or above."""
    cost = float(np.mean([rmse[s] / table_i[s] for s in SIGNALS]))
    return cost if np.isfinite(cost) and cost < DIVERGED_COST else DIVERGED_COST


class ConstantAdmittanceCost:
    """The cost of a constant u on a rig built on the tuning seeds (its learner a
    FixedParameters), over `trials` trials (more than one where the robot changes from trial
    to trial); u0: Table I's."""

    def __init__(self, rig: Rig, u0: np.ndarray, trials: int = 1) -> None:
        self.rig, self.u0, self.trials = rig, u0, trials
        self.runner = IterationRunner(rig)
        self.evaluations = 0
        self.table_i = self.rmse(u0)

    def rmse(self, u: np.ndarray) -> dict[str, float]:
        n = self.rig.learner.n_steps
        state = (Schedule(np.tile(u, (n, 1)), np.zeros(n)), None)
        self.rig.learner.restore(self.runner.learner_context, state)
        with np.errstate(all="ignore"):
            runs = [episode_rmse(self.runner.run_episode(k)) for k in range(self.trials)]
        return {s: float(np.mean([r[s] for r in runs])) for s in SIGNALS}

    def __call__(self, log_ratio: np.ndarray) -> float:
        self.evaluations += 1
        return relative_cost(self.rmse(self.u0 * 10.0 ** np.asarray(log_ratio)), self.table_i)


def reduced_admittance_cost(task: Task, dt: float) -> ConstantAdmittanceCost:
    """The constant admittance's cost on the task's reduced robot, on the tuning seeds."""
    rig = build_reduced_station(tuning_task(task), "admittance", dt)
    return ConstantAdmittanceCost(rig, task.u0, 3 if task.errors.stiffness_variation > 0 else 1)


def station_admittance_cost(task: Task, dt: float) -> ConstantAdmittanceCost:
    """The same on the simulated station of the task's shipped scenario and reference, its
    sensor noise from the tuning seeds."""
    scenario = load_scenario(task.name, f"{{control_period_s: {dt!r}}}")
    sensor = dataclasses.replace(
        scenario.ft_sensor, noise_seed=scenario.ft_sensor.noise_seed + TUNING_SEED_OFFSET
    )
    scenario = dataclasses.replace(scenario, ft_sensor=sensor)
    table = load_station_reference(task.name)
    reference = reference_samples(table, dt, int(round(table[-1, 0] / dt)))
    return ConstantAdmittanceCost(build_station_rig(scenario, "admittance", reference, task.u0),
                                  task.u0)  # fmt: skip


def tune_admittance(
    cost: ConstantAdmittanceCost, maxiter: int = 30, popsize: int = 10, seed: int = 0
) -> TunedAdmittance:
    """The best constant m, b, k on the cost's robot (see the module docstring)."""
    bounds = [admittance_decades(cost.rig.control_period_s)] * 3
    found = differential_evolution(
        cost, bounds, maxiter=maxiter, popsize=popsize, seed=seed, init="sobol", polish=False,
        tol=1e-4,
    )  # fmt: skip
    polished = minimize(
        cost, found.x, method="Nelder-Mead", bounds=bounds,
        options={"maxfev": 200, "xatol": 1e-3, "fatol": 1e-5},
    )  # fmt: skip
    best = polished if polished.fun < found.fun else found
    m, b, k = (float(v) for v in mbk_from_parameters(cost.u0 * 10.0**best.x))
    return TunedAdmittance(m, b, k, float(best.fun), cost.evaluations)


class CfdlCost:
    """The cost, at its last trial, of a CFDL-MFAC learning run of `iterations` trials from the
    constant `u` on the tuning robot."""

    def __init__(self, task: Task, dt: float, u: np.ndarray, iterations: int) -> None:
        self.task, self.dt, self.u, self.iterations = tuning_task(task), dt, u, iterations
        self.evaluations = 0
        table_i = IterationRunner(build_reduced_station(self.task, "admittance", dt))
        self.table_i = episode_rmse(table_i.run_episode(iterations - 1))

    def __call__(self, log_settings: np.ndarray) -> float:
        self.evaluations += 1
        values = 10.0 ** np.asarray(log_settings)
        settings = TunedCfdl(**dict(zip(CFDL_FIELDS, values, strict=True)))
        tuned = TunedBaseline(self.u, cfdl_config(settings))
        rig = build_reduced_station(self.task, "cfdl_mfac_tuned", self.dt, tuned)
        with np.errstate(all="ignore"):
            result = IterationRunner(rig).run(self.iterations)
        if result.diverged:
            return DIVERGED_COST
        return relative_cost({s: result.rmse[s][-1] for s in SIGNALS}, self.table_i)


def tune_cfdl(
    task: Task, dt: float, u: np.ndarray, iterations: int, maxiter: int = 8, popsize: int = 5,
    seed: int = 0,
) -> TunedCfdl:  # fmt: skip
    """CFDL-MFAC's best settings for `iterations` trials from the constant `u`."""
    cost = CfdlCost(task, dt, u, iterations)
    found = differential_evolution(
        cost, CFDL_BOUNDS, maxiter=maxiter, popsize=popsize, seed=seed, init="sobol",
        polish=False, tol=1e-3,
    )  # fmt: skip
    values = dict(zip(CFDL_FIELDS, (float(v) for v in 10.0**found.x), strict=True))
    return TunedCfdl(**values, iterations=iterations, cost=float(found.fun),
                     evaluations=cost.evaluations)  # fmt: skip
