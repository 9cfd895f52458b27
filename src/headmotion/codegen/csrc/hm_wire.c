/* hm_wire.c: see hm_wire.h. */
#include "hm_wire.h"

#include <math.h>
#include <string.h>

static const uint32_t K256[64] = {
    0x428a2f98u, 0x71374491u, 0xb5c0fbcfu, 0xe9b5dba5u, 0x3956c25bu, 0x59f111f1u, 0x923f82a4u, 0xab1c5ed5u,
    0xd807aa98u, 0x12835b01u, 0x243185beu, 0x550c7dc3u, 0x72be5d74u, 0x80deb1feu, 0x9bdc06a7u, 0xc19bf174u,
    0xe49b69c1u, 0xefbe4786u, 0x0fc19dc6u, 0x240ca1ccu, 0x2de92c6fu, 0x4a7484aau, 0x5cb0a9dcu, 0x76f988dau,
    0x983e5152u, 0xa831c66du, 0xb00327c8u, 0xbf597fc7u, 0xc6e00bf3u, 0xd5a79147u, 0x06ca6351u, 0x14292967u,
    0x27b70a85u, 0x2e1b2138u, 0x4d2c6dfcu, 0x53380d13u, 0x650a7354u, 0x766a0abbu, 0x81c2c92eu, 0x92722c85u,
    0xa2bfe8a1u, 0xa81a664bu, 0xc24b8b70u, 0xc76c51a3u, 0xd192e819u, 0xd6990624u, 0xf40e3585u, 0x106aa070u,
    0x19a4c116u, 0x1e376c08u, 0x2748774cu, 0x34b0bcb5u, 0x391c0cb3u, 0x4ed8aa4au, 0x5b9cca4fu, 0x682e6ff3u,
    0x748f82eeu, 0x78a5636fu, 0x84c87814u, 0x8cc70208u, 0x90befffau, 0xa4506cebu, 0xbef9a3f7u, 0xc67178f2u};

static uint32_t rotr(uint32_t x, int n) { return (x >> n) | (x << (32 - n)); }

static void compress(uint32_t state[8], const uint8_t block[64])
{
    uint32_t w[64];
    uint32_t a, b, c, d, e, f, g, h;
    int i;
    for (i = 0; i < 16; ++i) {
        w[i] = (uint32_t)block[4 * i] << 24 | (uint32_t)block[4 * i + 1] << 16 | (uint32_t)block[4 * i + 2] << 8 |
               (uint32_t)block[4 * i + 3];
    }
    for (i = 16; i < 64; ++i) {
        uint32_t s0 = rotr(w[i - 15], 7) ^ rotr(w[i - 15], 18) ^ (w[i - 15] >> 3);
        uint32_t s1 = rotr(w[i - 2], 17) ^ rotr(w[i - 2], 19) ^ (w[i - 2] >> 10);
        w[i] = w[i - 16] + s0 + w[i - 7] + s1;
    }
    a = state[0]; b = state[1]; c = state[2]; d = state[3];
    e = state[4]; f = state[5]; g = state[6]; h = state[7];
    for (i = 0; i < 64; ++i) {
        uint32_t t1 = h + (rotr(e, 6) ^ rotr(e, 11) ^ rotr(e, 25)) + ((e & f) ^ (~e & g)) + K256[i] + w[i];
        uint32_t t2 = (rotr(a, 2) ^ rotr(a, 13) ^ rotr(a, 22)) + ((a & b) ^ (a & c) ^ (b & c));
        h = g; g = f; f = e; e = d + t1;
        d = c; c = b; b = a; a = t1 + t2;
    }
    state[0] += a; state[1] += b; state[2] += c; state[3] += d;
    state[4] += e; state[5] += f; state[6] += g; state[7] += h;
}

void hm_sha256_init(hm_sha256 *h)
{
    static const uint32_t iv[8] = {0x6a09e667u, 0xbb67ae85u, 0x3c6ef372u, 0xa54ff53au,
                                   0x510e527fu, 0x9b05688cu, 0x1f83d9abu, 0x5be0cd19u};
    memcpy(h->state, iv, sizeof iv);
    h->length = 0;
    h->used = 0;
}

void hm_sha256_update(hm_sha256 *h, const uint8_t *data, size_t n)
{
    size_t i;
    for (i = 0; i < n; ++i) {
        h->block[h->used++] = data[i];
        if (h->used == 64) {
            compress(h->state, h->block);
            h->used = 0;
        }
    }
    h->length += (uint64_t)n;
}

void hm_sha256_final(hm_sha256 *h, uint8_t digest[32])
{
    uint64_t bits = h->length * 8u;
    uint8_t pad = 0x80;
    uint8_t zero = 0;
    uint8_t length[8];
    int i;
    hm_sha256_update(h, &pad, 1);
    while (h->used != 56) {
        hm_sha256_update(h, &zero, 1);
    }
    for (i = 0; i < 8; ++i) {
        length[i] = (uint8_t)(bits >> (56 - 8 * i));
    }
    hm_sha256_update(h, length, 8);
    for (i = 0; i < 8; ++i) {
        digest[4 * i] = (uint8_t)(h->state[i] >> 24);
        digest[4 * i + 1] = (uint8_t)(h->state[i] >> 16);
        digest[4 * i + 2] = (uint8_t)(h->state[i] >> 8);
        digest[4 * i + 3] = (uint8_t)h->state[i];
    }
}

