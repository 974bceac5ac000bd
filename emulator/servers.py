"""Socket servers of the loopback UR controller emulator (all bound to one loopback address,
127.0.0.1 unless configured: several emulators on one machine each take an address of their own).

RTDE on TCP 30004, the dashboard on TCP 29999, the script port on TCP 30003 and a simulated
F/T sensor on UDP 49152 (an OptoForce Ethernet DAQ or an ATI Net F/T's RDT), plus the physics
thread that steps the arm. Each server is a plain thread around blocking sockets with short
timeouts, so `stop()` is prompt.

A servoJ is executed from the start of the controller's next cycle, as on a UR (its controller
reads the registers once per cycle): the command computed from package k moves the arm from
package k + 1 on, one control period of dead time, which the simulated station's rig models the
same way (station/station_rig.py, `next_cycle`). In real time a UR's cycles are a fixed grid of
the host's clock, so a client always has a whole period to answer a package; the emulator's
cycles are the physics loop's ticks, which run late behind a slow contact solve and then catch
up: a cycle must not begin before a streaming client has had that period since the last package
went out (`ControllerCore.wait_for_answer`), or its command, in time for a UR, acts a cycle late.
More than a period behind (a contact solve slower than real time) the loop catches up without
waiting, or a client pacing on the packages would hold it back and the lag would grow until the
client's staleness checks stop it; such cycles may leave a command late.

In lock step (`EmulatorConfig.lock_step`) the controller's clock is the physics' own (ticks
times the tick), no state package goes out before the servoJ answering the one before it has
arrived (the client names the package it answers in servoJ's unused speed argument), so the
client's ticks are the controller's cycles, each reading the next package and answering it,
however slow either process runs; the F/T sensor's sample goes out from the physics loop just
before the package of its cycle, one per cycle. A client that stops streaming, or is stopped,
is waited for at most LOCK_STEP_HOLD_S, after which the physics runs on at real time. Fault
times then count only the lock-stepped time (the client's ticks), so that a fault lands in the
same tick of the same trial whatever the host took for the pauses between them; once on, a fault
runs its duration on the controller's clock. Dry runs and tests on a loaded machine use it; its
clock is not the host's, so a client must not judge the data's lateness by the host clock
(`hardware_interface.emulator_lock_step`).
"""

from __future__ import annotations

import contextlib
import math
import socket
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from emulator import rtde_protocol as rp
from emulator.arm import EmulatedArm, KinematicArm, base_wrench_to_tcp_frame
from emulator.controller import (
    RUNTIME_PAUSED,
    RUNTIME_PLAYING,
    ControllerConfig,
    ControllerCore,
    script_complete,
)
from emulator.faults import FaultSpec
from emulator.ft_sensor import (
    FT_PROTOCOLS,
    OPTOFORCE_ETHERNET,
    FtStream,
    encode_sample,
    ft_request_action,
)
from emulator.rtde_session import RtdeSession
from station.hardware.ft_drivers import AtiNetFtConfig, OptoForceEthernetConfig

LOOPBACK = "127.0.0.1"
#: The emulator's own dashboard command (no UR knows it), optionally followed by "for TASK":
#: what an operator does to a real box between trials, every switch back to the start state of
#: that task (PlantArm.reset_switches).
RESET_SWITCHES_COMMAND = "emulator reset switch box"
#: The clocks the fault times may count (EmulatorConfig.fault_clock).
FAULT_CLOCKS = ("script", "stream")
#: Lock step: the longest a state package waits for the servoJ answering the one before it (s):
#: longer than a loaded machine stalls a client, short enough that the end of a client's stream
#: costs little.
LOCK_STEP_HOLD_S = 0.25


class SimulatedClock:
    """A clock of the lock-stepped emulator, in seconds: the controller's (every physics tick)
    or the fault schedule's (the ticks lock-stepped with a client). Written by the physics
    thread only; a float read is atomic."""

    def __init__(self) -> None:
        self.seconds = 0.0

    def __call__(self) -> float:
        return self.seconds


