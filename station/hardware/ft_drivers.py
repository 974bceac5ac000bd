"""Force/torque sample sources for the hardware interface.

Two wire protocols of the same 36-byte record layout are parsed by pure functions over bytes
(OptoForce/OnRobot Ethernet DAQ, ATI Net F/T RDT), each wrapped by a UDP client, and
`RtdeTcpForce` wraps the UR controller's own TCP force. (The OptoForce USB DAQ, a serial device,
is not supported: use its Ethernet DAQ or the controller's TCP force.) All sources implement
`FtSource`, which the hardware interface polls once per control tick. Every sample carries a
host timestamp, the device sequence, the status word and a validity flag with a reason: stale,
non-finite, overloaded or out-of-sequence samples are reported as invalid, never silently
reused.

Tool-weight compensation and the bias gate (bias only when stationary and out of contact) are in
wrench.py.
"""

import abc
import ipaddress
import math
import operator
import socket
import struct
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

# --------------------------------------------------------------------------------------------
# Samples
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FtSample:
    """One F/T reading. `wrench` is [Fx, Fy, Fz, Tx, Ty, Tz] in N and N·m, sensor frame."""

    host_time: float
    sequence: int
    status: int
    wrench: np.ndarray
    valid: bool
    reason: str = ""


def invalid_sample(host_time: float, reason: str, sequence: int = -1, status: int = 0) -> FtSample:
    """An invalid sample with a NaN wrench, so that a consumer that ignores `valid` still fails."""
    return FtSample(host_time, sequence, status, np.full(6, np.nan), False, reason)


# --------------------------------------------------------------------------------------------
# Configurations (tagged by `kind` so a scenario can hold any of them)
# --------------------------------------------------------------------------------------------

# OptoForce status words: bits 4-9 flag an overloaded axis (Tz, Ty, Tx, Fz, Fy, Fx) and the upper
# byte's bits flag DAQ/sensor errors. Bits 0-3 (sensor number, multi-sensor) are informative only.
OPTOFORCE_OVERLOAD_MASK = 0x03F0
OPTOFORCE_ERROR_MASK = 0xFC00


@dataclass
class OptoForceEthernetConfig:
    """OptoForce/OnRobot Ethernet DAQ on UDP (RDT-like). Counts are divided by the scales."""

    kind: str = "optoforce_ethernet"
    host: str = "127.0.0.1"
    port: int = 49152
    # Must be set explicitly to talk to a real sensor; keeps tests and emulation on loopback.
    allow_non_loopback: bool = False
    counts_per_force: float = 10000.0
    counts_per_torque: float = 100000.0
    overload_mask: int = OPTOFORCE_OVERLOAD_MASK
    error_mask: int = OPTOFORCE_ERROR_MASK
    # 1000/speed Hz on the DAQ; None leaves the device setting alone.
    speed: int | None = None
    # 0-6 on the DAQ; None leaves the device setting alone.
    filter: int | None = None
    stale_after_s: float = 0.02


@dataclass
class AtiNetFtConfig:
    """ATI Net F/T RDT on UDP. Counts per unit come from the sensor's calibration page."""

    kind: str = "ati_netft"
    host: str = "127.0.0.1"
    port: int = 49152
    allow_non_loopback: bool = False
    counts_per_force: float = 1000000.0
    counts_per_torque: float = 1000000.0
    # RDT status 0 means healthy; any set bit is treated as a fault unless masked out here.
    error_mask: int = 0xFFFFFFFF
    stale_after_s: float = 0.02


@dataclass
class RtdeTcpForceConfig:
    """The UR controller's own TCP force (getActualTCPForce), in the base frame on a UR."""

    kind: str = "rtde_tcp_force"
    stale_after_s: float = 0.05


FtSourceConfig = OptoForceEthernetConfig | AtiNetFtConfig | RtdeTcpForceConfig


# --------------------------------------------------------------------------------------------
# Pure checks shared by the parsers
# --------------------------------------------------------------------------------------------

INT32_MIN = -(2**31)


def sequence_verdict(previous: int | None, current: int, modulus: int) -> tuple[bool, str]:
    """Is `current` a fresh sequence number after `previous` on a counter wrapping at `modulus`?

    A forward step of less than half the range is fresh (gaps are lost packets, the new one is
    still good); zero is a repeat; anything else arrived out of order.
    """
    if previous is None:
        return True, ""
    step = (current - previous) % modulus
    if step == 0:
        return False, "repeated sequence"
    if step >= modulus // 2:
        return False, "out of sequence"
    return True, "" if step == 1 else f"skipped {step - 1}"


