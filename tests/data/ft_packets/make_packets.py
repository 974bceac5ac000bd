"""Writes the recorded F/T packets used by tests/test_ft_drivers.py (run once; output committed).

Built with plain `struct`, independently of station.hardware.ft_drivers, so the parsers are
checked against the wire layouts rather than against their own encoders.
Run: python tests/data/ft_packets/make_packets.py
"""

from __future__ import annotations

import struct
from pathlib import Path

HERE = Path(__file__).parent


def opto_eth(seq: int, status: int, counts: tuple[int, ...]) -> bytes:
    # >I seq, >I sample_counter, >I status, 6 x >i
    return struct.pack(">III6i", seq, seq * 4, status, *counts)


def ati(rdt_seq: int, ft_seq: int, status: int, counts: tuple[int, ...]) -> bytes:
    return struct.pack("!IIIiiiiii", rdt_seq, ft_seq, status, *counts)


# Fx 1.2345 N, Fy -2 N, Fz 10 N, Tx 0.05 N·m, Ty -0.0025 N·m, Tz 0 (÷10000, ÷100000).
OPTO_COUNTS = (12345, -20000, 100000, 5000, -250, 0)
# Fx 1.5 N, Fy -0.25 N, Fz 20 N, Tx 0.1, Ty -0.2, Tz 0.003 at 1e6 counts per unit.
ATI_COUNTS = (1500000, -250000, 20000000, 100000, -200000, 3000)

PACKETS = {
    "opto_eth_good.bin": opto_eth(1001, 0, OPTO_COUNTS),
    "opto_eth_good_next.bin": opto_eth(1002, 0, OPTO_COUNTS),
    "opto_eth_old_seq.bin": opto_eth(1000, 0, OPTO_COUNTS),
    "opto_eth_overload.bin": opto_eth(1003, 0x0040, OPTO_COUNTS),  # Tx overload bit
    "opto_eth_error.bin": opto_eth(1004, 0x8000, OPTO_COUNTS),  # DAQ error bit
    "opto_eth_short.bin": opto_eth(1005, 0, OPTO_COUNTS)[:35],
    "opto_eth_railed.bin": opto_eth(1006, 0, (12345, -20000, -(2**31), 5000, -250, 0)),
    "ati_good.bin": ati(7, 70, 0, ATI_COUNTS),
    "ati_status_error.bin": ati(8, 71, 0x80020000, ATI_COUNTS),
    "ati_long.bin": ati(9, 72, 0, ATI_COUNTS) + b"\x00\x00\x00\x00",
}

if __name__ == "__main__":
    for name, data in PACKETS.items():
        (HERE / name).write_bytes(data)
        print(f"{name}: {len(data)} bytes")
