"""The runtime against ``device-sim`` in its own process, over UDP on loopback.

The tests of the link's logic run in lock-step (``run --lockstep``, ``device-sim --lockstep``):
each command is answered whenever it comes, so the counts are exact on a loaded host. Bad
packets are made by a proxy between the two that corrupts, truncates, repeats, replays and
delays the device's samples on a fixed schedule by seq. How late and reordered answers are told
apart in real time is checked against a scripted device, without any deadline deciding the
outcome. The real-time figures (jitter, overruns, lost packets, whether the host gets in step
at all) are measured by ``benchmarks/runtime.py``, not asserted here: on a loaded 2-core
machine device-sim may not answer a single command within its period for seconds.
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

# A host stall of seconds must not end these runs: they are about the packets (the watchdog,
# the sync and the supervisor's timing checks have their own tests).
PATIENT = """
[runtime]
watchdog_ms = 10000
answer_timeout_s = 30.0
silence_timeout_s = 30.0

[supervisor]
max_overruns = 100000
max_gap_s = 30.0
max_missing_samples = 100000
"""
KEY = b"a shared key of 32 bytes, for me"
WAIT_S = 30.0  # the longest any packet on loopback is waited for, however loaded the host


def round_trip(
    url_port: int, config: Any, duration_s: float, key: bytes | None = None, lockstep=True
) -> Any:
    link = UdpDevice(
        ("127.0.0.1", url_port),
        config.simulation.control_period_s,
        key=key,
        answer_timeout_s=config.runtime.answer_timeout_s,
        lockstep=lockstep,
    )
    link.open()
    try:
        return run_loop(
            link,
            config,
            Mode.FORCE_DOB,
            True,
            duration_s,
            realtime=not lockstep,
            keep_commands=True,
            lockstep=lockstep,
        )
    finally:
        link.close()


def test_ten_thousand_exchanges_in_lockstep_lose_no_packet(device_sim, tmp_path: Path) -> None:
    config_file = write_config(tmp_path / "runtime.toml", PATIENT)
    config = load_config(path=config_file)
    with device_sim("--lockstep", "--config", str(config_file)) as sim:
        result = round_trip(sim.port, config, 10.0)
        device = sim.stop()
    packets = result.packets
    assert result.samples >= 10_000 and result.missed == 0 and result.overruns == 0
    assert packets["used"] == result.samples - 1  # every command answered once, in order
    assert packets["lost"] == packets["late"] == packets["rejected"] == 0
    # the device saw every command, none rejected, and moved one period for each
    assert device["packets"]["used"] == device["periods"] == result.samples
    assert device["packets"]["rejected"] == device["invalid_commands"] == 0
    assert result.success, result.reason


class ChaosProxy:
    """Forwards runtime <-> device, and spoils the device's samples on a schedule by seq.

    For a lock-step pair: each spoiled sample is followed by the good one (the runtime waits
    for it), a repeated one comes twice, a replayed one is the previous sample sent again
    before this one, and a delayed one comes 3 ms late.
    """

    DELAY_S = 0.003
    CHAOS_START, CHAOS_END = 200, 3_000  # seqs: the runs last 4 s at 1 kHz

    def __init__(self, device_port: int, tag_size: int = 0) -> None:
        self.runtime_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.runtime_side.bind(("127.0.0.1", 0))
        self.device_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.device_side.bind(("127.0.0.1", 0))
        self.device_side.connect(("127.0.0.1", device_port))
        self.port = self.runtime_side.getsockname()[1]
        self.runtime: tuple[str, int] | None = None
        self.tag_size = tag_size
        self.made = {"bad_checksum": 0, "malformed": 0, "replayed": 0, "delayed": 0, "bad_key": 0}
        self.previous: bytes | None = None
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
            previous, self.previous = self.previous, data
            if not self.CHAOS_START <= seq < self.CHAOS_END:
                # leave the start alone, and the run's last second: a packet sent there may
                # reach a runtime that has stopped reading
                self._to_runtime(data)
            elif seq % 97 == 5:
                spoiled = bytearray(data)
                spoiled[30] ^= 0x40  # a payload byte (the tag, when keyed, catches it first)
                self._to_runtime(bytes(spoiled))
                self.made["bad_key" if self.tag_size else "bad_checksum"] += 1
                self._to_runtime(data)
            elif seq % 89 == 7:
                self._to_runtime(data[:11])
                self.made["malformed"] += 1
                self._to_runtime(data)
            elif seq % 83 == 11:
                self._to_runtime(data)
                self._to_runtime(data)
                self.made["replayed"] += 1
            elif seq % 79 == 13 and previous is not None:
                self._to_runtime(previous)  # a replay of the sample before: already used
                self._to_runtime(data)
                self.made["replayed"] += 1
            elif seq % 73 == 17:
                threading.Timer(self.DELAY_S, self._to_runtime, (data,)).start()
                self.made["delayed"] += 1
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
    """Every spoiled, repeated or replayed sample is counted as what it is and never reaches
    the controller: its commands equal those of a clean run against the same device."""
    config_file = write_config(tmp_path / "runtime.toml", PATIENT)
    config = load_config(path=config_file)
    key_args: list[str] = []
    if keyed:
        (tmp_path / "key").write_bytes(KEY)
        key_args = ["--key-file", str(tmp_path / "key")]
    key = KEY if keyed else None
    with device_sim("--lockstep", "--config", str(config_file), *key_args) as sim:
        clean = round_trip(sim.port, config, 4.0, key)
        proxy = ChaosProxy(sim.port, wire.TAG_SIZE if keyed else 0)
        try:
            result = round_trip(proxy.port, config, 4.0, key)
        finally:
            proxy.close()
        device = sim.stop()
    counts = result.packets
    made = proxy.made
    assert made["bad_key" if keyed else "bad_checksum"] > 0
    assert made["replayed"] > 0 and made["delayed"] > 2
    assert counts["bad_checksum"] == made["bad_checksum"] and (made["bad_checksum"] > 0) != keyed
    assert counts["malformed"] == made["malformed"]
    assert counts["bad_key"] == made["bad_key"] and (made["bad_key"] > 0) == keyed
    assert counts["replayed"] == made["replayed"]  # a repeat is a replay: its seq is not new
    assert counts["duplicate"] == 0
    assert counts["lost"] == counts["late"] == 0  # in lock-step a delayed answer is awaited
    assert counts["used"] == result.samples - 1
    np.testing.assert_array_equal(result.commands, clean.commands)
    assert device["packets"]["rejected"] == 0 and device["sessions"] == 2


class ScriptedDevice:
    """A device side written with the codec, for tests whose device is a script: it pairs,
    and then sends the samples the test makes (each with the next seq, 1 ms later)."""

    def __init__(self) -> None:
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.socket.bind(("127.0.0.1", 0))
        self.socket.settimeout(WAIT_S)
        self.port = self.socket.getsockname()[1]
        self.link = wire.Link(None)
        self.peer: Any = None

    def pair(self) -> None:
        data, self.peer = self.socket.recvfrom(256)  # the HELLO
        self.link.rx[: len(data)] = np.frombuffer(data, np.uint8)
        assert self.link.check(len(data)) == wire.OK
        nonce = wire.new_nonce()
        self.link.begin(data[32:48], nonce.tobytes())
        n = wire.encode_hello(self.link.tx, 0, 0, self.link.session, 1_000_000, nonce, 0)
        self.socket.sendto(self.link.tx[:n].tobytes(), self.peer)

    def command_seq(self) -> int:
        data, self.peer = self.socket.recvfrom(256)
        return int.from_bytes(data[4:8], "little")

    def sample(self, answers: int) -> bytes:
        head = self.link.stamp(0)
        head[1] = (head[0] + 1) * 1_000_000
        n = wire.encode_sample(self.link.tx, self.link.tx_words, head, 0.1, 0.04, 0.0, answers, 3)
        return self.link.tx[:n].tobytes()

    def send(self, packet: bytes) -> None:
        self.socket.sendto(packet, self.peer)


def test_late_and_repeated_answers_are_told_apart() -> None:
    """A scripted device answers command 5 only after command 6 (a reordering), answers 8
    twice (the second a new sample), sends that second answer again byte for byte, and
    answers 9 before its time runs out: the runtime counts 5 late (not lost, not used), the
    second answer to 8 a duplicate, its copy a replay, and uses every other answer. What the
    device sends is decided by the commands it got, never by a clock, so the counts hold on
    any host."""
    device = ScriptedDevice()
    link = UdpDevice(("127.0.0.1", device.port), 0.001, answer_timeout_s=WAIT_S)

    def serve() -> None:
        device.pair()
        for _ in range(10):
            seq = device.command_seq()
            if seq == 5:
                continue  # held back
            device.send(device.sample(seq))
            if seq == 6:
                device.send(device.sample(5))  # after its successor
            if seq == 8:
                again = device.sample(8)
                device.send(again)  # a second answer
                device.send(again)  # and a copy of it

    server = threading.Thread(target=serve, daemon=True)
    server.start()
    link.open()
    got = []
    try:
        for seq in range(10):  # the wire's seq: the link's own counter, from 0
            link.write(seq, 0.0, 0.0, False)
            # wait as long as it takes for an answer that was sent; for 5, which is not sent
            # until command 6, the wait runs out whatever its length
            wait_s = 0.05 if seq == 5 else WAIT_S
            got.append(link.read(time.monotonic_ns() + round(wait_s * 1e9)))
    finally:
        server.join(timeout=WAIT_S)
        link.close()
        device.socket.close()
    assert got == [True] * 5 + [False] + [True] * 4
    assert link.counts.used == 9 and link.counts.late == 1 and link.counts.lost == 0
    assert link.counts.duplicate == 1 and link.counts.replayed == 1


def test_device_ignores_other_peers_and_bad_commands(device_sim, tmp_path: Path) -> None:
    config_file = write_config(tmp_path / "runtime.toml", PATIENT)
    config = load_config(path=config_file)
    warm_up(config, Mode.FORCE_DOB)
    buf, words = wire.packet_buffer()
    with device_sim("--config", str(config_file)) as sim:
        link = UdpDevice(("127.0.0.1", sim.port), config.simulation.control_period_s)
        link.open()  # the runtime pairs first
        intruder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        intruder.bind(("127.0.0.1", 0))
        intruder.settimeout(0.2)
        head = np.array([1, 0, link.link.session], dtype=np.int64)  # even the right session
        for kind, a in ((wire.HELLO, 1e6), (wire.COMMAND, 5.0), (wire.COMMAND, -5.0)):
            if kind == wire.HELLO:
                n = wire.encode_hello(buf, 1, 0, 0, int(a), wire.new_nonce(), 0)
            else:
                n = wire.encode_command(buf, words, head, a, 0.0, wire.ENABLE)
            intruder.sendto(buf[:n].tobytes(), ("127.0.0.1", sim.port))
        with pytest.raises(TimeoutError):
            intruder.recv(256)  # never answered
        # from the paired address: a voltage beyond the stage's limit, a cutter target beyond
        # its travel (both fresh, well formed: invalid), and a NaN (malformed), are refused
        for stage_v, cutter in ((1e9, 0.0), (0.0, 1e9), (math.nan, 0.0)):
            n = wire.encode_command(
                link.link.tx, link.link.tx_words, link.link.stamp(0), stage_v, cutter, 1
            )
            link._send(int(n))
        # then a valid command with the drive off: the device takes its datagrams in order,
        # so once this one is answered every one before it has been judged
        link.write(3, 0.0, config.cutter.in_tube_mm, False)
        assert link.read(time.monotonic_ns() + round(WAIT_S * 1e9))
        assert link.sample[wire.FIELD.answers] == 3
        assert link.counts.duplicate == 0 and link.counts.used == 1  # nothing answered before
        link.close()
        intruder.close()
        device = sim.stop()
    assert device["packets"]["unknown_peer"] == 3  # the second socket's, read or dropped
    assert device["invalid_commands"] == device["packets"]["invalid"] == 2
    assert device["packets"]["malformed"] == 1
    assert device["periods"] == 1  # only the valid command moved the rig


@settings(
    max_examples=150,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(st.lists(st.binary(min_size=0, max_size=wire.MAX_PACKET + 4), min_size=1, max_size=8))
@pytest.mark.xdist_group("fuzzed-device")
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


@pytest.mark.xdist_group("fuzzed-device")
def test_after_fuzzed_datagrams_the_device_still_pairs(device_sim_for_fuzz) -> None:
    """The same device as the fuzz test's (the same worker, :func:`pytest.mark.xdist_group`),
    sent a seeded burst of garbage of its own, so the check holds in any order: alive, a valid
    HELLO still pairs, nothing moved."""
    sim, sender = device_sim_for_fuzz
    rng = np.random.default_rng(15)
    for _ in range(200):
        data = rng.integers(0, 256, int(rng.integers(0, wire.MAX_PACKET + 5)), np.uint8)
        if len(data) >= 8 and bytes(data[:2]) == b"HM" and data[3] == wire.HELLO:
            continue
        sender.sendto(data.tobytes(), ("127.0.0.1", sim.port))
    buf, _ = wire.packet_buffer()
    n = wire.encode_hello(buf, 0, 0, 0, 1_000_000, wire.new_nonce(), 0)
    sender.setblocking(True)
    sender.settimeout(WAIT_S)  # it has every fuzzed datagram to get through first
    sender.sendto(buf[:n].tobytes(), ("127.0.0.1", sim.port))
    answer = sender.recv(256)
    assert answer[:2] == b"HM" and answer[3] == wire.HELLO
    assert zlib.crc32(answer[:-4]) == int.from_bytes(answer[-4:], "little")
    summary = sim.stop()
    assert sim.process.returncode in (0, -2, 130), sim.process.returncode
    assert summary["periods"] == 0
    assert summary["packets"]["received"] >= 1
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
    device = ScriptedDevice()
    link = UdpDevice(("127.0.0.1", device.port), 0.001, answer_timeout_s=WAIT_S)
    held: list[tuple[int, Any]] = []

    def serve() -> None:
        device.pair()
        for _ in range(200):
            seq = device.command_seq()
            held.append((seq, device.sample(seq)))
            if len(held) > 150:  # the stall is over: everything it held, in order
                for _, packet in held:
                    device.send(packet)
                held.clear()
        for _, packet in held:  # and the rest, at once
            device.send(packet)

    server = threading.Thread(target=serve, daemon=True)
    server.start()
    link.open()
    try:
        for seq in range(1, 201):
            link.write(seq, 0.0, 0.0, False)
            link.read(time.monotonic_ns() + 1_000_000)
        deadline = time.monotonic() + WAIT_S
        while link.counts.lost and time.monotonic() < deadline:  # the last burst
            link.read(time.monotonic_ns() + 1_000_000)
    finally:
        server.join(timeout=WAIT_S)
        link.close()
        device.socket.close()
    assert link.counts.duplicate == link.counts.replayed == 0
    assert link.counts.lost == 0
    assert link.counts.late >= 150  # the stall's, and those of the last burst
    assert link.counts.late + link.counts.used == 200
