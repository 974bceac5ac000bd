"""ILC-MBK: the paper's learner of the admittance parameters (eqs. 10, 12, 14, 15).

Per time step t (index i), between iteration k and k+1:

    ΔU_k(t)    = Ĉ_k⁺(t+Δt) e_k(t+Δt) e_k(t)⁺,    e⁺ = eᵀ / (eᵀe + ε)            (eq. 14)
    U_{k+1}(t) = U_k(t) + α ΔU_k(t)
    Ĉ_{k+1}(t) = Ĉ_k(t) + η (y_k(t) - Ĉ_k(t) φ_k(t)) φ_k(t)ᵀ / (μ + ‖φ_k(t)‖²)      (eq. 15)

with the regressor φ = s + T r = -[v, x] (measured). "structured" projects ΔU onto the m-b-k form
U = β uᵀ A + E by least squares, Δu = A ΔUᵀ β / βᵀβ; "unstructured" keeps U as a free 2x3 gain
(the admittance then runs in its "matrix" parameterisation).

The paper gives no values for α, μ, η, ε, nor for the "numerical limits" of its Assumption 2.
Every safeguard is explicit configuration here, off in the `paper` preset:

- normalise: errors and outputs divided per channel by the reference's RMS, so the force channel
  (N) does not swamp position (m) in e⁺ (otherwise nearly all of ΔU goes to 1/m);
- epsilon_relative: ε = epsilon_relative · mean ‖e‖² (regularised e⁺ near zero crossings of e);
- mu_relative: μ = mu_relative · mean ‖φ‖² (μ = 1 in SI units freezes the estimator);
- step_clip: |α Δu_j| <= step_clip · |u0_j| per iteration;
- trust_region: u_j within [lo, hi] · u0_j (keeps m > 0, b >= 0, k >= 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from systems.admittance import MATRIX, MBK, gain_matrix, project_to_parameters
from systems.learners.base import Episode, Schedule, ScheduleLearner
from systems.learners.lifted_model import channel_scales


@dataclass
class IlcMbkConfig:
    """Settings of ILC-MBK. `mu`/`epsilon` are absolute unless their *_relative is > 0."""

    alpha: float = 0.5
    eta: float = 1.0
    mu: float = 1.0
    mu_relative: float = 0.0
    epsilon: float = 1e-12
    epsilon_relative: float = 0.0
    normalise: bool = False
    step_clip: float = 0.0  # 0: no clip
    trust_region_low: float = 0.0  # 0 and 0: no trust region
    trust_region_high: float = 0.0
    structure: str = MBK  # "mbk" (structured) or "matrix" (unstructured)


def ilc_mbk_preset(name: str) -> IlcMbkConfig:
    """`paper`: the literal law; `safeguarded`: every safeguard on; `unstructured`: free U."""
    if name == "paper":
        return IlcMbkConfig()
    safeguarded = IlcMbkConfig(
        alpha=0.5,
        eta=1.0,
        mu_relative=1e-3,
        epsilon_relative=1e-2,
        normalise=True,
        step_clip=0.2,
        trust_region_low=0.01,
        trust_region_high=100.0,
    )
    if name == "safeguarded":
        return safeguarded
    if name == "unstructured":
        safeguarded.structure = MATRIX
        return safeguarded
    raise ValueError(f"unknown ILC-MBK preset {name!r}: accepted paper, safeguarded, unstructured")


@dataclass
class IlcMbkMemory:
    """Ĉ(t) per step, (n + 1, 3, 2), and the initial gains the limits refer to."""

    c_hat: np.ndarray
    u0_rows: np.ndarray


def initial_c_hat(reference: np.ndarray) -> np.ndarray:
    """Ĉ₀ = [[-1, 0], [0, -1], [0, ĉ]] with ĉ the reference's secant f_r ≈ ĉ (-x_r)."""
    x_r, f_r = reference[:, 1], reference[:, 2]
    c32 = float(-(f_r @ x_r) / max(x_r @ x_r, 1e-300))
    c = np.zeros((len(reference), 3, 2))
    c[:, 0, 0] = -1.0
    c[:, 1, 1] = -1.0
    c[:, 2, 1] = c32
    return c


