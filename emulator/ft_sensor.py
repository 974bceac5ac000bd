"""The emulator's simulated F/T sensor: what its requests mean and whom it streams to, and the
sample on the wire (an OptoForce Ethernet DAQ or an ATI Net F/T's RDT, as the client's
ft_source says)."""

from __future__ import annotations

import threading
from collections.abc import Sequence

import numpy as np

from station.hardware.ft_drivers import (
    ATI_CMD_SET_SOFTWARE_BIAS,
    ATI_CMD_START_REALTIME,
    ATI_CMD_STOP,
    OPTO_ETH_CMD_BIAS,
    OPTO_ETH_CMD_SPEED,
    OPTO_ETH_CMD_START,
    OPTO_ETH_CMD_STOP,
    AtiNetFtConfig,
    OptoForceEthernetConfig,
    encode_ati_rdt_response,
    encode_optoforce_eth_response,
    parse_rdt_request,
    wrench_to_counts,
)

OPTOFORCE_ETHERNET = OptoForceEthernetConfig().kind
ATI_NETFT = AtiNetFtConfig().kind
#: The F/T wire protocols served, by the `kind` of their ft_source configurations.
FT_PROTOCOLS = (OPTOFORCE_ETHERNET, ATI_NETFT)


def ft_request_action(protocol: str, packet: bytes) -> tuple[str, int] | None:
    """What a request to the sensor asks for: ("start", samples; 0 = endless), ("stop", 0),
    ("bias", 1 = tare now | 0 = bias off) or ("speed", 1000/Hz); None to ignore it. The two
    protocols frame requests alike but differ in meaning: ATI's software bias takes no data (it
    always tares), OptoForce's bias takes on/off, and only OptoForce has a speed command."""
    request = parse_rdt_request(packet)
    if request is None:
        return None
    command, data = request
    if protocol == ATI_NETFT:
        actions = {
            ATI_CMD_START_REALTIME: ("start", data),
            ATI_CMD_STOP: ("stop", 0),
            ATI_CMD_SET_SOFTWARE_BIAS: ("bias", 1),
        }
    else:
        actions = {
            OPTO_ETH_CMD_START: ("start", data),
            OPTO_ETH_CMD_STOP: ("stop", 0),
            OPTO_ETH_CMD_BIAS: ("bias", 1 if data else 0),
            OPTO_ETH_CMD_SPEED: ("speed", data),
        }
    return actions.get(command)


def encode_sample(
    protocol: str,
    sequence: int,
    wrench: Sequence[float],
    counts_per_force: float,
    counts_per_torque: float,
) -> bytes:
    """One sample as the sensor of `protocol` sends it (status 0: healthy)."""
    counts = wrench_to_counts(wrench, counts_per_force, counts_per_torque)
    encode = encode_ati_rdt_response if protocol == ATI_NETFT else encode_optoforce_eth_response
    return encode(sequence, sequence, 0, counts)


class FtStream:
    """Who the F/T sensor streams to, how often and from when (under `lock`: the sensor's
    thread answers requests, the physics loop sends in lock step)."""

    def __init__(self, speed: int) -> None:
        self.lock = threading.Lock()
        self.peer: tuple[str, int] | None = None
        self.remaining = 0  # samples left; 0 with endless=True means endless
        self.endless = False
        # Samples at 1000/speed Hz until the client sets another speed.
        self.period = speed / 1000.0
        self.bias = np.zeros(6)
        self.sequence = 0
        self.next_send = 0.0

    def request(self, kind: str, data: int, address: tuple[str, int] | None, now: float) -> None:
        if kind == "start":
            self.peer, self.endless, self.remaining = address, data == 0, data
            self.next_send = now
        elif kind == "stop":
            self.peer = None
        elif kind == "speed" and data > 0:
            self.period = data / 1000.0

    def take_due(self, now: float) -> tuple[str, int] | None:
        """Where the sample due by `now` goes (None: none is due), counted as sent. A sender
        far behind (more than 0.1 s) skips ahead rather than bursting."""
        peer = self.peer
        if peer is None or now < self.next_send:
            return None
        self.next_send += self.period
        if now - self.next_send > 0.1:
            self.next_send = now + self.period
        self.sequence += 1
        if not self.endless:
            self.remaining -= 1
            if self.remaining <= 0:
                self.peer = None
        return peer
