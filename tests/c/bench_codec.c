/* bench_codec.c: encode and decode time per frame of the C link codec on this PC (make bench). */
#define _POSIX_C_SOURCE 199309L /* clock_gettime */
#include <stdio.h>        /* printf */
#include <time.h>         /* clock_gettime */
#include "seagr_frame.h"  /* the codec under test */

/* Monotonic seconds. */
static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

int main(void)
{
    enum { ROUNDS = 200000 };
    static const uint8_t greet[SEAGR_MSG_GREET_LEN] = {1, 0, 0x00, 0x80, 0xCD, 0x6C, 1};
    static uint8_t status[SEAGR_MSG_STATUS_LEN];
    const struct { const char *name; const uint8_t *p; uint8_t len; } cases[] = {
        {"GREET", greet, sizeof greet}, {"STATUS", status, sizeof status}};
    for (unsigned c = 0; c < 2; c++) {
        uint8_t wire[SEAGR_MAX_WIRE_BYTES];
        volatile unsigned sink = 0;
        double t0 = now_s();
        for (unsigned i = 0; i < ROUNDS; i++) {
            sink += seagr_frame_encode(0x10, (uint8_t)i, cases[c].p, cases[c].len, wire);
        }
        double t1 = now_s();
        uint8_t n = seagr_frame_encode(0x10, 1, cases[c].p, cases[c].len, wire);
        seagr_rx_t rx;
        seagr_frame_t f;
        seagr_rx_init(&rx);
        for (unsigned i = 0; i < ROUNDS; i++) {
            for (uint8_t k = 0; k < n; k++) sink += (unsigned)seagr_rx_feed(&rx, wire[k], &f);
        }
        double t2 = now_s();
        printf("C codec (native, -O2): %-6s %2u B wire: encode %.0f ns/frame, decode %.0f ns/frame\n",
               cases[c].name, n, (t1 - t0) / ROUNDS * 1e9, (t2 - t1) / ROUNDS * 1e9);
    }
    return 0;
}
