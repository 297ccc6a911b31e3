/* An embedded peer's view of a capture: mavgen's C headers for the cosim_ncs dialect parse every frame of a
 * .tlog (each frame after its 8-byte big-endian time in µs, channel/capture.py), verify MAVLink 2 signatures
 * with the run's key, reassemble each period's fragments and decode the sparse packet into θ̂[k] — following
 * the bit layout written down in channel/codec.py's docstring, and nothing else of the project's.
 *
 *   decode_frames LOG.tlog [KEY_HEX]
 *
 * Prints one line per frame and one per decoded packet (tests/channel/test_c_decoder.py compares them with
 * the project's own parse and decode):
 *   FRAME <us> SPARSE_CONTROL signed=<0|1> k=.. n_coeffs=.. basis=.. index_coding=.. value_coding=..
 *         value_bits=.. n_support=.. scale=.. data_bits=.. frag=<i>/<count> horizon=1
 *   FRAME <us> PLANT_STATE signed=<0|1> k=.. n_states=.. plan_first=.. x=<v>,<v>,...
 *   BAD <us> <crc|signature|incomplete>
 *   THETA k=.. <j>=<re>[:<im>] ...       (real basis: θ_j; complex: θ_m for m = 0..M)
 *   UNDECODED k=.. <why>
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cosim_ncs/mavlink.h"

#define MAX_DATA (255 * 235)
#define MAX_INDEX 65536

typedef struct {                 /* one period's packet being reassembled */
    uint32_t k;
    int active, count, seen, horizon;
    uint8_t got[256];
    mavlink_sparse_control_t head;
    uint8_t data[MAX_DATA];
} packet_t;

/* the MSB-first bit reader of the payload */
typedef struct { const uint8_t *buf; uint32_t pos, end; } bits_t;

static int read_bits(bits_t *b, unsigned width, uint64_t *out) {
    uint64_t v = 0;
    if (width > 64 || b->pos + width > b->end) return 0;
    for (unsigned i = 0; i < width; i++, b->pos++)
        v = (v << 1) | ((b->buf[b->pos >> 3] >> (7 - (b->pos & 7))) & 1u);
    *out = v;
    return 1;
}

static unsigned bit_length(uint64_t v) { unsigned n = 0; while (v) { n++; v >>= 1; } return n; }

typedef unsigned __int128 u128;

static u128 binom(unsigned n, unsigned k) {          /* C(n, k), exact while it fits 128 bits */
    u128 r = 1;
    if (k > n) return 0;
    if (k > n - k) k = n - k;
    for (unsigned i = 1; i <= k; i++) r = r * (n - k + i) / i;
    return r;
}

static unsigned bit_length128(u128 v) { unsigned n = 0; while (v) { n++; v >>= 1; } return n; }

static double half_to_double(uint16_t h) {            /* IEEE 754 binary16 */
    int sign = h >> 15, exp = (h >> 10) & 0x1f, frac = h & 0x3ff;
    double v;
    if (exp == 0) v = frac * (1.0 / (1 << 24));
    else if (exp == 31) v = frac ? NAN : INFINITY;
    else v = (1.0 + frac / 1024.0) * ((exp >= 15) ? (double)(1u << (exp - 15)) : 1.0 / (1u << (15 - exp)));
    return sign ? -v : v;
}