void hm_hmac_sha256(const uint8_t *key, size_t key_n, const uint8_t *msg, size_t msg_n, uint8_t tag[32])
{
    uint8_t block[64];
    uint8_t inner[32];
    hm_sha256 h;
    size_t i;
    memset(block, 0, sizeof block);
    if (key_n > 64) {
        hm_sha256_init(&h);
        hm_sha256_update(&h, key, key_n);
        hm_sha256_final(&h, block);
    } else if (key_n > 0) {
        memcpy(block, key, key_n);
    }
    for (i = 0; i < 64; ++i) {
        block[i] ^= 0x36;
    }
    hm_sha256_init(&h);
    hm_sha256_update(&h, block, 64);
    hm_sha256_update(&h, msg, msg_n);
    hm_sha256_final(&h, inner);
    for (i = 0; i < 64; ++i) {
        block[i] ^= 0x36 ^ 0x5c;
    }
    hm_sha256_init(&h);
    hm_sha256_update(&h, block, 64);
    hm_sha256_update(&h, inner, 32);
    hm_sha256_final(&h, tag);
}

void hm_hkdf_sha256(const uint8_t *ikm, size_t ikm_n, const uint8_t *salt, size_t salt_n,
                    const uint8_t *info, size_t info_n, uint8_t *okm, size_t okm_n)
{
    uint8_t prk[32];
    uint8_t t[32] = {0};
    uint8_t message[32 + 256 + 1];
    size_t done = 0;
    size_t t_n = 0;
    uint8_t counter = 1;
    if (info_n > 256) {
        info_n = 256;
    }
    hm_hmac_sha256(salt, salt_n, ikm, ikm_n, prk);
    while (done < okm_n) {
        size_t m = 0;
        size_t take;
        memcpy(message, t, t_n);
        m += t_n;
        memcpy(message + m, info, info_n);
        m += info_n;
        message[m++] = counter++;
        hm_hmac_sha256(prk, 32, message, m, t);
        t_n = 32;
        take = okm_n - done < 32 ? okm_n - done : 32;
        memcpy(okm + done, t, take);
        done += take;
    }
}

uint32_t hm_crc32(const uint8_t *data, size_t n)
{
    uint32_t crc = 0xFFFFFFFFu;
    size_t i;
    int bit;
    for (i = 0; i < n; ++i) {
        crc ^= data[i];
        for (bit = 0; bit < 8; ++bit) {
            crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
        }
    }
    return crc ^ 0xFFFFFFFFu;
}

int hm_equal(const uint8_t *a, const uint8_t *b, size_t n)
{
    uint8_t diff = 0;
    size_t i;
    for (i = 0; i < n; ++i) {
        diff |= (uint8_t)(a[i] ^ b[i]);
    }
    return diff == 0;
}

void hm_derive_session(hm_keys *k, const uint8_t controller_nonce[16], const uint8_t device_nonce[16])
{
    static const char info[] = "headmotion protocol 2 session";
    uint8_t salt[32];
    uint8_t okm[40];
    uint64_t id = 0;
    int i;
    memcpy(salt, controller_nonce, 16);
    memcpy(salt + 16, device_nonce, 16);
    hm_hkdf_sha256(k->key, k->key_n, salt, 32, (const uint8_t *)info, sizeof info - 1, okm, 40);
    memcpy(k->session_key, okm, 32);
    for (i = 7; i >= 0; --i) {
        id = id << 8 | okm[32 + i];
    }
    id &= 0x7FFFFFFFFFFFFFFFull;
    k->session = id != 0 ? id : 1;
}

static void put16(uint8_t *p, uint16_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); }
static void put32(uint8_t *p, uint32_t v)
{
    int i;
    for (i = 0; i < 4; ++i) {
        p[i] = (uint8_t)(v >> (8 * i));
    }
}
static void put64(uint8_t *p, uint64_t v)
{
    int i;
    for (i = 0; i < 8; ++i) {
        p[i] = (uint8_t)(v >> (8 * i));
    }
}
static void put_double(uint8_t *p, double v)
{
    uint64_t bits;
    memcpy(&bits, &v, 8);
    put64(p, bits);
}
static uint32_t get32(const uint8_t *p)
{
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}
static uint64_t get64(const uint8_t *p) { return (uint64_t)get32(p) | (uint64_t)get32(p + 4) << 32; }
static double get_double(const uint8_t *p)
{
    uint64_t bits = get64(p);
    double v;
    memcpy(&v, &bits, 8);
    return v;
}

static void header(uint8_t *out, uint8_t type, uint32_t seq, uint64_t time_ns, uint64_t session)
{
    put16(out, 0x4D48); /* "HM" */
    out[2] = HM_WIRE_VERSION;
    out[3] = type;
    put32(out + 4, seq);
    put64(out + 8, time_ns);
    put64(out + 16, session);
}

