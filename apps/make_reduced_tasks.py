"""Writes the reduced-model data of the paper's four tasks: environment profiles and references.

The profiles follow ../shared/design/PHYSICAL_DATA.md (the "paper" magnitudes: button ≈ 1585 N/m
with a tactile dip, knob over-centre detent τ_pk ≈ 0.2 N·m with end stops, e-stop ≈ 1831 N/m with a
latch bump, reset ≈ 0.09 N·m/rad). Each reference is a demonstration: a smooth stroke through the
switch sampled at 1 kHz, the force the switch gives back along it, both filtered zero-phase
(scipy.signal.filtfilt) as the paper filters its recorded curves. The task YAML files that use
these CSVs are written by hand. Run: `python -m apps.make_reduced_tasks`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.signal import butter, filtfilt

from station.tasks import TASKS_DIR

RATE_HZ = 1000.0

# (position, resistance) points; resistance < 0 means the switch assists the motion.
MM = 1e-3
PROFILES = {
    "press_auto_reset": [
        (-1.0 * MM, 0.0),
        (0.0, 0.0),
        (0.5 * MM, 0.85),
        (1.0 * MM, 1.65),
        (1.5 * MM, 2.4),
        (2.0 * MM, 3.1),
        (2.4 * MM, 3.7),
        (2.6 * MM, 3.45),
        (2.8 * MM, 3.9),
        (3.2 * MM, 4.6),
        (3.6 * MM, 5.3),
        (4.3 * MM, 6.5),
        (4.5 * MM, 30.0),
    ],
    "press_estop": [
        (-1.0 * MM, 0.0),
        (0.0, 0.0),
        (1.0 * MM, 1.7),
        (2.0 * MM, 3.5),
        (3.0 * MM, 5.4),
        (3.5 * MM, 6.5),
        (3.7 * MM, 7.6),
        (3.9 * MM, 6.6),
        (4.2 * MM, 7.2),
        (4.5 * MM, 25.0),
    ],
    "reset_estop": [
        (-0.1, 0.0),
        (0.0, 0.0),
        (0.2, 0.018),
        (0.4, 0.036),
        (0.55, 0.05),
        (0.61, 0.055),
        (0.7, 0.3),
    ],
}
KNOB_PEAK_NM = 0.2
STOP_STIFFNESS_NM_PER_RAD = 5.0

# Stroke of each demonstration: (time_s, position) way-points joined by minimum-jerk segments.
STROKES = {
    "press_auto_reset": [
        (0.0, 0.0),
        (0.2, 0.0),
        (0.9, 3.2 * MM),
        (1.2, 3.2 * MM),
        (1.9, 0.0),
        (2.0, 0.0),
    ],
    "twist_gear_knob": [(0.0, 0.0), (0.2, 0.0), (1.7, np.pi / 2), (3.0, np.pi / 2)],
    "press_estop": [
        (0.0, 0.0),
        (0.2, 0.0),
        (1.0, 4.0 * MM),
        (1.3, 4.0 * MM),
        (1.9, 0.0),
        (2.0, 0.0),
    ],
    "reset_estop": [(0.0, 0.0), (0.2, 0.0), (1.2, 0.61), (1.5, 0.61), (2.3, 0.0), (2.5, 0.0)],
}


def knob_profile() -> list[tuple[float, float]]:
    """Over-centre detent τ = τ_pk sin(4θ) between the end stops at 0 and 90°."""
    theta = np.linspace(0.0, np.pi / 2, 46)
    points = [(-0.05, -0.05 * STOP_STIFFNESS_NM_PER_RAD)]
    points += [(float(t), float(KNOB_PEAK_NM * np.sin(4.0 * t))) for t in theta]
    points.append((np.pi / 2 + 0.05, 0.05 * STOP_STIFFNESS_NM_PER_RAD))
    return points


def minimum_jerk(t: np.ndarray, waypoints: list[tuple[float, float]]) -> np.ndarray:
    x = np.zeros_like(t)
    for (t0, x0), (t1, x1) in zip(waypoints[:-1], waypoints[1:], strict=True):
        inside = (t >= t0) & (t <= t1)
        s = (t[inside] - t0) / (t1 - t0)
        x[inside] = x0 + (x1 - x0) * (10 * s**3 - 15 * s**4 + 6 * s**5)
    return x


def demonstration(name: str, profile: np.ndarray) -> np.ndarray:
    """(t, v, x, f) of a demonstration through the switch, as a slow recorded stroke would give.

    The position is filtered at 15 Hz; the force is what the switch gives back along it, recorded
    with sensor noise (0.1 % of its peak, seeded) and filtered at 30 Hz — so the reference is
    slightly inconsistent with the profile, as a real filtered recording is.
    """
    waypoints = STROKES[name]
    t = np.arange(0.0, waypoints[-1][0] + 0.5 / RATE_HZ, 1.0 / RATE_HZ)
    b, a = butter(2, 15.0, fs=RATE_HZ)
    x = filtfilt(b, a, minimum_jerk(t, waypoints))
    f = -np.interp(x, profile[:, 0], profile[:, 1])
    rng = np.random.default_rng(sorted(STROKES).index(name))
    recorded = f + rng.normal(0.0, 1e-3 * np.max(np.abs(f)), len(f))
    b, a = butter(2, 30.0, fs=RATE_HZ)
    return np.column_stack([t, np.gradient(x, t), x, filtfilt(b, a, recorded)])


def write_task_data(directory: Path = TASKS_DIR) -> None:
    for name in STROKES:
        profile = np.array(knob_profile() if name == "twist_gear_knob" else PROFILES[name])
        np.savetxt(
            directory / f"{name}_profile.csv",
            profile,
            delimiter=",",
            header="position,force",
            comments="",
            fmt="%.9g",
        )
        np.savetxt(
            directory / f"{name}_reference.csv",
            demonstration(name, profile),
            delimiter=",",
            header="t_s,v,x,f",
            comments="",
            fmt="%.9g",
        )


if __name__ == "__main__":
    write_task_data()
