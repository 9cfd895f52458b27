"""The wire codec (protocol version 2) against an independent encoding with ``struct``,
``zlib``, ``hmac`` and RFC 5869's HKDF test vectors."""

from __future__ import annotations

import hmac
import struct
import zlib
from hashlib import sha256
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from headmotion.runtime import protocol as wire

FIELD = wire.FIELD
HEADER = "<2sBBIQQ"
BODY = {wire.HELLO: "Q16sII", wire.SAMPLE: "dddII", wire.COMMAND: "ddII"}
SESSION = 0x1234_5678_9ABC_DEF0
KEY = b"0123456789abcdef0123456789abcdef"
PAGE = (Path(__file__).parents[2] / "docs" / "protocol.md").read_text()


def reference_packet(kind: int, seq: int, time_ns: int, session: int, *payload: object) -> bytes:
    """The packet as docs/protocol.md describes it, built with struct and zlib."""
    body = struct.pack(HEADER + BODY[kind], b"HM", 2, kind, seq, time_ns, session, *payload)
    return body + struct.pack("<I", zlib.crc32(body))


def encoded(kind: int, seq: int, time_ns: int, session: int, *args: float | int) -> bytes:
    buf, words = wire.packet_buffer()
    head = np.array([seq, time_ns, session], dtype=np.int64)
    if kind == wire.HELLO:
        period_ns, nonce, flags = args
        nonce_bytes = np.frombuffer(nonce, np.uint8)  # type: ignore[call-overload]
        n = wire.encode_hello(buf, seq, time_ns, session, period_ns, nonce_bytes, flags)
    elif kind == wire.SAMPLE:
        n = wire.encode_sample(buf, words, head, *args)
    else:
        n = wire.encode_command(buf, words, head, *args)
    return buf[:n].tobytes()


def checked(packet: bytes, link: wire.Link | None = None) -> tuple[int, np.ndarray]:
    """What a receiver in ``SESSION`` (a fresh one, no key, unless given) makes of it."""
    if link is None:
        link = wire.Link(None)
        link.session = SESSION
    link.fields[:] = -1.0
    n = min(len(packet), len(link.rx))
    link.rx[:] = 0
    link.rx[:n] = np.frombuffer(packet[:n], np.uint8)
    return link.check(len(packet)), link.fields.copy()


NONCE = bytes(range(16))


@pytest.mark.parametrize(
    ("kind", "args", "payload"),
    [
        (wire.HELLO, (1_000_000, NONCE, wire.LOCKSTEP), (1_000_000, NONCE, wire.LOCKSTEP, 0)),
        (wire.SAMPLE, (-1.25, 0.0375, 2.5, 41, 0b10111), (-1.25, 0.0375, 2.5, 41, 0b10111)),
        (wire.COMMAND, (-3.0, 1.75, wire.ENABLE), (-3.0, 1.75, wire.ENABLE, 0)),
    ],
)
def test_layout_matches_struct_and_zlib(kind: int, args: tuple, payload: tuple) -> None:
    seq, time_ns = 0xDEADBEEF, 123_456_789_012_345
    packet = encoded(kind, seq, time_ns, SESSION, *args)
    assert packet == reference_packet(kind, seq, time_ns, SESSION, *payload)
    assert len(packet) == wire.PACKET_SIZE[kind] == {1: 60, 2: 60, 3: 52}[kind]


def test_the_declared_layouts_are_the_pages_offsets() -> None:
    assert wire.HEADER_SIZE == 24 and wire.HEADER.session == 16
    assert (wire.HELLO_AT.nonce, wire.HELLO_AT.flags, wire.HELLO_AT.reserved) == (8, 24, 28)
    assert (wire.SAMPLE_AT.answers, wire.SAMPLE_AT.flags) == (24, 28)
    assert (wire.COMMAND_AT.flags, wire.COMMAND_AT.reserved) == (16, 20)


def test_crc_matches_zlib() -> None:
    data = np.random.default_rng(3).integers(0, 256, 300).astype(np.uint8)
    for n in (0, 1, 17, 300):
        assert wire.crc32(data, n) == zlib.crc32(data[:n].tobytes())


