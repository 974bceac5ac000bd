"""ReferenceSource: plays the task's reference r(t) = [v_r, x_r, f_r] at the control period.

The reference is a table sampled at the control period (tick i at t = iΔt); the output is a
zero-order hold of the sample of the current tick, so the per-tick cost is one index lookup.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, Context, LeafSystem


def tick_index(time_s: float, dt: float, n_samples: int) -> int:
    """Index of the control tick at `time_s`, clamped to the table (robust to float rounding)."""
    return min(max(int(round(time_s / dt)), 0), n_samples - 1)


class ReferenceSource(LeafSystem):
    """Output port `reference` (3): r(t) = [v_r, x_r, f_r] of the tick at the current time.

    samples: (n + 1, 3) array, row i is r(iΔt).
    """

    def __init__(self, samples: np.ndarray, control_period_s: float) -> None:
        super().__init__()
        self._samples = np.array(samples, dtype=float)
        if self._samples.ndim != 2 or self._samples.shape[1] != 3:
            raise ValueError(f"reference samples must be (n, 3), got {self._samples.shape}")
        self._dt = float(control_period_s)
        self.DeclareVectorOutputPort(
            "reference", 3, self._calc, prerequisites_of_calc={self.time_ticket()}
        )

    @property
    def samples(self) -> np.ndarray:
        return self._samples

    def _calc(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(
            self._samples[tick_index(context.get_time(), self._dt, len(self._samples))]
        )
