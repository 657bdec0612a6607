/* avr_estop.c: a test ELF for seagr-simavr's e-stop loop: prints D7's level ('0' or '1') on the UART whenever it changes, while toggling other PORTD pins as the servo ISR does. */
#include <avr/io.h>   /* DDRD, PORTD, PIND, UCSR0A ... */
#include <stdint.h>   /* uint8_t */
#include <util/delay.h> /* _delay_ms */

/* 115200 Bd with U2X (UBRR 16), as the firmware sets it: U2X before UBRR. */
static void uart_init(void)
{
    UCSR0A = _BV(U2X0);
    UBRR0H = 0;
    UBRR0L = 16;
    UCSR0B = _BV(TXEN0);
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);
}

/* One byte out, waiting for the data register. */
static void uart_put(uint8_t b)
{
    while (!(UCSR0A & _BV(UDRE0))) {
    }
    UDR0 = b;
}

int main(void)
{
    uart_init();
    _delay_ms(50);                           /* the client's pyserial flushes its input right after the open-reset */
    DDRD = _BV(PD3) | _BV(PD5) | _BV(PD6);   /* servo outputs; D7 an input */
    PORTD = _BV(PD7);                        /* D7's pull-up on, as the firmware's board layer sets it */
    uint8_t last = 2;
    for (;;) {
        PORTD ^= _BV(PD5);                   /* PORTD writes must not lift a closed loop to its pull-up */
        uint8_t level = (PIND & _BV(PD7)) ? 1u : 0u;
        if (level != last) {
            uart_put((uint8_t)('0' + level));
            last = level;
        }
    }
}
