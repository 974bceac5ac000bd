"""Calls into ur_rtde that may block or fail, made to end within a deadline.

With the link dying, ur_rtde's non-realtime commands and its disconnect can wait for good
(reconnect loops deaf to Ctrl-C) or raise from inside its threads ("End of file"). A stop must
end in bounded time whatever they do, so each such call runs in a daemon thread that the caller
waits for at most `timeout_s`; a call still running then is abandoned (its thread dies with the
process) and reported, never waited for again.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class CallOutcome:
    """How a bounded call ended: `value` if it returned, else `error` (its first line) or
    `timed_out` (it was still running at the deadline and was abandoned)."""

    value: object = None
    error: str = ""
    timed_out: bool = False

    @property
    def ok(self) -> bool:
        return not self.error and not self.timed_out

    def describe(self, timeout_s: float) -> object:
        """What a stop record shows: the value, or why there is none."""
        if self.timed_out:
            return f"abandoned: no return within {timeout_s:g} s"
        if self.error:
            return f"failed: {self.error}"
        return self.value


_abandoned: list[str] = []  # the calls this process gave up waiting for


def abandoned_calls() -> list[str]:
    """The calls this process abandoned. Even once they return, the ur_rtde they were in is
    left in its reconnect loops, whose threads its destructors wait for at exit; so such a
    process ends by os._exit (apps/cli.py)."""
    return list(_abandoned)


class BoundedCall:
    """fn() started in a daemon thread; `outcome` waits for it until a deadline (several calls
    can run at once and share one)."""

    def __init__(self, fn: Callable[[], object], name: str = "call") -> None:
        self.name = name
        self._box: dict[str, object] = {}
        self._thread = threading.Thread(target=self._run, args=(fn,), name=f"bounded-{name}",
                                        daemon=True)  # fmt: skip
        self._thread.start()

    def _run(self, fn: Callable[[], object]) -> None:
        try:
            self._box["value"] = fn()
        except BaseException as error:  # noqa: BLE001 - reported, the stop goes on
            text = str(error).strip().splitlines()
            self._box["error"] = f"{type(error).__name__}: {text[0] if text else ''}".rstrip(": ")

    def outcome(self, timeout_s: float) -> CallOutcome:
        """How it ended, waiting at most `timeout_s` more (a call still running is abandoned)."""
        self._thread.join(max(timeout_s, 0.0))
        if self._thread.is_alive():
            _abandoned.append(self.name)
            return CallOutcome(timed_out=True)
        if "error" in self._box:
            return CallOutcome(error=str(self._box["error"]))
        return CallOutcome(value=self._box.get("value"))


def call_within(fn: Callable[[], object], timeout_s: float, name: str = "call") -> CallOutcome:
    """Run fn() in a daemon thread and wait at most `timeout_s` for it (see the module)."""
    return BoundedCall(fn, name).outcome(timeout_s)
