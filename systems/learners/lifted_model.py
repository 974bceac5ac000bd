"""The lifted error model of the admittance loop, its stability, and the designs built on it.

On the servo and the environment identified from the trials (servo_identification.py), closing
the admittance law (systems/admittance.py) gives, for perturbations of one trial, a linear
time-varying loop on the state ξ = [x, x⁻, v, v⁻, x_c, v_c, x_c⁻, v_c⁻] (⁻: one tick earlier):

    δ    = (b/m) Δv + (k/m + (1/m) k_env) Δx + a_ff          (Δe_x = -Δx, Δe_f = +k_env Δx)
    Δv_c = Δv - δ Δt,  Δx_c = Δx + Δv Δt - δ Δt²             (the law, re-initialised each tick)
    Δx', Δv' = servo model of (ξ, Δx_c, Δv_c)

Lifted over the episode it maps the feed-forward schedule to the next trial's errors (the
norm-optimal ILC step). Frozen at one step, with K = Δt²(k/m + k_env/m) and B = Δt b/m, its
spectral radius tells where the loop is stable: a lagging servo puts a ceiling on the gains
(for the first-order lag, K < 4/(1 - a²) at B = 0).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from systems.filters import zero_phase_lowpass
from systems.learners.base import Episode
from systems.learners.servo_identification import STATE_SIZE, ServoModel, force_bins


def _step(
    xi: np.ndarray,
    feedforward: np.ndarray,
    u: np.ndarray,
    k_env: float,
    model: ServoModel,
    stiffness: float | None,
) -> np.ndarray:
    """One tick of the linearised closed loop on perturbation states xi (STATE_SIZE, m).

    `stiffness`, if given, replaces u2 + u3 k_env (the frozen-gain analysis uses K/Δt² directly).
    """
    dt = model.dt
    x, x_prev, v, v_prev, x_c, v_c, x_c_old, v_c_old = xi
    total = u[1] + u[2] * k_env if stiffness is None else stiffness
    delta = u[0] * v + total * x + feedforward
    v_c_next = v - delta * dt
    x_c_next = x + v_c_next * dt
    regressors = np.stack([x, x_prev, v, v_prev, x_c_next, x_c, v_c_next, v_c, x_c_old, v_c_old])
    return np.stack(
        [model.theta_x @ regressors, x, model.theta_v @ regressors, v, x_c_next, v_c_next, x_c, v_c]
    )


def lifted_position_response(
    u: np.ndarray, k_env: np.ndarray, model: ServoModel, dt: float
) -> np.ndarray:
    """Lifted map from a_ff(t_0..t_{n-1}) to Δx(t_1..t_n): (n, n), lower triangular.

    Column j is the response to a unit feed-forward at step j; all columns are propagated at
    once as a (STATE_SIZE, n) block through the n steps.
    """
    n = len(u)
    response = np.zeros((n, n))
    block = np.zeros((STATE_SIZE, n))
    impulse = np.eye(n)
    for i in range(n):
        block = _step(block, impulse[i], u[i], float(k_env[i]), model, None)
        response[i] = block[0]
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


def frozen_matrices(model: ServoModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """M(K, B) = M0 + K·MK + B·MB of the loop frozen at constant gains (it is affine in them)."""
    dt = model.dt
    identity = np.eye(STATE_SIZE)
    none = np.zeros(STATE_SIZE)

    def matrix(k_gain: float, b_gain: float) -> np.ndarray:
        return _step(identity, none, np.array([b_gain / dt, 0.0, 0.0]), 0.0, model, k_gain / dt**2)

    m0 = matrix(0.0, 0.0)
    return m0, matrix(1.0, 0.0) - m0, matrix(0.0, 1.0) - m0


#: Matrices per eigenvalue call (spectral_radius): small enough that no call holds the GIL for
#: long (see there).
EIGVALS_CHUNK = 256


def _radii(
    matrices: tuple[np.ndarray, np.ndarray, np.ndarray], k_gain: np.ndarray, b_gain: np.ndarray
) -> np.ndarray:
    """Spectral radius of M0 + K·MK + B·MB for each (K, B) of two arrays of one shape.

    The eigenvalues are taken EIGVALS_CHUNK matrices at a time: one call holds the GIL for its
    whole stack, and on the robot a learner's update runs beside the thread that feeds the
    controller's watchdog (station/hardware/connection.py), which must get its turn within a
    fraction of the watchdog's period."""
    m0, mk, mb = matrices
    stack = (m0 + k_gain[..., None, None] * mk + b_gain[..., None, None] * mb).reshape(
        -1, STATE_SIZE, STATE_SIZE
    )
    if not len(stack):
        return np.zeros(k_gain.shape)
    radius = np.concatenate(
        [np.max(np.abs(np.linalg.eigvals(stack[i : i + EIGVALS_CHUNK])), axis=-1)
         for i in range(0, len(stack), EIGVALS_CHUNK)]
    )  # fmt: skip
    return radius.reshape(k_gain.shape)


