/* avr_bench_codec.c: cycles per frame of the C link codec on the ATmega328P, timed with Timer1, run on simavr. */
#include <avr/io.h>         /* TCNT1, UDR0 */
#include <avr/interrupt.h>  /* cli */
#include <avr/sleep.h>      /* sleep_cpu: ends the simavr run */
#include <stdio.h>          /* snprintf */
#include "seagr_frame.h"    /* the codec under test */

/* Send a string on UART0 by polling (simavr prints it). */
static void uart_puts(const char *s)
{
    UBRR0 = 8;  /* 115200 at 16 MHz */
    UCSR0B = _BV(TXEN0);
    while (*s) {
        loop_until_bit_is_set(UCSR0A, UDRE0);
        UDR0 = (uint8_t)*s++;
    }
}

/* Timer1 counts (CPU cycles) between start() and stop(). */
static uint16_t t_start;
static inline void start(void) { TCNT1 = 0; t_start = TCNT1; }
static inline uint16_t stop(void) { return (uint16_t)(TCNT1 - t_start); }

int main(void)
{
    static const uint8_t greet[SEAGR_MSG_GREET_LEN] = {1, 0, 0x00, 0x80, 0xCD, 0x6C, 1};
    static uint8_t status[SEAGR_MSG_STATUS_LEN];
    static uint8_t wire[SEAGR_MAX_WIRE_BYTES];
    static seagr_rx_t rx;
    static seagr_frame_t f;
    static char line[160];
    TCCR1A = 0;
    TCCR1B = _BV(CS10);  /* clk/1: one count per CPU cycle */
    static uint8_t biggest[SEAGR_MAX_PAYLOAD_BYTES];
    for (uint8_t i = 0; i < sizeof biggest; i++) biggest[i] = (uint8_t)(i + 1u);
    const uint8_t *payloads[3] = {greet, status, biggest};
    const uint8_t lens[3] = {sizeof greet, sizeof status, sizeof biggest};
    const char *names[3] = {"GREET", "STATUS", "largest"};
    for (uint8_t c = 0; c < 3; c++) {
        start();
        uint8_t n = seagr_frame_encode(SEAGR_MSG_GREET, 1, payloads[c], lens[c], wire);
        uint16_t enc = stop();
        seagr_rx_init(&rx);
        uint8_t ok = 0;
        start();
        for (uint8_t k = 0; k < n; k++) ok |= (uint8_t)(seagr_rx_feed(&rx, wire[k], &f) == SEAGR_RX_FRAME);
        uint16_t dec = stop();
        seagr_rx_init(&rx);
        for (uint8_t k = 0; k + 1u < n; k++) ok |= (uint8_t)(seagr_rx_feed(&rx, wire[k], &f) == SEAGR_RX_FRAME);
        start();
        ok |= (uint8_t)(seagr_rx_feed(&rx, wire[n - 1u], &f) == SEAGR_RX_FRAME);
        uint16_t last = stop();
        snprintf(line, sizeof line, "AVR codec: %s %u B wire: encode %u cycles, decode %u cycles (%u at the delimiter), ok=%u\n",
                 names[c], n, enc, dec, last, ok);
        uart_puts(line);
    }
    static const uint8_t check[] = "123456789";
    snprintf(line, sizeof line, "AVR codec: CRC-16/CCITT-FALSE check 0x%04X\n", seagr_crc16(SEAGR_CRC_INIT, check, 9));
    uart_puts(line);
    cli();
    sleep_cpu();
    return 0;
}
