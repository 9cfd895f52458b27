"""The wire protocol between the runtime and a device: protocol version 2, over UDP.

Every packet is little-endian, without padding::

    offset  size  field
    0       2     magic, the bytes "HM" (0x48 0x4D)
    2       1     protocol version (2)
    3       1     type: 1 HELLO, 2 SAMPLE, 3 COMMAND
    4       4     seq, uint32: the sender's own counter, strictly increasing within a session
    8       8     time_ns, uint64: the sender's session clock, ns
    16      8     session, uint64: the session id (0 in a controller's HELLO)
    24      n     payload, fixed by the type (below)
    24+n    4     CRC-32 (IEEE 802.3, as zlib.crc32) of bytes 0 .. 24+n-1
    28+n    32    only with a key: HMAC-SHA256 of bytes 0 .. 28+n-1

    HELLO   (n = 32)  period_ns uint64, nonce 16 bytes, flags uint32 (bit 0 lock-step),
                      reserved uint32
    SAMPLE  (n = 32)  position_mm, force_n, cutter_mm float64, answers uint32 (the seq of the
                      COMMAND it answers), flags uint32 (bits 0-4)
    COMMAND (n = 24)  stage_v, cutter_target_mm float64, flags uint32 (bit 0 drive enable),
                      reserved uint32

Each side's HELLO carries a random nonce; the session key and the session id are
HKDF-SHA256 of the key file (empty without one) with both nonces as the salt
(:func:`derive_session`). A receiver takes a SAMPLE or COMMAND only with the session's id and
a seq above the last it accepted, at most :data:`SEQ_WINDOW` above it (:class:`Link`); every
other is ``replayed``. A SAMPLE's ``answers`` is the seq of the COMMAND it answers (the two
counters are separate: a device that samples on its own clock after a watchdog trip sends
samples that answer nothing new).

The encoders and the structural decoder are compiled and work in place on a preallocated
buffer (:func:`packet_buffer`); the decoder never raises: it returns a status, ``OK`` or the
reason the packet is rejected, in the order the receiver checks them (structure, tag, CRC,
fields, session, freshness). ``docs/protocol.md`` is this table for firmware, byte by byte.
"""

from __future__ import annotations

import hmac
import os
import sys
from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from headmotion.layout import packed

if sys.byteorder != "little":  # the codec reads the float fields through a native view
    raise ImportError("headmotion.runtime.protocol needs a little-endian host")


class Header(NamedTuple):
    """The header of every packet: field sizes in bytes."""

    magic: int = 2
    version: int = 1
    kind: int = 1
    seq: int = 4
    time_ns: int = 8
    session: int = 8


class HelloPayload(NamedTuple):
    """The HELLO payload: field sizes in bytes."""

    period_ns: int = 8
    nonce: int = 16
    flags: int = 4
    reserved: int = 4


class SamplePayload(NamedTuple):
    """The SAMPLE payload (device to controller): field sizes in bytes."""

    position_mm: int = 8
    force_n: int = 8
    cutter_mm: int = 8
    answers: int = 4
    flags: int = 4


class CommandPayload(NamedTuple):
    """The COMMAND payload (controller to device): field sizes in bytes."""

    stage_v: int = 8
    cutter_target_mm: int = 8
    flags: int = 4
    reserved: int = 4


HEADER, HEADER_SIZE = packed(Header)
HELLO_AT, HELLO_SIZE = packed(HelloPayload)
SAMPLE_AT, SAMPLE_SIZE = packed(SamplePayload)
COMMAND_AT, COMMAND_SIZE = packed(CommandPayload)

