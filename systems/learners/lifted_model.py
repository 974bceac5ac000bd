"""Identification and the lifted error model of the admittance loop, from trial data only.

The learners that use a model (the feed-forward ILC and our SG-ILC) know the admittance structure
(systems/admittance.py) but not the plant: they identify the robot's position-loop lag and the
environment's local stiffness from the logged episode, then linearise the loop around it.

Loop along one axis, per control tick (Δt), with the robot modelled as a first-order servo
y(t+Δt) = a y(t) + (1-a) command(t+Δt) and the environment as f ≈ f0 - k_env x (reaction sign):

    δ(t)       = -u1 e_v - (u2 + u3 k_env) e_x + a_ff        (+ terms that do not depend on e)
    e_v(t+Δt)  = e_v + (1-a) δ Δt                            + a Δv_r
    e_x(t+Δt)  = e_x + (1-a)(e_v Δt + δ Δt²)                 + a Δx_r

so the error state w = [e_v, e_x] obeys w(t+Δt) = M(t) w(t) + g a_ff(t) + d(t). Frozen at one step,
with K = Δt²(u2 + u3 k_env) and B = Δt u1 and the state scaled to [Δt e_v, e_x],

    M = [[1 - (1-a)B, -(1-a)K], [(1-a)(1-B), 1 - (1-a)K]],

which is stable only inside a bounded (K, B) region: the lagged loop puts a ceiling on the gains.
"""

from __future__ import annotations

import numpy as np

from systems.learners.base import Episode


def identify_lag(episode: Episode) -> float:
    """Least-squares a of y(t+Δt) = a y(t) + (1-a) command(t+Δt) over both v and x.

    Rearranged: y(t+Δt) - c(t+Δt) = a (y(t) - c(t+Δt)); returns a in [0, 0.999].
    """
    y_vx = episode.measured[:, [1, 0]]  # [x, v] to match command = [x_c, v_c]
    c = episode.command
    scale = np.maximum(np.std(y_vx, axis=0), 1e-12)
    lhs = ((y_vx[1:] - c[1:]) / scale).ravel()
    rhs = ((y_vx[:-1] - c[1:]) / scale).ravel()
    denominator = float(rhs @ rhs)
    if denominator <= 0.0 or not np.isfinite(denominator):
        return 0.0
    return float(np.clip((rhs @ lhs) / denominator, 0.0, 0.999))


def identify_stiffness(episode: Episode, n_bins: int = 24) -> np.ndarray:
    """Local environment stiffness k_env(t_i) = -df/dx along the trajectory, (n + 1,).

    Bins the measured (x, f) pairs by x, averages f per bin (which averages the noise out), and
    differentiates the binned profile; outside the visited range the slope is held.
    """
    x = episode.measured[:, 1]
    f = episode.measured[:, 2]
    lo, hi = float(np.min(x)), float(np.max(x))
    if not hi > lo:
        return np.zeros_like(x)
    edges = np.linspace(lo, hi, n_bins + 1)
    which = np.clip(np.digitize(x, edges) - 1, 0, n_bins - 1)
    counts = np.bincount(which, minlength=n_bins)
    sums = np.bincount(which, weights=f, minlength=n_bins)
    used = counts > 0
    centres = np.bincount(which, weights=x, minlength=n_bins)[used] / counts[used]
    means = sums[used] / counts[used]
    if len(centres) < 2:
        return np.zeros_like(x)
    slope = -np.gradient(means, centres)
    return np.interp(x, centres, slope)


