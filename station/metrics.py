"""The paper's Table II metrics (ALGORITHMS.md §6): RMSE per iteration, MDR, mean improvement."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from systems.learners.base import Episode

#: The paper's headline: mean RMSE improvement after 750 iterations.
PAPER_VS_ADMITTANCE = 0.9821
PAPER_VS_CFDL_MFAC = 0.9152
SIGNALS = ("position", "force")


def episode_rmse(episode: Episode) -> dict[str, float]:
    """RMSE of position and force over the episode, excluding t = 0."""
    e = episode.error[1:]
    return {
        "position": float(np.sqrt(np.mean(e[:, 1] ** 2))),
        "force": float(np.sqrt(np.mean(e[:, 2] ** 2))),
    }


def mdr(rmse: Sequence[float]) -> float:
    """Maximum decrease rate: the largest single-iteration drop of RMSE (0 if it never drops)."""
    values = np.asarray(rmse, dtype=float)
    if len(values) < 2:
        return 0.0
    return float(max(np.max(values[:-1] - values[1:]), 0.0))


def mean_improvement(
    method: Mapping[str, Mapping[str, float]], baseline: Mapping[str, Mapping[str, float]]
) -> float:
    """Mean over tasks x {position, force} of 1 - RMSE_method / RMSE_baseline."""
    ratios = [
        1.0 - method[task][signal] / baseline[task][signal] for task in method for signal in SIGNALS
    ]
    return float(np.mean(ratios))


def iterations_to_level(
    curves: Mapping[str, Mapping[str, Sequence[float]]],
    admittance_final: Mapping[str, Mapping[str, float]],
    cfdl_final: Mapping[str, Mapping[str, float]],
) -> int | None:
    """First iteration (1-based) whose RMSE reaches both paper improvements, else None.

    curves: task -> signal -> RMSE per iteration of one method; the baselines are taken at their
    last iteration, as the paper's table does.
    """
    length = min(len(curves[t][s]) for t in curves for s in SIGNALS)
    for k in range(length):
        at_k = {t: {s: curves[t][s][k] for s in SIGNALS} for t in curves}
        if (
            mean_improvement(at_k, admittance_final) >= PAPER_VS_ADMITTANCE
            and mean_improvement(at_k, cfdl_final) >= PAPER_VS_CFDL_MFAC
        ):
            return k + 1
    return None


def json_safe(value: object) -> object:
    """`value` with every non-finite float replaced by None (JSON has no NaN): e.g. the RMSE
    of an iteration a fault aborted before it logged two samples."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {key: json_safe(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(item) for item in value]
    return value
