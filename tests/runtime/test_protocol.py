"""The wire codec against an independent encoding with ``struct`` and ``zlib``."""

from __future__ import annotations

import hmac
import struct
import zlib
from hashlib import sha256

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from headmotion.runtime import protocol as wire

FIELD = wire.FIELD
HEADER = "<2sBBIQ"
BODY = {wire.HELLO: "Q", wire.SAMPLE: "dddII", wire.COMMAND: "ddII"}


def reference_packet(kind: int, seq: int, time_ns: int, *payload: float | int) -> bytes:
    """The packet as docs/protocol.md describes it, built with struct and zlib."""
    body = struct.pack(HEADER + BODY[kind], b"HM", 1, kind, seq, time_ns, *payload)
    return body + struct.pack("<I", zlib.crc32(body))


def encoded(kind: int, seq: int, time_ns: int, a: float, b: float, c: float, flags: int) -> bytes:
    buf, words = wire.packet_buffer()
    if kind == wire.HELLO:
        n = wire.encode_hello(buf, seq, time_ns, int(a))
    elif kind == wire.SAMPLE:
        n = wire.encode_sample(buf, words, seq, time_ns, a, b, c, flags)
    else:
        n = wire.encode_command(buf, words, seq, time_ns, a, b, flags)
    return buf[:n].tobytes()


def decoded(packet: bytes, keyed: bool = False) -> tuple[int, np.ndarray]:
    buf, words = wire.packet_buffer()
    fields = np.full(wire.N_FIELDS, -1.0)
    n = min(len(packet), len(buf))
    buf[:n] = np.frombuffer(packet[:n], np.uint8)
    return int(wire.decode(buf, words, len(packet), keyed, fields)), fields


@pytest.mark.parametrize(
    ("kind", "args", "payload"),
    [
        (wire.HELLO, (1_000_000.0, 0.0, 0.0, 0), (1_000_000,)),
        (wire.SAMPLE, (-1.25, 0.0375, 2.5, 0b10111), (-1.25, 0.0375, 2.5, 0b10111, 0)),
        (wire.COMMAND, (-3.0, 1.75, 0.0, wire.ENABLE), (-3.0, 1.75, wire.ENABLE, 0)),
    ],
)
def test_layout_matches_struct_and_zlib(kind: int, args: tuple, payload: tuple) -> None:
    seq, time_ns = 0xDEADBEEF, 123_456_789_012_345
    packet = encoded(kind, seq, time_ns, *args)
    assert packet == reference_packet(kind, seq, time_ns, *payload)
    assert len(packet) == wire.PACKET_SIZE[kind]


@pytest.mark.parametrize("kind", [wire.HELLO, wire.SAMPLE, wire.COMMAND])
def test_decode_reads_reference_packets(kind: int) -> None:
    payload = {
        wire.HELLO: (2_000_000,),
        wire.SAMPLE: (0.5, -0.01, 1.0, wire.POSITION_VALID | wire.FORCE_VALID, 0),
        wire.COMMAND: (4.5, -2.0, 0, 0),
    }[kind]
    status, fields = decoded(reference_packet(kind, 7, 99, *payload))
    assert status == wire.OK
    assert fields[FIELD.kind] == kind
    assert fields[FIELD.seq] == 7
    assert fields[FIELD.time_ns] == 99
    assert fields[FIELD.a] == payload[0]
    if kind == wire.SAMPLE:
        assert (fields[FIELD.b], fields[FIELD.c], fields[FIELD.flags]) == payload[1:4]
    if kind == wire.COMMAND:
        assert (fields[FIELD.b], fields[FIELD.flags]) == (payload[1], payload[2])


def test_crc_matches_zlib() -> None:
    data = np.random.default_rng(3).integers(0, 256, 300).astype(np.uint8)
    for n in (0, 1, 17, 300):
        assert wire.crc32(data, n) == zlib.crc32(data[:n].tobytes())


def good_sample() -> bytes:
    return reference_packet(wire.SAMPLE, 5, 10, 0.1, 0.02, 0.0, 3, 0)


@pytest.mark.parametrize(
    ("name", "packet", "status"),
    [
        ("empty", b"", wire.TRUNCATED),
        ("header only", good_sample()[:16], wire.TRUNCATED),
        ("one byte short", good_sample()[:-1], wire.TRUNCATED),
        ("one byte long", good_sample() + b"\0", wire.TRUNCATED),
        ("bad magic", b"XM" + good_sample()[2:], wire.BAD_MAGIC),
        ("version 2", good_sample()[:2] + b"\x02" + good_sample()[3:], wire.BAD_VERSION),
        ("type 9", good_sample()[:3] + b"\x09" + good_sample()[4:], wire.BAD_TYPE),
        (
            "flipped payload bit",
            good_sample()[:20] + b"\xff" + good_sample()[21:],
            wire.BAD_CHECKSUM,
        ),
        ("flipped crc bit", good_sample()[:-1] + bytes([good_sample()[-1] ^ 1]), wire.BAD_CHECKSUM),
        ("tag expected", good_sample(), wire.TRUNCATED),
    ],
)
def test_bad_packets_are_rejected(name: str, packet: bytes, status: int) -> None:
    keyed = name == "tag expected"
    got, fields = decoded(packet, keyed)
    assert wire.STATUS_NAMES[got] == wire.STATUS_NAMES[status]
    assert np.all(fields == -1.0), "a rejected packet must not touch the fields"


