"""The runtime against ``device-sim`` in its own process, over UDP on loopback.

Bad packets are made by a proxy between the two that corrupts, truncates, repeats, reorders and
delays the device's samples on a fixed schedule, so each count can be checked exactly.
"""

from __future__ import annotations

import math
import socket
import threading
import time
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from headmotion.config import load_config
from headmotion.control.cascade import Mode
from headmotion.runtime import protocol as wire
from headmotion.runtime.device import UdpDevice
from headmotion.runtime.loop import run_loop, warm_up
from tests.runtime.conftest import write_config

# A host stall of tens of ms must not trip the device's watchdog here: these tests are about
# the packets (the watchdog has its own test).
PATIENT_WATCHDOG = "[runtime]\nwatchdog_ms = 500\n"
KEY = b"a shared key of 32 bytes, for me"


def round_trip(url_port: int, config: Any, duration_s: float, key: bytes | None = None) -> Any:
    link = UdpDevice(("127.0.0.1", url_port), config.simulation.control_period_s, key=key)
    link.open()
    try:
        return run_loop(link, config, Mode.FORCE_DOB, True, duration_s, realtime=True)
    finally:
        link.close()


def test_ten_seconds_at_1_khz_lose_no_packets(device_sim, tmp_path: Path) -> None:
    config_file = write_config(tmp_path / "runtime.toml", PATIENT_WATCHDOG)
    config = load_config(path=config_file)
    warm_up(config, Mode.FORCE_DOB)
    with device_sim("--config", str(config_file)) as sim:
        result = round_trip(sim.port, config, 10.0)
        device = sim.stop()
    summary = result.summary()
    assert summary["packets"]["lost"] == 0
    assert summary["packets"]["bad_checksum"] == summary["packets"]["rejected"] == 0
    # one sample or one miss per period; after a host stall the schedule restarts rather than
    # catching up, so a stalled host runs fewer periods, never more
    periods = result.samples + result.missed
    assert 5_000 <= periods <= 10_050, periods
    jitter = summary["jitter_us"]
    assert set(jitter) == {"p50", "p99", "max"}
    assert all(math.isfinite(value) and value >= 0.0 for value in jitter.values())
    assert jitter["p50"] <= jitter["p99"] <= jitter["max"]
    assert 0 <= summary["overruns"] <= periods
    compute = result.compute_us
    assert 0.0 < compute["p50"] <= compute["p99"] <= compute["max"]
    # the device saw every command the runtime sent, none rejected
    assert device["packets"]["rejected"] == device["invalid_commands"] == 0
    assert device["packets"]["used"] >= result.samples


class ChaosProxy:
    """Forwards runtime <-> device, and spoils the device's samples on a schedule by seq."""

    DELAY_S = 0.003
    CHAOS_END = 3_000  # sequence numbers: the test runs 4 s at 1 kHz

    def __init__(self, device_port: int, tag_size: int = 0) -> None:
        self.runtime_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.runtime_side.bind(("127.0.0.1", 0))
        self.device_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.device_side.bind(("127.0.0.1", 0))
        self.device_side.connect(("127.0.0.1", device_port))
        self.port = self.runtime_side.getsockname()[1]
        self.runtime: tuple[str, int] | None = None
        self.tag_size = tag_size
        self.made = {"bad_checksum": 0, "malformed": 0, "duplicate": 0, "late": 0, "bad_key": 0}
        self.held: bytes | None = None
        self.stop = threading.Event()
        self.threads = [
            threading.Thread(target=self._upstream, daemon=True),
            threading.Thread(target=self._downstream, daemon=True),
        ]
        for thread in self.threads:
            thread.start()

    def _upstream(self) -> None:
        self.runtime_side.settimeout(0.05)
        while not self.stop.is_set():
            try:
                data, self.runtime = self.runtime_side.recvfrom(256)
            except TimeoutError:
                continue
            self.device_side.send(data)

    def _to_runtime(self, data: bytes) -> None:
        assert self.runtime is not None
        self.runtime_side.sendto(data, self.runtime)

    def _downstream(self) -> None:
        self.device_side.settimeout(0.05)
        while not self.stop.is_set():
            try:
                data = self.device_side.recv(256)
            except TimeoutError:
                continue
            if data[3] != wire.SAMPLE:
                self._to_runtime(data)
                continue
            seq = int.from_bytes(data[4:8], "little")
            if self.held is not None:  # the reordered one goes after its successor
                self._to_runtime(data)
                self._to_runtime(self.held)
                self.held = None
                self.made["late"] += 1
                continue
            if seq < 200 or seq >= self.CHAOS_END:
                # leave the pairing and synchronisation alone, and the run's last second:
                # a packet mangled there may reach a runtime that has stopped reading
                self._to_runtime(data)
            elif seq % 97 == 5:
                spoiled = bytearray(data)
                spoiled[20] ^= 0x40
                self._to_runtime(bytes(spoiled))
                self.made["bad_checksum"] += 1
                self._to_runtime(data)
            elif seq % 89 == 7:
                self._to_runtime(data[:11])
                self.made["malformed"] += 1
                self._to_runtime(data)
            elif seq % 83 == 11:
                self._to_runtime(data)
                self._to_runtime(data)
                self.made["duplicate"] += 1
            elif seq % 79 == 13:
                self.held = data
            elif seq % 73 == 17:
                threading.Timer(self.DELAY_S, self._to_runtime, (data,)).start()
                self.made["late"] += 1
            elif self.tag_size and seq % 71 == 19:
                spoiled = bytearray(data)
                spoiled[-1] ^= 0x01  # the tag, not the CRC: only the key can tell
                self._to_runtime(bytes(spoiled))
                self.made["bad_key"] += 1
                self._to_runtime(data)
            else:
                self._to_runtime(data)

    def close(self) -> None:
        self.stop.set()
        for thread in self.threads:
            thread.join()
        self.runtime_side.close()
        self.device_side.close()