def spectral_radius(
    k_gain: np.ndarray | float, b_gain: np.ndarray | float, model: ServoModel
) -> np.ndarray:
    """Spectral radius of the frozen loop at gains (K, B); vectorised over K and B."""
    k_gain, b_gain = np.broadcast_arrays(np.asarray(k_gain, float), np.asarray(b_gain, float))
    return _radii(frozen_matrices(model), k_gain, b_gain)


def stability_ceilings(
    b_gain: float, models: Sequence[ServoModel], k_max: float = 1e3
) -> np.ndarray:
    """Largest K (at damping B) for which each model's frozen loop is stable (0 if none is,
    k_max if all up to it are), by a bisection run on all the models at once."""
    if not models:
        return np.zeros(0)
    frozen = [frozen_matrices(m) for m in models]
    matrices = tuple(np.array([f[i] for f in frozen]) for i in range(3))
    b = np.full(len(models), b_gain)

    def stable(k_gain: np.ndarray) -> np.ndarray:
        return _radii(matrices, k_gain, b) < 1.0

    lo, hi = np.full(len(models), 1e-9), np.full(len(models), k_max)
    for _ in range(80):
        mid = np.sqrt(lo * hi)
        below = stable(mid)
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    ceiling = np.where(stable(np.full(len(models), k_max)), k_max, lo)
    return np.where(stable(np.full(len(models), 1e-9)), ceiling, 0.0)


def stability_ceiling(b_gain: float, model: ServoModel, k_max: float = 1e3) -> float:
    """Largest K (at damping B) for which the frozen loop is stable, by bisection."""
    return float(stability_ceilings(b_gain, [model], k_max)[0])


def least_stable(
    servo: ServoModel, plausible: Sequence[ServoModel], count: int | None = None
) -> list[ServoModel]:
    """The identified servo, then the other plausible ones in ascending order of their
    stability ceilings (at B = 0), the first `count` of them (all if None). The least stable
    ones bound a design: a few of them stand for the set at a cost that does not grow with it
    (which on a real arm can hold a hundred), and the whole set in this order lets
    `robust_mask` rule out most candidates on its first models. Never the best-scoring ones
    alone: those are the identified servo's neighbours, and keeping only them makes a design as
    bold as if the trials had pinned the servo down."""
    others = [s for s in plausible if s is not servo]
    order = np.argsort(stability_ceilings(0.0, others), kind="stable")
    return [servo, *(others[i] for i in order[:count])]


#: A design is robust when the loop stays this far inside the unit circle at ×gain_margin the gain.
ROBUST_RADIUS = 0.98


def robust_mask(
    k_gain: np.ndarray, b_gain: np.ndarray, models: Sequence[ServoModel], gain_margin: float
) -> np.ndarray:
    """Whether each (K, B) keeps the loop within ROBUST_RADIUS for every model at ×gain_margin
    K; a candidate one model rules out is not tried on the next."""
    k_flat, b_flat = np.ravel(k_gain), np.ravel(b_gain)
    left = _robust_indices([frozen_matrices(m) for m in models], k_flat, b_flat, gain_margin)
    mask = np.zeros(k_flat.size, bool)
    mask[left] = True
    return mask.reshape(np.shape(k_gain))


def _robust_indices(
    matrices: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
    k_flat: np.ndarray,
    b_flat: np.ndarray,
    gain_margin: float,
) -> np.ndarray:
    """The indices, ascending, of the candidates `robust_mask` keeps."""
    left = np.arange(k_flat.size)
    for m in matrices:
        left = left[_radii(m, gain_margin * k_flat[left], b_flat[left]) <= ROBUST_RADIUS]
    return left


