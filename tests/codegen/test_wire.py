"""hm_wire.c, the C real-time loop's protocol: SHA-256, HMAC-SHA256 and HKDF-SHA256 against
their RFCs' test vectors and the standard library, CRC-32 against zlib, and the packets against
docs/protocol.md's worked example, byte for byte, and its receiver's checks."""

from __future__ import annotations

import hashlib
import hmac
import shutil
import struct
import subprocess
import zlib
from importlib import resources
from pathlib import Path

import pytest

from tests.codegen.test_translate import STRICT

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

SELFTEST = r"""
#include "hm_wire.h"
#include <stdio.h>
#include <string.h>
#include <stdlib.h>

static int unhex(const char *text, uint8_t *out)
{
    int n = 0;
    while (text[0] && text[1]) {
        unsigned v;
        sscanf(text, "%2x", &v);
        out[n++] = (uint8_t)v;
        text += 2;
    }
    return n;
}

static void hex(const uint8_t *data, size_t n)
{
    size_t i;
    for (i = 0; i < n; ++i) {
        printf("%02x", data[i]);
    }
    printf("\n");
}

int main(int argc, char **argv)
{
    static uint8_t a[4096], b[4096], c[4096], out[4096];
    hm_keys keys;
    hm_packet p;
    int na, nb, nc;
    const char *what = argv[1];
    memset(&keys, 0, sizeof keys);
    na = argc > 2 ? unhex(argv[2], a) : 0;
    nb = argc > 3 ? unhex(argv[3], b) : 0;
    nc = argc > 4 ? unhex(argv[4], c) : 0;
    if (strcmp(what, "sha256") == 0) {
        hm_sha256 h;
        hm_sha256_init(&h);
        hm_sha256_update(&h, a, (size_t)na);
        hm_sha256_final(&h, out);
        hex(out, 32);
    } else if (strcmp(what, "hmac") == 0) {
        hm_hmac_sha256(a, (size_t)na, b, (size_t)nb, out);
        hex(out, 32);
    } else if (strcmp(what, "hkdf") == 0) {
        hm_hkdf_sha256(a, (size_t)na, b, (size_t)nb, c, (size_t)nc, out, (size_t)atoi(argv[5]));
        hex(out, (size_t)atoi(argv[5]));
    } else if (strcmp(what, "crc") == 0) {
        printf("%08x\n", (unsigned)hm_crc32(a, (size_t)na));
    } else if (strcmp(what, "command") == 0) {
        /* key, controller nonce, device nonce */
        size_t n;
        memcpy(keys.key, a, (size_t)na);
        keys.key_n = (size_t)na;
        hm_derive_session(&keys, b, c);
        printf("%016llx\n", (unsigned long long)keys.session);
        hex(keys.session_key, 32);
        n = hm_build_command(out, &keys, 7, 1000000, 1.25, -0.5, HM_COMMAND_ENABLE);
        hex(out, n);
        n = hm_build_hello(out, &keys, 3, 1000000, b, HM_HELLO_LOCKSTEP);
        hex(out, n);
    } else if (strcmp(what, "parse") == 0) {
        /* key, controller nonce, device nonce, packet */
        uint8_t packet[256];
        int n = unhex(argv[5], packet);
        enum hm_verdict v;
        memcpy(keys.key, a, (size_t)na);
        keys.key_n = (size_t)na;
        hm_derive_session(&keys, b, c);
        v = hm_parse(packet, (size_t)n, &keys, 0, &p);
        printf("%d %u %llu %.17g %.17g %.17g %u %u\n", (int)v, (unsigned)p.seq,
               (unsigned long long)p.time_ns, p.position_mm, p.force_n, p.cutter_mm,
               (unsigned)p.answers, (unsigned)p.flags);
    }
    return 0;
}
"""

KEY = b"0123456789abcdef0123456789abcdef"
CONTROLLER_NONCE = bytes(range(16))
DEVICE_NONCE = bytes(range(16, 32))
# docs/protocol.md's worked example, as printed there
DOC_SESSION = 0x31725F2FFB14E6D8
DOC_SESSION_KEY = "77319b08e71fa3cb44b711688dc482d0f38d96fe6519fca7f8cbbc14606a0668"
DOC_COMMAND = (
    "48 4d 02 03 07 00 00 00 40 42 0f 00 00 00 00 00 d8 e6 14 fb 2f 5f 72 31 00 00 00 00 00 00 "
    "f4 3f 00 00 00 00 00 00 e0 bf 01 00 00 00 00 00 00 00 7f 18 8e c2 95 46 3e 34 90 2b d5 a6 "
    "d3 cf 38 53 9e 49 dd af a1 03 69 03 d3 66 25 b7 26 c9 5e a0 43 19 d8 8a"
).replace(" ", "")
DOC_SAMPLE = (
    "48 4d 02 02 07 00 00 00 c0 cf 6a 00 00 00 00 00 d8 e6 14 fb 2f 5f 72 31 00 00 00 00 00 00 "
    "f8 bf 8d 28 ed 0d be 30 89 3f 00 00 00 00 00 00 e0 bf 07 00 00 00 07 00 00 00 d2 ac 74 97 "
    "d9 28 f9 16 2f 64 ba 73 59 1b 3d 00 8a 5b d9 e7 16 bb 9a a3 cf 36 e0 13 7a 1e a1 3e 67 b6 "
    "71 64"
).replace(" ", "")