@pytest.mark.parametrize("keyed", [False, True], ids=["plain", "keyed"])
def test_bad_packets_are_dropped_and_counted(device_sim, tmp_path: Path, keyed: bool) -> None:
    config_file = write_config(tmp_path / "runtime.toml", PATIENT_WATCHDOG)
    config = load_config(path=config_file)
    key_args: list[str] = []
    if keyed:
        (tmp_path / "key").write_bytes(KEY)
        key_args = ["--key-file", str(tmp_path / "key")]
    warm_up(config, Mode.FORCE_DOB)
    with device_sim("--config", str(config_file), *key_args) as sim:
        proxy = ChaosProxy(sim.port, wire.TAG_SIZE if keyed else 0)
        try:
            started = time.monotonic()
            result = round_trip(proxy.port, config, 4.0, KEY if keyed else None)
            elapsed = time.monotonic() - started
        finally:
            proxy.close()
        device = sim.stop()
    counts = result.packets
    made = proxy.made
    assert made["bad_checksum"] > 0 and made["duplicate"] > 0 and made["late"] > 2
    assert counts["bad_checksum"] == made["bad_checksum"]
    assert counts["malformed"] == made["malformed"]
    assert counts["bad_key"] == made["bad_key"]
    assert counts["duplicate"] == made["duplicate"]
    assert counts["late"] >= made["late"]  # the host may add its own
    assert counts["lost"] == 0  # every late one was recognised as late, not lost
    # the loop kept going: one sample or one miss per period, and no more
    assert 2_000 <= result.samples + result.missed <= 4_050
    assert elapsed < 4.0 + config.runtime.end_timeout_s + 1.0
    assert device["packets"]["rejected"] == 0


def test_device_ignores_other_peers_and_bad_commands(device_sim, tmp_path: Path) -> None:
    config_file = write_config(tmp_path / "runtime.toml", PATIENT_WATCHDOG)
    config = load_config(path=config_file)
    warm_up(config, Mode.FORCE_DOB)
    buf, words = wire.packet_buffer()
    with device_sim("--config", str(config_file)) as sim:
        link = UdpDevice(("127.0.0.1", sim.port), config.simulation.control_period_s)
        link.open()  # the runtime pairs first
        intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        intruder.bind(("127.0.0.1", 0))
        intruder.settimeout(0.2)
        for kind, a in ((wire.HELLO, 1e6), (wire.COMMAND, 5.0), (wire.COMMAND, -5.0)):
            if kind == wire.HELLO:
                n = wire.encode_hello(buf, 1, 0, int(a))
            else:
                n = wire.encode_command(buf, words, 1, 0, a, 0.0, wire.ENABLE)
            intruder.sendto(buf[:n].tobytes(), ("127.0.0.1", sim.port))
        with pytest.raises(TimeoutError):
            intruder.recv(256)  # never answered
        # from the paired address: a voltage beyond the stage's limit, and a NaN, are refused
        for stage_v in (1e9, math.nan):
            n = wire.encode_command(buf, words, 1, 0, stage_v, 0.0, wire.ENABLE)
            link._socket.send(buf[:n].tobytes())  # type: ignore[union-attr]
        time.sleep(0.05)
        assert not link.read(time.monotonic_ns() + 50_000_000)  # no sample answers them
        link.close()
        intruder.close()
        device = sim.stop()
    assert device["packets"]["unknown_peer"] == 3
    assert device["invalid_commands"] == 2
    assert device["periods"] == 0  # nothing moved the rig


