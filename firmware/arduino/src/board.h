/* board.h: the Uno pin map of DESIGN section 2 and the board-layer entry points called by main.cpp. */
#ifndef SEAGR_BOARD_H
#define SEAGR_BOARD_H

#include <avr/io.h>  /* PORTB, PORTD, DDRx, PINx */
#include <stdint.h>  /* uint32_t */

#ifdef __cplusplus
extern "C" {
#endif

/* Servo pins, in the order of enum seagr_servo: head D9 (PB1), torso D10 (PB2),
 * left shoulder D5 (PD5), right shoulder D6 (PD6), right elbow D3 (PD3), base D11 (PB3). */
#define BOARD_SERVO_HEAD_BIT PB1
#define BOARD_SERVO_TORSO_BIT PB2
#define BOARD_SERVO_LSHOULDER_BIT PD5
#define BOARD_SERVO_RSHOULDER_BIT PD6
#define BOARD_SERVO_RELBOW_BIT PD3
#define BOARD_SERVO_BASE_BIT PB3

/* HC-SR04: TRIG on D4 (PD4), ECHO on D2 (PD2, INT0). */
#define BOARD_SONAR_TRIG_BIT PD4
#define BOARD_SONAR_ECHO_BIT PD2

/* Status LED on D13 (PB5). */
#define BOARD_LED_BIT PB5

/* Timer1 runs free at F_CPU / 8: two ticks per microsecond. */
#define BOARD_T1_TICKS_PER_US 2u

/* Configure the servo pins and start the Timer1 compare-A servo frame (all channels off). */
void board_servo_init(void);

/* Configure TRIG and ECHO and enable INT0 on any echo edge. */
void board_sonar_init(void);

/* Tell the sonar the now_us of the tick about to run (called by loop() before seagr_core_tick). */
void board_sonar_tick(uint32_t now_us);

/* UART0 at 115200 8N1 with interrupt-driven ring buffers. */
void board_uart_init(void);

/* Status LED pin as output, off. */
void board_led_init(void);

#ifdef __cplusplus
}
#endif

#endif /* SEAGR_BOARD_H */
