/* main.cpp: the Arduino sketch: set up the board layer, then advance the portable core on every loop. */
#include <Arduino.h>  /* setup, loop, micros */

#include "board.h"
#include "seagr_core.h"  /* seagr_core_init, seagr_core_tick */

/* GPIOR0 counts loop() entries: a 1-cycle write the simavr harness watches to time each iteration. */
static uint8_t loop_count;

/* Pins, timers and UART first, then the core (which sends HELLO). */
void setup()
{
    board_led_init();
    board_estop_init();
    board_servo_init();
    board_sonar_init();
    board_uart_init();
    uint32_t now_us = micros();
    board_sonar_tick(now_us);
    seagr_core_init(now_us);
}

/* One bounded step of the core; nothing here blocks. */
void loop()
{
    GPIOR0 = ++loop_count;
    uint32_t now_us = micros();
    board_sonar_tick(now_us);
    seagr_core_tick(now_us);
}
