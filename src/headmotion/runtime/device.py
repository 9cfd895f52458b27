"""The device interface the runtime drives, and its implementations.

A :class:`Device` exchanges one command for one sample per control period; the runtime keeps
the clock:

* ``write(seq, stage_v, cutter_target_mm, enable)`` sends command ``seq`` (computed from the
  previous sample), which the device applies at once and answers with sample ``seq``;
* ``read(deadline_ns)`` waits until that sample has arrived, or the deadline (the
  ``time.monotonic_ns`` clock) has passed; the sample is left in ``device.sample``, laid out
  as :data:`headmotion.runtime.protocol.FIELD` (``a`` the position in mm, ``b`` the force in
  N, ``c`` the cutter in mm).

Implementations:

* :class:`UdpDevice` speaks the wire protocol of :mod:`headmotion.runtime.protocol` to a
  device (a rig's firmware, or ``headmotion device-sim``);
* the simulated devices, in :mod:`headmotion.runtime.devicesim`: ``SimDevice`` runs the
  simulated plant in process, and ``ReplayDevice`` plays recorded readings back. They live
  there so that this module, the real link, needs nothing of the simulator.
"""

from __future__ import annotations

import socket
import time
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass
from typing import Any
from urllib.parse import urlparse

import numpy as np

from headmotion.errors import UserError
from headmotion.runtime import protocol as wire

FIELD = wire.FIELD
MAX_DATAGRAMS_PER_READ = 32
LATE_WINDOW = 4096
"""Commands remembered while unanswered: an answer within this many of its command counts late,
not a duplicate. 4 s at 1 kHz, beyond ``runtime.silence_timeout_s`` after which the device has
gone anyway (a host stall of 100 ms leaves 100 of them waiting)."""


class DeviceError(UserError):
    """The device cannot be reached or has gone: one line, exit code 2."""


@dataclass
class PacketCounts:
    """What happened to the packets a device (or device-sim) received (docs/protocol.md)."""

    received: int = 0
    used: int = 0
    lost: int = 0
    late: int = 0
    duplicate: int = 0
    bad_checksum: int = 0
    malformed: int = 0
    bad_key: int = 0
    replayed: int = 0  # another session's, or a seq not above the last accepted (in its window)
    invalid: int = 0  # well formed and fresh, but out of range (a command, a clock going back)
    unknown_peer: int = 0  # strangers: datagrams from any address but the peer's
    refused: int = 0  # sends or receives the OS refused (port unreachable) after pairing

    @property
    def rejected(self) -> int:
        """Every packet that arrived and was dropped, for whatever reason."""
        return (
            self.duplicate
            + self.bad_checksum
            + self.malformed
            + self.bad_key
            + self.replayed
            + self.invalid
            + self.unknown_peer
        )

    def as_dict(self) -> dict[str, int]:
        """The counts, with ``rejected``.

        Returns
        -------
        dict
            Every count by name.
        """
        return {**asdict(self), "rejected": self.rejected}

    def count_status(self, status: int) -> None:
        """Count a packet :meth:`headmotion.runtime.protocol.Link.check` refused.

        Parameters
        ----------
        status
            The status (:data:`headmotion.runtime.protocol.STATUS_NAMES`).
        """
        if status == wire.BAD_CHECKSUM:
            self.bad_checksum += 1
        elif status == wire.BAD_KEY:
            self.bad_key += 1
        elif status == wire.REPLAYED:
            self.replayed += 1
        else:
            self.malformed += 1


SO_MEMINFO = 55  # linux/sock_diag: the socket's memory counters, SK_MEMINFO_DROPS at index 8
SK_MEMINFO_DROPS = 8


