/* codec_shim.c: a flat C API over seagr_frame.c for the Python tests (ctypes), built plain and sanitized. */
#include <stddef.h>       /* size_t */
#include "seagr_frame.h"  /* seagr_rx_feed, seagr_frame_encode, seagr_crc16 */

/* Feed a whole byte stream through one receiver. Each result is written to out as
 * kind, msg_id, seq, len, payload[len] (kind = seagr_rx_result_t; id/seq/len 0 for errors).
 * Returns the bytes written, or -1 when out is too small. */
long shim_decode_stream(const uint8_t *in, size_t n, uint8_t *out, size_t cap)
{
    seagr_rx_t rx;
    seagr_frame_t f;
    size_t o = 0;
    seagr_rx_init(&rx);
    for (size_t i = 0; i < n; i++) {
        seagr_rx_result_t r = seagr_rx_feed(&rx, in[i], &f);
        if (r == SEAGR_RX_NONE) {
            continue;
        }
        uint8_t len = r == SEAGR_RX_FRAME ? f.len : 0u;
        if (o + 4u + len > cap) {
            return -1;
        }
        out[o++] = (uint8_t)r;
        out[o++] = r == SEAGR_RX_FRAME ? f.msg_id : 0u;
        out[o++] = r == SEAGR_RX_FRAME ? f.seq : 0u;
        out[o++] = len;
        for (uint8_t k = 0; k < len; k++) {
            out[o++] = f.payload[k];
        }
    }
    return (long)o;
}

/* Encode one frame into out (SEAGR_MAX_WIRE_BYTES); returns its length, 0 when too long. */
int shim_encode(uint8_t msg_id, uint8_t seq, const uint8_t *payload, uint8_t len, uint8_t *out)
{
    return seagr_frame_encode(msg_id, seq, payload, len, out);
}

/* CRC-16/CCITT-FALSE of a buffer. */
unsigned shim_crc16(const uint8_t *data, uint8_t len)
{
    return seagr_crc16(SEAGR_CRC_INIT, data, len);
}
