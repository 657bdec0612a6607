/* seagr_gate.h: the proxemic gate's explicit table of allowed state transitions (states = enum seagr_gate_state). */
#ifndef SEAGR_GATE_H
#define SEAGR_GATE_H

#include <stdbool.h>         /* bool */
#include <stdint.h>          /* uint8_t */
#include "seagr_protocol.h"  /* enum seagr_gate_state */

#ifdef __cplusplus
extern "C" {
#endif

/* True when the gate may go from state `from` to state `to` (from == to is not a transition). */
bool seagr_gate_allowed(uint8_t from, uint8_t to);

/* Move *state to `to` when the table allows it; returns false (and leaves it) otherwise. */
SEAGR_MUST_CHECK bool seagr_gate_go(uint8_t *state, uint8_t to);

#ifdef __cplusplus
}
#endif

#endif /* SEAGR_GATE_H */