class StrangerCounter:
    """A second socket on a connected socket's port that takes, and counts, every datagram
    not from the peer.

    Linux delivers a datagram to the connected socket whose peer sent it before any socket
    of the port's ``SO_REUSEPORT`` group that is not connected, so strangers land here and
    never in the connected socket's queue. The receive buffer is the smallest the kernel
    allows: a flood costs the kernel a drop each, and the loop nothing. The count is what was
    read plus the kernel's drop counter (``SO_MEMINFO``), exact either way.

    Parameters
    ----------
    address
        The (host, port) the connected socket is bound to, with ``SO_REUSEPORT``.
    """

    def __init__(self, address: tuple[str, int]) -> None:
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.socket.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        self.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1)
        self.socket.bind(address)
        self.socket.setblocking(False)
        self.read = 0
        self._buffer = bytearray(wire.MAX_PACKET + 1)

    def drops(self) -> int:
        """Datagrams the kernel dropped for want of room in this socket's buffer."""
        try:
            raw = self.socket.getsockopt(socket.SOL_SOCKET, SO_MEMINFO, 4 * (SK_MEMINFO_DROPS + 1))
        except OSError:
            return 0
        return int.from_bytes(raw[4 * SK_MEMINFO_DROPS : 4 * SK_MEMINFO_DROPS + 4], "little")

    def drain(self, limit: int = 256) -> int:
        """Read and discard up to ``limit`` waiting datagrams; returns the total count.

        Parameters
        ----------
        limit
            Most datagrams read.

        Returns
        -------
        int
            Every stranger so far: read plus dropped by the kernel.
        """
        for _ in range(limit):
            try:
                self.socket.recv_into(self._buffer)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue
            self.read += 1
        return self.read + self.drops()

    def close(self) -> None:
        """Release the socket."""
        self.socket.close()


class Device(ABC):
    """A device that streams one sample per control period and takes one command per sample."""

    def __init__(self, control_period_s: float) -> None:
        self.control_period_s = control_period_s
        self.sample = np.zeros(wire.N_FIELDS)
        self.counts = PacketCounts()

    @abstractmethod
    def open(self) -> None:
        """Connect to the device (pair with it); raises :class:`DeviceError` if it is absent."""

    @abstractmethod
    def read(self, deadline_ns: int) -> bool:
        """Wait for the sample answering the last command until ``deadline_ns``; True when it
        is in ``sample``.

        Parameters
        ----------
        deadline_ns
            The ``time.monotonic_ns`` time to wait until at most.

        Returns
        -------
        bool
            True when the sample is in ``sample``.
        """

    @abstractmethod
    def write(self, seq: int, stage_v: float, cutter_target_mm: float, enable: bool) -> None:
        """Send command ``seq``; the device answers it with sample ``seq``.

        Parameters
        ----------
        seq
            The command's sequence number.
        stage_v
            The stage command, V.
        cutter_target_mm
            The CR mechanism's target, mm.
        enable
            Whether the stage drive is enabled.
        """

    def close(self) -> None:  # noqa: B027 - most devices have nothing to release
        """Release the device."""

    def count_strangers(self) -> None:  # noqa: B027 - only a device on a network has strangers
        """Bring ``counts.unknown_peer`` up to date (outside the loop's periods)."""

    def __enter__(self) -> Device:
        self.open()
        return self

    def __exit__(self, *_: Any) -> None:
        self.close()


def parse_device_url(url: str) -> tuple[str, int]:
    """``udp://HOST:PORT`` as (host, port).

    Parameters
    ----------
    url
        The device's address.

    Returns
    -------
    host, port
        Where to send.

    Raises
    ------
    UserError
        For another scheme, a missing host or port, or a port out of range.
    """
    parsed = urlparse(url)
    if parsed.scheme != "udp" or not parsed.hostname:
        raise UserError(
            f"--device {url!r}: expected udp://HOST:PORT, for example udp://127.0.0.1:9870"
        )
    try:
        port = parsed.port
    except ValueError:
        port = None
    if port is None or not 0 < port < 65536:
        raise UserError(f"--device {url!r}: the port must be a number from 1 to 65535")
    return parsed.hostname, port


