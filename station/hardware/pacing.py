"""When a driver tick starts: on the controller's stream of state packages, or on a grid of the
host's clock.

With `pacing: rtde_stream` (the default) each tick starts when the controller's next state
package is in (its timestamp moved on; slept towards, then polled), so the loop runs on the
controller's clock: every tick reads exactly one new package and commands right after it, at the
same delay every tick and every trial, which a learner that models the loop needs (UR's ROS
driver paces on the stream the same way). With `pacing: wait_period` each tick starts with
ur_rtde's waitPeriod on the previous tick's initPeriod, a fixed grid of the host's clock: near
the packages' phase, or as the two clocks drift, some ticks read a package twice and others miss
one. Either way the Simulator needs no real-time rate, and the waits release the GIL, so the F/T
receiver thread keeps stamping packets. Waiting is not I/O: it runs outside the connection's
lock, so the idle keeper never queues behind it.
"""

import math
import time
from collections.abc import Callable

from station.hardware.config import HardwareConfig

#: `pacing: rtde_stream`: how often the wait looks at the controller's timestamp (time.sleep
#: wakes late by the scheduler's slack, so a new package is seen a few polls after it lands),
#: from how long before the next package is due (it sleeps until then), and the longest wait, in
#: control periods: room for a package up to half a period late.
STREAM_POLL_S = 0.0001
STREAM_POLL_AHEAD_S = 0.001
STREAM_WAIT_PERIODS = 1.5
#: `emulator_lock_step`: the longest a tick waits for its package (s), longer than the
#: emulator's hold (LOCK_STEP_HOLD_S), so that a client stalled by the machine is waited for by
#: the emulator rather than ticking on an old package.
LOCK_STEP_PACKAGE_WAIT_S = 0.3


