"""Tests of station.hardware.ft_drivers: parsers on recorded packets, gravity compensation,
the bias gate, and UDP round trips with fake sensors on 127.0.0.1."""

from __future__ import annotations

import socket
import struct
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from emulator_harness import wait_for

from station.hardware import ft_drivers as ft
from station.hardware import wrench

PACKETS = Path(__file__).parent / "data" / "ft_packets"


def packet(name: str) -> bytes:
    return (PACKETS / name).read_bytes()


# ------------------------------------------------------------------ OptoForce Ethernet DAQ


def test_optoforce_eth_good_packet_scales_to_newtons() -> None:
    sample = ft.parse_optoforce_eth(packet("opto_eth_good.bin"), host_time=5.0)
    assert sample.valid, sample.reason
    assert sample.sequence == 1001 and sample.status == 0 and sample.host_time == 5.0
    np.testing.assert_allclose(sample.wrench, [1.2345, -2.0, 10.0, 0.05, -0.0025, 0.0])


def test_optoforce_eth_custom_counts() -> None:
    config = ft.OptoForceEthernetConfig(counts_per_force=1000.0, counts_per_torque=1000.0)
    sample = ft.parse_optoforce_eth(packet("opto_eth_good.bin"), 0.0, config=config)
    np.testing.assert_allclose(sample.wrench, [12.345, -20.0, 100.0, 5.0, -0.25, 0.0])


def test_optoforce_eth_sequence_checks() -> None:
    good = packet("opto_eth_good.bin")
    assert ft.parse_optoforce_eth(packet("opto_eth_good_next.bin"), 0.0, 1001).valid
    repeated = ft.parse_optoforce_eth(good, 0.0, previous_sequence=1001)
    assert not repeated.valid and repeated.reason == "repeated sequence"
    old = ft.parse_optoforce_eth(packet("opto_eth_old_seq.bin"), 0.0, previous_sequence=1001)
    assert not old.valid and old.reason == "out of sequence"
    gap = ft.parse_optoforce_eth(good, 0.0, previous_sequence=998)
    assert gap.valid and gap.reason == "skipped 2"


def test_sequence_wraps_around() -> None:
    assert ft.sequence_verdict(2**32 - 1, 0, 2**32) == (True, "")
    assert ft.sequence_verdict(0, 2**32 - 1, 2**32)[0] is False


@pytest.mark.parametrize(
    ("name", "reason"),
    [
        ("opto_eth_overload.bin", "overload bits 0x40"),
        ("opto_eth_error.bin", "status error bits 0x8000"),
        ("opto_eth_short.bin", "wrong length 35 (expected 36)"),
        ("opto_eth_railed.bin", "non-finite (railed count)"),
    ],
)
def test_optoforce_eth_bad_packets(name: str, reason: str) -> None:
    sample = ft.parse_optoforce_eth(packet(name), 1.0)
    assert not sample.valid
    assert sample.reason == reason


def test_optoforce_eth_request_layout() -> None:
    assert ft.optoforce_eth_request(ft.OPTO_ETH_CMD_START, 0) == bytes.fromhex("1234000200000000")
    assert ft.optoforce_eth_request(ft.OPTO_ETH_CMD_BIAS, 0xFF) == bytes.fromhex("12340042000000ff")
    assert ft.parse_rdt_request(bytes.fromhex("1234008200000004")) == (0x82, 4)
    assert ft.parse_rdt_request(bytes.fromhex("4321008200000004")) is None


def test_encoder_matches_recorded_packet() -> None:
    assert ft.encode_optoforce_eth_response(
        1001, 4004, 0, [12345, -20000, 100000, 5000, -250, 0]
    ) == packet("opto_eth_good.bin")
    counts = ft.wrench_to_counts([1.2345, -2.0, 10.0, 0.05, -0.0025, 0.0], 10000.0, 100000.0)
    assert counts == [12345, -20000, 100000, 5000, -250, 0]
    assert ft.wrench_to_counts([np.nan] * 6, 1.0, 1.0)[0] == -(2**31)


def test_non_finite_scale_is_invalid() -> None:
    config = ft.OptoForceEthernetConfig(counts_per_force=0.0)
    sample = ft.parse_optoforce_eth(packet("opto_eth_good.bin"), 0.0, config=config)
    assert not sample.valid and sample.reason == "non-finite"


# ------------------------------------------------------------------ ATI Net F/T


def test_ati_good_packet() -> None:
    sample = ft.parse_ati_rdt(packet("ati_good.bin"), 2.0)
    assert sample.valid and sample.sequence == 7
    np.testing.assert_allclose(sample.wrench, [1.5, -0.25, 20.0, 0.1, -0.2, 0.003])
    config = ft.AtiNetFtConfig(counts_per_force=1e5, counts_per_torque=1e6)
    np.testing.assert_allclose(
        ft.parse_ati_rdt(packet("ati_good.bin"), 2.0, config=config).wrench[:3], [15, -2.5, 200]
    )


