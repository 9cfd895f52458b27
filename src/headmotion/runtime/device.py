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
* :class:`SimDevice` runs the simulated rig in process, one period per read, for tests;
* :class:`ReplayDevice` plays recorded readings back, to check the controller against a log.
"""

from __future__ import annotations

import math
import socket
import time
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass
from typing import Any
from urllib.parse import urlparse

import numpy as np
from numpy.typing import NDArray

from headmotion.config import Config
from headmotion.errors import UserError
from headmotion.plant.faults import Fault
from headmotion.plant.head import HeadMotion
from headmotion.plant.noise import stream_key
from headmotion.runtime import protocol as wire
from headmotion.sim.rig import RigArrays, RigScratch, rig_period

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
        """The counts, with ``rejected``."""
        return {**asdict(self), "rejected": self.rejected}

    def count_status(self, status: int) -> None:
        """Count a packet the decoder refused."""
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
        is in ``sample``."""

    @abstractmethod
    def write(self, seq: int, stage_v: float, cutter_target_mm: float, enable: bool) -> None:
        """Send command ``seq``; the device answers it with sample ``seq``."""

    def close(self) -> None:  # noqa: B027 - most devices have nothing to release
        """Release the device."""

    def __enter__(self) -> Device:
        self.open()
        return self

    def __exit__(self, *_: Any) -> None:
        self.close()


def parse_device_url(url: str) -> tuple[str, int]:
    """``udp://HOST:PORT`` as (host, port).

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
            self._send(
                int(
                    wire.encode(
                        self._tx, self._tx_words, wire.HELLO, flags, self._now(), period_ns, 0, 0, 0
                    )
                )
            )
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
        if self._expected >= 0:  # the previous command was never answered: lost, for now
            self._unanswered[self._expected % len(self._unanswered)] = self._expected
            self.counts.lost += 1
        self._expected = seq & 0xFFFFFFFF
        n = wire.encode(
            self._tx,
            self._tx_words,
            wire.COMMAND,
            seq,
            self._now(),
            stage_v,
            cutter_target_mm,
            0.0,
            wire.ENABLE if enable else 0,
        )
        self._send(int(n))

    def close(self) -> None:
        if self._socket is not None:
            self._socket.close()
            self._socket = None


class SimDevice(Device):
    """The simulated rig in process: each ``read`` advances one period with the last command.

    The rig is the one the procedure kernel and ``device-sim`` run (:mod:`headmotion.sim.rig`),
    so a run against a ``SimDevice`` reproduces the batch simulator sample for sample.
    """

    def __init__(
        self,
        config: Config,
        head_motion: HeadMotion,
        faults: list[Fault] | tuple[Fault, ...] = (),
        seed: int | None = None,
    ) -> None:
        super().__init__(config.simulation.control_period_s)
        self.rig = RigArrays.build(config, head_motion, faults, seed)
        self.scratch = RigScratch.for_program(self.rig.plant_p, self.rig.head_p)
        self.key = stream_key(self.rig.seed)
        self.k = 0
        self.command = 0.0
        self.cutter_target = config.cutter.in_tube_mm
        self.out = np.zeros(5)
        self.truth: dict[str, float] = {}

    def open(self) -> None:
        self.k = 0

    def read(self, deadline_ns: int) -> bool:
        s = self.rig
        rig_period(
            s.plant_p,
            s.plant_s,
            s.cutter_p,
            s.cutter_s,
            s.head_p,
            s.head_samples,
            s.fault_p,
            s.fault_s,
            self.scratch.phasor,
            self.scratch.rotation,
            self.scratch.loads,
            self.key,
            self.k,
            self.command,
            self.cutter_target,
            self.out,
        )
        head, true_force, reading, valid, position = self.out
        self.sample[FIELD.kind] = wire.SAMPLE
        self.sample[FIELD.seq] = self.k
        self.sample[FIELD.time_ns] = round(self.k * self.control_period_s * 1e9)
        self.sample[FIELD.a] = position
        self.sample[FIELD.b] = reading
        self.sample[FIELD.c] = s.cutter_s[0]
        flags = wire.POSITION_VALID | wire.DRIVE_ENABLED
        self.sample[FIELD.flags] = flags | (wire.FORCE_VALID if valid else 0)
        self.truth = {"head_mm": head, "force_n": true_force}
        self.k += 1
        self.counts.received += 1
        self.counts.used += 1
        return True

    def write(self, seq: int, stage_v: float, cutter_target_mm: float, enable: bool) -> None:
        self.command = stage_v if enable else 0.0
        self.cutter_target = cutter_target_mm
        self.seq = seq


class ReplayDevice(Device):
    """Recorded readings played back, one per read; the commands it gets are kept.

    Parameters
    ----------
    time_s, position_mm, force_n, force_valid, cutter_mm
        One entry per sample, as the device sent them.
    lead
        Reads answered before the record starts (the runtime's pairing and synchronising
        exchanges): they repeat the first sample, one period apart, ending one period before
        it, so the record's first sample is the first the controller sees.

    ``commands[j]`` is the stage command (V; 0 with the drive disabled) written after sample
    ``j`` was read: the controller's answer to it.
    """

    def __init__(
        self,
        control_period_s: float,
        time_s: NDArray[np.float64],
        position_mm: NDArray[np.float64],
        force_n: NDArray[np.float64],
        force_valid: NDArray[np.float64],
        cutter_mm: NDArray[np.float64],
        lead: int = 0,
    ) -> None:
        super().__init__(control_period_s)
        self.rows = np.column_stack([time_s, position_mm, force_n, force_valid, cutter_mm])
        self.commands = np.full(len(self.rows), math.nan)
        self.lead = lead
        self.k = 0

    def open(self) -> None:
        self.k = 0

    def read(self, deadline_ns: int) -> bool:
        row = self.k - self.lead
        if row >= len(self.rows):
            return False  # the record has ended: the device is silent
        t, position, force, valid, cutter = self.rows[max(row, 0)]
        if row < 0:
            t += row * self.control_period_s  # the lead ends one period before it
        self.sample[FIELD.kind] = wire.SAMPLE
        self.sample[FIELD.seq] = self.k
        self.sample[FIELD.time_ns] = round(t * 1e9)
        self.sample[FIELD.a] = position
        self.sample[FIELD.b] = force
        self.sample[FIELD.c] = cutter
        flags = wire.POSITION_VALID | wire.DRIVE_ENABLED
        self.sample[FIELD.flags] = flags | (wire.FORCE_VALID if valid else 0)
        self.k += 1
        self.counts.received += 1
        self.counts.used += 1
        return True

    def write(self, seq: int, stage_v: float, cutter_target_mm: float, enable: bool) -> None:
        row = self.k - 1 - self.lead  # the sample this command answers
        if 0 <= row < len(self.commands):
            self.commands[row] = stage_v if enable else 0.0
