/* seagr_hal.h: the only hardware the portable core touches; the board (src/) and the simulator implement it. */
#ifndef SEAGR_HAL_H
#define SEAGR_HAL_H

#include <stdbool.h>         /* bool */
#include <stdint.h>          /* uint8_t ... */
#include "seagr_protocol.h"  /* SEAGR_SERVO_COUNT and the pin map (generated) */

#ifdef __cplusplus
extern "C" {
#endif

/* Servo channels: SEAGR_SERVO_COUNT, in the order of enum seagr_servo, on the pins SEAGR_PIN_SERVO_*
 * (protocol/seagr.toml [pins]). */

/* Set a servo's pulse width in microseconds from the next 20 ms servo period on; 0 stops its pulses.
 * The HAL clamps to 500..2500 us again as a last line of defence. */
void hal_servo_write_us(uint8_t channel, uint16_t pulse_us);

/* Start one HC-SR04 trigger pulse (>= 10 us, ended by the HAL without blocking) and forget any
 * echo edges seen so far. */
void hal_sonar_trigger(void);

/* Echo edges since the last trigger, time-stamped by the INT0 interrupt on the same clock as
 * the core's now_us. Returns a bit set: 1 = a rising edge seen (*rise_us set), 2 = the falling
 * edge after it seen (*fall_us set). */
uint8_t hal_sonar_echo(uint32_t *rise_us, uint32_t *fall_us);
#define SEAGR_ECHO_ROSE 1u
#define SEAGR_ECHO_FELL 2u

/* The echo line's level now (true = high), to detect a line stuck high. */
bool hal_sonar_echo_level(void);

/* Queue bytes for the host; all or nothing, never blocks. Returns false when they do not fit. */
bool hal_serial_write(const uint8_t *data, uint8_t len);

/* One received byte, or -1 when none is waiting. Never blocks. */
int16_t hal_serial_read(void);

/* EEPROM: reads are immediate; a write takes milliseconds on the board, so the core writes one
 * byte at a time and only while hal_eeprom_ready() is true. */
uint8_t hal_eeprom_read(uint16_t addr);
bool hal_eeprom_ready(void);
void hal_eeprom_write(uint16_t addr, uint8_t value);

/* Status LED on D13. */
void hal_led(bool on);

/* The e-stop loop on D7 (input with pull-up, a normally-closed button to GND): true while the loop
 * is closed (pin low). An open, cut or unwired loop reads false. The core debounces it. */
bool hal_estop_closed(void);

#ifdef __cplusplus
}
#endif

#endif /* SEAGR_HAL_H */