MAGIC_0 = 0x48
MAGIC_1 = 0x4D
VERSION = 2
HELLO = 1
SAMPLE = 2
COMMAND = 3
CRC_SIZE = 4
TAG_SIZE = 32
NONCE_SIZE = 16
PAYLOAD_SIZE = {HELLO: HELLO_SIZE, SAMPLE: SAMPLE_SIZE, COMMAND: COMMAND_SIZE}
PACKET_SIZE = {kind: HEADER_SIZE + n + CRC_SIZE for kind, n in PAYLOAD_SIZE.items()}
MAX_PACKET = max(PACKET_SIZE.values()) + TAG_SIZE
SEQ_WINDOW = 4096
"""A receiver accepts a seq at most this far above the last it accepted (4 s at 1 kHz, longer
than ``runtime.silence_timeout_s`` after which the peer is gone anyway): a packet lost on the
way costs nothing, and a forged seq far ahead cannot lock the real sender out."""
SESSION_MASK = 0x7FFF_FFFF_FFFF_FFFF
HKDF_INFO = b"headmotion protocol 2 session"
"""The HKDF ``info`` string of the session derivation (ASCII, no terminator)."""

# SAMPLE flags
POSITION_VALID = 1
FORCE_VALID = 2
DRIVE_ENABLED = 4
WATCHDOG_TRIPPED = 8
COMMAND_MISSED = 16
SAMPLE_FLAGS = 0x1F
# COMMAND flags
ENABLE = 1
COMMAND_FLAGS = 0x01
# HELLO flags (session flags)
LOCKSTEP = 1
HELLO_FLAGS = 0x01

# decoder status, in the order a receiver checks
OK = 0
TRUNCATED = 1
BAD_MAGIC = 2
BAD_VERSION = 3
BAD_TYPE = 4
BAD_KEY = 5
BAD_CHECKSUM = 6
BAD_FIELD = 7
REPLAYED = 8
STATUS_NAMES = (
    "ok",
    "truncated",
    "bad-magic",
    "bad-version",
    "bad-type",
    "bad-key",
    "bad-checksum",
    "bad-field",
    "replayed",
)


class Fields(NamedTuple):
    """A decoded packet, as the float vector the decoder fills: field sizes."""

    kind: int = 1
    seq: int = 1
    time_ns: int = 1  # float64: exact to 2**53 ns, 104 days of uptime
    a: int = 1  # HELLO period_ns; SAMPLE position_mm; COMMAND stage_v
    b: int = 1  # SAMPLE force_n; COMMAND cutter_target_mm
    c: int = 1  # SAMPLE cutter_mm
    flags: int = 1
    answers: int = 1  # SAMPLE: the seq of the COMMAND it answers


FIELD, N_FIELDS = packed(Fields)

# byte offsets of the payload fields in a packet; float fields sit at multiples of 8
_P = HEADER_SIZE
_HELLO_PERIOD = _P + HELLO_AT.period_ns
_HELLO_NONCE = _P + HELLO_AT.nonce
_HELLO_FLAGS = _P + HELLO_AT.flags
_HELLO_RESERVED = _P + HELLO_AT.reserved
_SAMPLE_POSITION = (_P + SAMPLE_AT.position_mm) // 8
_SAMPLE_FORCE = (_P + SAMPLE_AT.force_n) // 8
_SAMPLE_CUTTER = (_P + SAMPLE_AT.cutter_mm) // 8
_SAMPLE_ANSWERS = _P + SAMPLE_AT.answers
_SAMPLE_FLAGS = _P + SAMPLE_AT.flags
_COMMAND_STAGE = (_P + COMMAND_AT.stage_v) // 8
_COMMAND_CUTTER = (_P + COMMAND_AT.cutter_target_mm) // 8
_COMMAND_FLAGS = _P + COMMAND_AT.flags
_COMMAND_RESERVED = _P + COMMAND_AT.reserved
assert all(at % 8 == 0 for at in (_P, SAMPLE_AT.force_n, COMMAND_AT.cutter_target_mm))


