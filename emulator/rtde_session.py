"""One RTDE client connection of the emulator: its output and input recipes and its data
stream, published on the physics loop's cycle grid."""

from __future__ import annotations

import math
import queue
import socket
import struct
import threading
import time
from typing import TYPE_CHECKING

from emulator import rtde_protocol as rp

if TYPE_CHECKING:
    from emulator.servers import UrEmulator

#: A package is published at the first physics tick no earlier than half a tick (2 ms) before
#: it is due: at the tick nearest its cycle.
PUBLISH_SLACK_S = 0.001


class RtdeSession:
    """One RTDE client connection: its recipes and its data stream."""

    def __init__(self, emulator: UrEmulator, conn: socket.socket) -> None:
        self.emu = emulator
        self.core = emulator.core
        self.conn = conn
        self._send_lock = threading.Lock()
        self.outputs: dict[int, tuple[list[str], list[str], float]] = {}
        self.inputs: dict[int, tuple[list[str], list[str]]] = {}
        self._streaming = threading.Event()
        self._closed = threading.Event()
        self._streamer: threading.Thread | None = None
        # The output stream's cycle grid (see `publish`), set when the stream starts.
        self._grid_lock = threading.Lock()
        self._grid_start = 0.0
        self._controller_start = 0.0
        self._next_due: dict[int, float] = {}
        self._formats: dict[int, struct.Struct] = {}
        self._outbox: queue.SimpleQueue[tuple[float, bytes]] = queue.SimpleQueue()

    def send(self, message_type: int, payload: bytes = b"") -> None:
        with self._send_lock:
            self.conn.sendall(rp.pack_frame(message_type, payload))

    def close(self) -> None:
        self._closed.set()
        self._streaming.clear()
        self.emu.remove_session(self)
        if self._streamer is not None:
            self._streamer.join(timeout=1.0)

    def handle(self, message_type: int, payload: bytes) -> None:
        if message_type == rp.REQUEST_PROTOCOL_VERSION:
            (version,) = struct.unpack(">H", payload[:2])
            # Only protocol 2 (data packages carry a recipe id), the one ur_rtde asks for.
            self.send(message_type, bytes([1 if version == 2 else 0]))
        elif message_type == rp.GET_URCONTROL_VERSION:
            self.send(message_type, struct.pack(">IIII", *self.core.version))
        elif message_type == rp.CONTROL_PACKAGE_SETUP_OUTPUTS:
            self._setup_outputs(payload)
        elif message_type == rp.CONTROL_PACKAGE_SETUP_INPUTS:
            self._setup_inputs(payload)
        elif message_type == rp.CONTROL_PACKAGE_START:
            self.send(message_type, b"\x01")
            self._start_stream()
        elif message_type == rp.CONTROL_PACKAGE_PAUSE:
            self._streaming.clear()
            self.send(message_type, b"\x01")
        elif message_type == rp.DATA_PACKAGE:
            self._data(payload)
        else:
            self.emu.log(f"RTDE: ignored message type {message_type}")

    def _recipe_types(self, names: list[str], type_of, kind: str) -> tuple[list[str], bool]:
        """The variables' RTDE types ("NOT_FOUND" for unknown ones) and whether all are known."""
        types = [type_of(n) or "NOT_FOUND" for n in names]
        missing = [n for n, t in zip(names, types, strict=True) if t == "NOT_FOUND"]
        if missing:
            self.emu.log(f"RTDE {kind} setup: unknown variables {missing}")
        return types, not missing

    def _setup_outputs(self, payload: bytes) -> None:
        (frequency,) = struct.unpack(">d", payload[:8])
        names = rp.parse_names(payload[8:])
        types, known = self._recipe_types(names, rp.output_type, "output")
        recipe_id = len(self.outputs) + 1 if known else 0
        if known:
            rate = min(frequency, self.core.max_frequency) if frequency > 0 else 0.0
            if rate != frequency:
                self.emu.log(f"RTDE output frequency {frequency:g} Hz limited to {rate:g} Hz")
            self.outputs[recipe_id] = (names, types, rate)
            if self.emu.config.verbose:
                self.emu.log(f"RTDE output recipe {recipe_id} at {rate:g} Hz: {names}")
        self.send(rp.CONTROL_PACKAGE_SETUP_OUTPUTS, bytes([recipe_id]) + ",".join(types).encode())

    def _setup_inputs(self, payload: bytes) -> None:
        names = rp.parse_names(payload)
        types, known = self._recipe_types(names, rp.input_type, "input")
        recipe_id = len(self.inputs) + 1 if known else 0
        if known:
            self.inputs[recipe_id] = (names, types)
        self.send(rp.CONTROL_PACKAGE_SETUP_INPUTS, bytes([recipe_id]) + ",".join(types).encode())

    def _data(self, payload: bytes) -> None:
        if not payload:
            return
        recipe = self.inputs.get(payload[0])
        if recipe is None:
            self.emu.log(f"RTDE: data package for unknown input recipe {payload[0]}")
            return
        names, types = recipe
        flat = rp.recipe_format(types).unpack(payload[1:])
        self.core.on_input(dict(zip(names, rp.unflatten_values(types, flat), strict=True)))

    def _start_stream(self) -> None:
        with self._grid_lock:
            self._next_due = {}  # the grid is anchored at the next physics tick (`publish`)
            self._formats = {
                rid: rp.recipe_format(types) for rid, (_names, types, _rate) in self.outputs.items()
            }
        self._streaming.set()
        self.emu.add_session(self)
        if self._streamer is None:
            self._streamer = threading.Thread(
                target=self._send_delayed, name="emu-rtde-delayed", daemon=True
            )
            self._streamer.start()

    def publish(self, now: float) -> bool:
        """Send every output recipe due by `now` (the emulator's clock), with the state as it
        is; whether any package went out (or was queued).

        The physics loop calls this at the start of each of its ticks, before it steps the arm,
        as a controller publishes its state at the start of a cycle: the packages go out on the
        physics loop's own grid (a thread of their own waited for the controller's lock, which
        the physics step holds, a millisecond or more in contact), on a cycle grid at the
        multiples of the period on the loop's clock, and stamped on that grid: every session's
        packages go out on the same ticks, those the cycles start at (one hold per cycle in
        lock step). A package
        delayed by the latency_jitter fault, and every package after it (in order), goes
        through the session's sender thread instead.
        """
        if not self._streaming.is_set() or self._closed.is_set():
            return False
        sent = False
        with self._grid_lock:
            if not self._next_due:
                start = self._grid_anchor(now)
                self._grid_start, self._controller_start = start, self.core.now() + start - now
                self._next_due = {rid: start for rid in self.outputs}
            for rid, (names, types, rate) in self.outputs.items():
                due = self._next_due.get(rid)
                if rate <= 0 or due is None or due > now + PUBLISH_SLACK_S:
                    continue
                # Like the real controller, stamp packages on the cycle grid, not at send time.
                cycles = round((due - self._grid_start) * rate)
                stamp = self._controller_start + cycles / rate
                self._next_due[rid] = due + 1.0 / rate
                if now - self._next_due[rid] > 0.1:
                    self._next_due[rid] = now + 1.0 / rate  # far behind: resynchronise
                if self.core.fault_active("stale_data") and self._stalls(names):
                    continue
                values = rp.flatten_values(types, self.core.output_values(names, stamp))
                payload = bytes([rid]) + self._formats[rid].pack(*values)
                sent = True
                delay = self.core.jitter_delay()
                if delay > 0 or not self._outbox.empty():
                    self._outbox.put((delay, payload))
                    continue
                try:
                    self.send(rp.DATA_PACKAGE, payload)
                except OSError:
                    self._closed.set()
                    return False
        return sent

    def due(self, now: float) -> bool:
        """Whether `publish(now)` would send a package (one of the recipes' cycles has come)."""
        if not self._streaming.is_set() or self._closed.is_set():
            return False
        with self._grid_lock:
            if not self._next_due:
                rates = any(rate > 0 for _names, _types, rate in self.outputs.values())
                return rates and self._grid_anchor(now) <= now + PUBLISH_SLACK_S
            return any(
                rate > 0 and self._next_due.get(rid, math.inf) <= now + PUBLISH_SLACK_S
                for rid, (_names, _types, rate) in self.outputs.items()
            )

    def _grid_anchor(self, now: float) -> float:
        """Where the cycle grid starts: at the first multiple of the period from `now` on the
        physics loop's clock (its ticks), where the controller's cycles start
        (ControllerCore.start_cycle), every session's on the same ticks: every package falls on
        a tick (at 125 Hz every 4th), the one its cycle starts at."""
        rates = [rate for _names, _types, rate in self.outputs.values() if rate > 0]
        if not rates:
            return now
        return math.ceil(now * max(rates) - 1e-6) / max(rates)

    def _stalls(self, names: list[str]) -> bool:
        """Whether stale data stops this recipe: every one in real time; in lock step only the
        arm's state (the stream a client paces on), so that ur_rtde's control interface keeps
        its status stream through a stale stream that a lock-stepped client, waiting out each
        package, sees only after several waits."""
        return not self.emu.lock_step or "actual_q" in names

    def _send_delayed(self) -> None:
        """The packages the latency_jitter fault holds back, each after its delay, in order."""
        while not self._closed.is_set() and not self.emu._stop.is_set():
            try:
                delay, payload = self._outbox.get(timeout=0.05)
            except queue.Empty:
                continue
            time.sleep(delay)
            try:
                self.send(rp.DATA_PACKAGE, payload)
            except OSError:
                return
