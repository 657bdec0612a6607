/* uart.c: UART0 at 115200 8N1 with interrupt-driven ring buffers; writing and reading never block. */
#include <avr/interrupt.h>  /* ISR */
#include <util/atomic.h>    /* ATOMIC_BLOCK */

#include "board.h"
#include "seagr_hal.h"      /* hal_serial_write, hal_serial_read */

#define UART_BAUD 115200UL
#define UART_TX_BYTES 64u   /* one full frame; the core queues the frames behind it */
#define UART_RX_BYTES 64u   /* one full frame; the core drains it every loop */

/* Ring buffers: head is written by the producer, tail by the consumer; indices run free over 0..255
 * and are masked on use, so head - tail is the fill level (sizes are powers of two up to 128). */
static volatile uint8_t uart_tx_buf[UART_TX_BYTES];
static volatile uint8_t uart_tx_head;
static volatile uint8_t uart_tx_tail;
static volatile uint8_t uart_rx_buf[UART_RX_BYTES];
static volatile uint8_t uart_rx_head;
static volatile uint8_t uart_rx_tail;

/* 115200 8N1 (U2X, UBRR 16: 117.6 kBd, as the Arduino core), receiver interrupt on. */
void board_uart_init(void)
{
    uint16_t ubrr = (uint16_t)((F_CPU / 8u / UART_BAUD) - 1u);  /* U2X: 16 -> 117.6 kBd, as the Arduino core */
    UCSR0A = _BV(U2X0);  /* before UBRR: simavr derives the byte time when UBRR0L is written */
    UBRR0H = (uint8_t)(ubrr >> 8);
    UBRR0L = (uint8_t)ubrr;
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);  /* 8N1 */
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
}

/* Queue all of data or none of it; start the transmitter. */
bool hal_serial_write(const uint8_t *data, uint8_t len)
{
    uint8_t head = uart_tx_head;
    uint8_t used = (uint8_t)(head - uart_tx_tail);
    if ((uint16_t)used + len > UART_TX_BYTES) {  /* free-running indices: all 64 bytes usable */
        return false;
    }
    for (uint8_t i = 0; i < len; i++) {
        uart_tx_buf[head & (UART_TX_BYTES - 1u)] = data[i];
        head++;
    }
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        uart_tx_head = head;
        UCSR0B |= _BV(UDRIE0);
    }
    return true;
}

/* One received byte, or -1. */
int16_t hal_serial_read(void)
{
    uint8_t tail = uart_rx_tail;
    if (tail == uart_rx_head) {
        return -1;
    }
    uint8_t byte = uart_rx_buf[tail & (UART_RX_BYTES - 1u)];
    uart_rx_tail = (uint8_t)(tail + 1u);
    return byte;
}

/* Move the next queued byte to the data register, or stop the empty interrupt when none is left. */
ISR(USART_UDRE_vect)
{
    uint8_t tail = uart_tx_tail;
    if (tail == uart_tx_head) {
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
        return;
    }
    UDR0 = uart_tx_buf[tail & (UART_TX_BYTES - 1u)];
    uart_tx_tail = (uint8_t)(tail + 1u);
}

/* Store a received byte; when the ring is full the byte is dropped (the frame's CRC catches it). */
ISR(USART_RX_vect)
{
    uint8_t status = UCSR0A;
    uint8_t byte = UDR0;
    uint8_t head = uart_rx_head;
    if ((status & _BV(FE0)) || (uint8_t)(head - uart_rx_tail) >= UART_RX_BYTES) {
        return;
    }
    uart_rx_buf[head & (UART_RX_BYTES - 1u)] = byte;
    uart_rx_head = (uint8_t)(head + 1u);
}
