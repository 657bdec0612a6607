/* seagr_estop.h: the D7 e-stop loop: its debounce, the latch it trips and its release, and the count of brief openings that did not trip (a loose wire), stepped once per tick. */
#ifndef SEAGR_ESTOP_H
#define SEAGR_ESTOP_H

#include <stdbool.h>         /* bool */
#include <stdint.h>          /* uint32_t ... */
#include "seagr_protocol.h"  /* SEAGR_ESTOP_WIRING_GLITCHES */

#ifdef __cplusplus
extern "C" {
#endif

/* What a step did (at most one per tick: a trip needs the loop open, a glitch or a release its closing). */
#define SEAGR_ESTOP_UNCHANGED 0u
#define SEAGR_ESTOP_TRIPPED 1u   /* the loop read open for estop_debounce_ms (integrated): latched */
#define SEAGR_ESTOP_RELEASED 2u  /* the loop read closed for estop_release_ms without a break: released */
#define SEAGR_ESTOP_WIRING 3u    /* estop_wiring_glitches openings that did not trip within estop_wiring_window_ms: wiring raised */

SEAGR_STATIC_ASSERT(SEAGR_ESTOP_WIRING_GLITCHES >= 2u, "a wiring fault takes at least two glitches (glitch_us has one fewer)");
#define SEAGR_ESTOP_GLITCH_TIMES (SEAGR_ESTOP_WIRING_GLITCHES - 1u)  /* the earlier glitches the latest is compared with */

/* The e-stop's state (the core reads latched, open and wiring; only seagr_estop.c writes them). */
typedef struct seagr_estop {
    uint8_t latched;     /* the loop opened and has not been closed for estop_release_ms */
    uint8_t open;        /* the loop reads open now (before debouncing) */
    uint8_t wiring;      /* glitches came estop_wiring_glitches within estop_wiring_window_ms; until estop_wiring_hold_ms without one */
    uint8_t glitches;    /* glitch times held in glitch_us (at most SEAGR_ESTOP_GLITCH_TIMES) */
    uint8_t glitch_head; /* the slot of glitch_us the next glitch goes to (the oldest when full) */
    uint32_t since_us;   /* when the loop's raw reading last changed */
    uint32_t open_us;    /* open time integrated: up while open, down at a quarter of the rate while closed */
    uint32_t last_glitch_us;                       /* the latest glitch (valid while glitches or wiring) */
    uint32_t glitch_us[SEAGR_ESTOP_GLITCH_TIMES];  /* the latest glitches before it, a ring */
} seagr_estop_t;

/* Unlatched, the loop taken as closed since now_us, no glitch seen. */
void seagr_estop_init(seagr_estop_t *e, uint32_t now_us);

/* One tick of delta_us ending at now_us: read the loop (enabled false reads it as closed), integrate
 * its open time, trip at estop_debounce_ms, release after estop_release_ms closed; an opening that
 * closes without tripping is a glitch, and estop_wiring_glitches of them within estop_wiring_window_ms
 * raise wiring (until estop_wiring_hold_ms pass without one). Returns SEAGR_ESTOP_TRIPPED,
 * SEAGR_ESTOP_RELEASED or SEAGR_ESTOP_WIRING when that happened this tick, else SEAGR_ESTOP_UNCHANGED. */
uint8_t seagr_estop_step(seagr_estop_t *e, bool enabled, uint32_t now_us, uint32_t delta_us);

#ifdef __cplusplus
}
#endif

#endif /* SEAGR_ESTOP_H */