def _crc_table() -> NDArray[np.uint32]:
    table = np.zeros(256, dtype=np.uint32)
    for n in range(256):
        c = n
        for _ in range(8):
            c = (0xEDB88320 ^ (c >> 1)) if c & 1 else c >> 1
        table[n] = c
    return table


CRC_TABLE = _crc_table()


@njit(cache=True)
def crc32(buf: NDArray[np.uint8], n: int) -> int:
    """CRC-32 (IEEE, reflected, as ``zlib.crc32``) of the first ``n`` bytes.

    Parameters
    ----------
    buf
        The bytes.
    n
        How many to check.

    Returns
    -------
    int
        The CRC.
    """
    c = np.uint32(0xFFFFFFFF)
    for i in range(n):
        c = CRC_TABLE[(c ^ buf[i]) & np.uint32(0xFF)] ^ (c >> np.uint32(8))
    return int(c ^ np.uint32(0xFFFFFFFF))


@njit(cache=True, inline="always")
def _put_u32(buf: NDArray[np.uint8], at: int, value: int) -> None:
    for i in range(4):
        buf[at + i] = (value >> (8 * i)) & 0xFF


@njit(cache=True, inline="always")
def _get_u32(buf: NDArray[np.uint8], at: int) -> int:
    value = 0
    for i in range(4):
        value |= int(buf[at + i]) << (8 * i)
    return value


@njit(cache=True, inline="always")
def _put_u64(buf: NDArray[np.uint8], at: int, value: int) -> None:
    v = np.uint64(value)
    for i in range(8):
        buf[at + i] = np.uint8((v >> np.uint64(8 * i)) & np.uint64(0xFF))


@njit(cache=True, inline="always")
def _get_u64(buf: NDArray[np.uint8], at: int) -> np.uint64:
    value = np.uint64(0)
    for i in range(8):
        value |= np.uint64(buf[at + i]) << np.uint64(8 * i)
    return value


