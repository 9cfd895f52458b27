"""The ring between the loop and the writer process: its declared layout, rows and events in
order, a full ring dropping and counting (never waiting), requests taken once, and the block
shared between two processes."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from headmotion.layout import DECLARED
from headmotion.procedure import supervisor as sup
from headmotion.runtime.logs import N_ROW, ROW
from headmotion.runtime.ring import (
    EVENT,
    EVENT_SLOTS,
    EVENT_TEXT_BYTES,
    HEADER,
    N_EVENT,
    N_HEADER,
    EventRecord,
    LoopRequests,
    RingHeader,
    SharedRing,
    ring_words,
)


def test_the_layout_is_declared_once_and_sized_by_it() -> None:
    assert DECLARED[RingHeader] == (HEADER, N_HEADER) and DECLARED[EventRecord] == (EVENT, N_EVENT)
    assert N_EVENT * 8 == 3 * 8 + EVENT_TEXT_BYTES
    ring = SharedRing(8)
    try:
        assert (
            ring.memory.size
            >= ring_words(8) * 8
            == (N_HEADER + 8 * N_ROW + EVENT_SLOTS * N_EVENT) * 8
        )
    finally:
        ring.close()


def test_a_full_ring_drops_and_counts_and_the_rest_come_in_order() -> None:
    ring = SharedRing(4)
    try:
        row = np.zeros(N_ROW)
        for k in range(6):  # two more than it holds, the writer asleep
            row[ROW.seq] = k
            ring.record(row)
        assert ring.dropped == 2 and ring.overflow == 2
        out = np.zeros((8, N_ROW))
        assert ring.take_rows(out) == 4
        assert list(out[:4, ROW.seq]) == [0, 1, 2, 3]  # the first four: the late ones dropped
        for k in range(6, 9):  # the slots are free again
            row[ROW.seq] = k
            ring.record(row)
        assert ring.take_rows(out) == 3 and list(out[:3, ROW.seq]) == [6, 7, 8]
        assert ring.dropped == 2
    finally:
        ring.close()


def test_events_round_trip_and_a_long_one_is_cut() -> None:
    ring = SharedRing(4)
    try:
        ring.event(1.5, "alarm", "", "force-missing,overrun")
        ring.event(2.0, "run", "start", "", "x" * 1000)
        ring.event(2.5, "state", "SETTLE ü")
        events = ring.take_events()
        assert [e[0] for e in events] == [1.5, 2.0, 2.5]
        assert events[0][2:] == ("alarm", "", "force-missing,overrun", "")
        assert events[1][2:5] == ("run", "start", "") and 0 < len(events[1][5]) < 1000
        assert events[2][2:4] == ("state", "SETTLE ü")
        assert ring.take_events() == []
        for k in range(EVENT_SLOTS + 10):
            ring.event(float(k), "alarm", "", "storm")
        assert ring.header[HEADER.events_dropped] == 10
        assert len(ring.take_events()) == EVENT_SLOTS
    finally:
        ring.close()


def test_a_request_is_taken_once_and_the_loops_own_first() -> None:
    ring = SharedRing(4)
    try:
        requests = LoopRequests(ring)
        assert requests.take() == 0
        ring.submit_request(sup.REQUEST_HOLD)
        assert requests.take() == sup.REQUEST_HOLD and requests.take() == 0
        ring.submit_request(sup.REQUEST_HOLD)
        requests.submit(sup.REQUEST_RETRACT)  # the loop's own, at a run's end
        assert requests.take() == sup.REQUEST_RETRACT
        assert requests.take() == sup.REQUEST_HOLD and requests.take() == 0
    finally:
        ring.close()


READER = """
import sys
import numpy as np
from headmotion.runtime.logs import N_ROW, ROW
from headmotion.runtime.ring import SharedRing
ring = SharedRing(name=sys.argv[1])
out = np.zeros((ring.capacity, N_ROW))
count = ring.take_rows(out)
print(count, int(out[:count, ROW.seq].sum()), ring.take_events()[0][4])
ring.close()
"""


def test_another_process_reads_what_the_loop_wrote() -> None:
    ring = SharedRing(16)
    try:
        row = np.zeros(N_ROW)
        for k in range(10):
            row[ROW.seq] = k
            ring.record(row)
        ring.event(0.1, "alarm", "", "overrun")
        done = subprocess.run(
            [sys.executable, "-c", READER, ring.name],
            capture_output=True,
            text=True,
            check=True,
            timeout=120,
        )
        assert done.stdout.split() == ["10", "45", "overrun"]
        out = np.zeros((16, N_ROW))
        assert ring.take_rows(out) == 0  # the other process freed the slots
    finally:
        ring.close()
