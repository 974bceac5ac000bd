"""ReferenceSource: plays the task's reference r(t) = [v_r, x_r, f_r] at the control period.

The reference is a table sampled at the control period (tick i at t = iΔt); the output is a
zero-order hold of the sample of the current tick. It is a C++ TrajectorySource of that hold,
so the per-tick lookup stays out of Python.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial


def min_jerk(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-jerk blend 10s³ - 15s⁴ + 6s⁵ on s in [0, 1] and its derivative d/ds."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2), 30 * s**2 * (1 - s) ** 2


def tick_index(time_s: float, dt: float, n_samples: int) -> int:
    """Index of the control tick at `time_s`, clamped to the table (robust to float rounding)."""
    return min(max(int(round(time_s / dt)), 0), n_samples - 1)


def tick_hold(samples: np.ndarray, dt: float) -> PiecewisePolynomial:
    """Zero-order hold of the rows of `samples` that gives row tick_index(t) at every time t.

    Row i holds on [(i - 1/2)Δt, (i + 1/2)Δt), so a tick time off by rounding still gets its own
    row, and the first and last rows hold before and after the table.
    """
    n = len(samples)
    breaks = (np.arange(n + 1) - 0.5) * dt
    return PiecewisePolynomial.ZeroOrderHold(breaks, np.vstack([samples, samples[-1:]]).T)


class ReferenceSource(Diagram):
    """Output port `reference` (3): r(t) = [v_r, x_r, f_r] of the tick at the current time.

    samples: (n + 1, 3) array, row i is r(iΔt).
    """

    def __init__(self, samples: np.ndarray, control_period_s: float) -> None:
        super().__init__()
        self._samples = np.array(samples, dtype=float)
        if self._samples.ndim != 2 or self._samples.shape[1] != 3:
            raise ValueError(f"reference samples must be (n, 3), got {self._samples.shape}")
        builder = DiagramBuilder()
        table = builder.AddNamedSystem(
            "table", TrajectorySource(tick_hold(self._samples, float(control_period_s)))
        )
        builder.ExportOutput(table.get_output_port(), "reference")
        builder.BuildInto(self)

    @property
    def samples(self) -> np.ndarray:
        return self._samples
