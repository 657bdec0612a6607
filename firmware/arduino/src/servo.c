/* servo.c: up to 6 hobby servos from the Timer1 compare-A interrupt, one pulse after another in each 20 ms servo period. */
#include <avr/interrupt.h>  /* ISR, cli, SREG */
#include <util/atomic.h>    /* ATOMIC_BLOCK */

#include "board.h"
#include "seagr_hal.h"      /* hal_servo_write_us, SEAGR_SERVO_COUNT */

#define SERVO_PERIOD_US SEAGR_SERVO_PERIOD_US
#define SERVO_MIN_US SEAGR_PULSE_MIN_US
#define SERVO_MAX_US SEAGR_PULSE_MAX_US
#define SERVO_SLOT_GAP 0xFFu  /* the rest of the period after the last pulse */

#define SERVO_MASK_B SEAGR_SERVO_PORTB_MASK
#define SERVO_MASK_D SEAGR_SERVO_PORTD_MASK

/* Each channel's pin as its bit in PORTB or PORTD, in the order of enum seagr_servo (generated pin map). */
static const uint8_t servo_bit_b[SEAGR_SERVO_COUNT] = SEAGR_SERVO_PORTB_BITS;
static const uint8_t servo_bit_d[SEAGR_SERVO_COUNT] = SEAGR_SERVO_PORTD_BITS;

/* Pulse widths in microseconds, 0 = off; written by the main loop, read by the ISR. */
static volatile uint16_t servo_pulse_us[SEAGR_SERVO_COUNT];
/* The slot the next compare match starts: its channel (or SERVO_SLOT_GAP), pin bits and length. */
static uint8_t servo_next_slot = SERVO_SLOT_GAP;
static uint8_t servo_next_b;
static uint8_t servo_next_d;
static uint16_t servo_next_ticks = (uint16_t)(SERVO_PERIOD_US * BOARD_T1_TICKS_PER_US);
/* Timer1 ticks taken by the pulses of this period so far, the one scheduled next included. */
static uint16_t servo_period_used_ticks;

/* Servo pins as low outputs; Timer1 free running at 2 MHz with the compare-A interrupt on. */
void board_servo_init(void)
{
    DDRB |= SERVO_MASK_B;
    DDRD |= SERVO_MASK_D;
    PORTB &= (uint8_t)~SERVO_MASK_B;
    PORTD &= (uint8_t)~SERVO_MASK_D;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        TCCR1A = 0;                 /* normal mode, OC1A/OC1B disconnected: the ISR drives the pins */
        TCCR1B = _BV(CS11);         /* clk / 8 = 2 MHz, free running over 32.768 ms */
        OCR1A = (uint16_t)(TCNT1 + 100u * BOARD_T1_TICKS_PER_US);
        TIFR1 = _BV(OCF1A);
        TIMSK1 |= _BV(OCIE1A);
    }
}

/* Set a channel's pulse (clamped to 500..2500 us, 0 = off); the ISR uses it at the channel's next slot. */
void hal_servo_write_us(uint8_t channel, uint16_t pulse_us)
{
    if (channel >= SEAGR_SERVO_COUNT) {
        return;
    }
    if (pulse_us != 0u && pulse_us < SERVO_MIN_US) {
        pulse_us = SERVO_MIN_US;
    } else if (pulse_us > SERVO_MAX_US) {
        pulse_us = SERVO_MAX_US;
    }
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        servo_pulse_us[channel] = pulse_us;
    }
}

/* Start the slot prepared by the previous match: one write per port ends the last pulse and raises
 * the next one at a fixed point after the match, so every width is exact. Then prepare the slot
 * after it. Each compare time is the previous one plus a width: the period never drifts. */
ISR(TIMER1_COMPA_vect)
{
    PORTB = (uint8_t)((PORTB & (uint8_t)~SERVO_MASK_B) | servo_next_b);
    PORTD = (uint8_t)((PORTD & (uint8_t)~SERVO_MASK_D) | servo_next_d);
    OCR1A = (uint16_t)(OCR1A + servo_next_ticks);

    uint8_t slot = (servo_next_slot == SERVO_SLOT_GAP) ? 0u : (uint8_t)(servo_next_slot + 1u);
    if (slot == 0u) {
        servo_period_used_ticks = 0;
    }
    while (slot < SEAGR_SERVO_COUNT && servo_pulse_us[slot] == 0u) {
        slot++;
    }
    if (slot < SEAGR_SERVO_COUNT) {
        servo_next_ticks = (uint16_t)(servo_pulse_us[slot] * BOARD_T1_TICKS_PER_US);
        servo_next_b = servo_bit_b[slot];
        servo_next_d = servo_bit_d[slot];
        servo_period_used_ticks = (uint16_t)(servo_period_used_ticks + servo_next_ticks);
    } else {
        servo_next_ticks = (uint16_t)((uint16_t)(SERVO_PERIOD_US * BOARD_T1_TICKS_PER_US) - servo_period_used_ticks);
        servo_next_b = 0;
        servo_next_d = 0;
        slot = SERVO_SLOT_GAP;
    }
    servo_next_slot = slot;
}