def status_verdict(status: int, overload_mask: int, error_mask: int) -> tuple[bool, str]:
    """Overload or error bits make a sample invalid."""
    if status & error_mask:
        return False, f"status error bits 0x{status & error_mask:x}"
    if status & overload_mask:
        return False, f"overload bits 0x{status & overload_mask:x}"
    return True, ""


def counts_to_wrench(
    counts: Sequence[int], per_unit: Sequence[float], sentinel: int
) -> tuple[np.ndarray, str]:
    """Scale raw counts; a railed count (`sentinel`, the integer type's minimum, which no
    calibrated reading can take) or a non-finite result is reported through the reason."""
    try:
        # Python floats: the same IEEE division, without numpy's per-call overhead (this runs
        # for every packet, in the receiver thread, which shares the GIL with the control tick).
        values = list(map(operator.truediv, map(float, counts), map(float, per_unit)))
    except ZeroDivisionError:
        raw = np.asarray(counts, dtype=float)
        scale = np.asarray(per_unit, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            values = (raw / scale).tolist()
    wrench = np.array(values)
    if sentinel in counts:
        return wrench, "non-finite (railed count)"
    if not all(map(math.isfinite, values)):
        return wrench, "non-finite"
    return wrench, ""


def _finish(
    host_time: float,
    sequence: int,
    status: int,
    wrench: np.ndarray,
    checks: Sequence[tuple[bool, str]],
) -> FtSample:
    """Combine the verdicts: the first failing check names the reason."""
    notes = []
    for ok, why in checks:
        if not ok:
            return FtSample(host_time, sequence, status, wrench, False, why)
        if why:
            notes.append(why)
    return FtSample(host_time, sequence, status, wrench, True, "; ".join(notes))


# --------------------------------------------------------------------------------------------
# OptoForce / OnRobot Ethernet DAQ
# --------------------------------------------------------------------------------------------

OPTO_ETH_HEADER = 0x1234
OPTO_ETH_CMD_STOP = 0x0000
OPTO_ETH_CMD_START = 0x0002
OPTO_ETH_CMD_BIAS = 0x0042
OPTO_ETH_CMD_FILTER = 0x0081
OPTO_ETH_CMD_SPEED = 0x0082
OPTO_ETH_REQUEST = struct.Struct(">HHI")
OPTO_ETH_RESPONSE = struct.Struct(">III6i")


def optoforce_eth_request(command: int, data: int = 0) -> bytes:
    """8-byte request: header 0x1234, command, data (e.g. sample count, 0xFF bias on)."""
    return OPTO_ETH_REQUEST.pack(OPTO_ETH_HEADER, command, data)


def parse_rdt_request(packet: bytes) -> tuple[int, int] | None:
    """(command, data) of a request, or None when it is not a well-formed request. The OptoForce
    DAQ's requests and ATI's RDT requests share this layout (header 0x1234, command, data); the
    devices only differ in what the commands mean (a sensor emulator reads them)."""
    if len(packet) != OPTO_ETH_REQUEST.size:
        return None
    header, command, data = OPTO_ETH_REQUEST.unpack(packet)
    if header != OPTO_ETH_HEADER:
        return None
    return command, data


def encode_optoforce_eth_response(
    sequence: int, sample_counter: int, status: int, counts: Sequence[int]
) -> bytes:
    """36-byte response as the DAQ sends it (used by fake sensors and the emulator)."""
    return OPTO_ETH_RESPONSE.pack(
        sequence & 0xFFFFFFFF, sample_counter & 0xFFFFFFFF, status & 0xFFFFFFFF, *counts
    )


def wrench_to_counts(
    wrench: Sequence[float], counts_per_force: float, counts_per_torque: float, bits: int = 32
) -> list[int]:
    """Inverse of the scaling, saturating one count inside the range (so it never hits the
    railed sentinel); a non-finite value becomes the sentinel, i.e. the device's 'no reading'."""
    top = 2 ** (bits - 1) - 1
    out = []
    for i, value in enumerate(wrench):
        if not math.isfinite(value):
            out.append(-top - 1)
            continue
        scale = counts_per_force if i < 3 else counts_per_torque
        out.append(int(max(-top, min(top, round(value * scale)))))
    return out


def parse_rdt_record(
    packet: bytes,
    host_time: float,
    previous_sequence: int | None,
    counts_per_force: float,
    counts_per_torque: float,
    overload_mask: int,
    error_mask: int,
) -> FtSample:
    """Parse one 36-byte record of either RDT-style sensor (the OptoForce DAQ's response and
    ATI's RDT record share the layout `>III6i`: sequence, a second counter, status, six counts);
    the first field is the sequence checked for order."""
    if len(packet) != OPTO_ETH_RESPONSE.size:
        return invalid_sample(host_time, f"wrong length {len(packet)} (expected 36)")
    seq, _counter, status, *counts = OPTO_ETH_RESPONSE.unpack(packet)
    per_unit = [counts_per_force] * 3 + [counts_per_torque] * 3
    wrench, finite_why = counts_to_wrench(counts, per_unit, INT32_MIN)
    return _finish(
        host_time,
        seq,
        status,
        wrench,
        [
            status_verdict(status, overload_mask, error_mask),
            (not finite_why, finite_why),
            sequence_verdict(previous_sequence, seq, 2**32),
        ],
    )


def parse_optoforce_eth(
    packet: bytes,
    host_time: float,
    previous_sequence: int | None = None,
    config: OptoForceEthernetConfig | None = None,
) -> FtSample:
    """Parse one 36-byte Ethernet DAQ response."""
    cfg = config or OptoForceEthernetConfig()
    return parse_rdt_record(packet, host_time, previous_sequence, cfg.counts_per_force,
                            cfg.counts_per_torque, cfg.overload_mask, cfg.error_mask)  # fmt: skip


# --------------------------------------------------------------------------------------------
# ATI Net F/T (RDT)
# --------------------------------------------------------------------------------------------

ATI_RDT_HEADER = 0x1234
ATI_CMD_STOP = 0x0000
ATI_CMD_START_REALTIME = 0x0002
ATI_CMD_START_BUFFERED = 0x0003
ATI_CMD_SET_SOFTWARE_BIAS = 0x0042
ATI_RDT_REQUEST = struct.Struct("!HHI")
ATI_RDT_RESPONSE = struct.Struct("!IIIiiiiii")


def ati_rdt_request(command: int, sample_count: int = 0) -> bytes:
    """RDT request: header 0x1234, command, sample count (0 = endless)."""
    return ATI_RDT_REQUEST.pack(ATI_RDT_HEADER, command, sample_count)


def encode_ati_rdt_response(
    rdt_sequence: int, ft_sequence: int, status: int, counts: Sequence[int]
) -> bytes:
    """36-byte RDT record as the Net F/T sends it."""
    return ATI_RDT_RESPONSE.pack(
        rdt_sequence & 0xFFFFFFFF, ft_sequence & 0xFFFFFFFF, status & 0xFFFFFFFF, *counts
    )


def parse_ati_rdt(
    packet: bytes,
    host_time: float,
    previous_sequence: int | None = None,
    config: AtiNetFtConfig | None = None,
) -> FtSample:
    """Parse one RDT record; the RDT sequence is the one checked for order."""
    cfg = config or AtiNetFtConfig()
    return parse_rdt_record(packet, host_time, previous_sequence, cfg.counts_per_force,
                            cfg.counts_per_torque, 0, cfg.error_mask)  # fmt: skip


# --------------------------------------------------------------------------------------------
# The source interface polled by the hardware interface
# --------------------------------------------------------------------------------------------


class FtSource(abc.ABC):
    """What the hardware interface polls each control tick.

    `latest()` never blocks: it returns the newest sample, marked invalid with reason "stale"
    when nothing fresh arrived within the source's staleness window.
    """

    stale_after_s: float

    @abc.abstractmethod
    def latest(self) -> FtSample:
        """Newest sample (non-blocking)."""

    def is_stale(self, now: float) -> bool:
        """True when the newest sample is older than the staleness window (or none arrived)."""
        last = self._last_sample()
        return last is None or now - last.host_time > self.stale_after_s

    @abc.abstractmethod
    def bias(self) -> bool:
        """Tare the sensor now. Callers gate this with `bias_allowed`. Returns success."""

    @abc.abstractmethod
    def _last_sample(self) -> FtSample | None:
        """The newest sample seen, without polling."""

    def close(self) -> None:  # noqa: B027 - optional hook, most sources hold nothing
        """Release the device; default does nothing."""


def _mark_stale(sample: FtSample | None, now: float, stale_after_s: float) -> FtSample:
    """A sample that is too old is reported invalid (it is never reused as if fresh)."""
    if sample is None:
        return invalid_sample(now, "no sample yet")
    if now - sample.host_time > stale_after_s:
        return replace(sample, valid=False, reason="stale")
    return sample


def is_loopback(host: str) -> bool:
    """127.0.0.0/8, ::1 or "localhost": this machine (an emulator); anything else is a device."""
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def _check_loopback(host: str, allowed: bool) -> None:
    """Refuse non-loopback addresses unless the configuration explicitly allows a real sensor."""
    if allowed:
        return
    if not is_loopback(host):
        raise ValueError(
            f"F/T host {host!r} is not loopback; set allow_non_loopback=True for a real sensor"
        )


class _UdpRdtClient(FtSource):
    """Shared UDP plumbing of the two RDT-style sensors.

    A receiver thread stamps every datagram with the host clock as it arrives: stamping at poll
    time instead would make packets that sat in the socket buffer look fresh. `latest()` only
    reads what the thread left, so it never blocks the control tick.
    """

    def __init__(
        self,
        host: str,
        port: int,
        allow_non_loopback: bool,
        stale_after_s: float,
        clock: Callable[[], float],
    ) -> None:
        _check_loopback(host, allow_non_loopback)
        self.stale_after_s = stale_after_s
        self._clock = clock
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if host in ("127.0.0.1", "localhost"):
            self._sock.bind(("127.0.0.1", 0))
        self._sock.connect((host, port))
        self._sock.settimeout(0.05)
        self._lock = threading.Lock()
        self._last: FtSample | None = None
        self._last_seq: int | None = None
        self.received = 0
        self.rejected = 0
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._receive_loop, name="ft-udp", daemon=True)
        self._thread.start()

    def _send(self, request: bytes) -> bool:
        try:
            self._sock.send(request)
        except OSError:
            return False
        return True

    @abc.abstractmethod
    def _parse(self, packet: bytes, host_time: float, previous: int | None) -> FtSample:
        """Protocol-specific parse."""

    def _receive_loop(self) -> None:
        while not self._closing.is_set():
            try:
                packet = self._sock.recv(2048)
            except TimeoutError:
                continue
            except OSError:
                # e.g. ECONNREFUSED after an ICMP port-unreachable (nobody listening yet), or
                # the socket closed under us; staleness reports the silence.
                if self._closing.wait(0.01):
                    return
                continue
            arrived = self._clock()
            # Parsed outside the lock (only this thread writes _last_seq), so that the control
            # tick's latest() never waits for a parse.
            sample = self._parse(packet, arrived, self._last_seq)
            with self._lock:
                self.received += 1
                # An out-of-order packet must not move the reference sequence backwards.
                if sample.sequence >= 0 and (sample.valid or "sequence" not in sample.reason):
                    self._last_seq = sample.sequence
                if not sample.valid:
                    self.rejected += 1
                self._last = sample

    def latest(self) -> FtSample:
        with self._lock:
            last = self._last
        return _mark_stale(last, self._clock(), self.stale_after_s)

    def _last_sample(self) -> FtSample | None:
        with self._lock:
            return self._last

    def close(self) -> None:
        self.stop()
        self._closing.set()
        self._thread.join(timeout=1.0)
        self._sock.close()

    @abc.abstractmethod
    def stop(self) -> None:
        """Stop streaming."""