def packet_buffer() -> tuple[NDArray[np.uint8], NDArray[np.float64]]:
    """A buffer for one packet, as bytes and as the float64 view of the same memory.

    The float fields sit at byte offsets that are multiples of 8, so the codec reads and
    writes them through the view: no conversion, no allocation.

    Returns
    -------
    bytes, words
        The same buffer, as ``uint8`` and as ``float64``.
    """
    words = np.zeros((MAX_PACKET + 7) // 8, dtype=np.float64)
    return words.view(np.uint8), words


@njit(cache=True, inline="always")
def _header(buf: NDArray[np.uint8], kind: int, seq: int, time_ns: int, session: int) -> int:
    buf[HEADER.magic] = MAGIC_0
    buf[HEADER.magic + 1] = MAGIC_1
    buf[HEADER.version] = VERSION
    buf[HEADER.kind] = kind
    _put_u32(buf, HEADER.seq, seq & 0xFFFFFFFF)
    _put_u64(buf, HEADER.time_ns, time_ns)
    _put_u64(buf, HEADER.session, session)
    return HEADER_SIZE


@njit(cache=True, inline="always")
def _finish(buf: NDArray[np.uint8], at: int) -> int:
    _put_u32(buf, at, crc32(buf, at))
    return at + CRC_SIZE


@njit(cache=True)
def encode_hello(
    buf: NDArray[np.uint8],
    seq: int,
    time_ns: int,
    session: int,
    period_ns: int,
    nonce: NDArray[np.uint8],
    flags: int,
) -> int:
    """Write a HELLO packet into ``buf`` (without a key tag).

    Parameters
    ----------
    buf
        The packet buffer's bytes (:func:`packet_buffer`).
    seq
        The sender's HELLO counter.
    time_ns
        The sender's clock, ns (a device's: its session clock, 0 at the pairing).
    session
        0 from a controller; from a device, the session id it derived, or 0 for a refusal.
    period_ns
        The sender's control period, ns.
    nonce
        The sender's 16 random bytes.
    flags
        :data:`LOCKSTEP` or 0.

    Returns
    -------
    int
        The packet's length, bytes.
    """
    at = _header(buf, HELLO, seq, time_ns, session)
    _put_u64(buf, _HELLO_PERIOD, period_ns)
    for i in range(NONCE_SIZE):
        buf[_HELLO_NONCE + i] = nonce[i]
    _put_u32(buf, _HELLO_FLAGS, flags)
    _put_u32(buf, _HELLO_RESERVED, 0)
    return _finish(buf, at + HELLO_SIZE)


@njit(cache=True)
def encode_sample(
    buf: NDArray[np.uint8],
    words: NDArray[np.float64],
    head: NDArray[np.int64],
    position_mm: float,
    force_n: float,
    cutter_mm: float,
    answers: int,
    flags: int,
) -> int:
    """Write a SAMPLE packet into ``buf`` (without a key tag).

    Parameters
    ----------
    buf, words
        The packet buffer, as bytes and as float64 words (:func:`packet_buffer`).
    head
        seq, time_ns (the sampling instant on the device's session clock) and session id.
    position_mm, force_n, cutter_mm
        The encoder, force-sensor and CR mechanism readings.
    answers
        The seq of the COMMAND this sample answers.
    flags
        ``POSITION_VALID``, ``FORCE_VALID``, ``DRIVE_ENABLED``, ... or'ed.

    Returns
    -------
    int
        The packet's length, bytes.
    """
    at = _header(buf, SAMPLE, head[0], head[1], head[2])
    words[_SAMPLE_POSITION] = position_mm
    words[_SAMPLE_FORCE] = force_n
    words[_SAMPLE_CUTTER] = cutter_mm
    _put_u32(buf, _SAMPLE_ANSWERS, answers)
    _put_u32(buf, _SAMPLE_FLAGS, flags)
    return _finish(buf, at + SAMPLE_SIZE)


@njit(cache=True)
def encode_command(
    buf: NDArray[np.uint8],
    words: NDArray[np.float64],
    head: NDArray[np.int64],
    stage_v: float,
    cutter_target_mm: float,
    flags: int,
) -> int:
    """Write a COMMAND packet into ``buf`` (without a key tag).

    Parameters
    ----------
    buf, words
        The packet buffer, as bytes and as float64 words (:func:`packet_buffer`).
    head
        seq, time_ns (the controller's clock) and session id.
    stage_v
        The stage command, V.
    cutter_target_mm
        The CR mechanism's target, mm.
    flags
        ``ENABLE`` or 0.

    Returns
    -------
    int
        The packet's length, bytes.
    """
    at = _header(buf, COMMAND, head[0], head[1], head[2])
    words[_COMMAND_STAGE] = stage_v
    words[_COMMAND_CUTTER] = cutter_target_mm
    _put_u32(buf, _COMMAND_FLAGS, flags)
    _put_u32(buf, _COMMAND_RESERVED, 0)
    return _finish(buf, at + COMMAND_SIZE)


@njit(cache=True)
def frame(buf: NDArray[np.uint8], n: int, keyed: bool, session: int) -> int:
    """The checks before the tag: length, magic, version, type, and a SAMPLE's or COMMAND's
    session id (a packet of another session is a replay, signed or not).

    Parameters
    ----------
    buf
        The packet buffer's bytes.
    n
        The datagram's length, bytes.
    keyed
        Whether a key tag must follow the CRC.
    session
        The current session id (0 before pairing: every SAMPLE and COMMAND is then refused).

    Returns
    -------
    int
        ``OK``, ``TRUNCATED``, ``BAD_MAGIC``, ``BAD_VERSION``, ``BAD_TYPE`` or ``REPLAYED``.
    """
    if n < HEADER_SIZE + CRC_SIZE:
        return TRUNCATED
    if buf[HEADER.magic] != MAGIC_0 or buf[HEADER.magic + 1] != MAGIC_1:
        return BAD_MAGIC
    if buf[HEADER.version] != VERSION:
        return BAD_VERSION
    kind = int(buf[HEADER.kind])
    if kind == HELLO:
        size = HEADER_SIZE + HELLO_SIZE + CRC_SIZE
    elif kind == SAMPLE:
        size = HEADER_SIZE + SAMPLE_SIZE + CRC_SIZE
    elif kind == COMMAND:
        size = HEADER_SIZE + COMMAND_SIZE + CRC_SIZE
    else:
        return BAD_TYPE
    if n != size + (TAG_SIZE if keyed else 0):
        return TRUNCATED
    if kind != HELLO and (session == 0 or _get_u64(buf, HEADER.session) != np.uint64(session)):
        return REPLAYED
    return OK


@njit(cache=True)
def decode(
    buf: NDArray[np.uint8],
    words: NDArray[np.float64],
    n: int,
    keyed: bool,
    out: NDArray[np.float64],
) -> int:
    """Check and decode a packet that passed :func:`frame` (and its tag) into ``out``.

    Checks the CRC, then the fields (reserved words 0, no undefined flag bit, finite floats
    where a flag says the value is valid). Never raises.

    Parameters
    ----------
    buf, words
        The packet buffer, as bytes and as float64 words (:func:`packet_buffer`).
    n
        The packet's length, bytes (with its tag when ``keyed``).
    keyed
        Whether the packet carries a key tag.
    out
        Receives the fields (:data:`FIELD`), only when the packet is accepted.

    Returns
    -------
    int
        ``OK``, ``BAD_CHECKSUM`` or ``BAD_FIELD``.
    """
    size = n - (TAG_SIZE if keyed else 0)
    if crc32(buf, size - CRC_SIZE) != _get_u32(buf, size - CRC_SIZE):
        return BAD_CHECKSUM
    kind = int(buf[3])
    if kind == HELLO:
        flags = _get_u32(buf, _HELLO_FLAGS)
        if flags & ~HELLO_FLAGS or _get_u32(buf, _HELLO_RESERVED) != 0:
            return BAD_FIELD
        out[FIELD.a] = float(_get_u64(buf, _HELLO_PERIOD))
        out[FIELD.b] = 0.0
        out[FIELD.c] = 0.0
        out[FIELD.answers] = 0.0
    elif kind == SAMPLE:
        flags = _get_u32(buf, _SAMPLE_FLAGS)
        position = words[_SAMPLE_POSITION]
        force = words[_SAMPLE_FORCE]
        cutter = words[_SAMPLE_CUTTER]
        if flags & ~SAMPLE_FLAGS or not np.isfinite(cutter):
            return BAD_FIELD
        if (flags & POSITION_VALID and not np.isfinite(position)) or (
            flags & FORCE_VALID and not np.isfinite(force)
        ):
            return BAD_FIELD
        out[FIELD.a] = position
        out[FIELD.b] = force
        out[FIELD.c] = cutter
        out[FIELD.answers] = _get_u32(buf, _SAMPLE_ANSWERS)
    else:
        flags = _get_u32(buf, _COMMAND_FLAGS)
        stage = words[_COMMAND_STAGE]
        cutter = words[_COMMAND_CUTTER]
        if flags & ~COMMAND_FLAGS or _get_u32(buf, _COMMAND_RESERVED) != 0:
            return BAD_FIELD
        if not (np.isfinite(stage) and np.isfinite(cutter)):
            return BAD_FIELD
        out[FIELD.a] = stage
        out[FIELD.b] = cutter
        out[FIELD.c] = 0.0
        out[FIELD.answers] = 0.0
    out[FIELD.kind] = kind
    out[FIELD.seq] = _get_u32(buf, HEADER.seq)
    out[FIELD.time_ns] = float(_get_u64(buf, HEADER.time_ns))
    out[FIELD.flags] = flags
    return OK


def hkdf_sha256(ikm: bytes, salt: bytes, info: bytes, length: int) -> bytes:
    """HKDF with SHA-256 (RFC 5869): extract, then expand to ``length`` bytes.

    Parameters
    ----------
    ikm
        The input keying material (the key file's bytes; empty without one).
    salt
        The salt (the controller's nonce, then the device's).
    info
        The context string (:data:`HKDF_INFO`).
    length
        Bytes wanted, at most 255 * 32.

    Returns
    -------
    bytes
        The output keying material.
    """
    prk = hmac.digest(salt, ikm, "sha256")
    okm, block = b"", b""
    for i in range(1, -(-length // 32) + 1):
        block = hmac.digest(prk, block + info + bytes([i]), "sha256")
        okm += block
    return okm[:length]


def derive_session(
    key: bytes | None, controller_nonce: bytes, device_nonce: bytes
) -> tuple[bytes, int]:
    """The session key and session id of a pairing.

    ``OKM = HKDF-SHA256(IKM = key or b"", salt = controller_nonce + device_nonce,
    info = HKDF_INFO, L = 40)``; the session key is ``OKM[0:32]``, the session id
    ``OKM[32:40]`` read as a little-endian uint64 with its top bit cleared (so that it is an
    int64 too), and 1 if that is 0 (0 is a controller's HELLO's).

    Parameters
    ----------
    key
        The key file's bytes, or None.
    controller_nonce, device_nonce
        The two HELLOs' nonces, 16 bytes each.

    Returns
    -------
    session_key, session_id
        The key every tag of the session uses, and the id every packet carries.
    """
    okm = hkdf_sha256(key or b"", controller_nonce + device_nonce, HKDF_INFO, 40)
    return okm[:32], (int.from_bytes(okm[32:40], "little") & SESSION_MASK) or 1


def new_nonce() -> NDArray[np.uint8]:
    """16 bytes from the operating system's random source.

    Returns
    -------
    ndarray
        The nonce, uint8.
    """
    return np.frombuffer(os.urandom(NONCE_SIZE), np.uint8).copy()


def add_tag(buf: NDArray[np.uint8], n: int, key: bytes) -> int:
    """Append the HMAC-SHA256 tag of the first ``n`` bytes; returns the new length.

    Parameters
    ----------
    buf
        The packet buffer.
    n
        The packet's length, bytes.
    key
        The key the tag is made with (the key file's for a controller's HELLO, the session's
        otherwise).

    Returns
    -------
    int
        The length with the tag.
    """
    buf[n : n + TAG_SIZE] = np.frombuffer(hmac.digest(key, buf[:n].tobytes(), "sha256"), np.uint8)
    return n + TAG_SIZE


def verify_tag(buf: NDArray[np.uint8], n: int, key: bytes) -> bool:
    """Whether the last 32 of ``n`` bytes are the HMAC-SHA256 tag of the others.

    Parameters
    ----------
    buf
        The packet buffer.
    n
        The packet's length with its tag, bytes.
    key
        The key the tag was made with.

    Returns
    -------
    bool
        Whether the tag is right.
    """
    if n < TAG_SIZE:
        return False
    expected = hmac.digest(key, buf[: n - TAG_SIZE].tobytes(), "sha256")
    return hmac.compare_digest(expected, buf[n - TAG_SIZE : n].tobytes())


class Link:
    """One side of a session: buffers, keys and the freshness of what it receives.

    The controller calls :meth:`hello` to start a pairing and :meth:`check` on what comes back
    (a device's HELLO answer, with a session id, is checked against the session derived from
    the controller's nonce and the answer's); the device calls :meth:`begin` with both nonces
    when it pairs.

    Parameters
    ----------
    key
        The key file's bytes, or None for no tags.
    """

    def __init__(self, key: bytes | None) -> None:
        self.key = key
        self.session_key: bytes | None = None
        self.session = 0
        self.nonce = new_nonce()  # this side's nonce of the pairing under way
        self.offered: tuple[bytes, int] | None = None  # a device HELLO's session, once checked
        self.rx, self.rx_words = packet_buffer()
        self.tx, self.tx_words = packet_buffer()
        self.fields = np.zeros(N_FIELDS)
        self.head = np.zeros(3, dtype=np.int64)  # seq, time_ns, session of the next send
        self.last_seq = -1  # the last seq accepted in this session (-1: none yet)
        self.next_seq = 0  # the seq of the next SAMPLE or COMMAND sent

    def begin(self, controller_nonce: bytes, device_nonce: bytes) -> None:
        """Start a session: derive its key and id, and start both counters afresh.

        Parameters
        ----------
        controller_nonce, device_nonce
            The two HELLOs' nonces.
        """
        self.session_key, self.session = derive_session(self.key, controller_nonce, device_nonce)
        self.last_seq = -1
        self.next_seq = 0

    def check(self, n: int) -> int:
        """Everything a receiver checks, in order, on the ``n`` bytes in ``rx``.

        Structure; the session id (a SAMPLE or COMMAND of another session, or a device's
        HELLO whose id is not the one derived from this side's nonce, is ``REPLAYED``); the tag
        (the session's key; the key file's for a HELLO with session 0); the CRC; the fields;
        and the freshness of a SAMPLE or COMMAND (its seq above the last accepted, at most
        :data:`SEQ_WINDOW` above). A packet that passes them all is decoded into ``fields``
        and its seq becomes the last accepted.

        Parameters
        ----------
        n
            The datagram's length, bytes.

        Returns
        -------
        int
            ``OK`` or the status that rejects it.
        """
        keyed = self.key is not None
        status = int(frame(self.rx, n, keyed, self.session))
        if status != OK:
            return status
        kind = int(self.rx[3])
        tag_key = self.session_key
        if kind == HELLO:
            tag_key = self.key
            self.offered = None
            session = int.from_bytes(self.rx[16:24].tobytes(), "little")
            if session != 0:  # a device's answer: the session of our nonce and its nonce
                device_nonce = self.rx[_HELLO_NONCE : _HELLO_NONCE + NONCE_SIZE].tobytes()
                offered = derive_session(self.key, self.nonce.tobytes(), device_nonce)
                if offered[1] != session:
                    return REPLAYED
                tag_key = offered[0]
                self.offered = offered
        if keyed and (tag_key is None or not verify_tag(self.rx, n, tag_key)):
            return BAD_KEY
        status = int(decode(self.rx, self.rx_words, n, keyed, self.fields))
        if status != OK or kind == HELLO:
            return status
        seq = int(self.fields[FIELD.seq])
        if not 0 < seq - self.last_seq <= SEQ_WINDOW:
            return REPLAYED
        self.last_seq = seq
        return OK

    def tag(self, n: int, with_key_file: bool = False) -> int:
        """Append the tag, when keyed, to the ``n`` bytes in ``tx``; returns the length.

        Parameters
        ----------
        n
            The packet's length, bytes.
        with_key_file
            Tag with the key file's bytes (a controller's HELLO, a device's refusal: there is
            no session), not the session's key.

        Returns
        -------
        int
            The length to send.
        """
        if self.key is None:
            return n
        key = self.key if with_key_file or self.session_key is None else self.session_key
        return add_tag(self.tx, n, key)

    def stamp(self, time_ns: int) -> NDArray[np.int64]:
        """The header of the next SAMPLE or COMMAND: the next seq, ``time_ns``, the session.

        Parameters
        ----------
        time_ns
            The sender's session clock, ns.

        Returns
        -------
        ndarray
            seq, time_ns and session, for the encoder.
        """
        self.head[0] = self.next_seq
        self.head[1] = time_ns
        self.head[2] = self.session
        self.next_seq += 1
        return self.head