class Pacer:
    """One driver's pacing. `wait` before each tick; `reset` at an episode's start. After a
    wait, `wait_start` / `wait_end` (clock) and `wait_start_cpu` / `wait_end_cpu` (the ticking
    thread's CPU clock) say when it ran; NaN for a tick that was not paced (an episode's first:
    its wait is no control period)."""

    def __init__(self, config: HardwareConfig, clock: Callable[[], float]) -> None:
        self._dt = config.control_period_s
        self._pacing = config.pacing
        self._lock_step = config.emulator_lock_step
        self._clock = clock
        self._t_cycle: object | None = None
        self._stream_ticked = False  # rtde_stream: a tick of this episode has run
        self._package_seen_at = -math.inf  # host time a new package was first seen
        self.wait_start = self.wait_end = math.nan
        self.wait_start_cpu = self.wait_end_cpu = math.nan

    def reset(self) -> None:
        self._t_cycle = None
        self._stream_ticked = False

    def wait(self, control: object, receive: object, last_timestamp: float | None) -> None:
        """Until this tick may start (`pacing`); `last_timestamp` is the last tick's package."""
        self.clear_waits()
        if self._pacing == "rtde_stream":
            self._wait_for_package(receive, last_timestamp)
            if not self._stream_ticked:
                # An episode's first tick also waits for a new package, but its wait is no
                # control period (as with waitPeriod, whose first tick does not wait).
                self.clear_waits()
            self._stream_ticked = True
        elif self._pacing == "wait_period":
            if self._t_cycle is not None:
                self.wait_start_cpu = time.thread_time()
                self.wait_start = self._clock()
                control.waitPeriod(self._t_cycle)  # type: ignore[attr-defined]
                self.wait_end = self._clock()
                self.wait_end_cpu = time.thread_time()
            self._t_cycle = control.initPeriod()  # type: ignore[attr-defined]

    def clear_waits(self) -> None:
        """No wait this tick (not paced, or not connected)."""
        self.wait_start = self.wait_end = math.nan
        self.wait_start_cpu = self.wait_end_cpu = math.nan

    def _wait_for_package(self, receive: object, last: float | None) -> None:
        """Until the controller's timestamp has moved on from the last tick's (its next state
        package is in: ur_rtde's receive thread stores it), polled every STREAM_POLL_S from
        STREAM_POLL_AHEAD_S before the package is due, or at most STREAM_WAIT_PERIODS control
        periods: a late package then leaves this tick on the old one, which the frozen-clock
        and data-delay checks count as on any pacing."""
        self.wait_start_cpu = time.thread_time()
        self.wait_start = self._clock()
        longest = LOCK_STEP_PACKAGE_WAIT_S if self._lock_step else STREAM_WAIT_PERIODS * self._dt
        deadline = self.wait_start + longest
        # The next package is due a period after the last one came in: sleep until shortly
        # before that, so that the polling (a wake-up each) covers the last STREAM_POLL_AHEAD_S.
        # In lock step it comes when the emulator has stepped: polled from the start.
        doze = self._package_seen_at + self._dt - STREAM_POLL_AHEAD_S - self.wait_start
        if doze > 0.0 and not self._lock_step:
            time.sleep(min(doze, self._dt))
        stamp, polled = self.poll_package(receive, last, deadline)
        self.wait_end = self._clock()
        self.wait_end_cpu = time.thread_time()
        # Only a package that came in while polling tells when packages come; one that was in
        # already (a late tick) does not, and the next wait then polls from its start.
        arrived = polled and stamp != last
        self._package_seen_at = self.wait_end if arrived else -math.inf

    def poll_package(
        self, receive: object, last: float | None, deadline: float
    ) -> tuple[float, bool]:
        """The controller's timestamp once it has moved on from `last` (polled every
        STREAM_POLL_S), or at `deadline`; and whether it was polled for at all."""
        polled = False
        stamp = receive.getTimestamp()  # type: ignore[attr-defined]
        while stamp == last and self._clock() < deadline:
            polled = True
            time.sleep(STREAM_POLL_S)
            stamp = receive.getTimestamp()  # type: ignore[attr-defined]
        return stamp, polled

    def next_package(self, receive: object, last: float) -> float:
        """The timestamp of the package after `last`, or after LOCK_STEP_PACKAGE_WAIT_S (the
        check after it sees a stopped controller)."""
        return self.poll_package(receive, last, self._clock() + LOCK_STEP_PACKAGE_WAIT_S)[0]


#: Lock step: the package timestamps' modulus in servoJ's speed argument (s), within the range
#: ur_rtde accepts for it ([0, 3.14]); packages a modulus apart never wait for the same answer.
LOCK_STEP_TAG_MODULUS_S = 3.0


#: Lock step: servoJ's `acceleration`, which a UR does not use either, names the episode a
#: tick's command belongs to: 1 + episode × this (0 between episodes, e.g. while homing), so
#: that the emulator draws that trial's sensor noise as the simulated station does.
LOCK_STEP_EPISODE_TAG_STEP = 1e-4


def servoj_acceleration(config: HardwareConfig, episode: int | None) -> float:
    """servoJ's `acceleration` argument: 0, or against a lock-stepped emulator during an
    episode its number (LOCK_STEP_EPISODE_TAG_STEP)."""
    if not config.emulator_lock_step or episode is None:
        return 0.0
    return 1.0 + episode * LOCK_STEP_EPISODE_TAG_STEP


def servoj_speed(config: HardwareConfig, stamp: float | None) -> float:
    """servoJ's `speed` argument, which a UR does not use: 0, or against a lock-stepped
    emulator (`emulator_lock_step`) the timestamp of the state package the command answers
    (modulo LOCK_STEP_TAG_MODULUS_S), by which the emulator pairs each command with its
    package (emulator/controller.py, `hold_for_answer`)."""
    if not config.emulator_lock_step or stamp is None:
        return 0.0
    return float(stamp) % LOCK_STEP_TAG_MODULUS_S