class OptoForceEthernetClient(_UdpRdtClient):
    """UDP client of an OptoForce/OnRobot Ethernet DAQ."""

    def __init__(
        self,
        config: OptoForceEthernetConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config or OptoForceEthernetConfig()
        cfg = self.config
        super().__init__(cfg.host, cfg.port, cfg.allow_non_loopback, cfg.stale_after_s, clock)

    def start(self, sample_count: int = 0) -> bool:
        """Configure (if asked) and start streaming; 0 samples means endless."""
        ok = True
        if self.config.filter is not None:
            ok &= self._send(optoforce_eth_request(OPTO_ETH_CMD_FILTER, self.config.filter))
        if self.config.speed is not None:
            ok &= self._send(optoforce_eth_request(OPTO_ETH_CMD_SPEED, self.config.speed))
        return ok and self._send(optoforce_eth_request(OPTO_ETH_CMD_START, sample_count))

    def stop(self) -> None:
        self._send(optoforce_eth_request(OPTO_ETH_CMD_STOP, 0))

    def bias(self, on: bool = True) -> bool:
        return self._send(optoforce_eth_request(OPTO_ETH_CMD_BIAS, 0xFF if on else 0x00))

    def _parse(self, packet: bytes, host_time: float, previous: int | None) -> FtSample:
        return parse_optoforce_eth(packet, host_time, previous, self.config)


class AtiNetFtClient(_UdpRdtClient):
    """UDP client of an ATI Net F/T (RDT)."""

    def __init__(
        self, config: AtiNetFtConfig | None = None, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.config = config or AtiNetFtConfig()
        cfg = self.config
        super().__init__(cfg.host, cfg.port, cfg.allow_non_loopback, cfg.stale_after_s, clock)

    def start(self, sample_count: int = 0) -> bool:
        return self._send(ati_rdt_request(ATI_CMD_START_REALTIME, sample_count))

    def stop(self) -> None:
        self._send(ati_rdt_request(ATI_CMD_STOP, 0))

    def bias(self) -> bool:
        return self._send(ati_rdt_request(ATI_CMD_SET_SOFTWARE_BIAS, 0))

    def _parse(self, packet: bytes, host_time: float, previous: int | None) -> FtSample:
        return parse_ati_rdt(packet, host_time, previous, self.config)


class RtdeTcpForce(FtSource):
    """The controller's TCP force through callables (e.g. `RTDEReceiveInterface` methods).

    `get_force()` returns six numbers; `get_timestamp()` (optional, e.g. `getTimestamp`) lets the
    source see a frozen controller clock; `zero()` (optional, e.g. `zeroFtSensor`) biases.
    """

    def __init__(
        self,
        get_force: Callable[[], Sequence[float]],
        get_timestamp: Callable[[], float] | None = None,
        zero: Callable[[], bool] | None = None,
        config: RtdeTcpForceConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config or RtdeTcpForceConfig()
        self.stale_after_s = self.config.stale_after_s
        self._get_force = get_force
        self._get_timestamp = get_timestamp
        self._zero = zero
        self._clock = clock
        self._last: FtSample | None = None
        self._count = 0
        self._controller_time: float | None = None
        self._controller_time_changed_at = clock()

    def latest(self) -> FtSample:
        now = self._clock()
        wrench = np.asarray(self._get_force(), dtype=float)
        self._count += 1
        if self._get_timestamp is not None:
            stamp = float(self._get_timestamp())
            if stamp != self._controller_time:
                self._controller_time = stamp
                self._controller_time_changed_at = now
            # The reading is only as fresh as the controller clock that came with it.
            host_time = self._controller_time_changed_at
        else:
            host_time = now
        if wrench.shape != (6,):
            sample = invalid_sample(host_time, f"wrong shape {wrench.shape}", self._count)
        elif not np.all(np.isfinite(wrench)):
            sample = FtSample(host_time, self._count, 0, wrench, False, "non-finite")
        else:
            sample = FtSample(host_time, self._count, 0, wrench, True, "")
        self._last = sample
        return _mark_stale(sample, now, self.stale_after_s)

    def bias(self) -> bool:
        return bool(self._zero()) if self._zero is not None else False

    def _last_sample(self) -> FtSample | None:
        return self._last


def make_ft_source(config: FtSourceConfig, **hooks: object) -> FtSource:
    """Build the source a configuration names. `hooks` carries what a config cannot: `get_force`
    (and `get_timestamp`, `zero`) for the controller's TCP force."""
    if isinstance(config, OptoForceEthernetConfig):
        return OptoForceEthernetClient(config)
    if isinstance(config, AtiNetFtConfig):
        return AtiNetFtClient(config)
    if isinstance(config, RtdeTcpForceConfig):
        return RtdeTcpForce(config=config, **hooks)  # type: ignore[arg-type]
    raise TypeError(f"unknown F/T source config {type(config).__name__}")
