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
    """What happened to the packets a device received."""

    received: int = 0
    used: int = 0
    lost: int = 0
    late: int = 0
    duplicate: int = 0
    bad_checksum: int = 0
    malformed: int = 0
    bad_key: int = 0
    unknown_peer: int = 0
    refused: int = 0  # sends or receives the OS refused (port unreachable) after pairing

    @property
    def rejected(self) -> int:
        """Every packet that arrived and was dropped, for whatever reason."""
        return (
            self.duplicate + self.bad_checksum + self.malformed + self.bad_key + self.unknown_peer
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
        """Count a packet the decoder refused.

        Parameters
        ----------
        status
            The decoder's status (:data:`headmotion.runtime.protocol.STATUS_NAMES`).
        """
        if status == wire.BAD_CHECKSUM:
            self.bad_checksum += 1
        elif status == wire.BAD_KEY:
            self.bad_key += 1
        else:
            self.malformed += 1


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
    """A device on the other end of the wire protocol, over UDP.

    The socket is *connected* to the device's address: the kernel drops datagrams from any
    other sender before they reach the loop, and an unreachable port is reported at once.

    Parameters
    ----------
    address
        The device's (host, port).
    control_period_s
        The control period, announced in the HELLO.
    bind
        Local address to bind (default 127.0.0.1; another needs ``key``).
    key
        Shared key: every packet then carries an HMAC-SHA256 tag, checked on receipt.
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
        self._socket: socket.socket | None = None
        self._rx, self._rx_words = wire.packet_buffer()
        self._tx, self._tx_words = wire.packet_buffer()
        self._fields = np.zeros(wire.N_FIELDS)
        self._expected = -1  # the seq of the sample that answers the last command
        self._unanswered = np.full(LATE_WINDOW, -1, dtype=np.int64)  # commands not answered
        self._start_ns = time.monotonic_ns()
        self._paired = False  # after pairing, socket errors are counted, not raised

    def _send(self, n: int) -> None:
        assert self._socket is not None
        if self.key is not None:
            n = wire.add_tag(self._tx, n, self.key)
        try:
            self._socket.send(self._tx[:n])  # type: ignore[arg-type]  # a numpy buffer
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
            return self._socket.recv_into(self._rx)  # type: ignore[arg-type]  # a numpy buffer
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

    def _decode(self, n: int) -> int:
        keyed = self.key is not None
        status = int(wire.decode(self._rx, self._rx_words, n, keyed, self._fields))
        if status == wire.OK and keyed and not wire.verify_tag(self._rx, n, self.key or b""):
            status = wire.BAD_KEY
        return status

    def open(self) -> None:
        """Pair: send HELLO until the device answers with HELLO, within the answer timeout."""
        try:
            self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._socket.bind((self.bind, 0))
            self._socket.connect(self.address)
        except OSError as exc:
            raise DeviceError(f"{self.url}: cannot open a socket to it ({exc.strerror})") from None
        period_ns = round(self.control_period_s * 1e9)
        give_up = time.monotonic_ns() + round(self.answer_timeout_s * 1e9)
        flags = wire.LOCKSTEP if self.lockstep else 0
        while time.monotonic_ns() < give_up:
            self._send(int(wire.encode_hello(self._tx, flags, self._now(), period_ns)))
            wait_until = min(give_up, time.monotonic_ns() + 100_000_000)
            while (n := self._receive(wait_until)) >= 0:
                if self._decode(n) == wire.OK and self._fields[FIELD.kind] == wire.HELLO:
                    device_lockstep = bool(int(self._fields[FIELD.seq]) & wire.LOCKSTEP)
                    if device_lockstep != self.lockstep:
                        raise DeviceError(
                            f"{self.url} is in lock-step (headmotion device-sim --lockstep): "
                            "give run --lockstep too"
                            if device_lockstep
                            else f"{self.url} runs in real time: run --lockstep needs "
                            "headmotion device-sim --lockstep"
                        )
                    self._paired = True
                    return
        raise DeviceError(
            f"{self.url} did not answer within {self.answer_timeout_s:g} s "
            "(is headmotion device-sim or the rig running there?)"
        )

    def _now(self) -> int:
        return time.monotonic_ns() - self._start_ns

    def read(self, deadline_ns: int) -> bool:
        """Wait for the sample answering the last command; late and repeated answers are
        counted, not used.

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
            status = self._decode(n)
            if status != wire.OK:
                self.counts.count_status(status)
                continue
            if self._fields[FIELD.kind] != wire.SAMPLE:
                self.counts.malformed += 1
                continue
            seq = int(self._fields[FIELD.seq])
            if seq != self._expected:
                # an answer to an older command: late if that one went unanswered, else a repeat
                slot = seq % len(self._unanswered)
                if self._unanswered[slot] == seq:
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
        """Send command ``seq``; an unanswered previous command counts as lost, for now.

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
        if self._expected >= 0:  # the previous command was never answered: lost, for now
            self._unanswered[self._expected % len(self._unanswered)] = self._expected
            self.counts.lost += 1
        self._expected = seq & 0xFFFFFFFF
        n = wire.encode_command(
            self._tx,
            self._tx_words,
            seq,
            self._now(),
            stage_v,
            cutter_target_mm,
            wire.ENABLE if enable else 0,
        )
        self._send(int(n))

    def close(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None
