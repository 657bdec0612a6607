/* seagr_gate.c: the one table of allowed proxemic gate transitions; seagr_core.c moves the gate only through it. */
#include "seagr_gate.h"
#include "seagr_util.h"  /* SEAGR_ROM, seagr_rom_copy */

#define B(s) (uint8_t)(1u << SEAGR_GATE_STATE_##s)

/* For each state, the states it may go to (one bit per enum seagr_gate_state). */
static const uint8_t ALLOWED[SEAGR_GATE_STATE_MAX + 1u] SEAGR_ROM = {
    /* idle: someone steps into the zone, too close, sonar fault, STOP */
    [SEAGR_GATE_STATE_IDLE] = B(ENTERING) | B(TOO_CLOSE) | B(FAULT) | B(STOPPED),
    /* entering: left before the dwell, dwell satisfied, too close, fault, STOP */
    [SEAGR_GATE_STATE_ENTERING] = B(IDLE) | B(ENGAGED) | B(TOO_CLOSE) | B(FAULT) | B(STOPPED),
    /* engaged: left, GREET or fallback starts a gesture, too close, fault, STOP */
    [SEAGR_GATE_STATE_ENGAGED] = B(IDLE) | B(GREETING) | B(TOO_CLOSE) | B(FAULT) | B(STOPPED),
    /* greeting: gesture done, aborted by too close, fault or STOP */
    [SEAGR_GATE_STATE_GREETING] = B(DONE) | B(TOO_CLOSE) | B(FAULT) | B(STOPPED),
    /* done: the visitor left, the visit's one follow-up GREET (within followup_ms of the first greeting's
     * gesture_done, the visitor still there: seagr_core.c), too close, fault, STOP */
    [SEAGR_GATE_STATE_DONE] = B(IDLE) | B(GREETING) | B(TOO_CLOSE) | B(FAULT) | B(STOPPED),
    /* too close: clear again (greeted this visit -> done), latched by STOP meanwhile, fault */
    [SEAGR_GATE_STATE_TOO_CLOSE] = B(IDLE) | B(DONE) | B(STOPPED) | B(FAULT),
    /* fault: the sonar recovered (greeted this visit -> done), too close, STOP */
    [SEAGR_GATE_STATE_FAULT] = B(IDLE) | B(DONE) | B(TOO_CLOSE) | B(STOPPED),
    /* stopped: RESUME or the auto resume after an e-stop (greeted this visit -> done); nothing overrides it */
    [SEAGR_GATE_STATE_STOPPED] = B(IDLE) | B(DONE),
};

/* True when the gate may go from state `from` to state `to`. */
bool seagr_gate_allowed(uint8_t from, uint8_t to)
{
    if (from > SEAGR_GATE_STATE_MAX || to > SEAGR_GATE_STATE_MAX || from == to) {
        return false;
    }
    uint8_t mask = 0;
    seagr_rom_copy(&mask, &ALLOWED[from], 1u);
    return ((unsigned)mask >> to) & 1u;
}

/* Move *state to `to` when the table allows it; returns false (and leaves it) otherwise. */
bool seagr_gate_go(uint8_t *state, uint8_t to)
{
    if (!seagr_gate_allowed(*state, to)) {
        return false;
    }
    *state = to;
    return true;
}
