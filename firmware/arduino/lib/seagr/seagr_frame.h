/* seagr_frame.h: allocation-free COBS + CRC-16/CCITT-FALSE framing of the host link (both directions). */
#ifndef SEAGR_FRAME_H
#define SEAGR_FRAME_H

#include <stdint.h>          /* uint8_t */
#include "seagr_protocol.h"  /* SEAGR_MAX_* sizes, SEAGR_MUST_CHECK */

#ifdef __cplusplus
extern "C" {
#endif

/* One intact frame: id, seq and payload (its length is not yet checked against the id). */
typedef struct seagr_frame {
    uint8_t msg_id;
    uint8_t seq;
    uint8_t len;                               /* payload bytes */
    uint8_t payload[SEAGR_MAX_PAYLOAD_BYTES];
} seagr_frame_t;

/* What feeding one byte produced. */
typedef enum seagr_rx_result {
    SEAGR_RX_NONE = 0,      /* nothing complete yet (or an empty frame, ignored) */
    SEAGR_RX_FRAME = 1,     /* an intact frame is in *out */
    SEAGR_RX_OVERSIZE = 2,  /* dropped: longer than SEAGR_MAX_WIRE_BYTES */
    SEAGR_RX_COBS = 3,      /* dropped: invalid COBS */
    SEAGR_RX_SHORT = 4,     /* dropped: fewer raw bytes than header + CRC */
    SEAGR_RX_CRC = 5        /* dropped: CRC mismatch */
} seagr_rx_result_t;

/* Receiver state: the COBS bytes of the frame being collected. */
typedef struct seagr_rx {
    uint8_t buf[SEAGR_MAX_WIRE_BYTES - 1u];  /* COBS bytes, delimiter excluded */
    uint8_t len;
    uint8_t overflow;                        /* 1 once the frame outgrew buf */
} seagr_rx_t;

/* CRC-16/CCITT-FALSE of data[0..len-1], continuing from crc (start with SEAGR_CRC_INIT). */
uint16_t seagr_crc16(uint16_t crc, const uint8_t *data, uint8_t len);

/* Reset a receiver to the start of a frame. */
void seagr_rx_init(seagr_rx_t *rx);

/* Feed one received byte; on SEAGR_RX_FRAME *out holds the frame. */
SEAGR_MUST_CHECK seagr_rx_result_t seagr_rx_feed(seagr_rx_t *rx, uint8_t byte, seagr_frame_t *out);

/* Encode a frame into out (SEAGR_MAX_WIRE_BYTES), delimiter included; 0 when len is too big. */
SEAGR_MUST_CHECK uint8_t seagr_frame_encode(uint8_t msg_id, uint8_t seq, const uint8_t *payload,
                                            uint8_t len, uint8_t out[SEAGR_MAX_WIRE_BYTES]);

#ifdef __cplusplus
}
#endif

#endif /* SEAGR_FRAME_H */
