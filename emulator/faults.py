"""Fault injection for the loopback UR controller emulator.

A fault is `KIND@TIME[:DURATION]`: TIME seconds after the control script starts, for DURATION
seconds (omitted: until the emulator exits; for `ft_spike` 5 ms). `protective_stop` and
`program_stopped` are latched at TIME (as on a real controller) and cleared only through the
dashboard (`unlock protective stop`, `play`) or a new script upload, so their DURATION is
ignored. Parsing and the "which faults are active now" question are pure functions, testable
without sockets.
"""

import math
from collections.abc import Sequence
from dataclasses import dataclass

FAULT_KINDS: dict[str, str] = {
    "ft_dropout": "the emulated F/T sensor stops sending UDP samples",
    "ft_nan": "F/T samples carry the railed 'no reading' count; actual_TCP_force is NaN",
    "ft_spike": "a large force spike (+400 N Fz) on the F/T sensor and actual_TCP_force",
    "rtde_link_loss": "all RTDE/dashboard/script connections closed, new ones refused",
    "stale_data": "RTDE data packages stop (sockets stay open; in lock step the arm's state only)",
    "protective_stop": "safety_status_bits bit 2 set, program paused, arm stopped",
    "program_stopped": "runtime_state STOPPED (1), arm stopped",
    "latency_jitter": "RTDE data packages delayed by a random 0-20 ms",
}


LATCHED_FAULTS = frozenset({"protective_stop", "program_stopped"})
SPIKE_DEFAULT_DURATION = 0.005


@dataclass(frozen=True)
class FaultSpec:
    """One scheduled fault; `duration` None means until the end of the run."""

    kind: str
    at: float
    duration: float | None = None

    def active(self, script_time: float | None) -> bool:
        """Is the fault on at `script_time` seconds after the script started (None: not yet)?"""
        if script_time is None or script_time < self.at:
            return False
        return self.duration is None or script_time < self.at + self.duration


def parse_fault(text: str) -> FaultSpec:
    """`KIND@TIME[:DURATION]` → FaultSpec; ValueError with an explanation otherwise."""
    kinds = ", ".join(FAULT_KINDS)
    if "@" not in text:
        raise ValueError(f"expected KIND@TIME[:DURATION] with KIND one of {kinds}, got {text!r}")
    kind, _, when = text.partition("@")
    if kind not in FAULT_KINDS:
        raise ValueError(f"unknown fault kind {kind!r}; accepted: {kinds}")
    at_text, _, duration_text = when.partition(":")
    try:
        at = float(at_text)
        duration = float(duration_text) if duration_text else None
    except ValueError:
        raise ValueError(
            f"TIME and DURATION must be seconds (numbers >= 0), got {when!r}"
        ) from None
    bad_duration = duration is not None and (not math.isfinite(duration) or duration <= 0)
    if not math.isfinite(at) or at < 0 or bad_duration:
        raise ValueError(f"TIME must be >= 0 and DURATION > 0 seconds, got {when!r}")
    if kind == "ft_spike" and duration is None:
        duration = SPIKE_DEFAULT_DURATION
    return FaultSpec(kind, at, duration)


def active_faults(faults: Sequence[FaultSpec], script_time: float | None) -> set[str]:
    """Kinds active at `script_time` (seconds since the script started; None: not started)."""
    return {f.kind for f in faults if f.active(script_time)}
