"""The wire protocol between the runtime and a device: fixed-layout binary packets over UDP.

Every packet is little-endian::

    offset  size  field
    0       2     magic, the bytes "HM" (0x48 0x4D)
    2       1     protocol version (1)
    3       1     type: 1 HELLO, 2 SAMPLE, 3 COMMAND
    4       4     seq, uint32: the sender's sequence number (a COMMAND echoes its SAMPLE's)
    8       8     time_ns, uint64: the sender's monotonic clock, ns
    16      n     payload, fixed by the type (below)
    16+n    4     CRC-32 (IEEE 802.3, as zlib.crc32) of bytes 0 .. 16+n-1
    20+n    32    only when a shared key is configured: HMAC-SHA256 of bytes 0 .. 20+n-1

    HELLO   (n = 8)   period_ns uint64: the sender's control period (the pairing request, and
                      the device's answer); its seq holds the session flags
    SAMPLE  (n = 32)  position_mm float64, force_n float64, cutter_mm float64, flags uint32,
                      reserved uint32 (0)
    COMMAND (n = 24)  stage_v float64, cutter_target_mm float64, flags uint32, reserved uint32

    SAMPLE flags:  bit 0 position valid, bit 1 force valid, bit 2 drive enabled,
                   bit 3 watchdog tripped (the drive is retracting by itself),
                   bit 4 command missed (no command answered the previous sample in time)
    COMMAND flags: bit 0 drive enable
    HELLO seq:     bit 0 lock-step (each COMMAND advances the device one period, no clock; both
                   sides must agree: a device answers a HELLO with its own flags and pairs only
                   with a controller in the same mode)

A SAMPLE's time_ns is its sampling instant on the device's clock (for a simulated device, the
nominal tick: k periods after the first), so consecutive samples differ by the control period
unless samples were skipped.

The encoder and decoder are compiled and work in place on a preallocated buffer
(:func:`packet_buffer`), so a sample on the wire costs no allocation in the loop. The decoder
never raises: it returns a status, ``OK`` or the reason the packet is rejected.
``docs/protocol.md`` is this table for firmware.
"""

from __future__ import annotations

import hmac
import sys
from hashlib import sha256
from typing import NamedTuple

import numpy as np
from numba import njit
from numpy.typing import NDArray

from headmotion.layout import packed

if sys.byteorder != "little":  # the codec reads the float fields through a native view
    raise ImportError("headmotion.runtime.protocol needs a little-endian host")

MAGIC_0 = 0x48
MAGIC_1 = 0x4D
VERSION = 1
HELLO = 1
SAMPLE = 2
COMMAND = 3
HEADER_SIZE = 16
CRC_SIZE = 4
TAG_SIZE = 32
PAYLOAD_SIZE = {HELLO: 8, SAMPLE: 32, COMMAND: 24}
PACKET_SIZE = {kind: HEADER_SIZE + n + CRC_SIZE for kind, n in PAYLOAD_SIZE.items()}
MAX_PACKET = max(PACKET_SIZE.values()) + TAG_SIZE

# SAMPLE flags
POSITION_VALID = 1
FORCE_VALID = 2
DRIVE_ENABLED = 4
WATCHDOG_TRIPPED = 8
COMMAND_MISSED = 16
# COMMAND flags
ENABLE = 1
# HELLO seq (session flags)
LOCKSTEP = 1

# decoder status
OK = 0
TRUNCATED = 1
BAD_MAGIC = 2
BAD_VERSION = 3
BAD_TYPE = 4
BAD_CHECKSUM = 5
BAD_KEY = 6
STATUS_NAMES = (
    "ok",
    "truncated",
    "bad-magic",
    "bad-version",
    "bad-type",
    "bad-checksum",
    "bad-key",
)


