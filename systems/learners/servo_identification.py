"""Identification of the admittance loop's servo and environment, from trial data only.

The learners that use a model (the feed-forward ILC and our SG-ILC) know the admittance structure
(systems/admittance.py) but not the plant. From the logged trials they identify

- the robot's servo: how the measured [x, v] respond to the commanded [x_c, v_c] — a first-order
  lag with 0 to 2 ticks of dead time, the velocity lagging its own command or being the rate of
  the position, and any velocity lead, chosen by re-simulating the whole closed-loop trial under
  each candidate (`identify_servo`; the reduced model's servo x' = a x + (1-a) x_c' is one of
  them, the station's PD servo with its command smoothing is another);
- the environment's local stiffness k_env(t) = -df/dx along the trajectory (`identify_stiffness`).

The lifted error model built on them is lifted_model.py.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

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


#: A servo is plausible when its replay's score is within this factor of the best one's.
PLAUSIBLE_SCORE_RATIO = 2.0
#: Replays whose scores differ by less than this factor are a tie: the structure error of a
#: one-lag family on a real servo moves the ranking by more than that (e.g. a long lag with a
#: velocity lead against a short one without, on a slow stroke), so a prior may break it.
TIE_SCORE_RATIO = 1.05


def identify_servos(
    episodes: Sequence[Episode], admits: Callable[[ServoModel], bool] | None = None
) -> tuple[ServoModel, list[ServoModel]]:
    """The identified servo (`identify_servo`) and every servo the trials cannot tell from it:
    those whose closed-loop replay scores within PLAUSIBLE_SCORE_RATIO of the best (the best
    included). Where the trials pin the servo down the set is the best alone and its neighbours
    in lag; where the structure is ambiguous (a dead time the motion hardly excites, a plant the
    family does not contain) it holds each structure that explains the data nearly as well, so a
    design that must hold for all of them is as cautious as the data are vague.

    `admits`: a prior's range (ServoPrior.admits). Among servos that tie with the best (scores
    within TIE_SCORE_RATIO) the best one the prior admits is the identified servo: where the
    trials cannot choose, prior knowledge does. The plausible set is the same either way."""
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

    plausible = [model(int(i)) for i in order if score[i] <= PLAUSIBLE_SCORE_RATIO * best]
    tied = (model(int(i)) for i in order if score[i] <= TIE_SCORE_RATIO * best)
    chosen = next((m for m in tied if admits(m)), None) if admits is not None else None
    return chosen or model(int(order[0])), plausible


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


def force_bins(x: np.ndarray, f: np.ndarray, n_bins: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """(centres, mean f there) of the (x, f) pairs binned by x (the mean averages the noise out);
    fewer than two centres where the pairs span no range."""
    lo, hi = float(np.min(x)), float(np.max(x))
    if not hi > lo:
        return np.array([lo]), np.array([float(np.mean(f))])
    edges = np.linspace(lo, hi, n_bins + 1)
    which = np.clip(np.digitize(x, edges) - 1, 0, n_bins - 1)
    counts = np.bincount(which, minlength=n_bins)
    used = counts > 0
    centres = np.bincount(which, weights=x, minlength=n_bins)[used] / counts[used]
    means = np.bincount(which, weights=f, minlength=n_bins)[used] / counts[used]
    return centres, means


def stiffness_bins(x: np.ndarray, f: np.ndarray, n_bins: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """(centres, -df/dx there) of the (x, f) pairs binned by x (`force_bins`, differentiated); a
    flat profile [0, 0] where the pairs span no range."""
    centres, means = force_bins(x, f, n_bins)
    if len(centres) < 2:
        lo = float(np.min(x))
        return np.array([lo, lo + 1.0]), np.zeros(2)
    return centres, -np.gradient(means, centres)


def stiffness_profile(x: np.ndarray, f: np.ndarray, n_bins: int = 24) -> np.ndarray:
    """-df/dx at every sample of the (x, f) pairs, binned by x (see `identify_stiffness`);
    outside the visited range the slope is held."""
    return np.interp(x, *stiffness_bins(x, f, n_bins))