def send_reset_switches(
    task: str = "", host: str = LOOPBACK, port: int = 29999, timeout_s: float = 2.0
) -> str:
    """Ask the emulator on `host` to reset its switch box to the start state of `task`
    (default: its scenario's); its reply."""
    with socket.create_connection((host, port), timeout=timeout_s) as sock:
        stream = sock.makefile("rw", newline="\n")
        stream.readline()  # the banner
        stream.write(RESET_SWITCHES_COMMAND + (f" for {task}" if task else "") + "\n")
        stream.flush()
        return stream.readline().strip()


@dataclass
class EmulatorConfig:
    """Ports and rates of the emulator. The RTDE, dashboard and script ports are those ur_rtde
    hard-codes; the F/T sensor's protocol, port and scale are those of the client's ft_source
    (`serving`)."""

    controller: ControllerConfig = field(default_factory=ControllerConfig)
    #: The loopback address every server binds (ur_rtde's ports are fixed, so a second emulator
    #: on the machine needs another address of 127.0.0.0/8).
    host: str = LOOPBACK
    rtde_port: int = 30004
    dashboard_port: int = 29999
    script_port: int = 30003
    ft_port: int = 49152
    serve_ft: bool = True
    ft_protocol: str = OPTOFORCE_ETHERNET
    # Samples at 1000/speed Hz: the OptoForce 'speed' setting, until the client sets another (an
    # ATI Net F/T streams at the RDT rate set on its web page; the emulator uses this one).
    ft_speed: int = 2
    ft_counts_per_force: float = 10000.0
    ft_counts_per_torque: float = 100000.0
    verbose: bool = False
    lock_step: bool = False
    #: The clock of the fault times in real time: "script" (seconds since the script started)
    #: or "stream" (only the seconds a client streams servoJ, its trials and moves, and a fault
    #: once on: a fault then lands at the same point of a trial however long the learning
    #: between trials takes). Lock step always counts the lock-stepped seconds, a stream too.
    fault_clock: str = "script"

    def serving(self, source: OptoForceEthernetConfig | AtiNetFtConfig) -> EmulatorConfig:
        """This configuration, serving the sensor `source` describes: its protocol, port and
        counts per N and N·m (a client decodes with its own, so they must be the same)."""
        return replace(
            self,
            serve_ft=True,
            ft_protocol=source.kind,
            ft_port=source.port,
            ft_counts_per_force=source.counts_per_force,
            ft_counts_per_torque=source.counts_per_torque,
        )