def test_tag_is_hmac_sha256() -> None:
    key = b"0123456789abcdef"
    buf, words = wire.packet_buffer()
    n = wire.encode_command(buf, words, 1, 2, 0.5, 0.0, 0)
    body = buf[:n].tobytes()
    tagged = wire.add_tag(buf, n, key)
    assert buf[n:tagged].tobytes() == hmac.new(key, body, sha256).digest()
    assert wire.verify_tag(buf, tagged, key)
    assert not wire.verify_tag(buf, tagged, b"another key of 16")
    buf[3] ^= 1  # any changed byte
    assert not wire.verify_tag(buf, tagged, key)


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=wire.MAX_PACKET + 8), st.booleans())
def test_decoder_never_raises_on_random_bytes(packet: bytes, keyed: bool) -> None:
    status, fields = decoded(packet, keyed)
    assert 0 <= status < len(wire.STATUS_NAMES)
    if status == wire.OK:  # only a well-formed packet of the right size can pass
        size = len(packet) - (wire.TAG_SIZE if keyed else 0)
        assert size == wire.PACKET_SIZE[int(fields[FIELD.kind])]
        assert zlib.crc32(packet[: size - 4]) == struct.unpack("<I", packet[size - 4 : size])[0]


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from([wire.SAMPLE, wire.COMMAND]),
    st.integers(0, 2**32 - 1),
    st.integers(0, 2**53),
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(0, 2**32 - 1),
    st.data(),
)
def test_round_trip_and_every_corruption_is_caught(
    kind: int, seq: int, time_ns: int, a: float, b: float, flags: int, data: st.DataObject
) -> None:
    packet = encoded(kind, seq, time_ns, a, b, 0.0, flags)
    status, fields = decoded(packet)
    assert status == wire.OK
    assert fields[FIELD.seq] == seq and fields[FIELD.time_ns] == time_ns
    assert fields[FIELD.flags] == flags
    np.testing.assert_array_equal(fields[[FIELD.a, FIELD.b]], [a, b])
    # a single flipped bit anywhere is never accepted (CRC-32 catches every 1-bit error)
    bit = data.draw(st.integers(0, 8 * len(packet) - 1))
    corrupt = bytearray(packet)
    corrupt[bit // 8] ^= 1 << (bit % 8)
    assert decoded(bytes(corrupt))[0] != wire.OK


def test_the_worked_example_of_the_protocol_page_is_the_codec(capsys) -> None:
    """docs/protocol.md's standard-library snippet builds what the codec builds, parses what it
    sends, and prints the bytes the page shows."""
    from pathlib import Path

    page = (Path(__file__).parents[2] / "docs" / "protocol.md").read_text()
    snippet = page.split("## Worked example")[1].split("```python\n")[1].split("```")[0]
    namespace: dict = {}
    exec(compile(snippet, "docs/protocol.md", "exec"), namespace)
    printed = capsys.readouterr().out.split()
    shown = page.split("prints the 44 bytes of the command:")[1].split("```")[1].split()
    assert printed == shown
    rng = np.random.default_rng(11)
    for _ in range(200):
        seq, time_ns = int(rng.integers(0, 2**32)), int(rng.integers(0, 2**62))
        stage_v, cutter = float(rng.uniform(-10, 10)), float(rng.uniform(-3, 3))
        enable = bool(rng.integers(0, 2))
        ours = encoded(wire.COMMAND, seq, time_ns, stage_v, cutter, 0.0, int(enable))
        assert namespace["build_command"](seq, time_ns, stage_v, cutter, enable) == ours
        sample = encoded(wire.SAMPLE, seq, time_ns, stage_v, cutter / 10, cutter, 7)
        fields = namespace["parse_sample"](sample)
        assert (fields["seq"], fields["position_mm"], fields["flags"]) == (seq, stage_v, 7)
    answer = bytes.fromhex(page.split("sends these 52 bytes")[1].split("```")[1].replace(" ", ""))
    fields = namespace["parse_sample"](answer)
    assert (fields["position_mm"], fields["force_n"], fields["flags"]) == (-1.5, 0.0123, 7)
    with pytest.raises(ValueError, match="bad checksum"):
        namespace["parse_sample"](answer[:-1] + bytes([answer[-1] ^ 1]))