def estimate_c_hat(c_hat: np.ndarray, episode: Episode, config: IlcMbkConfig) -> np.ndarray:
    """Eq. 15 at every step, from this episode's outputs and regressors."""
    phi = -episode.measured[:, [0, 1]]
    norm2 = np.sum(phi * phi, axis=1)
    mu = config.mu_relative * float(np.mean(norm2)) if config.mu_relative > 0 else config.mu
    residual = episode.measured - np.einsum("tij,tj->ti", c_hat, phi)
    gain = config.eta / (mu + norm2)
    return c_hat + gain[:, None, None] * residual[:, :, None] * phi[:, None, :]


def delta_gain(c_hat: np.ndarray, episode: Episode, config: IlcMbkConfig) -> np.ndarray:
    """ΔU(t_i) for i = 0..n-1, (n, 2, 3): Ĉ⁺(t+Δt) e(t+Δt) e(t)⁺ (eq. 14), optionally normalised.

    With per-channel scales S the law is applied to S⁻¹e and S⁻¹Ĉ, and mapped back by S⁻¹.
    """
    scale = channel_scales(episode.reference) if config.normalise else np.ones(3)
    e = episode.error / scale
    c_next = c_hat[1:] / scale[None, :, None]
    e_now, e_next = e[:-1], e[1:]
    norm2 = np.sum(e_now * e_now, axis=1)
    eps = (
        config.epsilon_relative * float(np.mean(norm2))
        if config.epsilon_relative > 0
        else config.epsilon
    )
    left = np.einsum("tij,tj->ti", np.linalg.pinv(c_next), e_next)  # (n, 2)
    right = e_now / (norm2 + eps)[:, None] / scale  # e⁺ S⁻¹, (n, 3)
    return left[:, :, None] * right[:, None, :]


def limit_step(step: np.ndarray, u0: np.ndarray, config: IlcMbkConfig) -> np.ndarray:
    if config.step_clip <= 0.0:
        return step
    bound = config.step_clip * np.abs(u0)
    return np.clip(step, -bound, bound)


def limit_region(u: np.ndarray, u0: np.ndarray, config: IlcMbkConfig) -> np.ndarray:
    if config.trust_region_high <= 0.0:
        return u
    low = np.minimum(config.trust_region_low * u0, config.trust_region_high * u0)
    high = np.maximum(config.trust_region_low * u0, config.trust_region_high * u0)
    return np.clip(u, low, high)


def ilc_mbk_update(
    schedule: Schedule, memory: IlcMbkMemory, episode: Episode, config: IlcMbkConfig
) -> tuple[Schedule, IlcMbkMemory]:
    """One ILC-MBK iteration: ΔU with the current Ĉ, then Ĉ refined from this episode."""
    dt = episode.dt
    d_gain = delta_gain(memory.c_hat, episode, config)
    if config.structure == MATRIX:
        step = limit_step(config.alpha * d_gain.reshape(len(d_gain), 6), memory.u0_rows, config)
        parameters = schedule.parameters + step
    else:
        d_u = np.array([project_to_parameters(d, dt) for d in d_gain])
        step = limit_step(config.alpha * d_u, memory.u0_rows, config)
        parameters = limit_region(schedule.parameters + step, memory.u0_rows, config)
    memory.c_hat = estimate_c_hat(memory.c_hat, episode, config)
    return Schedule(parameters, schedule.feedforward), memory


class IlcMbk(ScheduleLearner):
    """LeafSystem of ILC-MBK; width 3 (structured) or 6 (unstructured, a free U row-major)."""

    method_name = "ilc_mbk"

    def __init__(
        self,
        u0: np.ndarray,
        n_steps: int,
        control_period_s: float,
        reference: np.ndarray,
        config: IlcMbkConfig,
    ) -> None:
        self._config = config
        self._reference = np.asarray(reference, dtype=float)
        super().__init__(u0, n_steps, control_period_s)

    def initial_parameters_row(self) -> np.ndarray:
        if self._config.structure == MATRIX:
            return gain_matrix(self._u0, self._dt).ravel()
        return self._u0

    def initial_memory(self) -> IlcMbkMemory:
        return IlcMbkMemory(initial_c_hat(self._reference), self.initial_parameters_row())

    def update(
        self, schedule: Schedule, memory: IlcMbkMemory, episode: Episode
    ) -> tuple[Schedule, IlcMbkMemory]:
        return ilc_mbk_update(schedule, memory, episode, self._config)
