/* hm_wire: the device protocol, version 2 (docs/protocol.md), for the C real-time loop:
 * SHA-256, HMAC-SHA256, the session's HKDF-SHA256 (RFC 5869) and CRC-32, written here so that
 * the loop has no dependency; and the HELLO, COMMAND and SAMPLE packets. Hand-written (the
 * wire format is not the controller: it is checked against headmotion.runtime.protocol and
 * the RFC test vectors in tests/codegen/test_wire.py). No allocation. */
#ifndef HM_WIRE_H
#define HM_WIRE_H

#include <stddef.h>
#include <stdint.h>

#define HM_WIRE_VERSION 2
#define HM_TYPE_HELLO 1
#define HM_TYPE_SAMPLE 2
#define HM_TYPE_COMMAND 3
#define HM_HEADER_BYTES 24
#define HM_HELLO_PAYLOAD 32
#define HM_SAMPLE_PAYLOAD 32
#define HM_COMMAND_PAYLOAD 24
#define HM_TAG_BYTES 32
#define HM_MAX_PACKET (HM_HEADER_BYTES + 32 + 4 + HM_TAG_BYTES)
#define HM_SEQ_WINDOW 4096u
#define HM_MAX_KEY 256

#define HM_SAMPLE_POSITION_VALID 0x01u
#define HM_SAMPLE_FORCE_VALID 0x02u
#define HM_SAMPLE_DRIVE_ENABLED 0x04u
#define HM_SAMPLE_WATCHDOG 0x08u
#define HM_SAMPLE_COMMAND_MISSED 0x10u
#define HM_SAMPLE_FLAGS 0x1Fu
#define HM_COMMAND_ENABLE 0x01u
#define HM_HELLO_LOCKSTEP 0x01u

typedef struct {
    uint32_t state[8];
    uint64_t length;
    uint8_t block[64];
    size_t used;
} hm_sha256;

void hm_sha256_init(hm_sha256 *h);
void hm_sha256_update(hm_sha256 *h, const uint8_t *data, size_t n);
void hm_sha256_final(hm_sha256 *h, uint8_t digest[32]);
void hm_hmac_sha256(const uint8_t *key, size_t key_n, const uint8_t *msg, size_t msg_n, uint8_t tag[32]);
/* HKDF-SHA256 (RFC 5869) with any output length up to 255*32 bytes */
void hm_hkdf_sha256(const uint8_t *ikm, size_t ikm_n, const uint8_t *salt, size_t salt_n,
                    const uint8_t *info, size_t info_n, uint8_t *okm, size_t okm_n);
uint32_t hm_crc32(const uint8_t *data, size_t n);
/* constant-time comparison: 1 when equal */
int hm_equal(const uint8_t *a, const uint8_t *b, size_t n);

typedef struct {
    uint8_t key[HM_MAX_KEY]; /* the key file's bytes */
    size_t key_n;            /* 0: no key (no tags) */
    uint8_t session_key[32];
    uint64_t session;
} hm_keys;

/* the session key and id from both nonces (docs/protocol.md, "The session key and id") */
void hm_derive_session(hm_keys *k, const uint8_t controller_nonce[16], const uint8_t device_nonce[16]);

typedef struct {
    uint8_t type;
    uint32_t seq;
    uint64_t time_ns;
    uint64_t session;
    /* HELLO */
    uint64_t period_ns;
    uint8_t nonce[16];
    uint32_t flags;
    uint32_t reserved;
    /* SAMPLE */
    double position_mm;
    double force_n;
    double cutter_mm;
    uint32_t answers;
} hm_packet;

/* a controller's HELLO (tagged with the key file's bytes); returns its length */
size_t hm_build_hello(uint8_t *out, const hm_keys *k, uint32_t seq, uint64_t period_ns,
                      const uint8_t nonce[16], uint32_t flags);
/* a COMMAND of the session (tagged with the session key); returns its length */
size_t hm_build_command(uint8_t *out, const hm_keys *k, uint32_t seq, uint64_t time_ns, double stage_v,
                        double cutter_target_mm, uint32_t flags);

enum hm_verdict {
    HM_ACCEPT = 0,
    HM_MALFORMED,
    HM_REPLAYED,
    HM_BAD_KEY,
    HM_BAD_CHECKSUM,
    HM_INVALID
};
/* check a packet a controller received (docs/protocol.md, "What a receiver checks", steps
 * 2-6 and 9; the caller does 1 (the sender), 7 (seq window) and 8 (time_ns)). With
 * `hello` set, it is the device's HELLO answer: session checked against k->session (derived
 * by the caller from the answer's nonce first) and tagged with the session key. */
enum hm_verdict hm_parse(const uint8_t *in, size_t n, const hm_keys *k, int expect_hello, hm_packet *p);
/* peek at a HELLO answer's nonce before its session can be derived (0: not a HELLO) */
int hm_peek_hello_nonce(const uint8_t *in, size_t n, const hm_keys *k, uint8_t nonce[16]);

#endif