def _design(
    k_gain: np.ndarray, b_gain: np.ndarray, models: Sequence[ServoModel], gain_margin: float
) -> tuple[float, float, float]:
    """Among candidate (K, B), the fastest nominal loop that stays stable (radius <= 0.98)
    with its stiffness K off by ×gain_margin (model error, a stiffer switch than identified).

    With several servo models (a prior's range) both hold for the worst of them: the radius is
    the largest over the models, nominal and at ×gain_margin.

    The search is exact but skips what cannot change its answer (`robust_mask`), and a nominal
    radius is computed only for candidates that are robust and could still beat the best one
    found so far (the radius over the models only grows as models are added).
    """
    matrices = [frozen_matrices(m) for m in models]
    k_flat, b_flat = k_gain.ravel(), b_gain.ravel()
    robust = _robust_indices(matrices, k_flat, b_flat, gain_margin)
    if not len(robust):
        return 0.0, 0.0, float(np.min(np.max(
            [_radii(m, k_flat, b_flat) for m in matrices], axis=0)))  # fmt: skip
    nominal = _radii(matrices[0], k_flat[robust], b_flat[robust])
    if len(matrices) > 1:
        # An upper bound of the best cost: the full radius at the candidates best for one model.
        order = np.argsort(nominal, kind="stable")[:8]
        bound = np.max([_radii(m, k_flat[robust[order]], b_flat[robust[order]])
                        for m in matrices], axis=0).min()  # fmt: skip
        for m in matrices[1:]:
            keep = nominal <= bound
            robust, nominal = robust[keep], nominal[keep]
            nominal = np.maximum(nominal, _radii(m, k_flat[robust], b_flat[robust]))
    best = robust[np.argmin(nominal)]  # the first of equals in the grid's order, as argmin
    return float(k_flat[best]), float(b_flat[best]), float(nominal.min())


def _models(model: ServoModel | Sequence[ServoModel]) -> Sequence[ServoModel]:
    return [model] if isinstance(model, ServoModel) else model


def robust_gains(
    model: ServoModel | Sequence[ServoModel], gain_margin: float
) -> tuple[float, float, float]:
    """The margin-safe (K, B) with the fastest nominal loop; returns (K, B, nominal radius).

    The margin keeps K at about 1/gain_margin of the identified ceiling or less. Given a set of
    servos (a prior), the design is the min-max one: margin-safe for every one of them, with the
    fastest loop for the slowest-decaying of them.
    """
    k_grid, b_grid = np.meshgrid(np.geomspace(1e-3, 8.0, 160), np.linspace(0.0, 1.5, 91))
    return _design(k_grid, b_grid, _models(model), gain_margin)


def damping_for(
    k_gain: float,
    model: ServoModel | Sequence[ServoModel],
    gain_margin: float,
    at_least: float = 0.0,
) -> float:
    """The margin-safe B with the fastest nominal loop at a given K (0 if none is safe), raised
    to `at_least` where that B is margin-safe at K too.

    The fastest-decaying B is an optimum of the nominal servo, sharp in its lag; a floor lets a
    caller keep a damping chosen for a wider range of servos when less would only buy decay.
    """
    b_grid = np.linspace(0.0, 1.5, 151)
    models = _models(model)
    b_gain = _design(np.full_like(b_grid, k_gain), b_grid, models, gain_margin)[1]
    if (
        b_gain < at_least
        and robust_mask(np.array([k_gain]), np.array([at_least]), models, gain_margin)[0]
    ):
        return at_least
    return b_gain


def channel_scales(reference: np.ndarray) -> np.ndarray:
    """Per-channel normalisation [v, x, f] from the reference's RMS (never zero)."""
    rms = np.sqrt(np.mean(reference**2, axis=0))
    return np.where(rms > 0.0, rms, 1.0)


def noise_spread(episode: Episode) -> np.ndarray:
    """Per channel [v, x, f], the relative standard deviation of a trial's RMSE that white
    measurement noise alone gives, so that a repeat of the same schedule differs by about this.

    The noise σ is estimated robustly from the measured signal's second differences (6σ² for
    white noise; the median ignores the few ticks where contact bends the signal). For an error
    e = d + n with mean square ms over N ticks, var(mean e²) = (2σ⁴ + 4σ² mean d²) / N, and the
    RMSE's relative spread is half the mean square's.
    """
    sigma = noise_sigma(episode.measured)
    mean_square = np.mean(episode.error[1:] ** 2, axis=0)
    signal = np.maximum(mean_square - sigma**2, 0.0)
    variance = (2.0 * sigma**4 + 4.0 * sigma**2 * signal) / (len(episode.measured) - 1)
    safe = np.where(mean_square > 0.0, mean_square, 1.0)
    return np.where(mean_square > 0.0, 0.5 * np.sqrt(variance) / safe, 0.0)


