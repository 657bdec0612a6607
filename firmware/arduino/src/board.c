/* board.c: EEPROM, the status LED and the e-stop loop of the HAL on the ATmega328P. */
#include <avr/eeprom.h>  /* eeprom_read_byte, eeprom_update_byte, eeprom_is_ready */

#include "board.h"
#include "seagr_hal.h"   /* hal_eeprom_*, hal_led, hal_estop_closed */

#define EEPROM_BYTES 1024u

/* Read one byte (the core reads only when no write is in progress). */
uint8_t hal_eeprom_read(uint16_t addr)
{
    if (addr >= EEPROM_BYTES) {
        return 0xFFu;
    }
    return eeprom_read_byte((const uint8_t *)(uintptr_t)addr);
}

/* True when no EEPROM write is in progress. */
bool hal_eeprom_ready(void)
{
    return eeprom_is_ready() != 0;
}

/* Start writing one byte (about 3.4 ms in the background); skipped when it already holds value. */
void hal_eeprom_write(uint16_t addr, uint8_t value)
{
    if (addr >= EEPROM_BYTES || !eeprom_is_ready()) {
        return;
    }
    eeprom_update_byte((uint8_t *)(uintptr_t)addr, value);
}

/* Status LED pin as output, off. */
void board_led_init(void)
{
    DDRB |= _BV(BOARD_LED_BIT);
    PORTB &= (uint8_t)~_BV(BOARD_LED_BIT);
}

/* Status LED on D13. */
void hal_led(bool on)
{
    if (on) {
        PORTB |= _BV(BOARD_LED_BIT);
    } else {
        PORTB &= (uint8_t)~_BV(BOARD_LED_BIT);
    }
}

/* E-stop loop pin as input with its pull-up on. */
void board_estop_init(void)
{
    DDRD &= (uint8_t)~_BV(BOARD_ESTOP_BIT);
    PORTD |= _BV(BOARD_ESTOP_BIT);
}

/* True while the normally-closed loop pulls D7 to GND. */
bool hal_estop_closed(void)
{
    return (PIND & _BV(BOARD_ESTOP_BIT)) == 0u;
}