@settings(
    max_examples=150,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(st.lists(st.binary(min_size=0, max_size=wire.MAX_PACKET + 4), min_size=1, max_size=8))
def test_fuzzed_datagrams_never_stop_the_device(device_sim_for_fuzz, datagrams) -> None:
    """Random datagrams from an unknown peer: the device neither stops nor answers them."""
    sim, sender = device_sim_for_fuzz
    for data in datagrams:
        if len(data) >= 8 and data[:2] == b"HM" and data[3] == wire.HELLO:
            continue  # a valid-looking HELLO could pair: keep the device unpaired
        sender.sendto(data, ("127.0.0.1", sim.port))
    assert sim.process.poll() is None, sim.process.returncode
    with pytest.raises(BlockingIOError):  # nothing ever answers an unpaired device's garbage
        sender.recv(256)


def test_after_fuzzed_datagrams_the_device_still_pairs(device_sim_for_fuzz) -> None:
    """The same device as the fuzz test's: alive, a valid HELLO still pairs, nothing moved."""
    sim, sender = device_sim_for_fuzz
    buf, _ = wire.packet_buffer()
    n = wire.encode_hello(buf, 0, 0, 1_000_000)
    sender.setblocking(True)
    sender.settimeout(2.0)
    sender.sendto(buf[:n].tobytes(), ("127.0.0.1", sim.port))
    answer = sender.recv(256)
    assert answer[:2] == b"HM" and answer[3] == wire.HELLO
    assert zlib.crc32(answer[:-4]) == int.from_bytes(answer[-4:], "little")
    summary = sim.stop()
    assert sim.process.returncode in (0, -2, 130), sim.process.returncode
    assert summary["periods"] == 0
    assert summary["packets"]["received"] > 0
    assert np.isfinite(summary["position_mm"])


@pytest.fixture(scope="module")
def device_sim_for_fuzz(tmp_path_factory) -> Any:
    """One device-sim for all the fuzz examples, and a socket that sends them (non-blocking)."""
    from tests.runtime.conftest import DeviceSimProcess

    sim = DeviceSimProcess([])
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sender.bind(("127.0.0.1", 0))
    sender.setblocking(False)
    yield sim, sender
    sender.close()
    if sim.process.poll() is None:
        sim.process.kill()
        sim.process.wait()


def test_answers_held_back_by_a_long_stall_count_late_not_lost() -> None:
    """A device side that stalls for 150 periods and then answers every command it got: the
    answers are late (they came), not lost, and none is counted twice."""
    device = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    device.bind(("127.0.0.1", 0))
    device.settimeout(2.0)
    link = UdpDevice(("127.0.0.1", device.getsockname()[1]), 0.001, answer_timeout_s=2.0)
    buf, words = wire.packet_buffer()
    held: list[tuple[int, Any]] = []

    def serve() -> None:
        data, peer = device.recvfrom(256)  # the HELLO
        n = wire.encode_hello(buf, 0, 0, 1_000_000)
        device.sendto(buf[:n].tobytes(), peer)
        for _ in range(200):
            data, peer = device.recvfrom(256)
            seq = int.from_bytes(data[4:8], "little")
            n = wire.encode_sample(buf, words, seq, seq * 1_000_000, 0.1, 0.04, 0.0, 3)
            held.append((seq, buf[:n].tobytes()))
            if len(held) > 150:  # the stall is over: everything it held, in order
                for _, packet in held:
                    device.sendto(packet, peer)
                held.clear()
        for _, packet in held:  # and the rest, at once
            device.sendto(packet, peer)

    server = threading.Thread(target=serve, daemon=True)
    server.start()
    link.open()
    try:
        for seq in range(1, 201):
            link.write(seq, 0.0, 0.0, False)
            link.read(time.monotonic_ns() + 1_000_000)
        deadline = time.monotonic() + 2.0
        while link.counts.lost and time.monotonic() < deadline:  # the last burst
            link.read(time.monotonic_ns() + 1_000_000)
    finally:
        server.join(timeout=5.0)
        link.close()
        device.close()
    assert link.counts.duplicate == 0
    assert link.counts.lost == 0
    assert link.counts.late >= 150  # the stall's, and those of the last burst
    assert link.counts.late + link.counts.used == 200