def _listen_tcp(host: str, port: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.listen(8)
    sock.settimeout(0.1)
    return sock


class _Connections:
    """Open client sockets, so a link-loss fault can cut them all."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._socks: set[socket.socket] = set()

    def add(self, sock: socket.socket) -> None:
        with self._lock:
            self._socks.add(sock)

    def discard(self, sock: socket.socket) -> None:
        with self._lock:
            self._socks.discard(sock)

    def close_all(self) -> None:
        with self._lock:
            socks, self._socks = list(self._socks), set()
        for sock in socks:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
            with contextlib.suppress(OSError):
                sock.close()


class UrEmulator:
    """The whole emulator. `start()` spawns the threads, `stop()` joins them.

    `wrench_fn` feeds the simulated F/T sensor, in the sensor frame as the sensor would report
    it; the default is the arm's `tcp_force()` re-expressed in the TCP's axes.
    """

    def __init__(
        self,
        arm: EmulatedArm | None = None,
        config: EmulatorConfig | None = None,
        faults: Sequence[FaultSpec] = (),
        wrench_fn: Callable[[], Sequence[float]] | None = None,
        log: Callable[[str], None] | None = None,
    ) -> None:
        self.config = config or EmulatorConfig()
        self.arm = arm if arm is not None else KinematicArm()
        self._log_fn = log or self._default_log
        self.lock_step = self.config.lock_step
        quiet = getattr(self.arm, "end_trial", None)
        if self.lock_step and quiet is not None:
            quiet()  # no sensor noise before the client's first trial (PlantArm.end_trial)
        self._sim_clock = SimulatedClock() if self.lock_step else None
        if self.config.fault_clock not in FAULT_CLOCKS:
            raise ValueError(
                f"EmulatorConfig.fault_clock = {self.config.fault_clock!r}; accepted: "
                + ", ".join(FAULT_CLOCKS)
            )
        on_stream = self.lock_step or self.config.fault_clock == "stream"
        self._stepped_clock = SimulatedClock() if on_stream else None
        self.now = self._sim_clock or time.perf_counter
        self.core = ControllerCore(
            self.arm,
            self.config.controller,
            faults,
            clock=self._sim_clock or time.monotonic,
            log=self._log_fn,
            fault_clock=self._stepped_clock,
        )
        self._ft_stream = FtStream(self.config.ft_speed)
        self._ft_sock: socket.socket | None = None
        self._wrench_fn = wrench_fn
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._connections = _Connections()
        self._sessions_lock = threading.Lock()
        self._sessions: list[RtdeSession] = []
        self._link_was_down = False
        self.ft_samples_sent = 0

    def _default_log(self, message: str) -> None:
        print(f"[emulate_ur {time.strftime('%H:%M:%S')}] {message}", file=sys.stderr, flush=True)

    def log(self, message: str) -> None:
        self._log_fn(message)

    # ---------------------------------------------------------------- lifecycle

    def start(self) -> None:
        cfg = self.config
        if cfg.serve_ft and cfg.ft_protocol not in FT_PROTOCOLS:
            raise ValueError(
                f"EmulatorConfig.ft_protocol = {cfg.ft_protocol!r}; accepted: "
                + ", ".join(FT_PROTOCOLS)
            )
        # Bind everything first so a port clash fails before any thread runs.
        listeners = [
            (_listen_tcp(cfg.host, cfg.rtde_port), self._serve_rtde, "rtde"),
            (_listen_tcp(cfg.host, cfg.dashboard_port), self._serve_dashboard, "dashboard"),
            (_listen_tcp(cfg.host, cfg.script_port), self._serve_script, "script"),
        ]
        for listener, handler, name in listeners:
            self._spawn(self._accept_loop, name, listener, handler)
        if cfg.serve_ft:
            ft_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            ft_sock.bind((cfg.host, cfg.ft_port))
            ft_sock.settimeout(0.001)
            self._spawn(self._serve_ft, "ft", ft_sock)
        self._spawn(self._physics_loop, "physics")
        self.log(
            f"UR controller {cfg.controller.controller_version} emulator on {cfg.host}: RTDE "
            f"{cfg.rtde_port}, dashboard {cfg.dashboard_port}, script {cfg.script_port}"
            + (f", F/T {cfg.ft_protocol} UDP {cfg.ft_port}" if cfg.serve_ft else "")
        )

    def stop(self) -> None:
        self._stop.set()
        self._connections.close_all()
        for thread in self._threads:
            thread.join(timeout=2.0)
        periods = self.core.servoj_periods()
        if periods.size:
            self.log(
                f"servoJ packages received: {periods.size + 1}, interval mean "
                f"{periods.mean() * 1e3:.3f} ms, std {periods.std() * 1e3:.3f} ms, "
                f"max {periods.max() * 1e3:.3f} ms"
            )
            self.log(self.core.cycle_timing.summary())

    def run(self, duration: float | None = None) -> None:
        """Run in the foreground until `duration` elapses (None: until interrupted)."""
        self.start()
        deadline = None if duration is None else time.monotonic() + duration
        try:
            while not self._stop.is_set():
                if deadline is not None and time.monotonic() >= deadline:
                    break
                time.sleep(0.05)
        finally:
            self.stop()

    def _spawn(self, target: Callable[..., None], name: str, *args: object) -> None:
        thread = threading.Thread(target=target, args=args, name=f"emu-{name}", daemon=True)
        thread.start()
        self._threads.append(thread)

    def link_down(self) -> bool:
        return self.core.fault_active("rtde_link_loss")

    def add_session(self, session: RtdeSession) -> None:
        with self._sessions_lock:
            if session not in self._sessions:
                self._sessions.append(session)

    def remove_session(self, session: RtdeSession) -> None:
        with self._sessions_lock:
            if session in self._sessions:
                self._sessions.remove(session)

    # ---------------------------------------------------------------- physics

    def _physics_loop(self) -> None:
        dt = self.config.controller.tick_s
        lock_step = self.lock_step
        cycle = 1.0 / self.core.max_frequency
        held_at = -math.inf  # the emulator's time of the last package a servoJ answered
        servoj_seen, servoj_at = self.core.servoj_count, -math.inf  # real time: the last servoJ
        was_lock_stepped = False
        # The cycle (counted in cycle periods on the emulator's clock, the packages' grid) the
        # last tick was in, and the emulator's time of the last package that went out.
        last_cycle, last_package_at = -1, -math.inf
        # Real time: when the last package went out (host clock) and the servoJs received then.
        package_sent_at, servojs_at_package, servojs_at_package_before = -math.inf, 0, 0
        next_tick = time.perf_counter()
        ticks = 0
        while not self._stop.is_set():
            with self._sessions_lock:
                sessions = list(self._sessions)
            # The loop's own time, on which packages go out and cycles start: in lock step the
            # simulated clock; in real time its ticks × dt, so that a package and its cycle's
            # start fall on the same tick, and every cycle holds the same ticks, whatever the
            # host's jitter does to the instant a tick runs.
            now = self.now() if lock_step else ticks * dt
            ticks += 1
            if lock_step and any(session.due(now) for session in sessions):
                # Nothing of this cycle goes out before the client has answered the last one.
                if math.isfinite(last_package_at) and self.core.hold_for_answer(
                    last_package_at, LOCK_STEP_HOLD_S
                ):
                    held_at = now
                self._send_ft(now)
            # A cycle starts: the servoJ answering the last one's package is executed, before
            # this cycle's package goes out (an answer to it, however soon it comes, is the next
            # cycle's command, not this one's).
            cycle_index = math.floor(now / cycle + 1e-6)
            if cycle_index != last_cycle:
                last_cycle = cycle_index
                if (
                    not lock_step
                    and servojs_at_package > servojs_at_package_before
                    and time.perf_counter() - next_tick <= cycle
                ):
                    # A client that answered the package before this one streams: within a
                    # period of the host's clock, give it its period to answer the last one.
                    self.core.wait_for_answer(servojs_at_package, package_sent_at + cycle)
                self.core.start_cycle()
            published = False
            for session in sessions:
                published = session.publish(now) or published
            if published:
                last_package_at = now
                package_sent_at = time.perf_counter()
                servojs_at_package_before = servojs_at_package
                servojs_at_package = self.core.servoj_count
            try:
                self.core.tick(dt)
            except Exception as err:  # the arm's model failed: no data from here on
                self.log(f"the arm's physics failed ({err}): the emulator stops")
                self._stop.set()
                break
            lock_stepped = now - held_at < cycle - 1e-9
            if lock_step and self.config.verbose and lock_stepped != was_lock_stepped:
                what = "lock-stepped with a streaming client" if lock_stepped else "free-running"
                self.log(f"{what} from script time {self.core.script_time()}")
            was_lock_stepped = lock_stepped
            if self._sim_clock is not None:
                self._sim_clock.seconds += dt
            if self._stepped_clock is not None:
                # A fault once on runs its course on the controller's clock (stale data holds
                # no package, so nothing is lock-stepped while it lasts). In real time a stream
                # is a servoJ within the last two cycles.
                with self.core.lock:
                    faulted = bool(self.core.active())
                    if self.core.servoj_count != servoj_seen:
                        servoj_seen, servoj_at = self.core.servoj_count, now
                streaming = lock_stepped if lock_step else now - servoj_at < 2.0 * cycle
                self._stepped_clock.seconds += dt if streaming or faulted else 0.0
            down = self.link_down()
            if down and not self._link_was_down:
                self.log("fault rtde_link_loss: closing all controller connections")
                self._connections.close_all()
            self._link_was_down = down
            if lock_stepped:
                # Lock-stepped with a streaming client: the next package as soon as the physics
                # has reached it. Real time again from the first cycle without an answer (the
                # stream ended, or no package went out).
                next_tick = time.perf_counter()
                continue
            next_tick += dt
            delay = next_tick - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.1:
                next_tick = time.perf_counter()  # fell far behind: do not try to catch up

    # ---------------------------------------------------------------- TCP plumbing

    def _accept_loop(
        self, listener: socket.socket, handler: Callable[[socket.socket], None]
    ) -> None:
        with listener:
            while not self._stop.is_set():
                try:
                    conn, _addr = listener.accept()
                except TimeoutError:
                    continue
                except OSError:
                    return
                if self.link_down():
                    conn.close()  # the 'cable' is out: refuse
                    continue
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                conn.settimeout(0.1)
                self._connections.add(conn)
                self._spawn(self._guarded, handler.__name__, handler, conn)

    def _guarded(self, handler: Callable[[socket.socket], None], conn: socket.socket) -> None:
        try:
            handler(conn)
        except OSError:
            pass  # peer gone or link-loss fault: the connection just ends
        finally:
            self._connections.discard(conn)
            with contextlib.suppress(OSError):
                conn.close()

    def _recv(self, conn: socket.socket) -> bytes | None:
        """Next chunk; b'' on timeout, None when closed."""
        try:
            data = conn.recv(65536)
        except TimeoutError:
            return b""
        return data if data else None

    # ---------------------------------------------------------------- RTDE

    def _serve_rtde(self, conn: socket.socket) -> None:
        splitter = rp.FrameSplitter()
        session = RtdeSession(self, conn)
        try:
            while not self._stop.is_set():
                data = self._recv(conn)
                if data is None:
                    return
                for message_type, payload in splitter.feed(data):
                    session.handle(message_type, payload)
        finally:
            session.close()

    # ---------------------------------------------------------------- dashboard

    def _serve_dashboard(self, conn: socket.socket) -> None:
        conn.sendall(b"Connected: Universal Robots Dashboard Server\n")
        buffer = b""
        while not self._stop.is_set():
            data = self._recv(conn)
            if data is None:
                return
            buffer += data
            while b"\n" in buffer:
                line, buffer = buffer.split(b"\n", 1)
                reply = self.dashboard_reply(line.decode("utf-8", errors="replace").strip())
                conn.sendall(reply.encode() + b"\n")
                if reply == "Disconnected":
                    return

    def dashboard_reply(self, command: str) -> str:
        """Answer of the dashboard server to one command line."""
        core = self.core
        lowered = command.lower()
        if lowered == "polyscopeversion":
            return core.polyscope_version
        if lowered == "get serial number":
            return core.config.serial_number
        if lowered == "is in remote control":
            return "true"
        if lowered == "stop":
            core.stop_program("dashboard stop")
            return "Stopped"
        if lowered == "pause":
            core.set_runtime_state(RUNTIME_PAUSED)
            return "Pausing program"
        if lowered == "play":
            if core.script_uploads == 0:
                return "Failed to execute: Play"
            core.set_runtime_state(RUNTIME_PLAYING)
            return "Starting program"
        if lowered == "unlock protective stop":
            core.unlock_protective_stop()
            return "Protective stop releasing"
        if lowered == "robotmode":
            return "Robotmode: RUNNING"
        if lowered == "safetystatus":
            return (
                "Safetystatus: PROTECTIVE_STOP" if core.protective_stop else "Safetystatus: NORMAL"
            )
        if lowered == "safetymode":
            return "Safetymode: PROTECTIVE_STOP" if core.protective_stop else "Safetymode: NORMAL"
        if lowered == "programstate":
            state = {RUNTIME_PLAYING: "PLAYING", RUNTIME_PAUSED: "PAUSED"}.get(
                core.runtime_state, "STOPPED"
            )
            return f"{state} rtde_control"
        if lowered == "running":
            return f"Program running: {str(core.runtime_state == RUNTIME_PLAYING).lower()}"
        if lowered == "quit":
            return "Disconnected"
        if lowered.startswith(RESET_SWITCHES_COMMAND):
            # Not a UR command: the emulated operator putting the switch box back, in the start
            # state of the task named after "for" (default: the emulated scenario's).
            task = lowered.removeprefix(RESET_SWITCHES_COMMAND).strip().removeprefix("for").strip()
            reset = getattr(self.arm, "reset_switches", None)
            if reset is None:
                return "Failed: this arm has no switch box"
            with core.lock:
                reset(task)
            self.log(f"operator: switch box reset{f' for {task}' if task else ''}")
            return "Switch box reset"
        return "OK"

    # ---------------------------------------------------------------- script port

    def _serve_script(self, conn: socket.socket) -> None:
        buffer = ""
        last_data = time.monotonic()
        while not self._stop.is_set():
            data = self._recv(conn)
            if data is None:
                break
            if data:
                buffer += data.decode("utf-8", errors="replace")
                last_data = time.monotonic()
            # A program is complete at its closing 'end', or after a quiet spell (one-liners).
            quiet = buffer and time.monotonic() - last_data > 0.3
            if buffer and (script_complete(buffer) or quiet):
                self._accept_script(buffer)
                buffer = ""
        if buffer.strip():
            self._accept_script(buffer)

    def _accept_script(self, text: str) -> None:
        # Secondary ('sec') programs and one-line commands do not replace the main program.
        if text.lstrip().startswith("def "):
            self.core.script_uploaded(text)
            return
        self.log(f"script port: ignored {len(text)} chars that are not a 'def' program")

    # ---------------------------------------------------------------- F/T sensor (UDP)

    def _sensor_wrench(self) -> np.ndarray:
        if self._wrench_fn is not None:
            return np.asarray(self._wrench_fn(), dtype=float)
        # Default: the arm's TCP wrench turned into TCP axes, as a flange-aligned wrist sensor
        # would see it (no tool weight, no sensor-to-TCP lever arm).
        with self.core.lock:
            return base_wrench_to_tcp_frame(self.arm.tcp_pose(), self.arm.tcp_force())

    def _serve_ft(self, sock: socket.socket) -> None:
        """The F/T sensor: answer its requests and, unless in lock step (where the physics loop
        sends them), stream the samples to whoever sent 'start'."""
        stream = self._ft_stream
        self._ft_sock = sock
        with sock:
            while not self._stop.is_set():
                try:
                    packet, address = sock.recvfrom(64)
                except OSError:  # TimeoutError among them: no request
                    packet, address = b"", None
                action = ft_request_action(self.config.ft_protocol, packet) if packet else None
                if action is not None:
                    kind, data = action
                    with stream.lock:
                        if kind == "bias":
                            stream.bias = self._sensor_wrench() if data else np.zeros(6)
                        else:
                            stream.request(kind, data, address, self.now())
                if self._sim_clock is None:
                    self._send_ft(self.now())
            self._ft_sock = None

    def _send_ft(self, now: float) -> None:
        """The sample due by `now` (on the emulator's clock), if one is and a client asked."""
        stream, sock = self._ft_stream, self._ft_sock
        if sock is None:
            return
        with stream.lock:
            peer = stream.take_due(now)
            sequence, bias = stream.sequence, stream.bias
        if peer is None:
            return
        active = self.core.active()
        if "ft_dropout" in active:
            return
        wrench = self._sensor_wrench() - bias
        if "ft_spike" in active:
            wrench = wrench + np.array([0.0, 0.0, 400.0, 0.0, 0.0, 0.0])
        if "ft_nan" in active:
            wrench = np.full(6, np.nan)
        cfg = self.config
        packet = encode_sample(cfg.ft_protocol, sequence, wrench, cfg.ft_counts_per_force,
                               cfg.ft_counts_per_torque)  # fmt: skip
        with contextlib.suppress(OSError):
            sock.sendto(packet, peer)
        self.ft_samples_sent += 1
