"""device-sim's own retract after a watchdog trip, by direct calls on the rig object: it ends
at the distance, at the end of the stage's travel, or at its timeout, reports which, and then
drives 0 V.

The rig is driven period by period as ``DeviceSim`` does once its controller has gone (the
watchdog's command, one plant period, the next), with the clock given by the test: nothing
waits, nothing is timed.
"""

from __future__ import annotations

from typing import Any

import pytest

from headmotion.config import load_config, with_overrides
from headmotion.plant.head import parse_head_motion
from headmotion.runtime.devicesim import DeviceSim
from headmotion.sim import plant


def retract(overrides: dict[str, Any]) -> tuple[list[dict[str, Any]], list[float], Any]:
    """Trip the watchdog of a rig at rest and run it on its own until a retract has ended and
    a second as long has passed; the reports, the commands applied, the config."""
    config = with_overrides(load_config(), overrides)
    reports: list[dict[str, Any]] = []
    motion = parse_head_motion(config.procedure.head_motion)  # the stage never touches
    sim = DeviceSim(config, motion, report=reports.append)
    try:
        sim.commanded = sim.enable = True  # a controller enabled the drive, then fell silent
        sim.last_valid_ns = 0
        period_ns = sim.period_ns
        now = sim.watchdog_ns + 1  # the first period past the watchdog's time
        runtime = config.runtime
        periods = 2 * round(runtime.watchdog_retract_timeout_s * 1e9 / period_ns) + 10
        applied = []
        for _ in range(periods):
            command = sim._drive(float(sim.rig.state[plant.POSITION]), now)
            applied.append(command)
            sim._period(command)
            now += period_ns
    finally:
        sim.close()
    return reports, applied, config


def finished(reports: list[dict[str, Any]]) -> dict[str, Any]:
    kinds = [r["event"] for r in reports]
    assert kinds == ["watchdog", "retracted"], kinds  # one trip, one end, reported once
    return reports[1]


def check_drive(applied: list[float], config: Any, end: dict[str, Any]) -> None:
    """The retract command until the end, 0 V from then on."""
    k = end["periods_since_trip"]
    assert all(v == -config.runtime.watchdog_retract_v for v in applied[:k])
    assert all(v == 0.0 for v in applied[k:]) and len(applied) > k + 100


def test_the_retract_ends_at_its_distance() -> None:
    reports, applied, config = retract({})
    end = finished(reports)
    assert end["reason"] == "distance"
    trip = reports[0]["position_mm"]
    assert end["position_mm"] <= trip - config.runtime.watchdog_retract_mm
    check_drive(applied, config, end)


def test_the_retract_ends_at_the_end_of_travel() -> None:
    """The stage 2 mm from its travel's end: it can back 2 mm, not 5, and stops there."""
    reports, applied, config = retract({"stage": {"travel_min_mm": -2.0}})
    end = finished(reports)
    assert end["reason"] == "end-of-travel"
    assert end["position_mm"] == pytest.approx(config.stage.travel_min_mm)
    assert end["position_mm"] > reports[0]["position_mm"] - config.runtime.watchdog_retract_mm
    check_drive(applied, config, end)


def test_the_retract_ends_at_its_timeout_when_the_stage_cannot_back_far_enough() -> None:
    """A timeout of 0.1 s: at 3 V the stage (4 mm/s per volt) backs about 1.2 mm, not 5; the
    drive is turned off all the same, after exactly the timeout's periods."""
    timeout_s = 0.1
    reports, applied, config = retract({"runtime": {"watchdog_retract_timeout_s": timeout_s}})
    end = finished(reports)
    assert end["reason"] == "timeout"
    ts = config.simulation.control_period_s
    assert end["periods_since_trip"] == round(timeout_s / ts)
    backed = reports[0]["position_mm"] - end["position_mm"]
    assert 0.0 < backed < config.runtime.watchdog_retract_mm
    check_drive(applied, config, end)


def test_after_a_trip_samples_keep_their_own_seq_and_the_hello_starts_the_clock() -> None:
    """A paired device-sim whose watchdog trips: its HELLO answer has time_ns 0 (the session
    clock's start), and every SAMPLE it then sends on its own clock has a seq of its own, one
    above the last, answering the last command accepted, its time_ns on that same clock."""
    import socket
    import struct

    from headmotion.runtime import protocol as wire

    config = load_config()
    reports: list[dict[str, Any]] = []
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.settimeout(5.0)
    sim = DeviceSim(config, parse_head_motion(config.procedure.head_motion), report=reports.append)
    try:
        sim._pair(peer.getsockname(), bytes(wire.NONCE_SIZE))
        hello = peer.recv(256)
        sim.commanded = sim.enable = True  # a controller enabled the drive at command 7, then
        sim.last_seq = 7  # fell silent
        sim.last_valid_ns = 0
        now = sim.watchdog_ns + 1
        for _ in range(20):  # as DeviceSim runs once its controller has gone
            sim.applied = sim._drive(float(sim.rig.state[plant.POSITION]), now)
            sim._period(sim.applied)
            sim._reply(sim.last_seq, True)
            now += sim.period_ns
        samples = [peer.recv(256) for _ in range(20)]
    finally:
        sim.close()
        peer.close()
    header = struct.Struct("<2sBBIqq")
    assert header.unpack_from(hello)[2] == wire.HELLO and header.unpack_from(hello)[4] == 0
    seqs = [header.unpack_from(p)[3] for p in samples]
    assert seqs == list(range(20))  # the session's first SAMPLEs, counting on: never 7 again
    answers_at = wire.HEADER_SIZE + wire.SAMPLE_AT.answers
    flags_at = wire.HEADER_SIZE + wire.SAMPLE_AT.flags
    assert {struct.unpack_from("<I", p, answers_at)[0] for p in samples} == {7}
    assert all(struct.unpack_from("<I", p, flags_at)[0] & wire.WATCHDOG_TRIPPED for p in samples)
    times = [header.unpack_from(p)[4] for p in samples]
    assert times == [k * sim.period_ns for k in range(20)]  # the session clock, from the HELLO


def test_a_failed_sync_does_not_keep_the_device_from_the_next_run(device_sim, tmp_path) -> None:
    """A controller pairs, exchanges a few commands with the drive off and falls silent (a
    warm-up that failed); a new controller on another port is answered once the first has
    been silent for ``runtime.silence_timeout_s``."""
    import time

    from headmotion.runtime.device import UdpDevice
    from tests.runtime.conftest import write_config

    config_file = write_config(tmp_path / "c.toml", "[runtime]\nanswer_timeout_s = 60.0\n")
    config = load_config(path=config_file)
    ts = config.simulation.control_period_s
    with device_sim("--config", str(config_file)) as sim:
        first = UdpDevice(("127.0.0.1", sim.port), ts, answer_timeout_s=60.0)
        first.open()
        for seq in range(5):
            first.write(seq, 0.0, config.cutter.in_tube_mm, False)  # the drive never enabled
            first.read(time.monotonic_ns() + round(60.0 * 1e9))
        first.close()  # silent from here on
        second = UdpDevice(("127.0.0.1", sim.port), ts, answer_timeout_s=60.0)
        second.open()  # HELLOs every 100 ms: answered once the first has been silent 1 s
        second.write(0, 0.0, config.cutter.in_tube_mm, False)
        assert second.read(time.monotonic_ns() + round(60.0 * 1e9))
        second.close()
        summary = sim.stop()
    assert summary["sessions"] == 2
    assert [e["event"] for e in sim.events].count("paired") == 2
    assert not summary["watchdog_tripped"]  # never armed: the drive was never enabled
