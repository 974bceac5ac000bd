"""The driver's tick record (station/hardware/tick_log.py): the rows of one episode, and whether
its ticks each read exactly one new controller package."""

import numpy as np

from station.hardware import tick_log as tl
from station.hardware.config import HardwareConfig
from station.hardware.ft_drivers import FtSample
from station.hardware.pacing import Pacer
from station.hardware.rtde_status import RtdeReading

PERIOD = 0.008


def _record(log: tl.TickLog, stamp: float, pacer: Pacer) -> None:
    reading = RtdeReading(np.zeros(6), np.zeros(6), np.zeros(6), stamp, 1, 2, True, True)
    sample = FtSample(stamp, 0, 0, np.zeros(6), True)
    log.record(reading, sample, np.zeros(8), 0.0, 0.0, stamp, pacer)


def test_the_rows_since_a_tick_are_that_tick_s_on_even_after_the_ring_wrapped() -> None:
    log, pacer = tl.TickLog(), Pacer(HardwareConfig(pacing="none"), lambda: 0.0)
    for k in range(5):
        _record(log, k * PERIOD, pacer)
    assert log.count == 5
    np.testing.assert_allclose(log.columns(since=3)["rtde_timestamp"], [3 * PERIOD, 4 * PERIOD])
    assert len(log.columns()["rtde_timestamp"]) == 5 and not len(log.columns(since=5)["host_time"])
    for k in range(5, tl.TICK_LOG_ROWS + 7):
        _record(log, k * PERIOD, pacer)
    stamps = log.columns(since=tl.TICK_LOG_ROWS + 4)["rtde_timestamp"]
    newest = np.arange(tl.TICK_LOG_ROWS + 4, tl.TICK_LOG_ROWS + 7) * PERIOD
    np.testing.assert_allclose(stamps, newest)
    # Older than the ring holds: what it still has, oldest first.
    held = log.columns(since=0)["rtde_timestamp"]
    assert len(held) == tl.TICK_LOG_ROWS and held[0] == 7 * PERIOD


def test_a_trial_is_disturbed_by_a_package_read_twice_or_skipped_and_by_nothing_else() -> None:
    regular = np.arange(40) * PERIOD + 123.456
    assert tl.stream_disturbance(regular, PERIOD) == ""
    assert tl.stream_disturbance(regular[:1], PERIOD) == ""
    repeated = np.insert(regular, 10, regular[10])
    assert tl.stream_disturbance(repeated, PERIOD) == (
        "the controller's stream was irregular: 1 tick(s) read no new package, 0 skipped one"
    )
    skipped = np.delete(regular, [5, 20])
    assert "0 tick(s) read no new package, 2 skipped one" in tl.stream_disturbance(skipped, PERIOD)
    np.testing.assert_array_equal(tl.packages_per_tick(skipped[:8], PERIOD), [1, 1, 1, 1, 2, 1, 1])
