"""Telemetry and the command channel of ``headmotion run``, without a browser or a device.

Every wait is bounded; nothing is timed.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import zmq

from headmotion.config import load_config
from headmotion.errors import UserError
from headmotion.procedure import steps
from headmotion.procedure import supervisor as sup
from headmotion.runtime.logs import N_ROW, ROW, ROW_FIELDS
from headmotion.runtime.loop import RequestSource
from headmotion.runtime.telemetry import (
    DEFAULT_COMMANDS,
    DEFAULT_TELEMETRY,
    RING_ROWS,
    TOPIC_SAMPLE,
    TOPIC_STATUS,
    CommandServer,
    Endpoint,
    RuntimeChannels,
    TelemetryPublisher,
    channel_endpoints,
    decimation_for,
    parse_command,
    parse_endpoint,
)

ANY_PORT = Endpoint("127.0.0.1", 0)
WAIT_S = 10.0


@pytest.fixture
def context() -> Iterator[zmq.Context[Any]]:
    ctx: zmq.Context[Any] = zmq.Context()
    yield ctx
    ctx.term()


def row(seq: int) -> np.ndarray:
    values = np.zeros(N_ROW)
    values[ROW.seq] = seq
    values[ROW.t_s] = seq * 1e-3
    values[ROW.force_n] = 0.04
    values[ROW.d_hat_mm] = np.nan
    values[ROW.procedure_state] = steps.APPROACH
    values[ROW.alarms] = sup.ALARM.operator | sup.ALARM.overrun
    return values


def subscriber(context: zmq.Context[Any], endpoint: str, hwm: int = 1000) -> zmq.Socket[Any]:
    sub = context.socket(zmq.SUB)
    sub.setsockopt(zmq.RCVHWM, hwm)
    sub.setsockopt(zmq.LINGER, 0)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.connect(endpoint)
    return sub


def receive(sub: zmq.Socket[Any], topic: bytes, timeout_s: float = WAIT_S) -> dict[str, Any]:
    """The next message on ``topic``, within ``timeout_s``."""
    give_up = time.monotonic() + timeout_s
    while time.monotonic() < give_up:
        if sub.poll(50):
            got, data = sub.recv_multipart()
            if got == topic:
                return json.loads(data)
    raise AssertionError(f"no {topic!r} message in {timeout_s} s")


# -- endpoints ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("udp://127.0.0.1:9871", "expected tcp://HOST:PORT"),
        ("tcp://127.0.0.1", "expected tcp://HOST:PORT"),
        ("tcp://127.0.0.1:x", "whole number"),
        ("tcp://127.0.0.1:70000", "from 0 to 65535"),
        ("tcp://0.0.0.0:9871", "loopback only"),
        ("tcp://192.168.1.5:9871", "loopback only"),
        ("tcp://example.org:9871", "loopback IP address"),
    ],
)
def test_endpoints_off_loopback_or_malformed_are_refused(text: str, fragment: str) -> None:
    with pytest.raises(UserError, match=fragment):
        parse_endpoint("--telemetry", text)


def test_endpoints_on_loopback() -> None:
    assert parse_endpoint("--x", "tcp://localhost:5").url == "tcp://127.0.0.1:5"
    assert parse_endpoint("--x", "tcp://127.0.0.2:0") == Endpoint("127.0.0.2", 0)
    assert parse_endpoint("--x", "tcp://[::1]:7").url == "tcp://[::1]:7"
    assert parse_endpoint("--x", "tcp://bench-pc:7", loopback_only=False).host == "bench-pc"
    publish, serve, defaults = channel_endpoints(None, None, False, False)
    assert (publish.url, serve.url, defaults) == (DEFAULT_TELEMETRY, DEFAULT_COMMANDS, (True, True))  # type: ignore[union-attr]
    assert channel_endpoints(None, "tcp://127.0.0.1:0", True, False)[:2] == (None, ANY_PORT)
    with pytest.raises(UserError, match="not both"):
        channel_endpoints("tcp://127.0.0.1:0", None, True, False)


def test_decimation_from_the_rates() -> None:
    assert decimation_for(load_config()) == 20  # 1 kHz / 50 Hz
    assert decimation_for(load_config(overrides={"runtime": {"telemetry_rate_hz": 5000}})) == 1
    slow = load_config(overrides={"simulation": {"control_period_s": 0.002}})
    assert decimation_for(slow) == 10


# -- the publisher --------------------------------------------------------------------------


def test_every_nth_row_goes_out_with_its_field_names(context) -> None:
    publisher = TelemetryPublisher(context, ANY_PORT, 7, 1000, "tcp://127.0.0.1:1").start()
    sub = subscriber(context, publisher.endpoint)
    try:
        status = receive(sub, TOPIC_STATUS)  # connected: the rows below all reach it
        assert status["fields"] == list(ROW_FIELDS) and status["commands"] == "tcp://127.0.0.1:1"
        for seq in range(70):
            publisher.on_sample(row(seq))
        seqs = [receive(sub, TOPIC_SAMPLE)["seq"] for _ in range(10)]
        assert seqs == [0, 7, 14, 21, 28, 35, 42, 49, 56, 63]
        publisher.on_sample(row(70))
        message = receive(sub, TOPIC_SAMPLE)
    finally:
        publisher.close()
        sub.close()
    assert message["seq"] == 70 and message["force_n"] == 0.04
    assert message["d_hat_mm"] is None  # NaN goes out as null: the message is plain JSON
    assert message["procedure"] == "APPROACH" and message["supervisor"] == "ARMED"
    assert message["alarm_names"] == ["overrun", "operator"]
    assert set(ROW_FIELDS) <= set(message)
    assert publisher.published == 11 and publisher.overwritten == 0


def test_on_sample_never_waits_without_a_subscriber_or_with_a_stalled_one(context) -> None:
    publisher = TelemetryPublisher(context, ANY_PORT, 1, 5).start()
    stalled = subscriber(context, publisher.endpoint, hwm=1)  # never reads
    try:
        receive(stalled, TOPIC_STATUS)  # one read, to know it is connected; then it stalls
        sample = row(1)
        # far more rows than every queue on the way can hold: were a send to block, the
        # thread would stop publishing; were on_sample to wait, this loop would not end
        sent = 0
        give_up = time.monotonic() + WAIT_S
        while publisher.published < 20 * RING_ROWS and time.monotonic() < give_up:
            for _ in range(RING_ROWS // 2):
                publisher.on_sample(sample)
                sent += 1
            time.sleep(0.002)
        assert publisher.published >= 20 * RING_ROWS, (publisher.published, sent)
        assert publisher.send_errors == 0  # PUB drops for a slow subscriber; it never fails
    finally:
        publisher.close()
        stalled.close()
    # with nobody subscribed at all, the loop's side is the same
    lonely = TelemetryPublisher(context, ANY_PORT, 3, 5)
    for seq in range(3 * RING_ROWS + 2):  # the thread is not even started: the ring laps
        lonely.on_sample(row(seq))
    assert lonely.head == RING_ROWS + 1
    lonely._drain()
    lonely.close()
    assert lonely.overwritten == 1 and lonely.published == RING_ROWS


def test_a_taken_port_is_one_line(context) -> None:
    first = TelemetryPublisher(context, ANY_PORT, 1, 5)
    try:
        port = int(first.endpoint.rsplit(":", 1)[1])
        with pytest.raises(UserError, match=f"--telemetry tcp://127.0.0.1:{port}: cannot bind"):
            TelemetryPublisher(context, Endpoint("127.0.0.1", port), 1, 5)
        # given by default, the channel falls back to a free port
        channels = RuntimeChannels(
            load_config(), RequestSource(), Endpoint("127.0.0.1", port), None, (True, False)
        )
        try:
            assert channels.fell_back == ["--telemetry"]
            assert channels.describe()["telemetry"] != first.endpoint
            assert channels.describe()["rate_hz"] == 50.0
        finally:
            channels.close()
    finally:
        first.close()


# -- the command channel --------------------------------------------------------------------


ACCEPTED = [
    (b'{"request": "RETRACT"}', sup.REQUEST_RETRACT),
    (b'{"request": "HOLD"}', sup.REQUEST_HOLD),
    (b'{"request": "REARM", "confirm": true}', sup.REQUEST_REARM),
]
REJECTED = [
    (b'{"request": "REARM"}', "confirm"),
    (b'{"request": "REARM", "confirm": false}', "confirm"),
    (b'{"request": "REARM", "confirm": 1}', "true or false"),
    (b'{"request": "RETRACT", "confirm": true}', "takes no confirm"),
    (b'{"request": "START"}', "allowed RETRACT, HOLD, REARM"),
    (b'{"request": "retract"}', "allowed RETRACT"),
    (b'{"request": 2}', "allowed RETRACT"),
    (b'{"setpoint_n": 0.5}', "unknown key"),
    (b'{"request": "HOLD", "force_n": 0.5}', "unknown key"),
    (b'{"request": "HOLD", "position_mm": 3}', "no setpoints"),
    (b'["RETRACT"]', "not a JSON object"),
    (b'"RETRACT"', "not a JSON object"),
    (b"RETRACT", "not a JSON object"),
    (b"{not json", "not a JSON object"),
    (b"\xff\xfe", "not a JSON object"),
    (b"[" * 120 + b"]" * 120, "not a JSON object"),
    (b'{"request": "RETRACT", "pad": "' + b"x" * 400 + b'"}', "at most 256"),
    (b"", "not a JSON object"),
]


@pytest.mark.parametrize(("data", "code"), ACCEPTED)
def test_only_safety_requests_pass(data: bytes, code: int) -> None:
    assert parse_command([data], 256)[0] == code


@pytest.mark.parametrize(("data", "fragment"), REJECTED)
def test_everything_else_is_rejected(data: bytes, fragment: str) -> None:
    code, _, error = parse_command([data], 256)
    assert code == 0 and fragment in error
    assert parse_command([b'{"request": "HOLD"}', b"x"], 256)[2] == "one frame expected, got 2"


def ask(context, endpoint: str, frames: list[bytes]) -> dict[str, Any]:
    client = context.socket(zmq.REQ)
    client.setsockopt(zmq.LINGER, 0)
    client.setsockopt(zmq.RCVTIMEO, int(WAIT_S * 1000))
    client.connect(endpoint)
    try:
        client.send_multipart(frames)
        return json.loads(client.recv())
    finally:
        client.close()


def test_the_server_forwards_safety_requests_and_counts_the_rest(context) -> None:
    requests = RequestSource()
    events: list[tuple[Any, ...]] = []
    server = CommandServer(
        context, ANY_PORT, requests, 256, lambda *e: events.append(e), clock=lambda: 1.5
    ).start()
    try:
        for data, fragment in REJECTED:
            reply = ask(context, server.endpoint, [data])
            assert reply["ok"] is False and fragment in reply["error"]
            assert requests.take() == sup.REQUEST_NONE  # nothing reached the loop
        assert ask(context, server.endpoint, [b"{}", b"{}"])["ok"] is False
        assert requests.take() == sup.REQUEST_NONE
        for data, code in ACCEPTED:
            assert ask(context, server.endpoint, [data])["ok"] is True
            assert requests.take() == code
        # far past the size limit: ZeroMQ drops the connection, the server lives on
        brute = context.socket(zmq.REQ)
        brute.setsockopt(zmq.LINGER, 0)
        brute.connect(server.endpoint)
        brute.send(b"{" + b" " * 100_000 + b"}")
        brute.close()
        assert ask(context, server.endpoint, [b'{"request": "RETRACT"}'])["ok"] is True
    finally:
        server.close()
    assert requests.take() == sup.REQUEST_RETRACT
    assert server.accepted == 4 and server.rejected == len(REJECTED) + 1
    commands = [e for e in events if e[1] == "command"]
    assert [e[2] for e in commands if e[2] != "rejected"] == ["RETRACT", "HOLD", "REARM", "RETRACT"]
    assert len([e for e in commands if e[2] == "rejected"]) == len(REJECTED) + 1
    assert all(e[0] == 1.5 for e in events)
    assert json.loads(commands[0][4])["error"]


def test_rejections_beyond_the_first_few_are_only_counted(context) -> None:
    events: list[tuple[Any, ...]] = []
    server = CommandServer(context, ANY_PORT, RequestSource(), 256, lambda *e: events.append(e))
    for _ in range(100):
        server.handle([b'{"setpoint": 1}'])
    server.handle([b'{"request": "HOLD"}'])
    server.close()
    assert server.rejected == 100 and len(events) == 21 and events[-1][2] == "HOLD"


def test_an_alarm_of_one_sample_survives_decimation(context) -> None:
    publisher = TelemetryPublisher(context, ANY_PORT, 5, 5)
    quiet = row(0)
    quiet[ROW.alarms] = 0.0
    loud = quiet.copy()
    loud[ROW.alarms] = sup.ALARM.operator
    for sample in (quiet, quiet, loud, quiet, quiet, quiet, quiet, quiet, quiet, quiet, quiet):
        publisher.on_sample(sample)
    publisher.close()
    assert publisher.head == 3
    assert [int(a) for a in publisher.ring[:3, ROW.alarms]] == [0, sup.ALARM.operator, 0]
    assert loud[ROW.alarms] == sup.ALARM.operator and quiet[ROW.alarms] == 0.0  # rows untouched


def test_a_command_is_stamped_before_the_loop_can_take_it(context) -> None:
    now = [2.0]

    class AdvancingLoop(RequestSource):
        """A loop that runs on while the command thread waits: time moves at submit."""

        def submit(self, request: int) -> bool:
            now[0] += 0.08
            return super().submit(request)

    events: list[tuple[Any, ...]] = []
    server = CommandServer(
        context, ANY_PORT, AdvancingLoop(), 256, lambda *e: events.append(e), clock=lambda: now[0]
    )
    assert server.handle([b'{"request": "RETRACT"}']) == {"ok": True, "request": "RETRACT"}
    server.close()
    assert events[0][:3] == (2.0, "command", "RETRACT")  # not 2.08: stamped on arrival