def test_hkdf_is_rfc_5869() -> None:
    # RFC 5869, appendix A.1 and A.3 (SHA-256)
    okm = wire.hkdf_sha256(b"\x0b" * 22, bytes(range(13)), bytes(range(0xF0, 0xFA)), 42)
    assert okm.hex() == (
        "3cb25f25faacd57a90434f64d0362f2a2d2d0a90cf1a5a4c5db02d56ecc4c5bf34007208d5b887185865"
    )
    okm = wire.hkdf_sha256(b"\x0b" * 22, b"", b"", 42)
    assert okm.hex() == (
        "8da4e775a563c18f715f802a063c5a31b8a11f5c5ee1879ec3454e5f3c738d2d9d201395faa4b61a96c8"
    )


def test_a_session_is_bound_to_both_nonces_and_the_key() -> None:
    base = wire.derive_session(KEY, NONCE, bytes(16))
    assert wire.derive_session(KEY, NONCE, bytes(16)) == base
    for other in (
        wire.derive_session(KEY, bytes(16), NONCE),
        wire.derive_session(KEY, NONCE, b"\x01" + bytes(15)),
        wire.derive_session(KEY[:-1] + b"!", NONCE, bytes(16)),
        wire.derive_session(None, NONCE, bytes(16)),
    ):
        assert other[0] != base[0] and other[1] != base[1]
    assert 0 < base[1] < 2**63


def good_sample(seq: int = 5) -> bytes:
    return reference_packet(wire.SAMPLE, seq, 10, SESSION, 0.1, 0.02, 0.0, 4, 3)


@pytest.mark.parametrize(
    ("name", "packet", "status"),
    [
        ("empty", b"", wire.TRUNCATED),
        ("header only", good_sample()[:24], wire.TRUNCATED),
        ("one byte short", good_sample()[:-1], wire.TRUNCATED),
        ("one byte long", good_sample() + b"\0", wire.TRUNCATED),
        ("bad magic", b"XM" + good_sample()[2:], wire.BAD_MAGIC),
        ("version 1", good_sample()[:2] + b"\x01" + good_sample()[3:], wire.BAD_VERSION),
        ("type 9", good_sample()[:3] + b"\x09" + good_sample()[4:], wire.BAD_TYPE),
        ("another session", reference_packet(2, 5, 10, SESSION + 1, 0.1, 0.0, 0.0, 4, 3), 8),
        ("no session", reference_packet(2, 5, 10, 0, 0.1, 0.0, 0.0, 4, 3), wire.REPLAYED),
        (
            "flipped payload bit",
            good_sample()[:30] + b"\xff" + good_sample()[31:],
            wire.BAD_CHECKSUM,
        ),
        ("flipped crc bit", good_sample()[:-1] + bytes([good_sample()[-1] ^ 1]), wire.BAD_CHECKSUM),
        ("undefined flag", reference_packet(2, 5, 10, SESSION, 0.1, 0, 0, 4, 0x20), 7),
        ("NaN valid force", reference_packet(2, 5, 10, SESSION, 0.1, np.nan, 0, 4, 3), 7),
        (
            "reserved word",
            reference_packet(3, 5, 10, SESSION, 0.0, 0.0, 1, 0)[:-8]
            + b"\x01\0\0\0"
            + struct.pack(
                "<I",
                zlib.crc32(reference_packet(3, 5, 10, SESSION, 0.0, 0.0, 1, 0)[:-8] + b"\1\0\0\0"),
            ),
            wire.BAD_FIELD,
        ),
        ("infinite command", reference_packet(3, 5, 10, SESSION, np.inf, 0.0, 1, 0), 7),
        ("hello reserved", reference_packet(1, 0, 0, 0, 10**6, NONCE, 0, 9), wire.BAD_FIELD),
        ("hello flag", reference_packet(1, 0, 0, 0, 10**6, NONCE, 2, 0), wire.BAD_FIELD),
    ],
)
def test_bad_packets_are_rejected(name: str, packet: bytes, status: int) -> None:
    got, fields = checked(packet)
    assert wire.STATUS_NAMES[got] == wire.STATUS_NAMES[status]
    assert np.all(fields == -1.0), "a rejected packet must not touch the fields"


