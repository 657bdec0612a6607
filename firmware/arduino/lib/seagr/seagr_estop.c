/* seagr_estop.c: debounce of the D7 e-stop loop, its latch, and the glitch count that reports a loose wire; seagr_core.c reacts. */
#include "seagr_estop.h"
#include "seagr_hal.h"       /* hal_estop_closed */
#include "seagr_protocol.h"  /* SEAGR_ESTOP_* limits */
#include "seagr_util.h"      /* seagr_elapsed */

/* Unlatched, the loop taken as closed since now_us, no glitch seen. */
void seagr_estop_init(seagr_estop_t *e, uint32_t now_us)
{
    *e = (seagr_estop_t){0};
    e->since_us = now_us;
}

/* An opening ended without a trip at now_us: note it; true when it raises wiring (it was not raised). */
static bool glitch(seagr_estop_t *e, uint32_t now_us)
{
    bool burst = false;
    if (e->glitches == SEAGR_ESTOP_GLITCH_TIMES) {
        /* the oldest of the earlier ones: this glitch is the estop_wiring_glitches-th within the window */
        burst = seagr_elapsed(now_us, e->glitch_us[e->glitch_head]) < SEAGR_ESTOP_WIRING_WINDOW_MS * 1000ul;
    } else {
        e->glitches++;
    }
    e->glitch_us[e->glitch_head] = now_us;
    e->glitch_head = (uint8_t)(e->glitch_head + 1u == SEAGR_ESTOP_GLITCH_TIMES ? 0u : e->glitch_head + 1u);
    e->last_glitch_us = now_us;
    if (burst && !e->wiring) {
        e->wiring = 1;
        return true;
    }
    return false;
}

/* Open time is integrated over the ticks (closed time pays it back at a quarter of the rate) and trips at
 * estop_debounce_ms, so a loop that chatters open and shut trips too; closed for estop_release_ms
 * without a break releases. Every opening that closes again unlatched is a glitch (it lasted less than
 * estop_debounce_ms, or it would have tripped); glitches forget after estop_wiring_hold_ms without one. */
uint8_t seagr_estop_step(seagr_estop_t *e, bool enabled, uint32_t now_us, uint32_t delta_us)
{
    bool open = enabled && !hal_estop_closed();
    bool closed_now = false;
    if (open != (bool)e->open) {
        closed_now = !open;
        e->open = open;
        e->since_us = now_us;
    }
    if ((e->glitches || e->wiring) && seagr_elapsed(now_us, e->last_glitch_us) >= SEAGR_ESTOP_WIRING_HOLD_MS * 1000ul) {
        e->glitches = 0;
        e->glitch_head = 0;
        e->wiring = 0;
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
    if (!e->latched && closed_now && glitch(e, now_us)) {
        return SEAGR_ESTOP_WIRING;
    }
    if (e->latched && !open && seagr_elapsed(now_us, e->since_us) >= SEAGR_ESTOP_RELEASE_MS * 1000ul) {
        e->latched = 0;
        return SEAGR_ESTOP_RELEASED;
    }
    return SEAGR_ESTOP_UNCHANGED;
}
