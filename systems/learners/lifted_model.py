"""Identification and the lifted error model of the admittance loop, from trial data only.

The learners that use a model (the feed-forward ILC and our SG-ILC) know the admittance structure
(systems/admittance.py) but not the plant. From the logged trials they identify

- the robot's servo: how the measured [x, v] respond to the commanded [x_c, v_c] — a first-order
  lag with 0 or 1 tick of dead time, the velocity lagging its own command or being the rate of
  the position, and any velocity lead, chosen by re-simulating the whole closed-loop trial under
  each candidate (`identify_servo`; the reduced model's servo x' = a x + (1-a) x_c' is one of
  them, the station's PD servo with its command smoothing is another);
- the environment's local stiffness k_env(t) = -df/dx along the trajectory (`identify_stiffness`).

Closing the admittance law around them gives, for perturbations of one trial, a linear
time-varying loop on the state ξ = [x, x⁻, v, v⁻, x_c, v_c] (⁻: one tick earlier):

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
from dataclasses import dataclass

import numpy as np
from scipy.signal import butter, filtfilt

from systems.learners.base import Episode

#: The servo model is linear in these, in order: x(t), x(t-Δt), v(t), v(t-Δt), x_c(t+Δt), x_c(t),
#: v_c(t+Δt), v_c(t) -> x(t+Δt), v(t+Δt).
N_REGRESSORS = 8
STATE_SIZE = 6


@dataclass
class ServoModel:
    """Identified ARX response of the measured position and velocity to the commands."""

    theta_x: np.ndarray  # (8,) coefficients of x(t+Δt)
    theta_v: np.ndarray  # (8,) coefficients of v(t+Δt)
    dt: float
    dead_time_ticks: int = 0

    def equivalent_time_constant_s(self) -> float:
        """τ of the slowest pole of the servo with its command held, plus its dead time."""
        tx, tv = self.theta_x, self.theta_v
        free = np.array(
            [
                [tx[0], tx[1], tx[2], tx[3]],
                [1.0, 0.0, 0.0, 0.0],
                [tv[0], tv[1], tv[2], tv[3]],
                [0.0, 0.0, 1.0, 0.0],
            ]
        )
        pole = float(np.max(np.abs(np.linalg.eigvals(free))))
        lag = 0.0 if pole <= 1e-9 else float(-self.dt / np.log(min(pole, 1.0 - 1e-12)))
        return lag + self.dead_time_ticks * self.dt


def first_order_servo(a: float, dt: float) -> ServoModel:
    """The reduced model's servo, x' = a x + (1-a) x_c', v' = a v + (1-a) v_c', as a ServoModel."""
    theta_x = np.zeros(N_REGRESSORS)
    theta_v = np.zeros(N_REGRESSORS)
    theta_x[[0, 4]] = a, 1.0 - a
    theta_v[[2, 6]] = a, 1.0 - a
    return ServoModel(theta_x, theta_v, dt)


#: Lag factors tried: no lag, then time constants from 0.1 to 100 control periods (log-spaced,
#: so the resolution is relative to τ at every scale).
LAG_GRID = np.concatenate([[0.0], np.exp(-1.0 / np.geomspace(0.1, 100.0, 80))])
LAG = 0  # the velocity lags its own command
RATE = 1  # the velocity is a low-passed rate of the position


#: Velocity leads tried (s): a servo may aim at x_c + lead·v_c to make up for its own smoothing.
LEAD_GRID = (0.0, 0.025, 0.05, 0.1)


def _candidates() -> dict[str, np.ndarray]:
    """Every servo structure tried: lag a x dead time x velocity form (a_v = a, or a pure rate)
    x velocity lead."""
    rows = [
        (lag, d, f, av, lead)
        for lag in LAG_GRID
        for d in (0, 1)
        for f, av in ((LAG, lag), (RATE, 0.0), (RATE, lag))
        for lead in LEAD_GRID
    ]
    columns = np.array(rows).T
    return {
        "a": columns[0],
        "d": columns[1].astype(int),
        "form": columns[2].astype(int),
        "a_v": columns[3],
        "lead": columns[4],
    }