@pytest.fixture(scope="module")
def selftest(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("wire")
    csrc = resources.files("headmotion.codegen") / "csrc"
    for name in ("hm_wire.c", "hm_wire.h"):
        (folder / name).write_text((csrc / name).read_text())
    (folder / "selftest.c").write_text(SELFTEST)
    binary = folder / "selftest"
    sources = [str(folder / "selftest.c"), str(folder / "hm_wire.c")]
    subprocess.run(
        [*STRICT, "-I", str(folder), "-o", str(binary), *sources, "-lm"],
        check=True,
    )
    return binary


def call(binary: Path, *args: str) -> list[str]:
    out = subprocess.run([str(binary), *args], capture_output=True, text=True, check=True)
    return out.stdout.split()


@pytest.mark.parametrize("message", [b"", b"abc", b"a" * 55, b"a" * 56, b"a" * 64, b"x" * 1000])
def test_sha256_against_hashlib(selftest: Path, message: bytes) -> None:
    assert call(selftest, "sha256", message.hex()) == [hashlib.sha256(message).hexdigest()]


def test_hmac_rfc4231(selftest: Path) -> None:
    # RFC 4231 test cases 1, 2 and 6 (a key longer than the block)
    cases = [
        (
            b"\x0b" * 20,
            b"Hi There",
            "b0344c61d8db38535ca8afceaf0bf12b881dc200c9833da726e9376c2e32cff7",
        ),
        (
            b"Jefe",
            b"what do ya want for nothing?",
            "5bdcc146bf60754e6a042426089575c75a003f089d2739839dec58b964ec3843",
        ),
        (
            b"\xaa" * 131,
            b"Test Using Larger Than Block-Size Key - Hash Key First",
            "60e431591ee0b67f0d8a26aacbf5b77f8e0bc6213728c5140546040f0ee37f54",
        ),
    ]
    for key, message, expected in cases:
        assert call(selftest, "hmac", key.hex(), message.hex()) == [expected]
        assert hmac.new(key, message, hashlib.sha256).hexdigest() == expected


def test_hkdf_rfc5869(selftest: Path) -> None:
    # RFC 5869 test case 1 (SHA-256, L = 42)
    ikm = bytes([0x0B] * 22)
    salt = bytes(range(13))
    info = bytes(range(0xF0, 0xFA))
    expected = (
        "3cb25f25faacd57a90434f64d0362f2a2d2d0a90cf1a5a4c5db02d56ecc4c5bf34007208d5b887185865"
    )
    assert call(selftest, "hkdf", ikm.hex(), salt.hex(), info.hex(), "42") == [expected]


def test_crc32_against_zlib(selftest: Path) -> None:
    assert call(selftest, "crc", b"123456789".hex()) == ["cbf43926"]
    for data in (b"", b"HM", bytes(range(256)) * 3):
        assert call(selftest, "crc", data.hex()) == [f"{zlib.crc32(data):08x}"]


def test_command_and_hello_byte_for_byte(selftest: Path) -> None:
    session, session_key, command, hello = call(
        selftest, "command", KEY.hex(), CONTROLLER_NONCE.hex(), DEVICE_NONCE.hex()
    )
    assert int(session, 16) == DOC_SESSION
    assert session_key == DOC_SESSION_KEY
    assert command == DOC_COMMAND
    # the HELLO, from the page's table with the standard library
    body = struct.pack("<2sBBIQQ", b"HM", 2, 1, 3, 0, 0) + struct.pack(
        "<Q16sII", 1_000_000, CONTROLLER_NONCE, 1, 0
    )
    body += struct.pack("<I", zlib.crc32(body))
    assert hello == (body + hmac.new(KEY, body, hashlib.sha256).digest()).hex()


def test_sample_parsed_and_checked(selftest: Path) -> None:
    args = ("parse", KEY.hex(), CONTROLLER_NONCE.hex(), DEVICE_NONCE.hex())
    verdict, seq, time_ns, position, force, cutter, answers, flags = call(
        selftest, *args, DOC_SAMPLE
    )
    assert (verdict, seq, time_ns, answers, flags) == ("0", "7", "7000000", "7", "7")
    assert (float(position), float(force), float(cutter)) == (-1.5, 0.0123, -0.5)
    packet = bytearray.fromhex(DOC_SAMPLE)
    tampered = bytearray(packet)
    tampered[30] ^= 1  # a payload bit: the tag no longer matches
    assert call(selftest, *args, tampered.hex())[0] == "3"  # HM_BAD_KEY
    assert call(selftest, *args, packet[:-1].hex())[0] == "1"  # wrong length: malformed
    other = bytearray(packet)
    other[16] ^= 1  # another session's id
    assert call(selftest, *args, other.hex())[0] == "2"  # replayed
