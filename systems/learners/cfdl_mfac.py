"""CFDL-MFAILC: the iteration-domain model-free adaptive ILC baseline (the paper's "CFDL-MFAC").

After Yu et al. 2021, applied to the admittance parameters u(t) as the paper does. With
Δ(·)_k = (·)_k - (·)_{k-1}, per time step t, on u(t) and the output y(t+Δt):

    Φ̂_k(t) = Φ̂_{k-1}(t)
             + η (Δy_{k-1}(t+Δt) - Φ̂_{k-1}(t) Δu_{k-1}(t)) Δu_{k-1}(t)ᵀ / (μ + ‖Δu_{k-1}(t)‖²)
    reset Φ̂_k(t) = Φ̂_0 if a diagonal element's magnitude < ε, ‖Δu_{k-1}(t)‖ < ε,
        or a diagonal element changed sign
    u_k(t) = u_{k-1}(t) + ρ Φ̂_k(t)ᵀ e_{k-1}(t+Δt) / (λ + ‖Φ̂_k(t)‖²)

u is expressed relative to its initial value (Δu / |u0|) and y, e per channel relative to the
reference's RMS, so one set of (η, ρ, λ, μ, ε) fits every task. The same trust region as the
safeguarded ILC-MBK keeps m > 0, b >= 0, k >= 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from systems.learners.base import Episode, Schedule, ScheduleLearner
from systems.learners.lifted_model import channel_scales


@dataclass
class CfdlMfacConfig:
    """Settings of CFDL-MFAILC (typical values from the literature)."""

    eta: float = 1.0
    rho: float = 0.5
    lam: float = 1.0
    mu: float = 1.0
    epsilon: float = 1e-5
    phi0: float = 1.0
    trust_region_low: float = 0.01
    trust_region_high: float = 100.0


@dataclass
class CfdlMfacMemory:
    """Φ̂(t) per step (n, 3, 3) and the previous iteration's normalised u and y(t+Δt)."""

    phi: np.ndarray
    previous_u: np.ndarray | None = None
    previous_y: np.ndarray | None = None


def initial_phi(n: int, phi0: float) -> np.ndarray:
    return np.tile(phi0 * np.eye(3), (n, 1, 1))


def cfdl_mfac_update(
    schedule: Schedule,
    memory: CfdlMfacMemory,
    episode: Episode,
    u0: np.ndarray,
    config: CfdlMfacConfig,
) -> tuple[Schedule, CfdlMfacMemory]:
    """One CFDL-MFAILC iteration at every time step."""
    scale = channel_scales(episode.reference)
    u_n = schedule.parameters / np.abs(u0)
    y_n = episode.measured[1:] / scale
    e_n = episode.error[1:] / scale
    phi = memory.phi
    if memory.previous_u is not None:
        d_u = u_n - memory.previous_u
        d_y = y_n - memory.previous_y
        d_u2 = np.sum(d_u * d_u, axis=1)
        residual = d_y - np.einsum("tij,tj->ti", phi, d_u)
        updated = phi + (config.eta / (config.mu + d_u2))[:, None, None] * (
            residual[:, :, None] * d_u[:, None, :]
        )
        diagonal_old = np.diagonal(phi, axis1=1, axis2=2)
        diagonal_new = np.diagonal(updated, axis1=1, axis2=2)
        reset = (
            np.any(np.abs(diagonal_new) < config.epsilon, axis=1)
            | (np.sqrt(d_u2) < config.epsilon)
            | np.any(np.sign(diagonal_new) != np.sign(diagonal_old), axis=1)
        )
        updated[reset] = config.phi0 * np.eye(3)
        phi = updated
    norm2 = np.sum(phi * phi, axis=(1, 2))
    step = config.rho * np.einsum("tji,tj->ti", phi, e_n) / (config.lam + norm2)[:, None]
    low = config.trust_region_low * u0
    high = config.trust_region_high * u0
    parameters = np.clip((u_n + step) * np.abs(u0), np.minimum(low, high), np.maximum(low, high))
    memory = CfdlMfacMemory(phi=phi, previous_u=u_n, previous_y=y_n)
    return Schedule(parameters, schedule.feedforward), memory


class CfdlMfac(ScheduleLearner):
    """LeafSystem of CFDL-MFAILC on the parameter schedule."""

    method_name = "cfdl_mfac"

    def __init__(
        self, u0: np.ndarray, n_steps: int, control_period_s: float, config: CfdlMfacConfig
    ) -> None:
        self._config = config
        super().__init__(u0, n_steps, control_period_s)

    def initial_memory(self) -> CfdlMfacMemory:
        return CfdlMfacMemory(phi=initial_phi(self._n, self._config.phi0))

    def update(
        self, schedule: Schedule, memory: CfdlMfacMemory, episode: Episode
    ) -> tuple[Schedule, CfdlMfacMemory]:
        return cfdl_mfac_update(schedule, memory, episode, self._u0, self._config)
