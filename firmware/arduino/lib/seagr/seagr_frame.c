/* seagr_frame.c: COBS encoder/decoder and CRC-16/CCITT-FALSE for the host link, no heap, bounded buffers. */
#include "seagr_frame.h"

#if defined(__AVR__)
#include <util/crc16.h>  /* _crc_xmodem_update: the same MSB-first 0x1021 CRC, in avr-libc's assembly */

/* One byte into the CRC (avr-libc's version is about 5x faster than the loop below on the AVR). */
static inline uint16_t crc16_byte(uint16_t crc, uint8_t byte)
{
    return _crc_xmodem_update(crc, byte);
}
#else
/* One byte into the CRC, bit by bit, MSB first. */
static inline uint16_t crc16_byte(uint16_t crc, uint8_t byte)
{
    crc = (uint16_t)(crc ^ (uint16_t)((unsigned)byte << 8));
    for (uint8_t bit = 0; bit < 8u; bit++) {
        uint16_t shifted = (uint16_t)((unsigned)crc << 1);
        crc = (crc & 0x8000u) ? (uint16_t)(shifted ^ SEAGR_CRC_POLY) : shifted;
    }
    return crc;
}
#endif

uint16_t seagr_crc16(uint16_t crc, const uint8_t *data, uint8_t len)
{
    for (uint8_t i = 0; i < len; i++) {
        crc = crc16_byte(crc, data[i]);
    }
    return crc;
}

void seagr_rx_init(seagr_rx_t *rx)
{
    rx->len = 0;
    rx->overflow = 0;
}

/* COBS-decode src[0..len-1] into dst (capacity cap); returns the decoded length or -1 when invalid. */
static int16_t cobs_decode(const uint8_t *src, uint8_t len, uint8_t *dst, uint8_t cap)
{
    uint8_t in = 0, outn = 0;
    while (in < len) {
        uint8_t code = src[in++];
        if (code == 0u || (uint16_t)in + code - 1u > len) {
            return -1;
        }
        for (uint8_t i = 1; i < code; i++) {
            if (outn >= cap) {
                return -1;
            }
            dst[outn++] = src[in++];
        }
        if (code != 0xFFu && in < len) {
            if (outn >= cap) {
                return -1;
            }
            dst[outn++] = 0;
        }
    }
    return outn;
}

seagr_rx_result_t seagr_rx_feed(seagr_rx_t *rx, uint8_t byte, seagr_frame_t *out)
{
    if (byte != 0u) {
        if (rx->len < sizeof rx->buf) {
            rx->buf[rx->len++] = byte;
        } else {
            rx->overflow = 1;
        }
        return SEAGR_RX_NONE;
    }
    uint8_t len = rx->len, overflow = rx->overflow;
    seagr_rx_init(rx);
    if (overflow) {
        return SEAGR_RX_OVERSIZE;
    }
    if (len == 0u) {
        return SEAGR_RX_NONE;
    }
    uint8_t raw[SEAGR_MAX_RAW_BYTES];
    int16_t n = cobs_decode(rx->buf, len, raw, sizeof raw);
    if (n < 0) {
        return SEAGR_RX_COBS;
    }
    if (n < (int16_t)(SEAGR_HEADER_BYTES + SEAGR_CRC_BYTES)) {
        return SEAGR_RX_SHORT;
    }
    uint8_t body = (uint8_t)(n - (int16_t)SEAGR_CRC_BYTES);
    uint16_t want = (uint16_t)((uint16_t)raw[body] << 8 | raw[body + 1u]);
    if (seagr_crc16(SEAGR_CRC_INIT, raw, body) != want) {
        return SEAGR_RX_CRC;
    }
    out->msg_id = raw[0];
    out->seq = raw[1];
    out->len = (uint8_t)(body - SEAGR_HEADER_BYTES);
    for (uint8_t i = 0; i < out->len; i++) {
        out->payload[i] = raw[SEAGR_HEADER_BYTES + i];
    }
    return SEAGR_RX_FRAME;
}

uint8_t seagr_frame_encode(uint8_t msg_id, uint8_t seq, const uint8_t *payload, uint8_t len,
                           uint8_t out[SEAGR_MAX_WIRE_BYTES])
{
    if (len > SEAGR_MAX_PAYLOAD_BYTES) {
        return 0;
    }
    uint8_t raw[SEAGR_MAX_RAW_BYTES];
    uint8_t n = 0;
    raw[n++] = msg_id;
    raw[n++] = seq;
    for (uint8_t i = 0; i < len; i++) {
        raw[n++] = payload[i];
    }
    uint16_t crc = seagr_crc16(SEAGR_CRC_INIT, raw, n);
    raw[n++] = (uint8_t)(crc >> 8);
    raw[n++] = (uint8_t)crc;
    /* COBS: out[code_at] holds the distance to the next zero; raw is < 254 bytes, so one block. */
    uint8_t code_at = 0, o = 1, code = 1;
    for (uint8_t i = 0; i < n; i++) {
        if (raw[i] == 0u) {
            out[code_at] = code;
            code_at = o++;
            code = 1;
        } else {
            out[o++] = raw[i];
            code++;
        }
    }
    out[code_at] = code;
    out[o++] = 0;
    return o;
}