static void decode_packet(const packet_t *p) {
    const mavlink_sparse_control_t *h = &p->head;
    int real = h->basis == 0;
    unsigned n = real ? h->n_coeffs : h->n_coeffs / 2 + 1, s = h->n_support, b = h->value_bits;
    static unsigned idx[MAX_INDEX];
    bits_t br = { p->data, 0, h->data_bits };
    uint64_t v;
    if (p->horizon != 1) { printf("UNDECODED k=%u plans are printed as headers only\n", p->k); return; }
    if (n > MAX_INDEX || s > n) { printf("UNDECODED k=%u n_support %u > n %u\n", p->k, s, n); return; }
    if (h->index_coding == 0) {                       /* fixed: s increasing indices of bit_length(n-1) bits */
        unsigned w = bit_length(n - 1);
        for (unsigned i = 0; i < s; i++) {
            if (!read_bits(&br, w, &v)) { printf("UNDECODED k=%u fixed indices overrun\n", p->k); return; }
            idx[i] = (unsigned)v;
        }
    } else if (h->index_coding == 1) {                /* bitmap: bit j set iff j in the support, j = 0 first */
        unsigned c = 0;
        for (unsigned j = 0; j < n; j++) {
            if (!read_bits(&br, 1, &v)) { printf("UNDECODED k=%u bitmap overrun\n", p->k); return; }
            if (v) idx[c++] = j;
        }
        if (c != s) { printf("UNDECODED k=%u bitmap has %u bits set, n_support %u\n", p->k, c, s); return; }
    } else {                                          /* enumerative: rank = sum_i C(c_i, i), c_1 < ... < c_s */
        u128 total = binom(n, s), rank = 0;
        unsigned w = bit_length128(total - 1);
        if (n > 125 || w > 127) { printf("UNDECODED k=%u enumerative rank wider than 127 bits\n", p->k); return; }
        for (unsigned i = 0; i < w; i++) {
            if (!read_bits(&br, 1, &v)) { printf("UNDECODED k=%u enumerative overrun\n", p->k); return; }
            rank = (rank << 1) | v;
        }
        unsigned c = n;
        for (unsigned i = s; i >= 1; i--) {           /* greedy: the largest c below the last with C(c, i) <= rank */
            do { c--; } while (binom(c, i) > rank);
            idx[i - 1] = c;
            rank -= binom(c, i);
        }
    }
    printf("THETA k=%u", p->k);
    unsigned levels = (1u << (b - 1)) - 1;
    for (unsigned i = 0; i < s; i++) {
        int values = real || idx[i] == 0 ? 1 : 2;     /* complex m > 0: Re then Im */
        double out[2] = {0, 0};
        for (int q = 0; q < values; q++) {
            if (!read_bits(&br, b, &v)) { printf(" overrun\n"); return; }
            if (h->value_coding == 0) { uint32_t u = (uint32_t)v; float f; memcpy(&f, &u, 4); out[q] = f; }
            else if (h->value_coding == 1) out[q] = half_to_double((uint16_t)v);
            else out[q] = ((double)(int64_t)(v) - levels) * ((double)h->scale / levels);
        }
        if (values == 1 && real) printf(" %u=%.17g", idx[i], out[0]);
        else printf(" %u=%.17g:%.17g", idx[i], out[0], out[1]);
    }
    printf("\n");
}

static int hexval(char c) { return c <= '9' ? c - '0' : (c | 32) - 'a' + 10; }

