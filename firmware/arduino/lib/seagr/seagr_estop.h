/* seagr_estop.h: the D7 e-stop loop: its debounce, the latch it trips and its release, stepped once per tick. */
#ifndef SEAGR_ESTOP_H
#define SEAGR_ESTOP_H

#include <stdbool.h>  /* bool */
#include <stdint.h>   /* uint32_t ... */

#ifdef __cplusplus
extern "C" {
#endif

/* What a step did to the latch. */
#define SEAGR_ESTOP_UNCHANGED 0u
#define SEAGR_ESTOP_TRIPPED 1u   /* the loop read open for estop_debounce_ms (integrated): latched */
#define SEAGR_ESTOP_RELEASED 2u  /* the loop read closed for estop_release_ms without a break: released */

/* The e-stop's state (the core reads latched and open; only seagr_estop.c writes them). */
typedef struct seagr_estop {
    uint8_t latched;     /* the loop opened and has not been closed for estop_release_ms */
    uint8_t open;        /* the loop reads open now (before debouncing) */
    uint32_t since_us;   /* when the loop's raw reading last changed */
    uint32_t open_us;    /* open time integrated: up while open, down at a quarter of the rate while closed */
} seagr_estop_t;

/* Unlatched, the loop taken as closed since now_us. */
void seagr_estop_init(seagr_estop_t *e, uint32_t now_us);

/* One tick of delta_us ending at now_us: read the loop (enabled false reads it as closed), integrate
 * its open time, trip at estop_debounce_ms, release after estop_release_ms closed. Returns
 * SEAGR_ESTOP_TRIPPED or SEAGR_ESTOP_RELEASED when the latch changed this tick, else SEAGR_ESTOP_UNCHANGED. */
uint8_t seagr_estop_step(seagr_estop_t *e, bool enabled, uint32_t now_us, uint32_t delta_us);

#ifdef __cplusplus
}
#endif

#endif /* SEAGR_ESTOP_H */
