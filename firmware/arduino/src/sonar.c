/* sonar.c: HC-SR04 trigger on D4 ended by a Timer1 compare-B interrupt, echo edges on D2/INT0 stamped with micros(). */
#include <Arduino.h>        /* micros */
#include <avr/interrupt.h>  /* ISR */
#include <util/atomic.h>    /* ATOMIC_BLOCK */

#include "board.h"
#include "seagr_hal.h"      /* hal_sonar_* */

#define SONAR_TRIG_US 12u   /* HC-SR04 needs >= 10 us */

/* Edges seen since the last trigger (SEAGR_ECHO_ROSE | SEAGR_ECHO_FELL) and their times. */
static volatile uint8_t sonar_edges;
static volatile uint32_t sonar_rise_us;
static volatile uint32_t sonar_fall_us;
/* The now_us of the core's current tick: edges stamped after it are reported from the next tick on,
 * so the core never sees an echo time later than its own clock (an INT0 may fire mid-tick). */
static uint32_t sonar_tick_now_us;

/* Remember the now_us of the tick about to run. */
void board_sonar_tick(uint32_t now_us)
{
    sonar_tick_now_us = now_us;
}

/* TRIG as a low output, ECHO as an input without pull-up, INT0 on any change. */
void board_sonar_init(void)
{
    DDRD |= _BV(BOARD_SONAR_TRIG_BIT);
    PORTD &= (uint8_t)~_BV(BOARD_SONAR_TRIG_BIT);
    DDRD &= (uint8_t)~_BV(BOARD_SONAR_ECHO_BIT);
    PORTD &= (uint8_t)~_BV(BOARD_SONAR_ECHO_BIT);   /* no pull-up: the module drives the line */
    EICRA = (uint8_t)((EICRA & (uint8_t)~(_BV(ISC01) | _BV(ISC00))) | _BV(ISC00));  /* any change */
    EIFR = _BV(INTF0);
    EIMSK |= _BV(INT0);
}

/* Raise TRIG, arm compare B to drop it SONAR_TRIG_US later, and forget earlier echo edges. */
void hal_sonar_trigger(void)
{
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        sonar_edges = 0;
        PORTD |= _BV(BOARD_SONAR_TRIG_BIT);
        OCR1B = (uint16_t)(TCNT1 + SONAR_TRIG_US * BOARD_T1_TICKS_PER_US);
        TIFR1 = _BV(OCF1B);
        TIMSK1 |= _BV(OCIE1B);
    }
}

/* End the trigger pulse; one shot. */
ISR(TIMER1_COMPB_vect)
{
    PORTD &= (uint8_t)~_BV(BOARD_SONAR_TRIG_BIT);
    TIMSK1 &= (uint8_t)~_BV(OCIE1B);
}

/* Stamp the first rising edge after a trigger and the falling edge after it. */
ISR(INT0_vect)
{
    uint32_t now_us = micros();
    if (PIND & _BV(BOARD_SONAR_ECHO_BIT)) {
        if (!(sonar_edges & SEAGR_ECHO_ROSE)) {
            sonar_rise_us = now_us;
            sonar_edges = SEAGR_ECHO_ROSE;
        }
    } else if (sonar_edges == SEAGR_ECHO_ROSE) {
        sonar_fall_us = now_us;
        sonar_edges = SEAGR_ECHO_ROSE | SEAGR_ECHO_FELL;
    }
}

/* Copy the edges seen since the last trigger, up to the current tick's now_us. */
uint8_t hal_sonar_echo(uint32_t *rise_us, uint32_t *fall_us)
{
    uint8_t edges;
    uint32_t rise, fall;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        edges = sonar_edges;
        rise = sonar_rise_us;
        fall = sonar_fall_us;
    }
    if ((edges & SEAGR_ECHO_ROSE) && (int32_t)(rise - sonar_tick_now_us) > 0) {
        return 0;
    }
    if ((edges & SEAGR_ECHO_FELL) && (int32_t)(fall - sonar_tick_now_us) > 0) {
        edges = SEAGR_ECHO_ROSE;
    }
    if (edges & SEAGR_ECHO_ROSE) {
        *rise_us = rise;
    }
    if (edges & SEAGR_ECHO_FELL) {
        *fall_us = fall;
    }
    return edges;
}

/* The echo line's level now. */
bool hal_sonar_echo_level(void)
{
    return (PIND & _BV(BOARD_SONAR_ECHO_BIT)) != 0;
}