class UdpDevice(Device):
    """A device on the other end of the wire protocol (version 2), over UDP.

    The socket is *connected* to the device's address: the kernel hands it only the device's
    datagrams, and an unreachable port is reported at once. A second socket on the same port
    (:class:`StrangerCounter`) takes every other sender's, so strangers are counted
    (``unknown_peer``) without ever reaching the loop.

    Parameters
    ----------
    address
        The device's (host, port).
    control_period_s
        The control period, announced in the HELLO; a device with another is refused.
    bind
        Local address to bind (default 127.0.0.1; another needs ``key``).
    key
        The key file's bytes: every packet then carries an HMAC-SHA256 tag made with the
        session's key, derived from it and both HELLOs' nonces.
    answer_timeout_s
        How long to wait for the device to answer the HELLO.
    lockstep
        Pair in lock-step (the HELLO's :data:`~headmotion.runtime.protocol.LOCKSTEP` flag):
        the device advances one period per command, with no clock. A device in the other mode
        is refused with one line.
    """

    def __init__(
        self,
        address: tuple[str, int],
        control_period_s: float,
        bind: str = "127.0.0.1",
        key: bytes | None = None,
        answer_timeout_s: float = 2.0,
        lockstep: bool = False,
    ) -> None:
        super().__init__(control_period_s)
        self.lockstep = lockstep
        self.address = address
        self.bind = bind
        self.key = key
        self.answer_timeout_s = answer_timeout_s
        self.url = f"udp://{address[0]}:{address[1]}"
        self.period_ns = round(control_period_s * 1e9)
        self._socket: socket.socket | None = None
        self._strangers: StrangerCounter | None = None
        self._strangers_counted = 0
        self.link = wire.Link(key)
        self._fields = self.link.fields
        self._expected = -1  # the seq of the command whose answer is awaited
        self._unanswered = np.full(LATE_WINDOW, -1, dtype=np.int64)  # commands not answered
        self._last_time_ns = -1.0  # the time of the last sample accepted
        self._start_ns = time.monotonic_ns()
        self._paired = False  # after pairing, socket errors are counted, not raised

    def _send(self, n: int, with_key_file: bool = False) -> None:
        assert self._socket is not None
        n = self.link.tag(n, with_key_file)
        try:
            self._socket.send(self.link.tx[:n])  # type: ignore[arg-type]  # a numpy buffer
        except OSError as exc:
            if not self._paired:
                raise DeviceError(f"{self.url}: cannot send to it ({exc.strerror})") from None
            self.counts.refused += 1  # in the loop: the device has gone; its samples stop

    def _receive(self, deadline_ns: int) -> int:
        """One datagram into the receive buffer before the deadline: its length, or -1."""
        assert self._socket is not None
        remaining = deadline_ns - time.monotonic_ns()
        # past the deadline, still take an answer that is already waiting
        self._socket.settimeout(remaining * 1e-9 if remaining > 0 else 0.0)
        try:
            return self._socket.recv_into(self.link.rx)  # type: ignore[arg-type]  # a numpy buffer
        except (TimeoutError, BlockingIOError):
            return -1
        except OSError:
            if not self._paired:
                raise DeviceError(
                    f"{self.url}: port unreachable (is headmotion device-sim or the rig running?)"
                ) from None
            # in the loop: counted, and the sample is missing, never an exception
            self.counts.refused += 1
            return -1

    def open(self) -> None:
        """Pair: send HELLO (one nonce) until the device answers with its HELLO, within the
        answer timeout; a device in the other mode or with another period is refused."""
        try:
            self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._socket.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            self._socket.bind((self.bind, 0))
            self._strangers = StrangerCounter(self._socket.getsockname())
            self._socket.connect(self.address)
        except OSError as exc:
            raise DeviceError(f"{self.url}: cannot open a socket to it ({exc.strerror})") from None
        give_up = time.monotonic_ns() + round(self.answer_timeout_s * 1e9)
        flags = wire.LOCKSTEP if self.lockstep else 0
        attempt = 0
        while time.monotonic_ns() < give_up:
            n = wire.encode_hello(
                self.link.tx, attempt, self._now(), 0, self.period_ns, self.link.nonce, flags
            )
            attempt += 1
            self._send(int(n), with_key_file=True)
            wait_until = min(give_up, time.monotonic_ns() + 100_000_000)
            while (n := self._receive(wait_until)) >= 0:
                status = self.link.check(n)
                if status != wire.OK or self._fields[FIELD.kind] != wire.HELLO:
                    self.counts.received += 1
                    self.counts.count_status(status if status != wire.OK else wire.BAD_FIELD)
                    continue
                self._refuse_mismatch()
                if self.link.offered is None:
                    continue  # a refusal in the same mode and period: cannot happen, ignored
                self.link.session_key, self.link.session = self.link.offered
                self.link.last_seq = -1
                self.link.next_seq = 0
                self._paired = True
                return
        raise DeviceError(
            f"{self.url} did not answer within {self.answer_timeout_s:g} s "
            "(is headmotion device-sim or the rig running there?)"
        )

    def _refuse_mismatch(self) -> None:
        """One line when the device's HELLO says another mode or another period."""
        device_lockstep = bool(int(self._fields[FIELD.flags]) & wire.LOCKSTEP)
        if device_lockstep != self.lockstep:
            raise DeviceError(
                f"{self.url} is in lock-step (headmotion device-sim --lockstep): "
                "give run --lockstep too"
                if device_lockstep
                else f"{self.url} runs in real time: run --lockstep needs "
                "headmotion device-sim --lockstep"
            )
        device_period = int(self._fields[FIELD.a])
        if device_period != self.period_ns:
            raise DeviceError(
                f"{self.url} runs with a period of {device_period} ns, this run with "
                f"{self.period_ns} ns (simulation.control_period_s = {self.control_period_s:g}): "
                "they must be equal"
            )

    def _now(self) -> int:
        return time.monotonic_ns() - self._start_ns

    def read(self, deadline_ns: int) -> bool:
        """Wait for the sample answering the last command; late, repeated and replayed
        answers are counted, not used.

        Parameters
        ----------
        deadline_ns
            The ``time.monotonic_ns`` time to wait until at most.

        Returns
        -------
        bool
            True when the sample is in ``sample``.
        """
        # a bounded number of datagrams per sample: a flood cannot hold the loop here
        for _ in range(MAX_DATAGRAMS_PER_READ):
            n = self._receive(deadline_ns)
            if n < 0:
                return False
            self.counts.received += 1
            status = self.link.check(n)
            if status != wire.OK:
                self.counts.count_status(status)
                continue
            if self._fields[FIELD.kind] != wire.SAMPLE:
                self.counts.malformed += 1  # a HELLO again, after pairing
                continue
            if self._fields[FIELD.time_ns] <= self._last_time_ns:
                self.counts.invalid += 1  # the device's clock went back: the sample is refused
                continue
            self._last_time_ns = self._fields[FIELD.time_ns]
            answers = int(self._fields[FIELD.answers])
            if answers != self._expected:
                # an answer to an older command: late if that one went unanswered, else a repeat
                slot = answers % len(self._unanswered)
                if self._unanswered[slot] == answers:
                    self._unanswered[slot] = -1
                    self.counts.lost -= 1
                    self.counts.late += 1
                else:
                    self.counts.duplicate += 1
                continue
            self._expected = -1
            self.sample[:] = self._fields
            self.counts.used += 1
            return True
        return False

    def write(self, seq: int, stage_v: float, cutter_target_mm: float, enable: bool) -> None:
        """Send the next command; an unanswered previous command counts as lost, for now.

        Parameters
        ----------
        seq
            The loop's period number (informative: the wire's seq is the session's own
            counter, which the loop's follows from 0, one per command).
        stage_v
            The stage command, V.
        cutter_target_mm
            The CR mechanism's target, mm.
        enable
            Whether the stage drive is enabled.
        """
        if self._expected >= 0:  # the previous command was never answered: lost, for now
            self._unanswered[self._expected % len(self._unanswered)] = self._expected
            self.counts.lost += 1
        head = self.link.stamp(self._now())
        self._expected = int(head[0]) & 0xFFFFFFFF
        n = wire.encode_command(
            self.link.tx,
            self.link.tx_words,
            head,
            stage_v,
            cutter_target_mm,
            wire.ENABLE if enable else 0,
        )
        self._send(int(n))

    def count_strangers(self) -> None:
        """Add the strangers that came to this run's port since the last call."""
        if self._strangers is None:
            return
        total = self._strangers.drain()
        self.counts.unknown_peer += total - self._strangers_counted
        self._strangers_counted = total

    def close(self) -> None:
        if self._strangers is not None:
            self.count_strangers()
            self._strangers.close()
            self._strangers = None
        if self._socket is not None:
            self._socket.close()
            self._socket = None