class Fields(NamedTuple):
    """A decoded packet, as the float vector the decoders fill: field sizes."""

    kind: int = 1
    seq: int = 1
    time_ns: int = 1  # float64: exact to 2**53 ns, 104 days of uptime
    a: int = 1  # HELLO period_ns; SAMPLE position_mm; COMMAND stage_v
    b: int = 1  # SAMPLE force_n; COMMAND cutter_target_mm
    c: int = 1  # SAMPLE cutter_mm
    flags: int = 1


FIELD, N_FIELDS = packed(Fields)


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
    for i in range(8):
        buf[at + i] = (value >> (8 * i)) & 0xFF


@njit(cache=True, inline="always")
def _get_u64(buf: NDArray[np.uint8], at: int) -> int:
    value = 0
    for i in range(8):
        value |= int(buf[at + i]) << (8 * i)
    return value


def packet_buffer() -> tuple[NDArray[np.uint8], NDArray[np.float64]]:
    """A buffer for one packet, as bytes and as the float64 view of the same memory.

    The float fields sit at byte offsets 16, 24 and 32, multiples of 8, so the codec reads and
    writes them through the view: no conversion, no allocation.

    Returns
    -------
    bytes, words
        The same buffer, as ``uint8`` and as ``float64``.
    """
    words = np.zeros((MAX_PACKET + 7) // 8, dtype=np.float64)
    return words.view(np.uint8), words


@njit(cache=True, inline="always")
def _header(buf: NDArray[np.uint8], kind: int, seq: int, time_ns: int) -> int:
    buf[0] = MAGIC_0
    buf[1] = MAGIC_1
    buf[2] = VERSION
    buf[3] = kind
    _put_u32(buf, 4, seq & 0xFFFFFFFF)
    _put_u64(buf, 8, time_ns)
    return HEADER_SIZE


@njit(cache=True, inline="always")
def _finish(buf: NDArray[np.uint8], at: int) -> int:
    _put_u32(buf, at, crc32(buf, at))
    return at + CRC_SIZE


@njit(cache=True)
def encode_hello(buf: NDArray[np.uint8], seq: int, time_ns: int, period_ns: int) -> int:
    """Write a HELLO packet into ``buf`` (without a key tag).

    Parameters
    ----------
    buf
        The packet buffer's bytes (:func:`packet_buffer`).
    seq
        The sequence number; a HELLO's holds the session flags (:data:`LOCKSTEP`).
    time_ns
        The sender's clock, ns.
    period_ns
        The control period, ns (0 from the controller).

    Returns
    -------
    int
        The packet's length, bytes.
    """
    at = _header(buf, HELLO, seq, time_ns)
    _put_u64(buf, at, period_ns)
    return _finish(buf, at + 8)


@njit(cache=True)
def encode_sample(
    buf: NDArray[np.uint8],
    words: NDArray[np.float64],
    seq: int,
    time_ns: int,
    position_mm: float,
    force_n: float,
    cutter_mm: float,
    flags: int,
) -> int:
    """Write a SAMPLE packet into ``buf`` (without a key tag).

    Parameters
    ----------
    buf, words
        The packet buffer, as bytes and as float64 words (:func:`packet_buffer`).
    seq
        The command this sample answers.
    time_ns
        The sampling instant on the device's clock, ns.
    position_mm, force_n, cutter_mm
        The encoder, force-sensor and CR mechanism readings.
    flags
        ``POSITION_VALID``, ``FORCE_VALID``, ``DRIVE_ENABLED``, ... or'ed.

    Returns
    -------
    int
        The packet's length, bytes.
    """
    at = _header(buf, SAMPLE, seq, time_ns)
    words[2] = position_mm
    words[3] = force_n
    words[4] = cutter_mm
    _put_u32(buf, at + 24, flags)
    _put_u32(buf, at + 28, 0)
    return _finish(buf, at + 32)


@njit(cache=True)
def encode_command(
    buf: NDArray[np.uint8],
    words: NDArray[np.float64],
    seq: int,
    time_ns: int,
    stage_v: float,
    cutter_target_mm: float,
    flags: int,
) -> int:
    """Write a COMMAND packet into ``buf`` (without a key tag).

    Parameters
    ----------
    buf, words
        The packet buffer, as bytes and as float64 words (:func:`packet_buffer`).
    seq
        The sequence number.
    time_ns
        The controller's clock, ns.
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
    at = _header(buf, COMMAND, seq, time_ns)
    words[2] = stage_v
    words[3] = cutter_target_mm
    _put_u32(buf, at + 16, flags)
    _put_u32(buf, at + 20, 0)
    return _finish(buf, at + 24)


@njit(cache=True)
def decode(
    buf: NDArray[np.uint8],
    words: NDArray[np.float64],
    n: int,
    keyed: bool,
    out: NDArray[np.float64],
) -> int:
    """Check and decode the first ``n`` bytes of ``buf`` into ``out`` (:data:`FIELD`).

    Returns ``OK`` or the reason the packet is rejected; never raises, whatever the bytes.
    With ``keyed`` the packet must carry a 32-byte tag, which the caller then verifies
    (:func:`verify_tag`).

    Parameters
    ----------
    buf, words
        The packet buffer, as bytes and as float64 words (:func:`packet_buffer`).
    n
        The packet's length, bytes.
    keyed
        Whether the packet must carry a key tag.
    out
        Receives the fields (:data:`FIELD`), only when the packet is accepted.

    Returns
    -------
    int
        ``OK`` or the status that rejects the packet (:data:`STATUS_NAMES`).
    """
    if n < HEADER_SIZE + CRC_SIZE:
        return TRUNCATED
    if buf[0] != MAGIC_0 or buf[1] != MAGIC_1:
        return BAD_MAGIC
    if buf[2] != VERSION:
        return BAD_VERSION
    kind = int(buf[3])
    if kind == HELLO:
        size = HEADER_SIZE + 8 + CRC_SIZE
    elif kind == SAMPLE:
        size = HEADER_SIZE + 32 + CRC_SIZE
    elif kind == COMMAND:
        size = HEADER_SIZE + 24 + CRC_SIZE
    else:
        return BAD_TYPE
    if n != size + (TAG_SIZE if keyed else 0):
        return TRUNCATED
    if crc32(buf, size - CRC_SIZE) != _get_u32(buf, size - CRC_SIZE):
        return BAD_CHECKSUM
    out[FIELD.kind] = kind
    out[FIELD.seq] = _get_u32(buf, 4)
    out[FIELD.time_ns] = _get_u64(buf, 8)
    at = HEADER_SIZE
    out[FIELD.c] = 0.0
    if kind == HELLO:
        out[FIELD.a] = _get_u64(buf, at)
        out[FIELD.b] = 0.0
        out[FIELD.flags] = 0.0
    elif kind == SAMPLE:
        out[FIELD.a] = words[2]
        out[FIELD.b] = words[3]
        out[FIELD.c] = words[4]
        out[FIELD.flags] = _get_u32(buf, at + 24)
    else:
        out[FIELD.a] = words[2]
        out[FIELD.b] = words[3]
        out[FIELD.flags] = _get_u32(buf, at + 16)
    return OK


def add_tag(buf: NDArray[np.uint8], n: int, key: bytes) -> int:
    """Append the HMAC-SHA256 tag of the first ``n`` bytes; returns the new length.

    Parameters
    ----------
    buf
        The packet buffer.
    n
        The packet's length, bytes.
    key
        The shared key.

    Returns
    -------
    int
        The length with the tag.
    """
    buf[n : n + TAG_SIZE] = np.frombuffer(
        hmac.new(key, buf[:n].tobytes(), sha256).digest(), np.uint8
    )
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
        The shared key.

    Returns
    -------
    bool
        Whether the tag is right.
    """
    if n < TAG_SIZE:
        return False
    body = buf[: n - TAG_SIZE].tobytes()
    expected = hmac.new(key, body, sha256).digest()
    return hmac.compare_digest(expected, buf[n - TAG_SIZE : n].tobytes())
