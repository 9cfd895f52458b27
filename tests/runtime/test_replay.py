"""Freshness and strangers (protocol version 2): recorded packets replayed, in the same run and
in a later one, signed and not; a runtime killed while its commands are replayed; a flood
from another port; and the standard-library client of docs/protocol.md against device-sim.

Every run here is in lock-step, so what reaches the stage and the controller is decided by
the packets alone, never by the host's timing: the counts are exact on a loaded host. Every
loop is bounded in count (and every wait in time).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from headmotion.config import load_config
from headmotion.control.cascade import Mode
from headmotion.runtime import protocol as wire
from headmotion.runtime.device import UdpDevice
from headmotion.runtime.loop import run_loop
from tests.runtime.conftest import write_config
from tests.runtime.test_link import KEY, PATIENT, WAIT_S, round_trip
from tests.runtime.test_protocol import snippet_namespace


class RecordingProxy:
    """Forwards runtime <-> device and records every datagram; on a schedule by the device's
    sample seq it replays recorded ones in both directions, before the genuine packet.

    ``replay_commands`` and ``replay_samples`` are the device sample seqs at which a recorded
    command is sent to the device (the one 50 commands back) and a recorded sample to the
    runtime (the one 50 back); ``foreign`` holds packets of another session to replay as well.
    """

    def __init__(self, device_port: int) -> None:
        self.runtime_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.runtime_side.bind(("127.0.0.1", 0))
        self.device_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.device_side.bind(("127.0.0.1", 0))
        self.device_side.connect(("127.0.0.1", device_port))
        self.port = self.runtime_side.getsockname()[1]
        self.runtime: tuple[str, int] | None = None
        self.commands: list[bytes] = []
        self.samples: list[bytes] = []
        self.hellos: list[bytes] = []
        self.replay_at: set[int] = set()
        self.foreign_commands: list[bytes] = []
        self.foreign_samples: list[bytes] = []
        self.made = {"commands": 0, "samples": 0}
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
            (self.hellos if data[3] == wire.HELLO else self.commands).append(data)
            self.device_side.send(data)

    def _downstream(self) -> None:
        self.device_side.settimeout(0.05)
        while not self.stop.is_set():
            try:
                data = self.device_side.recv(256)
            except (TimeoutError, ConnectionRefusedError):
                continue
            assert self.runtime is not None
            if data[3] == wire.SAMPLE:
                self.samples.append(data)
                seq = int.from_bytes(data[4:8], "little")
                if seq in self.replay_at:
                    # an old command to the device (it must not move the rig), then an old
                    # sample to the runtime (it must not reach the controller), and the same
                    # of another session
                    self.device_side.send(self.commands[-50])
                    self.runtime_side.sendto(self.samples[-50], self.runtime)
                    self.made["commands"] += 1
                    self.made["samples"] += 1
                    if self.foreign_commands:
                        self.device_side.send(self.foreign_commands[seq % 500])
                        self.runtime_side.sendto(self.foreign_samples[seq % 500], self.runtime)
                        self.made["commands"] += 1
                        self.made["samples"] += 1
            self.runtime_side.sendto(data, self.runtime)

    def close(self) -> None:
        self.stop.set()
        for thread in self.threads:
            thread.join()
        self.runtime_side.close()
        self.device_side.close()


@pytest.mark.parametrize("keyed", [False, True], ids=["plain", "signed"])
def test_replays_in_this_run_and_a_later_one_reach_nothing(
    device_sim, tmp_path: Path, keyed: bool
) -> None:
    """Recorded commands and samples replayed within the run, and the first run's replayed
    into a second run with the same key file (and its HELLO too): every one is counted
    ``replayed``, and the controller's commands equal those of a run without a proxy."""
    config_file = write_config(tmp_path / "runtime.toml", PATIENT)
    config = load_config(path=config_file)
    key_args: list[str] = []
    if keyed:
        (tmp_path / "key").write_bytes(KEY)
        key_args = ["--key-file", str(tmp_path / "key")]
    key = KEY if keyed else None
    with device_sim("--lockstep", "--config", str(config_file), *key_args) as sim:
        clean = round_trip(sim.port, config, 2.0, key)
        proxy = RecordingProxy(sim.port)
        proxy.replay_at = set(range(100, 1_800, 37))  # 46 times, in the run's middle
        try:
            first = round_trip(proxy.port, config, 2.0, key)
            first_made = dict(proxy.made)
            # a later run, through a fresh proxy, with the first run's packets replayed into it
            later = RecordingProxy(sim.port)
            later.replay_at = proxy.replay_at
            later.foreign_commands = proxy.commands[:500]
            later.foreign_samples = proxy.samples[:500]
            try:
                link = UdpDevice(
                    ("127.0.0.1", later.port),
                    config.simulation.control_period_s,
                    key=key,
                    answer_timeout_s=config.runtime.answer_timeout_s,
                    lockstep=True,
                )
                link.open()
                later.device_side.send(proxy.hellos[0])  # the first run's HELLO, mid-session
                try:
                    second = run_loop(
                        link,
                        config,
                        Mode.FORCE_DOB,
                        True,
                        2.0,
                        keep_commands=True,
                        lockstep=True,
                        realtime=False,
                    )
                finally:
                    link.close()
                second_made = dict(later.made)
            finally:
                later.close()
        finally:
            proxy.close()
        device = sim.stop()
    assert first_made["commands"] == 46 and second_made["commands"] == 92
    for result, made in ((first, first_made), (second, second_made)):
        assert result.packets["replayed"] == made["samples"]
        assert result.packets["rejected"] == result.packets["replayed"]
        assert result.packets["lost"] == result.packets["late"] == 0
        # nothing replayed reached the controller: the same commands as without the proxy
        np.testing.assert_array_equal(result.commands, clean.commands)
    # nothing replayed reached the stage: every command of the device's replays counted, and
    # the first run's HELLO too (its nonce is a past session's)
    packets = device["packets"]
    assert packets["replayed"] == first_made["commands"] + second_made["commands"] + 1
    assert packets["rejected"] == packets["replayed"]
    assert device["sessions"] == 3 and not device["watchdog_tripped"]
    assert device["periods"] == clean.samples  # the last session's rig, as clean as the first


