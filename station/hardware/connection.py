"""The connection to one UR controller and its F/T sensor: it owns the ur_rtde handles, the
threads beside the ticks (the idle watchdog keeper, real-time priority) and the stop sequence.

Opened in the driver's initialization event, right before the first tick, because setWatchdog
must be followed by commands within 1/min_frequency. Between episodes nothing ticks; the keeper
kicks the watchdog while the driver is idle (at most `idle_keepalive_s`), so a learner's update
between iterations does not stop the script. The keeper is a Python thread: whatever holds the
GIL longer than the watchdog's slack silences it, so `open()` freezes the objects built so far
out of the garbage collector's reach (`gc.freeze`): a full collection over the whole station
would otherwise hold the GIL, at an arbitrary moment between trials, past that slack.

The stop sequence (servoStop → stopScript → disconnect) runs once, every call bounded
(bounded_call.py), and ends within STOP_BOUND_S; with either link down servoStop and stopScript
are skipped (ur_rtde would block). It never resumes by itself: `reconnect()` is explicit.

Every ur_rtde call, from the ticks, the moves, the tare, the keeper and the stop, is made under
`io_lock`: ur_rtde's command registers are not safe to interleave.
"""

import gc
import math
import os
import threading
import time
import warnings
from collections.abc import Callable

import numpy as np

from station.hardware import ft_drivers as ft
from station.hardware.bounded_call import BoundedCall, call_within
from station.hardware.config import CONTROLLER_RATES_HZ, HardwareConfig
from station.hardware.rtde_link import (
    STOP_CALL_TIMEOUT_S,
    Connector,
    HardwareConnectionError,
    close_rtde,
)
from station.hardware.rtde_status import controller_period, fitting_period
from systems import safety_supervisor as ss

#: The idle keeper kicks the watchdog once the link has been idle this share of its period.
KICK_AFTER_IDLE_SHARE = 0.3


def _thread_ids() -> set[int]:
    """Native ids of this process's threads (Linux; empty elsewhere)."""
    try:
        return {int(tid) for tid in os.listdir("/proc/self/task")}
    except OSError:
        return set()


