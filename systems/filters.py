"""Zero-phase low-pass filtering (2nd-order Butterworth, forward and backward: scipy's filtfilt),
shared by the learners' Q-filter, the reference recording and the reduced tasks' demonstrations.

scipy.signal is imported on first use, not with this module: it is the slowest import of every
app, and most runs (a fault, the emulator) never filter. A run that must not pause mid-way (the
hardware client: its watchdog keeper needs the GIL between trials) calls `preload()` first."""

from __future__ import annotations

import numpy as np


def preload() -> None:
    """Import scipy.signal now rather than at the first filter (a slow import, under the GIL)."""
    import scipy.signal  # noqa: F401


def zero_phase_lowpass(signal: np.ndarray, dt: float, cutoff_hz: float) -> np.ndarray:
    """`signal` sampled every `dt` s, low-passed at `cutoff_hz` with no phase lag (along its
    first axis). Requires 0 < cutoff_hz < the Nyquist frequency 1 / (2 dt)."""
    from scipy.signal import butter, filtfilt

    b, a = butter(2, cutoff_hz * 2.0 * dt)
    return filtfilt(b, a, signal, axis=0)