def test_a_killed_runtimes_replayed_commands_do_not_feed_the_watchdog(
    device_sim, tmp_path: Path
) -> None:
    """``kill -9`` of a lock-step run; then 400 of its captured commands are replayed from its
    own address: all are counted ``replayed``, none moves the rig, and the watchdog trips on
    the last genuine command (judged in the rig's periods, not in wall time)."""
    silence_s = 2.0
    config_file = write_config(
        tmp_path / "runtime.toml",
        f"[runtime]\nsilence_timeout_s = {silence_s}\nanswer_timeout_s = 30.0\n",
    )
    with device_sim("--lockstep", "--config", str(config_file)) as sim:
        proxy = RecordingProxy(sim.port)
        run = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "headmotion",
                "run",
                "--device",
                f"udp://127.0.0.1:{proxy.port}",
                "--lockstep",
                "--hold-force",
                "--duration",
                "60",
                "--config",
                str(config_file),
                "--json",
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env={**os.environ},
        )
        try:
            give_up = time.monotonic() + 300.0  # a cold numba cache compiles first
            while len(proxy.commands) < 2_000 and time.monotonic() < give_up:
                time.sleep(0.01)
            run.send_signal(signal.SIGKILL)
            run.wait(timeout=WAIT_S)
            for i, packet in enumerate(proxy.commands[-400:]):
                proxy.device_side.send(packet)
                if i % 50 == 49:  # in bursts the device's socket buffer holds: none dropped
                    time.sleep(0.01)
            tripped = sim.wait_for("watchdog", WAIT_S)
            # by the trip the device has been silent for silence_s: the proxy has forwarded
            # all the runtime sent before it was killed
            genuine = len(proxy.commands)
            last_genuine_seq = int.from_bytes(proxy.commands[-1][4:8], "little")
        finally:
            proxy.close()
            if run.poll() is None:
                run.kill()
                run.wait()
        device = sim.stop()
    assert genuine >= 2_000
    assert device["packets"]["replayed"] == 400
    assert device["packets"]["used"] == genuine  # every genuine command, and nothing else
    assert tripped["last_command_seq"] == last_genuine_seq
    assert device["watchdog_tripped"]