def _simulate_closed_loop(episode: Episode, k_env: np.ndarray, c: dict) -> np.ndarray:
    """Replays a trial through the known admittance law and each candidate servo at once.

    Driven by the reference and the applied schedule only, with the measured force corrected by
    the local stiffness for the simulated position, so the commands are the model's own — which is
    what makes the fit an honest closed-loop identification: the logged commands are functions
    of the measurements, and fitting the servo to them would pass any lag off as none.
    Returns the simulated [v, x] at t_1..t_n, (n, 2, candidates).
    """
    dt = episode.dt
    r, y, u, ff = episode.reference, episode.measured, episode.parameters, episode.feedforward
    x = np.full(len(c["a"]), y[0, 1])
    v = np.full(len(c["a"]), y[0, 0])
    previous_x, previous_v = episode.command[0]
    out = np.empty((len(u), 2, len(c["a"])))
    for i in range(len(u)):
        f = y[i, 2] - k_env[i] * (x - y[i, 1])
        e_v, e_x, e_f = r[i, 0] - v, r[i, 1] - x, r[i, 2] - f
        delta = -u[i, 0] * e_v - u[i, 1] * e_x + u[i, 2] * e_f + ff[i]
        s_v = e_v + delta * dt
        x_c, v_c = r[i + 1, 1] - (e_x + s_v * dt), r[i + 1, 0] - s_v
        target_x = np.where(c["d"] == 0, x_c, previous_x)
        target_v = np.where(c["d"] == 0, v_c, previous_v)
        x_next = c["a"] * x + (1.0 - c["a"]) * (target_x + c["lead"] * target_v)
        rate_input = np.where(c["form"] == LAG, target_v, (x_next - x) / dt)
        v = c["a_v"] * v + (1.0 - c["a_v"]) * rate_input
        x, previous_x, previous_v = x_next, x_c, v_c
        out[i, 0], out[i, 1] = v, x
    return out


def identify_servo(episodes: Sequence[Episode]) -> ServoModel:
    """First-order servo with a dead time of 0 or 1 tick, identified in closed loop.

    x(t+Δt) = a x(t) + (1-a) (x_c + lead·v_c)(t+Δt-d), and the velocity either lags its own command,
    v(t+Δt) = a v(t) + (1-a) v_c(t+Δt-d) (the paper's model keeps v and x apart), or is a
    (low-passed) rate of the position (a real arm's joint velocities). Each candidate is scored
    by how well the whole loop, re-simulated under it, reproduces the measured position and
    velocity of the trials. The structure (unit steady-state gain, one lag) keeps the fit well
    posed; it contains the reduced model's servo exactly.
    """
    c = _candidates()
    dt = episodes[0].dt
    score = np.zeros(len(c["a"]))
    for episode in episodes:
        # Candidates that make the loop unstable overflow; they just score infinitely badly.
        with np.errstate(over="ignore", invalid="ignore"):
            simulated = _simulate_closed_loop(episode, identify_stiffness(episode), c)
        for column, channel in ((0, 0), (1, 1)):
            measured = episode.measured[1:, channel]
            spread = max(float(np.sum((measured - measured.mean()) ** 2)), 1e-300)
            error = simulated[:, column, :] - measured[:, None]
            with np.errstate(over="ignore", invalid="ignore"):
                score += np.nan_to_num(np.sum(error**2, axis=0) / spread, nan=np.inf)
    best = int(np.argmin(score))
    return servo_model(
        c["a"][best], int(c["d"][best]), int(c["form"][best]), c["a_v"][best], c["lead"][best], dt
    )


def servo_model(
    a: float, dead_ticks: int, form: int, a_v: float, lead: float, dt: float
) -> ServoModel:
    """The ServoModel of one structure of `identify_servo`'s family (see there).

    a: the position's lag factor e^(-Δt/τ); dead_ticks: 0 or 1; form: LAG (v lags v_c with a_v)
    or RATE (v is the rate of x, low-passed by a_v); lead: the velocity lead (s).
    """
    col_x, col_v = (4, 6) if dead_ticks == 0 else (5, 7)
    theta_x = np.zeros(N_REGRESSORS)
    theta_x[0], theta_x[col_x], theta_x[col_v] = a, 1.0 - a, (1.0 - a) * lead
    if form == LAG:
        theta_v = np.zeros(N_REGRESSORS)
        theta_v[2], theta_v[col_v] = a_v, 1.0 - a_v
    else:
        rate = theta_x.copy()
        rate[0] -= 1.0
        theta_v = (1.0 - a_v) * rate / dt
        theta_v[2] += a_v
    return ServoModel(theta_x, theta_v, dt, int(dead_ticks))


