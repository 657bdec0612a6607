/* board.h: the Uno pin map of DESIGN section 2 and the board-layer entry points called by main.cpp. */
#ifndef SEAGR_BOARD_H
#define SEAGR_BOARD_H

#include <avr/io.h>          /* PORTB, PORTD, DDRx, PINx */
#include <stdint.h>           /* uint32_t */
#include "seagr_protocol.h"   /* SEAGR_PIN_* and SEAGR_SERVO_PORT*: the pin map of protocol/seagr.toml */

#ifdef __cplusplus
extern "C" {
#endif

/* The pin map is generated from protocol/seagr.toml [pins]; this layer drives TRIG, ECHO and the e-stop
 * on PORTD and the LED on PORTB, and the servo channels through SEAGR_SERVO_PORTB/PORTD_BITS. */
#if SEAGR_PIN_SONAR_TRIG_ON_PORTB || SEAGR_PIN_SONAR_ECHO_ON_PORTB || SEAGR_PIN_ESTOP_ON_PORTB || !SEAGR_PIN_LED_ON_PORTB
#error "board layer: TRIG, ECHO and the e-stop must be on PORTD, the LED on PORTB"
#endif
#if SEAGR_PIN_SONAR_ECHO != 2
#error "board layer: ECHO must be on D2 (INT0)"
#endif
#define BOARD_SONAR_TRIG_BIT SEAGR_PIN_SONAR_TRIG_BIT
#define BOARD_SONAR_ECHO_BIT SEAGR_PIN_SONAR_ECHO_BIT
#define BOARD_ESTOP_BIT SEAGR_PIN_ESTOP_BIT
#define BOARD_LED_BIT SEAGR_PIN_LED_BIT

/* Timer1 runs free at F_CPU / 8: two ticks per microsecond. */
#define BOARD_T1_TICKS_PER_US 2u

/* Configure the servo pins and start the Timer1 compare-A servo period (all channels off). */
void board_servo_init(void);

/* Configure TRIG and ECHO and enable INT0 on any echo edge. */
void board_sonar_init(void);

/* Tell the sonar the now_us of the tick about to run (called by loop() before seagr_core_tick). */
void board_sonar_tick(uint32_t now_us);

/* UART0 at 115200 8N1 with interrupt-driven ring buffers. */
void board_uart_init(void);

/* Status LED pin as output, off. */
void board_led_init(void);

/* E-stop loop pin as input with its pull-up on (an open loop then reads high: stopped). */
void board_estop_init(void);

#ifdef __cplusplus
}
#endif

#endif /* SEAGR_BOARD_H */
