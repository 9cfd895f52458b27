"""The Monitor tab's link to a run, without a browser: the subscriber against the runtime's own
publisher, and safety requests against the runtime's own command server.

Every wait is bounded; nothing is timed.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import zmq

from headmotion.dashboard.app import live_column
from headmotion.dashboard.monitor import TelemetryHub, send_request
from headmotion.errors import UserError
from headmotion.procedure import steps
from headmotion.procedure import supervisor as sup
from headmotion.runtime.logs import N_ROW, ROW
from headmotion.runtime.loop import RequestSource
from headmotion.runtime.telemetry import CommandServer, Endpoint, TelemetryPublisher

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
    values[ROW.force_n] = 0.04 + 1e-5 * seq
    values[ROW.position_mm] = np.nan if seq == 20 else 0.3
    values[ROW.procedure_state] = steps.SETTLE
    values[ROW.supervisor_state] = sup.ARMED
    return values


def test_the_subscriber_keeps_the_published_samples(context) -> None:
    publisher = TelemetryPublisher(context, ANY_PORT, 10, 100, "tcp://127.0.0.1:9")
    publisher.start()
    hub = TelemetryHub()
    try:
        client = hub.client(publisher.endpoint)
        assert hub.client(publisher.endpoint) is client  # one subscriber per endpoint
        give_up = time.monotonic() + WAIT_S
        seq = 0
        while client.received < 5 and time.monotonic() < give_up:  # a SUB joins late
            for _ in range(10):
                publisher.on_sample(row(seq))
                seq += 1
            time.sleep(0.02)
        assert client.received >= 5, "no telemetry within the bound"
        while client.commands_endpoint() is None and time.monotonic() < give_up:
            time.sleep(0.02)
        assert client.commands_endpoint() == "tcp://127.0.0.1:9"  # announced by the run
        rows, index = client.since(0)
        assert index == client.received and len(rows) == index
        assert all(r["procedure"] == "SETTLE" and r["supervisor"] == "ARMED" for r in rows)
        assert [r["seq"] % 10 for r in rows] == [0.0] * len(rows)  # decimated by 10
        later, _ = client.since(index - 2)
        assert later == rows[-2:]
        age = client.age_s()
        assert age is not None and age < WAIT_S
    finally:
        hub.close()
        publisher.close()


def test_a_missed_sample_is_a_gap_in_the_live_plot() -> None:
    rows: list[dict[str, Any]] = [{"position_mm": 0.3}, {"position_mm": None}, {}]
    column = live_column(rows, "position_mm")
    assert column.dtype == float and column[0] == 0.3 and np.isnan(column[1:]).all()


def test_safety_requests_reach_the_loop_and_nothing_else_is_sent(context) -> None:
    requests = RequestSource()
    events: list[tuple[Any, ...]] = []
    server = CommandServer(context, ANY_PORT, requests, 256, lambda *e: events.append(e))
    server.start()
    try:
        assert send_request(server.endpoint, "RETRACT") == {"ok": True, "request": "RETRACT"}
        assert requests.take() == sup.REQUEST_RETRACT
        assert send_request(server.endpoint, "HOLD")["ok"]
        assert requests.take() == sup.REQUEST_HOLD
        assert send_request(server.endpoint, "REARM", confirm=True)["ok"]
        assert requests.take() == sup.REQUEST_REARM
        # refused before anything is sent: the server sees none of these
        for request, confirm in (("REARM", False), ("SETPOINT", False), ("retract", False)):
            reply = send_request(server.endpoint, request, confirm=confirm)
            assert reply["ok"] is False and reply["error"]
        off_loopback = send_request("tcp://10.0.0.2:9872", "RETRACT")
        assert "loopback only" in off_loopback["error"]
        assert server.accepted == 3 and server.rejected == 0 and requests.take() == 0
        assert [e[2] for e in events] == ["RETRACT", "HOLD", "REARM"]
    finally:
        server.close()


def test_no_answer_is_a_message_within_the_timeout(context) -> None:
    silent = context.socket(zmq.ROUTER)  # takes the request, never answers
    port = silent.bind_to_random_port("tcp://127.0.0.1")
    try:
        reply = send_request(f"tcp://127.0.0.1:{port}", "RETRACT", timeout_s=0.2)
        assert reply == {
            "ok": False,
            "error": f"no answer from tcp://127.0.0.1:{port} within 0.2 s",
        }
    finally:
        silent.close(linger=0)


def test_the_dashboard_attaches_to_loopback_only() -> None:
    hub = TelemetryHub()
    with pytest.raises(UserError, match="loopback only"):
        hub.client("tcp://192.168.1.5:9871")
    with pytest.raises(UserError, match="expected tcp://HOST:PORT"):
        hub.client("udp://127.0.0.1:9871")
    hub.close()