def noise_sigma(signal: np.ndarray) -> np.ndarray:
    """Per column of a trial's samples ((n + 1, k), [v, x, f]), the white noise σ that their
    second differences give from t_1 on (`noise_spread`): robust to the few ticks where contact
    bends the signal, but a signal that bends between most samples (a coarse period) passes
    its own curvature off as noise."""
    second = np.diff(signal[1:], n=2, axis=0)
    return 1.4826 * np.median(np.abs(second), axis=0) / np.sqrt(6.0)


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


def position_cost(episode: Episode, scales: np.ndarray) -> float:
    """The position part of `trial_cost`."""
    return float(np.mean((episode.error[1:, 1] / scales[1]) ** 2))


def predict_trial(
    episode: Episode, parameters: np.ndarray, model: ServoModel, k_env: np.ndarray
) -> np.ndarray:
    """The measured [v, x, f] (t_1..t_n, (..., n, 3)) that `model` predicts for `episode` re-run
    with other schedules' `parameters` ((..., n, 3), its feed-forward kept): the closed-loop
    replay of `identify_servo`, under one identified servo, with the force corrected from the
    measured one by the local stiffness k_env(t) for the predicted position."""
    dt = episode.dt
    r, y, ff = episode.reference, episode.measured, episode.feedforward
    batch = parameters.shape[:-2]
    x, v = np.full(batch, y[0, 1]), np.full(batch, y[0, 0])
    x_prev, v_prev = x, v
    x_c_old, v_c_old = np.full(batch, episode.command[0, 0]), np.full(batch, episode.command[0, 1])
    x_c_older, v_c_older = x_c_old, v_c_old
    out = np.empty((*batch, parameters.shape[-2], 3))
    for i in range(parameters.shape[-2]):
        u = parameters[..., i, :]
        f = y[i, 2] - k_env[i] * (x - y[i, 1])
        e_v, e_x, e_f = r[i, 0] - v, r[i, 1] - x, r[i, 2] - f
        delta = -u[..., 0] * e_v - u[..., 1] * e_x + u[..., 2] * e_f + ff[i]
        s_v = e_v + delta * dt
        x_c, v_c = r[i + 1, 1] - (e_x + s_v * dt), r[i + 1, 0] - s_v
        regressors = np.stack([x, x_prev, v, v_prev, x_c, x_c_old, v_c, v_c_old, x_c_older,
                               v_c_older], axis=-1)  # fmt: skip
        x_next, v_next = regressors @ model.theta_x, regressors @ model.theta_v
        x_c_older, v_c_older = x_c_old, v_c_old
        x_prev, v_prev, x, v, x_c_old, v_c_old = x, v, x_next, v_next, x_c, v_c
        out[..., i, 0], out[..., i, 1] = v, x
        out[..., i, 2] = y[i + 1, 2] - k_env[i + 1] * (x - y[i + 1, 1])
    return out


#: How far past the positions the trials and the reference have visited (a fraction of the
#: reference's stroke) a predicted trial may go: beyond them the environment is unknown (the
#: binned k_env only holds its last slope, and a switch's end stop is far stiffer).
EXTRAPOLATION_TOLERANCE = 0.005


def known_range(
    trials: Sequence[Episode], tolerance: float = EXTRAPOLATION_TOLERANCE
) -> tuple[float, float]:
    """The positions the trials and their reference have visited, widened by `tolerance` of the
    reference's stroke."""
    reference = trials[0].reference[:, 1]
    x = np.concatenate([reference, *(e.measured[:, 1] for e in trials)])
    slack = tolerance * float(np.ptp(reference))
    return float(np.min(x)) - slack, float(np.max(x)) + slack


def stays_within(x: np.ndarray, within: tuple[float, float]) -> np.ndarray:
    """Per predicted trial ((..., n) positions): whether all of it lies in `within`."""
    return (np.min(x, axis=-1) >= within[0]) & (np.max(x, axis=-1) <= within[1])


#: How far past the positions a trial visited (a fraction of their span) its force map is
#: extended along its end slopes (`mapped_rmse`): a design near the running gain presses a
#: little deeper; further out a switch's next feature (a detent, an end stop) is unknown.
MAP_EXTENSION = 0.05


