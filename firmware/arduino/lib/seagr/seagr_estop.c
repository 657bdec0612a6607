/* seagr_estop.c: debounce of the D7 e-stop loop and its latch; seagr_core.c reacts to a trip or a release. */
#include "seagr_estop.h"
#include "seagr_hal.h"       /* hal_estop_closed */
#include "seagr_protocol.h"  /* SEAGR_ESTOP_DEBOUNCE_MS, SEAGR_ESTOP_RELEASE_MS */
#include "seagr_util.h"      /* seagr_elapsed */

/* Unlatched, the loop taken as closed since now_us. */
void seagr_estop_init(seagr_estop_t *e, uint32_t now_us)
{
    *e = (seagr_estop_t){0};
    e->since_us = now_us;
}

/* Open time is integrated over the ticks (closed time pays it back at a quarter of the rate) and trips at
 * estop_debounce_ms, so a loop that chatters open and shut trips too; closed for estop_release_ms
 * without a break releases. */
uint8_t seagr_estop_step(seagr_estop_t *e, bool enabled, uint32_t now_us, uint32_t delta_us)
{
    bool open = enabled && !hal_estop_closed();
    if (open != (bool)e->open) {
        e->open = open;
        e->since_us = now_us;
    }
    if (open) {
        uint32_t sum = e->open_us + delta_us;
        e->open_us = sum < SEAGR_ESTOP_DEBOUNCE_MS * 1000ul ? sum : SEAGR_ESTOP_DEBOUNCE_MS * 1000ul;
    } else {
        uint32_t back = delta_us >> 2;
        e->open_us = e->open_us > back ? e->open_us - back : 0u;
    }
    if (!e->latched && open && e->open_us >= SEAGR_ESTOP_DEBOUNCE_MS * 1000ul) {
        e->open_us = 0;
        e->latched = 1;
        return SEAGR_ESTOP_TRIPPED;
    }
    if (e->latched && !open && seagr_elapsed(now_us, e->since_us) >= SEAGR_ESTOP_RELEASE_MS * 1000ul) {
        e->latched = 0;
        return SEAGR_ESTOP_RELEASED;
    }
    return SEAGR_ESTOP_UNCHANGED;
}