int main(int argc, char **argv) {
    FILE *f;
    static packet_t pk;
    static mavlink_signing_t signing;
    static mavlink_signing_streams_t streams;
    uint8_t stamp[8];
    if (argc < 2 || !(f = fopen(argv[1], "rb"))) { fprintf(stderr, "usage: decode_frames LOG.tlog [KEY_HEX]\n"); return 2; }
    mavlink_status_t *status = mavlink_get_channel_status(MAVLINK_COMM_0);
    if (argc > 2) {
        if (strlen(argv[2]) != 64) { fprintf(stderr, "KEY_HEX: 64 hex digits\n"); return 2; }
        for (int i = 0; i < 32; i++) signing.secret_key[i] = (uint8_t)(hexval(argv[2][2 * i]) << 4 | hexval(argv[2][2 * i + 1]));
        signing.timestamp = 0;                        /* the run's signing clock starts at 1 */
        status->signing = &signing;
        status->signing_streams = &streams;
    }
    while (fread(stamp, 1, 8, f) == 8) {
        uint64_t us = 0;
        for (int i = 0; i < 8; i++) us = us << 8 | stamp[i];
        uint8_t head[10];
        if (fread(head, 1, 10, f) != 10 || head[0] != MAVLINK_STX) { printf("BAD %llu incomplete\n", (unsigned long long)us); break; }
        size_t rest = head[1] + 2 + ((head[2] & MAVLINK_IFLAG_SIGNED) ? MAVLINK_SIGNATURE_BLOCK_LEN : 0);
        uint8_t frame[10 + 255 + 2 + 13];
        memcpy(frame, head, 10);
        if (fread(frame + 10, 1, rest, f) != rest) { printf("BAD %llu incomplete\n", (unsigned long long)us); break; }
        mavlink_message_t msg;
        uint8_t result = MAVLINK_FRAMING_INCOMPLETE;
        for (size_t i = 0; i < 10 + rest; i++) result = mavlink_frame_char(MAVLINK_COMM_0, frame[i], &msg, status);
        if (result != MAVLINK_FRAMING_OK) {
            printf("BAD %llu %s\n", (unsigned long long)us, result == MAVLINK_FRAMING_BAD_CRC ? "crc" :
                   result == MAVLINK_FRAMING_BAD_SIGNATURE ? "signature" : "incomplete");
            continue;
        }
        int sig = (msg.incompat_flags & MAVLINK_IFLAG_SIGNED) && argc > 2;
        if (msg.msgid == MAVLINK_MSG_ID_PLANT_STATE) {
            mavlink_plant_state_t ps;
            mavlink_msg_plant_state_decode(&msg, &ps);
            printf("FRAME %llu PLANT_STATE signed=%d k=%u n_states=%u plan_first=%u x=", (unsigned long long)us, sig,
                   ps.k, ps.n_states, ps.plan_first);
            for (unsigned i = 0; i < ps.n_states && i < 16; i++) printf(i ? ",%.17g" : "%.17g", ps.x[i]);
            printf("\n");
            continue;
        }
        mavlink_sparse_control_t sc;
        int horizon = 1;
        const uint8_t *chunk;
        size_t chunk_bytes;
        mavlink_sparse_plan_t sp;
        if (msg.msgid == MAVLINK_MSG_ID_SPARSE_CONTROL) {
            mavlink_msg_sparse_control_decode(&msg, &sc);
            chunk = sc.data, chunk_bytes = sizeof sc.data;
        } else if (msg.msgid == MAVLINK_MSG_ID_SPARSE_PLAN) {
            mavlink_msg_sparse_plan_decode(&msg, &sp);
            sc.k = sp.k, sc.scale = sp.scale, sc.n_coeffs = sp.n_coeffs, sc.n_support = sp.n_support;
            sc.data_bits = sp.data_bits, sc.basis = sp.basis, sc.index_coding = sp.index_coding;
            sc.value_coding = sp.value_coding, sc.value_bits = sp.value_bits, sc.frag_index = sp.frag_index;
            sc.frag_count = sp.frag_count, horizon = sp.horizon;
            chunk = sp.data, chunk_bytes = sizeof sp.data;
        } else {
            printf("FRAME %llu msgid=%u\n", (unsigned long long)us, msg.msgid);
            continue;
        }
        printf("FRAME %llu %s signed=%d k=%u n_coeffs=%u basis=%u index_coding=%u value_coding=%u value_bits=%u "
               "n_support=%u scale=%.9g data_bits=%u frag=%u/%u horizon=%d\n", (unsigned long long)us,
               horizon == 1 && msg.msgid == MAVLINK_MSG_ID_SPARSE_CONTROL ? "SPARSE_CONTROL" : "SPARSE_PLAN", sig,
               sc.k, sc.n_coeffs, sc.basis, sc.index_coding, sc.value_coding, sc.value_bits, sc.n_support,
               (double)sc.scale, sc.data_bits, sc.frag_index, sc.frag_count, horizon);
        if (!pk.active || pk.k != sc.k) {             /* a new period's packet: the older one is dropped */
            memset(&pk, 0, sizeof pk);
            pk.active = 1, pk.k = sc.k, pk.count = sc.frag_count, pk.horizon = horizon, pk.head = sc;
        }
        if (sc.frag_count == pk.count && sc.frag_index < pk.count && !pk.got[sc.frag_index]
            && (size_t)(sc.frag_index + 1) * chunk_bytes <= MAX_DATA) {
            memcpy(pk.data + sc.frag_index * chunk_bytes, chunk, chunk_bytes);
            pk.got[sc.frag_index] = 1;
            if (++pk.seen == pk.count) { decode_packet(&pk); pk.active = 0; }
        }
    }
    fclose(f);
    return 0;
}