def _extended(
    centres: np.ndarray, means: np.ndarray, x: np.ndarray, low: float, high: float
) -> np.ndarray:
    """The binned map at x (held at its end values past its end centres), continued past the
    visited positions [low, high] along its end slopes."""
    f = np.interp(x, centres, means)
    if len(centres) < 2:
        return f
    slope_low = (means[1] - means[0]) / (centres[1] - centres[0])
    slope_high = (means[-1] - means[-2]) / (centres[-1] - centres[-2])
    return f + slope_low * np.minimum(x - low, 0.0) + slope_high * np.maximum(x - high, 0.0)


def mapped_rmse(
    episode: Episode, parameters: np.ndarray, model: ServoModel, k_env: np.ndarray
) -> np.ndarray:
    """[x, f] RMSE ((..., 2)) of `episode` re-run with other schedules' `parameters`
    ((..., n, 3)); nan where the predicted positions leave the ones `episode` visited by more
    than MAP_EXTENSION of their span.

    The positions as `predict_trial` re-simulates them; the force from the trial's own
    force-position map (its binned mean force, `force_bins`, continued along its end slopes
    just past the visited positions), moved from the measured force by the map's change
    between the measured and the predicted position. Unlike the local slope of
    `predict_trial`'s force, the map holds over a whole stroke the trial covered (a stiffer
    loop's deeper or earlier press of the same spring); far beyond it nothing is known, so
    nothing is predicted there.
    """
    y, r = episode.measured, episode.reference
    with np.errstate(over="ignore", invalid="ignore"):
        x = predict_trial(episode, parameters, model, k_env)[..., 1]
        low, high = float(np.min(y[:, 1])), float(np.max(y[:, 1]))
        slack = MAP_EXTENSION * (high - low)
        known = stays_within(x, (low - slack, high + slack))
        centres, means = force_bins(y[:, 1], y[:, 2])
        moved = _extended(centres, means, x, low, high) - np.interp(y[1:, 1], centres, means)
        f = y[1:, 2] + moved
        rmse = np.stack(
            [np.sqrt(np.mean((r[1:, 1] - x) ** 2, axis=-1)),
             np.sqrt(np.mean((r[1:, 2] - f) ** 2, axis=-1))], axis=-1
        )  # fmt: skip
    return np.where(known[..., None], rmse, np.nan)


def predicted_cost(
    episode: Episode,
    parameters: np.ndarray,
    model: ServoModel,
    k_env: np.ndarray,
    scales: np.ndarray,
    within: tuple[float, float] | None = None,
) -> np.ndarray | float:
    """`trial_cost` of the trial(s) `predict_trial` predicts, one per schedule in `parameters`
    ((n, 3) gives a float); inf where the prediction blows up, or leaves the positions `within`
    (`known_range`), where it cannot be trusted."""
    with np.errstate(over="ignore", invalid="ignore"):
        predicted = predict_trial(episode, parameters, model, k_env)
        e = episode.reference[1:] - predicted
        cost = np.mean((e[..., 1] / scales[1]) ** 2, axis=-1)
        cost = cost + np.mean((e[..., 2] / scales[2]) ** 2, axis=-1)
    if within is not None:
        cost = np.where(stays_within(predicted[..., 1], within), cost, np.inf)
    cost = np.where(np.isfinite(cost), cost, np.inf)
    return float(cost) if cost.ndim == 0 else cost


#: The share of a trial's position error a model must reproduce before a feed-forward step is
#: designed on it (`explained_share`): a step is the lifted model's inverse of that error.
EXPLAINED_SHARE = 0.75


def explained_share(episode: Episode, model: ServoModel, k_env: np.ndarray) -> float:
    """How much of the trial's position error (its mean square) `model` reproduces when the
    trial is re-simulated under it (`predict_trial`, the trial's own schedule): 1 minus the mean
    square of the measured positions' difference from the replayed ones over the mean square of
    the trial's position error (1: all of it; 0 or less: none)."""
    with np.errstate(over="ignore", invalid="ignore"):
        replayed = predict_trial(episode, episode.parameters, model, k_env)[:, 1]
        residual = float(np.mean((episode.measured[1:, 1] - replayed) ** 2))
    error = float(np.mean(episode.error[1:, 1] ** 2))
    if not np.isfinite(residual):
        return -np.inf
    return 1.0 - residual / error if error > 0.0 else 1.0