def test_a_flood_from_another_port_is_counted_and_never_applied(device_sim, tmp_path: Path) -> None:
    """20 000 valid-looking COMMANDs (with the session's own id) from another local port, to
    the device and to the runtime, during a lock-step hold-force: every one is counted
    ``unknown_peer`` on the side it was sent to, none moves the rig or reaches the
    controller, and the watchdog does not trip."""
    config_file = write_config(tmp_path / "runtime.toml", PATIENT)
    config = load_config(path=config_file)
    flood = 20_000
    with device_sim("--lockstep", "--config", str(config_file)) as sim:
        clean = round_trip(sim.port, config, 2.0)
        link = UdpDevice(
            ("127.0.0.1", sim.port),
            config.simulation.control_period_s,
            answer_timeout_s=config.runtime.answer_timeout_s,
            lockstep=True,
        )
        link.open()
        runtime_port = link._socket.getsockname()[1]  # type: ignore[union-attr]
        stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        stranger.bind(("127.0.0.1", 0))
        buf, words = wire.packet_buffer()

        def send_flood() -> None:
            head = np.array([0, 0, link.link.session], dtype=np.int64)
            for i in range(flood):
                head[0] = 10_000 + i
                n = wire.encode_command(buf, words, head, 5.0, 0.0, wire.ENABLE)
                target = sim.port if i % 2 == 0 else runtime_port
                stranger.sendto(buf[:n].tobytes(), ("127.0.0.1", target))

        flooder = threading.Thread(target=send_flood, daemon=True)
        flooder.start()
        try:
            result = run_loop(
                link,
                config,
                Mode.FORCE_DOB,
                True,
                2.0,
                keep_commands=True,
                lockstep=True,
                realtime=False,
            )
        finally:
            flooder.join(timeout=WAIT_S)
            link.close()
            stranger.close()
        device = sim.stop()
    assert not flooder.is_alive()
    np.testing.assert_array_equal(result.commands, clean.commands)
    assert link.counts.unknown_peer == flood // 2  # counted at close: read, or dropped
    assert device["packets"]["unknown_peer"] == flood // 2
    # the two runs' commands only
    assert device["packets"]["used"] == clean.samples + result.samples
    assert not device["watchdog_tripped"] and device["sessions"] == 2


def test_the_pages_standard_library_client_runs_against_device_sim(
    device_sim, tmp_path: Path
) -> None:
    """The client of docs/protocol.md pairs (signed) with device-sim, exchanges 20 commands,
    and a command it sends twice is counted ``replayed`` and not answered."""
    namespace = snippet_namespace()
    (tmp_path / "key").write_bytes(KEY)
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", 0))
    client.settimeout(WAIT_S)
    nonce = os.urandom(16)
    with device_sim("--lockstep", "--key-file", str(tmp_path / "key")) as sim:
        client.connect(("127.0.0.1", sim.port))
        client.send(namespace["build_hello"](0, 1_000_000, nonce, True, KEY))
        answer = client.recv(256)
        session_key, session = namespace["derive_session"](KEY, nonce, answer[32:48])
        hello = namespace["parse"](answer, session, session_key)
        assert (hello["kind"], hello["session"], hello["period_ns"]) == (1, session, 1_000_000)
        times = []
        for seq in range(20):
            command = namespace["build_command"](session, seq, 0, 0.0, -0.3, False, session_key)
            client.send(command)
            if seq == 10:
                client.send(command)  # again: a replay, never answered
            sample = namespace["parse"](client.recv(256), session, session_key)
            assert sample["answers"] == seq and sample["seq"] == seq
            times.append(sample["time_ns"])
        client.close()
        device = sim.stop()
    assert times == [k * 1_000_000 for k in range(20)]  # the session clock, from 0
    assert device["packets"]["replayed"] == 1 and device["packets"]["used"] == 20


def test_a_device_with_another_period_is_refused_with_one_line(device_sim, tmp_path: Path) -> None:
    config_file = write_config(tmp_path / "slow.toml", "[simulation]\ncontrol_period_s = 0.002\n")
    with device_sim("--lockstep", "--config", str(config_file)) as sim:
        link = UdpDevice(("127.0.0.1", sim.port), 0.001, lockstep=True, answer_timeout_s=WAIT_S)
        with pytest.raises(Exception, match="period of 2000000 ns, this run with 1000000 ns"):
            link.open()
        link.close()
        refused = sim.wait_for("refused", WAIT_S)
        device = sim.stop()
    assert "period" in refused["reason"] and device["sessions"] == 0


def test_samples_whose_clock_goes_back_are_refused() -> None:
    from tests.runtime.test_link import ScriptedDevice

    device = ScriptedDevice()
    link = UdpDevice(("127.0.0.1", device.port), 0.001, answer_timeout_s=WAIT_S)

    def serve() -> None:
        device.pair()
        for _ in range(3):
            seq = device.command_seq()
            device.send(device.sample(seq))
            if seq == 1:  # then a fresh seq, but stamped before the sample it follows
                head = device.link.stamp(0)
                n = wire.encode_sample(
                    device.link.tx, device.link.tx_words, head, 0.1, 0.04, 0.0, seq, 3
                )
                device.send(device.link.tx[:n].tobytes())

    server = threading.Thread(target=serve, daemon=True)
    server.start()
    link.open()
    got = []
    try:
        for seq in range(3):
            link.write(seq, 0.0, 0.0, False)
            got.append(link.read(time.monotonic_ns() + round(WAIT_S * 1e9)))
    finally:
        server.join(timeout=WAIT_S)
        link.close()
        device.socket.close()
    assert got == [True, True, True]
    assert link.counts.invalid == 1 and link.counts.used == 3
