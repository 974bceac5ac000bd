"""Identification and the lifted error model of the admittance loop, from trial data only.

The learners that use a model (the feed-forward ILC and our SG-ILC) know the admittance structure
(systems/admittance.py) but not the plant. From the logged trials they identify

- the robot's servo: how the measured [x, v] respond to the commanded [x_c, v_c] — a first-order
  lag with 0 to 2 ticks of dead time, the velocity lagging its own command or being the rate of
  the position, and any velocity lead, chosen by re-simulating the whole closed-loop trial under
  each candidate (`identify_servo`; the reduced model's servo x' = a x + (1-a) x_c' is one of
  them, the station's PD servo with its command smoothing is another);
- the environment's local stiffness k_env(t) = -df/dx along the trajectory (`identify_stiffness`).

Closing the admittance law around them gives, for perturbations of one trial, a linear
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
from dataclasses import dataclass

import numpy as np

from systems.filters import zero_phase_lowpass
from systems.learners.base import Episode

#: The servo model is linear in these, in order: x(t), x(t-Δt), v(t), v(t-Δt), x_c(t+Δt), x_c(t),
#: v_c(t+Δt), v_c(t), x_c(t-Δt), v_c(t-Δt) -> x(t+Δt), v(t+Δt).
N_REGRESSORS = 10
STATE_SIZE = 8
#: The dead times identified, in ticks: each adds a tick between the command and the servo.
DEAD_TIME_TICKS = (0, 1, 2)
#: Where a dead time's commanded [x_c, v_c] sit among the regressors.
_COMMAND_COLUMNS = {0: (4, 6), 1: (5, 7), 2: (8, 9)}


@dataclass
class ServoModel:
    """Identified ARX response of the measured position and velocity to the commands."""

    theta_x: np.ndarray  # (N_REGRESSORS,) coefficients of x(t+Δt)
    theta_v: np.ndarray  # (N_REGRESSORS,) coefficients of v(t+Δt)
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
LAG_TICKS = np.geomspace(0.1, 100.0, 80)
LAG_GRID = np.concatenate([[0.0], np.exp(-1.0 / LAG_TICKS)])
LAG = 0  # the velocity lags its own command
RATE = 1  # the velocity is a low-passed rate of the position


#: Velocity leads tried (s): a servo may aim at x_c + lead·v_c to make up for its own smoothing.
LEAD_GRID = (0.0, 0.025, 0.05, 0.1)


def _candidates(lags: np.ndarray = LAG_GRID, structures: Sequence[tuple] | None = None) -> dict:
    """Servo candidates: every lag factor in `lags` x every structure (dead time, velocity form,
    whether the velocity's own lag a_v follows a or is 0, velocity lead); by default every
    structure identify_servo tries."""
    if structures is None:
        structures = [
            (d, f, follows, lead)
            for d in DEAD_TIME_TICKS
            for f, follows in ((LAG, 1), (RATE, 0), (RATE, 1))
            for lead in LEAD_GRID
        ]
    rows = [(lag, *structure) for lag in lags for structure in structures]
    columns = np.array(rows, dtype=float).T
    return {
        "a": columns[0],
        "d": columns[1].astype(int),
        "form": columns[2].astype(int),
        "a_v": columns[0] * columns[3],
        "follows": columns[3].astype(int),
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
    older_x, older_v = previous_x, previous_v
    out = np.empty((len(u), 2, len(c["a"])))
    for i in range(len(u)):
        f = y[i, 2] - k_env[i] * (x - y[i, 1])
        e_v, e_x, e_f = r[i, 0] - v, r[i, 1] - x, r[i, 2] - f
        delta = -u[i, 0] * e_v - u[i, 1] * e_x + u[i, 2] * e_f + ff[i]
        s_v = e_v + delta * dt
        x_c, v_c = r[i + 1, 1] - (e_x + s_v * dt), r[i + 1, 0] - s_v
        target_x = np.select([c["d"] == 0, c["d"] == 1], [x_c, previous_x], older_x)
        target_v = np.select([c["d"] == 0, c["d"] == 1], [v_c, previous_v], older_v)
        x_next = c["a"] * x + (1.0 - c["a"]) * (target_x + c["lead"] * target_v)
        rate_input = np.where(c["form"] == LAG, target_v, (x_next - x) / dt)
        v = c["a_v"] * v + (1.0 - c["a_v"]) * rate_input
        x, older_x, older_v, previous_x, previous_v = x_next, previous_x, previous_v, x_c, v_c
        out[i, 0], out[i, 1] = v, x
    return out


def _scores(episodes: Sequence[Episode], c: dict) -> np.ndarray:
    """How badly each candidate's closed-loop replay reproduces the measured position and velocity
    of the trials: the sum over trials and channels of the squared error over the channel's
    spread (inf where the replay blows up)."""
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
    return score


#: Structures whose lag is refined around their best grid value, and the refinement: each pass
#: spans one step of the previous grid either side in log τ, in ZOOM_POINTS points.
ZOOM_STRUCTURES = 3
ZOOM_POINTS = 11
ZOOM_PASSES = 2


def _structure(c: dict, i: int) -> tuple:
    return int(c["d"][i]), int(c["form"][i]), int(c["follows"][i]), float(c["lead"][i])


def _zoomed(episodes: Sequence[Episode], c: dict, score: np.ndarray, step: float) -> tuple:
    """The best ZOOM_STRUCTURES structures re-scored on a finer lag grid around their best lag."""
    dt = episodes[0].dt
    best_of: dict[tuple, int] = {}
    for i in np.argsort(score):
        best_of.setdefault(_structure(c, int(i)), int(i))
        if len(best_of) == ZOOM_STRUCTURES:
            break
    parts = []
    for structure, i in best_of.items():
        tau = -dt / np.log(c["a"][i]) if c["a"][i] > 0.0 else 0.1 * dt
        lags = np.exp(-dt / (tau * step ** np.linspace(-1.0, 1.0, ZOOM_POINTS)))
        parts.append(_candidates(lags, [structure]))
    fine = {key: np.concatenate([p[key] for p in parts]) for key in c}
    return fine, _scores(episodes, fine)


#: A servo is plausible when its replay's score is within this factor of the best one's; the
#: PLAUSIBLE_MAX best of them are kept (the designs weigh each, between trials on the robot).
PLAUSIBLE_SCORE_RATIO = 2.0
PLAUSIBLE_MAX = 16


def identify_servos(episodes: Sequence[Episode]) -> tuple[ServoModel, list[ServoModel]]:
    """The identified servo (`identify_servo`) and every servo the trials cannot tell from it:
    those whose closed-loop replay scores within PLAUSIBLE_SCORE_RATIO of the best (the best
    included). Where the trials pin the servo down the set is the best alone and its neighbours
    in lag; where the structure is ambiguous (a dead time the motion hardly excites, a plant the
    family does not contain) it holds each structure that explains the data nearly as well, so a
    design that must hold for all of them is as cautious as the data are vague."""
    dt = episodes[0].dt
    c = _candidates()
    score = _scores(episodes, c)
    step = float(LAG_TICKS[1] / LAG_TICKS[0])
    for _ in range(ZOOM_PASSES):
        fine, fine_score = _zoomed(episodes, c, score, step)
        c = {key: np.concatenate([c[key], fine[key]]) for key in c}
        score = np.concatenate([score, fine_score])
        step = step ** (2.0 / (ZOOM_POINTS - 1))
    order = np.argsort(score)
    best = score[order[0]]

    def model(i: int) -> ServoModel:
        return servo_model(c["a"][i], int(c["d"][i]), int(c["form"][i]), c["a_v"][i],
                           c["lead"][i], dt)  # fmt: skip

    plausible = [
        model(int(i)) for i in order[:PLAUSIBLE_MAX] if score[i] <= PLAUSIBLE_SCORE_RATIO * best
    ]
    return model(int(order[0])), plausible


def identify_servo(episodes: Sequence[Episode]) -> ServoModel:
    """First-order servo with a dead time of 0 to 2 ticks, identified in closed loop.

    x(t+Δt) = a x(t) + (1-a) (x_c + lead·v_c)(t+Δt-d), and the velocity either lags its own command,
    v(t+Δt) = a v(t) + (1-a) v_c(t+Δt-d) (the paper's model keeps v and x apart), or is a
    (low-passed) rate of the position (a real arm's joint velocities). Each candidate is scored
    by how well the whole loop, re-simulated under it, reproduces the measured position and
    velocity of the trials: first on a log grid of lags, then on finer grids around the best
    structures' lags. The structure (unit steady-state gain, one lag) keeps the fit well posed;
    it contains the reduced model's servo exactly.
    """
    return identify_servos(episodes)[0]


def servo_model(
    a: float, dead_ticks: int, form: int, a_v: float, lead: float, dt: float
) -> ServoModel:
    """The ServoModel of one structure of `identify_servo`'s family (see there).

    a: the position's lag factor e^(-Δt/τ); dead_ticks: one of DEAD_TIME_TICKS; form: LAG (v
    lags v_c with a_v) or RATE (v is the rate of x, low-passed by a_v); lead: the velocity lead
    (s).
    """
    col_x, col_v = _COMMAND_COLUMNS[dead_ticks]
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
    Δt = 50 ms, where such a delay is a fraction of the lag range; at most the longest of
    DEAD_TIME_TICKS, the identified family's structure), and the velocity in both of
    `identify_servo`'s forms (lagging its own command, or the rate of the position), no lead.
    """
    lo, hi = lag_range_s
    if not 0.0 < lo <= hi:
        raise ValueError(f"prior lag range {lag_range_s}: need 0 < lo <= hi")
    dead_max = min(int(round(max_dead_time_s / dt)), max(DEAD_TIME_TICKS))
    return [
        servo_model(a, d, form, a if form == LAG else 0.0, 0.0, dt)
        for a in np.exp(-dt / np.geomspace(lo, hi, samples))
        for d in range(dead_max + 1)
        for form in (LAG, RATE)
    ]


def identify_stiffness(episode: Episode, n_bins: int = 24) -> np.ndarray:
    """Local environment stiffness k_env(t_i) = -df/dx along the trajectory, (n + 1,).

    The measured (x, f) pairs binned by x (`stiffness_bins`).
    """
    return stiffness_profile(episode.measured[:, 1], episode.measured[:, 2], n_bins)


def reference_stiffness(reference: np.ndarray, n_bins: int = 24) -> np.ndarray:
    """k_env(t_i) along a reference [v, x, f] (n + 1, 3), from its own position-force pairs.

    Before any trial this is all the learner knows of the environment: the reference is a
    demonstration (position and force recorded together), so its pairs are the environment's.
    """
    return stiffness_profile(reference[:, 1], reference[:, 2], n_bins)


def stiffness_bins(x: np.ndarray, f: np.ndarray, n_bins: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """(centres, -df/dx there) of the (x, f) pairs binned by x: f averaged per bin (which averages
    the noise out) and differentiated; a flat profile [0, 0] where the pairs span no range."""
    lo, hi = float(np.min(x)), float(np.max(x))
    flat = (np.array([lo, lo + 1.0]), np.zeros(2))
    if not hi > lo:
        return flat
    edges = np.linspace(lo, hi, n_bins + 1)
    which = np.clip(np.digitize(x, edges) - 1, 0, n_bins - 1)
    counts = np.bincount(which, minlength=n_bins)
    sums = np.bincount(which, weights=f, minlength=n_bins)
    used = counts > 0
    centres = np.bincount(which, weights=x, minlength=n_bins)[used] / counts[used]
    means = sums[used] / counts[used]
    if len(centres) < 2:
        return flat
    return centres, -np.gradient(means, centres)


def stiffness_profile(x: np.ndarray, f: np.ndarray, n_bins: int = 24) -> np.ndarray:
    """-df/dx at every sample of the (x, f) pairs, binned by x (see `identify_stiffness`);
    outside the visited range the slope is held."""
    return np.interp(x, *stiffness_bins(x, f, n_bins))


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


def stability_ceiling(b_gain: float, model: ServoModel, k_max: float = 1e3) -> float:
    """Largest K (at damping B) for which the frozen loop is stable, by bisection."""
    matrices = frozen_matrices(model)

    def radius(k_gain: float) -> float:
        return float(_radii(matrices, np.array([k_gain]), np.array([b_gain]))[0])

    if radius(1e-9) >= 1.0:
        return 0.0
    lo, hi = 1e-9, k_max
    if radius(hi) < 1.0:
        return hi
    for _ in range(80):
        mid = np.sqrt(lo * hi)
        if radius(mid) < 1.0:
            lo = mid
        else:
            hi = mid
    return float(lo)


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


def known_range(trials: Sequence[Episode]) -> tuple[float, float]:
    """The positions the trials and their reference have visited, widened by
    EXTRAPOLATION_TOLERANCE of the reference's stroke."""
    reference = trials[0].reference[:, 1]
    x = np.concatenate([reference, *(e.measured[:, 1] for e in trials)])
    slack = EXTRAPOLATION_TOLERANCE * float(np.ptp(reference))
    return float(np.min(x)) - slack, float(np.max(x)) + slack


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
        x = predicted[..., 1]
        inside = (np.min(x, axis=-1) >= within[0]) & (np.max(x, axis=-1) <= within[1])
        cost = np.where(inside, cost, np.inf)
    cost = np.where(np.isfinite(cost), cost, np.inf)
    return float(cost) if cost.ndim == 0 else cost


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