def prior_servos(
    lag_range_s: tuple[float, float], max_dead_time_s: float, dt: float, samples: int
) -> list[ServoModel]:
    """The servos a prior admits before any trial: first-order lags with τ log-spaced over
    `lag_range_s` (`samples` of them, both ends included), each with every whole-tick dead time
    up to `max_dead_time_s` (rounded to the nearest tick: 1 tick at Δt = 8 ms for 8 ms, none at
    Δt = 50 ms, where such a delay is a fraction of the lag range; at most 1 tick, the family's
    structure), and the velocity in both of `identify_servo`'s forms (lagging its own command,
    or the rate of the position), no lead.
    """
    lo, hi = lag_range_s
    if not 0.0 < lo <= hi:
        raise ValueError(f"prior lag range {lag_range_s}: need 0 < lo <= hi")
    dead_max = min(int(round(max_dead_time_s / dt)), 1)
    return [
        servo_model(a, d, form, a if form == LAG else 0.0, 0.0, dt)
        for a in np.exp(-dt / np.geomspace(lo, hi, samples))
        for d in range(dead_max + 1)
        for form in (LAG, RATE)
    ]


def identify_stiffness(episode: Episode, n_bins: int = 24) -> np.ndarray:
    """Local environment stiffness k_env(t_i) = -df/dx along the trajectory, (n + 1,).

    Bins the measured (x, f) pairs by x, averages f per bin (which averages the noise out), and
    differentiates the binned profile; outside the visited range the slope is held.
    """
    return stiffness_profile(episode.measured[:, 1], episode.measured[:, 2], n_bins)


def reference_stiffness(reference: np.ndarray, n_bins: int = 24) -> np.ndarray:
    """k_env(t_i) along a reference [v, x, f] (n + 1, 3), from its own position-force pairs.

    Before any trial this is all the learner knows of the environment: the reference is a
    demonstration (position and force recorded together), so its pairs are the environment's.
    """
    return stiffness_profile(reference[:, 1], reference[:, 2], n_bins)


def stiffness_profile(x: np.ndarray, f: np.ndarray, n_bins: int = 24) -> np.ndarray:
    """-df/dx at every sample of the (x, f) pairs, binned by x (see `identify_stiffness`)."""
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


def _step(
    xi: np.ndarray,
    feedforward: np.ndarray,
    u: np.ndarray,
    k_env: float,
    model: ServoModel,
    stiffness: float | None,
) -> np.ndarray:
    """One tick of the linearised closed loop on perturbation states xi (6, m).

    `stiffness`, if given, replaces u2 + u3 k_env (the frozen-gain analysis uses K/Δt² directly).
    """
    dt = model.dt
    x, x_prev, v, v_prev, x_c, v_c = xi
    total = u[1] + u[2] * k_env if stiffness is None else stiffness
    delta = u[0] * v + total * x + feedforward
    v_c_next = v - delta * dt
    x_c_next = x + v_c_next * dt
    regressors = np.stack([x, x_prev, v, v_prev, x_c_next, x_c, v_c_next, v_c])
    return np.stack(
        [model.theta_x @ regressors, x, model.theta_v @ regressors, v, x_c_next, v_c_next]
    )


