/* seagr_link.h: the firmware side of the host link: frame receive, send, ACK/NACK and duplicate memory, link counters. */
#ifndef SEAGR_LINK_H
#define SEAGR_LINK_H

#include <stdbool.h>       /* bool */
#include <stdint.h>        /* uint8_t ... */
#include "seagr_frame.h"   /* seagr_rx_t, seagr_frame_t */

#ifdef __cplusplus
extern "C" {
#endif

#define SEAGR_LINK_RX_BYTES_PER_TICK 32u  /* bounded work per tick; 115200 baud brings ~12 bytes per ms */
#define SEAGR_LINK_TXQ_BYTES 160u         /* frames waiting for room in the UART buffer (length-prefixed) */
#define SEAGR_LINK_RX_RESERVE 80u         /* queue room kept for one command's answer and reports before reading more */
#define SEAGR_ANSWER_NONE 0xFFu           /* no command remembered */
#define SEAGR_ANSWER_PENDING 0xFEu        /* remembered command's answer not sent yet (CONFIG_SAVE writing) */

/* Link state and the counters STATUS reports. */
typedef struct seagr_link {
    seagr_rx_t rx;
    seagr_frame_t frame;     /* the frame being dispatched */
    uint8_t tx_seq;          /* seq of the next firmware frame */
    uint8_t txq_head;        /* transmit queue: first byte, bytes queued */
    uint8_t txq_len;
    uint8_t txq[SEAGR_LINK_TXQ_BYTES];
    uint8_t last_seq;        /* seq and msg_id of the last command answered ... */
    uint8_t last_msg;
    uint8_t last_answer;     /* ... and its answer: 0 = ACK, a nack_reason, or SEAGR_ANSWER_NONE */
    uint8_t held_seq;        /* a command answered late (CONFIG_SAVE), kept until the next command after its answer */
    uint8_t held_msg;
    uint8_t held_answer;     /* SEAGR_ANSWER_PENDING while it runs, then its answer; SEAGR_ANSWER_NONE when none */
    uint16_t rx_crc_errors;
    uint16_t rx_cobs_errors;
    uint16_t rx_oversize;
    uint16_t rx_short;
    uint16_t nacks_sent;
    uint16_t duplicates;
    uint16_t tx_dropped;
} seagr_link_t;

/* Reset the receiver, the duplicate memory and the counters. */
void seagr_link_init(seagr_link_t *l);

/* Read waiting bytes (at most *budget); true when an intact frame is in l->frame. Damaged frames are
 * counted and dropped. Reads nothing while the transmit queue lacks room for an answer and its reports
 * (the bytes wait in the UART's receive buffer). Call again until false to drain. */
bool seagr_link_poll(seagr_link_t *l, uint8_t *budget);

/* Queue one firmware frame and pass whole frames on to the UART; counts tx_dropped when the queue is full. */
void seagr_link_send(seagr_link_t *l, uint8_t msg_id, const uint8_t *payload, uint8_t len);

/* Pass queued frames, oldest first, to the UART while it takes them whole. */
void seagr_link_flush(seagr_link_t *l);

/* True (and counted) when l->frame repeats the last command or the held one; the remembered answer is
 * sent again (nothing is sent while the held command's answer is still pending). */
bool seagr_link_duplicate(seagr_link_t *l);

/* Answer l->frame: reason 0 = ACK, else NACK(reason); SEAGR_ANSWER_PENDING holds it for a late answer. */
void seagr_link_answer(seagr_link_t *l, uint8_t reason);

/* Send the late answer of the held command now. */
void seagr_link_answer_late(seagr_link_t *l, uint8_t reason);

/* Forget the last command (HELLO_REQ: a restarted host may reuse any seq). */
void seagr_link_forget(seagr_link_t *l);

#ifdef __cplusplus
}
#endif

#endif /* SEAGR_LINK_H */
