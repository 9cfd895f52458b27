"""The ring between the loop process and the writer process of ``headmotion run``.

One block of :mod:`multiprocessing.shared_memory`, as flat ``float64`` words, laid out once
(:class:`RingLayout`, offsets derived by :func:`headmotion.layout.packed`):

``header`` (:class:`RingHeader`)
    The counters of the two rings, written each by one side only: the loop writes ``head``,
    ``dropped``, ``event_head``, ``events_dropped``, ``closed`` and ``status``; the writer
    process writes ``tail``, ``event_tail``, ``disk_full``, ``log_overflow`` and the operator
    request (``request``, then ``request_count``). Counts are whole numbers held in doubles
    (exact to 2**53).
``rows``
    ``capacity`` records of :data:`headmotion.runtime.logs.ROW`, one per control period.
``events``
    :data:`EVENT_SLOTS` records of :class:`EventRecord`: the device time, the wall time, the
    text's length and the text (``kind``, ``state``, ``alarm``, ``detail`` joined by
    :data:`SEPARATOR`, UTF-8, cut to :data:`EVENT_TEXT_BYTES`).

Each ring is single-producer, single-consumer and lock-free: the producer writes a record,
then advances its head; the consumer reads up to the head it saw, then advances its tail. A
record whose slot the consumer has not freed yet is dropped and counted by the producer, never
waited for: the loop is never delayed by the writer. The order of those stores is the
program's on x86-64 (total store order), which this relies on; a weakly ordered CPU would need
a fence between a record and its head.
"""

from __future__ import annotations

import time
from multiprocessing import resource_tracker, shared_memory
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from headmotion.layout import packed
from headmotion.runtime.logs import N_ROW

EVENT_SLOTS = 4096
"""Events between the loop and the writer: the log's own event queue holds as many."""
EVENT_TEXT_BYTES = 472
"""Text of one event; with its three numbers, a slot is 496 bytes."""
SEPARATOR = "\x1f"
"""Between the fields of an event's text (the ASCII unit separator: in no name or JSON)."""
STATUS_VALUES = 7
"""The values of :class:`headmotion.runtime.loop.Status`."""


class RingHeader(NamedTuple):
    """The ring's counters (sizes in float64 words)."""

    head: int = 1  # rows the loop has written
    tail: int = 1  # rows the writer has taken
    dropped: int = 1  # rows the loop found no free slot for
    event_head: int = 1
    event_tail: int = 1
    events_dropped: int = 1
    closed: int = 1  # the loop's run has ended and it has written its last record
    disk_full: int = 1  # the writer's log found the disk full
    log_overflow: int = 1  # rows the writer's log could not keep up with
    request: int = 1  # the operator's last request (a supervisor REQUEST_ code)
    request_count: int = 1  # requests submitted so far (the loop takes each once)
    status: int = STATUS_VALUES  # the status line's values


class EventRecord(NamedTuple):
    """One event in the ring (sizes in float64 words)."""

    t_s: int = 1  # the device's time
    wall_time: int = 1  # time.time() when the loop noted it
    size: int = 1  # bytes of text
    text: int = EVENT_TEXT_BYTES // 8


HEADER, N_HEADER = packed(RingHeader)
EVENT, N_EVENT = packed(EventRecord)


def ring_words(capacity: int) -> int:
    """The words of a ring of ``capacity`` rows: header, rows and event slots.

    Parameters
    ----------
    capacity
        Rows (``runtime.log_ring_samples``).

    Returns
    -------
    int
        float64 words.
    """
    return N_HEADER + capacity * N_ROW + EVENT_SLOTS * N_EVENT


class LoopRequests:
    """The loop's request source over the ring (as :class:`headmotion.runtime.loop.
    RequestSource`): the writer process's command channel submits, the loop takes; the loop's
    own request (the RETRACT at a run's end) is kept here and taken first.

    Parameters
    ----------
    ring
        The loop's ring.
    """

    def __init__(self, ring: SharedRing) -> None:
        self.ring = ring
        self.pending = 0

    def submit(self, request: int) -> bool:
        """The loop's own request, taken at the next sample.

        Parameters
        ----------
        request
            A supervisor ``REQUEST_`` code.

        Returns
        -------
        bool
            True.
        """
        self.pending = request
        return True

    def take(self) -> int:
        """The loop's own pending request, else the operator's newest, once (0: none).

        Returns
        -------
        int
            A supervisor ``REQUEST_`` code, or 0.
        """
        if self.pending:
            request, self.pending = self.pending, 0
            return request
        return self.ring.take_request()


