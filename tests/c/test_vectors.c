/* test_vectors.c: the C codec against protocol/vectors/frames.txt, the CRC check value and round trips. */
#include <stdio.h>        /* fopen, fgets, printf */
#include <stdlib.h>       /* strtoul */
#include <string.h>       /* strchr, strcmp, memcmp */
#include "seagr_frame.h"  /* the codec under test */

#define LINE_MAX_CHARS 4096
#define STREAM_MAX 1024

static int failures;

/* Report a failed check with the vector's name. */
static void fail(const char *name, const char *what, const char *got, const char *want)
{
    failures++;
    printf("FAIL %s: %s\n  got:  %s\n  want: %s\n", name, what, got, want);
}

/* Parse hex text into bytes; returns the count or -1. */
static int parse_hex(const char *hex, size_t chars, uint8_t *out, int cap)
{
    if (chars % 2u) return -1;
    int n = 0;
    for (size_t i = 0; i < chars; i += 2, n++) {
        char pair[3] = {hex[i], hex[i + 1], 0};
        if (n >= cap) return -1;
        out[n] = (uint8_t)strtoul(pair, NULL, 16);
    }
    return n;
}

static const char *const ERR_NAMES[] = {"", "", "OVERSIZE", "COBS", "SHORT", "CRC"};

/* Decode a stream and render the results like the vector file's third column. */
static void decode_stream(const char *name, const uint8_t *wire, int n, char *text, size_t cap, int check_roundtrip)
{
    seagr_rx_t rx;
    seagr_frame_t f;
    size_t o = 0;
    text[0] = 0;
    seagr_rx_init(&rx);
    for (int i = 0; i < n; i++) {
        seagr_rx_result_t r = seagr_rx_feed(&rx, wire[i], &f);
        if (r == SEAGR_RX_NONE) continue;
        if (o) o += (size_t)snprintf(text + o, cap - o, " ");
        if (r != SEAGR_RX_FRAME) {
            o += (size_t)snprintf(text + o, cap - o, "E:%s", ERR_NAMES[r]);
            continue;
        }
        o += (size_t)snprintf(text + o, cap - o, "F:%02x:%02x:", f.msg_id, f.seq);
        for (uint8_t k = 0; k < f.len; k++) o += (size_t)snprintf(text + o, cap - o, "%02x", f.payload[k]);
        if (!f.len) o += (size_t)snprintf(text + o, cap - o, "-");
        uint8_t again[SEAGR_MAX_WIRE_BYTES];
        uint8_t m = seagr_frame_encode(f.msg_id, f.seq, f.payload, f.len, again);
        if (check_roundtrip && (m != n || memcmp(again, wire, (size_t)n) != 0)) {
            fail(name, "re-encoding the decoded frame differs from the vector's wire bytes", "", "");
        }
    }
    if (!o) snprintf(text, cap, "-");
}

int main(int argc, char **argv)
{
    if (argc != 2) {
        fprintf(stderr, "usage: %s protocol/vectors/frames.txt\n", argv[0]);
        return 2;
    }
    const uint8_t check[] = "123456789";
    if (seagr_crc16(SEAGR_CRC_INIT, check, 9) != SEAGR_CRC_CHECK) {
        fail("crc", "CRC-16/CCITT-FALSE check value", "", "0x29B1");
    }
    uint8_t payload[SEAGR_MAX_PAYLOAD_BYTES + 1] = {0}, out[SEAGR_MAX_WIRE_BYTES];
    if (seagr_frame_encode(1, 1, payload, SEAGR_MAX_PAYLOAD_BYTES + 1, out) != 0) {
        fail("encode_oversize", "an oversize payload must not encode", "", "0");
    }
    FILE *fp = fopen(argv[1], "r");
    if (!fp) {
        perror(argv[1]);
        return 2;
    }
    static char line[LINE_MAX_CHARS], got[LINE_MAX_CHARS];
    static uint8_t wire[STREAM_MAX];
    int vectors = 0;
    while (fgets(line, sizeof line, fp)) {
        if (line[0] == '#' || line[0] == '\n') continue;
        line[strcspn(line, "\n")] = 0;
        char *bar1 = strchr(line, '|');
        char *bar2 = bar1 ? strchr(bar1 + 1, '|') : NULL;
        if (!bar2) {
            fail(line, "malformed vector line", "", "name|hex|expect");
            continue;
        }
        *bar1 = *bar2 = 0;
        int n = parse_hex(bar1 + 1, (size_t)(bar2 - bar1 - 1), wire, STREAM_MAX);
        if (n < 0) {
            fail(line, "bad hex", bar1 + 1, "");
            continue;
        }
        decode_stream(line, wire, n, got, sizeof got, strncmp(line, "msg_", 4) == 0);
        if (strcmp(got, bar2 + 1) != 0) fail(line, "decoded results", got, bar2 + 1);
        vectors++;
    }
    fclose(fp);
    printf("test_vectors: %d vectors, CRC check 0x%04X\n", vectors, SEAGR_CRC_CHECK);
    printf("%d passed, %d failed\n", vectors + 2 - failures, failures);
    return failures ? 1 : 0;
}
