/* avr_tifr1.c: a test ELF for seagr-simavr's TIFR1 fix: clears OCF1B while a compare-A match is pending and prints whether OCF1A and its interrupt survived. */
#include <avr/interrupt.h> /* ISR, sei, cli */
#include <avr/io.h>        /* TCCR1B, TIFR1, OCR1A ... */
#include <stdint.h>        /* uint8_t */
#include <util/delay.h>    /* _delay_ms */

static volatile uint8_t compa_runs;

/* The compare-A interrupt that the write to OCF1B must not lose. */
ISR(TIMER1_COMPA_vect)
{
    compa_runs++;
}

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
static void uart_put(char c)
{
    while (!(UCSR0A & _BV(UDRE0))) {
    }
    UDR0 = (uint8_t)c;
}

/* A string out. */
static void uart_puts(const char *s)
{
    while (*s) {
        uart_put(*s++);
    }
}

/* One hex digit out. */
static void uart_hex(uint8_t v)
{
    uart_put("0123456789abcdef"[v >> 4]);
    uart_put("0123456789abcdef"[v & 15u]);
}

int main(void)
{
    uart_init();
    _delay_ms(50);                      /* the client's pyserial flushes its input right after the open-reset */
    cli();
    TCCR1A = 0;
    TCCR1B = 0;
    TCNT1 = 0;
    OCR1A = 100;
    OCR1B = 200;
    TIFR1 = 0xFF;                       /* start with no flag raised */
    TIMSK1 = _BV(OCIE1A);               /* compare A enabled: its match becomes a pending interrupt */
    TCCR1B = _BV(CS10);                 /* run at 16 MHz */
    while (TCNT1 < 400) {
    }
    TCCR1B = 0;                         /* stopped after both matches: OCF1A and OCF1B raised */
    uint8_t before = TIFR1;
    TIFR1 = _BV(OCF1B);                 /* as hal_sonar_trigger does: clear compare B only */
    uint8_t after = TIFR1;
    sei();
    _delay_ms(1);
    cli();
    uint8_t ok = (before & _BV(OCF1A)) && (before & _BV(OCF1B)) && !(after & _BV(OCF1B)) &&
                 (after & _BV(OCF1A)) && compa_runs == 1;
    uart_puts(ok ? "TIFR1 ok" : "TIFR1 FAIL");
    uart_puts(" before=");
    uart_hex(before);
    uart_puts(" after=");
    uart_hex(after);
    uart_puts(" compa_runs=");
    uart_hex(compa_runs);
    uart_puts("\r\n");
    for (;;) {
    }
}