def loop_matrices(
    u: np.ndarray, k_env: np.ndarray, a: float, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """Per-step M(t) (n, 2, 2) and the feed-forward input vector g (2,) of the error model."""
    lag = 1.0 - a
    u1 = u[:, 0]
    stiffness = u[:, 1] + u[:, 2] * k_env[: len(u)]
    m = np.empty((len(u), 2, 2))
    m[:, 0, 0] = 1.0 - lag * dt * u1
    m[:, 0, 1] = -lag * dt * stiffness
    m[:, 1, 0] = lag * dt * (1.0 - dt * u1)
    m[:, 1, 1] = 1.0 - lag * dt * dt * stiffness
    return m, np.array([lag * dt, lag * dt * dt])


def lifted_response(m: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Lifted map from a_ff(t_0..t_{n-1}) to [e_v, e_x](t_1..t_n): (n, 2, n), lower triangular.

    Column j is the response to a unit feed-forward at step j; it is built for all columns at
    once by propagating an (2, n) block through the n steps.
    """
    n = len(m)
    response = np.zeros((n, 2, n))
    block = np.zeros((2, n))
    for i in range(n):
        block = m[i] @ block
        block[:, i] += g
        response[i] = block
    return response


def norm_optimal_step(
    gains: np.ndarray, error: np.ndarray, weight: np.ndarray, regularisation: float
) -> np.ndarray:
    """Δa minimising ‖e + G Δa‖²_W + ρ ‖Δa‖², with ρ relative to the mean diagonal of GᵀWG.

    gains: (m, n) lifted map; error: (m,) current error; weight: (m,) diagonal of W.
    """
    gw = gains.T * weight
    hessian = gw @ gains
    rho = regularisation * float(np.trace(hessian)) / max(len(hessian), 1)
    hessian[np.diag_indices_from(hessian)] += max(rho, 1e-300)
    return -np.linalg.solve(hessian, gw @ error)


def spectral_radius(k_gain: np.ndarray | float, b_gain: np.ndarray | float, a: float) -> np.ndarray:
    """Spectral radius of the frozen loop M(K, B, a); vectorised over K and B."""
    lag = 1.0 - a
    k_gain = np.asarray(k_gain, dtype=float)
    b_gain = np.asarray(b_gain, dtype=float)
    m00, m01 = 1.0 - lag * b_gain, -lag * k_gain
    m10, m11 = lag * (1.0 - b_gain), 1.0 - lag * k_gain
    trace = m00 + m11
    det = m00 * m11 - m01 * m10
    root = np.sqrt((trace * trace - 4.0 * det).astype(complex))
    return np.maximum(np.abs(0.5 * (trace + root)), np.abs(0.5 * (trace - root)))


def stability_ceiling(b_gain: float, a: float, k_max: float = 1e3) -> float:
    """Largest K (at damping B) for which the frozen lagged loop is stable, by bisection."""
    if spectral_radius(1e-9, b_gain, a) >= 1.0:
        return 0.0
    lo, hi = 1e-9, k_max
    if spectral_radius(hi, b_gain, a) < 1.0:
        return hi
    for _ in range(80):
        mid = np.sqrt(lo * hi)
        if spectral_radius(mid, b_gain, a) < 1.0:
            lo = mid
        else:
            hi = mid
    return float(lo)


def robust_gains(
    a_estimate: float, dt: float, lag_uncertainty: float
) -> tuple[float, float, float]:
    """The (K, B) whose worst spectral radius over the lag's uncertainty range is smallest.

    The lag's time constant τ̂ = -Δt/ln(â) is taken as known only within ×(1 ± lag_uncertainty);
    the design minimises the largest spectral radius over that range (checked at its ends and
    middle), which keeps a margin to the ceiling automatically. Returns (K, B, worst radius).
    """
    lags = lag_range(a_estimate, dt, lag_uncertainty)
    k_grid, b_grid = np.meshgrid(np.geomspace(1e-3, 8.0, 240), np.linspace(0.0, 1.5, 151))
    worst = np.max([spectral_radius(k_grid, b_grid, lag) for lag in lags], axis=0)
    best = np.unravel_index(np.argmin(worst), worst.shape)
    return float(k_grid[best]), float(b_grid[best]), float(worst[best])


def damping_for(k_gain: float, lags: list[float]) -> tuple[float, float]:
    """The B that minimises the worst spectral radius at gain K over the given lags."""
    b_grid = np.linspace(0.0, 1.5, 301)
    worst = np.max([spectral_radius(k_gain, b_grid, lag) for lag in lags], axis=0)
    best = int(np.argmin(worst))
    return float(b_grid[best]), float(worst[best])


def lag_range(a_estimate: float, dt: float, lag_uncertainty: float) -> list[float]:
    """The lag factors at τ̂ × (1 - q), τ̂, τ̂ × (1 + q): the range the designs must tolerate."""
    tau = -dt / np.log(a_estimate) if a_estimate > 1e-9 else 0.0
    return [
        float(np.exp(-dt / (tau * s))) if tau > 0 else 0.0
        for s in (1.0 - lag_uncertainty, 1.0, 1.0 + lag_uncertainty)
    ]


def channel_scales(reference: np.ndarray) -> np.ndarray:
    """Per-channel normalisation [v, x, f] from the reference's RMS (never zero)."""
    rms = np.sqrt(np.mean(reference**2, axis=0))
    return np.where(rms > 0.0, rms, 1.0)


def error_scales(episode: Episode) -> np.ndarray:
    """Per-channel RMS error [v, x, f] of a trial (t >= Δt), never zero.

    The learners normalise by their first trial's errors, i.e. by the starting controller's: the
    cost is then the sum of squared relative errors, the quantity the paper's table compares.
    """
    rms = np.sqrt(np.mean(episode.error[1:] ** 2, axis=0))
    return np.where(rms > 0.0, rms, 1.0)


def trial_cost(episode: Episode, scales: np.ndarray) -> float:
    """Squared position and force error of a trial (t >= Δt), normalised by `scales`."""
    e = episode.error[1:]
    return float(np.mean((e[:, 1] / scales[1]) ** 2) + np.mean((e[:, 2] / scales[2]) ** 2))


def feedforward_update(
    episode: Episode,
    feedforward: np.ndarray,
    lag: float,
    k_env: np.ndarray,
    gain: float,
    regularisation: float,
    scales: np.ndarray,
) -> np.ndarray:
    """One norm-optimal ILC step on the feed-forward acceleration, from the identified model.

    Minimises the normalised position and force errors of the next trial predicted by the
    linearised loop around this one: e_next ≈ e + G Δa, with e_f reacting as -k_env e_x.
    `gain` (0, 1] shortens the step against model error; `scales` normalise the channels.
    """
    m, g = loop_matrices(episode.parameters, k_env, lag, episode.dt)
    response_x = lifted_response(m, g)[:, 1, :]
    response_f = -k_env[1 : len(m) + 1, None] * response_x
    lifted = np.vstack([response_x / scales[1], response_f / scales[2]])
    error = np.concatenate([episode.error[1:, 1] / scales[1], episode.error[1:, 2] / scales[2]])
    step = norm_optimal_step(lifted, error, np.ones(len(error)), regularisation)
    return feedforward + gain * step


def adapted_step_gain(
    gain: float, cost: float, previous_cost: float, minimum: float, progress: float = 0.8
) -> float:
    """Halve the ILC step gain (down to `minimum`) once a step no longer cuts the cost by 20 %.

    Near convergence the error left is mostly the trial's noise; a full step would then replay
    last trial's noise into the feed-forward, so a smaller gain averages it over trials instead.
    """
    if previous_cost < float("inf") and cost > progress * previous_cost:
        return max(0.5 * gain, minimum)
    return gain