class SharedRing:
    """The ring in shared memory: created by the loop's process, attached by the writer's.

    Parameters
    ----------
    capacity
        Rows; ignored when attaching (read from the block's size).
    name
        The block to attach; ``None`` creates one.
    """

    def __init__(self, capacity: int = 0, name: str | None = None) -> None:
        if name is None:
            if capacity < 1:
                raise ValueError("a ring needs at least one row")
            self.memory = shared_memory.SharedMemory(create=True, size=ring_words(capacity) * 8)
            self.owner = True
        else:
            self.memory = shared_memory.SharedMemory(name=name)
            # Python 3.11 registers an attached block too, and its tracker would unlink it
            # when this process ends: the creator alone owns it
            resource_tracker.unregister(self.memory._name, "shared_memory")  # type: ignore[attr-defined]
            self.owner = False
            words = self.memory.size // 8
            capacity = (words - N_HEADER - EVENT_SLOTS * N_EVENT) // N_ROW
        self.name = self.memory.name
        self.capacity = capacity
        words_all: NDArray[np.float64] = np.ndarray(
            (ring_words(capacity),), dtype=np.float64, buffer=self.memory.buf
        )
        if self.owner:
            words_all[:] = 0.0
        self.words = words_all
        self.header = words_all[:N_HEADER]
        self.status = self.header[HEADER.status : HEADER.status + STATUS_VALUES]
        self.rows = words_all[N_HEADER : N_HEADER + capacity * N_ROW].reshape(capacity, N_ROW)
        self.events = words_all[N_HEADER + capacity * N_ROW :].reshape(EVENT_SLOTS, N_EVENT)
        self.event_text = self.events.view(np.uint8).reshape(EVENT_SLOTS, N_EVENT * 8)
        # the producer's own counts, kept here so that it never reads back what it wrote
        self._head = int(self.header[HEADER.head])
        self._event_head = int(self.header[HEADER.event_head])
        self._dropped = 0
        self._requests_taken = 0

    # -- the loop's side (producer): never waits ---------------------------------------------

    def record(self, row: NDArray[np.float64]) -> None:
        """Copy one row into the ring, or drop and count it if the writer has not freed a slot
        (no buffer allocated, no wait).

        Parameters
        ----------
        row
            One row of :data:`~headmotion.runtime.logs.ROW`.
        """
        head = self._head
        if head - self.header[HEADER.tail] >= self.capacity:
            self._dropped += 1
            self.header[HEADER.dropped] = self._dropped
            return
        self.rows[head % self.capacity] = row
        self._head = head + 1
        self.header[HEADER.head] = self._head  # after the row: the writer reads up to here

    def event(
        self, t_s: float, kind: str, state: str = "", alarm: str = "", detail: str = ""
    ) -> None:
        """Put an event in the ring, or drop and count it if the ring of events is full.

        Parameters
        ----------
        t_s
            The device's time, s.
        kind, state, alarm, detail
            What happened (as :meth:`headmotion.runtime.logs.RunLog.event`).
        """
        head = self._event_head
        if head - self.header[HEADER.event_tail] >= EVENT_SLOTS:
            self.header[HEADER.events_dropped] += 1
            return
        text = SEPARATOR.join((kind, state, alarm, detail)).encode("utf-8")[:EVENT_TEXT_BYTES]
        slot = head % EVENT_SLOTS
        record = self.events[slot]
        record[EVENT.t_s] = t_s
        record[EVENT.wall_time] = time.time()
        record[EVENT.size] = len(text)
        start = EVENT.text * 8
        self.event_text[slot, start : start + len(text)] = np.frombuffer(text, dtype=np.uint8)
        self._event_head = head + 1
        self.header[HEADER.event_head] = self._event_head

    def take_request(self) -> int:
        """The operator's request submitted since the last call, once (0: none).

        Returns
        -------
        int
            A supervisor ``REQUEST_`` code, or 0.
        """
        count = int(self.header[HEADER.request_count])
        if count == self._requests_taken:
            return 0
        self._requests_taken = count
        return int(self.header[HEADER.request])

    @property
    def dropped(self) -> int:
        """Rows dropped because the ring was full."""
        return int(self.header[HEADER.dropped])

    @property
    def overflow(self) -> int:
        """Rows lost on the way to disk: dropped at the ring, or by the writer's log."""
        return int(self.header[HEADER.dropped] + self.header[HEADER.log_overflow])

    @property
    def disk_full(self) -> bool:
        """Whether the writer's log has found the disk full."""
        return bool(self.header[HEADER.disk_full] != 0.0)

    # -- the writer's side (consumer) ---------------------------------------------------------

    def take_rows(self, out: NDArray[np.float64]) -> int:
        """Copy the rows written since the last call into ``out`` (as many as fit) and free
        their slots.

        Parameters
        ----------
        out
            ``(n, N_ROW)``, written.

        Returns
        -------
        int
            Rows copied.
        """
        tail = int(self.header[HEADER.tail])
        head = int(self.header[HEADER.head])
        count = min(head - tail, len(out))
        for at in range(count):
            out[at] = self.rows[(tail + at) % self.capacity]
        self.header[HEADER.tail] = tail + count  # after the copy: the loop may reuse them
        return count

    def take_events(self) -> list[tuple[float, float, str, str, str, str]]:
        """The events written since the last call, their slots freed.

        Returns
        -------
        list
            ``(t_s, wall_time, kind, state, alarm, detail)`` each.
        """
        tail = int(self.header[HEADER.event_tail])
        head = int(self.header[HEADER.event_head])
        found = []
        start = EVENT.text * 8
        for k in range(tail, head):
            slot = k % EVENT_SLOTS
            record = self.events[slot]
            size = int(record[EVENT.size])
            text = self.event_text[slot, start : start + size].tobytes()
            fields = [*text.decode("utf-8", errors="replace").split(SEPARATOR), "", "", ""]
            kind, state, alarm, detail = fields[:4]
            t_s, wall_time = float(record[EVENT.t_s]), float(record[EVENT.wall_time])
            found.append((t_s, wall_time, kind, state, alarm, detail))
        self.header[HEADER.event_tail] = head
        return found

    def submit_request(self, request: int) -> None:
        """Hand the loop an operator request (the request first, then its count).

        Parameters
        ----------
        request
            A supervisor ``REQUEST_`` code.
        """
        self.header[HEADER.request] = request
        self.header[HEADER.request_count] += 1

    # -- both ---------------------------------------------------------------------------------

    def close(self) -> None:
        """Unmap the block; the creator also removes it."""
        self.header = self.status = self.rows = self.events = self.event_text = None  # type: ignore[assignment]
        self.words = None  # type: ignore[assignment]
        if self.owner:  # the name first: a view still held elsewhere keeps only the mapping
            try:
                self.memory.unlink()
            except FileNotFoundError:
                pass
        try:
            self.memory.close()
        except BufferError:
            pass  # a view is still held somewhere: the mapping goes with it or the process
