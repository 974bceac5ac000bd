"""The driver's per-tick record: what each tick read, whether it commanded, and how long its
parts took; a ring buffer of fixed size, so a long run costs no memory growth in the loop."""

import numpy as np

from station.hardware import ft_drivers as ft
from station.hardware.pacing import Pacer
from station.hardware.rtde_status import RtdeReading

TICK_LOG_ROWS = 20000  # ring buffer of per-tick records (~160 s at 125 Hz, 40 s at 500 Hz)
TICK_LOG_COLUMNS = (
    "host_time",
    "rtde_timestamp",
    "safety_bits",
    "runtime_state",
    "connected",
    "ft_valid",
    "status_bits",
    "servoj_sent",
    "compute_s",
    "observe_s",
    "wait_start",
    "wait_end",
    "wait_start_cpu",
    "wait_end_cpu",
)
_SENT_COLUMN = TICK_LOG_COLUMNS.index("servoj_sent")
_COMPUTE_COLUMN = TICK_LOG_COLUMNS.index("compute_s")
_STATUS_COLUMN = TICK_LOG_COLUMNS.index("status_bits")


def status_bits(status: np.ndarray) -> int:
    """The raised flags of a station.status vector as one integer (bit i: flag i)."""
    return int(sum(1 << i for i, v in enumerate(status) if v > 0.5))


class TickLog:
    """The newest TICK_LOG_ROWS ticks, by TICK_LOG_COLUMNS."""

    def __init__(self) -> None:
        self._rows = np.full((TICK_LOG_ROWS, len(TICK_LOG_COLUMNS)), np.nan)
        self._count = 0

    def record(
        self,
        reading: RtdeReading,
        sample: ft.FtSample,
        status: np.ndarray,
        compute_s: float,
        observe_s: float,
        at: float,
        pacer: Pacer,
    ) -> int:
        """One tick's row, not sent yet (`sent` fills it in); its index."""
        row = self._count % TICK_LOG_ROWS
        self._rows[row] = (
            at,
            reading.timestamp,
            reading.safety_bits,
            reading.runtime_state,
            float(reading.receive_connected and reading.control_connected),
            float(sample.valid),
            status_bits(status),
            0.0,
            compute_s,
            observe_s,
            pacer.wait_start,
            pacer.wait_end,
            pacer.wait_start_cpu,
            pacer.wait_end_cpu,
        )
        self._count += 1
        return row

    def sent(self, row: int, sent: bool, compute_s: float, status: np.ndarray) -> None:
        """Whether the tick of `row` sent its servoJ, and its compute time up to then; `status`:
        the flags as the send left them (a link found lost by the servoJ is that tick's fault)."""
        self._rows[row, _SENT_COLUMN] = float(sent)
        self._rows[row, _STATUS_COLUMN] = status_bits(status)
        self._rows[row, _COMPUTE_COLUMN] = compute_s

    @property
    def count(self) -> int:
        """Ticks recorded so far (also those the ring buffer no longer holds)."""
        return self._count

    def columns(self, since: int = 0) -> dict[str, np.ndarray]:
        """The records from tick number `since` on (those the buffer still holds), oldest
        first, by column name."""
        held = min(self._count, TICK_LOG_ROWS)
        n = min(self._count - min(since, self._count), held)
        start = self._count % TICK_LOG_ROWS if self._count > TICK_LOG_ROWS else 0
        rows = np.roll(self._rows, -start, axis=0)[held - n : held]
        return {name: rows[:, i] for i, name in enumerate(TICK_LOG_COLUMNS)}


def packages_per_tick(stamps: np.ndarray, period_s: float) -> np.ndarray:
    """How many new controller packages each tick after the first read: the steps of the
    controller's timestamp in control periods (1 on a regular stream; 0 a tick that read its
    package again, 2 or more a tick that skipped some)."""
    return np.round(np.diff(np.asarray(stamps, dtype=float)) / period_s)


def stream_disturbance(stamps: np.ndarray, period_s: float) -> str:
    """'' when every tick of a trial read exactly one new controller package, else one line
    saying how many did not. Such a tick acts on a package a period older or newer than the
    others, so the loop's delay differs there from every other tick's: the trial's errors are
    partly the link's timing, which no schedule of the learner's can repeat or undo."""
    steps = packages_per_tick(stamps, period_s)
    repeated, skipped = int(np.sum(steps == 0)), int(np.sum(steps >= 2))
    if repeated == skipped == 0:
        return ""
    return (
        f"the controller's stream was irregular: {repeated} tick(s) read no new package, "
        f"{skipped} skipped one"
    )


def tick_intervals(log: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The per-tick durations of a tick log (TickLog.columns), s: compute and observe of the
    ticks that sent a servoJ, host_work / host_cpu from one pacing wait's end to the next one's
    start (wall / thread CPU), period between ticks, paced_period between the ends of
    consecutive waits."""
    sent = log["servoj_sent"] > 0.5
    host_work = log["wait_start"][1:] - log["wait_end"][:-1]
    host_cpu = log["wait_start_cpu"][1:] - log["wait_end_cpu"][:-1]
    paced = np.diff(log["wait_end"])
    return {
        "compute": log["compute_s"][sent],
        "observe": log["observe_s"][sent],
        "host_work": host_work[np.isfinite(host_work)],
        "host_cpu": host_cpu[np.isfinite(host_cpu)],
        "period": np.diff(log["host_time"]),
        "paced_period": paced[np.isfinite(paced)],
    }


def tick_stats(log: dict[str, np.ndarray], control_period_s: float) -> dict[str, float]:
    """Per-tick figures, p50/p99/max, in seconds:

    - compute: from the tick's read to its servoJ's return (read, F/T, status, the controllers'
      updates of the tick, the command, servoJ), excluding the pacing wait and the stop sequence;
    - observe: its reading part (controller, F/T, status flags, wrench);
    - host_work: everything the process did between the end of one pacing wait and the start of
      the next (the whole Diagram's tick: the driver, the supervisor, and every other system's
      updates, outputs and publishes), only for consecutive paced ticks, wall time; host_cpu:
      the same interval on the ticking thread's CPU clock (without the time the OS gave to
      other threads and processes);
    - period: host-time step between ticks; paced_period: step between the ends of consecutive
      pacing waits (paced ticks only), and jitter_p99 = p99 of |paced_period - control period|.
    """
    intervals = tick_intervals(log)
    paced = intervals["paced_period"]
    out: dict[str, float] = {"ticks": float(len(log["host_time"]))}
    if paced.size:
        out["jitter_p99"] = float(np.percentile(np.abs(paced - control_period_s), 99))
    for name, values in intervals.items():
        if values.size:
            out[f"{name}_p50"] = float(np.percentile(values, 50))
            out[f"{name}_p99"] = float(np.percentile(values, 99))
            out[f"{name}_max"] = float(values.max())
    return out