def lifted_position_response(
    u: np.ndarray, k_env: np.ndarray, model: ServoModel, dt: float
) -> np.ndarray:
    """Lifted map from a_ff(t_0..t_{n-1}) to Δx(t_1..t_n): (n, n), lower triangular.

    Column j is the response to a unit feed-forward at step j; all columns are propagated at
    once as a (6, n) block through the n steps.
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


def spectral_radius(
    k_gain: np.ndarray | float, b_gain: np.ndarray | float, model: ServoModel
) -> np.ndarray:
    """Spectral radius of the frozen loop at gains (K, B); vectorised over K and B."""
    m0, mk, mb = frozen_matrices(model)
    k_gain, b_gain = np.broadcast_arrays(np.asarray(k_gain, float), np.asarray(b_gain, float))
    stack = m0 + k_gain[..., None, None] * mk + b_gain[..., None, None] * mb
    return np.max(np.abs(np.linalg.eigvals(stack)), axis=-1)


def stability_ceiling(b_gain: float, model: ServoModel, k_max: float = 1e3) -> float:
    """Largest K (at damping B) for which the frozen loop is stable, by bisection."""
    if spectral_radius(1e-9, b_gain, model) >= 1.0:
        return 0.0
    lo, hi = 1e-9, k_max
    if spectral_radius(hi, b_gain, model) < 1.0:
        return hi
    for _ in range(80):
        mid = np.sqrt(lo * hi)
        if spectral_radius(mid, b_gain, model) < 1.0:
            lo = mid
        else:
            hi = mid
    return float(lo)


#: A design is robust when the loop stays this far inside the unit circle at ×gain_margin the gain.
ROBUST_RADIUS = 0.98


def _design(
    k_gain: np.ndarray, b_gain: np.ndarray, models: Sequence[ServoModel], gain_margin: float
) -> tuple[float, float, float]:
    """Among candidate (K, B), the fastest nominal loop that stays stable (radius <= 0.98)
    with its stiffness K off by ×gain_margin (model error, a stiffer switch than identified).

    With several servo models (a prior's range) both hold for the worst of them: the radius is
    the largest over the models, nominal and at ×gain_margin.
    """
    nominal = np.max([spectral_radius(k_gain, b_gain, m) for m in models], axis=0)
    robust = np.max([spectral_radius(gain_margin * k_gain, b_gain, m) for m in models], axis=0)
    cost = np.where(robust <= ROBUST_RADIUS, nominal, np.inf)
    best = np.unravel_index(np.argmin(cost), cost.shape)
    if not np.isfinite(cost[best]):
        return 0.0, 0.0, float(np.min(nominal))
    return float(k_gain[best]), float(b_gain[best]), float(nominal[best])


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
    k_gain: float, model: ServoModel | Sequence[ServoModel], gain_margin: float
) -> float:
    """The margin-safe B with the fastest nominal loop at a given K (0 if none is safe)."""
    b_grid = np.linspace(0.0, 1.5, 151)
    return _design(np.full_like(b_grid, k_gain), b_grid, _models(model), gain_margin)[1]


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


def predict_trial(
    episode: Episode, parameters: np.ndarray, model: ServoModel, k_env: np.ndarray
) -> np.ndarray:
    """The measured [v, x, f] (t_1..t_n, (n, 3)) that `model` predicts for `episode` re-run with
    another schedule's `parameters` (its feed-forward kept): the closed-loop replay of
    `identify_servo`, under one identified servo, with the force corrected from the measured one
    by the local stiffness k_env(t) for the predicted position."""
    dt = episode.dt
    r, y, ff = episode.reference, episode.measured, episode.feedforward
    x, v = y[0, 1], y[0, 0]
    x_prev, v_prev = x, v
    x_c_old, v_c_old = episode.command[0]
    out = np.empty((len(parameters), 3))
    for i, u in enumerate(parameters):
        f = y[i, 2] - k_env[i] * (x - y[i, 1])
        e_v, e_x, e_f = r[i, 0] - v, r[i, 1] - x, r[i, 2] - f
        delta = -u[0] * e_v - u[1] * e_x + u[2] * e_f + ff[i]
        s_v = e_v + delta * dt
        x_c, v_c = r[i + 1, 1] - (e_x + s_v * dt), r[i + 1, 0] - s_v
        regressors = np.array([x, x_prev, v, v_prev, x_c, x_c_old, v_c, v_c_old])
        x_next, v_next = model.theta_x @ regressors, model.theta_v @ regressors
        x_prev, v_prev, x, v, x_c_old, v_c_old = x, v, x_next, v_next, x_c, v_c
        out[i] = v, x, y[i + 1, 2] - k_env[i + 1] * (x - y[i + 1, 1])
    return out


def predicted_cost(
    episode: Episode,
    parameters: np.ndarray,
    model: ServoModel,
    k_env: np.ndarray,
    scales: np.ndarray,
) -> float:
    """`trial_cost` of the trial `predict_trial` predicts (inf if the prediction blows up)."""
    with np.errstate(over="ignore", invalid="ignore"):
        e = episode.reference[1:] - predict_trial(episode, parameters, model, k_env)
        cost = float(np.mean((e[:, 1] / scales[1]) ** 2) + np.mean((e[:, 2] / scales[2]) ** 2))
    return cost if np.isfinite(cost) else np.inf


def q_filter(signal: np.ndarray, dt: float, cutoff_hz: float | None) -> np.ndarray:
    """The ILC's Q-filter: a zero-phase low-pass (2nd-order Butterworth, filtfilt) of a schedule.

    Above the cutoff the lifted model (a first-order servo, a binned k_env) no longer describes
    the plant — contact onsets, the arm's own modes, the sensor's filter — and a model-based step
    there replays the last trial's transients and noise; Q removes that band from the learned
    input, which keeps the iteration robust (a standard Q-filtered ILC). None: no filter.
    """
    if cutoff_hz is None or not 0.0 < cutoff_hz * 2.0 * dt < 1.0 or len(signal) < 16:
        return signal
    b, a = butter(2, cutoff_hz * 2.0 * dt)
    return filtfilt(b, a, signal)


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
    n = len(episode.parameters)
    response = lifted_position_response(episode.parameters, k_env, model, episode.dt)
    lifted = np.vstack([-response / scales[1], k_env[1 : n + 1, None] * response / scales[2]])
    error = np.concatenate([episode.error[1:, 1] / scales[1], episode.error[1:, 2] / scales[2]])
    weight = np.concatenate([np.ones(n), np.full(n, force_weight)])
    step = norm_optimal_step(lifted, error, weight, regularisation)
    return q_filter(feedforward + gain * step, episode.dt, cutoff_hz)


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