def test_ati_bad_packets() -> None:
    status = ft.parse_ati_rdt(packet("ati_status_error.bin"), 0.0)
    assert not status.valid and status.reason.startswith("status error bits")
    long = ft.parse_ati_rdt(packet("ati_long.bin"), 0.0)
    assert not long.valid and long.reason == "wrong length 40 (expected 36)"
    repeated = ft.parse_ati_rdt(packet("ati_good.bin"), 0.0, previous_sequence=7)
    assert not repeated.valid and repeated.reason == "repeated sequence"


def test_ati_request_layout() -> None:
    assert ft.ati_rdt_request(ft.ATI_CMD_START_REALTIME, 0) == struct.pack("!HHI", 0x1234, 2, 0)


def test_sequence_counters_wrap() -> None:
    assert ft.sequence_verdict(0xFFFFFFFF, 0, 2**32) == (True, "")
    assert ft.sequence_verdict(0, 0xFFFFFFFF, 2**32) == (False, "out of sequence")


# ------------------------------------------------------------------ RTDE TCP force


def test_rtde_tcp_force_frozen_timestamp_is_stale() -> None:
    clock = [10.0]
    force = [[1.0, 2.0, 3.0, 0.0, 0.0, 0.0]]
    stamp = [100.0]
    source = ft.RtdeTcpForce(lambda: force[0], lambda: stamp[0], clock=lambda: clock[0])
    assert source.latest().valid
    clock[0] = 10.2  # controller timestamp not advancing for 0.2 s
    sample = source.latest()
    assert not sample.valid and sample.reason == "stale"
    stamp[0] = 100.2
    assert source.latest().valid
    force[0] = [np.nan] * 6
    assert source.latest().reason == "non-finite"


# ------------------------------------------------------------------ gravity compensation


def rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def test_tool_gravity_wrench_hand_computed() -> None:
    com = [0.0, 0.0, 0.05]
    # Sensor z up: the 1 kg tool pulls along -z, its CoM is on z: no torque.
    np.testing.assert_allclose(
        wrench.tool_gravity_wrench(1.0, com, np.eye(3)), [0, 0, -9.81, 0, 0, 0]
    )
    # Sensor pointing down (z_S = -z_W): the weight appears along +z_S.
    np.testing.assert_allclose(
        wrench.tool_gravity_wrench(1.0, com, rot_x(np.pi)), [0, 0, 9.81, 0, 0, 0], atol=1e-12
    )
    # Sensor z horizontal (z_S = x_W, x_S = -z_W): F_S = (9.81, 0, 0); c x F = (0, 0.4905, 0).
    np.testing.assert_allclose(
        wrench.tool_gravity_wrench(1.0, com, rot_y(np.pi / 2)),
        [9.81, 0, 0, 0, 0.4905, 0],
        atol=1e-12,
    )
    # 2 kg with an offset CoM, sensor z up: torque = (0.1, 0, 0) x (0, 0, -19.62).
    np.testing.assert_allclose(
        wrench.tool_gravity_wrench(2.0, [0.1, 0.0, 0.0], np.eye(3)), [0, 0, -19.62, 0, 1.962, 0]
    )


def test_compensate_tool_weight_recovers_contact_wrench() -> None:
    measured = np.array([9.81, 0.0, -5.0, 0.0, 0.4905, 0.0])
    out = wrench.compensate_tool_weight(measured, 1.0, [0, 0, 0.05], rot_y(np.pi / 2))
    np.testing.assert_allclose(out, [0, 0, -5.0, 0, 0, 0], atol=1e-12)
    # Biased with the sensor z up, then turned horizontal: the bias removed (0,0,-9.81) already.
    biased_reading = measured - np.array([0, 0, -9.81, 0, 0, 0])
    out = wrench.compensate_tool_weight(
        biased_reading, 1.0, [0, 0, 0.05], rot_y(np.pi / 2), R_WS_at_bias=np.eye(3)
    )
    np.testing.assert_allclose(out, [0, 0, -5.0, 0, 0, 0], atol=1e-12)


# ------------------------------------------------------------------ bias gate


class CountingSource(ft.FtSource):
    stale_after_s = 1.0

    def __init__(self) -> None:
        self.biased = 0

    def latest(self) -> ft.FtSample:
        return ft.invalid_sample(0.0, "unused")

    def bias(self) -> bool:
        self.biased += 1
        return True

    def _last_sample(self) -> ft.FtSample | None:
        return None


def test_bias_refused_when_moving_or_in_contact() -> None:
    still = np.zeros(6)
    quiet = np.array([0.3, -0.2, 0.5, 0.01, 0.0, 0.02])
    assert wrench.bias_allowed(still, quiet) == (True, "")
    assert wrench.bias_allowed([0, 0.05, 0, 0, 0, 0], quiet) == (False, "moving")
    assert wrench.bias_allowed(still, quiet, tcp_speed=0.01) == (False, "moving")
    assert wrench.bias_allowed(still, quiet, in_contact=True) == (False, "in contact")
    assert wrench.bias_allowed(still, [0, 0, -8.0, 0, 0, 0])[0] is False
    assert wrench.bias_allowed(still, [np.nan] * 6) == (False, "non-finite state")

    source = CountingSource()
    assert wrench.request_bias(source, [0, 0.05, 0, 0, 0, 0], quiet) == (False, "moving")
    assert wrench.request_bias(source, still, quiet, in_contact=True) == (False, "in contact")
    assert source.biased == 0
    assert wrench.request_bias(source, still, quiet) == (True, "")
    assert source.biased == 1