def q_filter(signal: np.ndarray, dt: float, cutoff_hz: float | None) -> np.ndarray:
    """The ILC's Q-filter: a zero-phase low-pass (2nd-order Butterworth, filtfilt) of a schedule.

    Above the cutoff the lifted model (a first-order servo, a binned k_env) no longer describes
    the plant — contact onsets, the arm's own modes, the sensor's filter — and a model-based step
    there replays the last trial's transients and noise; Q removes that band from the learned
    input, which keeps the iteration robust (a standard Q-filtered ILC). None: no filter.
    """
    if cutoff_hz is None or not 0.0 < cutoff_hz * 2.0 * dt < 1.0 or len(signal) < 16:
        return signal
    return zero_phase_lowpass(signal, dt, cutoff_hz)


def _lifted_step(
    episode: Episode,
    model: ServoModel,
    k_env: np.ndarray,
    regularisation: float,
    scales: np.ndarray,
    force_weight: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The norm-optimal step Δa (n,) of `feedforward_update` and the lifted map (n, n) from a
    feed-forward change to the next trial's Δx."""
    n = len(episode.parameters)
    response = lifted_position_response(episode.parameters, k_env, model, episode.dt)
    lifted = np.vstack([-response / scales[1], k_env[1 : n + 1, None] * response / scales[2]])
    error = np.concatenate([episode.error[1:, 1] / scales[1], episode.error[1:, 2] / scales[2]])
    weight = np.concatenate([np.ones(n), np.full(n, force_weight)])
    return norm_optimal_step(lifted, error, weight, regularisation), response


def feedforward_update(
    episode: Episode,
    feedforward: np.ndarray,
    model: ServoModel,
    k_env: np.ndarray,
    gain: float,
    regularisation: float,
    scales: np.ndarray,
    cutoff_hz: float | None = None,
    force_weight: float = 1.0,
) -> np.ndarray:
    """One norm-optimal ILC step on the feed-forward acceleration, from the identified model.

    Minimises the normalised position and force errors of the next trial predicted by the
    linearised loop around this one: e_next ≈ e + G Δa, with e_x = -Δx and e_f = +k_env Δx.
    `gain` (0, 1] shortens the step against model error; `scales` normalise the channels;
    `cutoff_hz` is the Q-filter's corner (`q_filter`), applied to the updated schedule.
    """
    step, _ = _lifted_step(episode, model, k_env, regularisation, scales, force_weight)
    return q_filter(feedforward + gain * step, episode.dt, cutoff_hz)


def guarded_feedforward_update(
    episode: Episode,
    feedforward: np.ndarray,
    model: ServoModel,
    k_env: np.ndarray,
    gains: Sequence[float],
    limits: np.ndarray,
    regularisation: float,
    scales: np.ndarray,
    cutoff_hz: float | None = None,
    force_weight: float = 1.0,
    miss_per_change: np.ndarray | None = None,
) -> tuple[np.ndarray, float, np.ndarray, float] | None:
    """`feedforward_update` at the first of `gains` whose trial the linearised loop predicts to
    keep each channel's RMSE [x, f] under `limits`, with that gain, the model's predicted RMSE
    and the schedule's change (its RMS); None if none of them does.

    The prediction is the one the step is designed on (e_x - Δx, e_f + k_env Δx, Δx the lifted
    response to the filtered schedule's change), so a step is refused before it runs for what
    the model itself says it does to a channel it does not target; `miss_per_change` adds, per
    channel, that much RMSE per unit of the change's RMS (a model error in the response to a
    change grows with the change).
    """
    step, response = _lifted_step(episode, model, k_env, regularisation, scales, force_weight)
    n = len(step)
    for gain in gains:
        candidate = q_filter(feedforward + gain * step, episode.dt, cutoff_hz)
        moved = response @ (candidate - feedforward)
        predicted = np.stack(
            [episode.error[1:, 1] - moved, episode.error[1:, 2] + k_env[1 : n + 1] * moved]
        )
        rmse = np.sqrt(np.mean(predicted**2, axis=1))
        change = float(np.sqrt(np.mean((candidate - feedforward) ** 2)))
        margin = 0.0 if miss_per_change is None else miss_per_change * change
        if np.all(rmse + margin < limits):
            return candidate, gain, rmse, change
    return None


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