static size_t seal(uint8_t *out, size_t body_n, const uint8_t *key, size_t key_n)
{
    put32(out + body_n, hm_crc32(out, body_n));
    if (key_n == 0) {
        return body_n + 4;
    }
    hm_hmac_sha256(key, key_n, out, body_n + 4, out + body_n + 4);
    return body_n + 4 + HM_TAG_BYTES;
}

size_t hm_build_hello(uint8_t *out, const hm_keys *k, uint32_t seq, uint64_t period_ns,
                      const uint8_t nonce[16], uint32_t flags)
{
    header(out, HM_TYPE_HELLO, seq, 0, 0);
    put64(out + 24, period_ns);
    memcpy(out + 32, nonce, 16);
    put32(out + 48, flags);
    put32(out + 52, 0);
    return seal(out, HM_HEADER_BYTES + HM_HELLO_PAYLOAD, k->key, k->key_n);
}

size_t hm_build_command(uint8_t *out, const hm_keys *k, uint32_t seq, uint64_t time_ns, double stage_v,
                        double cutter_target_mm, uint32_t flags)
{
    header(out, HM_TYPE_COMMAND, seq, time_ns, k->session);
    put_double(out + 24, stage_v);
    put_double(out + 32, cutter_target_mm);
    put32(out + 40, flags);
    put32(out + 44, 0);
    return seal(out, HM_HEADER_BYTES + HM_COMMAND_PAYLOAD, k->session_key, k->key_n ? 32 : 0);
}

static size_t expected_length(uint8_t type, const hm_keys *k)
{
    size_t payload = type == HM_TYPE_COMMAND ? HM_COMMAND_PAYLOAD : 32;
    return HM_HEADER_BYTES + payload + 4 + (k->key_n ? HM_TAG_BYTES : 0);
}

int hm_peek_hello_nonce(const uint8_t *in, size_t n, const hm_keys *k, uint8_t nonce[16])
{
    if (n != expected_length(HM_TYPE_HELLO, k) || in[0] != 'H' || in[1] != 'M' || in[2] != HM_WIRE_VERSION ||
        in[3] != HM_TYPE_HELLO) {
        return 0;
    }
    memcpy(nonce, in + 32, 16);
    return 1;
}

enum hm_verdict hm_parse(const uint8_t *in, size_t n, const hm_keys *k, int expect_hello, hm_packet *p)
{
    size_t body_n;
    uint8_t tag[32];
    if (n < HM_HEADER_BYTES + 4 || in[0] != 'H' || in[1] != 'M' || in[2] != HM_WIRE_VERSION || in[3] < 1 ||
        in[3] > 3 || n != expected_length(in[3], k)) {
        return HM_MALFORMED;
    }
    p->type = in[3];
    p->seq = get32(in + 4);
    p->time_ns = get64(in + 8);
    p->session = get64(in + 16);
    if (p->type != HM_TYPE_COMMAND && p->session != k->session && !(p->type == HM_TYPE_HELLO && p->session == 0)) {
        return HM_REPLAYED;
    }
    body_n = n - (k->key_n ? HM_TAG_BYTES : 0);
    if (k->key_n) {
        /* a HELLO with session 0 (a refusal) is tagged with the key file's bytes */
        if (p->type == HM_TYPE_HELLO && p->session == 0) {
            hm_hmac_sha256(k->key, k->key_n, in, body_n, tag);
        } else {
            hm_hmac_sha256(k->session_key, 32, in, body_n, tag);
        }
        if (!hm_equal(tag, in + body_n, 32)) {
            return HM_BAD_KEY;
        }
    }
    if (hm_crc32(in, body_n - 4) != get32(in + body_n - 4)) {
        return HM_BAD_CHECKSUM;
    }
    if (p->type == HM_TYPE_HELLO) {
        p->period_ns = get64(in + 24);
        memcpy(p->nonce, in + 32, 16);
        p->flags = get32(in + 48);
        p->reserved = get32(in + 52);
        if (p->reserved != 0 || (p->flags & ~HM_HELLO_LOCKSTEP) != 0) {
            return HM_MALFORMED;
        }
        return expect_hello ? HM_ACCEPT : HM_MALFORMED;
    }
    if (p->type == HM_TYPE_SAMPLE) {
        p->position_mm = get_double(in + 24);
        p->force_n = get_double(in + 32);
        p->cutter_mm = get_double(in + 40);
        p->answers = get32(in + 48);
        p->flags = get32(in + 52);
        if ((p->flags & ~HM_SAMPLE_FLAGS) != 0 || !isfinite(p->cutter_mm) ||
            ((p->flags & HM_SAMPLE_POSITION_VALID) && !isfinite(p->position_mm)) ||
            ((p->flags & HM_SAMPLE_FORCE_VALID) && !isfinite(p->force_n))) {
            return HM_MALFORMED;
        }
        return expect_hello ? HM_MALFORMED : HM_ACCEPT;
    }
    return HM_MALFORMED; /* a COMMAND to a controller */
}