class RobotConnection:
    """ur_rtde's control and receive interfaces and the F/T source, while open (else None)."""

    def __init__(
        self,
        config: HardwareConfig,
        connector: Connector,
        ft_factory: Callable[[HardwareConfig, object, object], ft.FtSource],
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.config = config
        self._connector = connector
        self._ft_factory = ft_factory
        self.clock = clock
        self.control: object | None = None
        self.receive: object | None = None
        self.ft: ft.FtSource | None = None
        self.io_lock = threading.RLock()
        self.last_io = clock()  # the clock when ur_rtde was last used (the keeper idles from it)
        self.stopped = False
        self.stop_reason = ""
        self.stop_events: list[tuple[str, object]] = []
        self.stop_duration_s = 0.0
        # A stop call that did not return within its bound: its thread may still hold ur_rtde,
        # so the process must not wait for it at exit either.
        self.stop_abandoned = False
        self.stopped_at = math.nan  # perf_counter() when the stop sequence began
        # The status flags the stop latched: what the outputs show from then on.
        self.latched_status = np.zeros(ss.STATUS_SIZE)
        # The last measured joints (robot units), from a tick or a move: what the outputs keep
        # after a stop.
        self.last_joints: tuple[np.ndarray, np.ndarray] | None = None
        self.idle_kicks = 0
        self.detected_controller_period_s = math.nan
        self.keeper: threading.Thread | None = None
        self._keeper_stop = threading.Event()
        # Real-time scheduling of the ticking thread (rt_priority > 0): while it ticks only.
        self._rt_tid: int | None = None  # the thread raised to SCHED_FIFO, None while not
        self._rt_restore: tuple[int, object] | None = None  # its policy and param before
        self.rt_error = ""  # why raising it failed (then it is not tried again)

    @property
    def is_open(self) -> bool:
        return self.control is not None

    @property
    def connected(self) -> bool:
        return self.control is not None and not self.stopped

    def touch(self) -> None:
        """ur_rtde was just used (call under `io_lock`)."""
        self.last_io = self.clock()

    def open(self) -> bool:
        """Open the F/T source and ur_rtde, set the watchdog, check the rate and the first F/T
        sample; False if open already. Everything opened is closed again if a step fails."""
        if self.control is not None:
            return False
        cfg = self.config
        gc.collect()  # before the watchdog runs: what is garbage now goes, the rest is frozen
        gc.freeze()
        threads_before = _thread_ids()
        control, receive = self._connector(cfg)
        # ur_rtde's own threads (receive, control): 1.6.5 leaves them at normal scheduling
        # whatever rt_priority it is given, so raise them here.
        ur_rtde_threads = sorted(_thread_ids() - threads_before)
        try:
            # Right after connecting: without it a crashed client leaves the last command on.
            control.setWatchdog(cfg.watchdog_min_frequency_hz)  # type: ignore[attr-defined]
            self._check_rate(control, receive)
            source = self._ft_factory(cfg, control, receive)
        except BaseException:
            close_rtde(control, receive)
            raise
        try:
            start = getattr(source, "start", None)
            if start is not None:
                start()
            self._wait_first_sample(source, control)
        except BaseException:
            source.close()
            close_rtde(control, receive)
            raise
        self.control, self.receive, self.ft = control, receive, source
        self.last_joints = (
            np.asarray(receive.getActualQ(), dtype=float),  # type: ignore[attr-defined]
            np.asarray(receive.getActualQd(), dtype=float),  # type: ignore[attr-defined]
        )
        self.stopped = False
        self.stop_reason = ""
        self.stop_events = []
        self.latched_status = np.zeros(ss.STATUS_SIZE)
        self.last_io = self.clock()
        self._keeper_stop = threading.Event()
        self.keeper = threading.Thread(target=self._keep_alive, name="ur-watchdog", daemon=True)
        self.keeper.start()
        if cfg.rt_priority > 0:
            # ur_rtde's threads, the watchdog keeper and the F/T receiver do little, but late is
            # a fault (stale data, script stopped, F/T stale): real-time for the whole
            # connection, not only while ticking.
            helpers = [self.keeper, getattr(source, "_thread", None)]
            tids = [t.native_id for t in helpers if t is not None and t.native_id]
            self._raise_threads(ur_rtde_threads + tids)
        return True

    def reopen(self) -> bool:
        """Explicitly connect again after a stop (operator action)."""
        self.stopped = False
        return self.open()

    def _check_rate(self, control: object, receive: object) -> None:
        """The controller streams at its own rate whatever ur_rtde asked for: compare."""
        stamps = [receive.getTimestamp()]  # type: ignore[attr-defined]
        deadline = self.clock() + 0.3
        while len(set(stamps)) < 8 and self.clock() < deadline:
            control.kickWatchdog()  # type: ignore[attr-defined]
            time.sleep(0.0005)
            stamps.append(receive.getTimestamp())  # type: ignore[attr-defined]
        period = fitting_period(stamps, tuple(1.0 / rate for rate in CONTROLLER_RATES_HZ))
        self.detected_controller_period_s = period
        expected = self.config.control_period_s
        if not (abs(period - expected) < 0.25 * expected):
            fastest = controller_period(stamps)  # when no controller's rate fits the stream
            seen = period if math.isfinite(period) else fastest
            seen = f"{1.0 / seen:.0f} Hz" if seen > 0 else "no new data"
            raise HardwareConnectionError(
                f"hardware.controller_rate_hz = {self.config.controller_rate_hz:g} but the "
                f"controller at {self.config.robot_ip} streams at {seen}; accepted: the "
                "controller's own rate (125 CB3, 500 e-Series)"
            )

    def _wait_first_sample(self, source: ft.FtSource, control: object) -> None:
        deadline = self.clock() + self.config.ft_first_sample_timeout_s
        sample = source.latest()
        while not sample.valid and self.clock() < deadline:
            control.kickWatchdog()  # type: ignore[attr-defined]
            time.sleep(0.002)
            sample = source.latest()
        if not sample.valid:
            raise HardwareConnectionError(
                f"hardware.ft_source ({self.config.ft_source.kind}): no valid sample within "
                f"{self.config.ft_first_sample_timeout_s:g} s ({sample.reason})"
            )

    # ---------------------------------------------------------------- threads and priority

    def _keep_alive(self) -> None:
        """Kick the watchdog while no tick runs (between episodes, while the learner updates):
        the controller would otherwise stop the script after 1/min_frequency. It only feeds the
        watchdog; the arm holds its last servoJ target. If this process dies, the kicks stop."""
        frequency = self.config.watchdog_min_frequency_hz
        # Kick after 0.3 of the watchdog's period of idling, polling at a tenth: a loaded
        # machine (or a pause of the GIL's holder) delays this thread by tens of ms, and the kick
        # must still come well before the watchdog's period is out.
        while not self._keeper_stop.wait(0.1 / frequency):
            with self.io_lock:
                if self.stopped or self.control is None or self._keeper_stop.is_set():
                    return
                idle = self.clock() - self.last_io
                if idle > self.config.idle_keepalive_s:
                    # A client that forgot to close(): let the controller's watchdog stop it.
                    return
                if idle > KICK_AFTER_IDLE_SHARE / frequency:
                    self.control.kickWatchdog()  # type: ignore[attr-defined]
                    self.idle_kicks += 1
                    # Between episodes the thread runs the learner: not at real-time priority.
                    self.lower_priority()

    def raise_priority_for_ticks(self) -> None:
        """SCHED_FIFO at `rt_priority` for the thread that ticks (the pacing wait's wake-up is
        then not queued behind other processes), once per run of ticks: lowered again when the
        ticks pause (the idle keeper) and by the stop sequence. (The keeper and the F/T receiver
        thread are raised for the whole connection, in `open`.)"""
        if self._rt_tid is not None or self.config.rt_priority <= 0 or self.rt_error:
            return
        if self.stopped:
            return
        # Under the lock and marked as I/O: the idle keeper must not take this first tick for
        # idling and lower the priority just raised.
        with self.io_lock:
            self.touch()
            tid = threading.get_native_id()
            try:
                restore = (os.sched_getscheduler(0), os.sched_getparam(0))
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.config.rt_priority))
            except (OSError, AttributeError) as err:  # no permission, or not Linux
                self.rt_error = f"rt_priority {self.config.rt_priority}: {err}"
                warnings.warn(
                    f"hardware interface: {self.rt_error}; ticking without it", stacklevel=2
                )
                return
            self._rt_restore, self._rt_tid = restore, tid

    def _raise_threads(self, tids: list[int]) -> None:
        """SCHED_FIFO at `rt_priority` for other threads of this process (by native id)."""
        param = os.sched_param(self.config.rt_priority)
        for tid in tids:
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, param)
            except (OSError, AttributeError) as err:
                self.rt_error = f"rt_priority {self.config.rt_priority}: {err}"
                warnings.warn(f"hardware interface: {self.rt_error}; without it", stacklevel=2)
                return

    def lower_priority(self) -> None:
        """Back to the ticking thread's scheduling before it was raised (from any thread)."""
        tid, restore = self._rt_tid, self._rt_restore
        self._rt_tid = None
        if tid is None or restore is None:
            return
        try:
            os.sched_setscheduler(tid, restore[0], restore[1])  # type: ignore[arg-type]
        except OSError:  # the thread is gone
            pass

    def join_keeper(self, timeout_s: float = 1.0) -> None:
        """Wait for the idle keeper thread to end (after a stop); call without the lock."""
        keeper = self.keeper
        if keeper is not None and keeper is not threading.current_thread():
            keeper.join(timeout=timeout_s)

    # ---------------------------------------------------------------- stopping

    def stop(self, reason: str, status: np.ndarray | None = None) -> None:
        """servoStop (bounded deceleration) → stopScript → disconnect, once; latches the reason
        and the status flags. Safe to call at any time (shutdown, faults)."""
        if self.stopped or self.control is None:
            return
        # The keeper sees the event once it holds the lock, and exits; no join here, since a
        # tick calls this with the lock held.
        self._keeper_stop.set()
        with self.io_lock:
            self._stop_sequence(reason, status)

    def _stop_sequence(self, reason: str, status: np.ndarray | None) -> None:
        if self.stopped or self.control is None:
            return
        started = time.perf_counter()
        self.stopped_at = started
        self.stopped = True
        self.lower_priority()
        self.stop_reason = reason
        latched = np.zeros(ss.STATUS_SIZE) if status is None else np.array(status)
        # We stop the script ourselves: from now on it is not running, whatever the cause.
        latched[ss.PROGRAM_NOT_RUNNING] = 1.0
        self.latched_status = latched
        control, receive, events = self.control, self.receive, []
        # Either side lost counts, and the tick's own LINK_LOST flag: after the emulator closed
        # every connection the control side may still say connected, and servoStop then waits
        # on the dead link for good. Every call is bounded: with the link dying ur_rtde can
        # block in any of them, or raise from its own threads; the controller's watchdog stops
        # the script if ours do not get through.
        link_up = not (status is not None and status[ss.LINK_LOST] > 0.5)
        try:
            connected = call_within(
                lambda: bool(receive.isConnected() and control.isConnected()),  # type: ignore[attr-defined]
                STOP_CALL_TIMEOUT_S["isConnected"], "isConnected",
            )  # fmt: skip
            if link_up and connected.ok and connected.value:
                decel = self.config.safety.stop_deceleration
                for name, call in (
                    ("servoStop", lambda: bool(control.servoStop(decel))),  # type: ignore[attr-defined]
                    ("stopScript", control.stopScript),  # type: ignore[attr-defined]
                ):
                    timeout = STOP_CALL_TIMEOUT_S[name]
                    outcome = call_within(call, timeout, name)
                    events.append((name, outcome.describe(timeout)))
                    self.stop_abandoned |= outcome.timed_out
                    if not outcome.ok:
                        break  # the link is failing: the watchdog stops the script
            else:
                # With a link down ur_rtde's non-realtime commands block (for good); the
                # controller's watchdog stops the script instead.
                why = "link down" if connected.ok else connected.describe(
                    STOP_CALL_TIMEOUT_S["isConnected"])  # fmt: skip
                events.append(("servoStop", f"skipped: {why}"))
                self.stop_abandoned |= connected.timed_out
        finally:
            # The F/T source closes while ur_rtde disconnects: both are cleanup, one deadline.
            ft_close = BoundedCall(self.ft.close, "ft close") if self.ft is not None else None
            closed = close_rtde(control, receive)
            if ft_close is not None:
                timeout = STOP_CALL_TIMEOUT_S["disconnect"]
                closed.append(("ft close", ft_close.outcome(timeout).describe(timeout)))
            events.extend(closed)
            self.stop_abandoned |= any(str(what).startswith("abandoned") for _, what in closed)
            self.control = self.receive = self.ft = None
            self.stop_events = events
            self.stop_duration_s = time.perf_counter() - started
            gc.unfreeze()  # no keeper to protect any more: collect as usual
