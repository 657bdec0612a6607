/* seagr_core.h: the portable firmware core's entry points, called by the board's loop() or the simulator. */
#ifndef SEAGR_CORE_H
#define SEAGR_CORE_H

#include <stdint.h>  /* uint32_t */

#ifdef __cplusplus
extern "C" {
#endif

/* Firmware version reported in HELLO (major << 8 | minor). */
#define SEAGR_FW_VERSION 0x0100u

/* Reset every piece of state, load the configuration from EEPROM (defaults when blank or
 * corrupt), put the servos at rest and send HELLO. now_us is the HAL clock (wraps at 2^32). */
void seagr_core_init(uint32_t now_us);

/* Advance the core to now_us: read serial bytes, schedule pings, run the gate, gestures and
 * link timers. Returns quickly (bounded work per call); call it as often as possible. */
void seagr_core_tick(uint32_t now_us);

#ifdef __cplusplus
}
#endif

#endif /* SEAGR_CORE_H */
