/* seagr_core.h: the portable firmware core's entry points, called by the board's loop() or the simulator. */
#ifndef SEAGR_CORE_H
#define SEAGR_CORE_H

#include <stdint.h>  /* uint32_t */

#ifdef __cplusplus
extern "C" {
#endif

/* Firmware version reported in HELLO (major << 8 | minor). */
#define SEAGR_FW_VERSION 0x0102u

/* Reset every piece of state, load the configuration from EEPROM (defaults when blank or
 * corrupt), put the servos at rest and send HELLO. now_us is the HAL clock (wraps at 2^32). */
void seagr_core_init(uint32_t now_us);

/* Advance the core to now_us: read serial bytes, schedule pings, run the gate, gestures and
 * link timers. Returns quickly (bounded work per call); call it as often as possible. */
void seagr_core_tick(uint32_t now_us);

/* Extra HELLO capability bits set by the build before seagr_core_init (the simulator sets
 * SEAGR_CAPABILITY_SIMULATOR; the board leaves 0). */
extern uint16_t seagr_core_extra_capabilities;

/* Optional observer of every gate transition (tests and the simulator set it; NULL on the board). */
extern void (*seagr_core_gate_hook)(uint8_t from, uint8_t to, uint32_t now_us);

/* The gate's state now (enum seagr_gate_state). */
uint8_t seagr_core_gate_state(void);

/* Transitions the core attempted that the gate table refused (must stay 0). */
uint16_t seagr_core_refused_transitions(void);

#ifdef __cplusplus
}
#endif

#endif /* SEAGR_CORE_H */
