"""The best score any controller can reach on a reduced robot: the floor its environment and its
force sensor set under the paper's mean improvement vs Table I, whatever the control.

A reference is a demonstration, a position and a force recorded together. Where the robot's
environment differs from the demonstration's (a stiffness mismatch, a stiffness that changes
from trial to trial) no trajectory tracks both, and no controller removes the sensor's noise from
the measured force. Leaving the dynamics out altogether (any trajectory allowed, so this is an
upper bound), each step's error lies between tracking the position exactly (the force then off
by F(x_ref) − f_ref) and tracking the force exactly (the position then off by the depth that
force needs, the environment linearised about the reference); the best point per step for the
paper's score is a small convex problem (`best_trade_off`). Per task and trial the bound is
1 − (its minimum) / 2 with the signals weighted by Table I's RMSE, as the paper's metric weighs
them; the mean over the tasks bounds the paper's mean improvement vs Table I in that trial. In a
trial whose bound is under the paper's level (`PAPER_VS_ADMITTANCE`) no controller reaches it.

It bounds the expected score: the noise is taken by its RMS, so one trial's force error can come
out under the bound's by the chance correlation of that trial's noise with the error, the more
so the fewer samples a trial has; over trials it averages out.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.optimize import minimize

from station.iteration_runner import IterationRunner
from station.reduced_station import build_reduced_station
from station.tasks import Task
from systems.reduced_plant import environment_force, noise_samples, trial_stiffness_factor

#: Table I's RMSE (the metric's weights) is its mean over this many trials (they differ by noise).
TABLE_I_TRIALS = 3
#: The trials within which a robustness run asks for the paper's level.
LEVEL_TRIALS = 5
#: The step of the central difference that linearises the environment about the reference.
SLOPE_STEP = 1e-7


def best_trade_off(
    depth_error: np.ndarray,
    force_error: np.ndarray,
    noise_std: float,
    weight_position: float,
    weight_force: float,
) -> float:
    """min over α ∈ [0, 1]^n of weight_position · rms(α · depth_error) + weight_force ·
    sqrt(mean((1 − α)² · force_error²) + noise_std²): α = 0 tracks the position (the force then
    off by force_error), α = 1 the force (the position then off by depth_error), per step.
    Convex in α, so the local minimum found is the global one."""
    dx2, df2 = np.asarray(depth_error) ** 2, np.asarray(force_error) ** 2
    n = len(dx2)

    def cost(alpha: np.ndarray) -> tuple[float, np.ndarray]:
        position = np.sqrt(max(float(np.mean(alpha**2 * dx2)), 1e-300))
        force = np.sqrt(float(np.mean((1.0 - alpha) ** 2 * df2)) + noise_std**2)
        gradient = weight_position * alpha * dx2 / (n * position) - weight_force * (
            1.0 - alpha
        ) * df2 / (n * max(force, 1e-300))
        return weight_position * position + weight_force * force, gradient

    ends = [cost(np.full(n, end))[0] for end in (0.0, 1.0)]
    found = minimize(cost, np.full(n, 0.5), jac=True, bounds=[(0.0, 1.0)] * n, method="L-BFGS-B")
    return float(min(found.fun, *ends))


def trade_off_errors(task: Task, dt: float, trial: int) -> tuple[np.ndarray, np.ndarray, float]:
    """(depth_error, force_error, noise_rms) of one trial along the reference, t > 0 as the RMSE
    counts it: the force error when the position is tracked exactly, the depth error when the
    force is (zero where the environment has no slope: free space), and the RMS of the noise
    drawn for that trial (a controller cannot see a sample before it is measured, so none
    cancels it)."""
    config = task.plant_config(dt)
    n = task.n_steps(dt)
    reference = task.reference(dt)[1:]
    x_ref, f_ref = reference[:, 1], reference[:, 2]
    factor = trial_stiffness_factor(config, trial)

    def force(x: np.ndarray) -> np.ndarray:
        return np.array([environment_force(float(v), config, factor) for v in x])

    force_error = force(x_ref) - f_ref
    slope = (force(x_ref + SLOPE_STEP) - force(x_ref - SLOPE_STEP)) / (2.0 * SLOPE_STEP)
    sloped = np.abs(slope) > 1e-9
    depth_error = np.where(sloped, -force_error / np.where(sloped, slope, 1.0), 0.0)
    noise = noise_samples(config, trial, n + 1)[1:]
    return depth_error, force_error, float(np.sqrt(np.mean(noise**2)))


def table_i_rmse(task: Task, dt: float) -> dict[str, float]:
    """Table I's RMSE per signal on this robot: the mean over TABLE_I_TRIALS trials."""
    result = IterationRunner(build_reduced_station(task, "admittance", dt)).run(TABLE_I_TRIALS)
    return {signal: float(np.mean(values)) for signal, values in result.rmse.items()}


def trial_bound(task: Task, dt: float, table_i: dict[str, float], trial: int) -> float:
    """The best improvement vs Table I (mean over {position, force}) any controller reaches in
    this trial (its environment and its noise) of this task on this robot."""
    weights = 1.0 / table_i["position"], 1.0 / table_i["force"]
    return 1.0 - best_trade_off(*trade_off_errors(task, dt, trial), *weights) / 2.0


def robot_bounds(tasks: Sequence[Task], dt: float, trials: int) -> np.ndarray:
    """(trials, tasks): `trial_bound` of each of the first `trials` trials of each task on one
    robot, with Table I run for its weights. Trials differ by their noise and, on a robot whose
    stiffness changes from trial to trial, by their environment: the paper's level is within
    reach in a trial only where that trial's mean over the tasks reaches it."""
    weights = [table_i_rmse(task, dt) for task in tasks]
    return np.array(
        [[trial_bound(task, dt, table_i, k) for task, table_i in zip(tasks, weights, strict=True)]
         for k in range(trials)]
    )  # fmt: skip


def level_bound(tasks: Sequence[Task], dt: float, trials: int = LEVEL_TRIALS) -> float:
    """The best of the first `trials` trials' bounds on the paper's mean improvement vs Table I
    (the mean over `tasks`, one robot's): the paper's level is within reach of some controller
    in those trials only if this reaches it."""
    return float(robot_bounds(tasks, dt, trials).mean(axis=1).max())