# ------------------------------------------------------------------ UDP round trips


class FakeRdtSensor:
    """A fake sensor on 127.0.0.1 answering 8-byte requests, streaming `make_packet(seq)`."""

    def __init__(self, make_packet, period: float = 0.002) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.001)
        self.port = self.sock.getsockname()[1]
        self.make_packet = make_packet
        self.period = period
        self.requests: list[tuple[int, int, int]] = []
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        peer, seq, next_send = None, 0, time.monotonic()
        while not self._stop.is_set():
            try:
                data, address = self.sock.recvfrom(64)
                self.requests.append(struct.unpack(">HHI", data))
                command = self.requests[-1][1]
                peer = address if command == 0x0002 else None if command == 0x0000 else peer
            except TimeoutError:
                pass
            if peer is not None and time.monotonic() >= next_send:
                seq += 1
                self.sock.sendto(self.make_packet(seq), peer)
                next_send = time.monotonic() + self.period

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=2.0)
        self.sock.close()


def test_optoforce_ethernet_udp_round_trip() -> None:
    counts = [12345, -20000, 100000, 5000, -250, 0]
    sensor = FakeRdtSensor(lambda seq: ft.encode_optoforce_eth_response(seq, seq, 0, counts))
    config = ft.OptoForceEthernetConfig(port=sensor.port, speed=2, filter=3, stale_after_s=0.05)
    client = ft.OptoForceEthernetClient(config)
    try:
        assert client.start()
        assert wait_for(lambda: client.latest().valid)
        sample = client.latest()
        np.testing.assert_allclose(sample.wrench, [1.2345, -2.0, 10.0, 0.05, -0.0025, 0.0])
        assert not client.is_stale(time.monotonic())
        assert client.bias()
        assert wait_for(lambda: (0x1234, 0x0042, 0xFF) in sensor.requests)
        assert (0x1234, 0x0081, 3) in sensor.requests and (0x1234, 0x0082, 2) in sensor.requests
        assert wait_for(lambda: client.received > 10)
        client.stop()
        time.sleep(0.1)
        stale = client.latest()
        assert not stale.valid and stale.reason == "stale"
        assert client.is_stale(time.monotonic())
        assert client.rejected == 0
    finally:
        client.close()
        sensor.close()


def test_ati_udp_round_trip_and_bad_status() -> None:
    def make(seq: int) -> bytes:
        status = 0x80000000 if seq > 20 else 0
        return ft.encode_ati_rdt_response(seq, seq, status, [1000000, 0, 2000000, 0, 0, 0])

    sensor = FakeRdtSensor(make)
    client = ft.AtiNetFtClient(ft.AtiNetFtConfig(port=sensor.port, stale_after_s=0.05))
    try:
        assert client.start()
        assert wait_for(lambda: client.latest().valid)
        np.testing.assert_allclose(client.latest().wrench, [1, 0, 2, 0, 0, 0])
        assert wait_for(lambda: not client.latest().valid)
        assert client.latest().reason.startswith("status error bits")
    finally:
        client.close()
        sensor.close()


def test_non_loopback_host_refused() -> None:
    with pytest.raises(ValueError, match="not loopback"):
        ft.OptoForceEthernetClient(ft.OptoForceEthernetConfig(host="192.168.1.1"))


def test_configs_are_tagged() -> None:
    kinds = {
        ft.OptoForceEthernetConfig().kind,
        ft.AtiNetFtConfig().kind,
        ft.RtdeTcpForceConfig().kind,
    }
    assert kinds == {"optoforce_ethernet", "ati_netft", "rtde_tcp_force"}
    source = ft.make_ft_source(ft.RtdeTcpForceConfig(), get_force=lambda: [0.0] * 6)
    assert isinstance(source, ft.RtdeTcpForce) and source.latest().valid


def test_configs_load_from_yaml_as_a_tagged_union() -> None:
    import dataclasses

    yaml = pytest.importorskip("pydrake.common.yaml")
    # Built with make_dataclass: this module's postponed annotations would be strings.
    hardware = dataclasses.make_dataclass(
        "Hardware",
        [
            (
                "ft_source",
                ft.FtSourceConfig,
                dataclasses.field(default_factory=ft.RtdeTcpForceConfig),
            )
        ],
    )
    loaded = yaml.yaml_load_typed(
        schema=hardware, data="ft_source: !OptoForceEthernetConfig {port: 49153, speed: 4}"
    )
    assert isinstance(loaded.ft_source, ft.OptoForceEthernetConfig)
    source = loaded.ft_source
    assert (source.kind, source.port, source.speed) == ("optoforce_ethernet", 49153, 4)
    assert yaml.yaml_load_typed(schema=hardware, data="{}").ft_source.kind == "rtde_tcp_force"