def test_a_nan_reading_flagged_invalid_passes_to_the_supervisor() -> None:
    packet = reference_packet(2, 5, 10, SESSION, np.nan, np.nan, 0.0, 4, wire.DRIVE_ENABLED)
    status, fields = checked(packet)
    assert status == wire.OK and np.isnan(fields[FIELD.a]) and fields[FIELD.answers] == 4


def test_seq_must_rise_within_the_window() -> None:
    link = wire.Link(None)
    link.session = SESSION
    accepted = []
    for seq in (0, 1, 1, 0, 3, 2, 3 + wire.SEQ_WINDOW + 1, 3 + wire.SEQ_WINDOW, 4000):
        status, _ = checked(good_sample(seq), link)
        accepted.append(wire.STATUS_NAMES[status])
    # 4000 is below 4099, the last accepted
    expected = ["ok", "ok", "replayed", "replayed", "ok", "replayed", "replayed", "ok", "replayed"]
    assert accepted == expected


def test_the_tag_is_checked_before_the_crc_and_covers_it() -> None:
    session_key, session = wire.derive_session(KEY, NONCE, bytes(16))
    link = wire.Link(KEY)
    link.session_key, link.session = session_key, session
    body = reference_packet(2, 0, 10, session, 0.1, 0.02, 0.0, 0, 3)
    signed = body + hmac.new(session_key, body, sha256).digest()
    assert checked(signed, link)[0] == wire.OK
    link.last_seq = -1
    # a flipped CRC bit under a good-looking body: the tag fails first
    broken = body[:-1] + bytes([body[-1] ^ 1])
    status, _ = checked(broken + hmac.new(KEY, broken, sha256).digest(), link)
    assert status == wire.BAD_KEY
    # a right tag over a wrong CRC is a bad checksum
    status, _ = checked(broken + hmac.new(session_key, broken, sha256).digest(), link)
    assert status == wire.BAD_CHECKSUM
    # signed with the key file, not the session key: refused
    status, _ = checked(body + hmac.new(KEY, body, sha256).digest(), link)
    assert status == wire.BAD_KEY
    # another session's signed packet is a replay, not a bad key
    other = reference_packet(2, 0, 10, session ^ 1, 0.1, 0.02, 0.0, 0, 3)
    status, _ = checked(other + hmac.new(session_key, other, sha256).digest(), link)
    assert status == wire.REPLAYED


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=wire.MAX_PACKET + 8), st.booleans())
def test_checks_never_raise_on_random_bytes(packet: bytes, keyed: bool) -> None:
    link = wire.Link(KEY if keyed else None)
    link.session_key, link.session = wire.derive_session(link.key, NONCE, NONCE)
    status, _ = checked(packet, link)
    assert 0 <= status < len(wire.STATUS_NAMES)
    assert status != wire.OK or keyed is False  # a random tag never passes


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from([wire.SAMPLE, wire.COMMAND]),
    st.integers(0, wire.SEQ_WINDOW - 1),
    st.integers(0, 2**53),
    st.floats(-1e6, 1e6),
    st.floats(-1e6, 1e6),
    st.data(),
)
def test_round_trip_and_every_corruption_is_caught(
    kind: int, seq: int, time_ns: int, a: float, b: float, data: st.DataObject
) -> None:
    if kind == wire.SAMPLE:
        packet = encoded(kind, seq, time_ns, SESSION, a, b, 0.0, 9, wire.SAMPLE_FLAGS)
    else:
        packet = encoded(kind, seq, time_ns, SESSION, a, b, wire.ENABLE)
    status, fields = checked(packet)
    assert status == wire.OK
    assert fields[FIELD.seq] == seq and fields[FIELD.time_ns] == time_ns
    np.testing.assert_array_equal(fields[[FIELD.a, FIELD.b]], [a, b])
    # a single flipped bit anywhere is never accepted (CRC-32 catches every 1-bit error)
    bit = data.draw(st.integers(0, 8 * len(packet) - 1))
    corrupt = bytearray(packet)
    corrupt[bit // 8] ^= 1 << (bit % 8)
    assert checked(bytes(corrupt))[0] != wire.OK


def snippet_namespace() -> dict:
    snippet = PAGE.split("## Worked example")[1].split("```python\n")[1].split("```")[0]
    namespace: dict = {}
    exec(compile(snippet, "docs/protocol.md", "exec"), namespace)
    return namespace


def test_the_worked_example_of_the_protocol_page_is_the_codec(capsys) -> None:
    """docs/protocol.md's standard-library snippet derives what the codec derives, builds what
    it builds, parses what it sends, and prints the bytes the page shows."""
    namespace = snippet_namespace()
    printed = capsys.readouterr().out.split()
    shown = PAGE.split("the 84 bytes of the signed command:")[1].split("```")[1].split()
    assert printed == shown
    key, nonce_c, nonce_d = (
        namespace["key"],
        namespace["controller_nonce"],
        namespace["device_nonce"],
    )
    assert namespace["derive_session"](key, nonce_c, nonce_d) == wire.derive_session(
        key, nonce_c, nonce_d
    )
    rng = np.random.default_rng(11)
    for trial in range(200):
        keyed = trial % 2 == 0
        session_key, session = wire.derive_session(
            key if keyed else None, rng.bytes(16), rng.bytes(16)
        )
        seq, time_ns = int(rng.integers(0, 2**32)), int(rng.integers(0, 2**62))
        stage_v, cutter = float(rng.uniform(-10, 10)), float(rng.uniform(-3, 1))
        enable = bool(rng.integers(0, 2))
        ours = encoded(wire.COMMAND, seq, time_ns, session, stage_v, cutter, int(enable))
        tag_key = session_key if keyed else b""
        if keyed:
            ours += hmac.new(session_key, ours, sha256).digest()
        theirs = namespace["build_command"](session, seq, time_ns, stage_v, cutter, enable, tag_key)
        assert theirs == ours
        sample = encoded(wire.SAMPLE, seq, time_ns, session, stage_v, cutter / 10, cutter, 3, 7)
        if keyed:
            sample += hmac.new(session_key, sample, sha256).digest()
        fields = namespace["parse"](sample, session, tag_key)
        assert (fields["seq"], fields["position_mm"], fields["answers"], fields["flags"]) == (
            seq,
            stage_v,
            3,
            7,
        )
    session_key, session = wire.derive_session(key, nonce_c, nonce_d)
    answer = bytes.fromhex(PAGE.split("sends these 92 bytes")[1].split("```")[1].replace(" ", ""))
    fields = namespace["parse"](answer, session, session_key)
    assert (fields["position_mm"], fields["force_n"], fields["cutter_mm"]) == (-1.5, 0.0123, -0.5)
    assert (fields["seq"], fields["time_ns"], fields["answers"], fields["flags"]) == (7, 7e6, 7, 7)
    link = wire.Link(key)
    link.session_key, link.session = session_key, session
    status, ours = checked(answer, link)  # the codec reads the page's bytes the same way
    assert status == wire.OK and ours[FIELD.b] == 0.0123
    with pytest.raises(ValueError, match="bad key"):
        namespace["parse"](
            answer[:40] + bytes([answer[40] ^ 1]) + answer[41:], session, session_key
        )
    with pytest.raises(ValueError, match="replayed"):
        namespace["parse"](answer, session + 1, session_key)
    with pytest.raises(ValueError, match="truncated"):
        namespace["parse"](answer, session)
    # the snippet's HELLO is the codec's
    hello = namespace["build_hello"](3, 1_000_000, nonce_c, True, key)
    ours_hello = encoded(wire.HELLO, 3, 0, 0, 1_000_000, nonce_c, wire.LOCKSTEP)
    assert hello == ours_hello + hmac.new(key, ours_hello, sha256).digest()
